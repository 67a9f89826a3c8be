/* SPDX-License-Identifier: MIT */
/* Several cameras: the merge of their trees (the core's Algorithm 2) or of their PDF samples,
 * near lights triangulated from the trees, and the merging client: sources are devices
 * (http://HOST:PORT) or files, and with --watch each device is polled by its own thread, is
 * dropped when it stops answering or its frame id stops advancing, and is taken back when it
 * recovers; the others carry on with their weights renormalised. */
#include "merge.h"
#include "tools.h"
#include "../linux/http.h"
#include "eval.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define MG_BODY_MAX (8u << 20) /* the largest response a device may send */
#define MG_PI 3.14159265358979323846

/* ---- Near lights */

void mg_near_defaults(mg_near_cfg *c)
{
    c->contrast = 30;
    c->min_share = 0.01;
    c->group_deg = 6;
    c->max_range_m = 0; /* 5x the cameras' widest spacing: farther, the parallax is below a source's own size */
}

static double leaf_omega(unsigned level) { return 4 * MG_PI / (12.0 * pow(4, level)); }
static double tree_unit(const ep_q2compact *t) { return ldexp(t->unit_mant, t->unit_log2 + t->value_shift); }

static int by_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

/* The leaf's centroid direction (its quad's centre where it has no moment). */
static void leaf_dir(const ep_q2compact *t, uint32_t i, double d[3])
{
    ep_light l;
    ep_lightset one;
    ep_q2compact single = *t;
    single.leaf = &t->leaf[i]; single.count = 1; single.cap = 1;
    one.light = &l; one.cap = 1;
    /* one leaf through the core's own placement: the centroid, or the centre for a dark moment */
    if (ep_q2c_lights(&single, EP_PLACE_CENTROID, &one) != EP_OK || !one.count) { d[0] = d[1] = 0; d[2] = 1; return; }
    d[0] = l.dir_q30[0] / 1073741824.0; d[1] = l.dir_q30[1] / 1073741824.0; d[2] = l.dir_q30[2] / 1073741824.0;
}

typedef struct {
    double dir[3], rgb[3], power;
    uint32_t first, count;  /* its leaves: idx[first .. first + count) of the camera's list */
    int used;
} mg_group;

#define MG_MAX_GROUPS 8
#define MG_AGREE 1.5 /* cameras agree on a point's intensity within this factor of their median */
#define MG_MAX_CAND 512

typedef struct {
    mg_group g[MG_MAX_GROUPS];
    unsigned ng;
    uint32_t leaf[MG_MAX_CAND];
    uint32_t cand[MG_MAX_CAND], nc; /* every leaf bright enough to be part of a source */
    double bg;  /* the median radiance of the lit sphere */
} mg_sources;

/* The compact sources of one camera: leaves far brighter than the map's median radiance, each
 * source grown from the brightest left by the leaves that touch it. */
static void find_sources(const ep_q2compact *t, const mg_near_cfg *cfg, mg_sources *s)
{
    uint32_t i, j, *cand = s->cand;
    double unit = tree_unit(t), total = 0, half = 0, acc = 0, cosg = cos(cfg->group_deg * MG_PI / 180);
    double (*lr)[2] = malloc(sizeof *lr * t->count);
    uint8_t *taken = calloc(t->count, 1);
    unsigned n = 0, used = 0, nc = 0;
    memset(s, 0, sizeof *s);
    if (!lr || !taken) { free(lr); free(taken); return; } /* out of memory: no sources, the merge goes on */
    for (i = 0; i < t->count; i++) {
        double y = t->leaf[i].sum[3] * unit, om = leaf_omega(t->leaf[i].level);
        total += y;
        if (y > 0) { lr[n][0] = y / om; lr[n][1] = om; half += om; n++; }
    }
    if (!n) { free(lr); free(taken); return; }
    qsort(lr, n, sizeof *lr, by_double);
    for (i = 0; i < n && acc < half / 2; i++) acc += lr[i][1]; /* the median by solid angle */
    s->bg = lr[i ? i - 1 : 0][0];
    free(lr);
    for (i = 0; i < t->count && nc < MG_MAX_CAND; i++) {
        double y = t->leaf[i].sum[3] * unit;
        if (y / leaf_omega(t->leaf[i].level) > cfg->contrast * s->bg && y > 0.1 * cfg->min_share * total) cand[nc++] = i;
    }
    s->nc = nc;
    /* the brightest candidate left seeds a group, which grows by the candidates that touch it
       (centroids within 1.5 leaf sides, and within group_deg of the seed): two sources apart
       stay apart */
    for (;;) {
        uint32_t best = 0;
        double by = -1, dseed[3], m[3] = {0, 0, 0};
        mg_group *g;
        unsigned c;
        int grew = 1;
        for (j = 0; j < nc; j++)
            if (!taken[cand[j]] && t->leaf[cand[j]].sum[3] * unit > by) { by = t->leaf[cand[j]].sum[3] * unit; best = cand[j]; }
        if (by < 0 || s->ng == MG_MAX_GROUPS) break;
        g = &s->g[s->ng];
        memset(g, 0, sizeof *g);
        leaf_dir(t, best, dseed);
        g->first = used;
        taken[best] = 1;
        s->leaf[used++] = best;
        g->count = 1;
        while (grew) {
            grew = 0;
            for (j = 0; j < nc; j++) {
                double d[3], side_q;
                uint32_t q = cand[j], e;
                if (taken[q]) continue;
                leaf_dir(t, q, d);
                if (d[0] * dseed[0] + d[1] * dseed[1] + d[2] * dseed[2] < cosg) continue;
                side_q = sqrt(leaf_omega(t->leaf[q].level));
                for (e = 0; e < g->count; e++) {
                    double dm[3], side = sqrt(leaf_omega(t->leaf[s->leaf[g->first + e]].level));
                    leaf_dir(t, s->leaf[g->first + e], dm);
                    if (dm[0] * d[0] + dm[1] * d[1] + dm[2] * d[2] >= cos(1.5 * (side > side_q ? side : side_q))) break;
                }
                if (e == g->count) continue;
                taken[q] = 1;
                s->leaf[used++] = q;
                g->count++;
                grew = 1;
            }
        }
        for (j = 0; j < g->count; j++) {
            double d[3];
            uint32_t q = s->leaf[g->first + j];
            leaf_dir(t, q, d);
            for (c = 0; c < 3; c++) { g->rgb[c] += t->leaf[q].sum[c] * unit; m[c] += d[c] * t->leaf[q].sum[3] * unit; }
            g->power += t->leaf[q].sum[3] * unit;
        }
        if (g->power < cfg->min_share * total) { used = g->first; continue; } /* too faint to be a light of its own: left in the map */
        {
            double len = sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]);
            for (c = 0; c < 3; c++) g->dir[c] = m[c] / len;
        }
        s->ng++;
    }
    free(taken);
}

/* The point nearest to rays p + t d (d unit) in least squares: Σ (I − d dᵀ) q = Σ (I − d dᵀ) p. */
static int nearest_point(const double (*p)[3], const double (*d)[3], unsigned n, double q[3], double *rms)
{
    double A[3][3] = {{0}}, b[3] = {0}, det, inv[3][3], r2 = 0;
    unsigned i, r, c;
    for (i = 0; i < n; i++)
        for (r = 0; r < 3; r++)
            for (c = 0; c < 3; c++) {
                double m = (r == c) - d[i][r] * d[i][c];
                A[r][c] += m;
                b[r] += m * p[i][c];
            }
    det = A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1]) - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0]) +
          A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]);
    if (fabs(det) < 1e-9) return 0; /* parallel rays: no parallax, a distant source */
    for (r = 0; r < 3; r++)
        for (c = 0; c < 3; c++) {
            unsigned r1 = (c + 1) % 3, r2i = (c + 2) % 3, c1 = (r + 1) % 3, c2 = (r + 2) % 3;
            inv[r][c] = (A[r1][c1] * A[r2i][c2] - A[r1][c2] * A[r2i][c1]) / det;
        }
    for (r = 0; r < 3; r++) q[r] = inv[r][0] * b[0] + inv[r][1] * b[1] + inv[r][2] * b[2];
    for (i = 0; i < n; i++) { /* the perpendicular distance of q from each ray, and q in front of it */
        double v[3], t = 0, e = 0;
        for (c = 0; c < 3; c++) { v[c] = q[c] - p[i][c]; t += v[c] * d[i][c]; }
        if (t <= 0) return 0;
        for (c = 0; c < 3; c++) e += (v[c] - t * d[i][c]) * (v[c] - t * d[i][c]);
        r2 += e;
    }
    *rms = sqrt(r2 / n);
    return 1;
}

/* Whether camera t at p sees a bright leaf towards q: within 1.5 leaf sides, or 2°. */
static int seen_at(const ep_q2compact *t, const mg_sources *s, const double p[3], const double q[3])
{
    double u[3], len = 0;
    uint32_t i;
    unsigned c;
    for (c = 0; c < 3; c++) { u[c] = q[c] - p[c]; len += u[c] * u[c]; }
    len = sqrt(len);
    for (i = 0; i < s->nc; i++) {
        double d[3], side = 1.5 * sqrt(leaf_omega(t->leaf[s->cand[i]].level));
        leaf_dir(t, s->cand[i], d);
        if ((d[0] * u[0] + d[1] * u[1] + d[2] * u[2]) / len >= cos(side > 0.035 ? side : 0.035)) return 1;
    }
    return 0;
}

/* A source's leaves become the map's median radiance, in its colour and at their centroids. */
/* A source's leaves become the map's median radiance, in its colour and at their centroids: all
 * of them, or (want > 0) those nearest the direction `to` until they hold want of power, for a
 * camera whose source took in a neighbour. */
static void fill_background(ep_q2compact *t, mg_sources *s, const mg_group *g, const double to[3], double want)
{
    double unit = tree_unit(t), tot[4] = {0, 0, 0, 0}, got = 0;
    uint32_t i, *lv = s->leaf + g->first;
    unsigned c;
    for (i = 0; i < t->count; i++) for (c = 0; c < 4; c++) tot[c] += (double)t->leaf[i].sum[c];
    if (want > 0) { /* nearest the direction first (insertion sort: a source has few leaves) */
        uint32_t a, b;
        for (a = 1; a < g->count; a++)
            for (b = a; b > 0; b--) {
                double d0[3], d1[3];
                uint32_t x;
                leaf_dir(t, lv[b - 1], d0); leaf_dir(t, lv[b], d1);
                if (d1[0] * to[0] + d1[1] * to[1] + d1[2] * to[2] <= d0[0] * to[0] + d0[1] * to[1] + d0[2] * to[2]) break;
                x = lv[b]; lv[b] = lv[b - 1]; lv[b - 1] = x;
            }
    }
    for (i = 0; i < g->count && (want <= 0 || got < want); i++) {
        ep_q2leaf *l = &t->leaf[lv[i]];
        double d[3], y = s->bg * leaf_omega(l->level) / unit, ymap;
        got += l->sum[3] * unit;
        leaf_dir(t, lv[i], d);
        for (c = 0; c < 3; c++) l->sum[c] = (uint64_t)(y * (tot[3] > 0 ? tot[c] / tot[3] : 1) + 0.5);
        l->sum[3] = (uint64_t)(y + 0.5);
        ymap = ldexp((double)l->sum[3], t->value_shift - t->mom_shift); /* moments are Σ (Y >> mom_shift) d in map units */
        for (c = 0; c < 3; c++) l->mom[c] = (int64_t)llround(ymap * d[c]);
    }
}

unsigned mg_near(ep_q2compact *tree, const double (*pos)[3], unsigned k, const mg_near_cfg *cfg, mg_point *pt)
{
    static mg_sources src[EP_MAX_CAMERAS];
    unsigned j, np = 0, a, c;
    double centre[3] = {0, 0, 0}, spread = 0, max_range;
    if (k > EP_MAX_CAMERAS) k = EP_MAX_CAMERAS;
    for (j = 0; j < k; j++) {
        find_sources(&tree[j], cfg, &src[j]);
        for (c = 0; c < 3; c++) centre[c] += pos[j][c] / k;
        for (a = 0; a < j; a++) {
            double d2 = 0;
            for (c = 0; c < 3; c++) d2 += (pos[j][c] - pos[a][c]) * (pos[j][c] - pos[a][c]);
            if (sqrt(d2) > spread) spread = sqrt(d2);
        }
    }
    max_range = cfg->max_range_m > 0 ? cfg->max_range_m : 5 * spread;
    for (j = 0; j < k && np < MG_MAX_POINTS; j++)
        for (a = 0; a < src[j].ng && np < MG_MAX_POINTS; a++) {
            mg_group *g = &src[j].g[a];
            double p[EP_MAX_CAMERAS][3], d[EP_MAX_CAMERAS][3], q[3], rms, range;
            unsigned cam[EP_MAX_CAMERAS], grp[EP_MAX_CAMERAS], n = 1, i, b;
            if (g->used) continue;
            memcpy(p[0], pos[j], sizeof p[0]); memcpy(d[0], g->dir, sizeof d[0]);
            cam[0] = j; grp[0] = a;
            /* from each other camera, the source whose ray passes nearest to this one's */
            for (i = 0; i < k; i++) {
                double best = 1e30, pp[2][3], dd[2][3], qq[3], r;
                unsigned bg = 0;
                if (i == j) continue;
                for (b = 0; b < src[i].ng; b++) {
                    if (src[i].g[b].used) continue;
                    memcpy(pp[0], pos[j], sizeof pp[0]); memcpy(dd[0], g->dir, sizeof dd[0]);
                    memcpy(pp[1], pos[i], sizeof pp[1]); memcpy(dd[1], src[i].g[b].dir, sizeof dd[1]);
                    if (nearest_point((const double (*)[3])pp, (const double (*)[3])dd, 2, qq, &r) && r < best) { best = r; bg = b; }
                }
                if (best < 0.05) { /* within 5 cm of this ray: a loose first match (the final test below is tighter) */
                    memcpy(p[n], pos[i], sizeof p[n]); memcpy(d[n], src[i].g[bg].dir, sizeof d[n]);
                    cam[n] = i; grp[n] = bg; n++;
                }
            }
            /* two rays nearly always pass close somewhere: with three cameras or more, three must agree */
            if (n < (k >= 3 ? 3u : 2u) || !nearest_point((const double (*)[3])p, (const double (*)[3])d, n, q, &rms)) continue;
            range = sqrt((q[0] - centre[0]) * (q[0] - centre[0]) + (q[1] - centre[1]) * (q[1] - centre[1]) + (q[2] - centre[2]) * (q[2] - centre[2]));
            if (range > max_range || rms > 0.03 + 0.005 * range) continue; /* 3 cm, plus 0.3° of centroid error over the range */
            for (i = 0; i < k && seen_at(&tree[i], &src[i], pos[i], q); i++) {}
            if (i < k) continue; /* a camera that sees nothing bright where the point would be: sources that lined up by chance */
            /* a near light: intensity from each camera's power and distance, and out of the trees */
            memset(&pt[np], 0, sizeof pt[np]);
            memcpy(pt[np].pos, q, sizeof q);
            pt[np].residual_m = rms;
            {
                /* each camera's estimate of the intensity, power · r²; the median's neighbours (within 1.5x)
                   are averaged, so a camera whose source took in another one nearby does not count */
                double est[EP_MAX_CAMERAS][3], y[EP_MAX_CAMERAS], ys[EP_MAX_CAMERAS], med;
                unsigned used = 0;
                for (i = 0; i < n; i++) {
                    mg_group *h = &src[cam[i]].g[grp[i]];
                    double r2 = 0;
                    for (c = 0; c < 3; c++) r2 += (q[c] - p[i][c]) * (q[c] - p[i][c]);
                    for (c = 0; c < 3; c++) est[i][c] = h->rgb[c] * r2;
                    ys[i] = y[i] = h->power * r2;
                }
                qsort(ys, n, sizeof *ys, by_double);
                med = n % 2 ? ys[n / 2] : (ys[n / 2 - 1] + ys[n / 2]) / 2;
                for (i = 0; i < n; i++) used += y[i] <= MG_AGREE * med && y[i] >= med / MG_AGREE;
                if (used < (k >= 3 ? 3u : 2u)) continue; /* the cameras do not agree on one point source */
                for (i = 0; i < n; i++) {
                    mg_group *h = &src[cam[i]].g[grp[i]];
                    double to[3], r2 = 0;
                    int agrees = y[i] <= MG_AGREE * med && y[i] >= med / MG_AGREE;
                    h->used = 1;
                    for (c = 0; c < 3; c++) { to[c] = q[c] - p[i][c]; r2 += to[c] * to[c]; }
                    for (c = 0; c < 3; c++) to[c] /= sqrt(r2);
                    if (agrees) for (c = 0; c < 3; c++) pt[np].rgb[c] += est[i][c] / used;
                    /* out of the tree, as the point carries it; where this camera's source took in a
                       neighbour, only the leaves nearest the point's direction, up to its power there */
                    fill_background(&tree[cam[i]], &src[cam[i]], h, to, agrees ? 0 : med / r2);
                }
                pt[np].cameras = used;
            }
            np++;
        }
    return np;
}

void mg_points_as_lights(const mg_point *pt, unsigned np, const double at[3], ep_lightset *ls)
{
    unsigned i, c, sh = 0;
    double top = 0;
    uint32_t j;
    for (i = 0; i < np; i++) { /* the set's scale must hold the brightest point: shift the others down if not */
        double r2 = 0;
        for (c = 0; c < 3; c++) r2 += (pt[i].pos[c] - at[c]) * (pt[i].pos[c] - at[c]);
        for (c = 0; c < 3; c++) if (pt[i].rgb[c] / (r2 > 1e-6 ? r2 : 1e-6) > top) top = pt[i].rgb[c] / (r2 > 1e-6 ? r2 : 1e-6);
    }
    while (ldexp(top, -(ls->rgb_log2 + (int)sh)) >= 2147483648.0) sh++;
    if (sh) {
        for (j = 0; j < ls->count; j++) for (c = 0; c < 3; c++) ls->light[j].rgb[c] = sh >= 32 ? 0 : ls->light[j].rgb[c] >> sh;
        ls->rgb_log2 = (int16_t)(ls->rgb_log2 + (int)sh);
    }
    for (i = 0; i < np && ls->count < ls->cap; i++) {
        double v[3], r2 = 0, r;
        ep_light *l = &ls->light[ls->count++];
        for (c = 0; c < 3; c++) { v[c] = pt[i].pos[c] - at[c]; r2 += v[c] * v[c]; }
        r = sqrt(r2);
        for (c = 0; c < 3; c++) {
            double q = ldexp(pt[i].rgb[c] / (r2 > 1e-6 ? r2 : 1e-6), -ls->rgb_log2);
            l->dir_q30[c] = (int32_t)lround(v[c] / r * 1073741824.0);
            l->rgb[c] = q >= 4294967295.0 ? 0xFFFFFFFFu : (uint32_t)(q + 0.5);
        }
    }
}

void mg_weights_at(const double (*pos)[3], unsigned k, const double at[3], double *w)
{
    unsigned j;
    if (k == 4 && pos[0][0] == pos[2][0] && pos[1][0] == pos[3][0] && pos[0][1] == pos[1][1] && pos[2][1] == pos[3][1] &&
        pos[1][0] != pos[0][0] && pos[2][1] != pos[0][1]) {
        double u = (at[0] - pos[0][0]) / (pos[1][0] - pos[0][0]), v = (at[1] - pos[0][1]) / (pos[2][1] - pos[0][1]);
        u = u < 0 ? 0 : u > 1 ? 1 : u;
        v = v < 0 ? 0 : v > 1 ? 1 : v;
        w[0] = (1 - u) * (1 - v); w[1] = u * (1 - v); w[2] = (1 - u) * v; w[3] = u * v;
        return;
    }
    for (j = 0; j < k; j++) {
        double r2 = 0;
        unsigned c;
        for (c = 0; c < 3; c++) r2 += (at[c] - pos[j][c]) * (at[c] - pos[j][c]);
        w[j] = 1 / (r2 + 1e-4);
    }
}

/* ---- The merges */

static void weights_q16(const double *w, unsigned k, uint32_t *q)
{
    double top = 0;
    unsigned j;
    for (j = 0; j < k; j++) if (w[j] > top) top = w[j];
    for (j = 0; j < k; j++) q[j] = top > 0 ? (uint32_t)(w[j] / top * 65536 + 0.5) : 0;
}

int mg_merge_q2(const ep_q2compact *const *tree, const double *w, unsigned k, uint32_t n, uint8_t placement, ep_lightset *out,
                ep_q2compact *merged, ep_q2merge_info *info)
{
    uint32_t wq[EP_MAX_CAMERAS], cap = ep_q2_merge_nodes(tree, k);
    ep_q2mnode *node = malloc(sizeof *node * (cap ? cap : 1));
    ep_q2hent *heap = malloc(sizeof *heap * (cap ? cap : 1));
    ep_q2compact local;
    ep_err e;
    weights_q16(w, k, wq);
    if (!merged) {
        local.cap = cap + 12;
        local.leaf = malloc(sizeof *local.leaf * local.cap);
        merged = &local;
    }
    e = (!node || !heap || !merged->leaf) ? EP_E_SPACE : ep_q2_merge(tree, wq, k, n, node, heap, cap, merged, info);
    if (e == EP_OK) e = ep_q2c_lights(merged, placement, out);
    if (e == EP_OK && out->count > n) e = ep_lights_reduce(out, n); /* below the 12 base quads: n is a cap */
    free(node); free(heap);
    if (merged == &local) free(local.leaf);
    if (e != EP_OK) return fail("merge: %s", ep_strerror(e));
    return 0;
}

size_t mg_json(const ep_lightset *ls, const mg_point *pt, unsigned np, char *buf, size_t cap)
{
    size_t len = 0;
    unsigned i;
    if (ep_lights_json(ls, buf, cap, &len) != EP_OK) return 0;
    while (len && (buf[len - 1] == '\n' || buf[len - 1] == '}')) len--; /* reopen the object */
    len += (size_t)snprintf(buf + len, cap - len, ",\"points\":[");
    for (i = 0; i < np && len < cap; i++)
        len += (size_t)snprintf(buf + len, cap - len, "%s{\"pos\":[%.6g,%.6g,%.6g],\"rgb\":[%.6g,%.6g,%.6g],\"cameras\":%u}", i ? "," : "", pt[i].pos[0],
                                pt[i].pos[1], pt[i].pos[2], pt[i].rgb[0], pt[i].rgb[1], pt[i].rgb[2], pt[i].cameras);
    if (len < cap) len += (size_t)snprintf(buf + len, cap - len, "]}\n");
    return len < cap ? len : 0;
}

/* ---- Sources: a device over HTTP, or a file */

/* GET path from host:port within timeout_ms for connecting and for each read; the body
 * (malloc'ed) of a 200 response, or NULL with the reason in why. */
static uint8_t *http_get(const struct sockaddr_in *addr, const char *host, const char *path, int timeout_ms, size_t *len, uint32_t *frame,
                         char *why, size_t wcap)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0), r;
    char req[300];
    uint8_t *buf = NULL, *body = NULL;
    size_t used = 0, cap = 0;
    struct pollfd p;
    double start = now_ms();
    if (fd < 0) { snprintf(why, wcap, "socket: %s", strerror(errno)); return NULL; }
    fcntl(fd, F_SETFL, O_NONBLOCK);
    r = connect(fd, (const struct sockaddr *)addr, sizeof *addr);
    if (r && errno != EINPROGRESS) { snprintf(why, wcap, "connect: %s", strerror(errno)); close(fd); return NULL; }
    p.fd = fd; p.events = POLLOUT;
    if (r && (poll(&p, 1, timeout_ms) != 1)) { snprintf(why, wcap, "connect: no answer in %d ms", timeout_ms); close(fd); return NULL; }
    {
        int err = 0;
        socklen_t el = sizeof err;
        getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &el);
        if (err) { snprintf(why, wcap, "connect: %s", strerror(err)); close(fd); return NULL; }
    }
    snprintf(req, sizeof req, "GET %s HTTP/1.1\r\nHost: %s\r\nConnection: close\r\n\r\n", path, host);
    if (send(fd, req, strlen(req), MSG_NOSIGNAL) != (ssize_t)strlen(req)) { snprintf(why, wcap, "send: %s", strerror(errno)); close(fd); return NULL; }
    for (;;) {
        ep_http_resp_in rs;
        ep_err e;
        ssize_t got;
        if (used == cap) {
            uint8_t *nb = cap >= MG_BODY_MAX + 65536 ? NULL : realloc(buf, cap ? cap * 2 : 65536);
            if (!nb) { snprintf(why, wcap, "the response is larger than %u bytes", MG_BODY_MAX); break; }
            buf = nb; cap = cap ? cap * 2 : 65536;
        }
        p.events = POLLIN;
        if (poll(&p, 1, timeout_ms) != 1) { snprintf(why, wcap, "read: nothing in %d ms", timeout_ms); break; }
        got = recv(fd, buf + used, cap - used, 0);
        if (got < 0 && (errno == EAGAIN || errno == EINTR)) continue;
        if (got > 0) used += (size_t)got;
        e = ep_http_parse_response(&rs, buf, used, MG_BODY_MAX);
        if (e == EP_OK) {
            if (rs.status != 200) {
                size_t n = rs.head.body_len;
                while (n && (rs.head.body[n - 1] == '\n' || rs.head.body[n - 1] == '\r')) n--;
                snprintf(why, wcap, "%u: %.*s", rs.status, (int)(n > 200 ? 200 : n), (const char *)rs.head.body);
                break;
            }
            if (!(body = malloc(rs.head.body_len ? rs.head.body_len : 1))) { snprintf(why, wcap, "out of memory"); break; }
            memcpy(body, rs.head.body, rs.head.body_len);
            *len = rs.head.body_len;
            *frame = rs.frame;
            break;
        }
        if (e != EP_E_AGAIN) { snprintf(why, wcap, "a bad response: %s", rs.head.why ? rs.head.why : ep_strerror(e)); break; }
        if (got == 0) { snprintf(why, wcap, "the connection closed before the response was whole"); break; }
        if (now_ms() - start > 4.0 * timeout_ms) { snprintf(why, wcap, "the response took over %d ms", 4 * timeout_ms); break; }
    }
    free(buf);
    close(fd);
    return body;
}

enum { MG_Q2 = 0, MG_PDF = 1 };

typedef struct {
    const char *spec;
    int url;
    struct sockaddr_in addr;
    char host[80];
    /* the latest data, under lock */
    pthread_mutex_t lock;
    ep_q2compact tree, tree_spare;
    ep_lightset ls, ls_spare;
    int have;
    uint32_t frame;
    double last_ok_ms, advanced_ms;
    unsigned fetches, failures;
    char state[240];
    int odd;              /* the PDF merge left it out: its light set is not like the others' */
    char odd_why[200];
    pthread_t thread;
} mg_src;

typedef struct {
    int method;
    uint32_t n, n_source;
    unsigned nside;
    int timeout_ms, interval_ms, stale_ms;
} mg_opts;

/* A spare of EP_MAX_LIGHTS entries of elem bytes, allocated once: whatever a device sends fits. 0, or 1 without memory. */
static int room(void **p, uint32_t *cap, size_t elem)
{
    if (*cap >= EP_MAX_LIGHTS) return 0;
    free(*p);
    *cap = (*p = malloc(elem * EP_MAX_LIGHTS)) ? EP_MAX_LIGHTS : 0;
    return !*p;
}

/* Bytes of a tree, a light set or a probe into the source's data; 0, or 1 with why. */
static int src_take(mg_src *s, const mg_opts *o, const uint8_t *b, size_t len, char *why, size_t wcap)
{
    ep_err e;
    /* parsed into the spare, and swapped in only when whole: a bad response keeps the last good data */
    if (len >= 4 && !memcmp(b, "EPQ2", 4)) {
        ep_q2compact t;
        if (o->method != MG_Q2) { snprintf(why, wcap, "a compact tree, for --method q2tree"); return 1; }
        if (room((void **)&s->tree_spare.leaf, &s->tree_spare.cap, sizeof *s->tree_spare.leaf)) { snprintf(why, wcap, "out of memory"); return 1; }
        if ((e = ep_q2_parse(b, len, &s->tree_spare)) != EP_OK) { snprintf(why, wcap, "a bad compact tree: %s", ep_strerror(e)); return 1; }
        t = s->tree; s->tree = s->tree_spare; s->tree_spare = t;
        return 0;
    }
    if (len >= 4 && !memcmp(b, "EPL1", 4)) {
        ep_lightset t;
        if (o->method != MG_PDF) { snprintf(why, wcap, "a light set, for --method pdf"); return 1; }
        if (room((void **)&s->ls_spare.light, &s->ls_spare.cap, sizeof *s->ls_spare.light)) { snprintf(why, wcap, "out of memory"); return 1; }
        if ((e = ep_lights_bin_parse(b, len, &s->ls_spare)) != EP_OK) { snprintf(why, wcap, "a bad light set: %s", ep_strerror(e)); return 1; }
        if (s->ls_spare.method != EP_METHOD_PHARR && s->ls_spare.method != EP_METHOD_HEMIGON) {
            snprintf(why, wcap, "a light set of neither Pharr nor Hemigon: its samples do not correspond across cameras");
            return 1;
        }
        t = s->ls; s->ls = s->ls_spare; s->ls_spare = t;
        return 0;
    }
    if (len >= 2 && !memcmp(b, "#?", 2)) { /* a probe: sampled here */
        ep_hdr_info info;
        ep_image im;
        int r = 1;
        if ((e = ep_hdr_peek(b, len, &info)) != EP_OK) { snprintf(why, wcap, "a bad .hdr: %s", ep_strerror(e)); return 1; }
        im.cap_px = (size_t)info.w * info.h;
        if (!(im.px = malloc(im.cap_px * 3 * sizeof *im.px))) { snprintf(why, wcap, "out of memory"); return 1; }
        if ((e = ep_hdr_read(b, len, &im, &info)) != EP_OK) snprintf(why, wcap, "a bad .hdr: %s", ep_strerror(e));
        else if (o->method == MG_PDF) {
            ep_pharr ph;
            size_t words = ep_pharr_work_words(im.w, im.h);
            uint32_t *work = malloc(words * sizeof *work);
            if (s->ls.cap < o->n) { free(s->ls.light); s->ls.cap = o->n; s->ls.light = malloc(sizeof *s->ls.light * o->n); }
            e = work && s->ls.light ? ep_pharr_build(&ph, &im, work, words) : EP_E_SPACE;
            if (e == EP_OK) e = ep_pharr_sample(&ph, o->n, &s->ls);
            if (e != EP_OK) snprintf(why, wcap, "Pharr on the probe: %s", ep_strerror(e));
            r = e != EP_OK;
            free(work);
        } else {
            unsigned order = 0;
            ep_hpx_map m;
            ep_q2tree t = {0};
            size_t words;
            uint64_t *work;
            ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(o->n_source));
            ep_buf out = {NULL, 0, 0};
            while ((1u << order) < o->nside) order++;
            words = ep_hpx_map_words(order, im.w);
            work = malloc(words * sizeof *work);
            out.cap = (size_t)ep_q2_nodes(o->n_source) * 80 + 64;
            out.buf = malloc(out.cap);
            e = work && nodes && out.buf ? ep_hpx_map_build(&m, &im, order, work, words) : EP_E_SPACE;
            if (e == EP_OK) e = ep_q2_build(&t, &m, o->n_source, nodes, ep_q2_nodes(o->n_source));
            if (e == EP_OK) e = ep_q2_write(&t, ep_buf_write, &out);
            if (e != EP_OK) snprintf(why, wcap, "the Q2-Tree of the probe: %s", ep_strerror(e));
            else r = src_take(s, o, out.buf, out.len, why, wcap);
            free(work); free(nodes); free(out.buf);
        }
        free(im.px);
        return r;
    }
    snprintf(why, wcap, "neither a compact tree (EPQ2), a light set (EPL1) nor a Radiance probe");
    return 1;
}

static volatile sig_atomic_t mg_stop;
static void mg_on_signal(int sig) { (void)sig; mg_stop = 1; }

static void sleep_for(int ms)
{
    struct timespec ts;
    ts.tv_sec = ms / 1000;
    ts.tv_nsec = (long)(ms % 1000) * 1000000L;
    nanosleep(&ts, NULL);
}

typedef struct { mg_src *s; const mg_opts *o; } mg_poller;

/* One fetch of a device into its source; 0 when it brought a frame. */
static int src_poll(mg_src *s, const mg_opts *o)
{
    char why[300];
    size_t len = 0;
    uint32_t frame = 0;
    uint8_t *b = http_get(&s->addr, s->host, o->method == MG_Q2 ? "/q2tree.bin" : "/lights.bin", o->timeout_ms, &len, &frame, why, sizeof why);
    int r = 1;
    pthread_mutex_lock(&s->lock);
    s->fetches++;
    if (b && !src_take(s, o, b, len, why, sizeof why)) {
        double t = now_ms();
        if (!s->have || frame != s->frame) s->advanced_ms = t;
        s->frame = frame;
        s->have = 1;
        s->last_ok_ms = t;
        snprintf(s->state, sizeof s->state, "ok");
        r = 0;
    } else {
        s->failures++;
        snprintf(s->state, sizeof s->state, "%.200s", why);
    }
    pthread_mutex_unlock(&s->lock);
    free(b);
    return r;
}

static void *poll_loop(void *arg)
{
    mg_poller *p = arg;
    while (!mg_stop) {
        double t0 = now_ms(), w;
        src_poll(p->s, p->o);
        w = p->o->interval_ms - (now_ms() - t0);
        if (w > 0) sleep_for((int)w);
    }
    return NULL;
}

/* ---- The merged result, as the client serves it */

typedef struct {
    pthread_mutex_t lock;
    ep_lightset ls;         /* the directional lights, with the points as lights for the target */
    uint8_t *tree;          /* the merged compact tree, version 2 */
    size_t tree_len, tree_cap;
    char *json;             /* the JSON form, with "points" */
    size_t json_len;
    uint32_t frame;
    uint64_t time_us;
    int valid;
    mg_src *src;
    unsigned k;
    const double *w;
    int stale_ms, method;
    unsigned merges, live;
} mg_served;

static ep_err grow_tree(void *ctx, const uint8_t *data, size_t len)
{
    mg_served *m = ctx;
    return buf_append(&m->tree, &m->tree_len, &m->tree_cap, (size_t)-1 / 2, data, len);
}

static int src_live(mg_src *s, int stale_ms, double t) { return s->have && (!s->url || t - s->advanced_ms <= stale_ms); }

/* s as the inside of a JSON string (quotes, backslashes and control bytes escaped), into out. */
static const char *json_str(const char *s, char *out, size_t cap)
{
    size_t n = 0;
    for (; *s && n + 7 < cap; s++) {
        unsigned char ch = (unsigned char)*s;
        if (ch == '"' || ch == '\\') { out[n++] = '\\'; out[n++] = (char)ch; }
        else if (ch < 0x20) n += (size_t)snprintf(out + n, cap - n, "\\u%04x", ch);
        else out[n++] = (char)ch;
    }
    out[n] = 0;
    return out;
}

static void mg_handle(void *ctx, http_conn *c, const ep_http_req *r, unsigned clients)
{
    mg_served *m = ctx;
    int keep = r->keep_alive, head = r->method == EP_HTTP_HEAD;
    static char text[1 << 16];
    static char scratch[1600 * 160];
    (void)clients;
    if (r->method == EP_HTTP_POST || r->method == EP_HTTP_OPTIONS) { ep_http_error(405, "the merging client is read with GET", keep, http_conn_write, c); return; }
    if (r->path_len == 1 && r->path[0] == '/') {
        static const char idx[] = "envprobe merge: /lights.json (with \"points\"), /lights.csv, /lights.bin, /q2tree.bin (q2tree), /status.json\n";
        http_send_text(c, 200, "text/plain; charset=utf-8", idx, strlen(idx), keep, head, NULL);
        return;
    }
    if (r->path_len == 12 && !memcmp(r->path, "/status.json", 12)) {
        size_t n = 0;
        unsigned j;
        double t = now_ms();
        pthread_mutex_lock(&m->lock);
        n += (size_t)snprintf(text + n, sizeof text - n, "{\"frame\":%u,\"method\":\"%s\",\"lights\":%u,\"merges\":%u,\"live\":%u,\"cameras\":[", m->frame,
                              m->method == MG_Q2 ? "q2tree" : "pdf", m->valid ? m->ls.count : 0, m->merges, m->live);
        for (j = 0; j < m->k && n < sizeof text - 400; j++) {
            mg_src *s = &m->src[j];
            char spec[300], state[1500];
            pthread_mutex_lock(&s->lock);
            n += (size_t)snprintf(text + n, sizeof text - n, "%s{\"source\":\"%s\",\"live\":%s,\"frame\":%u,\"weight\":%g,\"age_ms\":%.0f,\"fetches\":%u,\"failures\":%u,\"state\":\"%s\"}",
                                  j ? "," : "", json_str(s->spec, spec, sizeof spec), src_live(s, m->stale_ms, t) && !s->odd ? "true" : "false", s->frame, m->w[j],
                                  s->have ? t - s->advanced_ms : -1.0, s->fetches, s->failures,
                                  json_str(s->odd && src_live(s, m->stale_ms, t) ? s->odd_why : s->state, state, sizeof state));
            pthread_mutex_unlock(&s->lock);
        }
        pthread_mutex_unlock(&m->lock);
        n += (size_t)snprintf(text + n, sizeof text - n, "]}\n");
        http_send_text(c, 200, "application/json", text, n, keep, head, NULL);
        return;
    }
    if (r->path_len == 10 && !memcmp(r->path, "/probe.hdr", 10)) { ep_http_error(404, "a merge has no probe: read /lights.json", keep, http_conn_write, c); return; }
    pthread_mutex_lock(&m->lock);
    if (r->path_len == 12 && !memcmp(r->path, "/lights.json", 12) && m->valid) { /* with the points, which the core's JSON has no field for */
        ep_http_resp h;
        memset(&h, 0, sizeof h);
        h.status = 200; h.content_type = "application/json"; h.content_length = m->json_len; h.keep_alive = (uint8_t)keep;
        h.has_frame = 1; h.frame = m->frame; h.time_us = m->time_us;
        h.extra = "Access-Control-Allow-Origin: *\r\n"; /* a light set, as the core serves one: any page may read it */
        if (ep_http_head_write(&h, http_conn_write, c) == EP_OK && !head) http_conn_write(c, (const uint8_t *)m->json, m->json_len);
    } else {
        ep_http_frame hf;
        size_t mark = http_conn_mark(c);
        ep_err e;
        memset(&hf, 0, sizeof hf);
        if (m->valid) {
            hf.lights = &m->ls;
            hf.tree_bin = m->tree_len ? m->tree : NULL; hf.tree_len = m->tree_len;
            hf.frame = m->frame; hf.time_us = m->time_us;
        }
        hf.text = scratch; hf.text_cap = sizeof scratch;
        e = ep_http_data(r, &hf, keep, http_conn_write, c);
        if (e == EP_E_EMPTY) ep_http_error(404, "no such resource (/, /lights.json, /lights.csv, /lights.bin, /q2tree.bin, /status.json)", keep, http_conn_write, c);
        else if (e != EP_OK) { http_conn_rollback(c, mark); ep_http_error(500, ep_strerror(e), 0, http_conn_write, c); http_conn_close_after(c); }
    }
    pthread_mutex_unlock(&m->lock);
}

typedef struct { int lfd; mg_served *m; } mg_http;
static void *http_thread(void *arg)
{
    mg_http *h = arg;
    http_run(h->lfd, &mg_stop, mg_handle, h->m);
    return NULL;
}

static uint64_t wall_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static int parse_list(const char *s, double *v, unsigned max, unsigned *n)
{
    *n = 0;
    while (*s) {
        char *end;
        if (*n == max) return 0;
        v[(*n)++] = strtod(s, &end);
        if (end == s || (*end && *end != ',' && *end != ';') || !isfinite(v[*n - 1])) return 0;
        s = *end ? end + 1 : end;
    }
    return *n > 0;
}

static const char merge_usage[] =
    "merge [--method q2tree|pdf] [-n N] [--weights W1,W2,...|--at X,Y[,Z]] [--positions X,Y,Z;...] [--near]\n"
    "      [--format json|csv] [--nside K] [--source-lights M] [--timeout-ms T] [--truth FILE.hdr]\n"
    "      [--watch [--interval-ms I] [--stale-ms S] [--frames F] [--serve ADDR:PORT]] SOURCE...\n"
    "  SOURCE: a device (http://HOST:PORT) or a file: a compact tree (EPQ2), a light set (EPL1, /lights.bin) or a .hdr probe";

int cmd_merge(int argc, char **argv)
{
    static mg_src src[EP_MAX_CAMERAS];
    static mg_poller pollers[EP_MAX_CAMERAS];
    static mg_served sv;
    mg_opts o;
    mg_near_cfg ncfg;
    double w[EP_MAX_CAMERAS], pos[EP_MAX_CAMERAS][3], at[3] = {0, 0, 0};
    unsigned k = 0, nw = 0, npos = 0, j, frames = 0, i;
    int watch = 0, json = 1, near = 0, have_at = 0, r = 0, placement = EP_PLACE_CENTROID;
    const char *serve_at = NULL, *truth_file = NULL;
    char why[400];
    ep_image truth = {0};
    mg_http hth = {-1, NULL};
    pthread_t ht;
    memset(&o, 0, sizeof o);
    o.method = MG_Q2; o.n = 64; o.nside = 64; o.timeout_ms = 1000; o.interval_ms = 200; o.stale_ms = 2000;
    mg_near_defaults(&ncfg);
    for (i = 0; i < (unsigned)argc; i++) {
        const char *a = argv[i], *v = i + 1 < (unsigned)argc ? argv[i + 1] : NULL;
        long x;
        if (!strcmp(a, "--method") && v) {
            if (!strcmp(v, "q2tree")) o.method = MG_Q2; else if (!strcmp(v, "pdf")) o.method = MG_PDF;
            else return fail("--method is q2tree (Algorithm 2) or pdf (Pharr or Hemigon samples), not '%s'", v);
            i++;
        } else if (!strcmp(a, "-n") && v) { if (!parse_count(v, 1, 16384, &x)) return fail("-n is 1 to 16384 lights, not '%s'", v); o.n = (uint32_t)x; i++; }
        else if (!strcmp(a, "--source-lights") && v) { if (!parse_count(v, 1, EP_MAX_LIGHTS, &x)) return fail("--source-lights is 1 to %d, not '%s'", EP_MAX_LIGHTS, v); o.n_source = (uint32_t)x; i++; }
        else if (!strcmp(a, "--nside") && v) { if (!parse_count(v, 1, 1 << EP_HPX_MAX_ORDER, &x) || (x & (x - 1))) return fail("--nside is a power of two to %d, not '%s'", 1 << EP_HPX_MAX_ORDER, v); o.nside = (unsigned)x; i++; }
        else if (!strcmp(a, "--weights") && v) { if (!parse_list(v, w, EP_MAX_CAMERAS, &nw)) return fail("--weights wants up to %d numbers, comma-separated, not '%s'", EP_MAX_CAMERAS, v); i++; }
        else if (!strcmp(a, "--at") && v) {
            unsigned n;
            if (!parse_list(v, at, 3, &n) || n < 2) return fail("--at wants X,Y or X,Y,Z in metres, not '%s'", v);
            have_at = 1; i++;
        } else if (!strcmp(a, "--positions") && v) {
            double flat[3 * EP_MAX_CAMERAS];
            unsigned n;
            if (!parse_list(v, flat, 3 * EP_MAX_CAMERAS, &n) || n % 3) return fail("--positions wants X,Y,Z;X,Y,Z;... in metres, one per source, not '%s'", v);
            for (j = 0; j < n / 3; j++) { pos[j][0] = flat[3 * j]; pos[j][1] = flat[3 * j + 1]; pos[j][2] = flat[3 * j + 2]; }
            npos = n / 3; i++;
        } else if (!strcmp(a, "--near")) near = 1;
        else if (!strcmp(a, "--placement") && v) {
            if (!strcmp(v, "centroid")) placement = EP_PLACE_CENTROID; else if (!strcmp(v, "centre")) placement = EP_PLACE_CENTRE;
            else return fail("--placement is centroid or centre, not '%s'", v);
            i++;
        } else if (!strcmp(a, "--format") && v) {
            if (!strcmp(v, "json")) json = 1; else if (!strcmp(v, "csv")) json = 0; else return fail("--format is json or csv, not '%s'", v);
            i++;
        } else if (!strcmp(a, "--timeout-ms") && v) { if (!parse_count(v, 10, 60000, &x)) return fail("--timeout-ms is 10 to 60000, not '%s'", v); o.timeout_ms = (int)x; i++; }
        else if (!strcmp(a, "--interval-ms") && v) { if (!parse_count(v, 10, 60000, &x)) return fail("--interval-ms is 10 to 60000, not '%s'", v); o.interval_ms = (int)x; i++; }
        else if (!strcmp(a, "--stale-ms") && v) { if (!parse_count(v, 50, 600000, &x)) return fail("--stale-ms is 50 to 600000, not '%s'", v); o.stale_ms = (int)x; i++; }
        else if (!strcmp(a, "--frames") && v) { if (!parse_count(v, 1, 1000000000L, &x)) return fail("--frames is a positive count, not '%s'", v); frames = (unsigned)x; i++; }
        else if (!strcmp(a, "--serve") && v) { serve_at = v; i++; }
        else if (!strcmp(a, "--truth") && v) { truth_file = v; i++; }
        else if (!strcmp(a, "--watch")) watch = 1;
        else if (a[0] == '-' && a[1]) return fail("merge: unknown option '%s'\nusage: envprobe %s", a, merge_usage);
        else {
            if (k == EP_MAX_CAMERAS) return fail("merge: at most %d sources (EP_MAX_CAMERAS)", EP_MAX_CAMERAS);
            src[k++].spec = a;
        }
    }
    if (!k) return fail("merge: no sources\nusage: envprobe %s", merge_usage);
    if (!o.n_source) o.n_source = 4 * o.n; /* .hdr sources: trees deep enough for the merge to be exact (tests/merge.c) */
    if (nw && nw != k) return fail("--weights gives %u weights for %u sources", nw, k);
    for (j = 0; j < nw; j++) if (!(w[j] >= 0)) return fail("--weights are 0 or more (0 leaves a source out), not %g", w[j]);
    if (nw) { double sum = 0; for (j = 0; j < nw; j++) sum += w[j]; if (!(sum > 0)) return fail("--weights are all 0: at least one source must count"); }
    if (nw && have_at) return fail("--weights and --at both set the weights: give one");
    if (npos && npos != k) return fail("--positions gives %u positions for %u sources", npos, k);
    if (!npos && (near || have_at)) {
        if (k != 4) return fail("--near and --at need --positions for %u sources (the default is for 4: the corners of a 1 m square)", k);
        for (j = 0; j < 4; j++) { pos[j][0] = (j & 1) ? 0.5 : -0.5; pos[j][1] = (j & 2) ? 0.5 : -0.5; pos[j][2] = 0; }
        npos = 4;
    }
    if (near && o.method != MG_Q2) return fail("--near triangulates sources from the cameras' trees: it needs --method q2tree");
    if (have_at) mg_weights_at((const double (*)[3])pos, k, at, w);
    else if (!nw) for (j = 0; j < k; j++) w[j] = 1;
    if (serve_at && !watch) return fail("--serve is for --watch");
    if (truth_file && load_hdr(truth_file, &truth)) return 1;
    /* the sources: files are read once; devices are polled */
    for (j = 0; j < k; j++) {
        mg_src *s = &src[j];
        pthread_mutex_init(&s->lock, NULL);
        snprintf(s->state, sizeof s->state, "not read yet");
        if (!strncmp(s->spec, "http://", 7)) {
            const char *hp = s->spec + 7;
            size_t hl = strcspn(hp, "/");
            char at_s[96];
            if (hl >= sizeof s->host || (hp[hl] && strcmp(hp + hl, "/"))) return fail("%s: a device is http://HOST:PORT (an IPv4 address), with no path", s->spec);
            memcpy(s->host, hp, hl); s->host[hl] = 0;
            snprintf(at_s, sizeof at_s, "%s", s->host);
            if (!http_parse_listen(at_s, &s->addr)) return fail("%s: a device is http://HOST:PORT with an IPv4 address, such as http://127.0.0.1:8081", s->spec);
            s->url = 1;
        } else {
            size_t len;
            uint8_t *b = slurp(s->spec, &len);
            if (!b) return fail("%s: %s", s->spec, strerror(errno));
            if (src_take(s, &o, b, len, why, sizeof why)) { free(b); return fail("%s: %s", s->spec, why); }
            free(b);
            s->have = 1; s->advanced_ms = s->last_ok_ms = now_ms();
            snprintf(s->state, sizeof s->state, "a file");
        }
    }
    sv.ls.cap = ep_q2_count(o.n) + 2 + MG_MAX_POINTS;
    if (o.method == MG_PDF) sv.ls.cap = EP_MAX_LIGHTS + MG_MAX_POINTS;
    sv.ls.light = malloc(sizeof *sv.ls.light * sv.ls.cap);
    sv.json = malloc(1u << 22);
    sv.src = src; sv.k = k; sv.w = w; sv.stale_ms = o.stale_ms; sv.method = o.method;
    pthread_mutex_init(&sv.lock, NULL);
    http_signals(mg_on_signal);
    mg_stop = 0;
    if (!watch) { /* once: every device read once, all must answer */
        for (j = 0; j < k; j++)
            if (src[j].url && src_poll(&src[j], &o)) return fail("%s: %s", src[j].spec, src[j].state);
    } else {
        for (j = 0; j < k; j++)
            if (src[j].url) {
                pollers[j].s = &src[j]; pollers[j].o = &o;
                if (pthread_create(&src[j].thread, NULL, poll_loop, &pollers[j])) return fail("cannot start a polling thread");
            }
        if (serve_at) {
            struct sockaddr_in addr;
            char ip[32];
            if ((hth.lfd = http_listen(serve_at, &addr, why, sizeof why)) < 0) { mg_stop = 1; r = fail("--serve: %s", why); goto done; }
            hth.m = &sv;
            if (pthread_create(&ht, NULL, http_thread, &hth)) { mg_stop = 1; close(hth.lfd); hth.lfd = -1; r = fail("cannot start the HTTP thread"); goto done; }
            inet_ntop(AF_INET, &addr.sin_addr, ip, sizeof ip);
            fprintf(stderr, "envprobe merge: serving http://%s:%u/\n", ip, ntohs(addr.sin_port));
        }
    }
    /* merge: once, or every interval from the live sources */
    for (;;) {
        static ep_q2compact trees[EP_MAX_CAMERAS];
        static const ep_q2compact *tp[EP_MAX_CAMERAS];
        static ep_lightset sets[EP_MAX_CAMERAS];
        static const ep_lightset *sp[EP_MAX_CAMERAS];
        double wl[EP_MAX_CAMERAS], pl[EP_MAX_CAMERAS][3], t0 = now_ms(), t = now_ms();
        mg_point pts[MG_MAX_POINTS];
        unsigned live = 0, np = 0, at_src[EP_MAX_CAMERAS];
        ep_q2compact merged;
        ep_q2merge_info info;
        int bad = 0;
        memset(&merged, 0, sizeof merged);
        for (j = 0; j < k; j++) { /* a copy of each live source's data: the pollers go on meanwhile */
            mg_src *s = &src[j];
            pthread_mutex_lock(&s->lock);
            if (src_live(s, o.stale_ms, t) && w[j] > 0) {
                if (o.method == MG_Q2) {
                    if (trees[live].cap < s->tree.count) { free(trees[live].leaf); trees[live].cap = s->tree.cap; trees[live].leaf = malloc(sizeof *trees[live].leaf * s->tree.cap); }
                    { ep_q2leaf *keep = trees[live].leaf; uint32_t cap = trees[live].cap; trees[live] = s->tree; trees[live].leaf = keep; trees[live].cap = cap; }
                    memcpy(trees[live].leaf, s->tree.leaf, sizeof *s->tree.leaf * s->tree.count);
                    tp[live] = &trees[live];
                } else {
                    if (sets[live].cap < s->ls.count) { free(sets[live].light); sets[live].cap = s->ls.cap; sets[live].light = malloc(sizeof *sets[live].light * s->ls.cap); }
                    { ep_light *keep = sets[live].light; uint32_t cap = sets[live].cap; sets[live] = s->ls; sets[live].light = keep; sets[live].cap = cap; }
                    memcpy(sets[live].light, s->ls.light, sizeof *s->ls.light * s->ls.count);
                    sp[live] = &sets[live];
                }
                wl[live] = w[j];
                if (npos) memcpy(pl[live], pos[j], sizeof pl[live]);
                at_src[live++] = j;
            }
            pthread_mutex_unlock(&s->lock);
        }
        if (o.method == MG_PDF && live) { /* the sets must agree in count and method: keep those like most, drop the rest and say why */
            unsigned a, b, best = 0, most = 0, kept = 0, count, method;
            for (a = 0; a < live; a++) {
                unsigned like = 0;
                for (b = 0; b < live; b++) like += sets[b].count == sets[a].count && sets[b].method == sets[a].method;
                if (like > most) { most = like; best = a; }
            }
            count = sets[best].count; method = sets[best].method; /* in locals: the slots move below */
            for (a = 0; a < live; a++) {
                mg_src *s = &src[at_src[a]];
                int odd = sets[a].count != count || sets[a].method != method;
                pthread_mutex_lock(&s->lock);
                if (odd && !s->odd) fprintf(stderr, "envprobe merge: %s left out: %u lights of method %u where the others serve %u of method %u\n",
                                            s->spec, sets[a].count, sets[a].method, count, method);
                s->odd = odd;
                if (odd) snprintf(s->odd_why, sizeof s->odd_why, "left out: %u lights of method %u where the others serve %u of method %u (every device must serve the same method and count)",
                                  sets[a].count, sets[a].method, count, method);
                pthread_mutex_unlock(&s->lock);
                if (odd) continue;
                if (kept != a) { /* swapped, not copied: each slot keeps a buffer of its own */
                    ep_lightset tmp = sets[kept];
                    sets[kept] = sets[a]; sets[a] = tmp;
                    wl[kept] = wl[a]; memcpy(pl[kept], pl[a], sizeof pl[kept]); at_src[kept] = at_src[a];
                }
                sp[kept] = &sets[kept];
                kept++;
            }
            live = kept;
        }
        pthread_mutex_lock(&sv.lock);
        sv.live = live; /* what the status says, merged or not */
        pthread_mutex_unlock(&sv.lock);
        if (live) {
            ep_lightset ls = sv.ls;
            if (near && live >= 2) np = mg_near(trees, (const double (*)[3])pl, live, &ncfg, pts);
            if (o.method == MG_Q2) {
                merged.cap = ep_q2_merge_nodes(tp, live) + 12;
                merged.leaf = malloc(sizeof *merged.leaf * merged.cap);
                bad = mg_merge_q2(tp, wl, live, o.n, (uint8_t)placement, &ls, &merged, &info);
            } else {
                uint32_t wq[EP_MAX_CAMERAS];
                ep_err e;
                weights_q16(wl, live, wq);
                ls.cap = sv.ls.cap - MG_MAX_POINTS;
                e = ep_lights_merge(sp, wq, live, &ls);
                ls.cap = sv.ls.cap;
                if (e != EP_OK) bad = fail("merge: %s (every device must serve the same method and count)", ep_strerror(e));
            }
            if (!bad) {
                size_t jl;
                pthread_mutex_lock(&sv.lock);
                sv.ls = ls;
                sv.ls.frame = sv.frame = sv.merges;
                sv.ls.time_us = sv.time_us = wall_us();
                jl = mg_json(&sv.ls, pts, np, sv.json, 1u << 22);
                sv.json_len = jl;
                mg_points_as_lights(pts, np, at, &sv.ls); /* the other forms carry them as lights for the target */
                sv.tree_len = 0;
                if (o.method == MG_Q2) ep_q2c_write_frame(&merged, sv.frame, sv.time_us, grow_tree, &sv);
                sv.valid = 1;
                sv.merges++;
                sv.live = live;
                pthread_mutex_unlock(&sv.lock);
                if (truth.px) { /* judged against a reference probe at the target, on stderr */
                    ev_light *el = malloc(sizeof *el * (sv.ls.count + 1));
                    ev_result er;
                    if (el && !ev_evaluate(&truth, el, ev_from_lightset(&sv.ls, el), &er))
                        fprintf(stderr, "merge %u: live %u lights %u points %u diffuse %.4f%% occluded %.4f%% power %+.4f%%\n", sv.frame, live,
                                sv.ls.count - np, np, 100 * er.diffuse, 100 * er.occluded, 100 * er.power);
                    free(el);
                }
                if (json) fwrite(sv.json, 1, jl, stdout);
                else {
                    static char csv[1 << 22];
                    size_t cl;
                    if (ep_lights_csv(&sv.ls, csv, sizeof csv, &cl) == EP_OK) fwrite(csv, 1, cl, stdout);
                }
                fflush(stdout);
            }
            free(merged.leaf);
        }
        if (!watch) { if (!live) r = fail("merge: no source has data"); else r = bad; break; }
        if (mg_stop || (frames && sv.merges >= frames)) break;
        {
            double wt = o.interval_ms - (now_ms() - t0);
            if (wt > 0) sleep_for((int)wt);
        }
    }
done:
    mg_stop = 1;
    for (j = 0; j < k; j++) if (src[j].url && watch && src[j].thread) pthread_join(src[j].thread, NULL);
    if (hth.lfd >= 0) { pthread_join(ht, NULL); close(hth.lfd); }
    for (j = 0; j < k; j++) { free(src[j].tree.leaf); free(src[j].tree_spare.leaf); free(src[j].ls.light); free(src[j].ls_spare.light); }
    free(sv.ls.light); free(sv.json); free(sv.tree); free(truth.px);
    return r;
}
