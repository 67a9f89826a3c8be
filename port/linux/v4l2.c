/* SPDX-License-Identifier: MIT */
/* The V4L2 camera: see v4l2.h. */
#include "v4l2.h"
#include "../../envprobe.h"

#include <errno.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>
#include <stb/stb_image.h>

static int k_open(const char *p, int f) { return open(p, f); }
static int k_ioctl(int fd, unsigned long r, void *a) { return ioctl(fd, r, a); }
const v4l2_sys v4l2_kernel = {k_open, close, k_ioctl, mmap, munmap, poll};

static int why(v4l2_cam *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static int why(v4l2_cam *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(c->why, sizeof c->why, fmt, ap);
    va_end(ap);
    return -1;
}

/* ioctl, retried on EINTR and EAGAIN (a non-blocking queue that is momentarily empty). */
static int xioctl(v4l2_cam *c, unsigned long req, void *arg)
{
    int r, tries = 0;
    while ((r = c->sys->ioctl(c->fd, req, arg)) < 0 && (errno == EINTR || errno == EAGAIN) && tries++ < 1000) {
        c->retries++;
        if (errno == EAGAIN) { struct pollfd p = {c->fd, POLLIN, 0}; c->sys->poll(&p, 1, 100); }
    }
    return r;
}

static int set_ctrl(v4l2_cam *c, uint32_t id, int32_t v)
{
    struct v4l2_control ctl;
    memset(&ctl, 0, sizeof ctl);
    ctl.id = id; ctl.value = v;
    return xioctl(c, VIDIOC_S_CTRL, &ctl);
}

int v4l2_open(v4l2_cam *c, const v4l2_sys *sys, const char *path, unsigned w, unsigned h)
{
    static const uint32_t pref[] = {V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_UYVY, V4L2_PIX_FMT_RGB24, V4L2_PIX_FMT_MJPEG};
    struct v4l2_capability cap;
    struct v4l2_format fmt;
    struct v4l2_requestbuffers rb;
    struct v4l2_queryctrl q;
    struct v4l2_fmtdesc fd;
    enum v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    unsigned k, i, have = 0;
    memset(c, 0, sizeof *c);
    c->sys = sys;
    c->fd = -1;
    c->settle_max = 6;
    c->last_mean = -1;
    snprintf(c->path, sizeof c->path, "%s", path);
    if ((c->fd = sys->open(path, O_RDWR | O_NONBLOCK)) < 0) return why(c, "%s: %s", path, strerror(errno));
    if (xioctl(c, VIDIOC_QUERYCAP, &cap)) { why(c, "%s: not a V4L2 device (VIDIOC_QUERYCAP: %s)", path, strerror(errno)); goto fail; }
    if (!(cap.capabilities & V4L2_CAP_VIDEO_CAPTURE)) { why(c, "%s (%.32s): does not capture video", path, cap.card); goto fail; }
    if (!(cap.capabilities & V4L2_CAP_STREAMING)) { why(c, "%s (%.32s): has no streaming I/O (mmap)", path, cap.card); goto fail; }
    /* the formats it offers, then the first of ours among them */
    for (i = 0; i < 64; i++) {
        memset(&fd, 0, sizeof fd);
        fd.index = i; fd.type = type;
        if (xioctl(c, VIDIOC_ENUM_FMT, &fd)) break;
        for (k = 0; k < 4; k++) if (fd.pixelformat == pref[k]) have |= 1u << k;
    }
    for (k = 0; k < 4 && !(have >> k & 1); k++) {}
    if (k == 4) { why(c, "%s (%.32s): offers none of YUYV, UYVY, RGB24 and MJPEG", path, cap.card); goto fail; }
    memset(&fmt, 0, sizeof fmt);
    fmt.type = type;
    fmt.fmt.pix.width = w; fmt.fmt.pix.height = h;
    fmt.fmt.pix.pixelformat = pref[k];
    fmt.fmt.pix.field = V4L2_FIELD_NONE;
    if (xioctl(c, VIDIOC_S_FMT, &fmt)) { why(c, "%s: VIDIOC_S_FMT: %s", path, strerror(errno)); goto fail; }
    c->w = fmt.fmt.pix.width; c->h = fmt.fmt.pix.height; c->fourcc = fmt.fmt.pix.pixelformat;
    if (c->fourcc == V4L2_PIX_FMT_YUYV) { c->ep_format = EP_PIX_YUYV; c->stride = (size_t)c->w * 2; }
    else if (c->fourcc == V4L2_PIX_FMT_UYVY) { c->ep_format = EP_PIX_UYVY; c->stride = (size_t)c->w * 2; }
    else if (c->fourcc == V4L2_PIX_FMT_RGB24 || c->fourcc == V4L2_PIX_FMT_MJPEG) { c->ep_format = EP_PIX_RGB888; c->stride = (size_t)c->w * 3; }
    else { why(c, "%s: the driver chose a format we did not ask for", path); goto fail; }
    if (c->fourcc != V4L2_PIX_FMT_MJPEG && fmt.fmt.pix.bytesperline && fmt.fmt.pix.bytesperline != c->stride) {
        why(c, "%s: rows of %u bytes (padded) are not handled", path, fmt.fmt.pix.bytesperline);
        goto fail;
    }
    /* manual exposure is what a light probe needs: without it there is no bracketing */
    memset(&q, 0, sizeof q);
    q.id = V4L2_CID_EXPOSURE_ABSOLUTE;
    if (xioctl(c, VIDIOC_QUERYCTRL, &q) || (q.flags & V4L2_CTRL_FLAG_DISABLED)) {
        why(c, "%s (%.32s): no V4L2_CID_EXPOSURE_ABSOLUTE control: a light probe needs manual exposure for its bursts", path, cap.card);
        goto fail;
    }
    c->exp_min = q.minimum; c->exp_max = q.maximum;
    if (set_ctrl(c, V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL)) {
        why(c, "%s: V4L2_CID_EXPOSURE_AUTO cannot be set to manual: %s", path, strerror(errno));
        goto fail;
    }
    memset(&q, 0, sizeof q);
    q.id = V4L2_CID_GAIN;
    if (!xioctl(c, VIDIOC_QUERYCTRL, &q) && !(q.flags & V4L2_CTRL_FLAG_DISABLED)) {
        c->has_gain = 1;
        c->gain = q.default_value; /* the gain stays fixed, so frames of a burst compare by time alone */
        set_ctrl(c, V4L2_CID_GAIN, c->gain);
    }
    /* mmap streaming */
    memset(&rb, 0, sizeof rb);
    rb.count = V4L2_MAX_BUFFERS; rb.type = type; rb.memory = V4L2_MEMORY_MMAP;
    if (xioctl(c, VIDIOC_REQBUFS, &rb) || rb.count < 2) { why(c, "%s: VIDIOC_REQBUFS: %s", path, rb.count < 2 ? "fewer than 2 buffers" : strerror(errno)); goto fail; }
    c->nbuf = rb.count > V4L2_MAX_BUFFERS ? V4L2_MAX_BUFFERS : rb.count;
    for (i = 0; i < c->nbuf; i++) {
        struct v4l2_buffer b;
        memset(&b, 0, sizeof b);
        b.type = type; b.memory = V4L2_MEMORY_MMAP; b.index = i;
        if (xioctl(c, VIDIOC_QUERYBUF, &b)) { why(c, "%s: VIDIOC_QUERYBUF: %s", path, strerror(errno)); goto fail; }
        c->buf[i].len = b.length;
        c->buf[i].start = sys->mmap(NULL, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, c->fd, b.m.offset);
        if (c->buf[i].start == MAP_FAILED) { c->buf[i].start = NULL; why(c, "%s: mmap: %s", path, strerror(errno)); goto fail; }
        if (xioctl(c, VIDIOC_QBUF, &b)) { why(c, "%s: VIDIOC_QBUF: %s", path, strerror(errno)); goto fail; }
    }
    if (xioctl(c, VIDIOC_STREAMON, &type)) { why(c, "%s: VIDIOC_STREAMON: %s", path, strerror(errno)); goto fail; }
    return 0;
fail:
    v4l2_close(c);
    return -1;
}

/* The next frame into out (decoded when MJPEG) and its mean code; 0, -1, or -2 when the device is gone. */
static int next_frame(v4l2_cam *c, uint8_t *out, double *mean, uint32_t *seq)
{
    struct v4l2_buffer b;
    struct pollfd p = {c->fd, POLLIN, 0};
    const uint8_t *src;
    size_t n = c->stride * c->h, i;
    uint64_t sum = 0;
    int r;
    if (c->sys->poll(&p, 1, 5000) == 0) return why(c, "%s: no frame in 5 s", c->path);
    memset(&b, 0, sizeof b);
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE; b.memory = V4L2_MEMORY_MMAP;
    if (xioctl(c, VIDIOC_DQBUF, &b)) return errno == ENODEV || errno == EIO ? (why(c, "%s: the device is gone (%s)", c->path, strerror(errno)), -2) : why(c, "%s: VIDIOC_DQBUF: %s", c->path, strerror(errno));
    if (b.index >= c->nbuf) return why(c, "%s: the driver returned buffer %u of %u", c->path, b.index, c->nbuf);
    src = c->buf[b.index].start;
    *seq = b.sequence;
    r = 0;
    if (c->fourcc == V4L2_PIX_FMT_MJPEG) {
        int w, h, comp;
        uint8_t *px = stbi_load_from_memory(src, (int)(b.bytesused < c->buf[b.index].len ? b.bytesused : c->buf[b.index].len), &w, &h, &comp, 3);
        if (!px || (unsigned)w != c->w || (unsigned)h != c->h) r = why(c, "%s: an MJPEG frame that does not decode to %ux%u (%s)", c->path, c->w, c->h, px ? "size" : stbi_failure_reason());
        else memcpy(out, px, n);
        stbi_image_free(px);
    } else if (b.bytesused && b.bytesused < n) r = why(c, "%s: a short frame (%u of %zu bytes)", c->path, b.bytesused, n);
    else memcpy(out, src, n);
    if (xioctl(c, VIDIOC_QBUF, &b) && !r) r = why(c, "%s: VIDIOC_QBUF: %s", c->path, strerror(errno));
    { /* a sparse mean of luma (Y, or G): enough to see an exposure change; chroma would not move */
        size_t bpp = c->ep_format == EP_PIX_RGB888 ? 3 : 2, off = c->ep_format == EP_PIX_RGB888 ? 1 : c->ep_format == EP_PIX_UYVY ? 1 : 0, cnt = 0;
        for (i = off; !r && i < n; i += 7 * bpp) { sum += out[i]; cnt++; }
        *mean = cnt ? (double)sum / cnt : 0;
    }
    return r;
}

int v4l2_burst(v4l2_cam *c, const double *times, unsigned n, uint8_t *const *frames, double *times_out)
{
    unsigned k;
    if (n > 8) return why(c, "at most 8 exposures a burst");
    for (k = 0; k < n; k++) {
        int32_t units = (int32_t)(times[k] * 1e4 + 0.5), r;
        double m = 0, prev = -1, t;
        unsigned f;
        int moved = 0;
        if (units < c->exp_min) units = c->exp_min;
        if (units > c->exp_max) units = c->exp_max;
        t = units / 1e4;
        if (set_ctrl(c, V4L2_CID_EXPOSURE_ABSOLUTE, units)) return why(c, "%s: exposure %d x 100 us: %s", c->path, units, strerror(errno));
        times_out[k] = t;
        /* Frames already queued, and a sensor's one or two frames of latency, show the old
           exposure. Take a frame once the mean code has moved the way the exposure did and
           holds still; where a change cannot show (no change, or clipped either side), after the
           frames the queue and the sensor hold. */
        for (f = 0; f <= c->settle_max; f++) {
            if ((r = next_frame(c, frames[k], &m, &c->seq[k])) != 0) return r;
            if (c->last_mean >= 0 && c->last_t > 0) {
                double ratio = t / c->last_t;
                int visible = (ratio > 1.2 && c->last_mean < 240) || (ratio < 1 / 1.2 && c->last_mean > 2);
                if (!visible) { if (f >= c->nbuf + 1) break; }
                else if ((ratio > 1 && m > c->last_mean * 1.05 + 0.5) || (ratio < 1 && m < c->last_mean * 0.95 - 0.5)) {
                    if (moved && m <= prev * 1.03 + 0.5 && m >= prev * 0.97 - 0.5) break; /* moved, and held */
                    moved = 1;
                }
            } else if (f >= c->nbuf + 1) break;
            prev = m;
            c->skipped++;
        }
        c->last_mean = m; c->last_t = t;
    }
    return 0;
}

void v4l2_close(v4l2_cam *c)
{
    unsigned i;
    if (c->fd >= 0) {
        enum v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
        c->sys->ioctl(c->fd, VIDIOC_STREAMOFF, &type);
        for (i = 0; i < c->nbuf; i++) if (c->buf[i].start) c->sys->munmap(c->buf[i].start, c->buf[i].len);
        c->sys->close(c->fd);
    }
    c->fd = -1;
    c->nbuf = 0;
}

/* ---- The camera a device sees (port/camera.h) */

static double mono_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec / 1e9;
}

/* Opens the device at the calibration's size: 0, or 1 with why. */
static int device_up(v4l2_device *d, char *why, size_t cap)
{
    unsigned w = d->base.cal.lens.w ? d->base.cal.lens.w : 640, h = d->base.cal.lens.h ? d->base.cal.lens.h : 480;
    if (v4l2_open(&d->v4l2, d->sys, d->path, w, h)) { snprintf(why, cap, "%s", d->v4l2.why); return 1; }
    if (d->v4l2.w != w || d->v4l2.h != h) {
        snprintf(why, cap, "%s gives %ux%u frames, the calibration is for %ux%u", d->path, d->v4l2.w, d->v4l2.h, w, h);
        v4l2_close(&d->v4l2);
        return 1;
    }
    d->up = 1;
    return 0;
}

/* The device reopened when it went: 0 when it is up, else 1 with why (the wait, or the attempt that failed). */
static int device_reopen(v4l2_device *d, char *why, size_t cap)
{
    char err[300];
    double wait;
    if (d->up) return 0;
    if (mono_s() < d->retry_at_s) { snprintf(why, cap, "%s", d->state); return 1; }
    if (!device_up(d, err, sizeof err)) { d->attempt = 0; d->base.reopens++; return 0; }
    wait = 0.5 * (1u << (d->attempt < 4 ? d->attempt : 4));
    d->attempt++;
    d->retry_at_s = mono_s() + wait;
    snprintf(d->state, sizeof d->state, "reopening %.60s: attempt %u failed (%.150s), next in %.1f s", d->path, d->attempt, err, wait);
    snprintf(why, cap, "%s", d->state);
    return 1;
}

static int device_burst(port_camera *c, double t_s, const double *times, unsigned n, port_burst *out, char *why, size_t cap)
{
    v4l2_device *d = (v4l2_device *)c;
    size_t bytes;
    unsigned k;
    int r;
    (void)t_s;
    if (!n) { times = c->times; n = c->nexp; }
    if (device_reopen(d, why, cap)) return 1;
    bytes = d->v4l2.stride * d->v4l2.h;
    if (d->frame_bytes < bytes) { /* once, for every exposure a burst may hold */
        for (k = 0; k < EP_MAX_FRAMES; k++) {
            free(d->frames[k]);
            if (!(d->frames[k] = malloc(bytes))) { d->frame_bytes = 0; snprintf(why, cap, "out of memory"); return 1; }
        }
        d->frame_bytes = bytes;
    }
    r = v4l2_burst(&d->v4l2, times, n, d->frames, d->got);
    c->skipped = d->skipped0 + d->v4l2.skipped; c->retries = d->retries0 + d->v4l2.retries;
    if (r == -2) { /* the device went away: say so, and reopen it from the next burst on */
        snprintf(d->state, sizeof d->state, "device gone (%.150s); reopening", d->v4l2.why);
        d->skipped0 = c->skipped; d->retries0 = c->retries; /* the next open starts its own from 0 */
        v4l2_close(&d->v4l2);
        d->up = 0;
        d->retry_at_s = mono_s() + 0.5;
        snprintf(why, cap, "%s", d->state);
        return 1;
    }
    if (r) { snprintf(why, cap, "%s", d->v4l2.why); return 1; }
    out->frames = (const uint8_t *const *)d->frames;
    out->stride = d->v4l2.stride; out->format = d->v4l2.ep_format; out->times = d->got; out->n = n;
    return 0;
}

static void device_close(port_camera *c)
{
    v4l2_device *d = (v4l2_device *)c;
    unsigned k;
    if (d->up) v4l2_close(&d->v4l2);
    d->up = 0;
    for (k = 0; k < EP_MAX_FRAMES; k++) { free(d->frames[k]); d->frames[k] = NULL; }
    d->frame_bytes = 0;
}

int v4l2_device_open(v4l2_device *d, const v4l2_sys *sys, const char *path, const ep_calib *cal, const double *times, unsigned n,
                     char *why, size_t cap)
{
    memset(d, 0, sizeof *d);
    if (strlen(path) >= sizeof d->path) { snprintf(why, cap, "%.100s...: the device path is too long", path); return 1; }
    if (n > EP_MAX_FRAMES) n = EP_MAX_FRAMES;
    snprintf(d->path, sizeof d->path, "%s", path);
    d->sys = sys;
    d->base.kind = "v4l2";
    d->base.cal = *cal;
    d->base.nexp = n;
    memcpy(d->base.times, times, n * sizeof *times);
    d->base.burst = device_burst;
    d->base.close = device_close;
    return device_up(d, why, cap);
}
