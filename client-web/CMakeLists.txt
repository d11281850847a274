# The browser client (issue 6): TypeScript bundled by esbuild into client-web/dist, which the
# server serves. Built by default when node and npm are found. `npm ci` runs when node_modules is
# missing or package-lock.json changed (npm writes node_modules/.package-lock.json on install).
option(APBR_WEB_CLIENT "Build the browser client (needs node, npm, and the npm registry for the first npm ci)" ON)
if(NOT APBR_WEB_CLIENT)
  return()
endif()
find_program(APBR_NODE NAMES node nodejs)
find_program(APBR_NPM npm)
if(NOT APBR_NODE OR NOT APBR_NPM)
  if("$ENV{APBR_REQUIRE_ALL}" STREQUAL "1")
    message(FATAL_ERROR "client-web: node or npm not found, and APBR_REQUIRE_ALL=1 requires the web client and its tests")
  endif()
  message(STATUS "client-web: node or npm not found (deploy/install-deps.sh installs them): the web client is not built")
  return()
endif()

set(web ${CMAKE_CURRENT_SOURCE_DIR})
set(installed ${web}/node_modules/.package-lock.json)
add_custom_command(OUTPUT ${installed}
  COMMAND ${APBR_NPM} ci --no-audit --no-fund --loglevel=error
  # npm ci can leave an older timestamp when the lock did not change what it installs.
  COMMAND ${CMAKE_COMMAND} -E touch ${installed}
  DEPENDS ${web}/package.json ${web}/package-lock.json
  WORKING_DIRECTORY ${web}
  COMMENT "client-web: npm ci"
  VERBATIM)

file(GLOB_RECURSE web_sources CONFIGURE_DEPENDS ${web}/src/*.ts ${web}/static/*)
file(GLOB tf_presets CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/config/tf/*.json)
set(bundle ${web}/dist/index.html ${web}/dist/app.js ${web}/dist/frame-worker.js)
add_custom_command(OUTPUT ${bundle}
  COMMAND ${APBR_NODE} build.mjs
  DEPENDS ${installed} ${web}/build.mjs ${web_sources} ${tf_presets}
  WORKING_DIRECTORY ${web}
  COMMENT "client-web: bundling into client-web/dist"
  VERBATIM)
add_custom_target(apbr-web ALL DEPENDS ${bundle})
