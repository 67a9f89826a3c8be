/* SPDX-License-Identifier: MIT */
/* DESIGN.md's metrics, exactly as specified: the truth is the sum over the map's pixels, reduced
 * to at most 256 wide as the reference reduces it (each block's power exact), and the caps are
 * its Fibonacci directions turned by its rotation. */
#include "eval.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define EV_PI 3.14159265358979323846
#define EV_NORMALS 1024
#define EV_CAPS 32

double ev_px(const ep_image *im, size_t i, unsigned c) { return ldexp((double)im->px[i * 3 + c], im->scale_log2); }

double ev_luminance(const double rgb[3]) { return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]; }
static double lum(double r, double g, double b) { const double c[3] = {r, g, b}; return ev_luminance(c); }

/* The Fibonacci sphere: z = 1 − 2(i+0.5)/n, φ = π(1+√5)(i+0.5). */
void ev_fibonacci(unsigned i, unsigned n, double d[3])
{
    double z = 1 - 2 * (i + 0.5) / n, r = sqrt(1 - z * z), phi = EV_PI * (1 + sqrt(5.0)) * (i + 0.5);
    d[0] = r * cos(phi); d[1] = r * sin(phi); d[2] = z;
}

static double dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* DESIGN.md's truth: the map reduced to at most EV_TRUTH_W pixels wide by a solid-angle-weighted
 * block mean (f x f blocks, f = ⌈w / EV_TRUTH_W⌉; each block's power exact), each block a point
 * at its centre with its luminance weight Y·dω; the channel and luminance totals of the whole
 * map. *np receives the blocks; malloc'ed. 0, or -1 without memory. */
#define EV_TRUTH_W 256
static int pixel_table(const ep_image *im, double (**dir_out)[3], double **y_out, size_t *np, double total[4])
{
    size_t w = im->w, h = im->h, f = (w + EV_TRUTH_W - 1) / EV_TRUTH_W, ow = (w + f - 1) / f, oh = (h + f - 1) / f, i, k;
    double tm = im->layout == EP_HEMISPHERE ? EV_PI / 2 : EV_PI;
    double (*dir)[3] = malloc(sizeof *dir * ow * oh), *y = calloc(ow * oh, sizeof *y), (*rgb)[3] = calloc(ow * oh, sizeof *rgb);
    unsigned c;
    if (!dir || !y || !rgb) { free(dir); free(y); free(rgb); return -1; }
    total[0] = total[1] = total[2] = total[3] = 0;
    for (i = 0; i < h; i++) {
        double domega = 2 * EV_PI / w * (cos(tm * i / h) - cos(tm * (i + 1) / h));
        for (k = 0; k < w; k++)
            for (c = 0; c < 3; c++) {
                double p = ev_px(im, i * w + k, c) * domega;
                rgb[(i / f) * ow + k / f][c] += p;
                total[c] += p;
            }
    }
    for (i = 0; i < oh; i++) { /* each block at the centre of its rows and columns */
        size_t r1 = (i + 1) * f < h ? (i + 1) * f : h;
        double th = tm * (i * f + r1) / 2 / h;
        for (k = 0; k < ow; k++) {
            size_t c1 = (k + 1) * f < w ? (k + 1) * f : w, b = i * ow + k;
            double ph = 2 * EV_PI * (k * f + c1) / 2 / w;
            dir[b][0] = sin(th) * cos(ph); dir[b][1] = sin(th) * sin(ph); dir[b][2] = cos(th);
            y[b] = lum(rgb[b][0], rgb[b][1], rgb[b][2]);
            total[3] += y[b];
        }
    }
    free(rgb);
    *dir_out = dir; *y_out = y; *np = ow * oh;
    return 0;
}

/* DESIGN.md's 32 cap centres: the Fibonacci directions turned by its rotation Q (a row vector
 * times Q), so that no cap sits on a pole or on a HEALPix base-quad boundary. */
static void cap_centre(unsigned i, double d[3])
{
    static const double Q[3][3] = {{-0.00137813595596192, -0.22237012134732187, -0.9749613478868091},
                                   {0.9977265254060803, -0.0659974553845098, 0.01364244786977198},
                                   {-0.06737864084705693, -0.9727259968843984, 0.22195552199225965}};
    double f[3];
    unsigned j;
    ev_fibonacci(i, EV_CAPS, f);
    for (j = 0; j < 3; j++) d[j] = f[0] * Q[0][j] + f[1] * Q[1][j] + f[2] * Q[2][j];
}

int ev_diffuse_of(const ep_image *im, void (*irradiance)(void *ctx, const double n[3], double *e), void *ctx, double *diffuse)
{
    size_t np, i;
    double (*dir)[3], *y, total[4], se = 0, me = 0;
    unsigned j;
    if (pixel_table(im, &dir, &y, &np, total)) return -1;
    for (j = 0; j < EV_NORMALS; j++) {
        double n[3], e = 0, el;
        ev_fibonacci(j, EV_NORMALS, n);
        for (i = 0; i < np; i++) { double d = dot(n, dir[i]); if (d > 0) e += d * y[i]; }
        irradiance(ctx, n, &el);
        se += (el - e) * (el - e);
        me += e;
    }
    *diffuse = me > 0 ? sqrt(se / EV_NORMALS) / (me / EV_NORMALS) : 0;
    free(dir); free(y);
    return 0;
}

/* The map's truth, kept for the next call on the same map (make bench evaluates every method
 * and count on one map): keyed by a hash of its size, layout, scale and every pixel. */
static struct { uint64_t key; double total[4], e_true[EV_NORMALS], e_cap[EV_NORMALS * EV_CAPS]; int valid; } ev_truth;

static uint64_t map_key(const ep_image *im)
{
    uint64_t h = 1469598103934665603ull;
    size_t i, n = (size_t)im->w * im->h * 3;
    h = (h ^ im->w) * 1099511628211ull; h = (h ^ im->h) * 1099511628211ull;
    h = (h ^ im->layout) * 1099511628211ull; h = (h ^ (uint16_t)im->scale_log2) * 1099511628211ull;
    for (i = 0; i < n; i++) h = (h ^ im->px[i]) * 1099511628211ull;
    return h;
}

int ev_evaluate(const ep_image *im, const ev_light *lights, size_t n, ev_result *out)
{
    size_t np, i, k;
    double cap_cos = cos(30 * EV_PI / 180), (*dir)[3] = NULL, *y = NULL;
    double (*nrm)[3] = malloc(sizeof *nrm * EV_NORMALS), (*cap)[3] = malloc(sizeof *cap * EV_CAPS);
    double *e_true = ev_truth.e_true, *e_cap = ev_truth.e_cap, *total = ev_truth.total, lsum[4] = {0, 0, 0, 0};
    double se = 0, me = 0, sec = 0, mec = 0;
    uint64_t key = map_key(im);
    unsigned j, c;
    if (!nrm || !cap) { free(nrm); free(cap); return -1; }
    for (j = 0; j < EV_NORMALS; j++) ev_fibonacci(j, EV_NORMALS, nrm[j]);
    for (j = 0; j < EV_CAPS; j++) cap_centre(j, cap[j]);
    if (ev_truth.valid && ev_truth.key == key) goto lights;
    ev_truth.valid = 0;
    if (pixel_table(im, &dir, &y, &np, total)) { free(nrm); free(cap); return -1; }
    /* exact irradiance for every normal, then subtract each cap's pixels */
    for (j = 0; j < EV_NORMALS; j++) {
        double e = 0;
        for (i = 0; i < np; i++) { double d = dot(nrm[j], dir[i]); if (d > 0) e += d * y[i]; }
        e_true[j] = e;
        for (c = 0; c < EV_CAPS; c++) e_cap[(size_t)c * EV_NORMALS + j] = e;
    }
    for (i = 0; i < np; i++) {
        if (y[i] == 0) continue;
        for (c = 0; c < EV_CAPS; c++) {
            if (dot(cap[c], dir[i]) < cap_cos) continue; /* kept where dot < cos 30°: blocked from it up */
            for (j = 0; j < EV_NORMALS; j++) {
                double d = dot(nrm[j], dir[i]);
                if (d > 0) e_cap[(size_t)c * EV_NORMALS + j] -= d * y[i];
            }
        }
    }
    free(dir); free(y);
    ev_truth.key = key; ev_truth.valid = 1;
lights:
    for (k = 0; k < n; k++) {
        double ly = lum(lights[k].rgb[0], lights[k].rgb[1], lights[k].rgb[2]);
        for (c = 0; c < 3; c++) lsum[c] += lights[k].rgb[c];
        lsum[3] += ly;
    }
    for (j = 0; j < EV_NORMALS; j++) {
        double el = 0, elc[EV_CAPS];
        for (c = 0; c < EV_CAPS; c++) elc[c] = 0;
        for (k = 0; k < n; k++) {
            double d = dot(nrm[j], lights[k].dir), ly;
            if (d <= 0) continue;
            ly = d * lum(lights[k].rgb[0], lights[k].rgb[1], lights[k].rgb[2]);
            el += ly;
            for (c = 0; c < EV_CAPS; c++)
                if (dot(cap[c], lights[k].dir) < cap_cos) elc[c] += ly;
        }
        se += (el - e_true[j]) * (el - e_true[j]);
        me += e_true[j];
        for (c = 0; c < EV_CAPS; c++) {
            double t = e_cap[(size_t)c * EV_NORMALS + j];
            sec += (elc[c] - t) * (elc[c] - t);
            mec += t;
        }
    }
    out->diffuse = me > 0 ? sqrt(se / EV_NORMALS) / (me / EV_NORMALS) : 0;
    out->occluded = mec > 0 ? sqrt(sec / (EV_NORMALS * EV_CAPS)) / (mec / (EV_NORMALS * EV_CAPS)) : 0;
    out->power = total[3] > 0 ? lsum[3] / total[3] - 1 : 0;
    for (c = 0; c < 3; c++) out->power_rgb[c] = total[c] > 0 ? lsum[c] / total[c] - 1 : 0;
    free(nrm); free(cap);
    return 0;
}

size_t ev_from_lightset(const ep_lightset *ls, ev_light *out)
{
    size_t i;
    unsigned c;
    for (i = 0; i < ls->count; i++)
        for (c = 0; c < 3; c++) {
            out[i].dir[c] = ldexp(ls->light[i].dir_q30[c], -30);
            out[i].rgb[c] = ldexp(ls->light[i].rgb[c], ls->rgb_log2);
        }
    return ls->count;
}

long ev_parse_csv(const char *text, size_t len, ev_light **out, char *err, size_t errlen)
{
    size_t pos = 0, cap = 0, n = 0;
    long line = 0;
    int header = 0;
    ev_light *l = NULL;
    *out = NULL;
    while (pos < len) {
        size_t end = pos;
        char buf[512], *p, *q;
        double v[6];
        int k;
        while (end < len && text[end] != '\n') end++;
        line++;
        if (end - pos >= sizeof buf) { snprintf(err, errlen, "line %ld: longer than %zu bytes", line, sizeof buf - 1); free(l); return -1; }
        if (memchr(text + pos, 0, end - pos)) { snprintf(err, errlen, "line %ld: a NUL byte (not a text file?)", line); free(l); return -1; }
        memcpy(buf, text + pos, end - pos);
        buf[end - pos] = 0;
        if (end - pos && buf[end - pos - 1] == '\r') buf[end - pos - 1] = 0;
        pos = end + 1;
        if (buf[0] == '#') continue; /* a comment, as older devices wrote above the header */
        if (!header) {
            if (strcmp(buf, "x,y,z,r,g,b") != 0) { snprintf(err, errlen, "line %ld: expected the header x,y,z,r,g,b", line); free(l); return -1; }
            header = 1;
            continue;
        }
        if (!buf[0]) continue;
        p = buf;
        for (k = 0; k < 6; k++) {
            v[k] = strtod(p, &q);
            if (q == p || (k < 5 && *q != ',') || (k == 5 && *q) || !isfinite(v[k])) {
                snprintf(err, errlen, "line %ld: expected six comma-separated numbers", line);
                free(l);
                return -1;
            }
            p = q + 1;
        }
        { /* a light is a unit direction and a power no channel of which is negative or absurd */
            double norm = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
            if (fabs(norm - 1) > 1e-3) { snprintf(err, errlen, "line %ld: the direction x,y,z has length %g, not 1", line, norm); free(l); return -1; }
            for (k = 3; k < 6; k++)
                if (v[k] < 0 || v[k] > 1e30) { snprintf(err, errlen, "line %ld: power %g out of range [0, 1e30]", line, v[k]); free(l); return -1; }
        }
        if (n == cap) {
            ev_light *nl = realloc(l, sizeof *l * (cap = cap ? cap * 2 : 256));
            if (!nl) { free(l); snprintf(err, errlen, "out of memory"); return -1; }
            l = nl;
        }
        for (k = 0; k < 3; k++) { l[n].dir[k] = v[k]; l[n].rgb[k] = v[k + 3]; }
        n++;
    }
    if (line == 0) { snprintf(err, errlen, "empty file: expected the header x,y,z,r,g,b"); return -1; }
    if (n == 0) { snprintf(err, errlen, "no lights (the header x,y,z,r,g,b, then a line x,y,z,r,g,b a light)"); free(l); return -1; }
    *out = l;
    return (long)n;
}
