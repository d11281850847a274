add_subdirectory(apbr)
