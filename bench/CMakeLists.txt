# The soak script's run needs only the server and the tools, so it is registered even where the
# benchmark programs are not built (the sanitizer build of CI, which runs it under ASan).
# The soak script's short run (issue 9; about 20 s here): 4 sessions for 15 s with 2 bad
# messages a second each. Only the exit status is asserted: the server lived, every bad message
# got its expected error, no other error, every session kept rendering, the budget held.
if(APBR_BUILD_TESTS)
  add_test(NAME soak_quick
           COMMAND ${CMAKE_SOURCE_DIR}/bench/soak.sh --sessions 4 --duration 15 --malformed-rate 2 --sample 2
                   --build ${CMAKE_BINARY_DIR} --out ${CMAKE_BINARY_DIR}/bench-results/soak-quick
                   --work ${CMAKE_BINARY_DIR}/bench-results/soak-work)
  set_tests_properties(soak_quick PROPERTIES LABELS "bench" TIMEOUT 300 COST 40) # COST: tests/client-python
endif()

if(NOT APBR_BUILD_BENCH)
  return()
endif()

# Benchmarks: programs that print figures (median, p99, error, bytes); nothing here asserts time.
add_executable(apbr-bench-renderers renderers_bench.cpp)
target_link_libraries(apbr-bench-renderers PRIVATE apbr::renderer CLI11::CLI11)
apbr_warnings(apbr-bench-renderers)

find_package(benchmark REQUIRED)
add_executable(apbr-bench-micro micro_bench.cpp)
target_include_directories(apbr-bench-micro PRIVATE ${CMAKE_SOURCE_DIR}/renderer/src)
target_link_libraries(apbr-bench-micro PRIVATE apbr::renderer benchmark::benchmark)
apbr_warnings(apbr-bench-micro)

# The run-time-against-error suite's program (bench/suite.sh drives it; the smoke test is below).
add_executable(apbr-bench-error-time error_time_bench.cpp)
target_link_libraries(apbr-bench-error-time PRIVATE apbr::renderer CLI11::CLI11)
apbr_warnings(apbr-bench-error-time)

# Camera -> frame latency of the server over loopback, with an in-process server.
add_executable(apbr-bench-server-latency server_latency_bench.cpp)
target_link_libraries(apbr-bench-server-latency PRIVATE apbr_server CLI11::CLI11)
apbr_warnings(apbr-bench-server-latency)

# APBR switching (issue 4): O->I and I->O latency, cached zooms, playback with prefetch.
add_executable(apbr-bench-switch switch_bench.cpp)
target_link_libraries(apbr-bench-switch PRIVATE apbr::renderer CLI11::CLI11)
apbr_warnings(apbr-bench-switch)

# The run-time-against-error suite's smoke run (about 40 s on a 2-core llvmpipe machine, so
# labelled slow): the quick mode's CSV files, summary.md and plots exist and are well-formed.
# Timings are not looked at.
if(APBR_BUILD_TESTS)
  add_test(NAME bench_suite_quick
           COMMAND ${CMAKE_SOURCE_DIR}/bench/suite.sh --quick --check --build ${CMAKE_BINARY_DIR}
                   --out ${CMAKE_BINARY_DIR}/bench-results/ctest-quick --data "${APBR_SHARED_DATA}")
  set_tests_properties(bench_suite_quick PROPERTIES LABELS "bench;slow" TIMEOUT 600 COST 80
                       ENVIRONMENT "APBR_BENCH_WORK=${CMAKE_BINARY_DIR}/bench-results/ctest-work")
endif()

# The CPU back end on ch2 against the reference (issue 14); bench/peer_vtk.sh compares VTK's
# CPU ray caster on the same view.
add_executable(apbr-bench-cpu cpu_bench.cpp)
target_link_libraries(apbr-bench-cpu PRIVATE apbr_renderer_cpu apbr_renderer_io CLI11::CLI11 nlohmann_json::nlohmann_json)
apbr_warnings(apbr-bench-cpu)
