#!/bin/sh
# SPDX-License-Identifier: MIT
# make bench: the Q2-Tree against the paper's N900 figures in instructions (callgrind, which
# repeats exactly), and wall-clock medians on this host. usage: tests/bench.sh BENCH MAP OUTDIR
set -eu
bench=$1 map=$2 out=$3
mkdir -p "$out"
count() { # stage lights order -> instructions collected between the toggles
  f="$out/cg.$1.$2.$3"
  valgrind --tool=callgrind --collect-atstart=no --callgrind-out-file="$f" "$bench" --stage "$1" -n "$2" --order "$3" "$map" >/dev/null 2>"$f.log"
  awk '/^(summary|totals):/ {print $2; exit}' "$f"
}
echo "bench: instruction counts under callgrind on $(basename "$map") (a few seconds each)"
csv="$out/q2tree.csv"
echo "stage,nside,lights,instructions,n900_cycles,goal_instructions" > "$csv"
printf '%-10s %6s %7s %14s %16s %14s %s\n' stage nside lights instructions "N900 cycles" goal verdict
for order in 6 7; do
  nside=$((1 << order))
  for n in 200 1000 10000; do
    case $n in 200) cyc=18000000 goal=1800000;; 1000) cyc=30000000 goal=3000000;; 10000) cyc=258000000 goal=26000000;; esac
    i=$(count sat-tree $n $order)
    v=$([ "$i" -le "$goal" ] && echo "met" || echo "NOT met")
    printf '%-10s %6s %7s %14s %16s %14s %s\n' sat-tree $nside $n "$i" "$cyc" "$goal" "$v"
    echo "sat-tree,$nside,$n,$i,$cyc,$goal" >> "$csv"
  done
  i=$(count map 0 $order)
  printf '%-10s %6s %7s %14s %16s %14s %s\n' map $nside - "$i" - - "(resampling onto HEALPix, once per frame)"
  echo "map,$nside,0,$i,," >> "$csv"
done
echo "bench: the next frame's tree, incrementally against a rebuild (nside 64, map ready):"
printf '%-10s %7s %14s %14s\n' "" lights update rebuild
for n in 200 1000 10000; do
  u=$(count update $n 6) r=$(count rebuild $n 6)
  printf '%-10s %7s %14s %14s\n' live $n "$u" "$r"
  echo "update,64,$n,$u,,"  >> "$csv"
  echo "rebuild,64,$n,$r,," >> "$csv"
done
for n in 200 1000 10000; do
  i=$(count pharr $n 6)
  case $n in 200) cyc=6000000;; 1000) cyc=6000000;; 10000) cyc=48000000;; esac
  printf '%-10s %6s %7s %14s %16s\n' pharr - $n "$i" "$cyc"
  echo "pharr,-,$n,$i,$cyc," >> "$csv"
done
# The paper's Table 1: sample generation for 200, 1000 and 10000 samples, the three methods, three
# probe sizes (the map resampled exactly), against the N900's milliseconds at 600 MHz
echo "bench: the paper's Table 1 on this host: instructions (callgrind) and host ms, at three probe sizes"
t1="$out/table1.csv"
echo "method,size,lights,instructions,host_ms,n900_ms,n900_cycles,cycles_per_instruction" > "$t1"
printf '%-8s %9s %6s %13s %9s %9s %8s\n' method size lights instructions "host ms" "N900 ms" "cyc/ins"
for size in 128x64 256x128 512x256; do
  for m in pharr hemigon q2tree; do
    for n in 200 1000 10000; do
      case $m.$n in
        pharr.200) ms=10;; pharr.1000) ms=10;; pharr.10000) ms=80;;
        hemigon.200) ms=150;; hemigon.1000) ms=150;; hemigon.10000) ms=170;;
        q2tree.200) ms=30;; q2tree.1000) ms=50;; q2tree.10000) ms=430;;
      esac
      f="$out/cg.t1.$m.$size.$n"
      valgrind --tool=callgrind --collect-atstart=no --callgrind-out-file="$f" "$bench" --stage $m -n $n --size $size "$map" >/dev/null 2>"$f.log"
      i=$(awk '/^(summary|totals):/ {print $2; exit}' "$f")
      h=$("$bench" --stage $m -n $n --size $size --time "$map" | awk '/^median_ms/ {print $2}')
      r=$(awk -v c=$((ms * 600000)) -v i="$i" 'BEGIN {printf "%.1f", c / i}')
      printf '%-8s %9s %6s %13s %9s %9s %8s\n' $m $size $n "$i" "$h" "$ms" "$r"
      echo "$m,$size,$n,$i,$h,$ms,$((ms * 600000)),$r" >> "$t1"
    done
  done
done
echo "bench: wall-clock medians of 9 runs on this host (ms):"
"$bench" "$map" | tee "$out/times.csv" | column -t -s,
echo "bench: wrote $csv, $t1 and $out/times.csv"
