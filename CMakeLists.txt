cmake_minimum_required(VERSION 3.25)
project(apbr VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(APBR_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(APBR_BUILD_TESTS "Build the tests" ON)
option(APBR_BUILD_BENCH "Build the benchmark programs (bench/) and their smoke test" ON)
option(APBR_FUZZ "Build the libFuzzer targets of tests/fuzz (clang only; tests/fuzz/run.sh)" OFF)

find_package(Threads REQUIRED)
find_package(ZLIB REQUIRED)
find_package(glm REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(spdlog REQUIRED)
# Debian 12's NIFTIConfig.cmake points at /usr/lib instead of the multiarch directory, so
# niftilib is found by hand.
find_path(NIFTI_INCLUDE_DIR nifti1_io.h PATH_SUFFIXES nifti REQUIRED)
find_library(NIFTI_IO_LIBRARY niftiio REQUIRED)
find_library(NIFTI_ZNZ_LIBRARY znz REQUIRED)
add_library(apbr_nifti INTERFACE)
target_include_directories(apbr_nifti SYSTEM INTERFACE ${NIFTI_INCLUDE_DIR})
target_link_libraries(apbr_nifti INTERFACE ${NIFTI_IO_LIBRARY} ${NIFTI_ZNZ_LIBRARY} ZLIB::ZLIB m)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(assimp REQUIRED)
find_package(embree 3 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(BLOSC REQUIRED IMPORTED_TARGET blosc)
pkg_check_modules(DEFLATE REQUIRED IMPORTED_TARGET libdeflate) # its CRC-32 uses PCLMUL: 5x zlib's
# Debian 12's OpenImageIOConfig.cmake names /usr/include/opencv4, which exists only with OpenCV's
# -dev package; its pkg-config file is correct.
pkg_check_modules(EPOXY REQUIRED IMPORTED_TARGET epoxy)
pkg_check_modules(EGL REQUIRED IMPORTED_TARGET egl)
pkg_check_modules(OIIO REQUIRED IMPORTED_TARGET OpenImageIO)

if(APBR_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "APBR_FUZZ needs clang (libFuzzer): configure with -DCMAKE_CXX_COMPILER=clang++")
  endif()
  # Coverage feedback for libFuzzer in every library; ASan and UBSan turn silent memory errors and
  # undefined arithmetic into findings. The fuzz targets themselves add -fsanitize=fuzzer (main).
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(APBR_SANITIZE)
  # -g1 (line tables only): a report's stack still names file and line, while the full debug
  # information of Beast's templates (over 100 MB per object of the server's WebSocket code) is
  # neither written nor linked. -O0 stays: measured on 2 cores (2026-12-21), -O1 made the
  # sanitizer build 6 minutes longer and its tests only 3 minutes shorter.
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined -g1)
  add_link_options(-fsanitize=address,undefined)
endif()

# Warnings as errors on our own targets only (third-party headers are included as SYSTEM). The
# release build (the README's test command) is where warnings fail the build; the sanitizer
# build shows them but goes on, since GCC 12's flow warnings are unreliable on instrumented code
# (false -Wmaybe-uninitialized inside Beast, for one) and the same code is checked without it.
function(apbr_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor
                                           -Wno-missing-field-initializers)
  if(NOT APBR_SANITIZE)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
  # GCC 12 reports -Wrestrict falsely on "literal" + std::string at -O2/-O3 (GCC bug 105329).
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
    target_compile_options(${target} PRIVATE -Wno-restrict)
  endif()
endfunction()

enable_testing()
set(APBR_SHARED_DATA "${CMAKE_SOURCE_DIR}/../shared/data" CACHE PATH "Real datasets used by tests")

add_subdirectory(protocol)
add_subdirectory(renderer)
add_subdirectory(bridge)
add_subdirectory(server)
add_subdirectory(tools)
add_subdirectory(bench)
add_subdirectory(client-web)
if(APBR_BUILD_TESTS)
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
