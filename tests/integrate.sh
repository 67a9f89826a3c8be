#!/bin/sh
# SPDX-License-Identifier: MIT
# The core added to a build the ways a firmware team adds it, each tested with a small consumer:
# `make install PREFIX=...` and pkg-config; CMake's add_subdirectory of port/cmake; CMake's
# install and find_package; and port/cmake cross-compiled for a Cortex-M4 with its toolchain
# file (the library and the consumer's object, with no malloc or float helper referenced).
# usage: tests/integrate.sh OUTDIR
set -u
root=$(pwd -P)
rm -rf "$1"; mkdir -p "$1/app"
d=$(cd "$1" && pwd -P) # absolute: CMake's prefix path and the installed .pc want one
pass=0 fail=0
ok() { echo "ok   $1"; pass=$((pass + 1)); }
no() { echo "FAIL $1"; fail=$((fail + 1)); sed 's/^/     /' "$2" 2> /dev/null | tail -n 6; }
ver=$(awk '/^#define EP_VERSION_(MAJOR|MINOR|PATCH) / {printf "%s%s", s, $3; s="."}' envprobe.h)
want="envprobe $ver: the core and this program agree"
cat > "$d/app/consumer.c" <<'C'
#include <stdio.h>
#include "envprobe.h"
static ep_q2node nodes[EP_Q2_NODES(24)]; /* a size from the header, at compile time */
int main(void)
{
    uint32_t v = ep_version();
    if (EP_CHECK_CONFIG() != EP_OK || v != EP_VERSION || ep_q2_nodes(24) != sizeof nodes / sizeof nodes[0]) return 1;
    printf("envprobe %u.%u.%u: the core and this program agree\n", (unsigned)(v >> 16), (unsigned)(v >> 8 & 255), (unsigned)(v & 255));
    return 0;
}
C
cat > "$d/app/CMakeLists.txt" <<C
cmake_minimum_required(VERSION 3.13)
project(consumer C)
add_subdirectory("$root/port/cmake" envprobe)
add_executable(consumer consumer.c)
target_link_libraries(consumer PRIVATE envprobe::envprobe)
C
# 1. make install and pkg-config
if make --no-print-directory -s BUILD="$d/mk" PREFIX="$d/prefix" install > "$d/install.log" 2>&1 &&
   cc -std=c99 -Wall -Wextra -Werror "$d/app/consumer.c" $(PKG_CONFIG_PATH="$d/prefix/lib/pkgconfig" pkg-config --cflags --libs envprobe) -o "$d/pc" > "$d/pc.log" 2>&1 &&
   [ "$("$d/pc")" = "$want" ] && [ "$(PKG_CONFIG_PATH="$d/prefix/lib/pkgconfig" pkg-config --modversion envprobe)" = "$ver" ]; then
  ok "make install PREFIX=... and pkg-config (version $ver): a consumer builds, links and runs"
else no "make install and pkg-config" "$d/pc.log"; cat "$d/install.log" | tail -n 3; fi
# 2. CMake: add_subdirectory
if cmake -S "$d/app" -B "$d/cm" > "$d/cm.log" 2>&1 && cmake --build "$d/cm" >> "$d/cm.log" 2>&1 && [ "$("$d/cm/consumer")" = "$want" ]; then
  ok "CMake add_subdirectory(port/cmake): a consumer builds, links and runs"
else no "CMake add_subdirectory" "$d/cm.log"; fi
# 3. CMake: install, then find_package from another project
mkdir -p "$d/app2"; cp "$d/app/consumer.c" "$d/app2/"
printf 'cmake_minimum_required(VERSION 3.13)\nproject(consumer C)\nfind_package(envprobe %s REQUIRED)\nadd_executable(consumer consumer.c)\ntarget_link_libraries(consumer PRIVATE envprobe::envprobe)\n' "${ver%.*}" > "$d/app2/CMakeLists.txt"
if cmake -S port/cmake -B "$d/lib" -DCMAKE_INSTALL_PREFIX="$d/cprefix" > "$d/fp.log" 2>&1 && cmake --build "$d/lib" >> "$d/fp.log" 2>&1 &&
   cmake --install "$d/lib" >> "$d/fp.log" 2>&1 && cmake -S "$d/app2" -B "$d/cm2" -DCMAKE_PREFIX_PATH="$d/cprefix" >> "$d/fp.log" 2>&1 &&
   cmake --build "$d/cm2" >> "$d/fp.log" 2>&1 && [ "$("$d/cm2/consumer")" = "$want" ]; then
  ok "CMake install and find_package(envprobe ${ver%.*}): a consumer of the installed library builds and runs"
else no "CMake install and find_package" "$d/fp.log"; fi
# 4. cross-compiled for a Cortex-M4 with the toolchain file: the library and the consumer's object
mkdir -p "$d/app3"; cp "$d/app/consumer.c" "$d/app3/"
printf 'cmake_minimum_required(VERSION 3.13)\nproject(consumer C)\nadd_subdirectory("%s/port/cmake" envprobe)\nadd_library(consumer STATIC consumer.c)\ntarget_link_libraries(consumer PRIVATE envprobe)\n' "$root" > "$d/app3/CMakeLists.txt"
if cmake -S "$d/app3" -B "$d/m4" -DCMAKE_TOOLCHAIN_FILE="$root/port/cmake/cortex-m4.cmake" > "$d/m4.log" 2>&1 && cmake --build "$d/m4" >> "$d/m4.log" 2>&1; then
  lib=$(find "$d/m4" -name libenvprobe.a | head -n 1)
  arch=$(arm-none-eabi-readelf -A "$lib" 2>/dev/null | sed -n 's/.*Tag_CPU_name: "\(.*\)"/\1/p' | head -n 1)
  bad=$(arm-none-eabi-nm -u "$lib" | awk '{print $2}' | grep -E '^(malloc|free|calloc|realloc|__aeabi_[fd].*|__aeabi_[ui]?[il]2[fd])$')
  if [ -n "$lib" ] && [ -z "$bad" ] && { [ "$arch" = "7E-M" ] || [ "$arch" = "cortex-m4" ] || [ "$arch" = "Cortex-M4" ]; }; then
    ok "CMake with port/cmake/cortex-m4.cmake: the library and the consumer cross-build for a Cortex-M4 ($arch), no malloc or float helper referenced"
  else no "the Cortex-M4 build: CPU '$arch', references '$bad'" "$d/m4.log"; fi
else no "CMake with the Cortex-M4 toolchain file" "$d/m4.log"; fi
# the checks can fail: a consumer built with other options is refused
if cc -std=c99 -DEP_MAX_FRAMES=4 "$d/app/consumer.c" -I"$d/prefix/include" -L"$d/prefix/lib" -lenvprobe -o "$d/bad" 2> /dev/null && ! "$d/bad" > /dev/null; then
  ok "self-check: the consumer fails when built with other EP_* options than the installed core"
else no "self-check: the consumer with other options passed" /dev/null; fi
echo "integrate: $pass passed, $fail failed"
[ "$fail" = 0 ]
