#!/bin/sh
# SPDX-License-Identifier: MIT
# make bench's previews, as the paper's Figure 6: each method at 16, 64 and 256 lights rendered
# (a sphere and a torus on a ground plane, hard shadows) beside the Monte Carlo reference, with
# the error under each. usage: tests/previews.sh ENVPROBE MAP OUTDIR
set -eu
bin=$1 map=$2 out=$3
mkdir -p "$out"
md="$out/previews.md"
rm -f "$out/reference.bin" # rendered once (4096 samples a pixel), then shared by every preview
echo "bench: previews on $(basename "$map"): the reference first (about half a minute), then a second each"
printf '| method | 16 lights | 64 lights | 256 lights |\n|---|---|---|---|\n' > "$md"
for m in pharr hemigon q2tree-centre q2tree-centroid; do
  case $m in
    q2tree-centre) args="--method q2tree --placement centre";;
    q2tree-centroid) args="--method q2tree --placement centroid";;
    *) args="--method $m";;
  esac
  row="| $m |"
  for n in 16 64 256; do
    "$bin" lights $args -n $n "$map" > "$out/$m-$n.csv" 2>/dev/null
    e=$("$bin" render --lights "$out/$m-$n.csv" --hdr "$map" --size 160x120 --samples 4096 --reference-cache "$out/reference.bin" -o "$out/$m-$n.png" 2>/dev/null | sed -n 's/.*relative RMS error \([0-9.]*%\).*/\1/p')
    echo "  $m, $n lights: $e"
    row="$row ![$m $n](previews/$m-$n.png)<br>$e |"
  done
  echo "$row" >> "$md"
done
echo "bench: wrote $md (left of each pair: the lights; right: the reference)"
