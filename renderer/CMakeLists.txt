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

# Compiles the files matching `pattern` into `target` as a table of {name, raw string literal}
# entries: `variable` is substituted into `template` (configure_file @ONLY), the key is the file
# name component `part` (NAME or NAME_WE), `delimiter` the raw-string delimiter. CMake
# re-configures when an embedded file changes.
function(apbr_embed_files target pattern part delimiter variable template output)
  file(GLOB files ${pattern})
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${files})
  set(${variable} "")
  foreach(file ${files})
    get_filename_component(key ${file} ${part})
    file(READ ${file} text)
    string(APPEND ${variable} "    {\"${key}\", R\"${delimiter}(${text})${delimiter}\"},\n")
  endforeach()
  configure_file(${template} ${CMAKE_CURRENT_BINARY_DIR}/${output} @ONLY)
  target_sources(${target} PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/${output})
endfunction()

apbr_renderer_component(core DEPS glm::glm nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads)
# Embed config/tf/*.json as the built-in TF presets.
apbr_embed_files(apbr_renderer_core "${CMAKE_SOURCE_DIR}/config/tf/*.json" NAME_WE apbr_json preset_entries
                 ${CMAKE_CURRENT_SOURCE_DIR}/src/core/presets.cpp.in presets.cpp)

apbr_renderer_component(image DEPS apbr_renderer_core PkgConfig::OIIO)
apbr_renderer_component(store DEPS apbr_renderer_core PkgConfig::BLOSC PkgConfig::DEFLATE)
# The renderer interface's shared request checks and names (renderer.hpp): every back end and
# the adaptive controller link it.
apbr_renderer_component(frame DEPS apbr_renderer_store)
apbr_renderer_component(io DEPS apbr_renderer_store ZLIB::ZLIB)
target_link_libraries(apbr_renderer_io PRIVATE apbr_nifti ${HDF5_C_LIBRARIES} assimp::assimp)
target_include_directories(apbr_renderer_io SYSTEM PRIVATE ${HDF5_C_INCLUDE_DIRS})
apbr_renderer_component(synth DEPS apbr_renderer_store)
apbr_renderer_component(reference DEPS apbr_renderer_store apbr_renderer_image apbr_renderer_frame)
target_link_libraries(apbr_renderer_reference PRIVATE embree)

# The CPU particle generator (cell ranges vectorised through Highway).
find_package(HWY REQUIRED)
apbr_renderer_component(particles DEPS apbr_renderer_store hwy::hwy)
# The SIMD normals equal the scalar ones bit for bit: no multiply-adds fused by the compiler.
set_source_files_properties(src/particles/cell_normals.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
# The adaptive controller (APBR's decisions and frame loop, its background threads), GL-free: it
# drives a back end through ProgressiveBackend (src/adaptive/progressive_backend.hpp).
apbr_renderer_component(adaptive DEPS apbr_renderer_store apbr_renderer_image apbr_renderer_frame apbr_renderer_particles)
# The CPU back end (threads through oneTBB, SIMD through Highway); reuses the reference's Embree
# mesh scene and the particle generator.
find_package(TBB REQUIRED)
apbr_renderer_component(cpu DEPS apbr_renderer_frame apbr_renderer_reference apbr_renderer_particles apbr_renderer_adaptive
                        TBB::tbb hwy::hwy)
# The SIMD splat gives the scalar splat's fragments bit for bit: no multiply-adds fused by the
# compiler in its AVX2 / AVX-512 targets (the scalar code, built for baseline x86-64, has none).
set_source_files_properties(src/cpu/opbr_projector_simd.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
# The GL back end: the only component that includes GL or EGL headers (STYLE.md habit 2).
apbr_renderer_component(gl DEPS apbr_renderer_store apbr_renderer_image apbr_renderer_frame apbr_renderer_particles
                        apbr_renderer_adaptive)
# Embed renderer/src/gl/shaders/* so the back end needs no files at run time.
apbr_embed_files(apbr_renderer_gl "${CMAKE_CURRENT_SOURCE_DIR}/src/gl/shaders/*" NAME apbr_glsl shader_entries
                 ${CMAKE_CURRENT_SOURCE_DIR}/src/gl/shader_sources.cpp.in shader_sources.cpp)
target_link_libraries(apbr_renderer_gl PRIVATE PkgConfig::EPOXY PkgConfig::EGL)

add_library(apbr_renderer INTERFACE)
target_link_libraries(apbr_renderer INTERFACE apbr_renderer_core apbr_renderer_image apbr_renderer_store
                      apbr_renderer_frame apbr_renderer_io apbr_renderer_synth apbr_renderer_reference apbr_renderer_particles apbr_renderer_gl apbr_renderer_cpu
                      apbr_renderer_adaptive)
add_library(apbr::renderer ALIAS apbr_renderer)
