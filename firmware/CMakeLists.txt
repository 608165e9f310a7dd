# Disc MCU firmware: the portable core, its host tests and fuzz targets.
# Ports and drivers come in as further subdirectories (add_subdirectory below).
#
#   cmake -S firmware -B firmware/build/host && cmake --build firmware/build/host && ctest --test-dir firmware/build/host
cmake_minimum_required(VERSION 3.20)
project(rig_firmware LANGUAGES C)

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Debug CACHE STRING "Build type" FORCE)
endif()

if(CMAKE_CROSSCOMPILING)
  set(_rig_host OFF)
else()
  set(_rig_host ON)
endif()
option(RIG_BUILD_TESTS "Build the host unit tests and register them with CTest" ${_rig_host})
option(RIG_SANITIZE "Build everything with AddressSanitizer and UndefinedBehaviorSanitizer (host only)" ${_rig_host})
option(RIG_BUILD_FUZZ "Build the libFuzzer targets (only when clang with libFuzzer is found)" ${_rig_host})
set(RIG_FUZZ_SECONDS 5 CACHE STRING "Seconds each fuzz target runs as a CTest test")
set(RIG_VECTORS_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../protocol/vectors" CACHE PATH
    "The golden protocol vectors (protocol/vectors)")

# Every firmware target links this: the developers' guide warning set.
add_library(rig_warnings INTERFACE)
target_compile_options(rig_warnings INTERFACE -Wall -Wextra -Werror -pedantic)

if(RIG_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

if(RIG_BUILD_TESTS OR RIG_BUILD_FUZZ)
  enable_testing()
endif()

add_subdirectory(core)

if(RIG_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(RIG_BUILD_FUZZ)
  add_subdirectory(fuzz)
endif()
