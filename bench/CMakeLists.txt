# Benchmarks: programs that print figures (median, p99, error, bytes); nothing here asserts time.
add_executable(apbr-bench-renderers renderers_bench.cpp)
target_link_libraries(apbr-bench-renderers PRIVATE apbr::renderer CLI11::CLI11)
apbr_warnings(apbr-bench-renderers)
