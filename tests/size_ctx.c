/* SPDX-License-Identifier: MIT */
/* The RAM of the static contexts a firmware would declare; `make size` compiles this once per
 * configuration (EP_SIZE_CONFIG) and reports its bss:
 *   1  sampling: the paper's 360x90 polar probe, its Pharr CDFs and 256 lights
 *   2  N900 capture: 640x480 UYVY bursts fused whole into the 360x90 probe by area (the Linux
 *      default), flags and motion rejection (the frames themselves live in the V4L2 mmap buffers)
 *   3  microcontroller capture: 320x240 RGB565 frames streamed two lines at a time into a
 *      180x45 probe, without flags or motion rejection */
#include "../envprobe.h"

#ifndef EP_SIZE_CONFIG
#define EP_SIZE_CONFIG 1
#endif

#if EP_SIZE_CONFIG == 1
#define PROBE_W 360
#define PROBE_H 90
#define LIGHTS 256

static uint32_t probe_px[PROBE_W * PROBE_H * 3];
static uint32_t pharr_work[PROBE_W * PROBE_H + 2 * PROBE_H];
static ep_light light_buf[LIGHTS];
static ep_image probe;
static ep_pharr pharr;
static ep_lightset lights;

int ep_default_context(void);
int ep_default_context(void)
{
    lights.light = light_buf;
    lights.cap = LIGHTS;
    if (ep_image_init(&probe, probe_px, PROBE_W * PROBE_H, PROBE_W, PROBE_H, EP_HEMISPHERE) != EP_OK) return 1;
    if (ep_pharr_build(&pharr, &probe, pharr_work, sizeof pharr_work / sizeof pharr_work[0]) != EP_OK) return 2;
    return ep_pharr_sample(&pharr, LIGHTS, &lights) != EP_OK;
}
#else
#if EP_SIZE_CONFIG == 2
#define SW 640
#define SH 480
#define PW 360
#define PH 90
#define FORMAT EP_PIX_UYVY
#define EXTRAS 1
#define TAPS EP_TAPS_AREA
#ifndef TABLE_WORDS /* an area table's size follows the lens: make size passes ep_remap_words (tests/size_words.c) */
#error "TABLE_WORDS: pass the area table's words (make size does)"
#endif
#else
#define SW 320
#define SH 240
#define PW 180
#define PH 45
#define FORMAT EP_PIX_RGB565
#define EXTRAS 0
#define TAPS 1
#define TABLE_WORDS EP_REMAP_WORDS(PW, PH, SH, TAPS)
#endif
static uint32_t probe_px[PW * PH * 3];
static uint32_t table[TABLE_WORDS];
static uint8_t wsum[PW * PH * 3];
#if EXTRAS
static uint8_t flags[PW * PH];
static uint32_t burst_work[EP_FUSE_BURST_WORDS(SW, PW, PH, TAPS, 3, 8)];
#define FLAGS flags
#define BEST NULL
#else
static uint8_t lines[2][SW * 2]; /* the DMA line pair */
#define FLAGS NULL
#define BEST NULL
#endif
static ep_calib cal;
static ep_remap map;
static ep_fuse fuse;
static ep_image probe;

int ep_capture_context(const uint8_t *frame, unsigned k);
int ep_capture_context(const uint8_t *frame, unsigned k)
{
    static const uint32_t times[3] = {1000000, 125000, 15625};
    ep_calib_default(&cal);
    cal.lens.w = SW; cal.lens.h = SH;
    if (ep_image_init(&probe, probe_px, PW * PH, PW, PH, EP_HEMISPHERE) != EP_OK) return 1;
    if (ep_remap_build(&map, &cal.lens, PW, PH, TAPS, table, sizeof table / 4) != EP_OK) return 2;
    if (ep_fuse_begin(&fuse, &map, &cal, FORMAT, times, 3, &probe, wsum, FLAGS, BEST) != EP_OK) return 3;
#if EXTRAS
    {
        const uint8_t *frames[3];
        frames[0] = frames[1] = frames[2] = frame;
        (void)k;
        fuse.motion = 1;
        if (ep_fuse_burst(&fuse, frames, SW * 2, burst_work, sizeof burst_work / 4) != EP_OK) return 4;
    }
#else
    (void)frame;
    if (ep_fuse_rows(&fuse, k, 0, lines[0], lines[1]) != EP_OK) return 4;
#endif
    return ep_fuse_end(&fuse, NULL) != EP_OK;
}
#endif
