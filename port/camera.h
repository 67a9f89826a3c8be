/* SPDX-License-Identifier: MIT */
/* A camera as the device sees it: bursts of bracketed exposures, each burst's frames in the
 * camera's own buffers until its next burst. The V4L2 camera (port/linux/v4l2.h), the simulated
 * camera (port/sim/device.h) and a burst directory loaded once (port/tools) each give one, and
 * the server (port/linux/serve.c) knows no other. An implementation puts a port_camera first in
 * its own struct, so its functions can cast the pointer back. */
#ifndef EP_PORT_CAMERA_H
#define EP_PORT_CAMERA_H
#include <stddef.h>
#include <stdint.h>
#include "../envprobe.h"

typedef struct {                  /* one burst, as the camera took it */
    const uint8_t *const *frames; /* n frames of stride bytes a row, in format */
    size_t stride;
    int format;                   /* EP_PIX_* */
    const double *times;          /* the exposures it took, in seconds */
    unsigned n;
} port_burst;

typedef struct port_camera port_camera;
struct port_camera {
    const char *kind;             /* "sim", "burst" or "v4l2", for /status.json (never NULL) */
    ep_calib cal;                 /* its lens and response */
    unsigned nexp;                /* the bracket it takes unless told otherwise */
    double times[EP_MAX_FRAMES];  /* seconds, longest first */
    unsigned skipped, retries, reopens; /* frames skipped while exposures settled, calls retried, reopens */
    /* One burst at t_s seconds from the start (the scene's clock where it is simulated) with
     * times[n], or with n 0 its own bracket. 0, or 1 with why (the camera may come back: the
     * caller tries again later). */
    int (*burst)(port_camera *c, double t_s, const double *times, unsigned n, port_burst *out, char *why, size_t cap);
    void (*close)(port_camera *c);
};
#endif
