# libFuzzer targets (APBR_FUZZ=ON, clang only; tests/fuzz/run.sh builds and runs them). Each is
# fuzz_<name> from <name>_fuzz.cpp, with its seed corpus in corpus/<name>/. The libraries they
# link are built with coverage instrumentation by the top-level APBR_FUZZ flags.
set(apbr_fuzz_targets)
function(apbr_fuzz_target name)
  cmake_parse_arguments(ARG "" "" "DEPS" ${ARGN})
  add_executable(fuzz_${name} ${name}_fuzz.cpp)
  target_include_directories(fuzz_${name} PRIVATE ${CMAKE_SOURCE_DIR}/renderer/src)
  target_link_libraries(fuzz_${name} PRIVATE ${ARG_DEPS})
  target_compile_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  apbr_warnings(fuzz_${name})
  set(apbr_fuzz_targets ${apbr_fuzz_targets} fuzz_${name} PARENT_SCOPE)
endfunction()

apbr_fuzz_target(protocol DEPS apbr_protocol)
apbr_fuzz_target(transfer_function DEPS apbr_renderer_core)
apbr_fuzz_target(camera DEPS apbr_renderer_core)
apbr_fuzz_target(zarray DEPS apbr_renderer_store)
apbr_fuzz_target(zattrs DEPS apbr_renderer_store)
apbr_fuzz_target(nrrd DEPS apbr_renderer_io)
apbr_fuzz_target(nifti DEPS apbr_renderer_io)

add_custom_target(apbr_fuzzers DEPENDS ${apbr_fuzz_targets})

# Every target replays its committed corpus once (no mutation): a regression test that the seeds,
# and any crash input added to a corpus after a fix, still pass.
foreach(target ${apbr_fuzz_targets})
  string(REGEX REPLACE "^fuzz_" "" name ${target})
  add_test(NAME fuzz.${name}.corpus
           COMMAND ${target} -runs=0 ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  # Scratch files (fuzz_support.hpp) in the build tree, not the system's /tmp.
  set_tests_properties(fuzz.${name}.corpus PROPERTIES ENVIRONMENT TMPDIR=${CMAKE_CURRENT_BINARY_DIR})
endforeach()
