#!/bin/sh
# SPDX-License-Identifier: MIT
# The README's example compiles as it stands and does what the README says: its C block, built
# with the core under -std=c99 -Wall -Wextra -Werror -pedantic and the sanitizers, prints the
# bytes `envprobe lights --method q2tree -n 63` prints for the same map, and without a map it
# says how to call it. And plain `make` builds with a compiler alone.
# usage: tests/readme.sh ENVPROBE OUTDIR
set -u
bin=$1 d=$2
rm -rf "$d"; mkdir -p "$d"
pass=0 fail=0
ok() { echo "ok   $1"; pass=$((pass + 1)); }
no() { echo "FAIL $1"; fail=$((fail + 1)); }
export ASAN_OPTIONS=detect_leaks=0 UBSAN_OPTIONS=halt_on_error=1
awk '/^```c$/ {on = 1; next} /^```$/ {on = 0} on' README.md > "$d/example.c"
if [ -s "$d/example.c" ]; then ok "README.md holds a C example ($(wc -l < "$d/example.c") lines)"; else no "README.md holds no C block"; fi
if ${CC:-gcc} -std=c99 -Wall -Wextra -Werror -pedantic -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -I. \
    "$d/example.c" envprobe.c -o "$d/example" 2> "$d/cc.log"; then
  ok "the example compiles as it stands, warning-free, with the core"
else
  no "the example does not compile:"; sed 's/^/     /' "$d/cc.log" | head -n 8
fi
"$bin" scene -w 512 -h 256 -o "$d/map.hdr" 2> /dev/null
"$bin" lights --method q2tree -n 63 "$d/map.hdr" > "$d/want.csv" 2> /dev/null
if [ -x "$d/example" ] && "$d/example" "$d/map.hdr" > "$d/got.csv" 2> "$d/err" && [ "$(wc -l < "$d/want.csv")" -gt 12 ] && cmp -s "$d/got.csv" "$d/want.csv"; then
  ok "on the built-in scene it prints what envprobe lights --method q2tree -n 63 prints ($(($(wc -l < "$d/got.csv") - 1)) lights, byte for byte)"
else
  no "its lights differ from envprobe lights --method q2tree -n 63 (or it failed):"; head -n 3 "$d/err" "$d/got.csv" "$d/want.csv" 2> /dev/null | sed 's/^/     /'
fi
if [ -x "$d/example" ]; then "$d/example" > /dev/null 2> "$d/usage"; s=$?; else s=none; fi
if [ "$s" = 2 ] && grep -q usage "$d/usage"; then ok "without a map it says how to call it (exit 2)"; else no "without a map: exit $s, and no usage line"; fi
# plain `make` only builds: with a PATH that has the compiler but no dpkg-query or apt-get (as
# on a machine that is not Debian), it builds the tool; `make run` is the one that installs
shim="$d/shim"; mkdir -p "$shim"
for t in ${CC:-gcc} as ld mkdir make; do p=$(command -v "$t") && ln -sf "$p" "$shim/$t"; done
if PATH="$shim" make --no-print-directory -s BUILD="$d/plain" "$d/plain/envprobe" > "$d/plain.log" 2>&1 && [ -x "$d/plain/envprobe" ]; then
  ok "plain make builds the tool with no dpkg-query or apt-get on the PATH"
else
  no "plain make needs more than a compiler:"; sed 's/^/     /' "$d/plain.log" | head -n 4
fi
if make -n run 2> /dev/null | grep -q 'deps.sh' && ! make -n -B "$d/plain/envprobe" BUILD="$d/plain" 2> /dev/null | grep -q 'deps.sh'; then
  ok "make run installs what it misses; the build itself does not"
else
  no "make run does not run deps.sh, or the build does"
fi
echo "readme: $pass passed, $fail failed"
[ "$fail" = 0 ]
