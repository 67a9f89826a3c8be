#!/bin/sh
# SPDX-License-Identifier: MIT
# The preview renderer: on the built-in scene, the lights' image against the Monte Carlo
# reference improves with the light count and is close at 256 lights, and the PNG is the size
# asked for (two images side by side). usage: tests/render.sh ENVPROBE OUTDIR
set -u
bin=$1 out=$2
mkdir -p "$out"
pass=0 fail=0
t() { if eval "$2"; then pass=$((pass + 1)); echo "ok   $1"; else fail=$((fail + 1)); echo "FAIL $1"; fi; }
"$bin" scene -w 256 -h 128 -o "$out/scene.hdr" 2>/dev/null
for n in 16 256; do "$bin" lights --method q2tree -n $n "$out/scene.hdr" > "$out/l$n.csv" 2>/dev/null; done
e16=$("$bin" render --lights "$out/l16.csv" --hdr "$out/scene.hdr" --size 96x72 --samples 1024 --reference-cache "$out/ref.bin" -o "$out/r16.png" 2>/dev/null | sed -n 's/.*error \([0-9.]*\)%.*/\1/p')
e256=$("$bin" render --lights "$out/l256.csv" --hdr "$out/scene.hdr" --size 96x72 --samples 1024 --reference-cache "$out/ref.bin" -o "$out/r256.png" 2>/dev/null | sed -n 's/.*error \([0-9.]*\)%.*/\1/p')
echo "  error against the reference: $e16% at 16 lights, $e256% at 256"
t "the error falls from 16 to 256 lights" '[ -n "$e16" ] && [ -n "$e256" ] && awk -v a="$e16" -v b="$e256" "BEGIN {exit !(b < a)}"'
t "256 lights come within 3% of the reference (1.1% seen: its noise and soft shadows included)" 'awk -v b="$e256" "BEGIN {exit !(b < 3)}"'
t "the PNG is 192x72: the lights' image and the reference's side by side" \
  '[ "$(od -An -tx1 -j12 -N12 "$out/r256.png" | tr -d " \n")" = "49484452000000c000000048" ]'
"$bin" scene -w 256 -h 128 --variant 1 -o "$out/scene1.hdr" 2>/dev/null
ea=$("$bin" render --lights "$out/l16.csv" --hdr "$out/scene1.hdr" --size 96x72 --samples 1024 --reference-cache "$out/ref.bin" -o "$out/ra.png" 2>/dev/null | sed -n 's/.*error \([0-9.]*\)%.*/\1/p')
eb=$("$bin" render --lights "$out/l16.csv" --hdr "$out/scene1.hdr" --size 96x72 --samples 1024 -o "$out/rb.png" 2>/dev/null | sed -n 's/.*error \([0-9.]*\)%.*/\1/p')
echo "  another map of the same size: $ea% through the cache, $eb% without it"
t "the reference cache is keyed by the map's content: another map of the same size gets its own reference" '[ -n "$ea" ] && [ "$ea" = "$eb" ]'
t "a light file that is not CSV is refused with the line and reason" \
  'echo "nonsense" > "$out/bad.csv"; ! "$bin" render --lights "$out/bad.csv" -o "$out/x.png" 2> "$out/bad.err" && grep -q "line 1" "$out/bad.err"'
echo "render: $pass passed, $fail failed"
[ $fail = 0 ]
