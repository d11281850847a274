# The Python client's tests (client-python/tests, pytest) against the apbr-server and apbr built
# here, run by Debian's python3 (APBR_PYTHON: it carries websockets, numpy, Pillow, jsonschema
# and OpenImageIO's bindings). About a minute on 2 cores with llvmpipe.
if(NOT TARGET apbr-server OR NOT TARGET apbr)
  return()
endif()
add_test(NAME client-python
         COMMAND ${APBR_PYTHON} -m pytest -q -p no:cacheprovider ${CMAKE_SOURCE_DIR}/client-python/tests
         WORKING_DIRECTORY ${CMAKE_SOURCE_DIR}/client-python)
set_tests_properties(client-python PROPERTIES
  TIMEOUT 600
  LABELS "client-python"
  # COST: ctest -j starts the costliest tests first on a clone with no timing history, so the
  # longest test does not start last and leave a core idle at the end (CI's fresh clone).
  COST 60
  ENVIRONMENT "APBR_SERVER=$<TARGET_FILE:apbr-server>;APBR_TOOL_APBR=$<TARGET_FILE:apbr>;APBR_TEST_OUTPUT=${CMAKE_BINARY_DIR}/test-output;PYTHONDONTWRITEBYTECODE=1")
