# The sanitizer suite's configuration (deploy/test.sh --asan): the LeakSanitizer suppressions
# stay limited to Mesa's and LLVM's modules.
add_test(NAME sanitizers.lsan_suppressions_are_narrow
         COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/check_suppressions.py
                 ${CMAKE_CURRENT_SOURCE_DIR}/lsan.supp ${CMAKE_SOURCE_DIR}/deploy/test.sh)
