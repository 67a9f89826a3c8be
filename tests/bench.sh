#!/bin/sh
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
echo "bench: wall-clock medians of 9 runs on this host (ms):"
"$bench" "$map" | tee "$out/times.csv" | column -t -s,
echo "bench: wrote $csv and $out/times.csv"
