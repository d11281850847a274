# The remote rendering service (DESIGN.md 3): Boost.Beast HTTP + WebSocket on one port, sessions,
# the render worker, frame encoding. Beast is header-only and slow to compile, so all of it lives
# in one translation unit (src/server.cpp); the rest never includes it.
find_package(Boost 1.74 REQUIRED COMPONENTS system)
pkg_check_modules(TURBOJPEG REQUIRED IMPORTED_TARGET libturbojpeg)
# TLS in the server (tls_cert_file): Beast's ssl_stream over Asio's OpenSSL binding.
find_package(OpenSSL 3 REQUIRED)

# Protocol <-> renderer types, for the server and the client tools (no Beast, no GL).
add_library(apbr_translate STATIC src/translate.cpp)
target_include_directories(apbr_translate PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(apbr_translate PUBLIC apbr::protocol apbr_renderer_core nlohmann_json::nlohmann_json)
apbr_warnings(apbr_translate)

add_library(apbr_server STATIC src/config.cpp src/frame_encoding.cpp src/render_worker.cpp src/server.cpp)
target_include_directories(apbr_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                       PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
# OpenSSL is public: the server's tests speak HTTPS and WSS to it with Asio's binding too.
target_link_libraries(apbr_server PUBLIC apbr_translate apbr::protocol apbr::renderer Boost::system Threads::Threads
                                         PkgConfig::TURBOJPEG PkgConfig::OIIO spdlog::spdlog nlohmann_json::nlohmann_json
                                         OpenSSL::SSL OpenSSL::Crypto)
# The static files the server serves when the configuration names none: the web client that
# client-web/CMakeLists.txt bundles into client-web/dist (built after configuration, so no EXISTS test).
set(APBR_DEFAULT_STATIC_ROOT ${CMAKE_SOURCE_DIR}/client-web/dist)
target_compile_definitions(apbr_server PRIVATE APBR_DEFAULT_STATIC_ROOT="${APBR_DEFAULT_STATIC_ROOT}"
                                               APBR_VERSION="${PROJECT_VERSION}")
apbr_warnings(apbr_server)

add_executable(apbr-server main.cpp)
target_link_libraries(apbr-server PRIVATE apbr_server CLI11::CLI11)
apbr_warnings(apbr-server)
