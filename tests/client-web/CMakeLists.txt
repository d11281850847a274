# The web client's tests (client-web/test): unit tests under node's own runner, and end-to-end
# tests in Debian's chromium against the apbr-server built here, whose still frames are compared
# with `apbr render --renderer reference` (client-web/README.md). The e2e test takes about a
# minute on a 2-core VM with llvmpipe (labelled slow); without chromium its cases report skipped.
if(NOT TARGET apbr-web)
  return()
endif()
set(web ${CMAKE_SOURCE_DIR}/client-web)
file(GLOB unit_tests CONFIGURE_DEPENDS ${web}/test/unit/*.test.ts)
file(GLOB e2e_tests CONFIGURE_DEPENDS ${web}/test/e2e/*.test.ts)
find_program(APBR_CHROMIUM NAMES chromium chromium-browser)

# Strict type checking of the sources and tests (esbuild strips types without checking them).
add_test(NAME client-web.typecheck
         COMMAND ${APBR_NODE} node_modules/typescript/bin/tsc --noEmit -p .
         WORKING_DIRECTORY ${web})
set_tests_properties(client-web.typecheck PROPERTIES TIMEOUT 120 LABELS "client-web")

add_test(NAME client-web.unit
         COMMAND ${APBR_NODE} --import tsx --test --test-reporter=tap ${unit_tests}
         WORKING_DIRECTORY ${web})
set_tests_properties(client-web.unit PROPERTIES TIMEOUT 120 LABELS "client-web")

add_test(NAME client-web.e2e
         COMMAND ${APBR_NODE} --import tsx --test --test-reporter=tap ${e2e_tests}
         WORKING_DIRECTORY ${web})
set_tests_properties(client-web.e2e PROPERTIES
  TIMEOUT 600
  LABELS "client-web;slow"
  COST 90 # started first: see tests/client-python/CMakeLists.txt
  SKIP_REGULAR_EXPRESSION "# SKIP missing: "
  ENVIRONMENT "APBR_SERVER=$<TARGET_FILE:apbr-server>;APBR_TOOL_APBR=$<TARGET_FILE:apbr>;APBR_CHROMIUM=${APBR_CHROMIUM};APBR_STATIC_ROOT=${web}/dist;APBR_TEST_OUTPUT=${CMAKE_BINARY_DIR}/test-output")
