/* SPDX-License-Identifier: MIT */
/* Two peers for make bench, in floating point (host tools):
 *  - median cut (Debevec 2005, "A median cut algorithm for light probe sampling"): the map is
 *    cut, region by region, across its longer side (in angle: a row's width shrinks by sin θ)
 *    where the region's energy halves; a light at each region's energy centroid with its power.
 *    Debevec cuts every region k times for 2^k lights; here the region with the most energy is
 *    cut first, so any count can be asked, and 2^k gives his result where energies balance.
 *  - SH9 irradiance (Ramamoorthi and Hanrahan 2001): the map projected onto nine spherical
 *    harmonics, irradiance from the clamped-cosine convolution. Not lights: accuracy only.
 * Needs port/tools/eval.h. */
#include <math.h>
#include <stdlib.h>

#define PEER_PI 3.14159265358979323846

typedef struct { int x0, y0, x1, y1; double e; } mc_region; /* pixels [x0, x1) x [y0, y1) */

typedef struct {
    int w, h;
    double *sat;  /* (w + 1) x (h + 1) summed-area table of Y·dω */
} mc_map;

static double mc_sum(const mc_map *m, int x0, int y0, int x1, int y1)
{
    size_t W = (size_t)m->w + 1;
    return m->sat[y1 * W + x1] - m->sat[y0 * W + x1] - m->sat[y1 * W + x0] + m->sat[y0 * W + x0];
}

/* Up to n lights into out (n entries); returns the count, or -1 without memory. */
static long median_cut(const ep_image *im, unsigned n, ev_light *out)
{
    int w = im->w, h = im->h, x, y;
    double tm = im->layout == EP_HEMISPHERE ? PEER_PI / 2 : PEER_PI;
    mc_map m;
    mc_region *r = malloc(sizeof *r * (n ? n : 1));
    unsigned nr = 1, i;
    size_t W = (size_t)w + 1;
    m.w = w; m.h = h;
    m.sat = calloc(W * ((size_t)h + 1), sizeof *m.sat);
    if (!r || !m.sat) { free(r); free(m.sat); return -1; }
    for (y = 0; y < h; y++) {
        double dw = 2 * PEER_PI / w * (cos(tm * y / h) - cos(tm * (y + 1) / h)), row = 0;
        for (x = 0; x < w; x++) {
            double c[3] = {ev_px(im, (size_t)y * w + x, 0), ev_px(im, (size_t)y * w + x, 1), ev_px(im, (size_t)y * w + x, 2)};
            row += ev_luminance(c) * dw;
            m.sat[(y + 1) * W + x + 1] = m.sat[y * W + x + 1] + row;
        }
    }
    r[0].x0 = 0; r[0].y0 = 0; r[0].x1 = w; r[0].y1 = h; r[0].e = mc_sum(&m, 0, 0, w, h);
    while (nr < n) {
        unsigned best = nr;
        for (i = 0; i < nr; i++) /* the most energetic region that can still be cut */
            if ((r[i].x1 - r[i].x0 > 1 || r[i].y1 - r[i].y0 > 1) && r[i].e > 0 && (best == nr || r[i].e > r[best].e)) best = i;
        if (best == nr) break;
        {
            mc_region a = r[best], b = a;
            double th = tm * (a.y0 + a.y1) / 2 / h, wide = (a.x1 - a.x0) * sin(th) * 2 / w, tall = (double)(a.y1 - a.y0) / h;
            int lo, hi, cut_x = wide >= tall ? 1 : 0;
            if (a.x1 - a.x0 == 1) cut_x = 0;
            if (a.y1 - a.y0 == 1) cut_x = 1;
            lo = (cut_x ? a.x0 : a.y0) + 1; hi = cut_x ? a.x1 - 1 : a.y1 - 1;
            while (lo < hi) { /* the first cut where the near part holds half the energy */
                int mid = (lo + hi) / 2;
                double e = cut_x ? mc_sum(&m, a.x0, a.y0, mid, a.y1) : mc_sum(&m, a.x0, a.y0, a.x1, mid);
                if (e < a.e / 2) lo = mid + 1; else hi = mid;
            }
            if (cut_x) { a.x1 = lo; b.x0 = lo; } else { a.y1 = lo; b.y0 = lo; }
            a.e = mc_sum(&m, a.x0, a.y0, a.x1, a.y1); b.e = mc_sum(&m, b.x0, b.y0, b.x1, b.y1);
            r[best] = a; r[nr++] = b;
        }
    }
    for (i = 0; i < nr; i++) { /* each region's power and energy centroid */
        double s[3] = {0, 0, 0}, d[3] = {0, 0, 0}, len;
        int c;
        for (y = r[i].y0; y < r[i].y1; y++) {
            double th = tm * (y + 0.5) / h, dw = 2 * PEER_PI / w * (cos(tm * y / h) - cos(tm * (y + 1) / h));
            for (x = r[i].x0; x < r[i].x1; x++) {
                double ph = 2 * PEER_PI * (x + 0.5) / w, px[3], yl;
                for (c = 0; c < 3; c++) { px[c] = ev_px(im, (size_t)y * w + x, c) * dw; s[c] += px[c]; }
                yl = ev_luminance(px);
                d[0] += yl * sin(th) * cos(ph); d[1] += yl * sin(th) * sin(ph); d[2] += yl * cos(th);
            }
        }
        len = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        for (c = 0; c < 3; c++) { out[i].rgb[c] = s[c]; out[i].dir[c] = len > 0 ? d[c] / len : (c == 2); }
    }
    free(r); free(m.sat);
    return (long)nr;
}

/* ---- SH9: luminance projected on the real spherical harmonics up to l = 2 */
typedef struct { double L[9]; } sh9;

static void sh9_basis(const double d[3], double b[9])
{
    double x = d[0], y = d[1], z = d[2];
    b[0] = 0.282095;
    b[1] = 0.488603 * y; b[2] = 0.488603 * z; b[3] = 0.488603 * x;
    b[4] = 1.092548 * x * y; b[5] = 1.092548 * y * z; b[6] = 0.315392 * (3 * z * z - 1);
    b[7] = 1.092548 * x * z; b[8] = 0.546274 * (x * x - y * y);
}

static void sh9_project(const ep_image *im, sh9 *s)
{
    int w = im->w, h = im->h, x, y, k;
    double tm = im->layout == EP_HEMISPHERE ? PEER_PI / 2 : PEER_PI;
    for (k = 0; k < 9; k++) s->L[k] = 0;
    for (y = 0; y < h; y++) {
        double th = tm * (y + 0.5) / h, dw = 2 * PEER_PI / w * (cos(tm * y / h) - cos(tm * (y + 1) / h));
        for (x = 0; x < w; x++) {
            double ph = 2 * PEER_PI * (x + 0.5) / w, d[3] = {sin(th) * cos(ph), sin(th) * sin(ph), cos(th)}, b[9];
            double c[3] = {ev_px(im, (size_t)y * w + x, 0), ev_px(im, (size_t)y * w + x, 1), ev_px(im, (size_t)y * w + x, 2)};
            double yl = ev_luminance(c) * dw;
            sh9_basis(d, b);
            for (k = 0; k < 9; k++) s->L[k] += yl * b[k];
        }
    }
}

/* E(n) = Σ Â_l L_lm Y_lm(n), Â_0 = π, Â_1 = 2π/3, Â_2 = π/4 (the clamped cosine's bands). */
static void sh9_irradiance(void *ctx, const double n[3], double *e)
{
    const sh9 *s = ctx;
    static const double A[9] = {PEER_PI, 2 * PEER_PI / 3, 2 * PEER_PI / 3, 2 * PEER_PI / 3,
                                PEER_PI / 4, PEER_PI / 4, PEER_PI / 4, PEER_PI / 4, PEER_PI / 4};
    double b[9];
    int k;
    sh9_basis(n, b);
    *e = 0;
    for (k = 0; k < 9; k++) *e += A[k] * s->L[k] * b[k];
}
