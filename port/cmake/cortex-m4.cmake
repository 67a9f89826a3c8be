# SPDX-License-Identifier: MIT
# A CMake toolchain file for a Cortex-M4 with Debian's arm-none-eabi-gcc:
#   cmake -DCMAKE_TOOLCHAIN_FILE=path/to/envprobe/port/cmake/cortex-m4.cmake ...
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY) # no startup code or linker script for a test program
set(CMAKE_C_FLAGS_INIT "-mcpu=cortex-m4 -mthumb -mfloat-abi=soft")
