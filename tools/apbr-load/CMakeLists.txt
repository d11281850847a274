add_executable(apbr-load main.cpp)
# apbr_embed_files is the renderer's (renderer/CMakeLists.txt): the TF presets are built in the same way.
apbr_embed_files(apbr-load "${CMAKE_SOURCE_DIR}/config/scripts/load-*.json" NAME_WE apbr_script script_entries
                 ${CMAKE_CURRENT_SOURCE_DIR}/default_scripts.cpp.in default_scripts.cpp)
target_include_directories(apbr-load PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(apbr-load PRIVATE apbr_client_common CLI11::CLI11)
apbr_warnings(apbr-load)
