add_executable(apbr-client main.cpp)
target_link_libraries(apbr-client PRIVATE apbr_client_common CLI11::CLI11)
apbr_warnings(apbr-client)
