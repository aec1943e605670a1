cmake_minimum_required(VERSION 3.18)
project(voxeld VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(VOXELD_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(VOXELD_WERROR "Treat warnings as errors" ON)
option(VOXELD_BUILD_TESTS "Build the tests" ON)
option(VOXELD_BUILD_BENCH "Build the benchmarks" ON)
# libFuzzer targets of the parsers (tests/fuzz), under ASan + UBSan; needs clang (scripts/fuzz.sh configures it).
option(VOXELD_FUZZ "Build the libFuzzer targets (clang only)" OFF)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  # Paths under the checkout hashed as relative ones and the build directory left out of the hash, so a fresh
  # clone in another folder (CI's) and another build directory reuse what this one compiled.
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CMAKE_COMMAND} -E env CCACHE_BASEDIR=${PROJECT_SOURCE_DIR} CCACHE_NOHASHDIR=1
                                  ${CCACHE_PROGRAM})
endif()

# Warnings for our own targets only; third-party headers come in as SYSTEM includes.
add_library(voxeld_warnings INTERFACE)
target_compile_options(voxeld_warnings INTERFACE -Wall -Wextra -Wpedantic -Wnon-virtual-dtor -Wcast-align)
if(VOXELD_WERROR)
  target_compile_options(voxeld_warnings INTERFACE -Werror)
endif()

if(VOXELD_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(VOXELD_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "VOXELD_FUZZ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++-14")
  endif()
  # Every library the targets reach is built with coverage for the fuzzer and with both sanitizers.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Threads REQUIRED)
find_package(OpenMP REQUIRED)
find_package(nlohmann_json 3.2 REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
# PCL through pkg-config: its CMake package drags in all of VTK (and breaks on Debian's VTK/MPI targets), while
# voxeld only needs pcl_io's PCD and PLY readers, pcl_sample_consensus's RANSAC (the ground of a real scan) and
# pcl_registration's ICP with pcl_filters' voxel grid (the ego-motion between scans of a drive).
find_package(PkgConfig REQUIRED)
pkg_check_modules(PCL_IO REQUIRED IMPORTED_TARGET pcl_io)
pkg_check_modules(PCL_SAC REQUIRED IMPORTED_TARGET pcl_sample_consensus)
pkg_check_modules(PCL_REGISTRATION REQUIRED IMPORTED_TARGET pcl_registration pcl_filters)
# cpp-httplib: Debian ships it compiled (libcpp-httplib.so), so its header is declarations only.
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)
find_package(CLI11 REQUIRED)
find_package(SQLite3 REQUIRED)
# libpq: the job store shared by server replicas (--jobs-db postgresql://...), PostgreSQL's own C client.
find_package(PostgreSQL REQUIRED)
find_package(ZLIB REQUIRED)
find_package(yaml-cpp REQUIRED)
# LibTorch (Debian's libtorch-dev is the CPU build; a CUDA LibTorch works the same through Torch_DIR).
find_package(Torch REQUIRED)

add_subdirectory(model)
add_subdirectory(server)
add_subdirectory(client)

if(VOXELD_FUZZ)
  add_subdirectory(tests/fuzz)
elseif(VOXELD_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
