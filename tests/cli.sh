#!/bin/sh
# SPDX-License-Identifier: MIT
# The command line refuses bad input clearly and loses nothing: each row runs one command under
# the sanitizer build and wants its exit status, a word of its message (on stderr), no sanitizer
# report, and the output file it names left as it was (a sentinel written before).
# usage: tests/cli.sh ENVPROBE_SAN OUTDIR
set -u
bin=$1 d=$2
rm -rf "$d"; mkdir -p "$d"
pass=0 fail=0
export ASAN_OPTIONS=detect_leaks=0:exitcode=99 UBSAN_OPTIONS=halt_on_error=1:exitcode=98
# the inputs the rows use
"$bin" scene -w 64 -h 32 -o "$d/map.hdr" 2>/dev/null
"$bin" scene -w 1 -h 1 -o "$d/one.hdr" 2>/dev/null
"$bin" lights -n 8 "$d/map.hdr" > "$d/lights.csv" 2>/dev/null
printf '# envprobe lights\n' > "$d/comment.csv"
head -n 1 "$d/lights.csv" > "$d/header.csv"
printf '1 -0.125 0.015625\n' > "$d/times-neg.txt"
"$bin" sim --times 0.01,0.00125,0.00015625 -o "$d/dark" 2>/dev/null # a bracket too short for the built-in room: 97% of it dark
printf 'model equidistant\nsize 64 48\ncentre 9000 -9000\nfocal 20\nfov 185\n' > "$d/far-centre.txt"
printf 'model equidistant\nsize 64 48\ncentre 32 24\nfocal 20\nfov 185\n' > "$d/lens.txt"
printf 'model equidistant\nsize 64 48\nfocal 1e308\n' > "$d/huge-focal.txt"
printf 'model equidistant\nsize 64 48\nfrobnicate yes\n' > "$d/unknown-key.txt"
{ printf 'bits 8\nresponse'; i=0; while [ $i -lt 256 ]; do printf ' 0'; i=$((i + 1)); done; printf '\n'; } > "$d/zero-response.txt"
# (a full disk is a file size limit, its signal ignored: the write fails with EFBIG)
# row: name | exit status | a word of the message | output file or - | the command (bin and d are set)
rows=$(cat <<'ROWS'
render: a light file with no lights (a comment only) | 1 | no lights | out.png | "$bin" render --lights "$d/comment.csv" -o "$d/out.png"
render: a light file with its header only | 1 | no lights | out.png | "$bin" render --lights "$d/header.csv" -o "$d/out.png"
fuse: a times file with a negative time | 1 | positive seconds | out.hdr | "$bin" fuse --lens "$d/lens.txt" --times "$d/times-neg.txt" "$d/map.hdr" -o "$d/out.hdr"
fuse: a calibration whose centre is 9000 px off the sensor (its squares would overflow) | 1 | centre wants pixels within | out.hdr | "$bin" fuse --lens "$d/far-centre.txt" --times 1 "$d/map.hdr" -o "$d/out.hdr"
fuse: a calibration with focal 1e308 says out of range, not 'not a number' | 1 | out of range | out.hdr | "$bin" fuse --lens "$d/huge-focal.txt" --times 1 "$d/map.hdr" -o "$d/out.hdr"
fuse: a calibration with an unknown key says so | 1 | unknown key | out.hdr | "$bin" fuse --lens "$d/unknown-key.txt" --times 1 "$d/map.hdr" -o "$d/out.hdr"
fuse: a burst left dark in every exposure names the fix (area, the default) | 1 | bracket wider | out.hdr | "$bin" fuse --lens "$d/dark/lens.txt" --response "$d/dark/response.txt" --times "$d/dark/times.txt" "$d/dark"/frame*.png -o "$d/out.hdr"
fuse: the same through the fast path | 1 | bracket wider | out.hdr | "$bin" fuse --taps nearest --lens "$d/dark/lens.txt" --response "$d/dark/response.txt" --times "$d/dark/times.txt" "$d/dark"/frame*.png -o "$d/out.hdr"
fuse: the same through 4 bilinear taps | 1 | bracket wider | out.hdr | "$bin" fuse --taps 4 --lens "$d/dark/lens.txt" --response "$d/dark/response.txt" --times "$d/dark/times.txt" "$d/dark"/frame*.png -o "$d/out.hdr"
fuse: an all-zero response is refused with why | 1 | response is 0 | out.hdr | "$bin" fuse --lens "$d/lens.txt" --response "$d/zero-response.txt" --times 1 "$d/map.hdr" -o "$d/out.hdr"
serve: --fusion names its two choices | 1 | area | - | "$bin" serve --fusion quick
serve: --camera v4l2-emu: with an empty option | 1 | noexposure | - | "$bin" serve --camera v4l2-emu:
multicam: --distances nan | 1 | distances | - | "$bin" multicam --distances nan
multicam: --distances 1,inf | 1 | distances | - | "$bin" multicam --distances 1,inf
lights: hemigon on a 1x1 map runs without undefined behaviour | 0 | | - | "$bin" lights --method hemigon -n 4 "$d/one.hdr"
lights: --importance nan,1 | 1 | importance | - | "$bin" lights --method q2tree --importance nan,1 "$d/map.hdr"
track: --keep nan | 1 | keep | - | "$bin" track --keep nan "$d/map.hdr"
track: live at -n 1025, past what its smoother follows | 1 | 1 to 1024 | - | "$bin" track --method live -n 1025 "$d/map.hdr"
track: -n 0 names the range | 1 | from 1 to 1024, or auto | - | "$bin" track -n 0 "$d/map.hdr"
track: -n auto with --max below the tree's 12 | 1 | from 12 | - | "$bin" track -n auto --max 8 "$d/map.hdr"
track: pharr with -n auto is refused, naming who has it | 1 | q2tree methods and live | - | "$bin" track --method pharr -n auto "$d/map.hdr"
track: live with -n auto gives 12 to --max 40 lights | 0 | | - | "$bin" track -n auto --max 40 "$d/map.hdr" > "$d/t.json" && n=$(sed -n 's/.*"count":\([0-9]*\),.*/\1/p' "$d/t.json") && [ "$n" -ge 12 ] && [ "$n" -le 40 ]
lights: q2tree at -n 8, below the 12 base quads, gives at most 8 | 0 | | - | "$bin" lights --method q2tree -n 8 "$d/map.hdr" > "$d/l8.csv" && n=$(($(wc -l < "$d/l8.csv") - 1)) && [ "$n" -ge 1 ] && [ "$n" -le 8 ]
sim: --time nan | 1 | time | - | "$bin" sim --time nan -o "$d/sim"
sim: --noise nan,4 | 1 | noise | - | "$bin" sim --noise nan,4 -o "$d/sim"
sim: --source nan,0,1,1,1,1 | 1 | source | - | "$bin" sim --source nan,0,1,1,1,1 -o "$d/sim"
sim: --probe 10x5junk | 1 | probe | - | "$bin" sim --probe 10x5junk -o "$d/sim"
sim: --probe 288230376151712104x64 | 1 | probe | - | "$bin" sim --probe 288230376151712104x64 -o "$d/sim"
merge: --positions nan,0,0 | 1 | positions | - | "$bin" merge --positions 'nan,0,0' "$d/map.hdr"
info: /dev/zero, read without end, is refused past 64 MiB | 1 | too large | - | "$bin" info /dev/zero
info: a directory | 1 | directory | - | "$bin" info "$d"
info: a FIFO with no writer neither hangs nor passes | 1 | empty | - | rm -f "$d/fifo"; mkfifo "$d/fifo"; timeout 20 "$bin" info "$d/fifo"
render: -o /dev/full fails | 1 | /dev/full | - | "$bin" render --lights "$d/lights.csv" --size 32x24 --samples 16 -o /dev/full
lights: to a full stdout fails | 1 | stdout | - | "$bin" lights -n 8 "$d/map.hdr" > /dev/full
info: to a full stdout fails | 1 | stdout | - | "$bin" info "$d/map.hdr" > /dev/full
scene: a write the disk refuses keeps the file it would replace | 1 | out.hdr | out.hdr | (ulimit -f 1; trap '' XFSZ; exec "$bin" scene -w 64 -h 32 -o "$d/out.hdr")
tree: a write the disk refuses keeps the file it would replace | 1 | out.bin | out.bin | (ulimit -f 1; trap '' XFSZ; exec "$bin" tree --method q2tree -n 255 "$d/map.hdr" -o "$d/out.bin")
eval: a light with an unnormalised direction | 1 | direction | - | printf 'x,y,z,r,g,b\n0,0,2,1,1,1\n' > "$d/l.csv"; "$bin" eval "$d/map.hdr" "$d/l.csv"
eval: a light of negative power | 1 | power | - | printf 'x,y,z,r,g,b\n0,0,1,-1,1,1\n' > "$d/l.csv"; "$bin" eval "$d/map.hdr" "$d/l.csv"
eval: a light of power 1e308 | 1 | power | - | printf 'x,y,z,r,g,b\n0,0,1,1e308,1,1\n' > "$d/l.csv"; "$bin" eval "$d/map.hdr" "$d/l.csv"
eval: a NUL byte in a line | 1 | NUL | - | printf 'x,y,z,r,g,b\n0,0,1,1\0002,1,1\n' > "$d/l.csv"; "$bin" eval "$d/map.hdr" "$d/l.csv"
eval: a comment-only light file | 1 | no lights | - | "$bin" eval "$d/map.hdr" "$d/comment.csv"
calibrate-response: --lambda 1e308 | 1 | lambda | - | "$bin" calibrate-response --lambda 1e308 --times 1,0.5 "$d/a.png" "$d/b.png"
calibrate-response: equal --times | 1 | different | - | "$bin" sim --times 0.01,0.001 -o "$d/cr" 2>/dev/null; "$bin" calibrate-response --times 1,1 "$d/cr/frame0.png" "$d/cr/frame1.png"
ROWS
)
printf "%s\n" "$rows" | while IFS='|' read -r name want word out cmd; do
  name=$(echo "$name" | sed 's/ *$//'); want=$(echo "$want" | tr -d ' '); word=$(echo "$word" | sed 's/^ *//; s/ *$//'); out=$(echo "$out" | tr -d ' ')
  [ "$out" != - ] && printf 'sentinel\n' > "$d/$out"
  eval "$cmd" < /dev/null > "$d/stdout" 2> "$d/stderr"; got=$? # stdin apart: a command must not eat the rows
  why=""
  [ "$got" = "$want" ] || why="exit $got, not $want;"
  [ -z "$word" ] || grep -qi -- "$word" "$d/stderr" || why="$why no '$word' in the message;"
  ! grep -qE "runtime error|AddressSanitizer|LeakSanitizer" "$d/stderr" || why="$why a sanitizer report;"
  [ "$out" = - ] || [ "$(cat "$d/$out" 2>/dev/null)" = sentinel ] || why="$why $out changed;"
  if [ -z "$why" ]; then echo "ok   $name"; echo ok >> "$d/results"
  else echo "FAIL $name: $why"; sed 's/^/     /' "$d/stderr" | head -n 4; echo fail >> "$d/results"; fi
done
pass=$(grep -c '^ok' "$d/results"); fail=$(grep -c '^fail' "$d/results")
want=$(printf "%s\n" "$rows" | grep -c '|')
[ $((pass + fail)) = "$want" ] || { echo "FAIL only $((pass + fail)) of the $want rows ran"; fail=$((fail + 1)); }
# --version prints the header's version (read from envprobe.h here, not typed)
hv=$(awk '/^#define EP_VERSION_(MAJOR|MINOR|PATCH) / {printf "%s%s", s, $3; s="."}' "$(dirname "$0")/../envprobe.h")
gv=$("$bin" --version 2>&1)
if [ "$gv" = "envprobe $hv" ]; then echo "ok   --version prints the header's version ($gv)"; pass=$((pass + 1))
else echo "FAIL --version printed '$gv', the header says $hv"; fail=$((fail + 1)); fi
echo "cli: $pass passed, $fail failed"
[ "$fail" = 0 ]
