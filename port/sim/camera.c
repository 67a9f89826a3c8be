/* The simulated fisheye camera (see camera.h). */
#include "camera.h"
#include "scene.h"
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define SIM_PI 3.14159265358979323846

void sim_default(sim_camera *c)
{
    memset(c, 0, sizeof *c);
    c->model = EP_LENS_EQUIDISTANT;
    c->w = 640; c->h = 480;
    c->cx = 319.5; c->cy = 239.5;
    c->fov_deg = 185;
    c->f = 238 / (92.5 * SIM_PI / 180); /* the 185° circle 476 px across */
    c->resp_p = 0.6; c->resp_c = 0.35;
    c->bits = 8;
    c->format = EP_PIX_RGB888;
    c->full_well = 20000; c->read_noise = 4;
    c->nexp = 3;
    c->times[0] = 1; c->times[1] = 1.0 / 8; c->times[2] = 1.0 / 64;
    c->seed = 1;
    c->fps = 30;
}

double sim_response(const sim_camera *c, double x)
{
    double xp;
    if (x <= 0) return 0;
    if (x >= 1) return 1;
    xp = pow(x, c->resp_p);
    return (1 + c->resp_c) * xp / (xp + c->resp_c);
}

/* The map's texel along d: the scene is the map's texels as constant patches, as the truth
 * (ep_resample) and the samplers read it; a bilinear lookup would blur what the truth keeps. */
static void map_at(const float *map, int mw, int mh, const double d[3], double rgb[3])
{
    double th = acos(d[2] > 1 ? 1 : d[2] < -1 ? -1 : d[2]), ph = atan2(d[1], d[0]);
    int u = (int)floor(ph / (2 * SIM_PI) * mw), v = (int)floor(th / SIM_PI * mh), c;
    u = (u % mw + mw) % mw;
    if (v > mh - 1) v = mh - 1;
    if (v < 0) v = 0;
    for (c = 0; c < 3; c++) rgb[c] = map[((size_t)v * mw + u) * 3 + c];
}

void sim_source_at(const sim_source *s, double t, double d[3], double *gain)
{
    double th = s->theta_deg, ph = s->phi_deg, st;
    *gain = 1;
    t -= s->t0;
    switch (s->kind) {
    case SIM_MOVE: ph += 360 * s->rate_hz * t; break;
    case SIM_SWITCH: if ((long)floor(2 * s->rate_hz * t) & 1) *gain = 0; break;
    case SIM_SWING: th += s->amp * sin(2 * SIM_PI * s->rate_hz * t); break;
    case SIM_FLICKER: *gain = 1 + s->amp * sin(2 * SIM_PI * s->rate_hz * t); break;
    default: break;
    }
    th *= SIM_PI / 180; ph *= SIM_PI / 180;
    st = sin(th);
    d[0] = st * cos(ph); d[1] = st * sin(ph); d[2] = cos(th);
}

void sim_radiance(const sim_camera *cam, const float *map, int mw, int mh, const double d[3], double t, double rgb[3])
{
    unsigned i;
    map_at(map, mw, mh, d, rgb);
    for (i = 0; i < cam->nsrc; i++) {
        const sim_source *s = &cam->src[i];
        double sd[3], gain;
        int c;
        sim_source_at(s, t, sd, &gain);
        if (d[0] * sd[0] + d[1] * sd[1] + d[2] * sd[2] >= cos(s->radius_deg * SIM_PI / 180))
            for (c = 0; c < 3; c++) rgb[c] += gain * s->rgb[c];
    }
}

/* The polar angle of the ray through image radius rho, or -1 where the lens sees nothing. */
static double lens_theta(const sim_camera *c, double rho)
{
    double th = -1;
    switch (c->model) {
    case EP_LENS_EQUIDISTANT: th = rho / c->f; break;
    case EP_LENS_EQUISOLID: th = rho / (2 * c->f) <= 1 ? 2 * asin(rho / (2 * c->f)) : -1; break;
    case EP_LENS_KB: { /* solve θ (1 + k1 θ² + ...) = ρ / f by Newton */
        double td = rho / c->f, x = td;
        int i;
        for (i = 0; i < 30; i++) {
            double x2 = x * x, p = 1 + x2 * (c->k[0] + x2 * (c->k[1] + x2 * (c->k[2] + x2 * c->k[3])));
            double dp = 1 + x2 * (3 * c->k[0] + x2 * (5 * c->k[1] + x2 * (7 * c->k[2] + x2 * 9 * c->k[3])));
            x -= (x * p - td) / dp;
        }
        th = x;
        break;
    }
    case EP_LENS_OCAM: {
        double F = c->ocam[0] + rho * (c->ocam[1] + rho * (c->ocam[2] + rho * (c->ocam[3] + rho * c->ocam[4])));
        th = atan2(rho, -F);
        break;
    }
    default: break;
    }
    return th > c->fov_deg * SIM_PI / 360 ? -1 : th;
}

/* Forward model ρ(θ) by bisection over the inverse, for the vignetting's r = ρ / ρ(90°). */
static double lens_rho(const sim_camera *c, double theta)
{
    double lo = 0, hi = 4.0 * (c->w > c->h ? c->w : c->h);
    int i;
    for (i = 0; i < 60; i++) {
        double mid = 0.5 * (lo + hi), t = lens_theta(c, mid);
        if (t >= 0 && t < theta) lo = mid; else hi = mid;
    }
    return 0.5 * (lo + hi);
}

/* The sensor exposure at point (px, py) of the image plane (radiance · vignetting, before time
 * and gain); 0 outside the lens circle. */
static void sensor_point(const sim_camera *c, const float *map, int mw, int mh, double t, double rho90, double px, double py, double out[3])
{
    double dx = px - c->cx, dy = py - c->cy, rho = sqrt(dx * dx + dy * dy);
    double th = lens_theta(c, rho), ph, d[3], r2, vg;
    int ch;
    out[0] = out[1] = out[2] = 0;
    if (th < 0) return;
    ph = atan2(dy, dx) + c->rot_deg * SIM_PI / 180;
    d[0] = sin(th) * cos(ph); d[1] = sin(th) * sin(ph); d[2] = cos(th);
    sim_radiance(c, map, mw, mh, d, t, out);
    r2 = rho * rho / (rho90 * rho90);
    vg = 1 + c->vig[0] * r2 + c->vig[1] * r2 * r2;
    for (ch = 0; ch < 3; ch++) out[ch] *= vg;
}

/* The mean of sensor_point over an n x n grid of points in pixel (x, y); max and min get the
 * points' extreme channel sums. */
static void sensor_grid(const sim_camera *c, const float *map, int mw, int mh, double t, double rho90, int x, int y, int n,
                        double acc[3], double *max, double *min)
{
    int s, ch;
    acc[0] = acc[1] = acc[2] = 0;
    *max = 0; *min = HUGE_VAL;
    for (s = 0; s < n * n; s++) {
        double rgb[3], sum;
        sensor_point(c, map, mw, mh, t, rho90, x - 0.5 + (s % n + 0.5) / n, y - 0.5 + (s / n + 0.5) / n, rgb);
        sum = rgb[0] + rgb[1] + rgb[2];
        if (sum > *max) *max = sum;
        if (sum < *min) *min = sum;
        for (ch = 0; ch < 3; ch++) acc[ch] += rgb[ch] / (n * n);
    }
}

/* Irradiance-like sensor exposure of every pixel: the mean over 4 x 4 points in the pixel, or
 * over 16 x 16 where those points differ by more than 4x (a sun's rim or a hard edge, where
 * the map's texels are squares that 16 points would cover only to within 1/32 of a pixel). */
float *sim_sensor_radiance(const sim_camera *c, const float *map, int mw, int mh, double t)
{
    float *e = calloc((size_t)c->w * c->h * 3, sizeof *e);
    double rho90 = lens_rho(c, SIM_PI / 2);
    int x, y, ch;
    if (!e) return NULL;
    for (y = 0; y < c->h; y++)
        for (x = 0; x < c->w; x++) {
            double acc[3], max, min;
            sensor_grid(c, map, mw, mh, t, rho90, x, y, 4, acc, &max, &min);
            if (max > 4 * min && max > 0) sensor_grid(c, map, mw, mh, t, rho90, x, y, 16, acc, &max, &min);
            for (ch = 0; ch < 3; ch++) e[((size_t)y * c->w + x) * 3 + ch] = (float)acc[ch];
        }
    return e;
}

static int cmp_float(const void *a, const void *b) { float x = *(const float *)a, y = *(const float *)b; return (x > y) - (x < y); }

/* The p-quantile of the sensor's channel values inside the lens circle (p = 1: the peak). */
static double sensor_quantile(const sim_camera *c, const float *e, double p)
{
    size_t i, n = 0, all = (size_t)c->w * c->h * 3;
    float *v = malloc(sizeof *v * all);
    double q;
    if (!v) return 0;
    for (i = 0; i < all; i++) if (e[i] > 0) v[n++] = e[i];
    if (!n) { free(v); return 0; }
    qsort(v, n, sizeof *v, cmp_float);
    q = v[(size_t)(p * (double)(n - 1))];
    free(v);
    return q;
}

void sim_auto_gain(sim_camera *c, const float *map, int mw, int mh, double quantile)
{
    float *e = sim_sensor_radiance(c, map, mw, mh, 0);
    double tmin = c->times[0], peak;
    unsigned k;
    if (!e) { c->gain = 1; return; }
    for (k = 1; k < c->nexp; k++) if (c->times[k] < tmin) tmin = c->times[k];
    peak = sensor_quantile(c, e, quantile);
    free(e);
    c->gain = peak > 0 ? 0.9 / (peak * tmin) : 1;
}

void sim_auto_bracket(sim_camera *c, const float *map, int mw, int mh)
{
    float *e = sim_sensor_radiance(c, map, mw, mh, 0);
    double peak, dark;
    unsigned k;
    if (!e) { c->gain = 1; return; }
    peak = sensor_quantile(c, e, 1);
    dark = sensor_quantile(c, e, 0.02);
    free(e);
    /* the shortest exposure holds the peak at 0.9 of full well; longer ones, 8 times each,
     * until the darkest 2% reach 1/16 of full well in the longest (or EP_MAX_FRAMES) */
    c->nexp = 1;
    c->times[0] = 1.0 / 64;
    c->gain = peak > 0 ? 0.9 / (peak * c->times[0]) : 1;
    while (c->nexp < EP_MAX_FRAMES && c->nexp < 6 /* 8^5: the core fuses up to 65536 : 1 */ &&
           (c->nexp < 3 || dark * c->gain * c->times[c->nexp - 1] < 1.0 / 16)) {
        c->times[c->nexp] = c->times[c->nexp - 1] * 8;
        c->nexp++;
    }
    for (k = 0; k < c->nexp / 2; k++) { double t = c->times[k]; c->times[k] = c->times[c->nexp - 1 - k]; c->times[c->nexp - 1 - k] = t; }
}

void sim_truth_sensor(const sim_camera *c, const float *map, int mw, int mh, double t, int pw, int ph, float *out)
{
    sim_camera flat = *c;
    float *e;
    int u, v, i, j, ch;
    double rot = c->rot_deg * SIM_PI / 180;
    flat.vig[0] = flat.vig[1] = 0; /* the radiance itself, before the lens darkens it */
    e = sim_sensor_radiance(&flat, map, mw, mh, t);
    if (!e) return;
    for (v = 0; v < ph; v++) {
        double rho[4];
        for (i = 0; i < 4; i++) rho[i] = lens_rho(c, (SIM_PI / 2) * (v + (i + 0.5) / 4) / ph);
        for (u = 0; u < pw; u++) {
            double acc[3] = {0, 0, 0}, wsum = 0;
            for (i = 0; i < 4; i++)
                for (j = 0; j < 4; j++) {
                    double th = (SIM_PI / 2) * (v + (i + 0.5) / 4) / ph, a = 2 * SIM_PI * (u + (j + 0.5) / 4) / pw - rot, w = sin(th);
                    double x = c->cx + rho[i] * cos(a), y = c->cy + rho[i] * sin(a), fx, fy;
                    int x0 = (int)floor(x), y0 = (int)floor(y);
                    if (x0 < 0 || y0 < 0 || x0 + 1 >= c->w || y0 + 1 >= c->h) continue;
                    fx = x - x0; fy = y - y0;
                    for (ch = 0; ch < 3; ch++) {
                        const float *p = e + ((size_t)y0 * c->w + x0) * 3 + ch;
                        acc[ch] += w * ((1 - fy) * ((1 - fx) * p[0] + fx * p[3]) + fy * ((1 - fx) * p[(size_t)c->w * 3] + fx * p[(size_t)c->w * 3 + 3]));
                    }
                    wsum += w;
                }
            for (ch = 0; ch < 3; ch++) out[((size_t)v * pw + u) * 3 + ch] = wsum > 0 ? (float)(acc[ch] / wsum) : 0;
        }
    }
    free(e);
}

size_t sim_stride(const sim_camera *c)
{
    switch (c->format) {
    case EP_PIX_RGB888: return (size_t)c->w * 3;
    case EP_PIX_RGB16: return (size_t)c->w * 6;
    default: return (size_t)c->w * 2;
    }
}

/* A deterministic normal deviate: xorshift64* and Box-Muller. */
static double sim_normal(uint64_t *s)
{
    double u1, u2;
    *s ^= *s >> 12; *s ^= *s << 25; *s ^= *s >> 27;
    u1 = ((*s * 2685821657736338717ull) >> 11) * (1.0 / 9007199254740992.0) + 1e-300;
    *s ^= *s >> 12; *s ^= *s << 25; *s ^= *s >> 27;
    u2 = ((*s * 2685821657736338717ull) >> 11) * (1.0 / 9007199254740992.0);
    return sqrt(-2 * log(u1)) * cos(2 * SIM_PI * u2);
}

static int clampi(long v, int hi) { return v < 0 ? 0 : v > hi ? hi : (int)v; }

void sim_burst(const sim_camera *c, const float *map, int mw, int mh, double t, uint8_t *const *frames)
{
    float *e = sim_sensor_radiance(c, map, mw, mh, t);
    if (!e) return;
    sim_expose(c, e, t, frames);
    free(e);
}

void sim_expose(const sim_camera *c, const float *e, double t, uint8_t *const *frames)
{
    size_t stride = sim_stride(c);
    int zmax = (1 << c->bits) - 1;
    unsigned k;
    for (k = 0; k < c->nexp; k++) {
        uint64_t rng = 0x9E3779B97F4A7C15ull * (c->seed * 16 + k + 1) + (uint64_t)(t * 1000);
        int x, y;
        for (y = 0; y < c->h; y++) {
            uint8_t *row = frames[k] + (size_t)y * stride;
            for (x = 0; x < c->w; x++) {
                int z[3], ch;
                for (ch = 0; ch < 3; ch++) {
                    double xe = e[((size_t)y * c->w + x) * 3 + ch] * c->times[k] * c->gain;
                    if (c->full_well > 0) { /* Poisson (as a normal of its variance) plus read noise, in electrons */
                        double el = xe * c->full_well;
                        if (el > 4 * c->full_well) el = 4 * c->full_well;
                        el += sqrt(el > 0 ? el : 0) * sim_normal(&rng) + c->read_noise * sim_normal(&rng);
                        xe = el / c->full_well;
                    }
                    z[ch] = clampi(lround(sim_response(c, xe) * zmax), zmax);
                }
                switch (c->format) {
                case EP_PIX_RGB888: row[3 * x] = (uint8_t)z[0]; row[3 * x + 1] = (uint8_t)z[1]; row[3 * x + 2] = (uint8_t)z[2]; break;
                case EP_PIX_RGB16:
                    for (ch = 0; ch < 3; ch++) { row[6 * x + 2 * ch] = (uint8_t)(z[ch] & 255); row[6 * x + 2 * ch + 1] = (uint8_t)(z[ch] >> 8); }
                    break;
                case EP_PIX_RGB565: {
                    unsigned p = (unsigned)((z[0] * 31 + 127) / 255) << 11 | (unsigned)((z[1] * 63 + 127) / 255) << 5 | (unsigned)((z[2] * 31 + 127) / 255);
                    row[2 * x] = (uint8_t)(p & 255); row[2 * x + 1] = (uint8_t)(p >> 8);
                    break;
                }
                default: { /* YUYV / UYVY, BT.601 full range; chroma from the pair's mean */
                    int yy = clampi(lround(0.299 * z[0] + 0.587 * z[1] + 0.114 * z[2]), 255);
                    uint8_t *q = row + 4 * (x >> 1);
                    int yo = c->format == EP_PIX_YUYV ? (x & 1) * 2 : 1 + (x & 1) * 2;
                    q[yo] = (uint8_t)yy;
                    {
                        int u = clampi(lround(128 + (-0.168736 * z[0] - 0.331264 * z[1] + 0.5 * z[2])), 255);
                        int v = clampi(lround(128 + (0.5 * z[0] - 0.418688 * z[1] - 0.081312 * z[2])), 255);
                        int uo = c->format == EP_PIX_YUYV ? 1 : 0, vo = c->format == EP_PIX_YUYV ? 3 : 2;
                        if (!(x & 1)) { q[uo] = (uint8_t)u; q[vo] = (uint8_t)v; }
                        else { q[uo] = (uint8_t)((q[uo] + u + 1) / 2); q[vo] = (uint8_t)((q[vo] + v + 1) / 2); }
                    }
                    break;
                }
                }
            }
        }
    }
}

void sim_truth(const sim_camera *c, const float *map, int mw, int mh, double t, int pw, int ph, float *out)
{
    ep_image src, dst;
    size_t i, n = (size_t)mw * mh;
    int u, v, j, ch;
    unsigned s;
    /* the map's part exactly: the core's area-weighted resampler (energy-conserving) */
    src.px = malloc(n * 3 * sizeof *src.px);
    dst.px = malloc((size_t)pw * ph * 3 * sizeof *dst.px);
    if (!src.px || !dst.px) { free(src.px); free(dst.px); return; }
    ep_image_init(&src, src.px, n, (uint16_t)mw, (uint16_t)mh, EP_SPHERE);
    scene_store(&src, map);
    ep_image_init(&dst, dst.px, (size_t)pw * ph, (uint16_t)pw, (uint16_t)ph, EP_HEMISPHERE);
    ep_resample(&src, &dst);
    for (i = 0; i < (size_t)pw * ph * 3; i++) out[i] = (float)ldexp(dst.px[i], dst.scale_log2);
    free(src.px); free(dst.px);
    if (!c->nsrc) return;
    /* the sources on top, 8 x 8 points a pixel weighted by solid angle */
    for (v = 0; v < ph; v++)
        for (u = 0; u < pw; u++) {
            double acc[3] = {0, 0, 0}, wsum = 0;
            for (j = 0; j < 64; j++) {
                double th = (SIM_PI / 2) * (v + (j / 8 + 0.5) / 8) / ph, phi = 2 * SIM_PI * (u + (j % 8 + 0.5) / 8) / pw;
                double d[3], w = sin(th);
                sim_camera only = *c;
                d[0] = sin(th) * cos(phi); d[1] = sin(th) * sin(phi); d[2] = cos(th);
                for (s = 0; s < c->nsrc; s++) { /* the sources' radiance alone: on a black map */
                    double rgb[3];
                    static const float black[3] = {0, 0, 0};
                    only.nsrc = 1; only.src[0] = c->src[s];
                    sim_radiance(&only, black, 1, 1, d, t, rgb);
                    for (ch = 0; ch < 3; ch++) acc[ch] += w * rgb[ch];
                }
                wsum += w;
            }
            for (ch = 0; ch < 3; ch++) out[((size_t)v * pw + u) * 3 + ch] += (float)(acc[ch] / wsum);
        }
}

size_t sim_calib_text(const sim_camera *c, char *buf, size_t cap, int with_response)
{
    static const char *const names[] = {"equidistant", "equisolid", "kannala-brandt", "ocam"};
    size_t n = 0;
    int z, zmax = (1 << c->bits) - 1;
#define PUT(...) do { int r_ = snprintf(buf + n, n < cap ? cap - n : 0, __VA_ARGS__); if (r_ < 0) return 0; n += (size_t)r_; } while (0)
    PUT("# envprobe calibration, written by the simulated camera\n");
    PUT("model %s\nsize %d %d\ncentre %.6f %.6f\n", names[c->model & 3], c->w, c->h, c->cx, c->cy);
    if (c->model != EP_LENS_OCAM) PUT("focal %.6f\n", c->f);
    if (c->model == EP_LENS_KB) PUT("kb %.8g %.8g %.8g %.8g\n", c->k[0], c->k[1], c->k[2], c->k[3]);
    if (c->model == EP_LENS_OCAM) PUT("ocam %.10g %.10g %.10g %.10g %.10g\n", c->ocam[0], c->ocam[1], c->ocam[2], c->ocam[3], c->ocam[4]);
    PUT("fov %.6f\nrotation %.6f\nscale %.9g\n", c->fov_deg, c->rot_deg, c->gain > 0 ? 1 / c->gain : 1);
    if (c->vig[0] != 0 || c->vig[1] != 0) PUT("vignetting %.8g %.8g\n", c->vig[0], c->vig[1]);
    if (with_response) {
        PUT("bits %d\nresponse", c->bits);
        for (z = 0; z <= zmax; z++) {
            /* the inverse response: the exposure that gives code z (bisection on the curve) */
            double lo = 0, hi = 1, target = (double)z / zmax;
            int i;
            for (i = 0; i < 50; i++) { double mid = 0.5 * (lo + hi); if (sim_response(c, mid) < target) lo = mid; else hi = mid; }
            PUT("%s%.7f", z % 8 ? " " : "\n", z == zmax ? 1.0 : 0.5 * (lo + hi));
        }
        PUT("\n");
    }
#undef PUT
    return n < cap ? n : 0;
}
