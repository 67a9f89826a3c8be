/* SPDX-License-Identifier: MIT */
/* The emulated V4L2 device: see v4l2_emu.h. */
#include "v4l2_emu.h"

#include <errno.h>
#include <linux/videodev2.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <stb/stb_image_write.h>

#define EMU_FD 4242

static struct {
    v4l2_emu_cfg cfg;
    int open, streaming, manual;
    unsigned w, h, nbuf, frame, dq_calls, failed_opens, gone;
    size_t len;
    uint8_t *mem[V4L2_MAX_BUFFERS];
    int queued[V4L2_MAX_BUFFERS];
    size_t used[V4L2_MAX_BUFFERS];
    int32_t exposure, pending;   /* 100 µs units: in force, and asked for */
    unsigned pending_at;         /* the frame from which the asked exposure shows */
    int32_t last;
    int32_t log[1024];           /* the exposure of each frame, by sequence number mod 1024 */
    float *radiance;             /* what the sensor sees, rendered again each EMU_TICK of scene time */
    double radiance_t;
} emu;

#define EMU_TICK 0.5 /* seconds of scene time one rendering of the scene serves (the frames' noise is each its own) */

void v4l2_emu_setup(const v4l2_emu_cfg *cfg)
{
    unsigned i;
    for (i = 0; i < V4L2_MAX_BUFFERS; i++) free(emu.mem[i]);
    free(emu.radiance);
    memset(&emu, 0, sizeof emu);
    emu.cfg = *cfg;
    emu.w = (unsigned)cfg->cam.w; emu.h = (unsigned)cfg->cam.h;
    emu.exposure = emu.pending = 333; /* 1/30 s until told otherwise */
}

unsigned v4l2_emu_frames(int32_t *last_units)
{
    if (last_units) *last_units = emu.last;
    return emu.frame;
}

int32_t v4l2_emu_exposure(uint32_t seq) { return seq < emu.frame && seq + 1024 > emu.frame ? emu.log[seq % 1024] : -1; }

static int e_open(const char *path, int flags)
{
    (void)flags;
    if (strcmp(path, V4L2_EMU_PATH)) { errno = ENOENT; return -1; }
    if (emu.gone && emu.failed_opens++ < emu.cfg.unplug_opens) { errno = ENOENT; return -1; }
    if (emu.open) { errno = EBUSY; return -1; }
    if (emu.gone) { /* back, for good */
        emu.gone = 0; emu.cfg.unplug_after = 0;
        if (emu.cfg.back_w) { emu.w = emu.cfg.back_w; emu.h = emu.cfg.back_h; }
    }
    emu.open = 1;
    return EMU_FD;
}

static int e_close(int fd)
{
    unsigned i;
    if (fd != EMU_FD || !emu.open) { errno = EBADF; return -1; }
    emu.open = emu.streaming = 0;
    for (i = 0; i < V4L2_MAX_BUFFERS; i++) { free(emu.mem[i]); emu.mem[i] = NULL; emu.queued[i] = 0; }
    emu.nbuf = 0;
    return 0;
}

static size_t frame_bytes(void)
{
    return emu.cfg.fourcc == V4L2_PIX_FMT_RGB24 || emu.cfg.fourcc == V4L2_PIX_FMT_MJPEG ? (size_t)emu.w * emu.h * 3 : (size_t)emu.w * emu.h * 2;
}

typedef struct { uint8_t *dst; size_t cap, len; } jpg_sink;
static void jpg_write(void *ctx, void *data, int size)
{
    jpg_sink *s = ctx;
    if (s->len + (size_t)size <= s->cap) memcpy(s->dst + s->len, data, (size_t)size);
    s->len += (size_t)size;
}

/* Renders the next frame into buffer i, at the exposure in force for it. */
static void render(unsigned i)
{
    sim_camera cam = emu.cfg.cam;
    uint8_t *frame = emu.mem[i];
    double t = emu.frame / cam.fps;
    if (emu.frame >= emu.pending_at) emu.exposure = emu.pending;
    if (!emu.radiance || t - emu.radiance_t >= EMU_TICK) {
        free(emu.radiance);
        emu.radiance = sim_sensor_radiance(&cam, emu.cfg.map, emu.cfg.mw, emu.cfg.mh, t);
        emu.radiance_t = t;
        if (!emu.radiance) return;
    }
    cam.nexp = 1;
    cam.times[0] = emu.exposure / 1e4;
    cam.format = emu.cfg.fourcc == V4L2_PIX_FMT_YUYV ? EP_PIX_YUYV : emu.cfg.fourcc == V4L2_PIX_FMT_UYVY ? EP_PIX_UYVY : EP_PIX_RGB888;
    if (emu.cfg.fourcc == V4L2_PIX_FMT_MJPEG) {
        uint8_t *rgb = malloc((size_t)emu.w * emu.h * 3);
        jpg_sink s = {frame, emu.len, 0};
        if (!rgb) return;
        sim_expose(&cam, emu.radiance, t, &rgb);
        stbi_write_jpg_to_func(jpg_write, &s, (int)emu.w, (int)emu.h, 3, rgb, 95);
        emu.used[i] = s.len <= emu.len ? s.len : 0;
        free(rgb);
    } else {
        sim_expose(&cam, emu.radiance, t, &frame);
        emu.used[i] = frame_bytes();
    }
    emu.last = emu.exposure;
    emu.log[emu.frame % 1024] = emu.exposure;
    emu.frame++;
}

static int e_ioctl(int fd, unsigned long req, void *arg)
{
    if (fd != EMU_FD || !emu.open) { errno = EBADF; return -1; }
    if (emu.gone) { errno = ENODEV; return -1; }
    switch (req) {
    case VIDIOC_QUERYCAP: {
        struct v4l2_capability *c = arg;
        memset(c, 0, sizeof *c);
        strcpy((char *)c->driver, "envprobe-emu");
        strcpy((char *)c->card, "emulated fisheye camera");
        c->capabilities = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING | V4L2_CAP_DEVICE_CAPS;
        c->device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
        return 0;
    }
    case VIDIOC_ENUM_FMT: {
        struct v4l2_fmtdesc *f = arg;
        if (f->index > 0 || f->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) { errno = EINVAL; return -1; }
        f->pixelformat = emu.cfg.fourcc;
        return 0;
    }
    case VIDIOC_S_FMT: {
        struct v4l2_format *f = arg;
        if (emu.streaming) { errno = EBUSY; return -1; }
        f->fmt.pix.width = emu.w; f->fmt.pix.height = emu.h; /* one size: the driver chooses */
        f->fmt.pix.pixelformat = emu.cfg.fourcc;
        f->fmt.pix.bytesperline = emu.cfg.fourcc == V4L2_PIX_FMT_MJPEG ? 0 : (uint32_t)(frame_bytes() / emu.h);
        f->fmt.pix.sizeimage = (uint32_t)frame_bytes();
        return 0;
    }
    case VIDIOC_QUERYCTRL: {
        struct v4l2_queryctrl *q = arg;
        uint32_t id = q->id;
        memset(q, 0, sizeof *q);
        q->id = id;
        if (id == V4L2_CID_EXPOSURE_ABSOLUTE && !emu.cfg.no_exposure) { q->minimum = 1; q->maximum = 10000; q->step = 1; q->default_value = 333; return 0; }
        if (id == V4L2_CID_EXPOSURE_AUTO && !emu.cfg.no_exposure) { q->minimum = 0; q->maximum = 3; q->default_value = V4L2_EXPOSURE_APERTURE_PRIORITY; return 0; }
        if (id == V4L2_CID_GAIN) { q->minimum = 0; q->maximum = 255; q->default_value = 16; return 0; }
        errno = EINVAL;
        return -1;
    }
    case VIDIOC_S_CTRL: {
        struct v4l2_control *c = arg;
        if (c->id == V4L2_CID_EXPOSURE_AUTO && !emu.cfg.no_exposure) { emu.manual = c->value == V4L2_EXPOSURE_MANUAL; return 0; }
        if (c->id == V4L2_CID_EXPOSURE_ABSOLUTE && !emu.cfg.no_exposure) {
            if (!emu.manual) { errno = EACCES; return -1; } /* as drivers refuse it under auto exposure */
            if (c->value < 1 || c->value > 10000) { errno = ERANGE; return -1; }
            emu.pending = c->value;
            emu.pending_at = emu.frame + emu.cfg.latency;
            return 0;
        }
        if (c->id == V4L2_CID_GAIN) return 0;
        errno = EINVAL;
        return -1;
    }
    case VIDIOC_REQBUFS: {
        struct v4l2_requestbuffers *r = arg;
        unsigned i;
        if (r->memory != V4L2_MEMORY_MMAP) { errno = EINVAL; return -1; }
        if (r->count > V4L2_MAX_BUFFERS) r->count = V4L2_MAX_BUFFERS;
        emu.nbuf = r->count;
        emu.len = frame_bytes();
        for (i = 0; i < emu.nbuf; i++) if (!(emu.mem[i] = calloc(1, emu.len))) { errno = ENOMEM; return -1; }
        return 0;
    }
    case VIDIOC_QUERYBUF:
    case VIDIOC_QBUF: {
        struct v4l2_buffer *b = arg;
        if (b->index >= emu.nbuf || b->memory != V4L2_MEMORY_MMAP) { errno = EINVAL; return -1; }
        b->length = (uint32_t)emu.len;
        b->m.offset = b->index * 4096u;
        if (req == VIDIOC_QBUF) {
            if (emu.queued[b->index]) { errno = EINVAL; return -1; }
            emu.queued[b->index] = 1;
        }
        return 0;
    }
    case VIDIOC_DQBUF: {
        struct v4l2_buffer *b = arg;
        unsigned i;
        if (!emu.streaming) { errno = EINVAL; return -1; }
        if (emu.cfg.eagain_every && ++emu.dq_calls % emu.cfg.eagain_every == 0) { errno = EAGAIN; return -1; }
        if (emu.cfg.unplug_after && emu.frame >= emu.cfg.unplug_after) { emu.gone = 1; errno = ENODEV; return -1; }
        for (i = 0; i < emu.nbuf && !emu.queued[i]; i++) {}
        if (i == emu.nbuf) { errno = EAGAIN; return -1; }
        render(i);
        emu.queued[i] = 0;
        memset(b, 0, sizeof *b);
        b->index = i; b->type = V4L2_BUF_TYPE_VIDEO_CAPTURE; b->memory = V4L2_MEMORY_MMAP;
        b->bytesused = (uint32_t)emu.used[i];
        b->length = (uint32_t)emu.len;
        b->sequence = emu.frame - 1;
        return 0;
    }
    case VIDIOC_STREAMON: emu.streaming = 1; return 0;
    case VIDIOC_STREAMOFF: emu.streaming = 0; return 0;
    default: errno = ENOTTY; return -1;
    }
}

static void *e_mmap(void *addr, size_t len, int prot, int flags, int fd, off_t off)
{
    unsigned i = (unsigned)(off / 4096);
    (void)addr; (void)prot; (void)flags;
    if (fd != EMU_FD || i >= emu.nbuf || len > emu.len) { errno = EINVAL; return MAP_FAILED; }
    return emu.mem[i];
}

static int e_munmap(void *addr, size_t len) { (void)addr; (void)len; return 0; }

static int e_poll(struct pollfd *p, nfds_t n, int timeout_ms)
{
    (void)timeout_ms;
    if (n) p[0].revents = POLLIN;
    return (int)n;
}

const v4l2_sys v4l2_emu_sys = {e_open, e_close, e_ioctl, e_mmap, e_munmap, e_poll};
