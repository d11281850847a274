# The renderer module is one library (apbr::renderer) assembled from one static component per
# folder under src/. Components exist so that each part, and its tests, build on their own; code
# outside the renderer links apbr::renderer only.
function(apbr_renderer_component name)
  cmake_parse_arguments(ARG "" "" "DEPS" ${ARGN})
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${name}/*.cpp)
  if(NOT sources) # a component being written: CMake needs one source to make a library
    file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/${name}_empty.cpp "")
    set(sources ${CMAKE_CURRENT_BINARY_DIR}/${name}_empty.cpp)
  endif()
  add_library(apbr_renderer_${name} STATIC ${sources})
  target_include_directories(apbr_renderer_${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                                   PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
  target_link_libraries(apbr_renderer_${name} PUBLIC ${ARG_DEPS})
  set_target_properties(apbr_renderer_${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  apbr_warnings(apbr_renderer_${name})
endfunction()

apbr_renderer_component(core DEPS glm::glm nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads)
# Embed config/tf/*.json as the built-in TF presets (re-configured when a preset changes).
file(GLOB tf_presets ${CMAKE_SOURCE_DIR}/config/tf/*.json)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${tf_presets})
set(preset_entries "")
foreach(preset ${tf_presets})
  get_filename_component(preset_name ${preset} NAME_WE)
  file(READ ${preset} preset_text)
  string(APPEND preset_entries "    {\"${preset_name}\", R\"apbr_json(${preset_text})apbr_json\"},\n")
endforeach()
configure_file(${CMAKE_CURRENT_SOURCE_DIR}/src/core/presets.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/presets.cpp @ONLY)
target_sources(apbr_renderer_core PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/presets.cpp)

apbr_renderer_component(image DEPS apbr_renderer_core PkgConfig::OIIO)
apbr_renderer_component(store DEPS apbr_renderer_core PkgConfig::BLOSC)
apbr_renderer_component(adaptive DEPS apbr_renderer_store)
apbr_renderer_component(io DEPS apbr_renderer_store ZLIB::ZLIB)
target_link_libraries(apbr_renderer_io PRIVATE apbr_nifti ${HDF5_C_LIBRARIES} assimp::assimp)
target_include_directories(apbr_renderer_io SYSTEM PRIVATE ${HDF5_C_INCLUDE_DIRS})
apbr_renderer_component(synth DEPS apbr_renderer_store)
apbr_renderer_component(reference DEPS apbr_renderer_store apbr_renderer_image)
target_link_libraries(apbr_renderer_reference PRIVATE embree)

apbr_renderer_component(particles DEPS apbr_renderer_store)
# The GL back end: the only component that includes GL or EGL headers (STYLE.md habit 2).
apbr_renderer_component(gl DEPS apbr_renderer_store apbr_renderer_image apbr_renderer_particles apbr_renderer_adaptive)
# Embed renderer/src/gl/shaders/* so the back end needs no files at run time.
file(GLOB shader_files ${CMAKE_CURRENT_SOURCE_DIR}/src/gl/shaders/*)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${shader_files})
set(shader_entries "")
foreach(shader ${shader_files})
  get_filename_component(shader_name ${shader} NAME)
  file(READ ${shader} shader_text)
  string(APPEND shader_entries "    {\"${shader_name}\", R\"apbr_glsl(${shader_text})apbr_glsl\"},\n")
endforeach()
configure_file(${CMAKE_CURRENT_SOURCE_DIR}/src/gl/shader_sources.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/shader_sources.cpp @ONLY)
target_sources(apbr_renderer_gl PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/shader_sources.cpp)
target_link_libraries(apbr_renderer_gl PRIVATE PkgConfig::EPOXY PkgConfig::EGL)

add_library(apbr_renderer INTERFACE)
target_link_libraries(apbr_renderer INTERFACE apbr_renderer_core apbr_renderer_image apbr_renderer_store
                      apbr_renderer_io apbr_renderer_synth apbr_renderer_reference apbr_renderer_particles apbr_renderer_gl
                      apbr_renderer_adaptive)
add_library(apbr::renderer ALIAS apbr_renderer)
