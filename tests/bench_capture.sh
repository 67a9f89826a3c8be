#!/bin/sh
# SPDX-License-Identifier: MIT
# make bench, capture part: the frame step in instructions (callgrind) on each path, against the paper's
# order (fuse every pixel, then remap), the wall clock, and OpenCV's MergeDebevec on the same
# burst. usage: tests/bench_capture.sh BENCH_CAPTURE ENVPROBE OUTDIR [MAP.hdr]
set -eu
bench=$1 envprobe=$2 out=$3 map=${4:-}
mkdir -p "$out"
# each format's burst is rendered once, outside callgrind's count, and read back by every stage
export EP_BENCH_BURST="$out/burst-cache"
rm -f "$EP_BENCH_BURST".*
count() { # stage format probe -> instructions between the toggles
  f="$out/cg.capture.$1.$2.$3"
  valgrind --tool=callgrind --collect-atstart=no --callgrind-out-file="$f" "$bench" --stage "$1" --format "$2" --probe "$3" >/dev/null 2>"$f.log"
  awk '/^(summary|totals):/ {print $2; exit}' "$f"
}
csv="$out/capture.csv"
echo "stage,format,probe,instructions,goal" > "$csv"
echo "bench: the frame step (3 x 640x480 burst to the polar probe with luminance), instructions under callgrind"
printf '%-8s %-8s %-8s %14s %12s %s\n' stage format probe instructions goal note
for st in nearest area; do
  for fmt in 0 1 3; do
    name=$(echo "rgb888 yuyv uyvy rgb565 rgb16" | cut -d' ' -f$((fmt + 1)))
    i=$(count $st $fmt 360x90)
    if [ $st = nearest ]; then
      goal=3000000 note="$([ "$i" -le 3000000 ] && echo met || echo "NOT met") (the fast path: the whole burst, one sensor pixel a probe pixel)"
    else
      goal=- note="(the whole burst, each sensor pixel shared by overlap: the Linux default)"
    fi
    printf '%-8s %-8s %-8s %14s %12s %s\n' $st "$name" 360x90 "$i" $goal "$note"
    echo "$st,$name,360x90,$i,$([ $goal = - ] || echo $goal)" >> "$csv"
  done
done
for fmt in 0 1 3; do
  name=$(echo "rgb888 yuyv uyvy rgb565 rgb16" | cut -d' ' -f$((fmt + 1)))
  i=$(count fuse $fmt 360x90)
  printf '%-8s %-8s %-8s %14s %12s %s\n' fuse "$name" 360x90 "$i" - "(frame by frame, 1 bilinear tap: the streaming path)"
  echo "fuse,$name,360x90,$i," >> "$csv"
done
for p in 180x45 480x120; do
  i=$(count fuse 0 $p)
  printf '%-8s %-8s %-8s %14s %12s %s\n' fuse rgb888 $p "$i" - "(probe size)"
  echo "fuse,rgb888,$p,$i," >> "$csv"
done
for st in burst1 burst4 burst16; do
  i=$(count $st 0 360x90)
  printf '%-8s %-8s %-8s %14s %12s %s\n' $st rgb888 360x90 "$i" - "(the whole burst at once, each tap pixel fused on its own, 1, 4 or 16 bilinear taps)"
  echo "$st,rgb888,360x90,$i," >> "$csv"
done
f=$(count fuse 0 360x90) p=$(count paper 0 360x90)
printf '%-8s %-8s %-8s %14s %12s %s\n' paper rgb888 360x90 "$p" - "fuse whole frames, then remap: $(awk "BEGIN{printf \"%.2f\", $p / $f}")x the fused-at-remap step"
echo "paper,rgb888,360x90,$p," >> "$csv"
echo "bench: the paper's N900 took 120 ms for this step, about 72M cycles at 600 MHz"
echo "bench: wall-clock medians of 9 runs on this host (ms):"
"$bench" | tee "$out/capture-times.csv" | column -t -s,
echo "bench: fusion against OpenCV on the same auto-bracketed burst of ${map:-the built-in scene} (a few seconds)"
burst="$out/burst"
rm -rf "$burst"; mkdir -p "$burst"
"$envprobe" sim ${map:+--hdr "$map"} --times auto -o "$burst" 2>/dev/null
"$envprobe" fuse --lens "$burst/lens.txt" --response "$burst/response.txt" --times "$burst/times.txt" \
  "$burst"/frame*.png -o "$burst/probe.hdr" 2>/dev/null
ms=$(awk -F, '$1 == "area" {print $3}' "$out/capture-times.csv") # what envprobe fuse ran
/usr/bin/python3 tests/opencv_fuse.py "$burst" "$burst/probe.hdr" "$ms" | tee "$out/fusion-opencv.csv" | column -t -s,
echo "bench: wrote $csv, capture-times.csv and fusion-opencv.csv in $out"
