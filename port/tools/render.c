/* SPDX-License-Identifier: MIT */
/* envprobe render: a preview of a light set, beside a Monte Carlo reference from the full map
 * (a host tool; floats). The scene: a unit sphere and an implicit torus resting on an infinite
 * diffuse ground (z = -1, +Z up as everywhere), albedo 0.7, seen from a fixed camera. With
 * lights, a point's irradiance is Σ P_i max(0, n·d_i) V_i, with hard shadows (V_i by a shadow
 * ray); the reference integrates L(ω) V(ω) max(0, n·ω) over the map, half its samples by the
 * cosine and half by the map's luminance, combined by multiple importance sampling.
 * Both share one exposure (the reference's), Reinhard tone mapping and sRGB-like gamma, and the
 * error is the relative RMS of the two linear images over the objects and the ground (not the
 * background, which shows the map in both). */
#include "tools.h"
#include "eval.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define R_PI 3.14159265358979323846
#define ALBEDO 0.7

typedef struct { double x, y, z; } v3;
static v3 v(double x, double y, double z) { v3 r = {x, y, z}; return r; }
static v3 add(v3 a, v3 b) { return v(a.x + b.x, a.y + b.y, a.z + b.z); }
static v3 sub(v3 a, v3 b) { return v(a.x - b.x, a.y - b.y, a.z - b.z); }
static v3 mul(v3 a, double s) { return v(a.x * s, a.y * s, a.z * s); }
static double dotv(v3 a, v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static v3 norm(v3 a) { double l = sqrt(dotv(a, a)); return l > 0 ? mul(a, 1 / l) : a; }
static v3 cross(v3 a, v3 b) { return v(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x); }

static const v3 torus_c = {2.1, 0.9, -0.75};
#define TORUS_R 0.55
#define TORUS_r 0.25

static double torus_sdf(v3 p)
{
    v3 q = sub(p, torus_c);
    double a = sqrt(q.x * q.x + q.y * q.y) - TORUS_R;
    return sqrt(a * a + q.z * q.z) - TORUS_r;
}

/* The nearest hit along o + t d (t > eps): 0 none, 1 sphere, 2 torus, 3 ground; *t and *n set. */
static int trace(v3 o, v3 d, double tmax, double *t_out, v3 *n_out)
{
    double best = tmax, b, c, disc;
    int what = 0;
    /* the unit sphere at the origin */
    b = dotv(o, d); c = dotv(o, o) - 1; disc = b * b - c;
    if (disc > 0) {
        double t = -b - sqrt(disc);
        if (t < 1e-6) t = -b + sqrt(disc);
        if (t > 1e-6 && t < best) { best = t; what = 1; *n_out = norm(add(o, mul(d, t))); }
    }
    /* the ground */
    if (d.z < 0) {
        double t = (-1 - o.z) / d.z;
        if (t > 1e-6 && t < best) { best = t; what = 3; *n_out = v(0, 0, 1); }
    }
    /* the torus, by sphere tracing inside its bounding sphere */
    {
        v3 oc = sub(o, torus_c);
        double br = TORUS_R + TORUS_r + 0.01, bb = dotv(oc, d), cc = dotv(oc, oc) - br * br, dd = bb * bb - cc;
        if (dd > 0) {
            double t = -bb - sqrt(dd), t1 = -bb + sqrt(dd);
            int i;
            if (t < 1e-6) t = 1e-6;
            for (i = 0; i < 128 && t < t1 && t < best; i++) {
                double s = torus_sdf(add(o, mul(d, t)));
                if (s < 1e-5) {
                    v3 p = add(o, mul(d, t)), e1 = v(1e-5, 0, 0), e2 = v(0, 1e-5, 0), e3 = v(0, 0, 1e-5);
                    best = t; what = 2;
                    *n_out = norm(v(torus_sdf(add(p, e1)) - torus_sdf(sub(p, e1)), torus_sdf(add(p, e2)) - torus_sdf(sub(p, e2)),
                                    torus_sdf(add(p, e3)) - torus_sdf(sub(p, e3))));
                    break;
                }
                t += s;
            }
        }
    }
    *t_out = best;
    return what;
}

static int occluded(v3 p, v3 d)
{
    double t;
    v3 n;
    if (d.z <= 0) return 1; /* the infinite ground blocks everything below the horizon */
    return trace(p, d, 1e30, &t, &n) != 0;
}

/* Radiance of the map along d (luminance-weighted rgb, the map's layout). */
static void map_radiance(const ep_image *im, v3 d, double rgb[3])
{
    double th = acos(d.z > 1 ? 1 : d.z < -1 ? -1 : d.z), ph = atan2(d.y, d.x), tm = im->layout == EP_HEMISPHERE ? R_PI / 2 : R_PI;
    int u, vv, c;
    if (ph < 0) ph += 2 * R_PI;
    if (th >= tm) { rgb[0] = rgb[1] = rgb[2] = 0; return; }
    u = (int)(ph / (2 * R_PI) * im->w); vv = (int)(th / tm * im->h);
    if (u >= im->w) u = im->w - 1;
    if (vv >= im->h) vv = im->h - 1;
    for (c = 0; c < 3; c++) rgb[c] = ev_px(im, (size_t)vv * im->w + u, c);
}

static void map_radiance_px(const ep_image *im, size_t i, double rgb[3])
{
    int c;
    for (c = 0; c < 3; c++) rgb[c] = ev_px(im, i, c);
}

/* The map's luminance CDF for the reference's light samples: rows by Y·dω, pixels within a row. */
typedef struct { const ep_image *im; double *row, *col, total, tm; } map_cdf;

static int cdf_build(map_cdf *m, const ep_image *im)
{
    int w = im->w, h = im->h, x, y;
    m->im = im; m->tm = im->layout == EP_HEMISPHERE ? R_PI / 2 : R_PI;
    m->row = malloc(sizeof *m->row * (h + 1)); m->col = malloc(sizeof *m->col * (size_t)h * (w + 1));
    if (!m->row || !m->col) { free(m->row); free(m->col); return -1; }
    m->row[0] = 0;
    for (y = 0; y < h; y++) {
        double dw = 2 * R_PI / w * (cos(m->tm * y / h) - cos(m->tm * (y + 1) / h)), *c = m->col + (size_t)y * (w + 1);
        c[0] = 0;
        for (x = 0; x < w; x++) { double px[3]; map_radiance_px(im, (size_t)y * w + x, px); c[x + 1] = c[x] + ev_luminance(px) * dw; }
        m->row[y + 1] = m->row[y] + c[w];
    }
    m->total = m->row[h];
    return 0;
}

static int search(const double *c, int n, double u) /* the first i with c[i + 1] > u */
{
    int lo = 0, hi = n - 1;
    while (lo < hi) { int mid = (lo + hi) / 2; if (c[mid + 1] > u) hi = mid; else lo = mid + 1; }
    return lo;
}

/* A direction drawn in proportion to Y dω (uniform in solid angle within its pixel). */
static v3 cdf_sample(const map_cdf *m, double u1, double u2, double u3, double u4)
{
    int w = m->im->w, h = m->im->h, y = search(m->row, h, u1 * m->total), x;
    const double *c = m->col + (size_t)y * (w + 1);
    double ct, st, ph;
    x = search(c, w, u2 * c[w]);
    ct = cos(m->tm * y / h) + u3 * (cos(m->tm * (y + 1) / h) - cos(m->tm * y / h));
    st = sqrt(1 - ct * ct > 0 ? 1 - ct * ct : 0);
    ph = 2 * R_PI * (x + u4) / w;
    return v(st * cos(ph), st * sin(ph), ct);
}

/* The light strategy's density at d, per steradian: Y(d) / total. */
static double cdf_pdf(const map_cdf *m, v3 d)
{
    double rgb[3];
    map_radiance(m->im, d, rgb);
    return m->total > 0 ? ev_luminance(rgb) / m->total : 0;
}

static uint64_t rng_next(uint64_t *s) { *s ^= *s << 13; *s ^= *s >> 7; *s ^= *s << 17; return *s; }
static double rng01(uint64_t *s) { return (rng_next(s) >> 11) * (1.0 / 9007199254740992.0); }

/* Renders w x h linear rgb: with lights (n of them), or the reference from the map (samples a pixel). */
static void render(int w, int h, const ev_light *l, size_t n, const ep_image *map, const map_cdf *cdf, int samples, float *out, uint8_t *hit)
{
    v3 eye = v(-2.2, -5.5, 1.4), at = v(0.9, 0.3, -0.4), fw = norm(sub(at, eye)), rt = norm(cross(fw, v(0, 0, 1))), up = cross(rt, fw);
    double fov = tan(40 * R_PI / 180 / 2);
    int x, y;
    for (y = 0; y < h; y++)
        for (x = 0; x < w; x++) {
            double sx = (2 * (x + 0.5) / w - 1) * fov * w / h, sy = (1 - 2 * (y + 0.5) / h) * fov, t, e[3] = {0, 0, 0};
            v3 d = norm(add(fw, add(mul(rt, sx), mul(up, sy)))), nrm;
            int what = trace(eye, d, 1e30, &t, &nrm), c;
            float *o = out + ((size_t)y * w + x) * 3;
            hit[(size_t)y * w + x] = what != 0;
            if (!what) { /* the background: the map itself where there is one */
                double rgb[3] = {0.02, 0.02, 0.025};
                if (map) map_radiance(map, d, rgb);
                for (c = 0; c < 3; c++) o[c] = (float)rgb[c];
                continue;
            }
            {
                v3 p = add(add(eye, mul(d, t)), mul(nrm, 1e-4));
                if (l) {
                    size_t k;
                    for (k = 0; k < n; k++) {
                        v3 ld = v(l[k].dir[0], l[k].dir[1], l[k].dir[2]);
                        double cs = dotv(nrm, ld);
                        if (cs <= 0 || occluded(p, ld)) continue;
                        for (c = 0; c < 3; c++) e[c] += l[k].rgb[c] * cs;
                    }
                } else { /* half the samples by the cosine, half by the map's luminance, weighed by both densities (MIS, balance heuristic) */
                    uint64_t s = 0x9E3779B97F4A7C15ull ^ ((uint64_t)(y * w + x + 1) * 0xD1B54A32D192ED03ull);
                    v3 tx = fabs(nrm.x) < 0.9 ? norm(cross(nrm, v(1, 0, 0))) : norm(cross(nrm, v(0, 1, 0))), ty = cross(nrm, tx);
                    int k;
                    for (k = 0; k < samples; k++) {
                        double u1 = rng01(&s), u2 = rng01(&s), rgb[3], cs, pdf;
                        v3 sd;
                        if (k & 1) sd = cdf_sample(cdf, u1, u2, rng01(&s), rng01(&s));
                        else { double r = sqrt(u1), a = 2 * R_PI * u2; sd = norm(add(add(mul(tx, r * cos(a)), mul(ty, r * sin(a))), mul(nrm, sqrt(1 - u1)))); }
                        cs = dotv(nrm, sd);
                        if (cs <= 0 || occluded(p, sd)) continue;
                        pdf = 0.5 * cs / R_PI + 0.5 * cdf_pdf(cdf, sd);
                        if (pdf <= 0) continue;
                        map_radiance(map, sd, rgb);
                        for (c = 0; c < 3; c++) e[c] += rgb[c] * cs / pdf;
                    }
                    for (c = 0; c < 3; c++) e[c] /= samples;
                }
                for (c = 0; c < 3; c++) o[c] = (float)(ALBEDO / R_PI * e[c]);
            }
        }
}

static void tonemap(const float *lin, int w, int h, double key, uint8_t *rgb8)
{
    size_t i;
    for (i = 0; i < (size_t)w * h * 3; i++) {
        double x = lin[i] * key, t = x / (1 + x);
        rgb8[i] = (uint8_t)(255 * pow(t, 1 / 2.2) + 0.5);
    }
}

int cmd_render(int argc, char **argv)
{
    const char *lights_path = NULL, *hdr = NULL, *out = NULL, *cache = NULL;
    int w = 320, h = 240, samples = 256, i;
    ev_light *l = NULL;
    long n = 0;
    ep_image im = {0};
    float *a, *b = NULL;
    uint8_t *png, *hit;
    double key, err = -1;
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--lights") && i + 1 < argc) lights_path = argv[++i];
        else if (!strcmp(argv[i], "--hdr") && i + 1 < argc) hdr = argv[++i];
        else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else if (!strcmp(argv[i], "--reference-cache") && i + 1 < argc) cache = argv[++i];
        else if (!strcmp(argv[i], "--samples") && i + 1 < argc) { long s; if (!parse_count(argv[++i], 1, 65536, &s)) return fail("--samples is 1 to 65536"); samples = (int)s; }
        else if (!strcmp(argv[i], "--size") && i + 1 < argc) {
            if (sscanf(argv[++i], "%dx%d", &w, &h) != 2 || w < 16 || h < 16 || w > 4096 || h > 4096) return fail("--size wants WxH, 16 to 4096");
        } else return fail("render: unknown option '%s' (render --lights L.csv [--hdr FILE] [--size WxH] [--samples N] [--reference-cache F] -o out.png)", argv[i]);
    }
    if (!lights_path || !out) return fail("render needs --lights L.csv and -o out.png");
    {
        size_t len;
        char why[200];
        uint8_t *text = slurp(lights_path, &len);
        if (!text) return fail("%s: cannot read", lights_path);
        n = ev_parse_csv((const char *)text, len, &l, why, sizeof why);
        free(text);
        if (n < 0) return fail("%s: %s", lights_path, why);
    }
    if (hdr && load_hdr(hdr, &im)) { free(l); return 1; }
    a = malloc(sizeof *a * (size_t)w * h * 3);
    if (hdr) b = malloc(sizeof *b * (size_t)w * h * 3);
    png = malloc((size_t)(hdr ? 2 * w : w) * h * 3);
    hit = malloc((size_t)w * h);
    if (!a || (hdr && !b) || !png || !hit) { free(a); free(b); free(png); free(hit); free(l); free(im.px); return fail("out of memory"); }
    fprintf(stderr, "envprobe render: %ld lights%s, %dx%d\n", n, hdr ? ", and the Monte Carlo reference from the map" : "", w, h);
    render(w, h, l, (size_t)n, hdr ? &im : NULL, NULL, samples, a, hit);
    if (hdr) { /* the reference, or the one cached for this map (by its content), size and sample count */
        uint64_t key3[4];
        size_t len = 0, want = sizeof *b * (size_t)w * h * 3 + sizeof key3, k;
        uint8_t *c = cache ? slurp(cache, &len) : NULL;
        key3[0] = (uint64_t)w << 32 | (uint32_t)h; key3[1] = (uint64_t)samples;
        key3[2] = 14695981039346656037ull; key3[3] = (uint64_t)im.w << 32 | im.h; /* FNV-1a over the map's values */
        for (k = 0; k < (size_t)im.w * im.h * 3; k++) key3[2] = (key3[2] ^ im.px[k]) * 1099511628211ull;
        key3[2] = (key3[2] ^ (uint64_t)(int64_t)im.scale_log2) * 1099511628211ull;
        if (c && len == want && !memcmp(c, key3, sizeof key3)) memcpy(b, c + sizeof key3, want - sizeof key3);
        else {
            map_cdf cdf;
            if (cdf_build(&cdf, &im)) { free(c); free(a); free(b); free(png); free(hit); free(l); free(im.px); return fail("out of memory"); }
            render(w, h, NULL, 0, &im, &cdf, samples, b, hit);
            free(cdf.row); free(cdf.col);
            if (cache) {
                FILE *f = fopen(cache, "wb");
                if (!f || fwrite(key3, sizeof key3, 1, f) != 1 || fwrite(b, want - sizeof key3, 1, f) != 1 || fclose(f)) fprintf(stderr, "envprobe render: %s: cannot write the cache\n", cache);
            }
        }
        free(c);
    }
    { /* one exposure for both: the reference's (or the lights') mean luminance to 0.18 */
        const float *ref = hdr ? b : a;
        double s = 0, se = 0, sr = 0;
        size_t k, np = (size_t)w * h;
        for (k = 0; k < np; k++) { double c[3] = {ref[3 * k], ref[3 * k + 1], ref[3 * k + 2]}; s += ev_luminance(c); }
        key = s > 0 ? 0.18 * np / s : 1;
        if (hdr) {
            for (k = 0; k < np * 3; k++) if (hit[k / 3]) { se += (double)(a[k] - b[k]) * (a[k] - b[k]); sr += (double)b[k] * b[k]; }
            err = sr > 0 ? sqrt(se / sr) : 0;
        }
    }
    {
        uint8_t *left = malloc((size_t)w * h * 3), *right = hdr ? malloc((size_t)w * h * 3) : NULL;
        int y, ok;
        if (!left || (hdr && !right)) { free(left); free(right); free(a); free(b); free(png); free(hit); free(l); free(im.px); return fail("out of memory"); }
        tonemap(a, w, h, key, left);
        if (hdr) tonemap(b, w, h, key, right);
        for (y = 0; y < h; y++) {
            memcpy(png + (size_t)y * (hdr ? 2 * w : w) * 3, left + (size_t)y * w * 3, (size_t)w * 3);
            if (hdr) memcpy(png + ((size_t)y * 2 * w + w) * 3, right + (size_t)y * w * 3, (size_t)w * 3);
        }
        ok = !write_png(out, hdr ? 2 * w : w, h, png, (hdr ? 2 * w : w) * 3); /* it says why */
        free(left); free(right);
        if (!ok) { free(a); free(b); free(png); free(hit); free(l); free(im.px); return 1; }
    }
    if (hdr) printf("render: %ld lights against the reference (%d samples a pixel): relative RMS error %.2f%% (left: lights, right: reference)\n", n, samples, 100 * err);
    else printf("render: %ld lights\n", n);
    free(a); free(b); free(png); free(hit); free(l); free(im.px);
    return 0;
}
