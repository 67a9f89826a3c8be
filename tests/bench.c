/* SPDX-License-Identifier: MIT */
/* Benchmarks (host): wall-clock medians of repeated runs, and one stage at a time under
 * callgrind for instruction counts, which repeat exactly from run to run.
 *   bench FILE.hdr                        the timing table
 *   bench --stage NAME -n N --order K [--size WxH] [--time] FILE.hdr   one run of one stage, collected by
 *       callgrind (pharr, hemigon, q2tree: a whole sample generation; map, sat-tree, update, rebuild:
 *       the Q2-Tree's parts); --size resamples the map first, --time adds the median of nine runs
 * Stages: map (resampling onto HEALPix and the prefix sums), sat-tree (prefix sums, tree and
 * lights, the paper's "sample generation"), update and rebuild (the next frame's tree and
 * lights, incrementally or from scratch, on its ready map), pharr (CDFs and samples). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <valgrind/callgrind.h>

#include "../envprobe.h"

static double now_ms(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

static int cmp_double(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return x < y ? -1 : x > y; }

typedef struct {
    ep_image im, next;  /* a frame, and the next: turned by one column, with a lamp on */
    ep_hpx_map m;
    uint64_t *work, *perpix;
    size_t words;
    ep_q2node *nodes;
    ep_lightset ls;
    uint32_t *pwork;
    ep_pharr ph;
    ep_q2dyn dyn;
    ep_q2dnode *pool;
    ep_q2hent *ha, *hb;
} ctx;

/* The map's sums back to per-pixel values, so that ep_hpx_map_finish can be run again. */
static void unprefix(ctx *c)
{
    size_t n = 7 * ((size_t)c->m.npix + 1);
    memcpy(c->work, c->perpix, n * sizeof *c->work);
}

static void run_stage(ctx *c, const char *stage, unsigned order, uint32_t n)
{
    if (!strcmp(stage, "map")) {
        ep_hpx_map_build(&c->m, &c->im, order, c->work, c->words);
    } else if (!strcmp(stage, "sat-tree")) {
        ep_q2tree t = {0};
        ep_hpx_map_finish(&c->m);
        ep_q2_build(&t, &c->m, n, c->nodes, ep_q2_nodes(n));
        ep_q2_lights(&t, EP_PLACE_CENTROID, &c->ls);
    } else if (!strcmp(stage, "update")) { /* the live tree, from the last frame's to this one's */
        ep_q2tree t = {0};
        ep_q2dyn_update(&c->dyn, &c->m, n);
        ep_q2dyn_tree(&c->dyn, &t, c->nodes, ep_q2_nodes(n));
        ep_q2_lights(&t, EP_PLACE_CENTROID, &c->ls);
    } else if (!strcmp(stage, "rebuild")) { /* the same frame from scratch */
        ep_q2tree t = {0};
        ep_q2_build(&t, &c->m, n, c->nodes, ep_q2_nodes(n));
        ep_q2_lights(&t, EP_PLACE_CENTROID, &c->ls);
    } else if (!strcmp(stage, "pharr")) {
        ep_pharr_build(&c->ph, &c->im, c->pwork, ep_pharr_work_words(c->im.w, c->im.h));
        ep_pharr_sample(&c->ph, n, &c->ls);
    } else if (!strcmp(stage, "hemigon")) { /* one frame: its cells' CDFs and the samples (the filters are per sequence) */
        ep_hemigon g;
        ep_hemigon_build(&g, &c->im, 64, c->pwork, ep_hemigon_work_words(64, c->im.layout));
        ep_hemigon_sample(&g, n, &c->ls);
    } else if (!strcmp(stage, "q2tree")) { /* the whole of the Q2-Tree's sample generation from the probe: the map, the tree, the lights */
        ep_q2tree t = {0};
        ep_hpx_map_build(&c->m, &c->im, order, c->work, c->words);
        ep_q2_build(&t, &c->m, n, c->nodes, ep_q2_nodes(n));
        ep_q2_lights(&t, EP_PLACE_CENTROID, &c->ls);
    }
}

/* Prepares the state a stage starts from (not measured). */
static void prepare(ctx *c, const char *stage, unsigned order, uint32_t lights)
{
    size_t n;
    c->words = ep_hpx_map_words(order, c->im.w);
    ep_hpx_map_build(&c->m, &c->im, order, c->work, c->words);
    if (!strcmp(stage, "update") || !strcmp(stage, "rebuild")) { /* the tree of this frame, then the next frame's map */
        ep_q2dyn_init(&c->dyn, c->pool, c->ha, c->hb, ep_q2dyn_nodes(65535));
        ep_q2dyn_update(&c->dyn, &c->m, lights);
        ep_hpx_map_build(&c->m, &c->next, order, c->work, c->words);
    }
    n = 7 * ((size_t)c->m.npix + 1);
    if (!strcmp(stage, "sat-tree")) { /* keep per-pixel values: difference the prefix sums */
        size_t k, i;
        memcpy(c->perpix, c->work, n * sizeof *c->work);
        for (k = 0; k < 7; k++) {
            uint64_t *a = c->perpix + k * ((size_t)c->m.npix + 1);
            for (i = c->m.npix; i > 0; i--) a[i] -= a[i - 1];
        }
        unprefix(c);
    }
}

int main(int argc, char **argv)
{
    const char *stage = NULL, *path = NULL;
    unsigned order = 6, i;
    uint32_t n = 200;
    unsigned size_w = 0, size_h = 0; /* --size: the map resampled to this first (the probe-size series) */
    int timed = 0;                   /* --time: after the measured run, the median of nine */
    ctx c;
    FILE *f;
    long len;
    uint8_t *buf;
    ep_hdr_info info;
    for (i = 1; i < (unsigned)argc; i++) {
        if (!strcmp(argv[i], "--stage") && i + 1 < (unsigned)argc) stage = argv[++i];
        else if (!strcmp(argv[i], "-n") && i + 1 < (unsigned)argc) n = (uint32_t)atol(argv[++i]);
        else if (!strcmp(argv[i], "--order") && i + 1 < (unsigned)argc) order = (unsigned)atoi(argv[++i]);
        else if (!strcmp(argv[i], "--time")) timed = 1;
        else if (!strcmp(argv[i], "--size") && i + 1 < (unsigned)argc) {
            if (sscanf(argv[++i], "%ux%u", &size_w, &size_h) != 2 || size_w < 8 || size_h < 4 || size_w > 4096 || size_h > 2048) { fprintf(stderr, "bench: --size WxH\n"); return 2; }
        }
        else path = argv[i];
    }
    if (!path || !(f = fopen(path, "rb"))) { fprintf(stderr, "bench: need a readable FILE.hdr\n"); return 2; }
    fseek(f, 0, SEEK_END); len = ftell(f); fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)len);
    if (fread(buf, 1, (size_t)len, f) != (size_t)len) return 2;
    fclose(f);
    ep_hdr_peek(buf, (size_t)len, &info);
    c.im.cap_px = (size_t)info.w * info.h;
    c.im.px = malloc(c.im.cap_px * 12);
    if (ep_hdr_read(buf, (size_t)len, &c.im, &info) != EP_OK) { fprintf(stderr, "bench: %s: not a Radiance file\n", path); return 2; }
    if (size_w) { /* by the core's exact resampler, so every size holds the same light */
        ep_image r;
        r.px = malloc((size_t)size_w * size_h * 12);
        if (!r.px || ep_image_init(&r, r.px, (size_t)size_w * size_h, (uint16_t)size_w, (uint16_t)size_h, c.im.layout) != EP_OK || ep_resample(&c.im, &r) != EP_OK) {
            fprintf(stderr, "bench: cannot resample to %ux%u\n", size_w, size_h);
            return 2;
        }
        free(c.im.px);
        c.im = r;
    }
    c.work = malloc(ep_hpx_map_words(7, c.im.w) * sizeof *c.work);
    c.perpix = malloc(ep_hpx_map_words(7, c.im.w) * sizeof *c.perpix);
    c.nodes = malloc(sizeof *c.nodes * ep_q2_nodes(65535));
    c.ls.light = malloc(sizeof *c.ls.light * 65536); c.ls.cap = 65536;
    c.pwork = malloc((ep_pharr_work_words(c.im.w, c.im.h) > ep_hemigon_work_words(64, c.im.layout) ? ep_pharr_work_words(c.im.w, c.im.h)
                                                                                          : ep_hemigon_work_words(64, c.im.layout)) * sizeof *c.pwork);
    c.pool = malloc(sizeof *c.pool * ep_q2dyn_nodes(65535));
    c.ha = malloc(sizeof *c.ha * ep_q2dyn_nodes(65535));
    c.hb = malloc(sizeof *c.hb * ep_q2dyn_nodes(65535));
    c.next = c.im;
    c.next.px = malloc(c.im.cap_px * 12);
    {
        size_t v, u;
        for (v = 0; v < c.im.h; v++)
            for (u = 0; u < c.im.w; u++)
                memcpy(c.next.px + (v * c.im.w + u) * 3, c.im.px + (v * c.im.w + (u + 1) % c.im.w) * 3, 12);
        c.next.px[(c.im.h / 3 * c.im.w + c.im.w / 5) * 3 + 1] |= 0xF0000000u;
    }
    if (stage) { /* one measured run: callgrind collects only between the toggles */
        prepare(&c, stage, order, n);
        CALLGRIND_TOGGLE_COLLECT;
        run_stage(&c, stage, order, n);
        CALLGRIND_TOGGLE_COLLECT;
        printf("%s n=%u order=%u: %u lights\n", stage, (unsigned)n, order, (unsigned)c.ls.count);
        if (timed) { /* then the host's median of nine runs, in ms */
            double t[9];
            unsigned r;
            for (r = 0; r < 9; r++) {
                double t0;
                prepare(&c, stage, order, n);
                t0 = now_ms();
                run_stage(&c, stage, order, n);
                t[r] = now_ms() - t0;
            }
            qsort(t, 9, sizeof *t, cmp_double);
            printf("median_ms %.3f\n", t[4]);
        }
        return 0;
    }
    {
        static const char *stages[] = {"map", "sat-tree", "pharr"};
        static const uint32_t counts[] = {200, 1000, 10000};
        unsigned s, o, k, r;
        printf("stage,order,lights,median_ms\n");
        for (s = 0; s < 3; s++)
            for (o = 6; o <= 7; o++)
                for (k = 0; k < 3; k++) {
                    double t[9];
                    if (s == 0 && k) continue;      /* the map does not depend on the count */
                    if (s == 2 && o == 7) continue; /* nor does Pharr on the order */
                    prepare(&c, stages[s], o, counts[k]);
                    for (r = 0; r < 9; r++) {
                        double t0;
                        if (s == 1) unprefix(&c);
                        t0 = now_ms();
                        run_stage(&c, stages[s], o, counts[k]);
                        t[r] = now_ms() - t0;
                    }
                    qsort(t, 9, sizeof t[0], cmp_double);
                    printf("%s,%u,%u,%.3f\n", stages[s], o, s == 0 ? 0 : counts[k], t[4]);
                }
    }
    return 0;
}
