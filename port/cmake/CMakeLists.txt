# SPDX-License-Identifier: MIT
# envprobe's core as a CMake library: add_subdirectory(path/to/envprobe/port/cmake) or
# FetchContent with SOURCE_SUBDIR port/cmake, then target_link_libraries(app PRIVATE envprobe).
# Kept under port/ so that the top level stays envprobe.c, envprobe.h and the Makefile.
# EP_* options: set them on the target (target_compile_definitions(envprobe PUBLIC ...)) so the
# core and every file that includes envprobe.h get the same values (EP_CHECK_CONFIG checks it).
cmake_minimum_required(VERSION 3.13)
get_filename_component(ENVPROBE_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/../.." ABSOLUTE)
file(STRINGS "${ENVPROBE_ROOT}/envprobe.h" ENVPROBE_V REGEX "^#define EP_VERSION_(MAJOR|MINOR|PATCH) ") # the header's version, the one source
string(REGEX REPLACE "[^0-9]+([0-9]+)[^0-9]+([0-9]+)[^0-9]+([0-9]+).*" "\\1.\\2.\\3" ENVPROBE_VERSION "${ENVPROBE_V}")
project(envprobe VERSION ${ENVPROBE_VERSION} LANGUAGES C)

add_library(envprobe STATIC "${ENVPROBE_ROOT}/envprobe.c")
add_library(envprobe::envprobe ALIAS envprobe) # the same name as find_package gives
target_include_directories(envprobe PUBLIC
    $<BUILD_INTERFACE:${ENVPROBE_ROOT}>
    $<INSTALL_INTERFACE:include>)
set_target_properties(envprobe PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF
    PUBLIC_HEADER "${ENVPROBE_ROOT}/envprobe.h")

include(GNUInstallDirs)
install(TARGETS envprobe EXPORT envprobeTargets
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    PUBLIC_HEADER DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(EXPORT envprobeTargets NAMESPACE envprobe:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/envprobe
    FILE envprobeConfig.cmake)
include(CMakePackageConfigHelpers)
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/envprobeConfigVersion.cmake"
    VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion) # before 1.0 a minor release may change the API
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/envprobeConfigVersion.cmake" DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/envprobe)
configure_file("${CMAKE_CURRENT_SOURCE_DIR}/envprobe.pc.in" "${CMAKE_CURRENT_BINARY_DIR}/envprobe.pc" @ONLY)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/envprobe.pc" DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
