/* SPDX-License-Identifier: MIT */
/* The capture step under callgrind (instructions repeat exactly) and on the clock:
 *   bench_capture --stage nearest|area|fuse|burst1|burst4|burst16|paper [--format F] [--probe WxH]   one measured run
 *   bench_capture                                                  wall-clock medians
 * fuse: the frame step as the device runs it (a 3 x 640 x 480 burst fused at remap into the
 * polar probe, with luminance), frame by frame with one tap; burst1, burst4: the whole burst at
 * once, each tap pixel fused on its own, with 1 or 4 taps a probe pixel; nearest: the whole burst,
 * each probe pixel fused from its nearest sensor pixel (the fast path); area: every sensor pixel
 * below the horizon fused and averaged into its probe pixel. paper: the paper's order, every sensor pixel fused into an
 * HDR frame and that frame remapped (the same lookup tables and the same bilinear taps, in
 * integers), to measure what fusing at remap saves. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <valgrind/callgrind.h>

#include "../envprobe.h"
#include "../port/sim/camera.h"
#include "../port/sim/scene.h"

#define PW_MAX 720
#define PH_MAX 180

typedef struct {
    sim_camera cam;
    ep_calib cal;
    uint8_t *frames[EP_MAX_FRAMES];
    ep_remap map;
    uint32_t *work, *px, *luma, *hdr;
    uint8_t *wsum;
    ep_image probe;
    ep_fuse fu;
    uint32_t t_us[EP_MAX_FRAMES];
    unsigned pw, ph;
    size_t words, bwords;
    uint32_t *bwork;
} ctx;

static double now_ms(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

/* The rendered burst and its gain in the file $EP_BENCH_BURST.FORMAT: read it (write = 0; 1 when
 * it was there) or write it (write = 1). Rendering takes most of a stage's time under callgrind,
 * and the burst is the same for every stage. */
static int burst_cached(ctx *c, int format, int write)
{
    const char *base = getenv("EP_BENCH_BURST");
    char path[1024];
    size_t bytes = sim_stride(&c->cam) * c->cam.h;
    unsigned k;
    int ok;
    FILE *f;
    if (!base) return 0;
    snprintf(path, sizeof path, "%s.%d", base, format);
    if (!(f = fopen(path, write ? "wb" : "rb"))) return 0;
    ok = write ? fwrite(&c->cam.gain, sizeof c->cam.gain, 1, f) == 1 : fread(&c->cam.gain, sizeof c->cam.gain, 1, f) == 1;
    for (k = 0; ok && k < c->cam.nexp; k++) ok = (write ? fwrite(c->frames[k], 1, bytes, f) : fread(c->frames[k], 1, bytes, f)) == bytes;
    fclose(f);
    return ok;
}

static void setup(ctx *c, int format, unsigned pw, unsigned ph)
{
    ep_image im;
    float *m;
    size_t i, words;
    static char text[65536];
    unsigned k;
    memset(c, 0, sizeof *c);
    sim_default(&c->cam);
    c->cam.format = format;
    if (format == EP_PIX_RGB16) c->cam.bits = 10;
    for (k = 0; k < c->cam.nexp; k++) { c->frames[k] = malloc(sim_stride(&c->cam) * c->cam.h); c->t_us[k] = (uint32_t)(c->cam.times[k] * 1e6 + 0.5); }
    if (!burst_cached(c, format, 0)) { /* render, and keep it for the next stage if asked */
        im.px = malloc((size_t)512 * 256 * 3 * 4);
        ep_image_init(&im, im.px, 512 * 256, 512, 256, EP_SPHERE);
        scene_render(&im, 0);
        m = malloc((size_t)512 * 256 * 3 * sizeof *m);
        for (i = 0; i < (size_t)512 * 256 * 3; i++) m[i] = (float)((double)im.px[i] * (1.0 / 4294967296.0));
        sim_auto_gain(&c->cam, m, 512, 256, 0.995);
        sim_burst(&c->cam, m, 512, 256, 0, c->frames);
        burst_cached(c, format, 1);
        free(m); free(im.px);
    }
    i = sim_calib_text(&c->cam, text, sizeof text, 1);
    ep_calib_parse(&c->cal, text, i, 0, NULL, NULL);
    c->pw = pw; c->ph = ph;
    words = ep_remap_words(&c->cal.lens, (uint16_t)pw, (uint16_t)ph, 16);
    if (ep_remap_words(&c->cal.lens, (uint16_t)pw, (uint16_t)ph, EP_TAPS_AREA) > words)
        words = ep_remap_words(&c->cal.lens, (uint16_t)pw, (uint16_t)ph, EP_TAPS_AREA);
    c->work = malloc(words * 4);
    c->px = malloc((size_t)pw * ph * 12);
    c->luma = malloc((size_t)pw * ph * 4);
    c->wsum = malloc((size_t)pw * ph * 3);
    c->hdr = malloc((size_t)640 * 480 * 12);
    ep_image_init(&c->probe, c->px, (size_t)pw * ph, (uint16_t)pw, (uint16_t)ph, EP_HEMISPHERE);
    c->words = words;
    {
        ep_remap most; /* the largest work any table asks: an area table's */
        memset(&most, 0, sizeof most);
        most.sw = c->cal.lens.w; most.pw = (uint16_t)pw; most.ph = (uint16_t)ph; most.taps = EP_TAPS_AREA;
        c->bwords = ep_fuse_burst_words(&most, c->cam.nexp, c->cal.bits);
    }
    c->bwork = malloc(c->bwords * 4);
    ep_remap_build(&c->map, &c->cal.lens, (uint16_t)pw, (uint16_t)ph, 1, c->work, words);
}

static void stage_fuse(ctx *c)
{
    unsigned k;
    ep_fuse_begin(&c->fu, &c->map, &c->cal, (uint8_t)c->cam.format, c->t_us, c->cam.nexp, &c->probe, c->wsum, NULL, NULL);
    for (k = 0; k < c->cam.nexp; k++) ep_fuse_frame(&c->fu, k, c->frames[k], sim_stride(&c->cam));
    ep_fuse_end(&c->fu, c->luma);
}

/* The whole burst at once, each tap pixel fused on its own (the Linux port's way). */
static void stage_burst(ctx *c)
{
    ep_fuse_begin(&c->fu, &c->map, &c->cal, (uint8_t)c->cam.format, c->t_us, c->cam.nexp, &c->probe, c->wsum, NULL, NULL);
    c->fu.luma = c->luma; /* the nearest path writes it as it goes */
    ep_fuse_burst(&c->fu, (const uint8_t *const *)c->frames, sim_stride(&c->cam), c->bwork, c->bwords);
    ep_fuse_end(&c->fu, c->luma);
}

/* The paper's order: fuse every sensor pixel (RGB888), then remap the HDR frame. */
static void stage_paper(ctx *c)
{
    const uint8_t *wl;
    uint32_t p, n = 640u * 480u, i;
    unsigned k, ch, fb = c->map.frac_bits;
    ep_fuse_begin(&c->fu, &c->map, &c->cal, EP_PIX_RGB888, c->t_us, c->cam.nexp, &c->probe, c->wsum, NULL, NULL);
    wl = c->fu.wlut;
    for (p = 0; p < n; p++)
        for (ch = 0; ch < 3; ch++) {
            uint64_t num = 0;
            uint32_t den = 0;
            for (k = 0; k < c->cam.nexp; k++) {
                uint32_t z = c->frames[k][3 * p + ch], w = wl[z];
                num += (uint64_t)w * ((c->cal.response[z] * (uint64_t)c->fu.m_q8[k]) >> c->fu.shift);
                den += w;
            }
            c->hdr[3 * p + ch] = den ? (uint32_t)(num / den) : 0;
        }
    for (i = 0; i < c->map.count; i++) {
        uint32_t e = c->map.entry[i], q = e >> (c->map.x_bits + 2 * fb), x = (e >> (2 * fb)) & ((1u << c->map.x_bits) - 1);
        uint32_t fx = (e >> fb) & ((1u << fb) - 1), fy = e & ((1u << fb) - 1), one = 1u << fb, y = 0;
        while (c->map.row_start[y + 1] <= i) y++; /* the entry's row (a real port would store it) */
        for (ch = 0; ch < 3; ch++) {
            const uint32_t *r0 = c->hdr + ((size_t)y * 640 + x) * 3 + ch, *r1 = r0 + 640 * 3;
            c->px[3 * q + ch] = (uint32_t)(((uint64_t)r0[0] * (one - fx) * (one - fy) + (uint64_t)r0[3] * fx * (one - fy) +
                                            (uint64_t)r1[0] * (one - fx) * fy + (uint64_t)r1[3] * fx * fy) >> (2 * fb));
        }
        c->luma[q] = ep_luminance(c->px + 3 * q);
    }
}

/* The table a whole-burst stage runs on (burst1, burst4, burst16, nearest, area), or -1. */
static int burst_taps(const char *stage)
{
    if (!strncmp(stage, "burst", 5)) return atoi(stage + 5);
    return !strcmp(stage, "nearest") ? EP_TAPS_NEAREST : !strcmp(stage, "area") ? EP_TAPS_AREA : -1;
}

int main(int argc, char **argv)
{
    const char *stage = NULL;
    int format = EP_PIX_RGB888, i;
    unsigned pw = 360, ph = 90;
    static ctx c;
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--stage") && i + 1 < argc) stage = argv[++i];
        else if (!strcmp(argv[i], "--format") && i + 1 < argc) format = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--probe") && i + 1 < argc) { if (sscanf(argv[++i], "%ux%u", &pw, &ph) != 2 || pw > PW_MAX || ph > PH_MAX) return 2; }
    }
    setup(&c, format, pw, ph);
    if (stage && burst_taps(stage) >= 0) /* the table for this stage, not measured */
        ep_remap_build(&c.map, &c.cal.lens, (uint16_t)pw, (uint16_t)ph, (uint8_t)burst_taps(stage), c.work, c.words);
    if (stage) {
        CALLGRIND_START_INSTRUMENTATION;
        CALLGRIND_TOGGLE_COLLECT;
        if (!strcmp(stage, "paper")) stage_paper(&c);
        else if (burst_taps(stage) >= 0) stage_burst(&c);
        else stage_fuse(&c);
        CALLGRIND_TOGGLE_COLLECT;
        printf("%s: %u probe pixels, luminance of pixel 0: %u\n", stage, (unsigned)c.map.count, (unsigned)c.luma[0]);
        return 0;
    }
    {
        static const char *const names[6] = {"fuse", "burst1", "burst4", "nearest", "area", "paper"};
        static const uint8_t taps[6] = {1, 1, 4, EP_TAPS_NEAREST, EP_TAPS_AREA, 1};
        int s, r, j;
        printf("stage,probe,median_ms\n");
        for (s = 0; s < 6; s++) {
            double t[9];
            ep_remap_build(&c.map, &c.cal.lens, (uint16_t)pw, (uint16_t)ph, taps[s], c.work, c.words);
            for (r = 0; r < 9; r++) {
                double t0 = now_ms();
                if (s == 5) stage_paper(&c); else if (s) stage_burst(&c); else stage_fuse(&c);
                t[r] = now_ms() - t0;
            }
            for (r = 0; r < 9; r++) for (j = r + 1; j < 9; j++) if (t[j] < t[r]) { double x = t[r]; t[r] = t[j]; t[j] = x; }
            printf("%s,%ux%u,%.3f\n", names[s], pw, ph, t[4]);
        }
    }
    return 0;
}
