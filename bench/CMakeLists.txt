# Benchmarks: programs that print figures (median, p99, error, bytes); nothing here asserts time.
add_executable(apbr-bench-renderers renderers_bench.cpp)
target_link_libraries(apbr-bench-renderers PRIVATE apbr::renderer CLI11::CLI11)
apbr_warnings(apbr-bench-renderers)

find_package(benchmark REQUIRED)
add_executable(apbr-bench-micro micro_bench.cpp)
target_include_directories(apbr-bench-micro PRIVATE ${CMAKE_SOURCE_DIR}/renderer/src)
target_link_libraries(apbr-bench-micro PRIVATE apbr::renderer benchmark::benchmark)
apbr_warnings(apbr-bench-micro)
