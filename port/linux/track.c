/* SPDX-License-Identifier: MIT */
/* Every sampler as a method over a sequence of frames. */
#include "track.h"
#include "host.h"

#include <stdlib.h>
#include <string.h>

const char *const trk_name[TRK_COUNT] = {"pharr", "hemigon", "q2tree-centre", "q2tree-centroid", "live"};

void trk_defaults(trk_opts *o)
{
    o->order = 6;
    o->side = 64;
    ep_filter_defaults(&o->filter);
    ep_live_defaults(&o->live);
    o->tolerance_ppm = 5000;
    o->auto_max = TRK_AUTO_MAX;
    o->auto_period = 15;
    o->a_q16 = o->b_q16 = 0;
    o->unfiltered = 0;
}

int trk_find(const char *name)
{
    int i;
    if (!strcmp(name, "q2tree")) return TRK_Q2CENTROID;
    for (i = 0; i < TRK_COUNT; i++) if (!strcmp(name, trk_name[i])) return i;
    return -1;
}

/* Work memory slot k of at least size bytes. */
static void *grow(trk *t, unsigned k, size_t size)
{
    if (t->mem_size[k] < size) {
        void *p = realloc(t->mem[k], size);
        if (!p) return NULL;
        t->mem[k] = p;
        t->mem_size[k] = size;
    }
    return t->mem[k];
}

int trk_init(trk *t, int method, uint32_t n, const trk_opts *o)
{
    ep_err e;
    memset(t, 0, sizeof *t);
    if (method < 0 || method >= TRK_COUNT) return fail("unknown method");
    t->method = method; t->n = n; t->o = *o;
    if (!n && method != TRK_Q2CENTRE && method != TRK_Q2CENTROID && method != TRK_LIVE)
        return fail("%s: -n auto is for the q2tree methods and live", trk_name[method]);
    if (!n && (o->auto_max < 12 || o->auto_max > EP_MAX_LIGHTS)) return fail("%s: --max is 12 to %d (the tree's 12 base quads at least)", trk_name[method], EP_MAX_LIGHTS);
    if (method == TRK_LIVE && (n ? n : o->auto_max) > ep_live_max_n(&o->live))
        return fail("live: %s is 1 to %u (the most lights its smoother follows)", n ? "-n" : "--max", ep_live_max_n(&o->live));
    if (!n && !o->auto_period) return fail("live: the count's period is at least a frame");
    if (!n && !(t->autow = malloc(sizeof *t->autow))) return fail("out of memory");
    t->ls.cap = ep_live_lights(n ? n : o->auto_max, &o->live); /* n, or the 12 base quads a tree merges down to n */
    t->ls.light = malloc(t->ls.cap * sizeof *t->ls.light);
    if (!t->ls.light) return fail("out of memory");
    if (method == TRK_HEMIGON && !o->unfiltered) {
        if (!(t->filter = malloc(sizeof *t->filter))) return fail("out of memory");
        if ((e = ep_filter_init(t->filter, &o->filter)) != EP_OK) return fail("hemigon filters: %s", ep_strerror(e));
    } else if (method == TRK_LIVE) {
        uint32_t cap = ep_live_nodes(n ? n : o->auto_max, &o->live);
        ep_q2dnode *pool = grow(t, 2, cap * sizeof *pool);
        ep_q2hent *lh = grow(t, 3, cap * sizeof *lh), *mh = grow(t, 4, cap * sizeof *mh);
        ep_q2node *nodes = grow(t, 5, cap * sizeof *nodes);
        uint32_t npix = 12u << (2 * o->order), *mem = grow(t, 6, npix * sizeof *mem); /* a word a pixel, for compact sources */
        if (!(t->live = malloc(sizeof *t->live)) || !pool || !lh || !mh || !nodes || !mem) return fail("out of memory");
        if ((e = ep_live_init(t->live, pool, lh, mh, nodes, cap, &o->live)) != EP_OK) return fail("live: %s", ep_strerror(e));
        ep_live_memory(t->live, mem, npix);
    }
    return 0;
}

int trk_frame(trk *t, const ep_image *im) { return trk_frame_map(t, im, NULL); }

/* Live with -n auto: once a period, the count the tree's estimate gives for the tolerance (at
 * most --max); the count in force moves to it when it needs more, or 20% fewer would do, so it
 * changes at most once a period and only past that band. */
static ep_err live_count(trk *t, const ep_hpx_map *map)
{
    uint32_t cap = ep_q2_nodes(t->o.auto_max), c;
    ep_q2node *nodes;
    ep_q2tree est;
    ep_err e;
    if (t->frames++ % t->o.auto_period && t->live_n) return EP_OK;
    if (!(nodes = grow(t, 7, cap * sizeof *nodes))) return EP_E_SPACE;
    if (!map->sum[3][map->npix]) return EP_OK; /* a black frame: the count stays */
    memset(&est, 0, sizeof est);
    est.a_q16 = t->o.a_q16; est.b_q16 = t->o.b_q16;
    if ((e = ep_q2_build_auto(&est, map, t->o.tolerance_ppm, t->o.auto_max, EP_PLACE_CENTROID, nodes, cap, t->autow)) != EP_OK) return e;
    c = est.lit < 12 ? 12 : est.lit;
    if (!t->live_n || c > t->live_n || 5 * c < 4 * t->live_n) t->live_n = c;
    return EP_OK;
}

int trk_frame_map(trk *t, const ep_image *im, const ep_hpx_map *given)
{
    ep_err e = EP_OK;
    if (t->method == TRK_PHARR) {
        ep_pharr p;
        size_t words = ep_pharr_work_words(im->w, im->h);
        uint32_t *work = grow(t, 0, words * 4);
        if (!work) return fail("out of memory");
        e = ep_pharr_build(&p, im, work, words);
        if (e == EP_OK) e = ep_pharr_sample(&p, t->n, &t->ls);
    } else if (t->method == TRK_HEMIGON) {
        ep_hemigon g;
        size_t words = ep_hemigon_work_words(t->o.side, im->layout);
        uint32_t *work = grow(t, 0, words * 4);
        if (!work) return fail("out of memory");
        e = ep_hemigon_build(&g, im, t->o.side, work, words);
        if (e == EP_OK) e = ep_hemigon_sample(&g, t->n, &t->ls);
        if (e == EP_OK && t->filter) e = ep_filter_apply(t->filter, &t->ls);
    } else {
        ep_hpx_map *map = &t->map; /* the live tree refers to it from frame to frame */
        if (given && given->order == t->o.order && given->npix) *map = *given; /* the pipeline's, from its table of taps */
        else {
            size_t words = ep_hpx_map_words(t->o.order, im->w);
            uint64_t *work = grow(t, 1, words * 8);
            if (!work) return fail("out of memory");
            e = ep_hpx_map_build(map, im, t->o.order, work, words);
        }
        t->has_tree = 0;
        if (e == EP_OK && t->method == TRK_LIVE) {
            if (!t->n) e = live_count(t, map);
            if (e == EP_OK) e = ep_live_update(t->live, map, t->n ? t->n : t->live_n ? t->live_n : 12, &t->ls); /* 12 until a lit frame counts */
            t->tree = t->live->view;
        } else if (e == EP_OK) {
            uint8_t place = t->method == TRK_Q2CENTRE ? EP_PLACE_CENTRE : EP_PLACE_CENTROID;
            uint32_t cap = 4 * ep_q2_nodes(t->n ? t->n : t->o.auto_max); /* room for dark leaves: a light on black splits deep */
            ep_q2node *nodes = grow(t, 5, cap * sizeof *nodes);
            if (!nodes) return fail("out of memory");
            t->tree.a_q16 = t->o.a_q16; t->tree.b_q16 = t->o.b_q16;
            e = t->n ? ep_q2_build(&t->tree, map, t->n, nodes, cap)
                     : ep_q2_build_auto(&t->tree, map, t->o.tolerance_ppm, t->o.auto_max, place, nodes, cap, t->autow);
            if (e == EP_E_SPACE) e = EP_OK; /* out of room for dark leaves: a whole tree of fewer lights */
            if (e == EP_OK) e = ep_q2_lights(&t->tree, place, &t->ls);
        }
        t->has_tree = e == EP_OK;
    }
    if (e == EP_E_EMPTY) { t->ls.count = 0; t->has_tree = 0; return 0; } /* a black frame: no lights, and the sequence goes on */
    if (e != EP_OK) return fail("%s: %s", trk_name[t->method], ep_strerror(e));
    return 0;
}

void trk_free(trk *t)
{
    unsigned k;
    free(t->ls.light);
    free(t->filter);
    free(t->live);
    free(t->autow);
    for (k = 0; k < 8; k++) free(t->mem[k]);
    memset(t, 0, sizeof *t);
}
