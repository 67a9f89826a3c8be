/* SPDX-License-Identifier: MIT */
/* The capture chain against the simulated camera's ground truth: lens projection and fusion
 * against float twins, streaming against whole frames, the fallbacks, motion rejection,
 * pixel formats, the response recovery, and the targets on real maps. */
#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"
#include "../port/tools/tools.h"
#include "../port/tools/eval.h"
#include "../port/sim/camera.h"
#include "../port/sim/scene.h"
#include "check.h"

#define PW 360
#define PH 90
#define NPX (PW * PH)
#define MAXMAPS 32
#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

static double lum(const double *c) { return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]; }

/* One captured burst and what the core made of it. */
typedef struct {
    sim_camera cam;
    ep_calib cal;
    uint8_t *frames[EP_MAX_FRAMES];
    float truth[NPX * 3], truth_s[NPX * 3]; /* the map's probe, and the probe as the sensor resolves it */
    ep_image probe;
    uint32_t px[NPX * 3];
    uint8_t wsum[NPX * 3], flags[NPX];
    uint32_t best[NPX * 4];
    ep_remap map;
    uint32_t *work;      /* the table: ep_remap_words for the lens, grown as it needs */
    size_t words;
    ep_fuse fu;
    int burst;      /* 0: frame by frame (ep_fuse_frame, one tap); 1: the whole burst at once (ep_fuse_burst) */
    uint8_t taps;   /* for the burst: 1, 4, 16, EP_TAPS_NEAREST (the polar fast path) or EP_TAPS_AREA */
    int grid;       /* with EP_TAPS_NEAREST: fused onto the order-6 grid (the device's fast path) into gmap and the probe */
    ep_grid g;
    ep_hpx_map gmap;
    uint32_t *gmem;
    uint64_t *gsums;
} capture;

static void cap_free(capture *c)
{
    unsigned k;
    for (k = 0; k < c->cam.nexp; k++) free(c->frames[k]);
    free(c->work); c->work = NULL; c->words = 0;
    free(c->gmem); free(c->gsums); c->gmem = NULL; c->gsums = NULL;
}

/* The grid of the nearest table in c->map, and the map's memory. */
static ep_err cap_grid(capture *c)
{
    size_t gw = ep_grid_words(6, PW, PH), sw = 7 * ((size_t)12 * 4096 + 1);
    if (!c->gmem) c->gmem = malloc(gw * sizeof *c->gmem);
    if (!c->gsums) c->gsums = malloc(sw * sizeof *c->gsums);
    if (!c->gmem || !c->gsums) return EP_E_SPACE;
    return ep_grid_build(&c->g, &c->map, 6, 0, c->gmem, gw, c->gsums, sw);
}

/* Room for a table of these taps on c's lens. */
static int cap_table(capture *c, uint8_t taps)
{
    size_t w = ep_remap_words(&c->cal.lens, PW, PH, taps);
    if (w > c->words) { free(c->work); c->words = 0; if (!(c->work = malloc(w * sizeof *c->work))) return 0; c->words = w; }
    return w != 0;
}

static int cap_calib(capture *c, int with_response)
{
    static char text[65536];
    size_t n = sim_calib_text(&c->cam, text, sizeof text, with_response);
    unsigned line;
    const char *why;
    return n && ep_calib_parse(&c->cal, text, n, 0, &line, &why) == EP_OK;
}

static ep_err cap_fuse(capture *c, int motion)
{
    uint32_t t_us[EP_MAX_FRAMES];
    unsigned k;
    ep_err e;
    for (k = 0; k < c->cam.nexp; k++) t_us[k] = (uint32_t)(c->cam.times[k] * 1e6 + 0.5);
    if ((e = ep_image_init(&c->probe, c->px, NPX, PW, PH, EP_HEMISPHERE)) != EP_OK) return e;
    if (!cap_table(c, c->burst ? c->taps : 1)) return EP_E_SPACE;
    if ((e = ep_remap_build(&c->map, &c->cal.lens, PW, PH, c->burst ? c->taps : 1, c->work, c->words)) != EP_OK) return e;
    if (c->grid && (e = cap_grid(c)) != EP_OK) return e;
    if ((e = ep_fuse_begin(&c->fu, &c->map, &c->cal, (uint8_t)c->cam.format, t_us, c->cam.nexp, &c->probe, c->wsum, c->flags, motion && !c->burst ? c->best : NULL)) != EP_OK) return e;
    if (c->grid) { c->fu.grid = &c->g; c->fu.grid_map = &c->gmap; c->fu.grid_sums = c->gsums; } /* (it writes no flags) */
    if (c->burst) {
        c->fu.motion = (uint8_t)motion; /* no buffer needed there */
        size_t words = ep_fuse_burst_words(&c->map, c->cam.nexp, c->cal.bits) + (c->grid ? 3 * ((size_t)c->g.n + 1) : 0);
        uint32_t *bw = malloc(words * sizeof *bw);
        e = ep_fuse_burst(&c->fu, (const uint8_t *const *)c->frames, sim_stride(&c->cam), bw, words);
        free(bw);
        if (e != EP_OK) return e;
    }
    else for (k = 0; k < c->cam.nexp; k++) if ((e = ep_fuse_frame(&c->fu, k, c->frames[k], sim_stride(&c->cam))) != EP_OK) return e;
    return ep_fuse_end(&c->fu, NULL);
}

/* Renders and fuses; 0 on success. Without a gain, the exposure puts the sensor's 99.5th
 * percentile at 0.9 of full well in the shortest frame (the built-in scene's sun, 2^20 times
 * the ground, clips: the unit tests want its sky and ground exposed). */
static int cap_run(capture *c, const float *map, int mw, int mh, double t)
{
    unsigned k;
    if (!c->cam.gain) sim_auto_gain(&c->cam, map, mw, mh, 0.995);
    for (k = 0; k < c->cam.nexp; k++) c->frames[k] = malloc(sim_stride(&c->cam) * c->cam.h);
    sim_burst(&c->cam, map, mw, mh, t, c->frames);
    sim_truth(&c->cam, map, mw, mh, t, PW, PH, c->truth);
    sim_truth_sensor(&c->cam, map, mw, mh, t, PW, PH, c->truth_s);
    if (!cap_calib(c, 1)) return 1;
    return cap_fuse(c, 1) != EP_OK;
}

static int cmp_d(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
static double median(double *v, int n) { qsort(v, (size_t)n, sizeof *v, cmp_d); return n ? (n & 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2])) : 0; }

/* Median relative luminance error of the fused probe over pixels exposed well in at least
 * one frame (no channel flagged), and the share of such pixels; against the probe as the
 * sensor resolves it, or (map = 1) against the map's own probe. */
static double probe_error_vs(const capture *c, double *share, int map)
{
    static double r[NPX];
    int n = 0, p;
    for (p = 0; p < NPX; p++) {
        double f[3], t[3];
        int ch;
        if (c->flags[p] & (EP_FUSE_SATURATED | EP_FUSE_DARK)) continue; /* not exposed well in any frame */
        for (ch = 0; ch < 3; ch++) { f[ch] = ldexp(c->px[3 * p + ch], c->probe.scale_log2); t[ch] = (map ? c->truth : c->truth_s)[3 * p + ch]; }
        if (lum(t) <= 0) continue;
        r[n++] = fabs(lum(f) - lum(t)) / lum(t);
    }
    *share = (double)n / NPX;
    return median(r, n);
}

static double probe_error(const capture *c, double *share) { return probe_error_vs(c, share, 0); }

/* Diffuse error against the truth probe of n lights of the centroid Q2-Tree on map m. */
static double map_lights_error(const ep_image *truth, const ep_hpx_map *m, unsigned n)
{
    ep_lightset ls;
    ep_q2tree t = {0};
    ev_light *el;
    ev_result res;
    uint32_t cap = ep_q2_nodes(n);
    ep_q2node *nodes = malloc(sizeof *nodes * cap);
    ep_err e;
    ls.light = malloc(sizeof *ls.light * (n + 2));
    ls.cap = n + 2;
    e = ep_q2_build(&t, m, n, nodes, cap);
    if (e == EP_OK) e = ep_q2_lights(&t, EP_PLACE_CENTROID, &ls);
    free(nodes);
    if (e != EP_OK) { free(ls.light); return -1; }
    el = malloc(sizeof *el * ls.count);
    ev_evaluate(truth, el, ev_from_lightset(&ls, el), &res);
    free(el); free(ls.light);
    return res.diffuse;
}

/* A map's luminance power, radiance·sr. */
static double map_power(const ep_hpx_map *m) { return ldexp((double)m->sum[3][m->npix] * m->unit_mant, m->unit_log2); }

/* A probe's luminance power, radiance·sr. */
static double probe_power(const float *px)
{
    double p = 0;
    int q;
    for (q = 0; q < NPX; q++) {
        double rgb[3] = {px[3 * q], px[3 * q + 1], px[3 * q + 2]};
        p += lum(rgb) * (cos(q / PW * M_PI / 2 / PH) - cos((q / PW + 1) * M_PI / 2 / PH)) * 2 * M_PI / PW;
    }
    return p;
}

/* Diffuse error against the truth probe of lights sampled from im. */
static double lights_error(const ep_image *truth, const ep_image *im, int method, unsigned n)
{
    ep_lightset ls;
    ev_light *el;
    ev_result res;
    ep_err e;
    ls.light = malloc(sizeof *ls.light * (n + 2));
    ls.cap = n + 2;
    if (method == EP_METHOD_PHARR) {
        ep_pharr ph;
        size_t words = ep_pharr_work_words(im->w, im->h);
        uint32_t *work = malloc(words * 4);
        e = ep_pharr_build(&ph, im, work, words);
        if (e == EP_OK) e = ep_pharr_sample(&ph, n, &ls);
        free(work);
    } else {
        ep_hpx_map m;
        ep_q2tree t = {0};
        size_t words = ep_hpx_map_words(6, im->w);
        uint64_t *work = malloc(words * 8);
        uint32_t cap = ep_q2_nodes(n);
        ep_q2node *nodes = malloc(sizeof *nodes * cap);
        e = ep_hpx_map_build(&m, im, 6, work, words);
        if (e == EP_OK) e = ep_q2_build(&t, &m, n, nodes, cap);
        if (e == EP_OK) e = ep_q2_lights(&t, EP_PLACE_CENTROID, &ls);
        free(work); free(nodes);
    }
    if (e != EP_OK) { free(ls.light); return -1; }
    el = malloc(sizeof *el * ls.count);
    ev_evaluate(truth, el, ev_from_lightset(&ls, el), &res);
    free(el); free(ls.light);
    return res.diffuse;
}

/* ---- float twins */

/* ρ(θ) of the lens in floating point (the sim's inverse, inverted by bisection, is a third
 * opinion; here the closed forms). */
static double twin_rho(const sim_camera *c, double th)
{
    switch (c->model) {
    case EP_LENS_EQUIDISTANT: return c->f * th;
    case EP_LENS_EQUISOLID: return 2 * c->f * sin(th / 2);
    case EP_LENS_KB: { double t2 = th * th; return c->f * th * (1 + t2 * (c->k[0] + t2 * (c->k[1] + t2 * (c->k[2] + t2 * c->k[3])))); }
    default: { /* ocam: bisect atan2(ρ, −F(ρ)) = θ */
        double lo = 0, hi = 2.0 * (c->w > c->h ? c->w : c->h);
        int i;
        for (i = 0; i < 80; i++) {
            double mid = 0.5 * (lo + hi), F = c->ocam[0] + mid * (c->ocam[1] + mid * (c->ocam[2] + mid * (c->ocam[3] + mid * c->ocam[4])));
            if (atan2(mid, -F) < th) lo = mid; else hi = mid;
        }
        return 0.5 * (lo + hi);
    }
    }
}

/* The fused probe in floating point: the same formula with exact bilinear fractions. */
static void twin_fuse(const capture *c, double *out)
{
    int u, v, zmax = (1 << c->cam.bits) - 1, lo = 0, hi = zmax - zmax / 32;
    unsigned k;
    while (c->cal.response[lo] < 256) lo++; /* below 1/256 of full scale: noise */
    for (v = 0; v < PH; v++)
        for (u = 0; u < PW; u++) {
            double th = (M_PI / 2) * (v + 0.5) / PH, ph = 2 * M_PI * (u + 0.5) / PW - c->cam.rot_deg * M_PI / 180;
            double rho = twin_rho(&c->cam, th), x = c->cam.cx + rho * cos(ph), y = c->cam.cy + rho * sin(ph);
            int x0 = (int)floor(x), y0 = (int)floor(y), ch;
            double fx = x - x0, fy = y - y0;
            for (ch = 0; ch < 3; ch++) {
                double num = 0, den = 0;
                for (k = 0; k < c->cam.nexp; k++) {
                    const uint8_t *f = c->frames[k];
                    int zz[4], i, zm = 0;
                    double g;
                    zz[0] = f[((size_t)y0 * c->cam.w + x0) * 3 + ch]; zz[1] = f[((size_t)y0 * c->cam.w + x0 + 1) * 3 + ch];
                    zz[2] = f[((size_t)(y0 + 1) * c->cam.w + x0) * 3 + ch]; zz[3] = f[((size_t)(y0 + 1) * c->cam.w + x0 + 1) * 3 + ch];
                    for (i = 0; i < 4; i++) if (zz[i] > zm) zm = zz[i];
                    g = (1 - fx) * (1 - fy) * c->cal.response[zz[0]] + fx * (1 - fy) * c->cal.response[zz[1]] +
                        (1 - fx) * fy * c->cal.response[zz[2]] + fx * fy * c->cal.response[zz[3]];
                    g /= 65536.0;
                    if (zm >= lo && zm <= hi) {
                        double w = 1 + (30 * (zm - lo < hi - zm ? zm - lo : hi - zm)) / ((hi - lo + 1) / 2); /* the core's integer hat */
                        num += w * g / c->cam.times[k];
                        den += w;
                    }
                }
                out[((size_t)v * PW + u) * 3 + ch] = den > 0 ? num / den / c->cam.gain : -1;
            }
        }
}

/* One sensor pixel's channel fused on its own codes, in floating point (the burst path's
 * formula); -1 when no frame exposed it well. */
static double twin_pixel(const capture *c, int x, int y, int ch, int lo, int hi)
{
    double num = 0, den = 0;
    unsigned k;
    for (k = 0; k < c->cam.nexp; k++) {
        int z = c->frames[k][((size_t)y * c->cam.w + x) * 3 + ch];
        if (z >= lo && z <= hi) {
            double w = 1 + (30 * (z - lo < hi - z ? z - lo : hi - z)) / ((hi - lo + 1) / 2);
            num += w * c->cal.response[z] / 65536.0 / c->cam.times[k];
            den += w;
        }
    }
    return den > 0 ? num / den : -1;
}

/* The burst path in floating point: each tap pixel fused, then bilinear at exact fractions,
 * averaged over the taps (1, or the centres of the 2 x 2 or 4 x 4 parts); taps 0: the nearest
 * sensor pixel of the centre. */
static void twin_burst(const capture *c, int taps, double *out)
{
    int u, v, zmax = (1 << c->cam.bits) - 1, lo = 0, hi = zmax - zmax / 32, side = taps == 16 ? 4 : taps == 4 ? 2 : 1;
    while (c->cal.response[lo] < 256) lo++;
    for (v = 0; v < PH; v++)
        for (u = 0; u < PW; u++) {
            int ch, s, q;
            for (ch = 0; ch < 3; ch++) {
                double acc = 0;
                int n = 0, bad = 0;
                for (s = 0; s < side; s++)
                    for (q = 0; q < side; q++) {
                        double th = (M_PI / 2) * (v + (2.0 * s + 1) / (2 * side)) / PH, ph = 2 * M_PI * (u + (2.0 * q + 1) / (2 * side)) / PW - c->cam.rot_deg * M_PI / 180;
                        double rho = twin_rho(&c->cam, th), x = c->cam.cx + rho * cos(ph), y = c->cam.cy + rho * sin(ph);
                        int x0 = (int)floor(x), y0 = (int)floor(y);
                        double fx = x - x0, fy = y - y0, p00, p01, p10, p11;
                        if (!taps) {
                            acc = twin_pixel(c, (int)floor(x + 0.5), (int)floor(y + 0.5), ch, lo, hi);
                            if (acc < 0) bad = 1;
                            n = 1;
                            continue;
                        }
                        p00 = twin_pixel(c, x0, y0, ch, lo, hi); p01 = twin_pixel(c, x0 + 1, y0, ch, lo, hi);
                        p10 = twin_pixel(c, x0, y0 + 1, ch, lo, hi); p11 = twin_pixel(c, x0 + 1, y0 + 1, ch, lo, hi);
                        if (p00 < 0 || p01 < 0 || p10 < 0 || p11 < 0) bad = 1;
                        acc += (1 - fy) * ((1 - fx) * p00 + fx * p01) + fy * ((1 - fx) * p10 + fx * p11);
                        n++;
                    }
                out[((size_t)v * PW + u) * 3 + ch] = bad ? -1 : acc / n / c->cam.gain;
            }
        }
}

/* The area path in floating point: each sensor pixel's footprint, a pixel wide radially and around
 * the centre (θ by bisection, dρ/dθ by difference), shares each probe pixel's solid angle by
 * overlap; the shares are balanced (12 rounds, then 60 over the first tenth of the rows, over-relaxed, as the core) so every sensor
 * pixel's add up to its solid angle sinθ / (ρ dρ/dθ) and every probe pixel's to its own; a
 * probe pixel is then its sensor pixels' mean by share (the nearest pixel where none fell). */
typedef struct { int s, p; double w; } twin_share;

static double twin_theta(const sim_camera *cam, double rho)
{
    double a = 0, b = M_PI / 2 + 0.2;
    int i;
    for (i = 0; i < 60; i++) { double m = 0.5 * (a + b); if (twin_rho(cam, m) <= rho) a = m; else b = m; }
    return a;
}

/* The core's over-relaxed balancing factor: f^1.5 to first order, within [1/4, 4). */
static double twin_relax(double f) { double g = f + 0.5 * (f - 1); return g < 0.25 ? 0.25 : g > 4 ? 4 : g; }

static void twin_area(const capture *c, double *out)
{
    static double sum[NPX * 3], col[NPX], tot[NPX], sr[NPX];
    static int bad[NPX];
    size_t npix = (size_t)c->cam.w * c->cam.h;
    double *t = malloc(sizeof *t * npix), tt = 0, tc = 0;
    int *sx = malloc(sizeof *sx * npix), *sy = malloc(sizeof *sy * npix);
    twin_share *e = malloc(sizeof *e * 8 * npix);
    int x, y, p, ch, zmax = (1 << c->cam.bits) - 1, lo = 0, hi = zmax - zmax / 32, ns = 0, ne = 0, i, j, k, r;
    double rho90 = twin_rho(&c->cam, M_PI / 2);
    while (c->cal.response[lo] < 256) lo++;
    for (p = 0; p < NPX; p++) { int v = p / PW; sr[p] = (cos(v * M_PI / 2 / PH) - cos((v + 1) * M_PI / 2 / PH)) * 2 * M_PI / PW; }
    for (y = 0; y < c->cam.h; y++)
        for (x = 0; x < c->cam.w; x++) { /* the shares, each a probe pixel's overlap times its solid angle */
            double dx = x - c->cam.cx, dy = y - c->cam.cy, rho = hypot(dx, dy), th, dr, ph, hu, hv, uc, vc, u0, u1, v0, v1, re;
            int v, u;
            if (rho >= rho90 + 0.5) continue;
            th = twin_theta(&c->cam, rho);
            dr = (twin_rho(&c->cam, th + 1e-6) - twin_rho(&c->cam, fmax(th - 1e-6, 0))) / (th + 1e-6 - fmax(th - 1e-6, 0));
            ph = atan2(dy, dx) + c->cam.rot_deg * M_PI / 180;
            ph -= 2 * M_PI * floor(ph / (2 * M_PI));
            re = rho < 0.5 ? 0.5 : rho;
            hu = fmin(PW / (4 * M_PI * re), PW / 2.0); hv = PH / (M_PI * dr);
            uc = ph / (2 * M_PI) * PW; vc = th / (M_PI / 2) * PH;
            u0 = uc - hu; u1 = uc + hu; v0 = fmax(vc - hv, 0); v1 = vc + hv;
            if (fmin(v1, PH) - v0 <= 0) continue;
            t[ns] = sin(twin_theta(&c->cam, re)) / (re * dr) * (fmin(v1, PH) - v0) / (v1 - v0); /* its solid angle above the horizon */
            tt += t[ns];
            sx[ns] = x; sy[ns] = y;
            for (v = (int)floor(v0); v < v1 && v < PH; v++) {
                double ov = fmin(v1, v + 1) - fmax(v0, v);
                if (ov <= 0) continue;
                for (u = (int)floor(u0); u < u1; u++) {
                    double ou = fmin(u1, u + 1) - fmax(u0, u);
                    if (ou <= 0) continue;
                    e[ne].s = ns; e[ne].p = v * PW + ((u % PW) + PW) % PW; e[ne].w = ou * ov * sr[e[ne].p]; ne++;
                }
            }
            ns++;
        }
    memset(col, 0, sizeof col); /* the probe pixels' targets: those covered half or more, in the sensor's total */
    for (i = 0; i < ne; i++) col[e[i].p] += e[i].w;
    for (p = 0; p < NPX; p++) { col[p] = 2 * col[p] >= sr[p] ? sr[p] : col[p]; tc += col[p]; }
    for (p = 0; p < NPX; p++) col[p] *= tt / tc;
    for (r = 0; r < 12 + 60; r++) { /* the balancing: rows to their solid angle, then columns to theirs; then 60 more over the cap */
        int cap = r >= 12, plim = cap ? PH / 9 * PW : NPX;
        double rc = twin_rho(&c->cam, (PH / 9) * (M_PI / 2) / PH) + 2;
        for (i = 0; i < ne; i = j) {
            double a = 0;
            for (j = i; j < ne && e[j].s == e[i].s; j++) a += e[j].w;
            if (cap && hypot(sx[e[i].s] - c->cam.cx, sy[e[i].s] - c->cam.cy) >= rc) continue;
            if (a > 0) for (k = i; k < j; k++) e[k].w *= twin_relax(t[e[i].s] / a);
        }
        memset(tot, 0, sizeof tot);
        for (i = 0; i < ne; i++) tot[e[i].p] += e[i].w;
        for (i = 0; i < ne; i++) if (e[i].p < plim && tot[e[i].p] > 0 && col[e[i].p] > 0) e[i].w *= twin_relax(col[e[i].p] / tot[e[i].p]);
    }
    memset(tot, 0, sizeof tot); memset(sum, 0, sizeof sum); memset(bad, 0, sizeof bad);
    for (i = 0; i < ne; i++) tot[e[i].p] += e[i].w;
    for (i = 0; i < ne; i++) {
        double val[3];
        int isbad = 0;
        if (e[i].w <= 0) continue;
        for (ch = 0; ch < 3; ch++) { val[ch] = twin_pixel(c, sx[e[i].s], sy[e[i].s], ch, lo, hi); if (val[ch] < 0) isbad = 1; }
        if (isbad) bad[e[i].p] = 1;
        else for (ch = 0; ch < 3; ch++) sum[3 * e[i].p + ch] += e[i].w / tot[e[i].p] * val[ch];
    }
    twin_burst(c, 0, out); /* where no sensor pixel fell */
    for (p = 0; p < NPX; p++)
        if (tot[p] > 0) for (ch = 0; ch < 3; ch++) out[3 * p + ch] = bad[p] ? -1 : sum[3 * p + ch] / c->cam.gain;
    free(t); free(e); free(sx); free(sy);
}

/* ---- the tests */

/* The maps whose value v[i] is past bound, named (scale 100: shown as a percentage). */
static void print_misses(const double *v, const char (*labels)[32], int n, double bound, double scale)
{
    int i, any = 0;
    for (i = 0; i < n; i++)
        if (v[i] > bound) printf("%s%s %.3f%s", any++ ? ", " : "  missed by: ", labels[i], scale * v[i], scale == 100 ? "%" : "");
    if (any) printf("\n");
}

static const char *const lens_names[4] = {"equidistant", "equisolid", "kannala-brandt", "ocam"};

/* The default camera with lens model `model`, turned and off-centre, each model's parameters
 * putting the horizon inside the 480-pixel height. */
static void test_lens(sim_camera *cam, int model, double rot_deg, double cx, double cy)
{
    sim_default(cam);
    cam->model = model;
    cam->rot_deg = rot_deg; cam->cx = cx; cam->cy = cy;
    if (model == EP_LENS_EQUISOLID) cam->f = 232 / (2 * sin(92.5 * M_PI / 360));
    if (model == EP_LENS_KB) { cam->k[0] = -0.02; cam->k[1] = 0.003; cam->k[2] = -0.0004; cam->k[3] = 0.00002; cam->f = 150; }
    if (model == EP_LENS_OCAM) { cam->ocam[0] = -150; cam->ocam[2] = 2.75e-3; cam->ocam[3] = -1e-7; cam->ocam[4] = 2e-10; } /* 90° near 236 px */
}

static void test_lens_twin(void)
{
    const char *const *names = lens_names;
    int model;
    for (model = 0; model < 4; model++) {
        char name[64];
        snprintf(name, sizeof name, "lens %s: projection within 0.02 px of the float twin", names[model]);
        TEST(name) {
            capture *c = calloc(1, sizeof *c);
            double worst = 0;
            int i;
            test_lens(&c->cam, model, 17.5, 322.25, 236.75);
            c->cam.gain = 1;
            CHECK(cap_calib(c, 0));
            for (i = 0; i < 20000; i++) {
                double th = (i % 200 + 0.5) / 200 * (92 * M_PI / 180), ph = (i / 200 + 0.37) / 100 * 2 * M_PI;
                uint32_t ta = (uint32_t)(th / (2 * M_PI) * 4294967296.0), pa = (uint32_t)(ph / (2 * M_PI) * 4294967296.0);
                double rho = twin_rho(&c->cam, ta * (2 * M_PI / 4294967296.0)), a = pa * (2 * M_PI / 4294967296.0) - c->cam.rot_deg * M_PI / 180;
                double x = c->cam.cx + rho * cos(a), y = c->cam.cy + rho * sin(a), d;
                int32_t xq, yq;
                if (!ep_lens_project(&c->cal.lens, ta, pa, &xq, &yq)) { CHECK(0); continue; }
                d = hypot(xq / 65536.0 - x, yq / 65536.0 - y);
                if (d > worst) worst = d;
            }
            printf("  %-15s worst %.5f px over 20000 directions\n", names[model], worst);
            CHECK(worst <= 0.02);
            free(c);
        }
    }
}

static void test_fuse_twin(const float *map, int mw, int mh)
{
    static const char *const names[6] = {
        "fusion frame by frame: the integer probe within 0.3% (median) and 2% (99th percentile) of the float twin",
        "fusion of the whole burst, 1 tap: within 0.3% (median) and 2% (99th percentile) of the float twin",
        "fusion of the whole burst, 4 taps: within 0.3% (median) and 2% (99th percentile) of the float twin",
        "fusion of the whole burst, 16 taps: within 0.3% (median) and 2% (99th percentile) of the float twin",
        "fusion of the whole burst, nearest pixel (the fast path): within 0.3% (median) and 2% (99th percentile) of the float twin",
        "fusion of the whole burst, area (each sensor pixel shared by its solid angle): within 0.3% (median) and 2% (99th percentile) of the float twin"};
    int mode;
    for (mode = 0; mode < 6; mode++)
        TEST(names[mode]) {
            capture *c = calloc(1, sizeof *c);
            double *tw = malloc(sizeof *tw * NPX * 3), *r = malloc(sizeof *r * NPX * 3), med, p99;
            int n = 0, i;
            sim_default(&c->cam);
            c->cam.rot_deg = 33;
            CHECK(cap_run(c, map, mw, mh, 0) == 0);
            static const uint8_t taps[6] = {1, 1, 4, 16, EP_TAPS_NEAREST, EP_TAPS_AREA};
            c->burst = mode > 0; c->taps = taps[mode];
            CHECK(cap_fuse(c, 0) == EP_OK);
            if (mode == 0) twin_fuse(c, tw); else if (c->taps == EP_TAPS_AREA) twin_area(c, tw); else twin_burst(c, c->taps, tw);
            for (i = 0; i < NPX * 3; i++) {
                double f = ldexp(c->px[i], c->probe.scale_log2);
                if (tw[i] <= 0 || c->flags[i / 3]) continue;
                r[n++] = fabs(f - tw[i]) / tw[i];
            }
            med = median(r, n);
            p99 = r[(int)(0.99 * (n - 1))];
            printf("  %d channels: median %.4f%%, 99th percentile %.4f%%, worst %.4f%%\n", n, 100 * med, 100 * p99, 100 * r[n - 1]);
            CHECK(n > NPX * 3 / 2);
            CHECK(med <= 0.003);
            CHECK(p99 <= 0.02);
            cap_free(c);
            free(tw); free(r); free(c);
        }
    /* a long burst puts its darkest well-exposed values some tens of steps above zero, where
     * truncating each shift would pull them all down (studio lost 1.8% so); the fast path still
     * truncates its one product at the output's scale, up to half a step low, since rounding
     * there would cost three adds a pixel, 3% of its budget: its bound is 0.25% */
    for (mode = 0; mode < 3; mode++)
        TEST(mode == 0 ? "fusion frame by frame, six-frame burst: unbiased against the float twin (signed median within 0.1%)"
             : mode == 1 ? "fusion by area, six-frame burst: unbiased against the float twin (signed median within 0.1%)"
                         : "fusion, nearest pixel, six-frame burst: unbiased against the float twin (signed median within 0.25%)") {
            capture *c = calloc(1, sizeof *c);
            double *tw = malloc(sizeof *tw * NPX * 3), *r = malloc(sizeof *r * NPX * 3), med;
            int n = 0, i;
            sim_default(&c->cam);
            c->cam.nexp = 6;
            for (i = 0; i < 6; i++) c->cam.times[i] = ldexp(1, 9 - 3 * i) / 64; /* 8 s to 1/64 s */
            c->cam.gain = 0.005; /* the sky and ground at codes 40 to 90 in the longest frame only */
            CHECK(cap_run(c, map, mw, mh, 0) == 0);
            c->burst = mode > 0; c->taps = mode == 1 ? EP_TAPS_AREA : mode == 2 ? EP_TAPS_NEAREST : 1;
            CHECK(cap_fuse(c, 0) == EP_OK);
            if (mode == 0) twin_fuse(c, tw); else if (mode == 1) twin_area(c, tw); else twin_burst(c, 0, tw);
            for (i = 0; i < NPX * 3; i++) {
                if (tw[i] <= 0 || c->flags[i / 3]) continue;
                r[n++] = (ldexp(c->px[i], c->probe.scale_log2) - tw[i]) / tw[i];
            }
            med = median(r, n);
            printf("  %d channels: signed median %+.4f%%\n", n, 100 * med);
            CHECK(n > NPX * 3 / 2);
            CHECK(fabs(med) <= (mode == 2 ? 0.0025 : 0.001));
            cap_free(c);
            free(tw); free(r); free(c);
        }
}

/* A lens of less than 180°: the area table ends at the last row it sees whole. The same frames
 * read as 170° must give the 185° probe on those rows, leave the rows past them unseen, and fuse
 * no sensor pixel past the fov (they are the dark corners of the frame). */
static void test_narrow_fov(const float *map, int mw, int mh)
{
    TEST("area fusion of a 170° lens: the rows it sees within 0.1% (median) of the 185° probe, the rest unseen, nothing past the fov fused") {
        capture *c = calloc(1, sizeof *c);
        double *wide = malloc(sizeof *wide * NPX * 3), *r = malloc(sizeof *r * NPX * 3), med, worst;
        uint32_t dark_wide, seen = 0, rows = 85; /* row v spans v° to v + 1° from the zenith */
        int n = 0, i, unseen_zero = 1;
        sim_default(&c->cam);
        CHECK(cap_run(c, map, mw, mh, 0) == 0);
        c->burst = 1; c->taps = EP_TAPS_AREA;
        CHECK(cap_fuse(c, 0) == EP_OK);
        for (i = 0; i < NPX * 3; i++) wide[i] = ldexp(c->px[i], c->probe.scale_log2);
        dark_wide = c->fu.dark;
        c->cal.lens.fov = (uint32_t)(170.0 / 360 * 4294967296.0);
        CHECK(cap_fuse(c, 0) == EP_OK);
        for (i = 0; i < NPX * 3; i++) {
            double f = ldexp(c->px[i], c->probe.scale_log2);
            if ((uint32_t)(i / 3 / PW) >= rows) { if (c->px[i]) unseen_zero = 0; continue; }
            if (c->px[i]) seen++;
            if (wide[i] > 0) r[n++] = fabs(f - wide[i]) / wide[i];
        }
        med = median(r, n);
        worst = r[n - 1];
        printf("  %d channels on the %u rows seen: median %.4f%%, worst %.4f%%; dark samples %u (185°: %u)\n", n, rows, 100 * med, 100 * worst, c->fu.dark, dark_wide);
        CHECK_EQ(seen, rows * PW * 3);
        CHECK(unseen_zero);
        CHECK(med <= 0.001);
        CHECK(worst <= 0.05);
        CHECK(c->fu.dark <= dark_wide);
        cap_free(c);
        free(wide); free(r); free(c);
    }
}

static void test_streaming(const float *map, int mw, int mh)
{
    TEST("fusion: line by line, frames in reverse order, equals whole frames bit for bit") {
        capture *c = calloc(1, sizeof *c);
        uint32_t *px0 = malloc(sizeof c->px), t_us[EP_MAX_FRAMES];
        int k;
        uint16_t y;
        sim_default(&c->cam);
        CHECK(cap_run(c, map, mw, mh, 0) == 0);
        memcpy(px0, c->px, sizeof c->px);
        for (k = 0; k < (int)c->cam.nexp; k++) t_us[k] = (uint32_t)(c->cam.times[k] * 1e6 + 0.5);
        CHECK(ep_fuse_begin(&c->fu, &c->map, &c->cal, EP_PIX_RGB888, t_us, c->cam.nexp, &c->probe, c->wsum, c->flags, c->best) == EP_OK);
        for (k = (int)c->cam.nexp - 1; k >= 0; k--) {
            uint8_t prev[640 * 3], cur[640 * 3]; /* only two lines held, as a DMA port would */
            memcpy(prev, c->frames[k], 640 * 3);
            for (y = 1; y < c->cam.h; y++) {
                memcpy(cur, c->frames[k] + (size_t)y * 640 * 3, 640 * 3);
                CHECK(ep_fuse_rows(&c->fu, (unsigned)k, (uint16_t)(y - 1), prev, cur) == EP_OK);
                memcpy(prev, cur, sizeof cur);
            }
        }
        CHECK(ep_fuse_end(&c->fu, NULL) == EP_OK);
        CHECK(memcmp(px0, c->px, sizeof c->px) == 0);
        cap_free(c);
        free(px0); free(c);
    }
}

/* Frames of one flat code each, so the fallbacks can be checked exactly. */
static void test_fallbacks(void)
{
    TEST("fusion: all saturated takes the shortest, all dark the longest, both flagged; no division by zero") {
        capture *c = calloc(1, sizeof *c);
        uint32_t t_us[3] = {1000000, 125000, 15625};
        unsigned k, z, p;
        uint8_t codes[2] = {255, 4};
        sim_default(&c->cam);
        c->cam.gain = 1;
        CHECK(cap_calib(c, 1));
        for (z = 0; z < 2; z++) {
            for (k = 0; k < 3; k++) { c->frames[k] = malloc(640 * 480 * 3); memset(c->frames[k], codes[z], 640 * 480 * 3); }
            CHECK(ep_image_init(&c->probe, c->px, NPX, PW, PH, EP_HEMISPHERE) == EP_OK);
            CHECK(cap_table(c, 1) && ep_remap_build(&c->map, &c->cal.lens, PW, PH, 1, c->work, c->words) == EP_OK);
            CHECK(ep_fuse_begin(&c->fu, &c->map, &c->cal, EP_PIX_RGB888, t_us, 3, &c->probe, c->wsum, c->flags, NULL) == EP_OK);
            for (k = 0; k < 3; k++) CHECK(ep_fuse_frame(&c->fu, k, c->frames[k], 640 * 3) == EP_OK);
            CHECK(ep_fuse_end(&c->fu, NULL) == EP_OK);
            {
                /* expected: g(z) / t of the shortest (saturated) or the longest (dark) frame, in radiance */
                double t = z == 0 ? 0.015625 : 1.0, want = c->cal.response[codes[z]] / 65536.0 / t * ldexp(c->cal.lens.scale_q16, c->cal.lens.scale_log2 - 16);
                double worst = 0;
                for (p = 0; p < NPX; p++) {
                    double got = ldexp(c->px[3 * p + 1], c->probe.scale_log2), d = fabs(got - want) / want;
                    if (d > worst) worst = d;
                    if (c->flags[p] != (z == 0 ? EP_FUSE_SATURATED : EP_FUSE_DARK)) { CHECK(0); break; }
                }
                printf("  code %u in every frame: %u channels flagged, worst error %.5f%% against %g\n", codes[z], z == 0 ? c->fu.saturated : c->fu.dark, 100 * worst, want);
                CHECK(worst < 1e-3);
                CHECK_EQ(z == 0 ? c->fu.saturated : c->fu.dark, NPX * 3);
            }
            for (k = 0; k < 3; k++) free(c->frames[k]);
        }
        free(c->work);
        free(c);
    }
}

/* Median relative error against the sensor-resolved truth over probe rows [v0, v1). */
static double rows_error(const capture *c, int v0, int v1)
{
    static double r[NPX];
    int n = 0, p;
    for (p = v0 * PW; p < v1 * PW; p++) {
        double f[3], t[3];
        int ch;
        for (ch = 0; ch < 3; ch++) { f[ch] = ldexp(c->px[3 * p + ch], c->probe.scale_log2); t[ch] = c->truth_s[3 * p + ch]; }
        if (lum(t) > 0) r[n++] = fabs(lum(f) - lum(t)) / lum(t);
    }
    return median(r, n);
}

static void test_motion(const float *map, int mw, int mh)
{
    static const char *const names[2] = {
        "fusion frame by frame: motion rejection halves the error where one exposure saw something else, under 1% false alarms",
        "fusion of the whole burst: motion rejection halves the error where one exposure saw something else, under 1% false alarms"};
    int mode;
    for (mode = 0; mode < 2; mode++)
        TEST(names[mode]) {
            capture *c = calloc(1, sizeof *c);
            int x, y, moved_out = 0;
            unsigned k;
            double before, after;
            sim_default(&c->cam);
            CHECK(cap_run(c, map, mw, mh, 0) == 0);
            /* something bright passes through the middle exposure only, over the zenith: there it
             * reads half as bright again */
            for (y = 200; y < 280; y++)
                for (x = 280 * 3; x < 360 * 3; x++) { uint8_t *z = c->frames[1] + (size_t)y * 640 * 3 + x; if (*z < 160) *z = (uint8_t)(*z * 3 / 2); }
            c->burst = mode; c->taps = 4;
            CHECK(cap_fuse(c, 0) == EP_OK);
            before = rows_error(c, 0, 10);
            CHECK(cap_fuse(c, 1) == EP_OK);
            after = rows_error(c, 0, 10);
            for (k = 20 * PW; k < NPX; k++) if (c->flags[k] & EP_FUSE_MOTION) moved_out++; /* the patch reaches row 16 */
            printf("  near the zenith: median error %.2f%% without rejection, %.2f%% with; %d of %d pixels elsewhere flagged\n",
                   100 * before, 100 * after, moved_out, NPX - 20 * PW);
            CHECK(after <= before / 2);
            CHECK(moved_out <= (NPX - 20 * PW) / 100);
            cap_free(c);
            free(c);
        }
}

static void test_formats(const float *map, int mw, int mh)
{
    static const char *const names[] = {"RGB888", "YUYV", "UYVY", "RGB565", "RGB16 10-bit"};
    static const double bound[] = {0.02, 0.03, 0.03, 0.06, 0.02};
    int f;
    for (f = 0; f < 5; f++) {
        char name[96];
        snprintf(name, sizeof name, "format %s: the fused probe within %.0f%% median of the truth", names[f], 100 * bound[f]);
        TEST(name) {
            capture *c = calloc(1, sizeof *c);
            double share, err;
            sim_default(&c->cam);
            c->cam.format = f;
            if (f == EP_PIX_RGB16) c->cam.bits = 10;
            CHECK(cap_run(c, map, mw, mh, 0) == 0);
            err = probe_error(c, &share);
            printf("  %-12s median relative error %.3f%% over %.1f%% of the pixels\n", names[f], 100 * err, 100 * share);
            CHECK(err <= bound[f]);
            CHECK(share >= 0.9);
            cap_free(c);
            free(c);
        }
    }
}

/* floor(a / 256), as the core's arithmetic shifts round */
static int floor256(int a) { return (int)floor(a / 256.0); }
static uint8_t clamp8(int v) { return (uint8_t)(v < 0 ? 0 : v > 255 ? 255 : v); }

/* The RGB888 frame of a 4:2:2 one, by BT.601 full range as envprobe.h states it, written anew. */
static void yuv_to_rgb(const uint8_t *src, int w, int h, int yuyv, uint8_t *dst)
{
    int x, y;
    for (y = 0; y < h; y++)
        for (x = 0; x < w; x++) {
            const uint8_t *q = src + (size_t)y * 2 * w + 4 * (x / 2);
            int yy = yuyv ? q[2 * (x & 1)] : q[1 + 2 * (x & 1)], u = (yuyv ? q[1] : q[0]) - 128, v = (yuyv ? q[3] : q[2]) - 128;
            uint8_t *o = dst + ((size_t)y * w + x) * 3;
            o[0] = clamp8(yy + floor256(359 * v + 128));
            o[1] = clamp8(yy - floor256(88 * u + 183 * v + 128));
            o[2] = clamp8(yy + floor256(454 * u + 128));
        }
}

/* The area path fuses a 4:2:2 row by pairs, its chroma looked up once a frame, into wide tables,
 * and the nearest path pixel by pixel: each must give, bit for bit, what the same burst gives as
 * RGB888. The fisheye's rows start and end at odd and even pixels alike. */
static void test_yuv_exact(const float *map, int mw, int mh)
{
    static const uint8_t taps[] = {EP_TAPS_AREA, EP_TAPS_NEAREST};
    int f, t;
    for (f = EP_PIX_YUYV; f <= EP_PIX_UYVY; f++)
        for (t = 0; t < 2; t++) {
            char name[128];
            snprintf(name, sizeof name, "format %s, %s path: the burst fuses bit for bit as its RGB888 conversion", f == EP_PIX_YUYV ? "YUYV" : "UYVY",
                     taps[t] == EP_TAPS_AREA ? "area" : "nearest");
            TEST(name) {
                capture *c = calloc(1, sizeof *c);
                static uint32_t px[NPX * 3];
                static uint8_t fl[NPX];
                unsigned k, diff = 0, fdiff = 0, lit = 0, i;
                sim_default(&c->cam);
                c->cam.format = f;
                c->burst = 1; c->taps = taps[t];
                CHECK(cap_run(c, map, mw, mh, 0) == 0);
                memcpy(px, c->px, sizeof px); memcpy(fl, c->flags, sizeof fl);
                for (k = 0; k < c->cam.nexp; k++) {
                    uint8_t *rgb = malloc((size_t)c->cam.w * c->cam.h * 3);
                    yuv_to_rgb(c->frames[k], c->cam.w, c->cam.h, f == EP_PIX_YUYV, rgb);
                    free(c->frames[k]);
                    c->frames[k] = rgb;
                }
                c->cam.format = EP_PIX_RGB888;
                CHECK(cap_fuse(c, 1) == EP_OK);
                for (i = 0; i < NPX * 3; i++) { diff += px[i] != c->px[i]; lit += px[i] != 0; }
                for (i = 0; i < NPX; i++) fdiff += fl[i] != c->flags[i];
                printf("  %u of %u channels lit; %u differ from RGB888's, %u flags differ\n", lit, NPX * 3, diff, fdiff);
                CHECK(lit > NPX * 3 / 2);
                CHECK_EQ(diff, 0);
                CHECK_EQ(fdiff, 0);
                cap_free(c);
                free(c);
            }
        }
}

static void test_lens_chain(const float *map, int mw, int mh)
{
    const char *const *names = lens_names;
    int model;
    for (model = 0; model < 4; model++) {
        char name[128];
        snprintf(name, sizeof name, "chain, %s lens turned 40° and off-centre, with vignetting: the fused probe within 2%% of the truth", names[model]);
        TEST(name) {
            capture *c = calloc(1, sizeof *c);
            double share, err;
            test_lens(&c->cam, model, 40, 326.5, 233.25);
            c->cam.vig[0] = -0.35; c->cam.vig[1] = 0.05; /* the rim sees 70% */
            c->burst = 1; c->taps = 4;
            CHECK(cap_run(c, map, mw, mh, 0) == 0);
            err = probe_error_vs(c, &share, 1);
            printf("  %-15s median relative error %.3f%% over %.1f%% of the pixels, %u unseen\n", names[model], 100 * err, 100 * share, c->map.unseen);
            CHECK(err <= 0.02);
            CHECK(share >= 0.9);
            CHECK_EQ(c->map.unseen, 0);
            cap_free(c);
            free(c);
        }
    }
}

/* The luminance-weighted centroid azimuth (degrees) and power of the probe within 8° of a direction. */
static void disc_stats(const float *rgb, double scale, double th0, double ph0, double *az, double *power)
{
    double sx = 0, sy = 0, p = 0, d0[3] = {sin(th0) * cos(ph0), sin(th0) * sin(ph0), cos(th0)};
    int u, v;
    for (v = 0; v < PH; v++)
        for (u = 0; u < PW; u++) {
            double th = (M_PI / 2) * (v + 0.5) / PH, ph = 2 * M_PI * (u + 0.5) / PW, d[3] = {sin(th) * cos(ph), sin(th) * sin(ph), cos(th)};
            const float *q = rgb + ((size_t)v * PW + u) * 3;
            double y = (0.2126 * q[0] + 0.7152 * q[1] + 0.0722 * q[2]) * scale * sin(th);
            if (d[0] * d0[0] + d[1] * d0[1] + d[2] * d0[2] < cos(8 * M_PI / 180)) continue;
            sx += y * cos(ph); sy += y * sin(ph); p += y;
        }
    *az = atan2(sy, sx) * 180 / M_PI;
    *power = p;
}

/* A small sun's energy from the area path, swept from the zenith to the horizon: Σ (L − L_bg) Ω over
 * the probe against the disc's L·Ω, on a uniform sky, noise off; the table built once. */
/* The grid the device's fast path fuses onto, against the geometry it stands for: each cell's
 * direction against HEALPix's own centre, and a uniform sky fused onto it against its radiance
 * (the weights, the row gains and the map's unit together). */
static void test_grid(void)
{
    enum { SW = 64, SH = 32 };
    static float sky[SW * SH * 3];
    capture *c = calloc(1, sizeof *c);
    int q;
    for (q = 0; q < SW * SH * 3; q++) sky[q] = 0.05f;
    sim_default(&c->cam);
    sim_auto_bracket(&c->cam, sky, SW, SH);
    c->burst = 1; c->taps = EP_TAPS_NEAREST; c->grid = 1;
    TEST("grid: each cell's mean direction within 0.25° of its HEALPix centre (0.5° on the equator's ring, half above the horizon)") {
        double worst = 0, worst_eq = 0;
        uint32_t j;
        CHECK(cap_run(c, sky, SW, SH, 0) == 0);
        CHECK(c->g.n == 4 * 4096 + 4 * (4096 - 64) / 2 + 256); /* the polar faces, the equatorial faces' upper halves, the equator's ring */
        for (j = 0; j < c->g.n; j++) {
            int32_t d[3];
            uint32_t th, ph;
            double a[3], b[3], dot = 0, la = 0, lb = 0, ang;
            int k;
            ep_hpx_pix2vec(6, c->g.cell[j].cell, d, &th, &ph);
            for (k = 0; k < 3; k++) { a[k] = ldexp(d[k], -30); b[k] = ldexp(c->g.cell[j].d_q30[k], -30); dot += a[k] * b[k]; la += a[k] * a[k]; lb += b[k] * b[k]; }
            ang = acos(fmin(1, dot / sqrt(la * lb))) * 180 / M_PI;
            if (d[2] == 0) { if (ang > worst_eq) worst_eq = ang; }
            else if (ang > worst) worst = ang;
        }
        printf("  %u cells; worst %.3f° (on the equator's ring %.3f°)\n", c->g.n, worst, worst_eq);
        CHECK(worst <= 0.25);
        CHECK(worst_eq <= 0.5);
    }
    TEST("grid: a uniform sky fused onto it holds its power within 0.5%, its cells' and its probe's radiance within 0.5% (median; cells 5% worst, one sensor pixel's noise)") {
        static double r[NPX > 49152 ? NPX : 49152];
        double want = 0.05, got, med, worst = 0;
        uint32_t j, n = 0;
        got = map_power(&c->gmap) / (2 * M_PI * want);
        for (j = 0; j < c->g.n; j++) {
            uint32_t i = c->g.cell[j].cell;
            int32_t d[3];
            uint32_t th, ph;
            double om = 4 * M_PI / 49152, l;
            ep_hpx_pix2vec(6, i, d, &th, &ph);
            if (d[2] == 0) om /= 2; /* the equator's ring: half above the horizon */
            l = ldexp((double)(c->gmap.sum[3][i + 1] - c->gmap.sum[3][i]) * c->gmap.unit_mant, c->gmap.unit_log2) / om;
            r[n] = fabs(l / want - 1);
            if (r[n] > worst) worst = r[n];
            n++;
        }
        med = median(r, (int)n);
        printf("  power %.4f of the truth's; cells' radiance: median error %.3f%%, worst %.3f%%", got, 100 * med, 100 * worst);
        CHECK(fabs(got - 1) <= 0.005);
        CHECK(med <= 0.005);
        for (j = 0; j < NPX; j++) { /* and the probe drawn from the cells */
            double rgb[3] = {ldexp(c->px[3 * j], c->probe.scale_log2), ldexp(c->px[3 * j + 1], c->probe.scale_log2), ldexp(c->px[3 * j + 2], c->probe.scale_log2)};
            r[j] = fabs(lum(rgb) / want - 1);
        }
        printf("; the probe's pixels: median error %.3f%%\n", 100 * median(r, NPX));
        CHECK(median(r, NPX) <= 0.005);
        CHECK(worst <= 0.05); /* a cell is one sensor pixel: its shot noise, about 0.7% SD, reaches 3-4% somewhere in 24,704 */
    }
    TEST("grid: the Q2-Tree's automatic count runs on its map (under UBSan) as on the probe's: the same 1%, within 12 lights of its count") {
        ep_hpx_map pm;
        ep_q2tree t = {0}, tp = {0};
        uint32_t cap = ep_q2_nodes(255);
        ep_q2node *nodes = malloc(sizeof *nodes * cap), *pnodes = malloc(sizeof *pnodes * cap);
        size_t words = ep_hpx_map_words(6, PW);
        uint64_t *work = malloc(words * 8);
        static ep_q2auto ga, pa;
        uint64_t y;
        CHECK(ep_hpx_map_build(&pm, &c->probe, 6, work, words) == EP_OK); /* the probe the grid drew, point by point */
        y = c->gmap.sum[3][c->gmap.npix];
        CHECK((y >> c->gmap.mom_shift) >> 32 == 0 && (c->gmap.mom_shift == 0 || (y >> (c->gmap.mom_shift - 1)) >> 32)); /* every map's rule: Y >> shift just below 2^32 */
        CHECK(ep_q2_build_auto(&t, &c->gmap, 10000, 255, EP_PLACE_CENTROID, nodes, cap, &ga) == EP_OK);
        CHECK(ep_q2_build_auto(&tp, &pm, 10000, 255, EP_PLACE_CENTROID, pnodes, cap, &pa) == EP_OK);
        printf("  a uniform sky to 1%%: %u lights from the grid's map (estimate %u ppm), %u from its probe's (%u ppm)\n", t.count, ga.error_ppm, tp.count, pa.error_ppm);
        CHECK(ga.met && ga.error_ppm <= 10000 && t.count <= tp.count + 12);
        free(nodes); free(pnodes); free(work);
    }
    TEST("grid: the capture pipeline fuses onto it as the suite does, bit for bit; a table it cannot serve is refused") {
        ep_capture_cfg cfg;
        ep_capture *cp = calloc(1, sizeof *cp);
        uint32_t t_us[EP_MAX_FRAMES], gw[16], k;
        uint64_t sw[16];
        size_t bytes;
        void *mem;
        ep_grid g;
        for (k = 0; k < c->cam.nexp; k++) t_us[k] = (uint32_t)(c->cam.times[k] * 1e6 + 0.5);
        memset(&cfg, 0, sizeof cfg);
        cfg.pw = PW; cfg.ph = PH; cfg.taps = EP_TAPS_NEAREST; cfg.order = 6; cfg.grid = 1;
        bytes = ep_capture_bytes(&cfg, &c->cal);
        mem = malloc(bytes);
        CHECK(bytes > 0 && mem);
        CHECK(ep_capture_init(cp, &cfg, &c->cal, mem, bytes) == EP_OK);
        CHECK(ep_capture_burst(cp, (const uint8_t *const *)c->frames, sim_stride(&c->cam), (uint8_t)c->cam.format, t_us, 0, c->cam.nexp, 1) == EP_OK);
        for (k = 0; k < 4; k++) CHECK(!memcmp(cp->map.sum[k], c->gmap.sum[k], sizeof(uint64_t) * (49152 + 1)));
        for (k = 0; k < 3; k++) CHECK(!memcmp(cp->map.mom[k], c->gmap.mom[k], sizeof(int64_t) * (49152 + 1)));
        CHECK(!memcmp(cp->probe.px, c->px, sizeof c->px) && cp->probe.scale_log2 == c->probe.scale_log2);
        CHECK(cp->map.unit_mant == c->gmap.unit_mant && cp->map.unit_log2 == c->gmap.unit_log2);
        CHECK(cp->map.mom_shift == c->gmap.mom_shift && cp->fuse.grid_mom_shift == cp->map.mom_shift); /* the next burst's guess */
        CHECK(ep_capture_burst(cp, (const uint8_t *const *)c->frames, sim_stride(&c->cam), (uint8_t)c->cam.format, t_us, 0, c->cam.nexp, 1) == EP_OK);
        for (k = 0; k < 3; k++) CHECK(!memcmp(cp->map.mom[k], c->gmap.mom[k], sizeof(int64_t) * (49152 + 1))); /* guessed right: the same moments */
        CHECK(ep_capture_begin(cp, (uint8_t)c->cam.format, t_us, 0, c->cam.nexp, 0) == EP_OK && ep_capture_end(cp) == EP_E_ARG); /* a grid fuses whole bursts */
        CHECK(ep_capture_init(cp, &cfg, &c->cal, mem, bytes - 8) == EP_E_SPACE); /* the grid's own words are counted, not overrun */
        cfg.taps = EP_TAPS_AREA;
        CHECK(ep_capture_init(cp, &cfg, &c->cal, mem, bytes) == EP_E_ARG); /* one sensor pixel a cell: a nearest table only */
        CHECK(ep_grid_build(&g, &c->map, 6, 0, gw, 16, c->gsums, 7 * (49152 + 1)) == EP_E_SPACE);
        CHECK(ep_grid_build(&g, &c->map, 6, 0, c->gmem, ep_grid_words(6, PW, PH), sw, 16) == EP_E_SPACE);
        CHECK(ep_grid_build(&g, &c->map, 6, 9, c->gmem, ep_grid_words(6, PW, PH), c->gsums, 7 * (49152 + 1)) == EP_E_RANGE);
        free(mem);
        free(cp);
    }
    cap_free(c);
    free(c);
}

static void test_energy_sweep(void)
{
    TEST("area fusion keeps a 0.5° sun's energy within 1% of the truth at every angle from the zenith (0° to 89°, four azimuths)") {
        static const double th[] = {0, 0.5, 1, 2, 3, 6, 9, 20, 45, 70, 85, 89}, az[] = {0, 17, 45, 100};
        enum { MW = 64, MH = 32 };
        const double lbg = 0.05, lsun = 2000, rad = 0.25, truth = (lsun - lbg) * 2 * M_PI * (1 - cos(rad * M_PI / 180));
        float *map = malloc(sizeof *map * MW * MH * 3);
        double *bg = malloc(sizeof *bg * NPX), worst = 0, worst_seen = 0, worst_sim = 0, sr[PH];
        capture *c = calloc(1, sizeof *c);
        unsigned i, j, k, pass;
        int v, u;
        for (i = 0; i < MW * MH * 3; i++) map[i] = (float)lbg;
        for (v = 0; v < PH; v++) sr[v] = (cos(v * M_PI / 2 / PH) - cos((v + 1) * M_PI / 2 / PH)) * 2 * M_PI / PW;
        sim_default(&c->cam);
        c->cam.full_well = 0; /* noise off: the energy, not the noise, is measured */
        c->cam.nsrc = 1;
        c->cam.src[0].theta_deg = 45; c->cam.src[0].radius_deg = rad;
        c->cam.src[0].rgb[0] = c->cam.src[0].rgb[1] = c->cam.src[0].rgb[2] = lsun;
        sim_auto_bracket(&c->cam, map, MW, MH); /* one bracket for every position, */
        c->cam.gain /= 4; /* with room for a pixel the disc fills more than at 45° */
        CHECK(cap_calib(c, 1));
        c->burst = 1; c->taps = EP_TAPS_AREA;
        for (k = 0; k < c->cam.nexp; k++) c->frames[k] = malloc(sim_stride(&c->cam) * c->cam.h);
        CHECK(cap_table(c, EP_TAPS_AREA) && ep_remap_build(&c->map, &c->cal.lens, PW, PH, EP_TAPS_AREA, c->work, c->words) == EP_OK);
        { /* an area table fuses whole bursts: lines are refused, and so is the end of a burst never fused */
            uint32_t t1[1] = {1000};
            static const uint8_t line[640 * 3];
            CHECK(ep_image_init(&c->probe, c->px, NPX, PW, PH, EP_HEMISPHERE) == EP_OK);
            CHECK(ep_fuse_begin(&c->fu, &c->map, &c->cal, EP_PIX_RGB888, t1, 1, &c->probe, c->wsum, NULL, NULL) == EP_OK);
            CHECK(ep_fuse_rows(&c->fu, 0, 0, line, line) == EP_E_ARG);
            CHECK(ep_fuse_end(&c->fu, NULL) == EP_E_ARG);
        }
        { /* the table itself: each sensor pixel's shares, Σ w Ω_p, against its solid angle (4 x 4 points of the float lens) */
            double worst_in[4] = {0, 0, 0, 0};
            uint32_t yy, xx, ii;
            for (yy = 0; yy < c->map.sh; yy++)
                for (ii = c->map.row_start[yy], xx = c->map.row_span[yy] & 0xFFFF; ii < c->map.row_start[yy + 1]; xx++) {
                    double got = 0, om = 0, rr = hypot(xx - c->cam.cx, yy - c->cam.cy);
                    int q, band = rr < 26 ? 0 : rr < 60 ? 1 : rr < 220 ? 2 : 3;
                    uint32_t en;
                    do { en = c->map.area_idx[ii++]; got += (en & 0x7FFF) / 32768.0 * sr[(en >> 16) / PW]; } while (!(en & 0x8000));
                    for (q = 0; q < 16; q++) {
                        double px = xx - 0.5 + (q % 4 + 0.5) / 4 - c->cam.cx, py = yy - 0.5 + (q / 4 + 0.5) / 4 - c->cam.cy, r = hypot(px, py), t = twin_theta(&c->cam, r);
                        double dr = (twin_rho(&c->cam, t + 1e-6) - twin_rho(&c->cam, fmax(t - 1e-6, 0))) / (t + 1e-6 - fmax(t - 1e-6, 0));
                        if (t < M_PI / 2) om += sin(t) / (r * dr) / 16;
                    }
                    if (rr < 230 && fabs(got / om - 1) > worst_in[band]) worst_in[band] = fabs(got / om - 1);
                }
            printf("  the table: a sensor pixel's shares against its solid angle, worst within 26 px of the centre %.2f%%, 26-60 px %.2f%%, to 220 px %.2f%%, to the horizon %.2f%%\n",
                   100 * worst_in[0], 100 * worst_in[1], 100 * worst_in[2], 100 * worst_in[3]);
            CHECK(worst_in[0] <= 0.01 && worst_in[1] <= 0.01 && worst_in[2] <= 0.01 && worst_in[3] <= 0.01); /* the pole's points as well as the boxes */
        }
        { /* each probe pixel's shares add up to 2^15 (2^15 - 1 where one share is the whole pixel): a uniform scene fuses uniform */
            static uint32_t sumw[NPX];
            unsigned off = 0, shared = 0;
            uint32_t ii;
            memset(sumw, 0, sizeof sumw);
            for (ii = 0; ii < c->map.count; ii++) sumw[c->map.area_idx[ii] >> 16] += c->map.area_idx[ii] & 0x7FFF;
            for (ii = 0; ii < NPX; ii++) if (sumw[ii]) { shared++; off += sumw[ii] != 32768 && sumw[ii] != 32767; }
            printf("  %u probe pixels shared into, %u of them with shares that do not add up to 2^15\n", shared, off);
            CHECK(shared > NPX / 2);
            CHECK_EQ(off, 0);
        }
        printf("  fused / true energy of the sun [what the sensor saw / true], by its angle from the zenith, at azimuths 0, 17, 45, 100°:\n");
        for (pass = 0; pass < 1 + sizeof th / sizeof th[0]; pass++) {
            uint32_t t_us[EP_MAX_FRAMES];
            size_t words = ep_fuse_burst_words(&c->map, c->cam.nexp, c->cal.bits);
            uint32_t *bw = malloc(words * sizeof *bw);
            for (j = 0; j < (pass ? sizeof az / sizeof az[0] : 1); j++) {
                double e = 0;
                c->cam.nsrc = pass ? 1 : 0; /* pass 0: the sky alone */
                if (pass) { c->cam.src[0].theta_deg = th[pass - 1]; c->cam.src[0].phi_deg = az[j]; }
                sim_burst(&c->cam, map, MW, MH, 0, c->frames);
                for (k = 0; k < c->cam.nexp; k++) t_us[k] = (uint32_t)(c->cam.times[k] * 1e6 + 0.5);
                CHECK(ep_image_init(&c->probe, c->px, NPX, PW, PH, EP_HEMISPHERE) == EP_OK);
                CHECK(ep_fuse_begin(&c->fu, &c->map, &c->cal, (uint8_t)c->cam.format, t_us, c->cam.nexp, &c->probe, c->wsum, NULL, NULL) == EP_OK);
                CHECK(ep_fuse_burst(&c->fu, (const uint8_t *const *)c->frames, sim_stride(&c->cam), bw, words) == EP_OK);
                CHECK(ep_fuse_end(&c->fu, NULL) == EP_OK);
                for (v = 0; v < PH; v++)
                    for (u = 0; u < PW; u++) {
                        int q = v * PW + u;
                        double y = 0.2126 * ldexp(c->px[3 * q], c->probe.scale_log2) + 0.7152 * ldexp(c->px[3 * q + 1], c->probe.scale_log2) +
                                   0.0722 * ldexp(c->px[3 * q + 2], c->probe.scale_log2);
                        if (!pass) bg[q] = y;
                        else e += (y - bg[q]) * sr[v];
                    }
                if (!pass) continue;
                if (!j) printf("  %4.1f°:", th[pass - 1]);
                printf(" %.4f", e / truth);
                { /* what the sensor saw: Σ (E − E_sky) Ω over its pixels, Ω by 4 x 4 points of the float lens */
                    sim_camera sky = c->cam;
                    float *rad = sim_sensor_radiance(&c->cam, map, MW, MH, 0), *rsky;
                    double es = 0, unit;
                    int x, y, q;
                    sky.nsrc = 0;
                    rsky = sim_sensor_radiance(&sky, map, MW, MH, 0);
                    unit = rsky[3 * (240 * c->cam.w + 320) + 1] / lbg; /* its units per radiance */
                    for (y = 0; y < c->cam.h; y++)
                        for (x = 0; x < c->cam.w; x++) {
                            size_t o = 3 * ((size_t)y * c->cam.w + x);
                            double l = (0.2126 * (rad[o] - rsky[o]) + 0.7152 * (rad[o + 1] - rsky[o + 1]) + 0.0722 * (rad[o + 2] - rsky[o + 2])) / unit, om = 0;
                            if (l == 0) continue;
                            for (q = 0; q < 16; q++) {
                                double px = x - 0.5 + (q % 4 + 0.5) / 4 - c->cam.cx, py = y - 0.5 + (q / 4 + 0.5) / 4 - c->cam.cy, r = hypot(px, py), t = twin_theta(&c->cam, r);
                                double dr = (twin_rho(&c->cam, t + 1e-6) - twin_rho(&c->cam, fmax(t - 1e-6, 0))) / (t + 1e-6 - fmax(t - 1e-6, 0));
                                om += sin(t) / (r * dr) / 16;
                            }
                            es += l * om;
                        }
                    free(rsky);
                    printf(" [%.4f]", es / truth);
                    if (fabs(e / es - 1) > worst_seen) worst_seen = fabs(e / es - 1);
                    if (fabs(es / truth - 1) > worst_sim) worst_sim = fabs(es / truth - 1);
                    free(rad);
                }
                if (c->fu.saturated) printf(" (%u saturated)", c->fu.saturated);
                if (fabs(e / truth - 1) > worst) worst = fabs(e / truth - 1);
            }
            if (pass) printf("\n");
            free(bw);
        }
        printf("  worst: fused %.2f%% from the truth, %.2f%% from what the sensor saw (the simulated sensor's own: %.2f%%)\n",
               100 * worst, 100 * worst_seen, 100 * worst_sim);
        CHECK(worst <= 0.01 && worst_sim <= 0.002);
        cap_free(c);
        free(c); free(map); free(bg);
    }
}

static void test_sources(const float *map, int mw, int mh)
{
    TEST("sources: a moving disc is captured where and as bright as the truth has it, 1 s apart") {
        double az[2][2], pw[2][2];
        int step;
        for (step = 0; step < 2; step++) {
            capture *c = calloc(1, sizeof *c);
            float *fused = malloc(sizeof *fused * NPX * 3);
            sim_source *s = &c->cam.src[0];
            int i;
            sim_default(&c->cam);
            c->cam.nsrc = 1;
            s->theta_deg = 60; s->phi_deg = 100; s->radius_deg = 3;
            s->rgb[0] = s->rgb[1] = s->rgb[2] = 2.0; /* a third of the light within 8° of it */
            s->kind = SIM_MOVE; s->rate_hz = 10.0 / 360; /* 10° a second */
            c->burst = 1; c->taps = 4;
            CHECK(cap_run(c, map, mw, mh, step) == 0);
            for (i = 0; i < NPX * 3; i++) fused[i] = (float)ldexp(c->px[i], c->probe.scale_log2);
            {
                /* the disc's own power: the cap's, less the map's there (the truth without the source) */
                float *bg = malloc(sizeof *bg * NPX * 3);
                double azb, pb;
                sim_camera nos = c->cam;
                nos.nsrc = 0;
                sim_truth(&nos, map, mw, mh, step, PW, PH, bg);
                disc_stats(bg, 1, 60 * M_PI / 180, (100 + 10 * step) * M_PI / 180, &azb, &pb);
                for (i = 0; i < NPX * 3; i++) { fused[i] -= bg[i]; bg[i] = c->truth[i] - bg[i]; }
                disc_stats(fused, 1, 60 * M_PI / 180, (100 + 10 * step) * M_PI / 180, &az[step][0], &pw[step][0]);
                disc_stats(bg, 1, 60 * M_PI / 180, (100 + 10 * step) * M_PI / 180, &az[step][1], &pw[step][1]);
                printf("  t = %d s: disc at %.2f° (truth %.2f°), its power %.4g (truth %.4g, on %.4g of the map's)\n",
                       step, az[step][0], az[step][1], pw[step][0], pw[step][1], pb);
                free(bg);
            }
            CHECK(fabs(az[step][0] - az[step][1]) < 0.5);
            CHECK(fabs(pw[step][0] / pw[step][1] - 1) < 0.03);
            cap_free(c);
            free(fused); free(c);
        }
        CHECK(fabs(az[1][0] - az[0][0] - 10) < 1);
    }
}

static void test_response(const float *map, int mw, int mh)
{
    TEST("calibrate-response: Debevec-Malik recovers the curve within 5% over codes 64..239, and fuses as well as the true one") {
        capture *c = calloc(1, sizeof *c);
        double g[256], lin[256], worst = 0, toe = 0, err_true, err_rec, share, ratio[NPX], sc;
        int z, np, p, n = 0;
        sim_default(&c->cam);
        c->cam.nexp = 5;
        c->cam.times[0] = 1; c->cam.times[1] = 0.25; c->cam.times[2] = 1.0 / 16; c->cam.times[3] = 1.0 / 64; c->cam.times[4] = 1.0 / 256;
        CHECK(cap_run(c, map, mw, mh, 0) == 0);
        err_true = probe_error(c, &share);
        np = calibrate_response(c->frames, 640, 480, c->cam.times, c->cam.nexp, 100, g);
        CHECK(np > 50);
        for (z = 16; z <= 239; z++) { /* both curves up to scale: compare at code 128 */
            double got = exp(g[z] - g[128]), want = (double)c->cal.response[z] / c->cal.response[128], d = fabs(got / want - 1);
            if (z >= 64 && d > worst) worst = d;
            if (z < 64 && d > toe) toe = d;
        }
        /* fuse with the recovered table; the photometric scale is calibrated separately on a
         * device, so fit it here (the median ratio to the truth) */
        response_linear(g, lin);
        for (z = 0; z < 256; z++) c->cal.response[z] = (uint16_t)lround(lin[z] * 65535);
        CHECK(cap_fuse(c, 1) == EP_OK);
        for (p = 0; p < NPX; p++) {
            double f = ldexp(c->px[3 * p + 1], c->probe.scale_log2), t = c->truth_s[3 * p + 1];
            if (!c->flags[p] && t > 0 && f > 0) ratio[n++] = f / t;
        }
        sc = median(ratio, n);
        for (p = 0; p < NPX * 3; p++) c->px[p] = (uint32_t)lround(c->px[p] / sc);
        err_rec = probe_error(c, &share);
        printf("  %d samples; worst relative error over codes 64..239: %.2f%% (codes 16..63, the toe the smoothness term flattens: %.1f%%)\n", np, 100 * worst, 100 * toe);
        printf("  fused with the recovered curve: median error %.3f%% (with the true curve %.3f%%), scale fitted %.4f\n", 100 * err_rec, 100 * err_true, sc);
        CHECK(worst <= 0.05);
        CHECK(err_rec <= 2 * err_true + 0.005);
        cap_free(c);
        free(c);
    }
}

static void test_parser(void)
{
    static const struct { const char *text; unsigned line; } bad[] = {
        {"model fisheye\n", 1}, {"size 640\n", 1}, {"size 0 480\n", 1}, {"focal -3\n", 1}, {"fov 400\n", 1},
        {"centre 1 2\nscale 0\n", 2}, {"ocam 150 0 0 0 0\n", 1}, {"bits 8\nresponse 0 0.5\n", 2}, {"bits 9\n", 1},
        {"# ok\nkb 1 2 3\n", 2}, {"centre 1 x\n", 1}, {"unknown 1\n", 1}, {"model ocam\x01\n", 1},
        {"bits 8\nresponse 0.5 0.4\n", 2}, {"response 2\n", 1},
    };
    TEST("calibration text: every malformation is EP_E_FORMAT with its line") {
        unsigned i;
        for (i = 0; i < sizeof bad / sizeof bad[0]; i++) {
            ep_calib c;
            unsigned line = 0;
            const char *why = NULL;
            ep_err e = ep_calib_parse(&c, bad[i].text, strlen(bad[i].text), 0, &line, &why);
            if (e != EP_E_FORMAT || line != bad[i].line || !why) {
                printf("  '%s': %s at line %u (%s)\n", bad[i].text, ep_strerror(e), line, why ? why : "-");
                CHECK(0);
            }
        }
    }
    TEST("calibration text: values land in fixed point; a truncated file never reads past its end") {
        const char *t = "model kannala-brandt\nsize 320 240   # a comment\ncentre 160.25 119.75\nfocal 80.5\nkb -0.01 0.002 0 0\nfov 190\nrotation -90\nscale 2.5e-4\n";
        ep_calib c;
        size_t n;
        CHECK(ep_calib_parse(&c, t, strlen(t), 0, NULL, NULL) == EP_OK);
        CHECK_EQ(c.lens.model, EP_LENS_KB);
        CHECK_EQ(c.lens.w, 320); CHECK_EQ(c.lens.h, 240);
        CHECK_EQ(c.lens.cx_q16, 160 * 65536 + 16384); CHECK_EQ(c.lens.cy_q16, 119 * 65536 + 49152);
        CHECK_EQ(c.lens.f_q16, 80 * 65536 + 32768);
        CHECK_EQ(c.lens.k_q24[0], -167772);
        CHECK_EQ(c.lens.rot, 3u << 30);
        CHECK(fabs(ldexp(c.lens.scale_q16, c.lens.scale_log2 - 16) / 2.5e-4 - 1) < 1e-4);
        { /* any magnitude of scale (a dim scene's 1/gain), though other values stop at 32768 */
            const char *big = "scale 100000\n", *huge = "focal 1e308\n";
            const char *why = NULL;
            CHECK(ep_calib_parse(&c, big, strlen(big), 0, NULL, NULL) == EP_OK);
            CHECK(fabs(ldexp(c.lens.scale_q16, c.lens.scale_log2 - 16) / 1e5 - 1) < 1e-4);
            CHECK(ep_calib_parse(&c, huge, strlen(huge), 0, NULL, &why) == EP_E_FORMAT && why && strstr(why, "out of range"));
        }
        for (n = 0; n <= strlen(t); n++) { /* a copy of exactly n bytes: ASan catches any read past it */
            char *cp = malloc(n ? n : 1);
            memcpy(cp, t, n);
            (void)ep_calib_parse(&c, cp, n, 0, NULL, NULL);
            free(cp);
        }
    }
}

int main(int argc, char **argv)
{
    const char *dir = argc > 1 ? argv[1] : "../shared/hdri";
    int mw, mh, nmaps = 0, nreal = 0, i, sun = -1;
    float *scene = load_map(NULL, 512, &mw, &mh);
    /* the sun-overhead scenes: a 0.25° sun holding 65% of the power over a uniform sky of 0.05,
     * at these angles from the zenith, where fusion has the hardest time keeping its energy;
     * shown, not yet a target: the truth's lights are within 0.4-1.1% there, and the diffuse
     * error moves by about the sun's energy error, so 1.2x asks for that energy within about
     * -0.5% to +0.1% (measured over 24 noise seeds at 2°), finer than the shot noise of the
     * sun's one unsaturated exposure (about 20,000 electrons: 0.7%) */
    static const double sun_deg[] = {0, 0.5, 2, 9, 30};
    enum { SUN_MW = 64, SUN_MH = 32 };
    const double sun_sky = 0.05, sun_phi = 17;
    static float sky[SUN_MW * SUN_MH * 3];
    static char sun_energy[128];
    double perr[MAXMAPS], ratio[3][MAXMAPS], merr[MAXMAPS], nerr[MAXMAPS], nratio[MAXMAPS], gerr[MAXMAPS], gratio[MAXMAPS], gpow[MAXMAPS];
    char labels[MAXMAPS][32];
    static const struct { int method; unsigned n; const char *name; } lc[3] = {
        {EP_METHOD_PHARR, 64, "pharr 64"}, {EP_METHOD_Q2TREE, 63, "q2tree 63"}, {EP_METHOD_Q2TREE, 255, "q2tree 255"}};
    DIR *d;
    struct dirent *de = NULL;
    test_parser();
    test_lens_twin();
    test_fuse_twin(scene, mw, mh);
    test_narrow_fov(scene, mw, mh);
    test_streaming(scene, mw, mh);
    test_fallbacks();
    test_motion(scene, mw, mh);
    test_formats(scene, mw, mh);
    test_yuv_exact(scene, mw, mh);
    test_lens_chain(scene, mw, mh);
    test_sources(scene, mw, mh);
    test_energy_sweep();
    test_grid();
    test_response(scene, mw, mh);
    /* the targets, on every map in dir and on the built-in scene */
    printf("  auto-bracketed bursts (1/64 s holds the peak, 8x steps); probe error against the map's own probe (and against\n"
           "  the probe as the sensor resolves it); diffuse error of lights from the captured probe / from the truth probe\n");
    printf("  %-14s %3s %18s %8s | %-28s | %-28s | %-28s | %s\n", "map", "exp", "probe err (sensor)", "exposed", "pharr 64", "q2tree 63", "q2tree 255",
           "nearest: probe err, q2tree 63 ratio | grid: probe err, ratio, power");
    d = opendir(dir);
    for (i = -1; nmaps < MAXMAPS; i++) {
        char path[1024];
        const char *label = "built-in scene";
        float *map;
        capture *c;
        ep_image truth;
        uint32_t *tpx;
        double share, et63 = 1;
        int j, w, h;
        if (i >= 0 && sun < 0 && (!d || !(de = readdir(d)))) sun = 0; /* the maps done: then the sun scenes */
        if (sun >= (int)(sizeof sun_deg / sizeof sun_deg[0])) break;
        if (sun >= 0) {
            static char sl[32];
            for (j = 0; j < SUN_MW * SUN_MH * 3; j++) sky[j] = (float)sun_sky;
            snprintf(sl, sizeof sl, "sun at %g deg", sun_deg[sun]);
            label = sl; map = sky; w = SUN_MW; h = SUN_MH;
        } else if (i >= 0) {
            size_t len;
            len = strlen(de->d_name);
            if (len < 5 || strcmp(de->d_name + len - 4, ".hdr")) { i--; continue; }
            snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
            label = de->d_name;
            if (!(map = load_map(path, 512, &w, &h))) { i--; continue; }
        } else { map = scene; w = mw; h = mh; }
        c = calloc(1, sizeof *c);
        sim_default(&c->cam);
        if (sun >= 0) {
            c->cam.nsrc = 1;
            c->cam.src[0].theta_deg = sun_deg[sun]; c->cam.src[0].phi_deg = sun_phi; c->cam.src[0].radius_deg = 0.25;
            c->cam.src[0].rgb[0] = c->cam.src[0].rgb[1] = c->cam.src[0].rgb[2] = 9750;
        }
        sim_auto_bracket(&c->cam, map, w, h);
        c->burst = 1; c->taps = EP_TAPS_AREA; /* what the Linux port runs: the burst is in memory */
        if (cap_run(c, map, w, h, 0)) {
            printf("  %s: capture failed\n", label);
            check_failed++;
            free(c);
            if (sun >= 0) sun++; /* on to the next scene */
            continue;
        }
        merr[nmaps] = probe_error(c, &share); /* against what the sensor resolves */
        perr[nmaps] = probe_error_vs(c, &share, 1); /* against the map's own probe: the target */
        tpx = malloc(sizeof *tpx * NPX * 3);
        ep_image_init(&truth, tpx, NPX, PW, PH, EP_HEMISPHERE);
        scene_store(&truth, c->truth);
        if (sun >= 0) { /* the sun's fused energy against the truth's: the luminance power above the sky within 3° of it */
            double ef = 0, et = 0, sd[3], st = sin(sun_deg[sun] * M_PI / 180), f[3], t[3];
            int q, k;
            sd[0] = st * cos(sun_phi * M_PI / 180); sd[1] = st * sin(sun_phi * M_PI / 180); sd[2] = cos(sun_deg[sun] * M_PI / 180);
            for (q = 0; q < NPX; q++) {
                double th = (q / PW + 0.5) * M_PI / 2 / PH, ph = (q % PW + 0.5) * 2 * M_PI / PW;
                double om = cos(q / PW * M_PI / 2 / PH) - cos((q / PW + 1) * M_PI / 2 / PH);
                if (sin(th) * cos(ph) * sd[0] + sin(th) * sin(ph) * sd[1] + cos(th) * sd[2] < cos(3 * M_PI / 180)) continue;
                for (k = 0; k < 3; k++) { f[k] = ldexp(c->px[3 * q + k], c->probe.scale_log2); t[k] = c->truth[3 * q + k]; }
                ef += om * (lum(f) - sun_sky); et += om * (lum(t) - sun_sky); /* the sky is grey: its luminance is sun_sky */
            }
            snprintf(sun_energy + strlen(sun_energy), sizeof sun_energy - strlen(sun_energy), " %.4f", ef / et);
        }
        printf("  %-14.14s %3u %9.3f%% (%5.2f%%) %7.1f%% |", label, c->cam.nexp, 100 * perr[nmaps], 100 * merr[nmaps], 100 * share);
        for (j = 0; j < 3; j++) {
            double ec = lights_error(&truth, &c->probe, lc[j].method, lc[j].n), et = lights_error(&truth, &truth, lc[j].method, lc[j].n);
            ratio[j][nmaps] = ec / et;
            printf(" %7.3f%% / %7.3f%% = %5.2f |", 100 * ec, 100 * et, ec / et);
            if (j == 1) et63 = et;
        }
        c->taps = EP_TAPS_NEAREST; /* the same burst through the fast path */
        if (cap_fuse(c, 0) != EP_OK) { printf(" nearest failed\n"); check_failed++; nerr[nmaps] = nratio[nmaps] = 1e9; }
        else {
            double sh;
            nerr[nmaps] = probe_error_vs(c, &sh, 1);
            nratio[nmaps] = lights_error(&truth, &c->probe, lc[1].method, lc[1].n) / et63;
            printf(" %7.3f%% %5.2f |", 100 * nerr[nmaps], nratio[nmaps]);
        }
        c->grid = 1; /* and onto the grid, as the device's fast path runs */
        if (cap_fuse(c, 0) != EP_OK) { printf(" grid failed\n"); check_failed++; gerr[nmaps] = gratio[nmaps] = gpow[nmaps] = 1e9; }
        else {
            double sh;
            gerr[nmaps] = probe_error_vs(c, &sh, 1);
            gratio[nmaps] = map_lights_error(&truth, &c->gmap, lc[1].n) / et63;
            gpow[nmaps] = map_power(&c->gmap) / probe_power(c->truth) - 1;
            printf(" %7.3f%% %5.2f %+6.2f%%\n", 100 * gerr[nmaps], gratio[nmaps], 100 * gpow[nmaps]);
        }
        c->grid = 0;
        if (i >= 0) snprintf(labels[nmaps++], sizeof labels[0], "%.31s", label); /* the targets are for real maps: the built-in scene (a sun 2^20 times its ground) is shown, not counted */
        if (sun < 0 && i >= 0) nreal = nmaps; /* the probe's targets are the real maps'; the lights' count the sun scenes too */
        free(tpx);
        cap_free(c);
        free(c);
        if (map != scene && map != sky) free(map);
        if (sun >= 0) sun++;
    }
    if (d) closedir(d);
    /* the targets hold per map; the median over maps is asserted, and each map that
     * misses is named (forest's canopy overhead is finer than a sensor pixel: see docs/accuracy.md,
     * Capture) */
    {
        double v[MAXMAPS], med;
        int met = 0;
        memcpy(v, perr, sizeof v);
        med = median(v, nreal);
        for (i = 0; i < nreal; i++) met += perr[i] <= 0.02;
        if (!nreal) printf("  no real maps in %s (pass a directory): the probe's targets are not measured\n", dir);
        else TEST("target: fused probes within 2% median relative error over well-exposed pixels (median over maps)") {
            printf("  median over %d maps %.3f%%; the 2%% holds on %d of %d maps\n", nreal, 100 * med, met, nreal);
            print_misses(perr, labels, nreal, 0.02, 100);
            CHECK(med <= 0.02);
        }
    }
    for (i = 0; i < 2; i++) {
        char name[128];
        double v[MAXMAPS], med;
        int k, met = 0;
        memcpy(v, ratio[i], sizeof v);
        med = median(v, nreal);
        for (k = 0; k < nreal; k++) met += ratio[i][k] <= 1.2;
        snprintf(name, sizeof name, "target: %s lights from the captured probe within 1.2x of those from the truth, on every map", lc[i].name);
        if (nreal) TEST(name) {
            printf("  median ratio %.3f, worst %.3f; 1.2x holds on %d of %d maps\n", med, v[nreal - 1], met, nreal);
            print_misses(ratio[i], labels, nreal, 1.2, 1);
            CHECK_EQ(met, nreal); /* issue 19: on every map of the suite, not as a median */
        }
        for (k = nreal, met = 0; k < nmaps; k++) met += ratio[i][k] <= 1.2;
        if (nmaps > nreal) printf("  sun scenes (shown, not yet a target): %s within 1.2x on %d of %d\n", lc[i].name, met, nmaps - nreal);
        if (nmaps > nreal && i == 1) printf("  the sun's fused / true energy at 0, 0.5, 2, 9 and 30 deg:%s\n", sun_energy);
    }
    /* the fast path (nearest pixel, the frame step within 3M instructions) samples one sensor pixel
     * of the ~10 a horizon pixel covers, so texture and small suns alias: its probe is held to the
     * 3% docs/accuracy.md states (not the 2%, which the area path meets); its lights are shown,
     * not asserted, since a sun one sensor pixel wide is hit or missed whole */
    if (nreal) {
        double v[MAXMAPS], med;
        int k, met = 0;
        memcpy(v, nerr, sizeof v);
        med = median(v, nreal);
        for (k = 0; k < nreal; k++) met += v[k] <= 0.02;
        TEST("fast path (nearest pixel): fused probes within 3% median relative error (median over maps)") {
            printf("  median over %d maps %.3f%%; the issue's 2%% holds on %d of %d maps\n", nreal, 100 * med, met, nreal);
            CHECK(med <= 0.03);
        }
        memcpy(v, nratio, sizeof v);
        med = median(v, nreal);
        for (k = met = 0; k < nreal; k++) met += v[k] <= 1.2;
        printf("  fast path, q2tree 63 (reported, not a target): median ratio %.3f, worst %.3f; 1.2x holds on %d of %d maps\n", med, v[nreal - 1], met, nreal);
        /* onto the grid (what the device runs as its fast path): one sample a cell, 24,704 for the
         * probe's 32,400 pixels, so the probe drawn from the cells loses what varies within a
         * cell; its map's power, the tree's input, is held instead, and its lights shown */
        memcpy(v, gerr, sizeof v);
        med = median(v, nreal);
        TEST("fast path onto the grid: its probe within 3.5% median relative error (median over maps; the polar fast path's 3% and coarser samples)") {
            printf("  median over %d maps %.3f%%\n", nreal, 100 * med);
            CHECK(med <= 0.035);
        }
        for (k = 0; k < nreal; k++) v[k] = fabs(gpow[k]);
        med = median(v, nreal);
        TEST("fast path onto the grid: its map's power within 1% of the truth's (median over maps)") {
            printf("  median |error| over %d maps %.3f%%, worst %.3f%%\n", nreal, 100 * med, 100 * v[nreal - 1]);
            CHECK(med <= 0.01);
        }
        memcpy(v, gratio, sizeof v);
        med = median(v, nreal);
        for (k = met = 0; k < nreal; k++) met += v[k] <= 1.2;
        printf("  fast path onto the grid, q2tree 63 (reported, not a target): median ratio %.3f, worst %.3f; 1.2x holds on %d of %d maps\n", med, v[nreal - 1], met, nreal);
    }
    {
        double v[MAXMAPS], med;
        memcpy(v, ratio[2], sizeof v);
        med = median(v, nreal);
        if (nreal) printf("  q2tree 255 (reported, not a target): median ratio %.3f, worst %.3f; the capture's own floor shows once the truth's error is 0.1%%\n",
                          med, v[nreal - 1]);
    }
    free(scene);
    return check_summary("capture");
}
