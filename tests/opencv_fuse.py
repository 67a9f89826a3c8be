#!/usr/bin/python3
# SPDX-License-Identifier: MIT
"""Fusion against OpenCV's MergeDebevec on the same simulated burst (make bench).
usage: opencv_fuse.py BURST_DIR OUR_PROBE.hdr OUR_MS
Merges DIR/frame*.png with DIR/times.txt and the true response (DIR/response.txt), remaps the
HDR frame onto the 360x90 polar probe with the lens of DIR/lens.txt (equidistant, bilinear,
cv2.remap), and compares both probes with DIR/truth.hdr."""
import sys, time, os
import numpy as np
import cv2

d, ours_path, ours_ms = sys.argv[1], sys.argv[2], float(sys.argv[3])
times = np.array([float(t) for t in open(os.path.join(d, 'times.txt')).read().split()], dtype=np.float32)
frames = [cv2.imread(os.path.join(d, 'frame%d.png' % k)) for k in range(len(times))]  # BGR, as OpenCV wants
lens = {}
for line in open(os.path.join(d, 'lens.txt')):
    f = line.split('#')[0].split()
    if f: lens[f[0]] = f[1:]
resp, on = [], False
for line in open(os.path.join(d, 'response.txt')):
    f = line.split('#')[0].split()
    if f and f[0] == 'response': on, f = True, f[1:]
    if on: resp += [float(v) for v in f if v[0] in '0123456789.']
resp = np.array(resp[:256], dtype=np.float32)
resp[0] = resp[1] * 0.5  # OpenCV takes logs of the response
response = np.repeat(resp.reshape(256, 1, 1), 3, axis=2)
merge = cv2.createMergeDebevec()
runs = []
for _ in range(5):
    t0 = time.perf_counter()
    hdr = merge.process(frames, times.copy(), response)
    runs.append((time.perf_counter() - t0) * 1e3)
cv_ms = sorted(runs)[2]
# the probe: equidistant lens, pixel (u, v) at theta = (pi/2)(v+.5)/90, phi = 2pi(u+.5)/360
cx, cy = float(lens['centre'][0]), float(lens['centre'][1])
fl, rot = float(lens['focal'][0]), np.radians(float(lens['rotation'][0]))
scale = float(lens['scale'][0])
v, u = np.mgrid[0:90, 0:360].astype(np.float32)
th, ph = (np.pi / 2) * (v + 0.5) / 90, 2 * np.pi * (u + 0.5) / 360 - rot
mx, my = (cx + fl * th * np.cos(ph)).astype(np.float32), (cy + fl * th * np.sin(ph)).astype(np.float32)
t0 = time.perf_counter()
cvprobe = cv2.remap(hdr, mx, my, cv2.INTER_LINEAR) * scale
remap_ms = (time.perf_counter() - t0) * 1e3
truth = cv2.imread(os.path.join(d, 'truth.hdr'), cv2.IMREAD_UNCHANGED).astype(np.float64)
ours = cv2.imread(ours_path, cv2.IMREAD_UNCHANGED).astype(np.float64)
w = np.array([0.0722, 0.7152, 0.2126])
yt, yo, yc = truth @ w, ours @ w, cvprobe.astype(np.float64) @ w
ok = yt > 0
eo, ec = np.median(np.abs(yo - yt)[ok] / yt[ok]), np.median(np.abs(yc - yt)[ok] / yt[ok])
print("fusion,method,median_error_percent,ms")
print("fusion,envprobe (integer; fused at remap),%.3f,%.3f" % (100 * eo, ours_ms))
print("fusion,OpenCV MergeDebevec + cv2.remap (float),%.3f,%.3f" % (100 * ec, cv_ms + remap_ms))
print("fusion,ratio OpenCV/envprobe,%.3f,%.3f" % (ec / eo, (cv_ms + remap_ms) / ours_ms))
