file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(apbr ${sources})
target_link_libraries(apbr PRIVATE apbr::renderer CLI11::CLI11)
apbr_warnings(apbr)
