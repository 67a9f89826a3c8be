#!/bin/sh
# SPDX-License-Identifier: MIT
# make bench, the device frame: a burst in memory to the served light set, stage by stage, in
# instructions (callgrind, each stage dumped on its own) and host milliseconds, for the accuracy
# default, the fast path and the microcontroller configuration; OpenCV's MergeDebevec + remap on the
# same RGB888 burst beside it, and the paper's 150 ms (90M cycles at 600 MHz) as a ratio.
# usage: tests/bench_frame.sh BENCH_FRAME ENVPROBE OUTDIR
set -eu
bench=$1 envprobe=$2 out=$3/frame
mkdir -p "$out"
"$bench" --write "$out"
names="accuracy-default-uyvy accuracy-default-rgb888 fast-path-uyvy fast-path-rgb888 microcontroller-rgb565 accuracy-uyvy-auto-bracket"
goals="30000000 30000000 8000000 8000000 - -"
csv="$out/../frame.csv"
echo "config,exposures,tables,fuse,map,method,bodies,frame,frame_ms,goal" > "$csv"
"$bench" --read "$out" > "$out/times.csv"
k=0
for name in $names; do
  valgrind --tool=callgrind --instr-atstart=no --collect-atstart=no --callgrind-out-file="$out/cg.$k" "$bench" --read "$out" --config $k > "$out/cg.$k.txt" 2> "$out/cg.$k.log"
  row=""
  for d in 1 2 3 4 5 6; do row="$row,$(awk '/^(summary|totals):/ {print $2; exit}' "$out/cg.$k.$d")"; done
  exps=$(awk -F, -v k=$k '$1 == k {print $2}' "$out/times.csv")
  ms=$(awk -F, -v k=$k '$1 == k {print $8}' "$out/times.csv")
  goal=$(echo $goals | cut -d' ' -f$((k + 1)))
  echo "$name,$exps$row,$ms,$goal" >> "$csv"
  k=$((k + 1))
done
echo "bench: the device frame, a burst in memory (the built-in scene in 3 exposures over its auto bracket's range; the last row"
echo "       the 6 the auto bracket picks) to the served lights (live, -n 64; the"
echo "       microcontroller: a 24-light Q2-Tree), instructions under callgrind; the tables are built once a calibration"
printf '%-27s %4s %14s %12s %11s %11s %10s %12s %9s %10s %s\n' config exp "tables (once)" fuse map method bodies frame "frame ms" "/ paper" goal
awk -F, 'NR > 1 {
  verdict = $10 == "-" ? "" : ($8 <= $10 ? "met" : "NOT met (goal " $10 ")");
  printf "%-27s %4s %14s %12s %11s %11s %10s %12s %9s %9.2fx %s\n", $1, $2, $3, $4, $5, $6, $7, $8, $9, $8 / 90000000, verdict }' "$csv"
# the same as the README's and docs/speed.md's table (build/bench/frame.md), each configuration by its own name
k=0
{
  echo "| configuration | exposures | tables, once | fusion | map | method | bodies | **frame** | host ms | frame / paper's cycles | goal |"
  echo "|---|---|---|---|---|---|---|---|---|---|---|"
  for name in $names; do
    label=$(sed 's/:.*//; s/(--fusion fast)/(`--fusion fast`)/' "$out/cg.$k.txt")
    awk -F, -v k=$((k + 2)) -v label="$label" 'NR == k {
      goal = $10 == "-" ? "-" : sprintf("≤ %dM: %s", $10 / 1e6, $8 <= $10 ? "met" : "**not met**");
      printf "| %s | %s | %.1fM | %.1fM | %.1fM | %.1fM | %.1fM | **%.1fM** | %s | %.2fx | %s |\n", label, $2, $3 / 1e6, $4 / 1e6, $5 / 1e6, $6 / 1e6, $7 / 1e6, $8 / 1e6, $9, $8 / 90000000, goal }' "$csv"
    k=$((k + 1))
  done
} > "$out/../frame.md"
echo "bench: OpenCV on the same RGB888 burst (MergeDebevec, then remap onto the polar probe):"
burst="$out/burst"
rm -rf "$burst"; mkdir -p "$burst"
"$envprobe" sim --times "$(cat "$out/frame-times.1")" -o "$burst" 2>/dev/null
"$envprobe" fuse --lens "$burst/lens.txt" --response "$burst/response.txt" --times "$burst/times.txt" "$burst"/frame*.png -o "$burst/probe.hdr" 2>/dev/null
ms=$(awk -F, '$1 == 1 {print $4 + $5}' "$out/times.csv")
/usr/bin/python3 tests/opencv_fuse.py "$burst" "$burst/probe.hdr" "$ms" | tee "$out/../frame-opencv.csv" | column -t -s,
echo "bench: wrote $csv, frame.md (the table of the README and docs/speed.md) and frame-opencv.csv"
