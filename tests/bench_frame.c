/* SPDX-License-Identifier: MIT */
/* The device frame: a burst already in memory to the light set the server serves, measured as one
 * thing and stage by stage (the camera excluded):
 *   fuse    the burst fused into the polar probe (ep_capture_begin, ep_fuse_burst or the frames
 *           streamed, ep_fuse_end)
 *   map     the probe's HEALPix map (from the table of taps, or point by point on a microcontroller)
 *   method  the lights (the live method: tree update, compact sources, smoothing; a Q2-Tree on a
 *           microcontroller)
 *   bodies  what the server writes each frame: /lights.json, /lights.csv and the compact tree
 *   frame   all four, one after another
 * The burst: the built-in scene through the simulated camera, auto-bracketed (what `envprobe sim
 * --times auto` writes, so OpenCV can fuse the same frames).
 * usage: bench_frame --write DIR            renders each configuration's burst into DIR (not measured)
 *        bench_frame --read DIR --config K   one measured run under callgrind: the tables' build, then each
 *                                            stage and the frame, each dumped on its own (callgrind.out.N)
 *        bench_frame --read DIR             wall-clock medians of every configuration and stage, CSV
 * Each measured run first fuses the same burst a few times, so the live method is warm and the
 * tables are built: frames 2..N are what a device runs. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
#include <valgrind/callgrind.h>

#include "../envprobe.h"
#include "../port/tools/tools.h"
#include "../port/linux/pipeline.h"
#include "../port/linux/track.h"
#include "../port/sim/camera.h"
#include "../port/sim/scene.h"

typedef struct {
    const char *name;
    int format;
    uint8_t taps;
    int motion, stream, method;
    unsigned sw, sh, pw, ph, order, n, nexp; /* nexp 0: as many exposures as the scene's auto bracket picks */
} frame_cfg;

static const frame_cfg cfgs[] = {
    {"accuracy default (area), UYVY 640x480", EP_PIX_UYVY, EP_TAPS_AREA, 1, 0, TRK_LIVE, 640, 480, 360, 90, 6, 64, 3},
    {"accuracy default (area), RGB888 640x480", EP_PIX_RGB888, EP_TAPS_AREA, 1, 0, TRK_LIVE, 640, 480, 360, 90, 6, 64, 3},
    {"fast path (--fusion fast), UYVY 640x480", EP_PIX_UYVY, EP_TAPS_NEAREST, 1, 0, TRK_LIVE, 640, 480, 360, 90, 6, 64, 3},
    {"fast path (--fusion fast), RGB888 640x480", EP_PIX_RGB888, EP_TAPS_NEAREST, 1, 0, TRK_LIVE, 640, 480, 360, 90, 6, 64, 3},
    {"microcontroller, RGB565 320x240 streamed into 180x45, 24-light Q2-Tree", EP_PIX_RGB565, 1, 0, 1, TRK_Q2CENTROID, 320, 240, 180, 45, 3, 24, 3},
    {"accuracy default (area), UYVY 640x480, auto-bracketed", EP_PIX_UYVY, EP_TAPS_AREA, 1, 0, TRK_LIVE, 640, 480, 360, 90, 6, 64, 0},
};
#define NCFG (sizeof cfgs / sizeof cfgs[0])
static const char *const stage_names[5] = {"fuse", "map", "method", "bodies", "frame"};

typedef struct {
    const frame_cfg *c;
    sim_camera cam;
    ep_calib cal;
    uint8_t *frames[EP_MAX_FRAMES];
    size_t stride;
    pipeline pl;
    trk t;
    uint32_t units[EP_MAX_FRAMES];
    int units_log2;
    char *text;
    size_t text_cap;
    ep_buf tree;
} bench;

static double now_ms(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

/* The camera of configuration c: the default lens scaled to its sensor, auto-bracketed on map. */
static void camera_of(bench *b, const float *map, int mw, int mh)
{
    double k = (double)b->c->sw / 640;
    sim_default(&b->cam);
    b->cam.w = (int)b->c->sw; b->cam.h = (int)b->c->sh;
    b->cam.cx = (b->cam.cx + 0.5) * k - 0.5; b->cam.cy = (b->cam.cy + 0.5) * k - 0.5; b->cam.f *= k;
    b->cam.format = b->c->format;
    sim_auto_bracket(&b->cam, map, mw, mh);
    if (b->c->nexp && b->cam.nexp > b->c->nexp) { /* the same range in fewer, wider steps */
        double span = b->cam.times[0] / b->cam.times[b->cam.nexp - 1];
        unsigned j;
        b->cam.nexp = b->c->nexp;
        for (j = 1; j < b->cam.nexp; j++) b->cam.times[j] = b->cam.times[0] / pow(span, (double)j / (b->cam.nexp - 1));
    }
    b->stride = sim_stride(&b->cam);
}

/* The burst file of configuration k in dir: the camera, then the frames. */
static int burst_file(bench *b, const char *dir, unsigned k, int write, const float *map, int mw, int mh)
{
    char path[1024];
    unsigned j;
    int ok = 1;
    FILE *f;
    snprintf(path, sizeof path, "%s/frame-burst.%u", dir, k);
    if (!(f = fopen(path, write ? "wb" : "rb"))) return fail("%s: cannot open", path);
    if (write) {
        camera_of(b, map, mw, mh);
        for (j = 0; j < b->cam.nexp; j++) b->frames[j] = malloc(b->stride * b->cam.h);
        sim_burst(&b->cam, map, mw, mh, 0, b->frames);
        ok = fwrite(&b->cam, sizeof b->cam, 1, f) == 1;
        if (ok) { /* the exposure times, for `envprobe sim --times` to render the same burst for OpenCV */
            FILE *t;
            snprintf(path, sizeof path, "%s/frame-times.%u", dir, k);
            if (!(t = fopen(path, "w"))) return fail("%s: cannot open", path);
            for (j = 0; j < b->cam.nexp; j++) fprintf(t, "%s%.9g", j ? "," : "", b->cam.times[j]);
            fclose(t);
        }
        for (j = 0; j < b->cam.nexp && ok; j++) ok = fwrite(b->frames[j], b->stride * b->cam.h, 1, f) == 1;
    } else {
        ok = fread(&b->cam, sizeof b->cam, 1, f) == 1;
        b->stride = sim_stride(&b->cam);
        for (j = 0; j < b->cam.nexp && ok; j++) ok = (b->frames[j] = malloc(b->stride * b->cam.h)) && fread(b->frames[j], b->stride * b->cam.h, 1, f) == 1;
    }
    fclose(f);
    return ok ? 0 : fail("%s: short", path);
}

static int setup(bench *b, unsigned k)
{
    char text[16384];
    unsigned line;
    const char *why;
    ep_capture_cfg cfg;
    trk_opts o;
    size_t n = sim_calib_text(&b->cam, text, sizeof text, 1);
    if (!n || ep_calib_parse(&b->cal, text, n, 0, &line, &why) != EP_OK) return fail("calibration: %s", why);
    if (b->c->taps == EP_TAPS_NEAREST) pipeline_cfg_fast(&cfg); /* what serve --fusion fast runs */
    else pipeline_cfg_default(&cfg);                            /* what serve runs */
    cfg.pw = (uint16_t)b->c->pw; cfg.ph = (uint16_t)b->c->ph; cfg.taps = b->c->taps; cfg.order = (uint8_t)b->c->order;
    cfg.map_table = !b->c->stream; /* a microcontroller keeps no table of taps: it builds the map point by point */
    if (pipeline_setup(&b->pl, &b->cal, &cfg) || pipeline_times(b->cam.times, b->cam.nexp, b->units, &b->units_log2)) return 1;
    trk_defaults(&o);
    o.order = b->c->order;
    if (trk_init(&b->t, b->c->method, b->c->n, &o)) return 1;
    b->text_cap = 256 + (size_t)(b->t.ls.cap + 16) * 120;
    b->text = malloc(b->text_cap);
    b->tree.cap = 1 << 20;
    b->tree.buf = malloc(b->tree.cap);
    (void)k;
    return !b->text || !b->tree.buf;
}

/* FNV-1a over the probe's values: a change of code that must not change the output keeps it. */
static uint32_t probe_hash(const ep_image *p)
{
    uint32_t h = 2166136261u;
    size_t i, n = (size_t)3 * p->w * p->h;
    for (i = 0; i < n; i++) h = (h ^ p->px[i]) * 16777619u;
    return (h ^ (uint32_t)p->scale_log2) * 16777619u;
}

/* The same over the map's prefix sums and moments. */
static uint32_t map_hash(const ep_hpx_map *m)
{
    uint32_t h = 2166136261u, c;
    size_t i;
    for (c = 0; c < 7; c++)
        for (i = 0; i <= m->npix; i++) {
            uint64_t v = c < 4 ? m->sum[c][i] : (uint64_t)m->mom[c - 4][i];
            h = (h ^ (uint32_t)v ^ (uint32_t)(v >> 32)) * 16777619u;
        }
    return h;
}

/* The same over the last body written (/lights.csv). */
static uint32_t text_hash(const char *t)
{
    uint32_t h = 2166136261u;
    for (; *t; t++) h = (h ^ (uint8_t)*t) * 16777619u;
    return h;
}

static void stage_fuse(bench *b)
{
    ep_capture *c = &b->pl.cap;
    unsigned k;
    ep_capture_begin(c, (uint8_t)b->c->format, b->units, b->units_log2, b->cam.nexp, (uint8_t)b->c->motion);
    if (b->c->stream) for (k = 0; k < b->cam.nexp; k++) ep_fuse_frame(&c->fuse, k, b->frames[k], b->stride);
    else ep_fuse_burst(&c->fuse, (const uint8_t *const *)b->frames, b->stride, c->fuse_work, c->fuse_words);
    ep_fuse_end(&c->fuse, NULL);
}

static void stage_map(bench *b)
{
    ep_capture *c = &b->pl.cap;
    if (c->cfg.grid) return; /* fusion wrote the map, and the probe */
    if (c->cfg.map_table) ep_hpx_map_apply(&c->map, &c->hpx, &c->probe, c->map_work, c->map_words);
    else ep_hpx_map_build(&c->map, &c->probe, c->cfg.order, c->map_work, c->map_words);
}

static void stage_method(bench *b) { pipeline_lights(&b->pl, &b->t); }

static void stage_bodies(bench *b)
{
    size_t len;
    ep_lights_json(&b->t.ls, b->text, b->text_cap, &len);
    ep_lights_csv(&b->t.ls, b->text, b->text_cap, &len);
    b->tree.len = 0;
    if (b->t.has_tree) ep_q2_write_frame(&b->t.tree, 1, 0, ep_buf_write, &b->tree);
}

static void run_stage(bench *b, int s)
{
    if (s == 0 || s == 4) stage_fuse(b);
    if (s == 1 || s == 4) stage_map(b);
    if (s == 2 || s == 4) stage_method(b);
    if (s == 3 || s == 4) stage_bodies(b);
}

int main(int argc, char **argv)
{
    const char *dir = NULL;
    int write = 0, cfg = -1, i;
    unsigned k, j;
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--write") && i + 1 < argc) { write = 1; dir = argv[++i]; }
        else if (!strcmp(argv[i], "--read") && i + 1 < argc) dir = argv[++i];
        else if (!strcmp(argv[i], "--config") && i + 1 < argc) cfg = atoi(argv[++i]);
        else return fail("bench_frame: unknown option '%s'", argv[i]);
    }
    if (!dir) return fail("bench_frame --write DIR | --read DIR [--config K]");
    if (write) {
        int mw, mh;
        float *map = load_map(NULL, 512, &mw, &mh); /* the built-in scene, as `envprobe sim` renders it */
        for (k = 0; k < NCFG; k++) {
            bench b;
            memset(&b, 0, sizeof b);
            b.c = &cfgs[k];
            if (!map || burst_file(&b, dir, k, 1, map, mw, mh)) return 1;
            for (j = 0; j < b.cam.nexp; j++) free(b.frames[j]);
        }
        free(map);
        return 0;
    }
    if (cfg >= 0) { /* one measured run: callgrind dumps the build, then each stage, then the frame */
        static bench b;
        if (cfg >= (int)NCFG) return fail("--config 0..%u", (unsigned)NCFG - 1);
        b.c = &cfgs[cfg];
        if (burst_file(&b, dir, (unsigned)cfg, 0, NULL, 0, 0)) return 1;
        CALLGRIND_START_INSTRUMENTATION;
        CALLGRIND_TOGGLE_COLLECT;
        if (setup(&b, (unsigned)cfg)) return 1; /* the tables, once per calibration */
        CALLGRIND_TOGGLE_COLLECT;
        CALLGRIND_DUMP_STATS_AT("tables");
        for (j = 0; j < 4; j++) run_stage(&b, 4); /* warm: the live method's state, the frames after the first */
        for (i = 0; i < 5; i++) {
            CALLGRIND_TOGGLE_COLLECT;
            run_stage(&b, i);
            CALLGRIND_TOGGLE_COLLECT;
            CALLGRIND_DUMP_STATS_AT(stage_names[i]);
        }
        printf("%s: %u exposures, %u lights, %u table builds, probe hash %08x, map hash %08x, lights hash %08x\n", b.c->name, b.cam.nexp, b.t.ls.count, b.pl.cap.builds, probe_hash(&b.pl.cap.probe), map_hash(&b.pl.cap.map), text_hash(b.text));
        return 0;
    }
    printf("config,exposures,lights,fuse_ms,map_ms,method_ms,bodies_ms,frame_ms\n");
    for (k = 0; k < NCFG; k++) {
        static bench b;
        double ms[5];
        int s, r, q;
        memset(&b, 0, sizeof b);
        b.c = &cfgs[k];
        if (burst_file(&b, dir, k, 0, NULL, 0, 0) || setup(&b, k)) return 1;
        for (j = 0; j < 4; j++) run_stage(&b, 4);
        for (s = 0; s < 5; s++) {
            double t[9];
            for (r = 0; r < 9; r++) { double t0 = now_ms(); run_stage(&b, s); t[r] = now_ms() - t0; }
            for (r = 0; r < 9; r++) for (q = r + 1; q < 9; q++) if (t[q] < t[r]) { double x = t[r]; t[r] = t[q]; t[q] = x; }
            ms[s] = t[4];
        }
        printf("%d,%u,%u,%.2f,%.2f,%.2f,%.2f,%.2f\n", (int)k, b.cam.nexp, b.t.ls.count, ms[0], ms[1], ms[2], ms[3], ms[4]);
        trk_free(&b.t);
        pipeline_free(&b.pl);
        for (j = 0; j < b.cam.nexp; j++) free(b.frames[j]);
        free(b.text); free(b.tree.buf);
    }
    return 0;
}
