#!/bin/sh
# SPDX-License-Identifier: MIT
# Several cameras: the property tests of the core's merges (MERGE_TEST on the maps in HDRI), the
# four-corner scenario of the paper's Figure 8 (envprobe multicam) on each map with bounds, the
# merging client on files, calibration rotation aligning samples, two misbehaving stand-in
# devices (FROZEN_DEVICE: a frame id that never advances, trees cut off), and the fault test with
# real processes on loopback: four device servers and a merging client in --watch mode; one
# device is killed mid-run and restarted, another hung and resumed.
# Usage: merge.sh ENVPROBE ENVPROBE_SAN MERGE_TEST FROZEN_DEVICE OUTDIR HDRI
set -u
BIN=$1; SAN=$2; TEST=$3; FROZEN=$4; OUT=$5; HDRI=$6
mkdir -p "$OUT"; rm -rf "$OUT"/*
pass=0; fail=0
ok()   { pass=$((pass + 1)); echo "ok   $1"; }
bad()  { fail=$((fail + 1)); echo "FAIL $1"; }
t()    { if eval "$2"; then ok "$1"; else bad "$1"; fi; }
wait_for() { # wait_for SECONDS CONDITION: a liveness limit (what must happen eventually), not a speed target
  i=0; while [ $i -lt $(($1 * 5)) ] && ! eval "$2"; do sleep 0.2; i=$((i + 1)); done; eval "$2"
}

# ---- the core's merges on the maps (their own verdicts)
"$TEST" "$HDRI" > "$OUT/merge-test.log" 2>&1; s=$?
sed 's/^/  /' "$OUT/merge-test.log" | grep -v '^  merge:'
n=$(sed -n 's/^merge: \([0-9]*\) passed, \([0-9]*\) failed$/\1 \2/p' "$OUT/merge-test.log")
pass=$((pass + ${n%% *})); fail=$((fail + ${n##* }))
[ -n "$n" ] && [ $s = 0 ] || bad "the merge tests ran to the end"

# ---- the four-corner scenario on the built-in scene and every map
# bounds: the merge is the probe average's (within 10% of it); its error falls as the near
# lights go away and is at 1 m at least 4x its error at 10 m (the paper's limitation); with the
# near lights triangulated, both are found up to 5 m within 3 cm + 2% of the distance (triangulation
# error grows with the range over the cameras' spacing), the error at 1 and 1.5 m is
# at most a third of the merge's, and never more than the merge's or the centre's own + 2.5 points
for m in builtin $(ls "$HDRI"/*.hdr 2>/dev/null); do
  name=$(basename "$m" .hdr)
  if [ "$m" = builtin ]; then $BIN multicam > "$OUT/multicam-$name.txt" 2>&1; else $BIN multicam --hdr "$m" > "$OUT/multicam-$name.txt" 2>&1; fi
  sed -n '/^distance/,$p' "$OUT/multicam-$name.txt" | sed "s/^/  $name: /"
  t "multicam $name: merge = probe average, error falls with distance, near lights found and fixing it" \
    "sed -n 's/(\([^)]*\))//g; s/%//g; s/m / /; /^ *[0-9.]* *[0-9.]/p' $OUT/multicam-$name.txt | awk '
      { d=\$1; own=\$2; mg=\$3; avg=\$4; near=\$7; rows++
        if (mg - avg > 0.1 * avg || avg - mg > 0.1 * avg) { print \"  merge \" mg \" vs average \" avg \" at \" d; bad=1 }
        if (rows > 1 && mg >= last) { print \"  the merge error does not fall at \" d; bad=1 }
        last = mg; if (d == 1) e1 = mg; if (d == 10) e10 = mg
        if (d <= 5 && (\$0 !~ /\\[2 points\\]/ || \$8 + 0 > 3 + 2 * d)) { print \"  near lights not found within 3 cm + 2% of the distance at \" d; bad=1 }
        if (d <= 1.5 && near > mg / 3) { print \"  with near lights \" near \" against the merge \" mg \" at \" d; bad=1 }
        if (near > mg + 0.01 && near > own + 2.5) { print \"  with near lights \" near \" at \" d; bad=1 }
      } END { if (rows != 6 || e1 < 4 * e10) { print \"  rows \" rows \", 1 m \" e1 \", 10 m \" e10; bad=1 }; exit bad }'"
done

# ---- the client on files
$BIN multicam --write "$OUT" --distance 2 > "$OUT/write.log" 2>&1
C="$OUT/corner0.hdr $OUT/corner1.hdr $OUT/corner2.hdr $OUT/corner3.hdr"
t "merge of four probes: one JSON light set of 63 lights, and with --near two points" \
  '$SAN merge -n 64 $C > $OUT/m1.json && grep -q "^{\"frame\":0,\"time_us\":[0-9]*,\"method\":\"q2tree\",\"count\":63," $OUT/m1.json && grep -q "\"points\":\[\]}$" $OUT/m1.json &&
   $SAN merge -n 64 --near $C > $OUT/m2.json && [ $(grep -o "{\"pos\"" $OUT/m2.json | wc -l) = 2 ]'
t "--truth: with the near lights the merge is judged at most 0.5% off the centre, without them over 2%" \
  '$SAN merge -n 64 --near --truth $OUT/centre.hdr $C 2> $OUT/t1 > /dev/null && $SAN merge -n 64 --truth $OUT/centre.hdr $C 2> $OUT/t2 > /dev/null &&
   awk "{ for (i = 1; i < NF; i++) if (\$i == \"diffuse\") { v = \$(i + 1); sub(\"%\", \"\", v); exit !(v < 0.5) } }" $OUT/t1 &&
   awk "{ for (i = 1; i < NF; i++) if (\$i == \"diffuse\") { v = \$(i + 1); sub(\"%\", \"\", v); exit !(v > 2) } }" $OUT/t2'
t "CSV: the header, 63 lights and the two points as lights for the target" \
  '$SAN merge -n 64 --near --format csv $C > $OUT/m.csv && head -n 1 $OUT/m.csv | grep -qx "x,y,z,r,g,b" && [ $(grep -c "" $OUT/m.csv) = 66 ]'
t "pdf: the Pharr samples of the four probes, 64 of them" \
  '$SAN merge --method pdf -n 64 --format csv $C > $OUT/p.csv && [ $(grep -c "" $OUT/p.csv) = 65 ]'
t "bad input gets a reason: unknown option, missing file, a file of neither kind, --near for pdf, weights that do not fit" \
  '! $SAN merge --bogus $C 2> $OUT/e1 && grep -q "unknown option" $OUT/e1 && ! $SAN merge $OUT/none.hdr 2> $OUT/e2 && grep -q "none.hdr" $OUT/e2 &&
   ! $SAN merge $OUT/write.log 2> $OUT/e3 && grep -q "neither a compact tree" $OUT/e3 && ! $SAN merge --method pdf --near $C 2> $OUT/e4 && grep -q "q2tree" $OUT/e4 &&
   ! $SAN merge --weights 1,2 $C 2> $OUT/e5 && grep -q "2 weights for 4 sources" $OUT/e5'

# the cameras' azimuths: a camera turned 90° whose calibration says so gives the same Pharr
# samples as an unturned one (so the PDF merge pairs them); one whose calibration does not, does not
$BIN sim --hdr $OUT/corner0.hdr -o $OUT/r0 > $OUT/r0.log 2>&1
sed 's/^rotation .*/rotation 90/; /^scale/d' $OUT/r0/lens.txt > $OUT/lens90.txt
$BIN sim --hdr $OUT/corner0.hdr --lens $OUT/lens90.txt -o $OUT/r90 > $OUT/r90.log 2>&1
mkdir -p $OUT/r90w; cp $OUT/r90/* $OUT/r90w/; sed -i 's/^rotation .*/rotation 0/' $OUT/r90w/lens.txt
for d in r0 r90 r90w; do $BIN lights --burst $OUT/$d --method pharr -n 64 > $OUT/$d.csv 2> /dev/null; done
angle() { paste -d, $OUT/$1.csv $OUT/$2.csv | tail -n +2 | awk -F, '{ d = $1 * $7 + $2 * $8 + $3 * $9; if (d > 1) d = 1; s += atan2(sqrt(1 - d * d), d) * 57.29578; n++ } END { printf "%.3f", n ? s / n : 99 }'; }
A=$(angle r0 r90); B=$(angle r0 r90w)
echo "  sample i of a camera turned 90°, against an unturned one: $A° apart on average with its calibration's rotation, $B° without"
t "a turned camera's calibration rotation aligns its samples (within 0.5°, against over 10° without)" 'awk "BEGIN { exit !($A < 0.5 && $B > 10) }"'

# ---- a device that answers every request but whose frame id never advances is dropped too
$BIN tree --method q2tree -n 256 $OUT/corner1.hdr -o $OUT/frozen.bin > /dev/null 2>&1
$FROZEN frozen $OUT/frozen.bin 127.0.0.1:0 > $OUT/frozen.log 2>&1 &
FPID=$!
wait_for 10 'grep -q "http://" $OUT/frozen.log'
FURL=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/frozen.log | head -n 1)
$SAN merge --watch -n 64 --interval-ms 200 --stale-ms 1000 --timeout-ms 400 --serve 127.0.0.1:0 $OUT/corner0.hdr $FURL > $OUT/frozen.jsonl 2> $OUT/frozen.err &
ZPID=$!
wait_for 20 'grep -q "serving http" $OUT/frozen.err'
ZURL=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/frozen.err | head -n 1)
t "a device whose frame id stops advancing is dropped, though it answers (its fetches ok), and the file source carries on" \
  'wait_for 20 "curl -s -m 2 $ZURL/status.json | grep -q \"\\\"live\\\":1,\" && curl -s -m 2 $ZURL/status.json | grep -o \"{\\\"source\\\":\\\"$FURL\\\"[^}]*}\" | grep -q \"\\\"live\\\":false,\\\"frame\\\":7,.*\\\"failures\\\":0,\\\"state\\\":\\\"ok\\\"\"" &&
   n1=$(grep -c "" $OUT/frozen.jsonl) && sleep 1 && [ $(grep -c "" $OUT/frozen.jsonl) -gt $n1 ]'
kill -TERM $ZPID $FPID 2>/dev/null; wait $ZPID 2>/dev/null; wait $FPID 2>/dev/null
# ---- a device whose every other tree comes cut off: refused each time, the last good one kept
$FROZEN flaky $OUT/frozen.bin 127.0.0.1:0 > $OUT/flaky.log 2>&1 &
FPID=$!
wait_for 10 'grep -q "http://" $OUT/flaky.log'
FURL=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/flaky.log | head -n 1)
$SAN merge --watch -n 64 --interval-ms 150 --stale-ms 1000 --timeout-ms 400 --serve 127.0.0.1:0 --truth $OUT/corner1.hdr $OUT/corner0.hdr $FURL \
  > $OUT/flaky.jsonl 2> $OUT/flaky.err &
ZPID=$!
wait_for 20 'grep -q "serving http" $OUT/flaky.err'
ZURL=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/flaky.err | head -n 1)
wait_for 60 '[ $(grep -c "live 2 " $OUT/flaky.err) -ge 25 ]'
curl -s -m 2 $ZURL/status.json | grep -o "{\"source\":\"$FURL\"[^}]*}" > $OUT/flaky.status
kill -TERM $ZPID $FPID 2>/dev/null; wait $ZPID; fst=$?; wait $FPID 2>/dev/null
FETCHES=$(sed -n 's/.*"fetches":\([0-9]*\),.*/\1/p' $OUT/flaky.status); FAILS=$(sed -n 's/.*"failures":\([0-9]*\),.*/\1/p' $OUT/flaky.status)
echo "  the flaky device: ${FETCHES:-?} fetches, ${FAILS:-?} refused"
t "a device that sends truncated trees: refused each time, the last good tree kept: 25 merges of both, 63 lights each" \
  '[ $fst = 0 ] && [ $(grep -c "live 2 " $OUT/flaky.err) -ge 25 ] && [ "$(grep -o "\"count\":[0-9]*" $OUT/flaky.jsonl | sort -u)" = "\"count\":63" ] &&
   [ "${FAILS:-0}" -ge 5 ] && [ "${FETCHES:-0}" -gt "${FAILS:-0}" ] && ! grep -q "^envprobe: \|ERROR\|runtime error" $OUT/flaky.err'

# ---- the PDF merge with a device that serves another count (Pharr, 32): left out with the reason, the others merged
$SAN serve --listen 127.0.0.1:0 --method pharr -n 32 --fps 2 > $OUT/odd.log 2>&1 &
FPID=$!
wait_for 30 'grep -q "http://" $OUT/odd.log'
FURL=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/odd.log | head -n 1)
$SAN merge --watch --method pdf -n 64 --interval-ms 150 --stale-ms 1000 --timeout-ms 400 --serve 127.0.0.1:0 --truth $OUT/corner1.hdr \
  $OUT/corner0.hdr $OUT/corner2.hdr $FURL > $OUT/odd.jsonl 2> $OUT/odd.err &
ZPID=$!
wait_for 20 'grep -q "serving http" $OUT/odd.err'
ZURL=$(grep "serving http" $OUT/odd.err | grep -o 'http://127.0.0.1:[0-9]*' | head -n 1)
wait_for 60 '[ $(grep -c "live 2 " $OUT/odd.err) -ge 10 ] && curl -s -m 5 $ZURL/status.json > $OUT/odd.status && grep -q "left out" $OUT/odd.status'
kill -TERM $ZPID $FPID 2>/dev/null; wait $ZPID 2>/dev/null; wait $FPID 2>/dev/null
t "pdf: a device serving another count is left out, with the reason in the log and /status.json; the others are merged (10 merges of two)" \
  '[ $(grep -c "live 2 " $OUT/odd.err) -ge 10 ] && grep -q "left out: [0-9]* lights" $OUT/odd.err && grep -o "{\"source\":\"$FURL\"[^}]*}" $OUT/odd.status | grep -q "\"live\":false,.*left out" && grep -q "\"live\":2," $OUT/odd.status'

# ---- the fault test: four devices, a watching client, one device killed and restarted
start_dev() { # start_dev J [PORT]: device J on PORT (0: any), its URL in dev$J.url
  $BIN serve --camera sim:$OUT/corner$1.hdr --method q2tree -n 256 --fps 3 --listen 127.0.0.1:${2:-0} > $OUT/dev$1.log 2>&1 &
  echo $! > $OUT/dev$1.pid
  i=0; u=""
  while [ $i -lt 100 ] && [ -z "$u" ]; do sleep 0.2; u=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/dev$1.log | head -n 1); i=$((i + 1)); done
  echo "$u" > $OUT/dev$1.url
  i=0; while [ $i -lt 100 ] && [ "$(curl -s -m 5 -o /dev/null -w '%{http_code}' $u/q2tree.bin)" != 200 ]; do sleep 0.2; i=$((i + 1)); done
}
merges_live() { grep -c "live $1 " $OUT/client.err; }
cam_state() { curl -s -m 2 $CURL/status.json | grep -o "{\"source\":\"http://127.0.0.1:$1\"[^}]*}"; }
for j in 0 1 2 3; do start_dev $j; done
URLS=$(cat $OUT/dev0.url $OUT/dev1.url $OUT/dev2.url $OUT/dev3.url | tr '\n' ' ')
echo "devices: $URLS"
$SAN merge --watch --near -n 64 --interval-ms 250 --stale-ms 1500 --timeout-ms 400 --truth $OUT/centre_upper.hdr --serve 127.0.0.1:0 $URLS \
  > $OUT/client.jsonl 2> $OUT/client.err &
CPID=$!
wait_for 20 'grep -q "serving http" $OUT/client.err'
CURL=$(grep -o 'http://127.0.0.1:[0-9]*' $OUT/client.err | head -n 1)
t "the client serves, and merges the four devices (10 merges with all four live)" 'wait_for 60 "[ \$(merges_live 4) -ge 10 ]"'
t "its /status.json lists the four cameras, all live" 'curl -s -m 5 $CURL/status.json > $OUT/status1.json && [ $(grep -o "\"live\":true" $OUT/status1.json | wc -l) = 4 ]'
t "its /lights.json carries the points, /q2tree.bin the merged tree (EPQ2), /probe.hdr is 404" \
  'curl -s -m 5 $CURL/lights.json | grep -q "\"points\":\[{\"pos\"" && [ "$(curl -s -m 5 $CURL/q2tree.bin | head -c 4)" = EPQ2 ] && [ "$(curl -s -m 5 -o /dev/null -w "%{http_code}" $CURL/probe.hdr)" = 404 ]'
PORT2=$(sed 's/.*://' $OUT/dev2.url)
kill -9 $(cat $OUT/dev2.pid); killed=$(date +%s%N)
t "device 2 killed: the client drops it (by construction the stale time, 1.5 s, after its last new frame)" \
  'wait_for 10 "cam_state $PORT2 | grep -q \"\\\"live\\\":false\""'
echo "  dropped after $(( ($(date +%s%N) - killed) / 1000000 )) ms"
before3=$(merges_live 3)
t "while it is away the others carry on: 8 merges of three" 'wait_for 60 "[ \$(merges_live 3) -ge \$((before3 + 8)) ]"'
curl -s -m 5 $CURL/status.json > $OUT/status2.json
start_dev 2 $PORT2
after4=$(merges_live 4)
t "restarted on its port, it is taken back: 8 more merges of four" 'wait_for 60 "[ \$(merges_live 4) -ge \$((after4 + 8)) ]"'
# a device that hangs (SIGSTOP: connections accepted, nothing answered) times out and is dropped too
PORT1=$(sed 's/.*://' $OUT/dev1.url)
kill -STOP $(cat $OUT/dev1.pid)
t "device 1 hung: its requests time out and it is dropped, with the reason in /status.json" \
  'wait_for 15 "cam_state $PORT1 | grep -q \"\\\"live\\\":false\" && cam_state $PORT1 | grep -q \"nothing in 400 ms\""'
kill -CONT $(cat $OUT/dev1.pid)
after4b=$(merges_live 4)
t "resumed, it is taken back: 5 more merges of four" 'wait_for 60 "[ \$(merges_live 4) -ge \$((after4b + 5)) ]"'
kill -TERM $CPID; wait $CPID; cst=$?
for j in 0 1 2 3; do kill -TERM $(cat $OUT/dev$j.pid) 2>/dev/null; done
t "SIGTERM stops the client cleanly (exit 0)" '[ $cst = 0 ]'
N=$(grep -o '"count":[0-9]*' $OUT/client.jsonl | sort -u | tr '\n' ' ')
t "every merged light set kept the count: 60 to 63 lights for 63, never more ($N), before, during and after the outage" \
  '[ -n "$N" ] && (for v in $N; do v=${v#*:}; [ $v -ge 60 ] && [ $v -le 63 ] || exit 1; done)'
# the errors against the centre's map: with all four, with three, with four again
awk '/^merge / { for (i = 1; i < NF; i++) if ($i == "diffuse") { v = $(i + 1); sub("%", "", v) }
      if (!started && $4 != 4) next; started = 1 # merges before every device had answered once
      if ($4 == 4 && !three) a[na++] = v; else if ($4 == 3) { three = 1; b[nb++] = v } else if ($4 == 4) c[nc++] = v }
     function med(x, n,   i, j, t) { if (!n) return -1; for (i = 0; i < n; i++) for (j = i + 1; j < n; j++) if (x[j] < x[i]) { t = x[i]; x[i] = x[j]; x[j] = t }; return x[int(n / 2)] }
     function top(x, n,   i, m) { if (!n) return -1; m = 0; for (i = 0; i < n; i++) if (x[i] > m) m = x[i]; return m }
     END { printf "%s %s %s %s %s %s\n", med(a, na), top(b, nb), med(c, nc), na, nb, nc }' $OUT/client.err > $OUT/errors.txt
read eA eB eC nA nB nC < $OUT/errors.txt
echo "  diffuse error against the centre: all four $eA% (median of $nA), three at most $eB% ($nB merges), four again $eC% (median of $nC)"
echo "  (each device's own lights are about 7.9% off its own map: the simulated camera's fisheye and fusion, not the merge)"
t "the error stays bounded while a camera is away (at most 2 points over the four's) and comes back (within 0.5 points)" \
  'awk "BEGIN { exit !($nA >= 5 && $nB >= 8 && $nC >= 8 && $eB <= $eA + 2 && $eC <= $eA + 0.5) }"'
grep -q "ERROR: AddressSanitizer\|runtime error" $OUT/client.err && bad "the client under ASan/UBSan reported an error" || ok "the client ran clean under ASan and UBSan"
echo "merge: $pass passed, $fail failed"
[ $fail -eq 0 ]
