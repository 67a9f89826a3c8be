/* SPDX-License-Identifier: MIT */
/* The samplers as frame-by-frame methods with their temporal state (host side). */
#ifndef EP_TRACK_H
#define EP_TRACK_H
#include "../../envprobe.h"

enum { TRK_PHARR = 0, TRK_HEMIGON, TRK_Q2CENTRE, TRK_Q2CENTROID, TRK_LIVE, TRK_COUNT };
/* pharr, hemigon (with its filters), q2tree-centre (the paper's: rebuilt each frame, a light at
 * each quad's jittered centre), q2tree-centroid (rebuilt, energy centroids), live (the default). */
extern const char *const trk_name[TRK_COUNT];

typedef struct {
    unsigned order;         /* HEALPix order for the Q2-Tree methods (6: nside 64) */
    uint16_t side;          /* Hemigon's square (64) */
    ep_filter_cfg filter;   /* Hemigon's filters */
    ep_live_cfg live;       /* live: hysteresis, slack and smoothing */
    uint32_t tolerance_ppm; /* the Q2-Tree methods with n = 0 (auto): the diffuse error asked for (5000: 0.5%) */
    uint32_t auto_max;      /* and the most lights it may choose (TRK_AUTO_MAX; live: --max) */
    uint32_t auto_period;   /* live with n = 0: frames between estimates of the count (15: a second at 15 fps) */
    int32_t a_q16, b_q16;   /* the Q2-Tree's importance L^a · dω^b; 0, 0 for the defaults (1, 1/4) */
    int unfiltered;         /* hemigon without its temporal filters: one map, not a sequence */
} trk_opts;

#define TRK_AUTO_MAX 1024   /* the most lights an automatic count gives */

typedef struct {
    int method;
    uint32_t n;
    trk_opts o;
    ep_lightset ls;         /* the last frame's lights */
    ep_filter *filter;
    ep_live *live;
    ep_hpx_map map;         /* the Q2-Tree methods' map of this frame */
    ep_q2tree tree;         /* their last tree (live: its leaves), for the compact form */
    int has_tree;
    ep_q2auto *autow;       /* the automatic count's work */
    uint32_t live_n, frames; /* live with n = 0: the count in force, and frames seen */
    void *mem[8];           /* work memory, grown as maps need */
    size_t mem_size[8];
} trk;

void trk_defaults(trk_opts *o);
/* The method called name ("q2tree" is q2tree-centroid); -1 if none. */
int trk_find(const char *name);
/* Returns 0, or prints why and returns 1. */
/* n = 0 asks the Q2-Tree methods for the automatic count. */
int trk_init(trk *t, int method, uint32_t n, const trk_opts *o);
/* This frame's lights into t->ls; the state carries over to the next frame. */
int trk_frame(trk *t, const ep_image *probe);
/* The same with the probe's HEALPix map already built at t's order (NULL: build it); the map's
 * memory must last until the next frame. */
int trk_frame_map(trk *t, const ep_image *probe, const ep_hpx_map *map);
void trk_free(trk *t);
#endif
