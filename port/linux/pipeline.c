/* SPDX-License-Identifier: MIT */
/* The device's frame through the core's capture pipeline: see pipeline.h. */
#include "pipeline.h"
#include "host.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void pipeline_cfg_default(ep_capture_cfg *cfg)
{
    memset(cfg, 0, sizeof *cfg);
    cfg->pw = 360; cfg->ph = 90;
    cfg->taps = EP_TAPS_AREA;
    cfg->order = 6;
    cfg->map_table = 1;
}

void pipeline_cfg_fast(ep_capture_cfg *cfg)
{
    pipeline_cfg_default(cfg);
    cfg->taps = EP_TAPS_NEAREST;
    cfg->grid = 1; /* fused straight onto the map's cells */
}

/* Configurations compared field by field: a struct's padding is no part of it. */
static int same_cfg(const ep_capture_cfg *a, const ep_capture_cfg *b)
{
    return a->pw == b->pw && a->ph == b->ph && a->taps == b->taps && a->order == b->order && a->map_table == b->map_table &&
           a->map_points == b->map_points && a->grid == b->grid;
}

int pipeline_setup(pipeline *p, const ep_calib *cal, const ep_capture_cfg *cfg)
{
    ep_capture next;
    size_t bytes;
    void *mem;
    ep_err e;
    if (p->ready && same_cfg(&p->cap.cfg, cfg) && !memcmp(&p->cap.cal, cal, sizeof *cal)) return 0;
    if (cfg->map_points > 8) return fail("capture: the map's taps take 0 (as the grid needs) to 8 points a side of a probe pixel, not %u", cfg->map_points);
    if (!(bytes = ep_capture_bytes(cfg, cal)))
        return fail("capture: a %ux%u probe from a %ux%u sensor at HEALPix order %u cannot be served (limits: %d probe pixels, sensor %dx%d, order %d)",
                    cfg->pw, cfg->ph, cal->lens.w, cal->lens.h, cfg->order, EP_MAX_PROBE_PX, EP_MAX_WIDTH, EP_MAX_HEIGHT, EP_HPX_MAX_ORDER);
    if (!(mem = malloc(bytes))) return fail("capture: out of memory (%zu bytes of tables)", bytes);
    next.builds = p->cap.builds;
    if ((e = ep_capture_init(&next, cfg, cal, mem, bytes)) != EP_OK) {
        free(mem);
        return fail("capture: the tables for a %ux%u probe: %s", cfg->pw, cfg->ph, ep_strerror(e));
    }
    free(p->mem); /* the new tables replace the last good ones only once they are built */
    p->cap = next;
    p->mem = mem;
    p->mem_bytes = bytes;
    p->ready = 1;
    return 0;
}

int pipeline_times(const double *times_s, unsigned n, uint32_t *units, int *units_log2)
{
    double lo = INFINITY, hi = 0;
    unsigned k;
    int l;
    for (k = 0; k < n; k++) {
        if (!(times_s[k] > 0) || !isfinite(times_s[k])) return fail("exposure times must be positive seconds, not %g", times_s[k]);
        if (times_s[k] < lo) lo = times_s[k];
        if (times_s[k] > hi) hi = times_s[k];
    }
    if (hi / lo > 65536) return fail("exposures %g s and %g s are more than 65536:1 apart", hi, lo);
    l = (int)ceil(log2(hi * 1e6)) - 31; /* the longest in [2^30, 2^31) units, so the shortest (at most 65536 times shorter) holds 2^14 or more */
    if (l < -30 || l > 30) return fail("exposure times of %g to %g s are outside what fusion counts", lo, hi);
    for (k = 0; k < n; k++) units[k] = (uint32_t)llround(ldexp(times_s[k] * 1e6, -l));
    *units_log2 = l;
    return 0;
}

/* The share, in per cent, of the burst's samples that no exposure took well. */
static double unexposed_pct(const ep_capture *c)
{
    return c->fuse.samples ? 100.0 * ((double)c->fuse.dark + c->fuse.saturated) / c->fuse.samples : 0;
}

int pipeline_burst(pipeline *p, const uint8_t *const *frames, size_t stride, int format, const double *times_s,
                   unsigned n, int motion, int strict, char *warn, size_t warn_cap)
{
    uint32_t units[EP_MAX_FRAMES];
    int l;
    double bad;
    ep_err e;
    if (warn && warn_cap) warn[0] = 0;
    if (!p->ready) return fail("capture: no tables (the set-up failed)");
    if (n == 0 || n > EP_MAX_FRAMES) return fail("a burst holds 1 to %d exposures, not %u", EP_MAX_FRAMES, n);
    if (pipeline_times(times_s, n, units, &l)) return 1;
    e = ep_capture_burst(&p->cap, frames, stride, (uint8_t)format, units, l, n, (uint8_t)(motion != 0));
    if (e != EP_OK) return fail("fusion: %s", ep_strerror(e));
    if ((bad = unexposed_pct(&p->cap)) > 50) {
        const char *side = p->cap.fuse.dark >= p->cap.fuse.saturated ? "dark" : "saturated";
        if (strict)
            return fail("fusion: %.0f%% of the burst's samples are %s in every exposure: bracket wider (--times auto, or longer and shorter exposures)", bad, side);
        if (warn) snprintf(warn, warn_cap, "%.0f%% of the samples %s in every exposure: bracket wider (exposures=auto)", bad, side);
    }
    return 0;
}

int pipeline_lights(pipeline *p, trk *t)
{
    ep_hpx_map *m = p->cap.cfg.order == t->o.order && p->cap.map.npix ? &p->cap.map : NULL;
    return trk_frame_map(t, &p->cap.probe, m);
}

void pipeline_free(pipeline *p)
{
    free(p->mem);
    memset(p, 0, sizeof *p);
}
