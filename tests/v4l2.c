/* SPDX-License-Identifier: MIT */
/* The V4L2 port against the emulated device: each format negotiated, each frame of a burst
 * taken at the exposure asked for whatever the sensor's latency, EAGAIN retried, a device
 * without manual exposure refused clearly, a device that vanishes reported and reopened, and
 * the burst fused into the probe the simulated camera gives. */
#include <linux/videodev2.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "../envprobe.h"
#include "../port/tools/tools.h"
#include "../port/linux/v4l2.h"
#include "../port/sim/scene.h"
#include "../port/tools/v4l2_emu.h"
#include "check.h"

static float *room;
static sim_camera cam;

static void setup_back(uint32_t fourcc, unsigned latency, unsigned eagain, int no_exposure, unsigned unplug, unsigned back_w, unsigned back_h)
{
    v4l2_emu_cfg c;
    memset(&c, 0, sizeof c);
    c.cam = cam; c.map = room; c.mw = 256; c.mh = 128;
    c.fourcc = fourcc; c.latency = latency; c.eagain_every = eagain; c.no_exposure = no_exposure;
    c.unplug_after = unplug; c.unplug_opens = 2;
    c.back_w = back_w; c.back_h = back_h;
    v4l2_emu_setup(&c);
}

static void setup(uint32_t fourcc, unsigned latency, unsigned eagain, int no_exposure, unsigned unplug)
{
    setup_back(fourcc, latency, eagain, no_exposure, unplug, 0, 0);
}

/* A burst of the camera's exposures; the frames each taken at the exposure asked for, and how
 * many were skipped at most for one exposure. */
static int burst_ok(v4l2_cam *v, uint8_t **frames, unsigned *worst_skip)
{
    double got[8];
    unsigned k, before = v->skipped, bad = 0;
    int r = v4l2_burst(v, cam.times, cam.nexp, frames, got);
    if (r) { printf("  burst: %s\n", v->why); return 0; }
    for (k = 0; k < cam.nexp; k++) {
        int32_t want = (int32_t)(cam.times[k] * 1e4 + 0.5), have = v4l2_emu_exposure(v->seq[k]);
        if (want < 1) want = 1;
        if (have != want) { printf("  exposure %u: frame %u was taken at %d x 100 us, not %d\n", k, v->seq[k], have, want); bad++; }
        if (fabs(got[k] - want / 1e4) > 1e-9) bad++;
    }
    *worst_skip = (v->skipped - before + cam.nexp - 1) / cam.nexp;
    return !bad;
}

int main(void)
{
    static const struct { uint32_t fourcc; const char *name; } fmts[] = {
        {V4L2_PIX_FMT_YUYV, "YUYV"}, {V4L2_PIX_FMT_UYVY, "UYVY"}, {V4L2_PIX_FMT_RGB24, "RGB24"}, {V4L2_PIX_FMT_MJPEG, "MJPEG"}};
    uint8_t *frames[8];
    v4l2_cam v;
    unsigned k, i, skip;
    room = scene_room(256, 128);
    sim_default(&cam);
    cam.w = 160; cam.h = 120; cam.cx = 79.5; cam.cy = 59.5; cam.f /= 4; /* small frames: the emulator renders every one */
    sim_auto_bracket(&cam, room, 256, 128);
    { double s = 0.5 / cam.times[0]; for (k = 0; k < cam.nexp; k++) cam.times[k] *= s; cam.gain /= s; } /* into 100 µs .. 1 s */
    for (k = 0; k < 8; k++) frames[k] = malloc((size_t)160 * 120 * 3);
    for (i = 0; i < 4; i++) {
        char name[96];
        snprintf(name, sizeof name, "%s: negotiated, and every frame of three bursts taken at its exposure (latency 2)", fmts[i].name);
        TEST(name) {
            unsigned ok = 0;
            setup(fmts[i].fourcc, 2, 0, 0, 0);
            CHECK_EQ(v4l2_open(&v, &v4l2_emu_sys, V4L2_EMU_PATH, 160, 120), 0);
            CHECK(v.w == 160 && v.h == 120 && v.fourcc == fmts[i].fourcc);
            CHECK_EQ(v.ep_format, fmts[i].fourcc == V4L2_PIX_FMT_YUYV ? EP_PIX_YUYV : fmts[i].fourcc == V4L2_PIX_FMT_UYVY ? EP_PIX_UYVY : EP_PIX_RGB888);
            for (k = 0; k < 3; k++) ok += burst_ok(&v, frames, &skip);
            CHECK_EQ(ok, 3);
            CHECK_LE(skip, 4); /* after the first burst: the latency, one frame to hold, and no more */
            v4l2_close(&v);
        }
    }
    TEST("latency 1 and 3 are detected, not assumed; EAGAIN every third dequeue is retried") {
        unsigned lat, ok = 0;
        for (lat = 1; lat <= 3; lat += 2) {
            setup(V4L2_PIX_FMT_YUYV, lat, 3, 0, 0);
            CHECK_EQ(v4l2_open(&v, &v4l2_emu_sys, V4L2_EMU_PATH, 160, 120), 0);
            for (k = 0; k < 2; k++) ok += burst_ok(&v, frames, &skip);
            CHECK_LE(skip, lat + 2);
            CHECK(v.retries > 0);
            v4l2_close(&v);
        }
        CHECK_EQ(ok, 4);
    }
    TEST("a device without manual exposure is refused, and says what it lacks") {
        setup(V4L2_PIX_FMT_YUYV, 2, 0, 1, 0);
        CHECK_EQ(v4l2_open(&v, &v4l2_emu_sys, V4L2_EMU_PATH, 160, 120), -1);
        CHECK(strstr(v.why, "V4L2_CID_EXPOSURE_ABSOLUTE") != NULL);
        CHECK_EQ(v4l2_open(&v, &v4l2_emu_sys, "/dev/nothing", 160, 120), -1);
        CHECK(strstr(v.why, "/dev/nothing") != NULL);
    }
    TEST("a device that vanishes mid-burst is reported gone; it fails to open until it is back, then works") {
        double got[8];
        int r = 0, opens = 0;
        setup(V4L2_PIX_FMT_YUYV, 2, 0, 0, 12);
        CHECK_EQ(v4l2_open(&v, &v4l2_emu_sys, V4L2_EMU_PATH, 160, 120), 0);
        for (k = 0; k < 4 && r == 0; k++) r = v4l2_burst(&v, cam.times, cam.nexp, frames, got);
        CHECK_EQ(r, -2);
        CHECK(strstr(v.why, "gone") != NULL);
        v4l2_close(&v);
        while (opens < 5 && v4l2_open(&v, &v4l2_emu_sys, V4L2_EMU_PATH, 160, 120)) opens++;
        CHECK_EQ(opens, 2);
        CHECK(burst_ok(&v, frames, &skip));
        v4l2_close(&v);
    }
    TEST("the burst through V4L2 fuses to the probe the simulated camera's own burst gives (mean within 2%)") {
        char text[16384];
        unsigned line;
        const char *why;
        ep_calib cal;
        ep_capture_cfg cfg;
        pipeline pa = {0}, pb = {0};
        const ep_image *a = &pa.cap.probe, *b = &pb.cap.probe;
        uint8_t *direct[8];
        double got[8], sa = 0, sb = 0;
        size_t n;
        setup(V4L2_PIX_FMT_RGB24, 2, 0, 0, 0);
        CHECK_EQ(v4l2_open(&v, &v4l2_emu_sys, V4L2_EMU_PATH, 160, 120), 0);
        CHECK_EQ(v4l2_burst(&v, cam.times, cam.nexp, frames, got), 0);
        CHECK(sim_calib_text(&cam, text, sizeof text, 1) > 0);
        CHECK_EQ(ep_calib_parse(&cal, text, strlen(text), 0, &line, &why), EP_OK);
        pipeline_cfg_default(&cfg);
        cfg.pw = 90; cfg.ph = 23; cfg.order = EP_CAPTURE_NO_MAP;
        CHECK_EQ(fuse_frames(&pa, &cal, &cfg, EP_PIX_RGB888, frames, cam.nexp, got, 1, 0, 0), 0);
        for (k = 0; k < cam.nexp; k++) direct[k] = malloc((size_t)160 * 120 * 3);
        cam.format = EP_PIX_RGB888;
        sim_burst(&cam, room, 256, 128, 0, direct);
        CHECK_EQ(fuse_frames(&pb, &cal, &cfg, EP_PIX_RGB888, direct, cam.nexp, cam.times, 1, 0, 0), 0);
        for (n = 0; a->px && b->px && n < (size_t)90 * 23 * 3; n++) { sa += ldexp(a->px[n], a->scale_log2); sb += ldexp(b->px[n], b->scale_log2); }
        printf("  mean radiance through V4L2 %.4g, direct %.4g\n", sa / (90 * 23 * 3), sb / (90 * 23 * 3));
        CHECK(sb > 0 && fabs(sa / sb - 1) < 0.02);
        for (k = 0; k < cam.nexp; k++) free(direct[k]);
        pipeline_free(&pa); pipeline_free(&pb);
        v4l2_close(&v);
    }
    TEST("the device's camera: a device of another size than the calibration is refused at open and when it comes back so") {
        static v4l2_device d;
        char text[16384], why[400];
        unsigned line, tries;
        const char *err;
        ep_calib cal, big;
        port_burst b;
        int r = 0;
        CHECK(sim_calib_text(&cam, text, sizeof text, 1) > 0);
        CHECK_EQ(ep_calib_parse(&cal, text, strlen(text), 0, &line, &err), EP_OK);
        big = cal; big.lens.w = 320; big.lens.h = 240;
        setup(V4L2_PIX_FMT_YUYV, 2, 0, 0, 0);
        CHECK_EQ(v4l2_device_open(&d, &v4l2_emu_sys, V4L2_EMU_PATH, &big, cam.times, cam.nexp, why, sizeof why), 1);
        printf("  at open: %s\n", why);
        CHECK(strstr(why, "gives 160x120 frames, the calibration is for 320x240") != NULL);
        setup_back(V4L2_PIX_FMT_YUYV, 2, 0, 0, 12, 320, 240); /* it vanishes after 12 frames, and comes back at 320x240 */
        CHECK_EQ(v4l2_device_open(&d, &v4l2_emu_sys, V4L2_EMU_PATH, &cal, cam.times, cam.nexp, why, sizeof why), 0);
        for (tries = 0; tries < 8 && !(r = d.base.burst(&d.base, 0, NULL, 0, &b, why, sizeof why)); tries++)
            CHECK(b.n == cam.nexp && b.stride == 160 * 2);
        CHECK_EQ(r, 1);
        CHECK(strstr(why, "device gone") != NULL);
        for (tries = 0; tries < 400 && !strstr(why, "gives 320x240"); tries++) { /* its reopening waits 0.5, 1, 2 s between attempts */
            struct timespec ts = {0, 25000000};
            CHECK_EQ(d.base.burst(&d.base, 0, NULL, 0, &b, why, sizeof why), 1);
            nanosleep(&ts, NULL);
        }
        printf("  when it came back: %s\n", why);
        CHECK(strstr(why, "gives 320x240 frames, the calibration is for 160x120") != NULL);
        CHECK(!d.up && d.base.reopens == 0);
        d.base.close(&d.base);
    }
    for (k = 0; k < 8; k++) free(frames[k]);
    free(room);
    v4l2_emu_setup(&(v4l2_emu_cfg){0});
    return check_summary("v4l2");
}
