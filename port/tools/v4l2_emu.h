/* SPDX-License-Identifier: MIT */
/* An emulated V4L2 device in user space: it speaks the ioctl protocol the V4L2 port uses
 * (capabilities, formats, controls, mmap buffers, QBUF/DQBUF, streaming) and renders the
 * simulated camera at the exposure asked for, which shows `latency` frames late as on a real
 * sensor. It can also lack the exposure controls, fail with EAGAIN now and then, and vanish
 * (ENODEV) and come back, to test the port's handling. One device; a host tool. */
#ifndef EP_V4L2_EMU_H
#define EP_V4L2_EMU_H
#include "../sim/camera.h"
#include "../linux/v4l2.h"

typedef struct {
    sim_camera cam;             /* its lens, response and scene; times are ignored (the port sets exposures) */
    const float *map;
    int mw, mh;
    uint32_t fourcc;            /* the one format it offers: V4L2_PIX_FMT_YUYV, _UYVY, _RGB24 or _MJPEG */
    unsigned latency;           /* frames until a new exposure shows (2) */
    int no_exposure;            /* 1: no V4L2_CID_EXPOSURE_ABSOLUTE */
    unsigned eagain_every;      /* every n-th DQBUF fails with EAGAIN first (0: never) */
    unsigned unplug_after;      /* frames until the device vanishes (0: never) */
    unsigned unplug_opens;      /* opens that fail after it vanished, before it is back */
    unsigned back_w, back_h;    /* the frame size it comes back with (0: the same) */
} v4l2_emu_cfg;

extern const v4l2_sys v4l2_emu_sys;
#define V4L2_EMU_PATH "/dev/video-emu"
/* Sets the device up (before any open). */
void v4l2_emu_setup(const v4l2_emu_cfg *cfg);
/* Frames rendered, and the exposure (100 µs units) of the last one. */
unsigned v4l2_emu_frames(int32_t *last_units);
/* The exposure (100 µs units) frame seq was rendered with; -1 when unknown (too old, or not yet). */
int32_t v4l2_emu_exposure(uint32_t seq);
#endif
