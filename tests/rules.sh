#!/bin/sh
# SPDX-License-Identifier: MIT
# The core's rules, checked: strict C99 without warnings, no floating point at all
# (-mgeneral-regs-only), and a soft-float Cortex-M build that needs no malloc/free and no
# __aeabi_* float helper. Each check is shown to be able to fail on a file that breaks it.
# usage: tests/rules.sh OUTDIR
set -u
out=${1:-build/rules}
mkdir -p "$out"
pass=0 fail=0
ok() { echo "ok   $1"; pass=$((pass + 1)); }
bad() { echo "FAIL $1"; fail=$((fail + 1)); }

# the symbols a soft-float build would pull in for float arithmetic, or the allocator
forbidden='^(malloc|free|calloc|realloc|__aeabi_([fd](add|sub|rsub|mul|div|cmp|cmpeq|cmplt|cmple|cmpge|cmpgt|cmpun|neg|2iz|2uiz|2lz|2ulz|2d|2f)|[ui]?[il]2[fd]|ul2[fd]|cf.*|cd.*)|__.*[sd]f[23]?|__float.*|__fix.*|__extend.*|__trunc.*)$'
undefined_forbidden() { arm-none-eabi-nm -u "$1" | awk '{print $2}' | grep -E "$forbidden"; }

if gcc -std=c99 -Wall -Wextra -Werror -pedantic -c envprobe.c -o "$out/host.o" 2>"$out/host.err"; then ok "gcc -std=c99 -Wall -Wextra -Werror -pedantic: no warnings"; else bad "strict C99 build"; cat "$out/host.err"; fi
if gcc -std=c99 -Wall -Wextra -Werror -pedantic -mgeneral-regs-only -c envprobe.c -o "$out/gro.o" 2>"$out/gro.err"; then ok "gcc -mgeneral-regs-only: no floating point"; else bad "-mgeneral-regs-only build"; cat "$out/gro.err"; fi
if clang -std=c99 -Wall -Wextra -Werror -pedantic -c envprobe.c -o "$out/clang.o" 2>"$out/clang.err"; then ok "clang -std=c99 -Wall -Wextra -Werror -pedantic: no warnings"; else bad "clang strict build"; cat "$out/clang.err"; fi
for cpu in cortex-m0 cortex-m3; do
  if arm-none-eabi-gcc -std=c99 -Wall -Wextra -Werror -pedantic -mcpu=$cpu -mthumb -mfloat-abi=soft -Os -c envprobe.c -o "$out/$cpu.o" 2>"$out/$cpu.err"; then
    hits=$(undefined_forbidden "$out/$cpu.o")
    if [ -z "$hits" ]; then ok "$cpu soft-float: no malloc/free, no float helpers ($(arm-none-eabi-nm -u "$out/$cpu.o" | awk '{print $2}' | tr '\n' ' '))"; else bad "$cpu references: $hits"; fi
  else bad "$cpu build"; cat "$out/$cpu.err"; fi
done
# no mutable static state in the core (reentrant, and every buffer the caller's): no .data, no .bss
db=$(arm-none-eabi-size "$out/cortex-m3.o" | awk 'NR == 2 {print $2 + $3}')
if [ "$db" = 0 ]; then ok "the core has no .data or .bss (no hidden state)"; else bad "the core has $db bytes of .data/.bss"; fi
# the core includes nothing beyond its header, <stdint.h>, <stddef.h> and <string.h>
inc=$(grep -hE '^[[:space:]]*#[[:space:]]*include' envprobe.c envprobe.h | grep -vE '<(stdint|stddef|string)\.h>|"envprobe\.h"')
if [ -z "$inc" ]; then ok "the core includes only stdint.h, stddef.h and string.h"; else bad "the core includes: $inc"; fi
# the port's layers: the device (port/linux) and the simulated camera (port/sim) include neither
# each other nor the tools (port/tools), only port/camera.h between them, which includes none
root=$(pwd -P)
resolve() { realpath -m "$1"; } # a path with its ../ and ./ taken out, whether it exists or not
includes() { # "x" includes, and <x> ones that start with a dot (the others are the system's)
  sed -n -e 's/^[[:space:]]*#[[:space:]]*include[[:space:]]*"\([^"]*\)".*/\1/p' -e 's/^[[:space:]]*#[[:space:]]*include[[:space:]]*<\(\.[^>]*\)>.*/\1/p' "$1"
}
layers() { # DIR [OWN]: the includes of DIR's files that resolve into port/ outside OWN (DIR) and camera.h
  own=$(resolve "${2:-$1}") n=0
  for f in "$1"/*.[ch]; do
    [ -e "$f" ] || continue
    n=$((n + 1))
    for inc in $(includes "$f"); do
      r=$(resolve "$(dirname "$f")/$inc")
      case "$r" in "$own"/*|"$root/port/camera.h") ;; "$root"/port/*) echo "$f includes $inc";; esac
    done
  done
  [ $n -gt 0 ] || echo "$1: no source files to check"
}
for d in port/linux port/sim; do
  hits=$(layers $d)
  if [ -z "$hits" ]; then ok "$d includes no other layer of port/ (only ../camera.h)"; else bad "$d reaches into another layer: $hits"; fi
done
hits=$(for inc in $(includes port/camera.h); do r=$(resolve "port/$inc"); case "$r" in "$root"/port/*) echo "$inc";; esac; done)
if [ -z "$hits" ]; then ok "port/camera.h includes nothing of port/"; else bad "port/camera.h includes $hits"; fi

# the checks themselves can fail: a float and a malloc are caught
printf 'float f(float a, float b) { return a * b; }\n' > "$out/neg_float.c"
printf '#include <stdlib.h>\nvoid *g(void) { return malloc(4); }\n' > "$out/neg_malloc.c"
if ! gcc -mgeneral-regs-only -c "$out/neg_float.c" -o "$out/neg1.o" 2>/dev/null; then ok "self-check: -mgeneral-regs-only rejects a float"; else bad "self-check: -mgeneral-regs-only accepted a float"; fi
arm-none-eabi-gcc -mcpu=cortex-m0 -mthumb -Os -c "$out/neg_float.c" -o "$out/neg2.o" && arm-none-eabi-gcc -mcpu=cortex-m0 -mthumb -Os -c "$out/neg_malloc.c" -o "$out/neg3.o"
if [ -n "$(undefined_forbidden "$out/neg2.o")" ] && [ -n "$(undefined_forbidden "$out/neg3.o")" ]; then ok "self-check: nm catches __aeabi_fmul and malloc"; else bad "self-check: nm missed a float helper or malloc"; fi
caught=0 real_root=$root
root=$(resolve "$out/fake") # a tree of its own: port/linux with one file
rm -rf "$root"; mkdir -p "$root/port/linux"
for inc in '"../sim/camera.h"' '"../linux/../tools/tools.h"' '"../../port/tools/tools.h"' '"./../sim/device.h"' '<../tools/tools.h>'; do
  printf '#include %s\n#include "../camera.h"\n#include <stdio.h>\n' "$inc" > "$root/port/linux/x.c"
  [ -n "$(layers "$root/port/linux")" ] && caught=$((caught + 1))
done
printf '#include "../camera.h"\n#include "x.h"\n#include <sys/types.h>\n' > "$root/port/linux/x.c"
[ -z "$(layers "$root/port/linux")" ] && caught=$((caught + 1)) # and the allowed ones pass
root=$real_root
if [ $caught = 6 ]; then ok "self-check: 5 spellings of an include of another layer are caught, the allowed ones pass"; else bad "self-check: the layer check got $caught of 6 cases right"; fi
if [ -n "$(layers "$out/no_such_dir")" ]; then ok "self-check: a layer without files fails rather than passes"; else bad "self-check: an empty layer passed"; fi
# one configuration: an application built with other EP_* options than the core finds out at
# start-up (EP_CHECK_CONFIG gives EP_E_CONFIG), and one built alike passes
printf '#include <stdio.h>\n#include "envprobe.h"\nint main(void) { ep_err e = EP_CHECK_CONFIG(); printf("%%s\\n", ep_strerror(e)); return e == EP_OK ? 0 : e == EP_E_CONFIG ? 3 : 1; }\n' > "$out/app.c"
cfg_run() { # CORE_FLAGS APP_FLAGS: the app's exit status, core and app built apart
  gcc -std=c99 -I. $1 -c envprobe.c -o "$out/cfg_core.o" && gcc -std=c99 -I. $2 "$out/app.c" "$out/cfg_core.o" -o "$out/app" && "$out/app" > "$out/app.out"
}
cfg_run "" ""; same=$?
cfg_run "" "-DEP_AUTO_NORMALS=128"; normals=$?
cfg_run "-DEP_MAX_FRAMES=4 -DEP_LIVE_MAX_SOURCE=32" "-DEP_MAX_FRAMES=4 -DEP_LIVE_MAX_SOURCE=32"; alike=$?
cfg_run "-DEP_MAX_FRAMES=4" ""; frames=$?
if [ $same = 0 ] && [ $normals = 3 ] && [ $alike = 0 ] && [ $frames = 3 ]; then ok "EP_CHECK_CONFIG: EP_E_CONFIG for a core and an application built with other EP_AUTO_NORMALS or EP_MAX_FRAMES, EP_OK when alike"
else bad "EP_CHECK_CONFIG: exit $same (same), $normals (EP_AUTO_NORMALS apart), $alike (alike), $frames (EP_MAX_FRAMES apart); wanted 0, 3, 0, 3"; fi

# every source file names its license (SPDX) in its first two lines, beside LICENSE
unlicensed() { for f in "$@"; do head -n 2 "$f" | grep -q 'SPDX-License-Identifier: MIT' || echo "$f"; done; }
srcs=$(git ls-files 2>/dev/null | grep -E '(\.(c|h|ld|sh|py|cmake|in)|Makefile|CMakeLists\.txt|^\.ci/run)$' | grep -v '^tests/corpus/')
[ -n "$srcs" ] || srcs=$(find envprobe.c envprobe.h Makefile .ci port tests -path tests/corpus -prune -o -type f \( -name '*.[ch]' -o -name '*.ld' -o -name '*.sh' -o -name '*.py' -o -name '*.cmake' -o -name '*.in' -o -name CMakeLists.txt -o -name run \) -print)
hits=$(unlicensed $srcs)
if [ -z "$hits" ] && grep -q '^MIT License' LICENSE 2>/dev/null; then ok "LICENSE (MIT), and an SPDX line in each of the $(echo $srcs | wc -w) source files"; else bad "license: LICENSE missing or these files lack the SPDX line: $hits"; fi
printf 'int x;\n' > "$out/no_spdx.c"
if [ -n "$(unlicensed "$out/no_spdx.c")" ] && [ -z "$(unlicensed envprobe.c)" ]; then ok "self-check: a file without the SPDX line is caught"; else bad "self-check: the SPDX check missed a file"; fi
echo "rules: $pass passed, $fail failed"
[ "$fail" -eq 0 ]
