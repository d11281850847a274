add_subdirectory(apbr)
add_subdirectory(client-common)
add_subdirectory(apbr-client)
add_subdirectory(apbr-load)
