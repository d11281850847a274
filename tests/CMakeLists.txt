# One GoogleTest executable per renderer component (tests/renderer/<component>/*.cpp), and the
# tool tests. Tests find the real datasets through APBR_SHARED_DATA and skip cleanly without them.
include(GoogleTest)

# Debian's python3 carries python3-zarr; a python3 earlier on PATH (pyenv) may not.
find_program(APBR_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH REQUIRED)

# What every suite shares (tests/support/test_support.cpp), compiled once.
add_library(apbr_test_support STATIC ${CMAKE_CURRENT_SOURCE_DIR}/support/test_support.cpp)
target_include_directories(apbr_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_compile_definitions(apbr_test_support PRIVATE
  APBR_SHARED_DATA="${APBR_SHARED_DATA}"
  APBR_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
  APBR_PYTHON="${APBR_PYTHON}"
  APBR_TOOL_APBR="${CMAKE_BINARY_DIR}/tools/apbr/apbr")
apbr_warnings(apbr_test_support)

function(apbr_test_suite name)
  cmake_parse_arguments(ARG "" "" "DEPS" ${ARGN})
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${name}/*.cpp)
  if(NOT sources)
    return()
  endif()
  string(REPLACE "/" "_" target "test_${name}")
  add_executable(${target} ${sources})
  target_include_directories(${target} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support
                                               ${CMAKE_SOURCE_DIR}/renderer/src)
  target_link_libraries(${target} PRIVATE ${ARG_DEPS} apbr_test_support GTest::gtest GTest::gtest_main)
  target_compile_definitions(${target} PRIVATE
    APBR_SHARED_DATA="${APBR_SHARED_DATA}"
    APBR_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    APBR_PYTHON="${APBR_PYTHON}"
    APBR_TOOL_APBR="${CMAKE_BINARY_DIR}/tools/apbr/apbr")
  apbr_warnings(${target})
  gtest_discover_tests(${target} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endfunction()

apbr_test_suite(renderer/core DEPS apbr_renderer_core)
apbr_test_suite(renderer/image DEPS apbr_renderer_image)
apbr_test_suite(renderer/store DEPS apbr_renderer_store)
apbr_test_suite(renderer/io DEPS apbr_renderer_io)
apbr_test_suite(renderer/synth DEPS apbr_renderer_synth)
apbr_test_suite(renderer/reference DEPS apbr_renderer_reference apbr_renderer_image)
apbr_test_suite(renderer/particles DEPS apbr_renderer_particles)
apbr_test_suite(renderer/cpu DEPS apbr_renderer_cpu apbr_renderer_gl apbr_renderer_reference apbr_renderer_image)
apbr_test_suite(renderer/gl DEPS apbr_renderer_gl apbr_renderer_reference apbr_renderer_image)
apbr_test_suite(renderer/adaptive DEPS apbr_renderer_adaptive apbr_renderer_particles)
apbr_test_suite(renderer/stability DEPS apbr_renderer_gl apbr_renderer_cpu apbr_renderer_reference apbr_renderer_image apbr_renderer_adaptive apbr_renderer_particles)
apbr_test_suite(protocol DEPS apbr_protocol)
apbr_test_suite(bridge DEPS apbr_bridge)
apbr_test_suite(server DEPS apbr_server)
# The server's parts without sockets or GL (the controller against a fake transport and a fake
# renderer, access control, the catalog, metrics): no Beast, seconds to run.
apbr_test_suite(server/units DEPS apbr_server_core apbr_renderer_synth)
if(TARGET test_server_units)
  target_include_directories(test_server_units PRIVATE ${CMAKE_SOURCE_DIR}/server/src)
endif()
# The fault tests (tests/server/faults_test.cpp) run apbr-server as a child process: a fault
# must not take the test process down with it.
if(TARGET test_server)
  add_dependencies(test_server apbr-server)
  target_compile_definitions(test_server PRIVATE APBR_TOOL_SERVER="$<TARGET_FILE:apbr-server>")
endif()
apbr_test_suite(tools DEPS apbr_renderer)
if(TARGET test_tools)
  add_dependencies(test_tools apbr)
endif()

add_subdirectory(deploy)
add_subdirectory(sanitizers)
if(APBR_FUZZ)
  add_subdirectory(fuzz)
endif()

# apbr-client and apbr-load (issue 7): the client library's units, and the tools against a real
# apbr-server the tests start.
apbr_test_suite(tools/client DEPS apbr_client_common nlohmann_json::nlohmann_json)
if(TARGET test_tools_client)
  add_dependencies(test_tools_client apbr apbr-server apbr-client apbr-load)
  target_compile_definitions(test_tools_client PRIVATE
    APBR_TOOL_SERVER="$<TARGET_FILE:apbr-server>"
    APBR_TOOL_CLIENT="$<TARGET_FILE:apbr-client>"
    APBR_TOOL_LOAD="$<TARGET_FILE:apbr-load>")
endif()

add_subdirectory(client-web)
add_subdirectory(client-python)
