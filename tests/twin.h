/* SPDX-License-Identifier: MIT */
/* Float twins of the core's integer kernels, in double precision, written from the
 * definitions (DESIGN.md) rather than from the integer code. The tests hold each
 * kernel to a stated error against its twin. Host and armhf only. */
#ifndef EP_TWIN_H
#define EP_TWIN_H
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#include "../envprobe.h"

#define TWIN_PI 3.14159265358979323846

static inline double twin_angle(uint32_t a) { return a * (2.0 * TWIN_PI / 4294967296.0); }

static inline double twin_luminance(double r, double g, double b) { return 0.2126 * r + 0.7152 * g + 0.0722 * b; }

static inline double twin_radinv(uint32_t i, unsigned base)
{
    double f = 1.0, r = 0.0;
    while (i) { f /= base; r += f * (i % base); i /= base; }
    return r;
}

static inline double twin_theta_max(uint8_t layout) { return layout == EP_HEMISPHERE ? TWIN_PI / 2 : TWIN_PI; }

/* (cos θ0 − cos θ1) / 2 for row v. */
static inline double twin_row_share(unsigned v, unsigned h, uint8_t layout)
{
    double tm = twin_theta_max(layout);
    return (cos(tm * v / h) - cos(tm * (v + 1) / h)) / 2;
}

static inline double twin_px(const ep_image *im, unsigned u, unsigned v, unsigned c)
{
    return ldexp((double)im->px[((size_t)v * im->w + u) * 3 + c], im->scale_log2);
}

/* ∫ L dω of channel c (c = 3: luminance) over the map, in radiance·sr. */
static inline double twin_power(const ep_image *im, unsigned c)
{
    double sum = 0;
    unsigned u, v;
    for (v = 0; v < im->h; v++) {
        double row = 0;
        for (u = 0; u < im->w; u++)
            row += c < 3 ? twin_px(im, u, v, c) : twin_luminance(twin_px(im, u, v, 0), twin_px(im, u, v, 1), twin_px(im, u, v, 2));
        sum += row * 4 * TWIN_PI * twin_row_share(v, im->h, im->layout) / im->w;
    }
    return sum;
}

/* Resampling by exact overlaps: out[(v*w+u)*3+c] in radiance units. */
static inline void twin_resample(const ep_image *src, unsigned wd, unsigned hd, uint8_t layout, double *out)
{
    double tms = twin_theta_max(src->layout), tmd = twin_theta_max(layout);
    unsigned vd, ud, vs, us, c;
    for (vd = 0; vd < hd; vd++) {
        double a = tmd * vd / hd, b = tmd * (vd + 1) / hd;
        for (ud = 0; ud < wd; ud++) {
            double pa = (double)ud / wd, pb = (double)(ud + 1) / wd, acc[3] = {0, 0, 0}, wsum = 0;
            for (vs = 0; vs < src->h; vs++) {
                double sa = tms * vs / src->h, sb = tms * (vs + 1) / src->h;
                double lo = sa > a ? sa : a, hi = sb < b ? sb : b, band;
                if (hi <= lo) continue;
                band = cos(lo) - cos(hi);
                for (us = 0; us < src->w; us++) {
                    double qa = (double)us / src->w, qb = (double)(us + 1) / src->w;
                    double l = (qb < pb ? qb : pb) - (qa > pa ? qa : pa);
                    if (l <= 0) continue;
                    for (c = 0; c < 3; c++) acc[c] += twin_px(src, us, vs, c) * l * band;
                    wsum += l * band;
                }
            }
            for (c = 0; c < 3; c++) out[((size_t)vd * wd + ud) * 3 + c] = wsum > 0 ? acc[c] / wsum : 0;
        }
    }
}

/* The Pharr sampler in double: continuous inversion of the luminance × solid-angle
 * CDFs at Halton points 0..n-1, base 2 for rows and base 3 for columns. */
typedef struct { double dir[3]; double y; } twin_light;

static inline int twin_find(const double *cdf, unsigned n, double t)
{
    unsigned lo = 0, hi = n - 1;
    while (lo < hi) { unsigned mid = (lo + hi) / 2; if (cdf[mid] > t) hi = mid; else lo = mid + 1; }
    return (int)lo;
}

static inline void twin_pharr(const ep_image *im, unsigned n, twin_light *out)
{
    unsigned w = im->w, h = im->h, u, v, i;
    double *cond = malloc(sizeof(double) * w * h), *marg = malloc(sizeof(double) * h);
    double acc = 0, tm = twin_theta_max(im->layout), total;
    for (v = 0; v < h; v++) {
        double s = 0;
        for (u = 0; u < w; u++) {
            s += twin_luminance(twin_px(im, u, v, 0), twin_px(im, u, v, 1), twin_px(im, u, v, 2));
            cond[v * w + u] = s;
        }
        acc += s * twin_row_share(v, h, im->layout);
        marg[v] = acc;
    }
    total = acc * 4 * TWIN_PI / w; /* ∫ Y dω */
    for (i = 0; i < n; i++) {
        double t = twin_radinv(i, 2) * marg[h - 1], prev, th, ph, t2, rowt;
        int vv = twin_find(marg, h, t), uu;
        double dv, du;
        prev = vv ? marg[vv - 1] : 0;
        dv = (t - prev) / (marg[vv] - prev);
        rowt = cond[vv * w + w - 1];
        t2 = twin_radinv(i, 3) * rowt;
        uu = twin_find(cond + vv * w, w, t2);
        prev = uu ? cond[vv * w + uu - 1] : 0;
        du = (t2 - prev) / (cond[vv * w + uu] - prev);
        th = tm * (vv + dv) / h;
        ph = 2 * TWIN_PI * (uu + du) / w;
        out[i].dir[0] = sin(th) * cos(ph);
        out[i].dir[1] = sin(th) * sin(ph);
        out[i].dir[2] = cos(th);
        out[i].y = total / n;
    }
    free(cond);
    free(marg);
}
/* Hemigon's square in double, from its definition: Shirley and Chiu's concentric map of the
 * square [−1, 1]² to the unit disc, then Lambert's equal-area map of the disc to the hemisphere. */
static inline void twin_hemigon_dir(double a, double b, double d[3])
{
    double r, phi, s;
    if (a == 0 && b == 0) { d[0] = d[1] = 0; d[2] = 1; return; }
    if (fabs(a) > fabs(b)) { r = a; phi = TWIN_PI / 4 * (b / a); }
    else { r = b; phi = TWIN_PI / 2 - TWIN_PI / 4 * (a / b); }
    s = r * sqrt(2 - r * r);
    d[0] = s * cos(phi); d[1] = s * sin(phi); d[2] = 1 - r * r;
}

/* The inverse, for z ≥ 0 (the lower square mirrors z). */
static inline void twin_hemigon_square(const double d[3], double *a, double *b)
{
    double r = sqrt(1 - fabs(d[2])), phi = atan2(d[1], d[0]);
    if (phi < -TWIN_PI / 4) phi += 2 * TWIN_PI; /* into [−π/4, 7π/4) */
    if (phi < TWIN_PI / 4) { *a = r; *b = r * phi / (TWIN_PI / 4); }
    else if (phi < 3 * TWIN_PI / 4) { *a = -r * (phi - TWIN_PI / 2) / (TWIN_PI / 4); *b = r; }
    else if (phi < 5 * TWIN_PI / 4) { *a = -r; *b = -r * (phi - TWIN_PI) / (TWIN_PI / 4); }
    else { *a = r * (phi - 3 * TWIN_PI / 2) / (TWIN_PI / 4); *b = -r; }
}

/* The Hemigon sampler in double: each pixel's L dω splatted into the side x side cells of its
 * square by its centre, the cells' CDFs inverted continuously at Halton points (2, 3). */
static inline void twin_hemigon(const ep_image *im, unsigned side, unsigned n, twin_light *out)
{
    unsigned rows = side * (im->layout == EP_SPHERE ? 2 : 1), w = im->w, h = im->h, u, v, i;
    double *cell = calloc((size_t)rows * side, sizeof(double)), *cond = malloc(sizeof(double) * rows * side), *marg = malloc(sizeof(double) * rows);
    double tm = twin_theta_max(im->layout), acc = 0;
    for (v = 0; v < h; v++)
        for (u = 0; u < w; u++) {
            double th = tm * (v + 0.5) / h, ph = 2 * TWIN_PI * (u + 0.5) / w, d[3] = {sin(th) * cos(ph), sin(th) * sin(ph), cos(th)}, a, b;
            int ca, cb;
            twin_hemigon_square(d, &a, &b);
            ca = (int)floor((a + 1) / 2 * side); cb = (int)floor((b + 1) / 2 * side);
            if (ca >= (int)side) ca = side - 1;
            if (cb >= (int)side) cb = side - 1;
            if (ca < 0) ca = 0;
            if (cb < 0) cb = 0;
            cell[(size_t)(cb + (d[2] < 0 ? side : 0)) * side + ca] +=
                twin_luminance(twin_px(im, u, v, 0), twin_px(im, u, v, 1), twin_px(im, u, v, 2)) * twin_row_share(v, h, im->layout) * 4 * TWIN_PI / w;
        }
    for (v = 0; v < rows; v++) {
        double s = 0;
        for (u = 0; u < side; u++) { s += cell[v * side + u]; cond[v * side + u] = s; }
        acc += s;
        marg[v] = acc;
    }
    for (i = 0; i < n; i++) {
        double t = twin_radinv(i, 2) * acc, prev, dv, du, t2;
        int vv = twin_find(marg, rows, t), uu;
        prev = vv ? marg[vv - 1] : 0;
        dv = (t - prev) / (marg[vv] - prev);
        t2 = twin_radinv(i, 3) * cond[vv * side + side - 1];
        uu = twin_find(cond + vv * side, side, t2);
        prev = uu ? cond[vv * side + uu - 1] : 0;
        du = (t2 - prev) / (cond[vv * side + uu] - prev);
        twin_hemigon_dir(2 * (uu + du) / side - 1, 2 * ((vv % side) + dv) / side - 1, out[i].dir);
        if (vv >= (int)side) out[i].dir[2] = -out[i].dir[2];
        out[i].y = acc / n;
    }
    free(cell); free(cond); free(marg);
}
#endif
