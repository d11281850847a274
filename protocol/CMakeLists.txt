# The protocol module: message types, JSON form, validation. Depends on the JSON library only.
file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
if(sources)
  add_library(apbr_protocol STATIC ${sources})
  target_include_directories(apbr_protocol PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(apbr_protocol PUBLIC nlohmann_json::nlohmann_json)
  apbr_warnings(apbr_protocol)
  add_library(apbr::protocol ALIAS apbr_protocol)
endif()
