/* DESIGN.md's metrics, exactly as specified: ground truth is the exact sum over all pixels. */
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

/* The map's pixels as directions at their centres and luminance weights Y·dω (exact row solid
 * angles), with the channel and luminance totals; malloc'ed. 0, or -1 without memory. */
static int pixel_table(const ep_image *im, double (**dir_out)[3], double **y_out, double total[4])
{
    size_t w = im->w, h = im->h, i, k;
    double tm = im->layout == EP_HEMISPHERE ? EV_PI / 2 : EV_PI;
    double (*dir)[3] = malloc(sizeof *dir * w * h), *y = malloc(sizeof *y * w * h);
    unsigned c;
    if (!dir || !y) { free(dir); free(y); return -1; }
    total[0] = total[1] = total[2] = total[3] = 0;
    for (i = 0; i < h; i++) {
        double t0 = tm * i / h, t1 = tm * (i + 1) / h, th = tm * (i + 0.5) / h;
        double domega = 2 * EV_PI / w * (cos(t0) - cos(t1));
        for (k = 0; k < w; k++) {
            size_t p = i * w + k;
            double ph = 2 * EV_PI * (k + 0.5) / w, rgb[3];
            for (c = 0; c < 3; c++) { rgb[c] = ev_px(im, p, c) * domega; total[c] += rgb[c]; }
            dir[p][0] = sin(th) * cos(ph); dir[p][1] = sin(th) * sin(ph); dir[p][2] = cos(th);
            y[p] = lum(rgb[0], rgb[1], rgb[2]);
            total[3] += y[p];
        }
    }
    *dir_out = dir; *y_out = y;
    return 0;
}

int ev_diffuse_of(const ep_image *im, void (*irradiance)(void *ctx, const double n[3], double *e), void *ctx, double *diffuse)
{
    size_t np = (size_t)im->w * im->h, i;
    double (*dir)[3], *y, total[4], se = 0, me = 0;
    unsigned j;
    if (pixel_table(im, &dir, &y, total)) return -1;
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
    size_t np = (size_t)im->w * im->h, i, k;
    double cap_cos = cos(30 * EV_PI / 180), (*dir)[3] = NULL, *y = NULL;
    double (*nrm)[3] = malloc(sizeof *nrm * EV_NORMALS), (*cap)[3] = malloc(sizeof *cap * EV_CAPS);
    double *e_true = ev_truth.e_true, *e_cap = ev_truth.e_cap, *total = ev_truth.total, lsum[4] = {0, 0, 0, 0};
    double se = 0, me = 0, sec = 0, mec = 0;
    uint64_t key = map_key(im);
    unsigned j, c;
    if (!nrm || !cap) { free(nrm); free(cap); return -1; }
    for (j = 0; j < EV_NORMALS; j++) ev_fibonacci(j, EV_NORMALS, nrm[j]);
    for (j = 0; j < EV_CAPS; j++) ev_fibonacci(j, EV_CAPS, cap[j]);
    if (ev_truth.valid && ev_truth.key == key) goto lights;
    ev_truth.valid = 0;
    if (pixel_table(im, &dir, &y, total)) { free(nrm); free(cap); return -1; }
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
            if (dot(cap[c], dir[i]) <= cap_cos) continue;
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
                if (dot(cap[c], lights[k].dir) <= cap_cos) elc[c] += ly;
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
        if (buf[0] == '#') continue; /* a comment, as the device's "# frame F time_us T" */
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
