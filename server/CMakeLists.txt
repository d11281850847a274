# The remote rendering service (DESIGN.md 3): Boost.Beast HTTP + WebSocket on one port, sessions,
# the render worker, frame encoding. Two libraries: apbr_server_core holds everything that needs
# no Beast (the session controller, the catalog, access control, metrics, the render worker), so
# that it compiles quickly and its unit tests run without sockets; apbr_server adds the
# transport (listener, HTTP session, WebSocket session), the only files that include Beast.
find_package(Boost 1.74 REQUIRED COMPONENTS system)
pkg_check_modules(TURBOJPEG REQUIRED IMPORTED_TARGET libturbojpeg)
# TLS in the server (tls_cert_file): Beast's ssl_stream over Asio's OpenSSL binding.
find_package(OpenSSL 3 REQUIRED)

# The static files the server serves when the configuration names none: the web client that
# client-web/CMakeLists.txt bundles into client-web/dist (built after configuration, so no EXISTS test).
set(APBR_DEFAULT_STATIC_ROOT ${CMAKE_SOURCE_DIR}/client-web/dist)

set(transport_sources src/listener.cpp src/http_session.cpp src/websocket_session.cpp src/server.cpp)
file(GLOB core_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
foreach(source ${transport_sources})
  list(REMOVE_ITEM core_sources ${CMAKE_CURRENT_SOURCE_DIR}/${source})
endforeach()

add_library(apbr_server_core STATIC ${core_sources})
target_include_directories(apbr_server_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                            PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(apbr_server_core PUBLIC apbr_bridge apbr::protocol apbr::renderer Threads::Threads
                                              PkgConfig::TURBOJPEG PkgConfig::OIIO spdlog::spdlog nlohmann_json::nlohmann_json)
target_compile_definitions(apbr_server_core PRIVATE APBR_DEFAULT_STATIC_ROOT="${APBR_DEFAULT_STATIC_ROOT}"
                                                    APBR_VERSION="${PROJECT_VERSION}")
apbr_warnings(apbr_server_core)

add_library(apbr_server STATIC ${transport_sources})
target_include_directories(apbr_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                       PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
# OpenSSL is public: the server's tests speak HTTPS and WSS to it with Asio's binding too.
target_link_libraries(apbr_server PUBLIC apbr_server_core Boost::system OpenSSL::SSL OpenSSL::Crypto)
target_compile_definitions(apbr_server PRIVATE APBR_VERSION="${PROJECT_VERSION}")
apbr_warnings(apbr_server)

add_executable(apbr-server main.cpp)
target_link_libraries(apbr-server PRIVATE apbr_server CLI11::CLI11)
apbr_warnings(apbr-server)
