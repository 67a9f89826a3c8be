/* SPDX-License-Identifier: MIT */
/* A V4L2 camera (Linux: the N900's /dev/video0, UVC webcams): capabilities, format
 * negotiation, mmap streaming, manual exposure, and bursts of exposures with the frames a
 * new exposure needs to settle skipped. Every system call goes through a v4l2_sys table, so
 * the same code runs against the kernel or against an emulated device (port/tools/v4l2_emu.c). */
#ifndef EP_V4L2_H
#define EP_V4L2_H
#include <poll.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>
#include "../camera.h"

typedef struct {
    int (*open)(const char *path, int flags);
    int (*close)(int fd);
    int (*ioctl)(int fd, unsigned long request, void *arg);
    void *(*mmap)(void *addr, size_t len, int prot, int flags, int fd, off_t offset);
    int (*munmap)(void *addr, size_t len);
    int (*poll)(struct pollfd *fds, nfds_t n, int timeout_ms);
} v4l2_sys;

extern const v4l2_sys v4l2_kernel; /* the real calls */

#define V4L2_MAX_BUFFERS 4

typedef struct {
    const v4l2_sys *sys;
    char path[128];
    int fd;
    unsigned w, h;              /* negotiated size */
    uint32_t fourcc;            /* negotiated pixel format (V4L2_PIX_FMT_*) */
    int ep_format;              /* EP_PIX_* the frames are handed on as (MJPEG: decoded to RGB888) */
    size_t stride;              /* bytes a row of a frame handed on */
    struct { void *start; size_t len; } buf[V4L2_MAX_BUFFERS];
    unsigned nbuf;
    int32_t exp_min, exp_max;   /* V4L2_CID_EXPOSURE_ABSOLUTE's range, 100 µs units */
    int has_gain;
    int32_t gain;               /* the gain in force (the device's default) */
    unsigned settle_max;        /* frames to wait at most for a new exposure to show (default 6) */
    unsigned skipped;           /* frames skipped while exposures settled, all bursts */
    unsigned retries;           /* EINTR and EAGAIN retried */
    uint32_t seq[8];            /* the last burst: the driver's sequence number of each frame taken */
    double last_mean, last_t;   /* the last frame taken, and its exposure: what a new exposure must move away from */
    char why[256];              /* the last error */
} v4l2_cam;

/* Opens path, checks it captures and streams, negotiates a format (YUYV, UYVY, RGB24, then MJPEG)
 * near w x h, maps the buffers, sets manual exposure and starts streaming. 0, or -1 with c->why. */
int v4l2_open(v4l2_cam *c, const v4l2_sys *sys, const char *path, unsigned w, unsigned h);
/* A burst: for each time (seconds, at most 8), sets the exposure, skips the frames taken before
 * it showed (the mean code must change as the exposure did, and then hold), and copies one
 * frame into frames[k] (stride bytes x h, in ep_format). times_out gets the exposures the
 * device took (its 100 µs steps). 0; -1 with c->why; -2 when the device is gone (ENODEV). */
int v4l2_burst(v4l2_cam *c, const double *times, unsigned n, uint8_t *const *frames, double *times_out);
void v4l2_close(v4l2_cam *c);

/* A V4L2 camera as a device's camera (port/camera.h): opened at its calibration's size, and when
 * it goes (unplugged, ENODEV) reopened from the next bursts on, 0.5, 1, 2 ... 8 s apart. */
typedef struct {
    port_camera base;           /* first: the camera functions cast back to this */
    v4l2_cam v4l2;
    const v4l2_sys *sys;
    char path[128];
    int up;                     /* open and streaming */
    unsigned attempt;           /* reopening: attempts failed so far */
    double retry_at_s;          /* and the time of the next (CLOCK_MONOTONIC) */
    char state[300];            /* why the camera is down, while it is */
    unsigned skipped0, retries0; /* the counters of the opens before this one (an open clears them) */
    uint8_t *frames[EP_MAX_FRAMES];
    size_t frame_bytes;
    double got[EP_MAX_FRAMES];  /* the exposures the device took */
} v4l2_device;

/* Opens path through sys as d, for calibration cal and the bracket times[n] (seconds) until one
 * is asked for; the device must give frames of the calibration's size. 0, or 1 with why. */
int v4l2_device_open(v4l2_device *d, const v4l2_sys *sys, const char *path, const ep_calib *cal, const double *times, unsigned n,
                     char *why, size_t cap);
#endif
