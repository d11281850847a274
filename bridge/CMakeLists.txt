# The bridge (DESIGN.md 3): the only place protocol types and renderer types meet, used by the
# server and the client tools. No I/O, no Beast, no GL. The stats conversion reads the adaptive
# renderer's plain figures struct (adaptive_renderer.hpp) and calls none of its code.
file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(apbr_bridge STATIC ${sources})
target_include_directories(apbr_bridge PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(apbr_bridge PUBLIC apbr::protocol apbr_renderer_core apbr_renderer_adaptive nlohmann_json::nlohmann_json)
apbr_warnings(apbr_bridge)
add_library(apbr::bridge ALIAS apbr_bridge)
