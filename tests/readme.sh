#!/bin/sh
# SPDX-License-Identifier: MIT
# The README's examples compile as they stand and do what the README says: each C block, built
# with the core under -std=c99 -Wall -Wextra -Werror -pedantic and the sanitizers; the first
# prints the bytes `envprobe lights --method q2tree -n 63` prints for the same map, and without a
# map it says how to call it; the second fuses a simulated UYVY burst through the capture
# pipeline into the lights the command line gives for it. And plain `make` builds with a
# compiler alone.
# usage: tests/readme.sh ENVPROBE OUTDIR
set -u
bin=$1 d=$2
rm -rf "$d"; mkdir -p "$d"
pass=0 fail=0
ok() { echo "ok   $1"; pass=$((pass + 1)); }
no() { echo "FAIL $1"; fail=$((fail + 1)); }
export ASAN_OPTIONS=detect_leaks=0 UBSAN_OPTIONS=halt_on_error=1
awk -v d="$d" '/^```c$/ {on = 1; k++; next} /^```$/ {on = 0} on {print > (d "/example" k ".c")}' README.md
cp "$d/example1.c" "$d/example.c" 2> /dev/null
if [ -s "$d/example1.c" ] && [ -s "$d/example2.c" ] && [ ! -e "$d/example3.c" ]; then ok "README.md holds its two C examples ($(wc -l < "$d/example1.c") and $(wc -l < "$d/example2.c") lines)"; else no "README.md does not hold exactly two C blocks"; fi
for k in 1 2; do
  if ${CC:-gcc} -std=c99 -Wall -Wextra -Werror -pedantic -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -I. \
      "$d/example$k.c" envprobe.c -o "$d/example$k" 2> "$d/cc$k.log"; then
    ok "example $k compiles as it stands, warning-free, with the core"
  else
    no "example $k does not compile:"; sed 's/^/     /' "$d/cc$k.log" | head -n 8
  fi
done
cp "$d/example1" "$d/example" 2> /dev/null
"$bin" scene -w 512 -h 256 -o "$d/map.hdr" 2> /dev/null
"$bin" lights --method q2tree -n 63 "$d/map.hdr" > "$d/want.csv" 2> /dev/null
if [ -x "$d/example" ] && "$d/example" "$d/map.hdr" > "$d/got.csv" 2> "$d/err" && [ "$(wc -l < "$d/want.csv")" -gt 12 ] && cmp -s "$d/got.csv" "$d/want.csv"; then
  ok "on the built-in scene it prints what envprobe lights --method q2tree -n 63 prints ($(($(wc -l < "$d/got.csv") - 1)) lights, byte for byte)"
else
  no "its lights differ from envprobe lights --method q2tree -n 63 (or it failed):"; head -n 3 "$d/err" "$d/got.csv" "$d/want.csv" 2> /dev/null | sed 's/^/     /'
fi
# the capture example on a simulated UYVY burst, against the command line's burst path (its
# exposure times go in whole µs, the command line's in finer units: the lights agree, not their bits)
"$bin" sim --format uyvy -o "$d/burst" 2> /dev/null
"$bin" lights --method q2tree -n 63 --burst "$d/burst" > "$d/want2.csv" 2> /dev/null
if [ -x "$d/example2" ] && "$d/example2" "$d/burst" > "$d/got2.csv" 2> "$d/err2"; then
  cmp2=$(awk -F, 'FNR == 1 {f++; next} {n[f]++; p[f] += $4 + $5 + $6; if (f == 1) {x[FNR] = $1; y[FNR] = $2; z[FNR] = $3} else {d = x[FNR] * $1 + y[FNR] * $2 + z[FNR] * $3; if (d < m || !m) m = d}}
    END {printf "%d %d %.6f %.6f", n[1], n[2], (p[1] - p[2]) / p[2], m}' "$d/got2.csv" "$d/want2.csv")
  set -- $cmp2
  if [ "$1" = "$2" ] && [ "$1" -gt 12 ] && awk -v r="$3" -v m="$4" 'BEGIN {exit !(r < 1e-3 && r > -1e-3 && m > 0.9999)}'; then
    ok "the capture example gives the command line's $1 lights from the same burst (power $3 apart, directions within $(awk -v m="$4" 'BEGIN {printf "%.3f", 57.2958 * atan2(sqrt(1 - m * m), m)}')°)"
  else no "the capture example's lights differ from the command line's: $cmp2 (counts, power apart, least cosine)"; fi
else
  no "the capture example failed on a simulated burst:"; head -n 3 "$d/err2" | sed 's/^/     /'
fi
if [ -x "$d/example" ]; then "$d/example" > /dev/null 2> "$d/usage"; s=$?; else s=none; fi
if [ "$s" = 2 ] && grep -q usage "$d/usage"; then ok "without a map it says how to call it (exit 2)"; else no "without a map: exit $s, and no usage line"; fi
# plain `make` on a machine that is not Debian: with a PATH that has the compiler but no
# dpkg-query or apt-get, it builds the tool; on Debian, `make run` installs what it misses
shim="$d/shim"; mkdir -p "$shim"
for t in sh ${CC:-gcc} as ld mkdir make; do p=$(command -v "$t") && ln -sf "$p" "$shim/$t"; done
if PATH="$shim" make --no-print-directory -s BUILD="$d/plain" "$d/plain/envprobe" > "$d/plain.log" 2>&1 && [ -x "$d/plain/envprobe" ]; then
  ok "plain make builds the tool with no dpkg-query or apt-get on the PATH"
else
  no "plain make needs more than a compiler:"; sed 's/^/     /' "$d/plain.log" | head -n 4
fi
if make -n -B run 2> /dev/null | grep -q 'deps.sh'; then ok "make run first installs what it misses (deps.sh)"; else no "make run does not run deps.sh"; fi
echo "readme: $pass passed, $fail failed"
[ "$fail" = 0 ]
