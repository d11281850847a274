# What apbr-client and apbr-load share: client scripts and scripted WebSocket sessions (Beast:
# session.cpp, and http_client.cpp for HTTP and the /metrics sampler), statistics and the frame
# CSV, bad messages for soak runs.
find_package(Boost 1.74 REQUIRED COMPONENTS system)
add_library(apbr_client_common STATIC src/http_client.cpp src/malformed.cpp src/script.cpp src/session.cpp
                                      src/statistics.cpp)
target_include_directories(apbr_client_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(apbr_client_common PUBLIC apbr_bridge apbr::protocol apbr_renderer_core apbr_renderer_image
                                         Boost::system Threads::Threads nlohmann_json::nlohmann_json)
apbr_warnings(apbr_client_common)
