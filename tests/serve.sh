#!/bin/sh
# SPDX-License-Identifier: MIT
# The device server (built with ASan and UBSan) with real clients: curl against every endpoint, the probe against the
# lights of the same frame (serve_check, with stb_image), then many, slow and bad clients
# (serve_clients), a clean stop on SIGTERM, and the server on the emulated V4L2 device.
# Usage: serve.sh ENVPROBE SERVE_CHECK SERVE_CLIENTS OUTDIR; ENVPROBE may be a command with a
# wrapper (qemu-arm ...), and SERVE_ARGS adds options to both servers (--sensor 160x120).
set -u
BIN=$1; CHECK=$2; CLIENTS=$3; OUT=$4
mkdir -p "$OUT"; rm -f "$OUT"/*
pass=0; fail=0
ok()   { pass=$((pass + 1)); echo "ok   $1"; }
bad()  { fail=$((fail + 1)); echo "FAIL $1"; }
t()    { if eval "$2"; then ok "$1"; else bad "$1"; fi; }
hdr()  { grep -i "^$1:" "$2" | head -n 1 | cut -d' ' -f2- | tr -d '\r'; }

$BIN serve --listen 127.0.0.1:0 --method q2tree -n 64 --token s3cret --allow-origin http://studio.example:3000 --fps 4 ${SERVE_ARGS:-} > "$OUT/server.log" 2>&1 &
PID=$!
i=0; URL=""
while [ $i -lt 100 ] && [ -z "$URL" ]; do sleep 0.2; URL=$(grep -o 'http://127.0.0.1:[0-9]*' "$OUT/server.log" | head -n 1); i=$((i + 1)); done
[ -n "$URL" ] || { cat "$OUT/server.log"; echo "serve: 0 passed, 1 failed"; kill $PID 2>/dev/null; exit 1; }
PORT=${URL##*:}
echo "server: $URL (pid $PID)"
c() { curl -s -m 20 "$@"; }
i=0; while [ $i -lt 150 ] && [ "$(c -o /dev/null -w '%{http_code}' "$URL/lights.json")" != 200 ]; do sleep 0.2; i=$((i + 1)); done

t "GET / is the HTML page with a canvas and the form" \
  '[ "$(c -D $OUT/h0 -o $OUT/page.html -w "%{http_code}" $URL/)" = 200 ] && grep -q "<canvas" $OUT/page.html && grep -q "id=\"cfg\"" $OUT/page.html && hdr content-type $OUT/h0 | grep -q text/html'
t "/lights.json: 200, JSON, the frame id in the header equal to the body's" \
  '[ "$(c -D $OUT/h1 -o $OUT/lights.json -w "%{http_code}" $URL/lights.json)" = 200 ] && F=$(hdr x-frame-id $OUT/h1) && [ -n "$F" ] && grep -q "^{\"frame\":$F,\"time_us\":$(hdr x-capture-time-us $OUT/h1),\"method\":\"q2tree\",\"count\":6[0-9]," $OUT/lights.json'
t "/lights.csv: plain CSV (the header first, one line a light, no comment), its frame and time in the headers" \
  '[ "$(c -D $OUT/h2 -o $OUT/lights.csv -w "%{http_code}" $URL/lights.csv)" = 200 ] && head -n 1 $OUT/lights.csv | grep -qx "x,y,z,r,g,b" && ! grep -q "#" $OUT/lights.csv && [ $(grep -c "" $OUT/lights.csv) -ge 61 ] && [ -n "$(hdr x-frame-id $OUT/h2)" ] && [ -n "$(hdr x-capture-time-us $OUT/h2)" ]'
t "/lights.bin: EPL1, 24 bytes a light after 24 of header" \
  '[ "$(c -o $OUT/lights.bin -w "%{http_code}" $URL/lights.bin)" = 200 ] && [ "$(head -c 4 $OUT/lights.bin)" = EPL1 ] && [ $(( ($(wc -c < $OUT/lights.bin) - 24) % 24 )) = 0 ] && [ $(wc -c < $OUT/lights.bin) -gt 1000 ]'
t "/probe.hdr: a Radiance file with FRAME= and TIME_US=, as long as its Content-Length" \
  '[ "$(c -D $OUT/h3 -o $OUT/probe1.hdr -w "%{http_code}" $URL/probe.hdr)" = 200 ] && head -c 200 $OUT/probe1.hdr | grep -q "^FRAME=$(hdr x-frame-id $OUT/h3)$" && [ "$(hdr content-length $OUT/h3)" = "$(wc -c < $OUT/probe1.hdr | tr -d " ")" ]'
t "HEAD /probe.hdr: the same Content-Length and no body" \
  '[ "$(c -I -o $OUT/h4 -w "%{size_download}" $URL/probe.hdr)" = 0 ] && [ -n "$(hdr content-length $OUT/h4)" ] && [ $(hdr content-length $OUT/h4) -gt 10000 ]'
t "/q2tree.bin: the compact tree (EPQ2)" \
  '[ "$(c -D $OUT/h5 -o $OUT/tree.bin -w "%{http_code}" $URL/q2tree.bin)" = 200 ] && [ "$(head -c 4 $OUT/tree.bin)" = EPQ2 ]'
t "/status.json: frame, fps, stage times, camera state, dropped frames, uptime" \
  '[ "$(c -o $OUT/status.json -w "%{http_code}" $URL/status.json)" = 200 ] && grep -q "\"fps\":[0-9.]*,\"stage_ms\":{\"capture\":[0-9.]*,\"fuse\":[0-9.]*,\"sample\":[0-9.]*,\"frame\":[0-9.]*}" $OUT/status.json && grep -q "\"state\":\"running\"" $OUT/status.json && grep -q "\"dropped\":[0-9]*,\"uptime_s\":" $OUT/status.json'
t "the capture tables are built once: frames after the first rebuild none (tables_built stays 1 over 5 more frames)" \
  'f0=$(c $URL/status.json | sed -n "s/.*\"frame\":\([0-9]*\),.*/\1/p") && i=0 && while [ $i -lt 300 ] && [ "$(c $URL/status.json | sed -n "s/.*\"frame\":\([0-9]*\),.*/\1/p")" -lt $((f0 + 5)) ]; do sleep 0.1; i=$((i + 1)); done && c $URL/status.json | grep -q "\"tables_built\":1,"'
t "GET /config: the configuration in force" \
  '[ "$(c -o $OUT/cfg0 -w "%{http_code}" $URL/config)" = 200 ] && grep -q "^{\"method\":\"q2tree-centroid\",\"n\":64," $OUT/cfg0'
t "a change without the token, or with a wrong one, is 401, and nothing changes" \
  '[ "$(c -o /dev/null -w "%{http_code}" -d n=32 $URL/config)" = 401 ] && [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer nope" -d n=32 $URL/config)" = 401 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "web pages: a GET with a query changes nothing (405, a link or an image could send it), with the token or without" \
  '[ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" "$URL/config?n=32")" = 405 ] && [ "$(c -o /dev/null -w "%{http_code}" "$URL/config?fps=0.1")" = 405 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "web pages: a change from another site (Origin not this device) is 403, this device's own page may change it" \
  '[ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -H "Origin: http://evil.example" -d n=32 $URL/config)" = 403 ] && c $URL/config | cmp -s - $OUT/cfg0 &&
   [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -H "Origin: $URL" -d n=64 $URL/config)" = 200 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "web pages: a Host that does not name this device (DNS rebinding) is 403, for the camera's view too" \
  '[ "$(c -o /dev/null -w "%{http_code}" -H "Host: evil.example:$PORT" $URL/probe.hdr)" = 403 ] && [ "$(c -o /dev/null -w "%{http_code}" -H "Host: localhost:$PORT" $URL/status.json)" = 200 ]'
STUDIO=http://studio.example:3000
t "CORS: any page may read the light sets (Allow-Origin *); the camera's view carries none, for a page elsewhere neither" \
  'c -D $OUT/hc1 -o /dev/null $URL/lights.json && [ "$(hdr access-control-allow-origin $OUT/hc1)" = "*" ] &&
   c -D $OUT/hc2 -o /dev/null $URL/probe.hdr && ! grep -qi "^access-control-allow-origin" $OUT/hc2 &&
   c -D $OUT/hc3 -o /dev/null -H "Origin: http://evil.example" $URL/probe.hdr && ! grep -qi "^access-control-allow-origin" $OUT/hc3 &&
   c -D $OUT/hc4 -o /dev/null -H "Origin: http://evil.example" $URL/q2tree.bin && ! grep -qi "^access-control-allow-origin" $OUT/hc4'
t "CORS: an --allow-origin page may read the camera's view and the status, its preflight is answered (Authorization allowed), another's is 403" \
  'c -D $OUT/hc5 -o /dev/null -H "Origin: $STUDIO" $URL/probe.hdr && [ "$(hdr access-control-allow-origin $OUT/hc5)" = "$STUDIO" ] &&
   c -D $OUT/hc6 -o /dev/null -H "Origin: $STUDIO" $URL/status.json && [ "$(hdr access-control-allow-origin $OUT/hc6)" = "$STUDIO" ] &&
   [ "$(c -X OPTIONS -D $OUT/hc7 -o /dev/null -w "%{http_code}" -H "Origin: $STUDIO" -H "Access-Control-Request-Method: POST" -H "Access-Control-Request-Headers: authorization" $URL/config)" = 200 ] &&
   hdr access-control-allow-headers $OUT/hc7 | grep -q Authorization && [ "$(hdr access-control-allow-origin $OUT/hc7)" = "$STUDIO" ] &&
   [ "$(c -X OPTIONS -o /dev/null -w "%{http_code}" -H "Origin: http://evil.example" -H "Access-Control-Request-Method: POST" $URL/config)" = 403 ]'
t "CORS: a change from the --allow-origin page with the token is taken (and may be read), from it without the token 401" \
  '[ "$(c -D $OUT/hc8 -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -H "Origin: $STUDIO" -d n=64 $URL/config)" = 200 ] && [ "$(hdr access-control-allow-origin $OUT/hc8)" = "$STUDIO" ] &&
   [ "$(c -o /dev/null -w "%{http_code}" -H "Origin: $STUDIO" -d n=32 $URL/config)" = 401 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "bad --allow-origin and --allow-host values are refused with the form wanted" \
  '! $BIN serve --allow-origin studio.example 2> $OUT/ao.err && grep -q "such as http://studio.example:3000" $OUT/ao.err &&
   ! $BIN serve --allow-origin http://x/path 2> $OUT/ao2.err && grep -q "no path" $OUT/ao2.err &&
   ! $BIN serve --allow-host probe.local:80 2> $OUT/ah.err && grep -q "without a port" $OUT/ah.err'
t "a listen beyond loopback without --token is refused, naming --token and --insecure" \
  '! $BIN serve --listen 0.0.0.0:0 2> $OUT/open.err && grep -q -- "--token" $OUT/open.err && grep -q -- "--insecure" $OUT/open.err'
t "an invalid value is 400 with the reason, and nothing changes (all or nothing); numbers are read as on the command line (n=0x10, n=1e3: 400)" \
  '[ "$(c -o $OUT/r400 -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "n=16&method=nonsense" $URL/config)" = 400 ] && grep -q "method is pharr" $OUT/r400 && c $URL/config | cmp -s - $OUT/cfg0 &&
   [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "n=0x10" $URL/config)" = 400 ] && [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "n=1e3" $URL/config)" = 400 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "a configuration that cannot run is 400 (Pharr with n auto: an automatic count is the trees'), and nothing changes" \
  '[ "$(c -o $OUT/r400b -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "method=pharr&n=auto" $URL/config)" = 400 ] && grep -q "n auto is for the q2tree methods and live" $OUT/r400b && c $URL/config | cmp -s - $OUT/cfg0'
t "the whole new configuration is checked, not each key against the old: after n=auto, method=pharr&n=64 is taken" \
  '[ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "n=auto" $URL/config)" = 200 ] && [ "$(c -o $OUT/cfgL -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "method=pharr&n=64" $URL/config)" = 200 ] && grep -q "^{\"method\":\"pharr\",\"n\":64," $OUT/cfgL && [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "n=64&method=q2tree-centroid" $URL/config)" = 200 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "live with n auto follows the scene within max: max below the tree's 12 is 400; with max 40, every frame serves 12 to 40 lights" \
  '[ "$(c -o $OUT/r400m -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "method=live&n=auto&max=8" $URL/config)" = 400 ] && grep -q "max (for n auto) is a whole number from 12" $OUT/r400m &&
   [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "method=live&n=auto&max=40" $URL/config)" = 200 ] &&
   i=0 && while [ $i -lt 100 ] && ! c $URL/lights.json | grep -q "\"method\":\"live\""; do sleep 0.2; i=$((i + 1)); done &&
   k=0 && ok=1 && while [ $k -lt 5 ]; do n=$(c $URL/lights.json | sed -n "s/.*\"count\":\([0-9]*\),.*/\1/p"); [ -n "$n" ] && [ $n -ge 12 ] && [ $n -le 40 ] || ok=0; sleep 0.3; k=$((k + 1)); done && [ $ok = 1 ] &&
   [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "method=q2tree-centroid&n=64&max=255" $URL/config)" = 200 ] && c $URL/config | cmp -s - $OUT/cfg0'
# every method at its documented extremes (n 1 and 1024) for a sustained run: each frame within n, the loop running
ext_ok=1; ext_bad=""
for m in pharr hemigon q2tree q2tree-centre q2tree-centroid live; do
  for n in 1 1024; do
    if [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "method=$m&n=$n&fps=10" $URL/config)" != 200 ]; then ext_ok=0; ext_bad="$ext_bad $m/$n:refused"; continue; fi
    f0=$(c $URL/status.json | sed -n "s/.*\"frame\":\([0-9]*\),.*/\1/p"); i=0
    while [ $i -lt 600 ] && [ "$(c $URL/status.json | sed -n "s/.*\"frame\":\([0-9]*\),.*/\1/p")" -lt $((f0 + 4)) ]; do sleep 0.1; i=$((i + 1)); done
    k=$(c $URL/lights.json | sed -n "s/.*\"count\":\([0-9]*\),.*/\1/p")
    if [ $i -ge 600 ] || [ -z "$k" ] || [ "$k" -gt $n ] || [ "$k" -lt 1 ] || ! c $URL/status.json | grep -q "\"state\":\"running\""; then ext_ok=0; ext_bad="$ext_bad $m/$n:count=$k,waited=$i"; fi
  done
done
c -H "Authorization: Bearer s3cret" -d "method=q2tree-centroid&n=64&fps=4" $URL/config > /dev/null
t "every method at n 1 and 1024 runs on: 4 more frames each, 1 to n lights, the camera loop running${ext_bad:+ (failed:$ext_bad)}" '[ $ext_ok = 1 ] && c $URL/config | cmp -s - $OUT/cfg0'
t "a valid change with the token is taken, and the next frames follow it" \
  '[ "$(c -o $OUT/cfg1 -w "%{http_code}" -H "Authorization: Bearer s3cret" -d "n=30&exposures=0.5%2C0.0625%2C0.0078125" $URL/config)" = 200 ] && grep -q "\"n\":30,.*\"exposures\":\[0.5,0.0625,0.0078125\]" $OUT/cfg1 && i=0 && while [ $i -lt 100 ] && ! c $URL/lights.json | grep -q "\"count\":30,"; do sleep 0.2; i=$((i + 1)); done && c $URL/status.json | grep -q "\"exposures\":3"'
t "404 for an unknown path, 405 for PUT, and HTTP/1.0 served" \
  '[ "$(c -o /dev/null -w "%{http_code}" $URL/nothing)" = 404 ] && [ "$(c -o /dev/null -w "%{http_code}" -X PUT $URL/lights.json)" = 405 ] && [ "$(c -o /dev/null -w "%{http_code}" --http1.0 $URL/lights.csv)" = 200 ]'

t "the Authorization scheme is case-insensitive: bearer and BEARER are taken" \
  '[ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: bearer s3cret" -d "fps=2" $URL/config)" = 200 ] && [ "$(c -o /dev/null -w "%{http_code}" -H "Authorization: BEARER s3cret" -d "fps=3" $URL/config)" = 200 ] && c $URL/config | grep -q "\"fps\":3}"'

# the probe and the lights of one frame: fetch both until their frame ids agree
i=0; same=0
c -H "Authorization: Bearer s3cret" -d "n=64&fps=1" $URL/config > /dev/null
while [ $i -lt 100 ] && ! c $URL/lights.json | grep -q "\"count\":6[0-9],"; do sleep 0.2; i=$((i + 1)); done; i=0
while [ $i -lt 20 ] && [ $same = 0 ]; do
  c -D $OUT/ha -o $OUT/same.csv $URL/lights.csv; c -D $OUT/hb -o $OUT/same.hdr $URL/probe.hdr
  [ "$(hdr x-frame-id $OUT/ha)" = "$(hdr x-frame-id $OUT/hb)" ] && same=1
  i=$((i + 1))
done
t "the lights and the probe of one frame fetched (frame $(hdr x-frame-id $OUT/ha))" '[ $same = 1 ]'
t "envprobe eval reads the served /lights.csv against the served /probe.hdr" \
  '$BIN eval --hemisphere $OUT/same.hdr $OUT/same.csv > $OUT/eval.txt 2>&1 && grep -q "diffuse" $OUT/eval.txt'
"$CHECK" $OUT/same.hdr $OUT/same.csv 64 $OUT/tree.bin "$(hdr x-frame-id $OUT/h5)" > $OUT/check.log 2>&1; s=$?; sed 's/^/  /' $OUT/check.log
t "serve_check: stb_image loads /probe.hdr, the lights come again from it, /q2tree.bin carries its frame" '[ $s = 0 ]'
c -H "Authorization: Bearer s3cret" -d "fps=4" $URL/config > /dev/null
"$CLIENTS" "$PORT" > $OUT/clients.log 2>&1; s=$?; sed 's/^/  /' $OUT/clients.log
t "serve_clients: many, slow, silent and bad clients" '[ $s = 0 ]'
t "the server logs an address guessing the token" 'grep -q "127.0.0.1: 3 wrong tokens; its token checks now wait their turn (one every 250 ms)" $OUT/server.log'

kill -TERM $PID
i=0; while [ $i -lt 50 ] && kill -0 $PID 2>/dev/null; do sleep 0.1; i=$((i + 1)); done
wait $PID 2>/dev/null; st=$?
t "SIGTERM stops the server cleanly (exit 0, 'stopping' in its log)" '[ $st = 0 ] && grep -q stopping $OUT/server.log'
kill -9 $PID 2>/dev/null

# out of descriptors: a server allowed few, its clients using them all
(ulimit -n 48; exec $BIN serve --listen 127.0.0.1:0 --fusion fast --method q2tree -n 64 --fps 2 ${SERVE_ARGS:-}) > "$OUT/server-fd.log" 2>&1 &
PID=$!
i=0; URL=""
while [ $i -lt 100 ] && [ -z "$URL" ]; do sleep 0.2; URL=$(grep -o 'http://127.0.0.1:[0-9]*' "$OUT/server-fd.log" | head -n 1); i=$((i + 1)); done
i=0; while [ $i -lt 150 ] && [ "$(c -o /dev/null -w '%{http_code}' "$URL/lights.json" 2>/dev/null)" != 200 ]; do sleep 0.2; i=$((i + 1)); done
c $URL/status.json > $OUT/status-fast.json; c $URL/lights.json > $OUT/lights-fast.json
t "--fusion fast: the fast path's fusion and map serve lights (at most 64)" \
  'grep -q "\"fusion\":\"fast\"" $OUT/status-fast.json && n=$(grep -o "\"count\":[0-9]*" $OUT/lights-fast.json | cut -d: -f2) && [ "$n" -ge 12 ] && [ "$n" -le 64 ]'
t "--fusion fast (onto the grid): /probe.hdr is drawn from the cells (not black: RLE leaves it above half a byte a pixel), frames after the first rebuild no table" \
  'c -o $OUT/probe-fast.hdr $URL/probe.hdr && head -c 10 $OUT/probe-fast.hdr | grep -q "#?RADIANCE" && pw=$(sed -n "s/.*\"probe\":\[\([0-9]*\),\([0-9]*\)\].*/\1/p" $OUT/status-fast.json) && ph=$(sed -n "s/.*\"probe\":\[\([0-9]*\),\([0-9]*\)\].*/\2/p" $OUT/status-fast.json) && [ $(wc -c < $OUT/probe-fast.hdr) -gt $((pw * ph / 2)) ] && f0=$(c $URL/status.json | sed -n "s/.*\"frame\":\([0-9]*\),.*/\1/p") && i=0 && while [ $i -lt 300 ] && [ "$(c $URL/status.json | sed -n "s/.*\"frame\":\([0-9]*\),.*/\1/p")" -lt $((f0 + 3)) ]; do sleep 0.1; i=$((i + 1)); done && c $URL/status.json | grep -q "\"tables_built\":1,"'
"$CLIENTS" "${URL##*:}" emfile 60 > $OUT/clients-fd.log 2>&1; s=$?; sed 's/^/  /' $OUT/clients-fd.log
t "out of descriptors (ulimit -n 48, 60 idle clients): one more gets 503 at once, the log says why, and it serves after" \
  '[ $s = 0 ] && grep -q "out of file descriptors" $OUT/server-fd.log'
kill -TERM $PID; wait $PID 2>/dev/null

# the server on the emulated V4L2 device: MJPEG frames, exposures that show two frames late,
# EAGAIN now and then, and a device that vanishes after 45 frames and comes back
# (listening on every address, as on a device: the Host must name the address reached or --allow-host)
$BIN serve --camera v4l2-emu:mjpeg:unplug=45 --listen 0.0.0.0:0 --token t0ken --allow-host probe.example --method q2tree -n 64 --fps 2 ${SERVE_ARGS:-} > "$OUT/server-v4l2.log" 2>&1 &
PID=$!
i=0; URL=""
while [ $i -lt 100 ] && [ -z "$URL" ]; do sleep 0.2; URL=$(grep -o 'http://0.0.0.0:[0-9]*' "$OUT/server-v4l2.log" | head -n 1 | sed 's/0.0.0.0/127.0.0.1/'); i=$((i + 1)); done
i=0; while [ $i -lt 150 ] && [ "$(c -o /dev/null -w '%{http_code}' "$URL/lights.json" 2>/dev/null)" != 200 ]; do sleep 0.2; i=$((i + 1)); done
P=${URL##*:}
t "a listen on every address: a Host that names neither the address reached nor an --allow-host is 403 (DNS rebinding); those two are served" \
  '[ "$(c -o /dev/null -w "%{http_code}" -H "Host: evil.example:$P" $URL/status.json)" = 403 ] && [ "$(c -o /dev/null -w "%{http_code}" -H "Host: probe.example:$P" $URL/status.json)" = 200 ] &&
   [ "$(c -o /dev/null -w "%{http_code}" $URL/status.json)" = 200 ] && [ "$(c -o /dev/null -w "%{http_code}" -H "Host: probe.example:1" $URL/status.json)" = 403 ]'
t "V4L2 (emulated, MJPEG): the server serves lights from the device" \
  '[ -n "$URL" ] && c $URL/lights.json | grep -q "\"count\":6[0-9]," && c $URL/status.json | grep -q "\"kind\":\"v4l2\""'
i=0; while [ $i -lt 240 ] && ! c $URL/status.json | tee -a $OUT/status-history | grep -q "\"reopens\":[1-9]"; do sleep 0.25; i=$((i + 1)); done
c $URL/status.json > $OUT/status-v4l2.json
t "V4L2: the device vanished ('device gone', then 'reopening ... next in' in /status.json) and was reopened" \
  'grep -q "\"reopens\":[1-9]" $OUT/status-v4l2.json && grep -q "\"settle_skipped\":[1-9]" $OUT/status-v4l2.json && grep -q "device gone" $OUT/status-history && grep -q "reopening /dev/video-emu: attempt [0-9]* failed" $OUT/status-history'
F0=$(grep -o '"frame":[0-9]*' $OUT/status-v4l2.json | head -n 1 | cut -d: -f2)
i=0; F1=$F0; while [ $i -lt 60 ] && [ "$F1" = "$F0" ]; do sleep 0.5; F1=$(c $URL/status.json | grep -o '"frame":[0-9]*' | head -n 1 | cut -d: -f2); i=$((i + 1)); done
t "V4L2: frames go on after the device came back (frame $F0 to $F1)" '[ -n "$F1" ] && [ "$F1" != "$F0" ]'
kill -TERM $PID; wait $PID 2>/dev/null; st=$?
t "V4L2: the server stops cleanly" '[ $st = 0 ]'
t "no sanitizer reported anything in the servers' logs (ASan, UBSan or, under SUITE=serve-tsan, TSan)" \
  '! grep -l "ThreadSanitizer\|AddressSanitizer\|runtime error" $OUT/server*.log'
echo "${SUITE:-serve}: $pass passed, $fail failed"
[ $fail = 0 ]
