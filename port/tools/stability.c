/* SPDX-License-Identifier: MIT */
/* The stability measurements: each scenario's frames, each method's lights, against the truth. */
#include "stability.h"
#include "tools.h"
#include "eval.h"
#include "../sim/scene.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define ST_PI 3.14159265358979323846
#define ST_NORMALS 1024

void stab_defaults(stab_opts *o)
{
    memset(o, 0, sizeof *o);
    o->camera = 1;
    o->n = 64;
    o->pw = 360; o->ph = 90;
    trk_defaults(&o->trk);
}

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static double angle_deg(const double *a, const double *b)
{
    double d = dot3(a, b) / sqrt(dot3(a, a) * dot3(b, b));
    return acos(d > 1 ? 1 : d < -1 ? -1 : d) * 180 / ST_PI;
}

/* Pixel directions and solid angles of the polar probe. */
typedef struct { int pw, ph; double (*dir)[3]; double *dw; double (*nrm)[3]; } geom;

static int geom_init(geom *g, int pw, int ph)
{
    int u, v, j;
    g->pw = pw; g->ph = ph;
    g->dir = malloc(sizeof *g->dir * pw * ph);
    g->dw = malloc(sizeof *g->dw * ph);
    g->nrm = malloc(sizeof *g->nrm * ST_NORMALS);
    if (!g->dir || !g->dw || !g->nrm) return 1;
    for (v = 0; v < ph; v++) {
        double t0 = ST_PI / 2 * v / ph, t1 = ST_PI / 2 * (v + 1) / ph, th = ST_PI / 2 * (v + 0.5) / ph;
        g->dw[v] = 2 * ST_PI / pw * (cos(t0) - cos(t1));
        for (u = 0; u < pw; u++) {
            double ph_ = 2 * ST_PI * (u + 0.5) / pw;
            double *d = g->dir[(size_t)v * pw + u];
            d[0] = sin(th) * cos(ph_); d[1] = sin(th) * sin(ph_); d[2] = cos(th);
        }
    }
    for (j = 0; j < ST_NORMALS; j++) ev_fibonacci((unsigned)j, ST_NORMALS, g->nrm[j]);
    return 0;
}

static void geom_free(geom *g) { free(g->dir); free(g->dw); free(g->nrm); }

/* e[j] += the irradiance at normal j of the probe's pixels, or, with minus, of what the probe adds
 * to minus (the sources on top of the bare map: only the pixels that differ are visited). */
static void irradiance_px(const geom *g, const float *probe, const float *minus, double *e)
{
    size_t i, n = (size_t)g->pw * g->ph;
    int j;
    for (i = 0; i < n; i++) {
        const float *p = probe + i * 3;
        double c[3] = {p[0], p[1], p[2]}, y;
        if (minus) {
            const float *m = minus + i * 3;
            if (p[0] == m[0] && p[1] == m[1] && p[2] == m[2]) continue; /* only where the sources are */
            c[0] -= m[0]; c[1] -= m[1]; c[2] -= m[2];
        }
        y = ev_luminance(c) * g->dw[i / g->pw];
        if (y == 0) continue;
        for (j = 0; j < ST_NORMALS; j++) {
            double d = dot3(g->nrm[j], g->dir[i]);
            if (d > 0) e[j] += d * y;
        }
    }
}

static void irradiance_lights(const geom *g, const ev_light *l, size_t n, double *e)
{
    size_t k;
    int j;
    for (j = 0; j < ST_NORMALS; j++) e[j] = 0;
    for (k = 0; k < n; k++) {
        double y = ev_luminance(l[k].rgb);
        for (j = 0; j < ST_NORMALS; j++) {
            double d = dot3(g->nrm[j], l[k].dir);
            if (d > 0) e[j] += d * y;
        }
    }
}

/* The luminance-weighted mean direction of the truth's pixels, and of the lights, inside a
 * cone round the source; their angle is the tracking error (the nearest light's when none is inside). */
static double tracking(const geom *g, const float *truth, const ev_light *l, size_t n, const double *src, double cone_deg)
{
    double ct = cos(cone_deg * ST_PI / 180), a[3] = {0, 0, 0}, b[3] = {0, 0, 0}, best = -2;
    size_t i, k, nearest = 0;
    int c, inside = 0;
    for (i = 0; i < (size_t)g->pw * g->ph; i++) {
        const float *p = truth + i * 3;
        double pc[3] = {p[0], p[1], p[2]}, y;
        if (dot3(g->dir[i], src) < ct) continue;
        y = ev_luminance(pc) * g->dw[i / g->pw];
        for (c = 0; c < 3; c++) a[c] += y * g->dir[i][c];
    }
    for (k = 0; k < n; k++) {
        double d = dot3(l[k].dir, src), y = ev_luminance(l[k].rgb);
        if (d > best) { best = d; nearest = k; }
        if (d < ct) continue;
        for (c = 0; c < 3; c++) b[c] += y * l[k].dir[c];
        inside = 1;
    }
    if (!inside) return n ? angle_deg(l[nearest].dir, src) : 180;
    return angle_deg(a, b);
}

/* The mean angle from each light of the last frame in the unchanged region to its nearest
 * light in this one; -1 when no light is there. */
static double movement(const ev_light *prev, size_t np, const ev_light *cur, size_t nc, const double *region, double region_deg)
{
    double sum = 0, cr = region ? cos(region_deg * ST_PI / 180) : 2;
    size_t i, k, m = 0;
    for (i = 0; i < np; i++) {
        double best = -2;
        if (region && dot3(prev[i].dir, region) > cr) continue; /* inside the region that changed */
        for (k = 0; k < nc; k++) { double d = dot3(prev[i].dir, cur[k].dir); if (d > best) best = d; }
        sum += acos(best > 1 ? 1 : best) * 180 / ST_PI;
        m++;
    }
    return m ? sum / m : -1;
}

static int cmp_double(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }

/* Frames from a step until the error is within 1.5x of the steady state after it (the median of
 * the frames from 5 after it to the next step); the largest over the steps. */
static int lag_frames(const scn *s, const double *err, unsigned frames)
{
    unsigned k, f;
    int worst = 0;
    for (k = 0; k < s->nsteps; k++) {
        unsigned a = s->step[k], b = k + 1 < s->nsteps ? s->step[k + 1] : frames, m = 0;
        double tmp[256], steady;
        for (f = a + 5; f < b && m < 256; f++) tmp[m++] = err[f];
        if (!m) continue;
        qsort(tmp, m, sizeof *tmp, cmp_double);
        steady = tmp[m / 2];
        for (f = a; f < b && err[f] > 1.5 * steady; f++) {}
        if ((int)(f - a) > worst) worst = (int)(f - a);
    }
    return worst;
}

/* The mean and the largest of a series' measured frames (those ≥ 0); both -1 when there are none. */
static void series_stats(const double *v, unsigned n, double *mean, double *max)
{
    double sum = 0;
    unsigned f, m = 0;
    *mean = *max = -1;
    for (f = 0; f < n; f++)
        if (v[f] >= 0) { sum += v[f]; m++; if (v[f] > *max) *max = v[f]; }
    if (m) *mean = sum / m;
}

/* The probe of frame f as the method sees it, into *im (and its map into *m, or NULL): through
 * the camera and the capture pipeline pl (frames: the burst's buffers), or the truth with noise
 * into probe. */
static int observe(const scn *s, const float *map, int mw, int mh, const float *truth, unsigned f, const stab_opts *o,
                   const ep_calib *cal, pipeline *pl, uint8_t *const *frames, float *tmp, ep_image *probe,
                   const ep_image **im, const ep_hpx_map **m)
{
    size_t npx = (size_t)o->pw * o->ph;
    if (o->camera) {
        ep_capture_cfg cfg;
        pipeline_cfg_default(&cfg);
        cfg.pw = (uint16_t)o->pw; cfg.ph = (uint16_t)o->ph; cfg.order = (uint8_t)o->trk.order;
        sim_burst(&s->cam, map, mw, mh, scn_time(s, f), frames);
        if (fuse_frames(pl, cal, &cfg, s->cam.format, frames, s->cam.nexp, s->cam.times, 1, 0, 0)) return 1;
        *im = &pl->cap.probe;
        *m = &pl->cap.map;
        return 0;
    }
    scn_noisy(s, truth, f, o->pw, o->ph, tmp);
    if (!probe->px && !(probe->px = malloc(npx * 3 * sizeof *probe->px))) return fail("out of memory");
    ep_image_init(probe, probe->px, npx, (uint16_t)o->pw, (uint16_t)o->ph, EP_HEMISPHERE);
    scene_store(probe, tmp);
    *im = probe;
    *m = NULL;
    return 0;
}

int stab_run(const scn *s_in, const float *map, int mw, int mh, const int *methods, int nm, const stab_opts *o, stab_result *res)
{
    scn sc = *s_in, *s = &sc;
    unsigned frames = o->frames ? o->frames : s->frames, f;
    size_t npx = (size_t)o->pw * o->ph;
    float *base = malloc(sizeof *base * npx * 3), *truth = malloc(sizeof *truth * npx * 3), *tmp = malloc(sizeof *tmp * npx * 3);
    double *e_base = calloc(ST_NORMALS, sizeof *e_base), *e_true = malloc(sizeof *e_true * ST_NORMALS);
    double *e_prev_true = malloc(sizeof *e_true * ST_NORMALS), *e_l = malloc(sizeof *e_l * ST_NORMALS);
    double *e_prev = calloc((size_t)nm * ST_NORMALS, sizeof *e_prev), *fsum = calloc(nm, sizeof *fsum), *lsum = calloc(nm, sizeof *lsum), esum = 0;
    double *e_probe = calloc(2 * ST_NORMALS, sizeof *e_probe), psum = 0; /* the seen probe's irradiance, this frame and the last */
    float *seen_px = malloc(sizeof *seen_px * npx * 3);
    size_t lcap = ep_live_lights(o->n, &o->trk.live); /* the most lights any method gives */
    ev_light **prev = calloc(nm, sizeof *prev), *cur = malloc(sizeof *cur * lcap);
    size_t *nprev = calloc(nm, sizeof *nprev);
    trk *t = calloc(nm, sizeof *t);
    ep_image probe = {0};
    const ep_image *seen = NULL;
    const ep_hpx_map *seen_map = NULL;
    ep_calib cal;
    pipeline pl;
    uint8_t *frame[EP_MAX_FRAMES] = {0};
    geom g = {0, 0, NULL, NULL, NULL};
    int k, r = 1, j;
    if (!base || !truth || !tmp || !e_base || !e_true || !e_prev_true || !e_l || !e_prev || !fsum || !lsum || !prev || !cur || !nprev || !t || !e_probe || !seen_px ||
        geom_init(&g, o->pw, o->ph)) { fail("out of memory"); goto done; }
    memset(&pl, 0, sizeof pl);
    if (frames > 100000) { fail("too many frames"); goto done; }
    for (k = 0; k < nm; k++) {
        memset(&res[k], 0, sizeof res[k]);
        res[k].frames = frames;
        res[k].err_t = calloc(frames, sizeof(double)); res[k].flick_t = calloc(frames, sizeof(double));
        res[k].move_t = calloc(frames, sizeof(double)); res[k].track_t = calloc(frames, sizeof(double));
        if (!(prev[k] = malloc(sizeof **prev * lcap)) || !res[k].err_t || !res[k].flick_t || !res[k].move_t || !res[k].track_t) {
            fail("out of memory"); goto done;
        }
        if (trk_init(&t[k], methods[k], o->n, &o->trk)) goto done;
    }
    if (o->camera) {
        char text[16384];
        unsigned line;
        const char *why;
        sim_auto_bracket(&s->cam, map, mw, mh);
        if (!sim_calib_text(&s->cam, text, sizeof text, 1)) { fail("calibration text too long"); goto done; }
        if (ep_calib_parse(&cal, text, strlen(text), 0, &line, &why) != EP_OK) { fail("calibration line %u: %s", line, why); goto done; }
        for (k = 0; k < (int)s->cam.nexp; k++) /* the burst's buffers, once */
            if (!(frame[k] = malloc(sim_stride(&s->cam) * s->cam.h))) { fail("out of memory"); goto done; }
    }
    /* the map without the sources, and its irradiance, once */
    {
        sim_camera bare = s->cam;
        bare.nsrc = 0;
        sim_truth(&bare, map, mw, mh, 0, o->pw, o->ph, base);
        irradiance_px(&g, base, NULL, e_base);
    }
    for (f = 0; f < frames; f++) {
        double t_s = scn_time(s, f), mean = 0, src[3], gain, region[3];
        if (o->progress) fprintf(stderr, "\r  %s: frame %u/%u", s->name, f + 1, frames);
        scn_truth(s, base, f, o->pw, o->ph, truth);
        memcpy(e_true, e_base, sizeof *e_true * ST_NORMALS);
        irradiance_px(&g, truth, base, e_true);
        for (j = 0; j < ST_NORMALS; j++) mean += e_true[j];
        mean /= ST_NORMALS;
        esum += mean;
        if (observe(s, map, mw, mh, truth, f, o, &cal, &pl, frame, tmp, &probe, &seen, &seen_map)) goto done;
        if (o->camera) { /* the fused probe's own flicker, as the lights' is measured */
            size_t i;
            double sp = 0;
            for (i = 0; i < npx * 3; i++) seen_px[i] = (float)ev_px(seen, i / 3, (unsigned)(i % 3));
            memset(e_probe, 0, sizeof *e_probe * ST_NORMALS);
            irradiance_px(&g, seen_px, NULL, e_probe);
            for (j = 0; f && j < ST_NORMALS; j++) {
                double df = (e_probe[j] - e_probe[ST_NORMALS + j]) - (e_true[j] - e_prev_true[j]);
                sp += df * df;
            }
            psum += sp / ST_NORMALS;
            memcpy(e_probe + ST_NORMALS, e_probe, sizeof *e_probe * ST_NORMALS);
        }
        if (s->tracked >= 0) sim_source_at(&s->cam.src[s->tracked], t_s, src, &gain);
        if (s->region >= 0) sim_source_at(&s->cam.src[s->region], t_s, region, &gain);
        for (k = 0; k < nm; k++) {
            size_t n;
            double se = 0, sf = 0;
            if (trk_frame_map(&t[k], seen, seen_map)) goto done;
            n = ev_from_lightset(&t[k].ls, cur);
            lsum[k] += (double)n;
            if (n > res[k].lights_max) res[k].lights_max = (unsigned)n;
            irradiance_lights(&g, cur, n, e_l);
            for (j = 0; j < ST_NORMALS; j++) {
                double d = e_l[j] - e_true[j];
                se += d * d;
                if (f) {
                    double df = (e_l[j] - e_prev[(size_t)k * ST_NORMALS + j]) - (e_true[j] - e_prev_true[j]);
                    sf += df * df;
                }
                e_prev[(size_t)k * ST_NORMALS + j] = e_l[j];
            }
            res[k].err_t[f] = sqrt(se / ST_NORMALS) / mean;
            res[k].flick_t[f] = f ? sqrt(sf / ST_NORMALS) / mean : 0;
            fsum[k] += sf / ST_NORMALS;
            res[k].track_t[f] = s->tracked >= 0 ? tracking(&g, truth, cur, n, src, s->cam.src[s->tracked].radius_deg + 2) : -1;
            res[k].move_t[f] = f && (s->region >= 0 || s->id == SCN_NOISE)
                                   ? movement(prev[k], nprev[k], cur, n, s->region >= 0 ? region : NULL, s->region_deg) : -1;
            memcpy(prev[k], cur, sizeof *cur * n);
            nprev[k] = n;
        }
        memcpy(e_prev_true, e_true, sizeof *e_true * ST_NORMALS);
    }
    if (o->progress) fprintf(stderr, "\n");
    for (k = 0; k < nm; k++) {
        stab_result *q = &res[k];
        series_stats(q->err_t, frames, &q->err_mean, &q->err_max);
        series_stats(q->track_t, frames, &q->track_mean, &q->track_max);
        series_stats(q->move_t, frames, &q->move_mean, &q->move_max);
        q->flicker = frames > 1 ? sqrt(fsum[k] / (frames - 1)) / (esum / frames) : 0;
        q->probe_flicker = frames > 1 && o->camera ? sqrt(psum / (frames - 1)) / (esum / frames) : 0;
        q->lights_mean = lsum[k] / frames;
        q->lag = s->nsteps ? lag_frames(s, q->err_t, frames) : -1;
    }
    r = 0;
done:
    if (o->progress && r) fprintf(stderr, "\n");
    for (k = 0; k < nm && t; k++) { trk_free(&t[k]); if (prev) free(prev[k]); }
    free(base); free(truth); free(tmp); free(e_base); free(e_true); free(e_prev_true); free(e_l); free(e_prev); free(fsum); free(lsum);
    free(prev); free(cur); free(nprev); free(t); free(probe.px); free(e_probe); free(seen_px);
    for (k = 0; k < EP_MAX_FRAMES; k++) free(frame[k]);
    pipeline_free(&pl);
    if (g.dir || g.dw || g.nrm) geom_free(&g);
    return r;
}

void stab_free(stab_result *r)
{
    free(r->err_t); free(r->flick_t); free(r->move_t); free(r->track_t);
    r->err_t = r->flick_t = r->move_t = r->track_t = NULL;
}

/* ---- charts */

static const char *const colour[TRK_COUNT] = {"#d62728", "#ff7f0e", "#7f7f7f", "#1f77b4", "#2ca02c"};

/* The series a panel draws: 0 error, 1 flicker, 2 tracking, 3 movement. */
static const double *series(const stab_result *r, int which)
{
    return which == 0 ? r->err_t : which == 1 ? r->flick_t : which == 2 ? r->track_t : r->move_t;
}

/* One panel: every method's series against the frame, on a log y axis of four decades below the
 * largest value, so a failing method's spike and the others' small values both show. */
static void panel(FILE *fp, int x0, int y0, int w, int h, const char *title, const char *unit, const int *methods, int nm,
                  const stab_result *res, int which, double scale)
{
    double top = 0, lo;
    unsigned f, frames = res[0].frames;
    int k, i;
    for (k = 0; k < nm; k++)
        for (f = 0; f < frames; f++) if (series(&res[k], which)[f] * scale > top) top = series(&res[k], which)[f] * scale;
    top = top > 0 ? pow(10, ceil(log10(top))) : 1;
    lo = top / 1e4;
    fprintf(fp, "<text x='%d' y='%d' font-size='13' font-weight='bold'>%s</text>\n", x0, y0 - 8, title);
    fprintf(fp, "<rect x='%d' y='%d' width='%d' height='%d' fill='none' stroke='#999'/>\n", x0, y0, w, h);
    for (i = 0; i <= 4; i++) {
        int y = y0 + h - h * i / 4;
        fprintf(fp, "<line x1='%d' y1='%d' x2='%d' y2='%d' stroke='#eee'/><text x='%d' y='%d' font-size='10' text-anchor='end'>%g%s</text>\n",
                x0, y, x0 + w, y, x0 - 4, y + 3, lo * pow(10, i), unit);
    }
    for (f = 0; f < frames; f += 10)
        fprintf(fp, "<text x='%d' y='%d' font-size='10' text-anchor='middle'>%u</text>\n", x0 + (int)((double)w * f / (frames - 1)), y0 + h + 12, f);
    for (k = 0; k < nm; k++) {
        const double *v = series(&res[k], which);
        int open = 0;
        for (f = 0; f < frames; f++) {
            double x = x0 + (double)w * f / (frames - 1), val = v[f] * scale, y;
            if (v[f] < 0 || (which == 1 && f == 0)) { if (open) fprintf(fp, "'/>\n"); open = 0; continue; }
            y = y0 + h - h * (val <= lo ? 0 : log10(val / lo) / 4);
            if (!open) fprintf(fp, "<polyline fill='none' stroke='%s' stroke-width='1.6' points='", colour[methods[k]]);
            fprintf(fp, "%.1f,%.1f ", x, y);
            open = 1;
        }
        if (open) fprintf(fp, "'/>\n");
    }
}

int stab_chart(const char *path, const scn *s, const int *methods, int nm, const stab_result *res)
{
    FILE *fp = fopen(path, "w");
    int k, third = s->tracked >= 0 ? 2 : (s->region >= 0 || s->id == SCN_NOISE) ? 3 : -1;
    int pw = 300, gap = 70, W = 60 + 3 * (pw + gap), H = 310;
    if (!fp) return fail("%s: cannot write", path);
    fprintf(fp, "<svg xmlns='http://www.w3.org/2000/svg' width='%d' height='%d' font-family='sans-serif'>\n<rect width='100%%' height='100%%' fill='white'/>\n", W, H);
    fprintf(fp, "<text x='10' y='20' font-size='14' font-weight='bold'>%s</text><text x='10' y='38' font-size='12'>%s; %u frames, x: the frame</text>\n",
            s->name, s->what, res[0].frames);
    panel(fp, 60, 70, pw, 180, "diffuse error", "%", methods, nm, res, 0, 100);
    panel(fp, 60 + pw + gap, 70, pw, 180, "flicker (per frame)", "%", methods, nm, res, 1, 100);
    if (third == 2) panel(fp, 60 + 2 * (pw + gap), 70, pw, 180, "tracking error", "°", methods, nm, res, 2, 1);
    if (third == 3) panel(fp, 60 + 2 * (pw + gap), 70, pw, 180, "movement of lights elsewhere", "°", methods, nm, res, 3, 1);
    for (k = 0; k < nm; k++)
        fprintf(fp, "<rect x='%d' y='%d' width='12' height='4' fill='%s'/><text x='%d' y='%d' font-size='11'>%s</text>\n", 60 + k * 140, H - 22,
                colour[methods[k]], 76 + k * 140, H - 17, trk_name[methods[k]]);
    fprintf(fp, "</svg>\n");
    return fclose(fp) ? fail("%s: write failed", path) : 0;
}

/* ---- the commands */

/* The methods' constants from the command line: returns 1 when argv[*i] was one (and consumed
 * its value), 0 when it is not, -1 (with the reason printed) when its value is bad. */
static int method_option(int argc, char **argv, int *i, trk_opts *o)
{
    static const char *const names[] = {"--history", "--decay", "--horizon", "--cluster", "--side", "--hysteresis", "--slack", "--keep", "--noise", "--source", "--rim"};
    unsigned k;
    double v;
    char *end;
    for (k = 0; k < sizeof names / sizeof names[0]; k++) if (!strcmp(argv[*i], names[k])) break;
    if (k == sizeof names / sizeof names[0]) return 0;
    if (*i + 1 >= argc) return fail("%s needs a value", names[k]), -1;
    v = strtod(argv[++*i], &end);
    if (end == argv[*i] || *end || !isfinite(v)) return fail("%s wants a number, not '%s'", names[k], argv[*i]), -1;
    switch (k) {
    case 0: if (v < 1 || v > EP_FILTER_MAX_HISTORY || v != floor(v)) return fail("--history is 1 to %d frames", EP_FILTER_MAX_HISTORY), -1;
            o->filter.history = (uint8_t)v; break;
    case 1: if (v < 0 || v > 1) return fail("--decay is 0 (off) to 1"), -1;
            o->filter.energy_decay_q16 = o->filter.motion_decay_q16 = (uint32_t)(v * 65536 + 0.5); break;
    case 2: if (v < -90 || v > 90) return fail("--horizon is an elevation from -90 to 90 degrees"), -1;
            o->filter.horizon_z_q30 = (int32_t)(sin(v * ST_PI / 180) * 1073741824.0); break;
    case 3: if (v < 0 || v > 90) return fail("--cluster is 0 (off) to 90 degrees"), -1;
            o->filter.cluster_angle = (uint32_t)(v / 360 * 4294967296.0); break;
    case 4: if (v < 2 || v > EP_HEMIGON_MAX_SIDE || v != floor(v)) return fail("--side is 2 to %d cells", EP_HEMIGON_MAX_SIDE), -1;
            o->side = (uint16_t)v; break;
    case 5: if (v < 0 || v > 16) return fail("--hysteresis is 0 to 16 (log2 units of importance)"), -1;
            o->live.hysteresis = (int64_t)(v * 65536 + 0.5); break;
    case 6: if (v < 0 || v > 1) return fail("--slack is 0 to 1 (a fraction of the tree's lights)"), -1;
            o->live.slack_q16 = (uint32_t)(v * 65536 + 0.5); break;
    case 7: if (v < 0 || v >= 1) return fail("--keep is 0 (off) to below 1"), -1;
            o->live.smooth.keep_q16 = (uint32_t)(v * 65536 + 0.5); break;
    case 8: if (v < 0 || v > 1) return fail("--noise is a pixel's relative noise, 0 to 1"), -1;
            o->live.smooth.noise_q16 = (uint32_t)(v * 65536 + 0.5); break;
    case 9: if (v < 0 || v > 65536 || v != floor(v)) return fail("--source is 0 (off) or a whole multiple of the mean pixel, up to 65536"), -1;
            o->live.source_k = (uint32_t)v; break;
    default: if (v < 0 || v > 255 || v != floor(v)) return fail("--rim is a whole number from 0 to 255"), -1;
            o->live.source_rim = (uint32_t)v; break;
    }
    return 1;
}

int cmd_track(int argc, char **argv)
{
    trk_opts o;
    trk t;
    pipeline pl;
    ep_capture_cfg cfg;
    long n = 64;
    int method = TRK_LIVE, burst = 0, i, k, nfiles = 0, r = 0, max_given = 0;
    char *text = NULL;
    size_t cap = 0;
    trk_defaults(&o);
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--method") && i + 1 < argc) {
            if ((method = trk_find(argv[++i])) < 0)
                return fail("--method is pharr, hemigon, q2tree-centre, q2tree-centroid (or q2tree) or live, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "-n") && i + 1 < argc) {
            if (!strcmp(argv[++i], "auto")) n = 0;
            else if (!parse_count(argv[i], 1, EP_FILTER_MAX_LIGHTS, &n)) return fail("-n wants a whole number from 1 to %d, or auto, not '%s'", EP_FILTER_MAX_LIGHTS, argv[i]);
        } else if (!strcmp(argv[i], "--max") && i + 1 < argc) {
            long m;
            if (!parse_count(argv[++i], 12, EP_FILTER_MAX_LIGHTS, &m)) return fail("--max wants a whole number from 12 (the tree's base quads) to %d, not '%s'", EP_FILTER_MAX_LIGHTS, argv[i]);
            o.auto_max = (uint32_t)m;
            max_given = 1;
        } else if (!strcmp(argv[i], "--tolerance") && i + 1 < argc) {
            long ppm;
            if (!parse_tolerance(argv[++i], &ppm)) return fail("--tolerance wants a fraction (0.005) or a percentage (0.5%%), not '%s'", argv[i]);
            o.tolerance_ppm = (uint32_t)ppm;
        } else if (!strcmp(argv[i], "--burst")) burst = 1;
        else if ((k = method_option(argc, argv, &i, &o)) != 0) { if (k < 0) return 1; }
        else if (argv[i][0] == '-' && argv[i][1]) return fail("track: unknown option '%s' (see --help)", argv[i]);
        else argv[nfiles++] = argv[i];
    }
    if (!nfiles) return fail("track needs FILE.hdr... or --burst DIR... (see --help)");
    if (!n && !max_given) o.auto_max = 255; /* -n auto without --max */
    if (n && max_given) return fail("--max is for -n auto (with -n %ld the count is fixed)", n);
    if (trk_init(&t, method, (uint32_t)n, &o)) { trk_free(&t); return 1; }
    cap = 256 + ((n ? (size_t)n : (size_t)o.auto_max) + 16) * 120;
    if (!(text = malloc(cap))) { trk_free(&t); return fail("out of memory"); }
    memset(&pl, 0, sizeof pl);
    pipeline_cfg_default(&cfg); /* one pipeline for every burst: its tables are built for the first */
    cfg.order = (uint8_t)o.order;
    for (i = 0; i < nfiles && !r; i++) {
        ep_image im = {0};
        size_t len;
        ep_err e;
        if (burst ? burst_fuse(&pl, argv[i], &cfg) : load_hdr(argv[i], &im)) { r = 1; break; }
        if (burst ? pipeline_lights(&pl, &t) : trk_frame(&t, &im)) r = 1;
        else {
            t.ls.frame = (uint32_t)i;
            if ((e = ep_lights_json(&t.ls, text, cap, &len)) != EP_OK) r = fail("%s: %s", argv[i], ep_strerror(e));
            else printf("%s\n", text);
        }
        free(im.px);
    }
    free(text);
    trk_free(&t);
    pipeline_free(&pl);
    return r;
}

int cmd_stability(int argc, char **argv)
{
    stab_opts o;
    int methods[TRK_COUNT], nm = 0, scen[SCN_COUNT], ns = 0, i, k, mw, mh, r = 0;
    const char *hdr = NULL, *out = "build/stability";
    long v;
    float *map;
    stab_defaults(&o);
    o.progress = 1;
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--method") && i + 1 < argc) {
            int m = trk_find(argv[++i]);
            if (m < 0) return fail("--method is pharr, hemigon, q2tree-centre, q2tree-centroid or live, not '%s'", argv[i]);
            if (nm < TRK_COUNT) methods[nm++] = m;
        } else if (!strcmp(argv[i], "--scenario") && i + 1 < argc) {
            int s = scn_find(argv[++i]);
            if (s < 0) return fail("--scenario is flashlight, swing, onoff, local, flicker or noise, not '%s'", argv[i]);
            if (ns < SCN_COUNT) scen[ns++] = s;
        } else if (!strcmp(argv[i], "--hdr") && i + 1 < argc) hdr = argv[++i];
        else if (!strcmp(argv[i], "--no-camera")) o.camera = 0;
        else if (!strcmp(argv[i], "--frames") && i + 1 < argc) {
            if (!parse_count(argv[++i], 60, 10000, &v)) return fail("--frames wants 60 to 10000, not '%s'", argv[i]);
            o.frames = (unsigned)v;
        } else if (!strcmp(argv[i], "-n") && i + 1 < argc) {
            if (!parse_count(argv[++i], 12, EP_FILTER_MAX_LIGHTS, &v)) return fail("-n wants 12 to %d, not '%s'", EP_FILTER_MAX_LIGHTS, argv[i]);
            o.n = (uint32_t)v;
        } else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else if ((k = method_option(argc, argv, &i, &o.trk)) != 0) { if (k < 0) return 1; }
        else return fail("stability: unknown argument '%s' (see --help)", argv[i]);
    }
    if (!nm) for (k = 0; k < TRK_COUNT; k++) methods[nm++] = k;
    if (!ns) for (k = 0; k < SCN_COUNT; k++) scen[ns++] = k;
    if (!(map = load_map(hdr, 512, &mw, &mh))) return 1;
    {
        char cmd[600];
        snprintf(cmd, sizeof cmd, "mkdir -p '%s'", out);
        if (strchr(out, '\'') || system(cmd) != 0) { free(map); return fail("%s: cannot create the directory", out); }
    }
    fprintf(stderr, "envprobe stability: %s, %s, %u lights, %ux%u probe\n", hdr ? hdr : "the built-in scene",
            o.camera ? "through the simulated camera and fusion" : "the truth probes, (f) with 1% noise (--no-camera)", o.n, o.pw, o.ph);
    printf("%-10s %-16s %9s %9s %9s %5s %9s %9s %9s %9s %7s\n", "scenario", "method", "err mean", "err max", "flicker", "lag",
           "move max", "move avg", "track avg", "track max", "lights");
    for (i = 0; i < ns && !r; i++) {
        scn s;
        stab_result res[TRK_COUNT];
        char path[700];
        scn_setup(&s, scen[i], map, mw, mh);
        if (stab_run(&s, map, mw, mh, methods, nm, &o, res)) { r = 1; break; }
        for (k = 0; k < nm; k++) {
            char lag[16], mv[2][16], tr[2][16];
            snprintf(lag, sizeof lag, res[k].lag < 0 ? "-" : "%d", res[k].lag);
            snprintf(mv[0], 16, res[k].move_max < 0 ? "-" : "%.3f°", res[k].move_max);
            snprintf(mv[1], 16, res[k].move_mean < 0 ? "-" : "%.3f°", res[k].move_mean);
            snprintf(tr[0], 16, res[k].track_mean < 0 ? "-" : "%.3f°", res[k].track_mean);
            snprintf(tr[1], 16, res[k].track_max < 0 ? "-" : "%.3f°", res[k].track_max);
            printf("%-10s %-16s %8.3f%% %8.3f%% %8.4f%% %5s %10s %10s %10s %10s %7.1f\n", s.name, trk_name[methods[k]], 100 * res[k].err_mean,
                   100 * res[k].err_max, 100 * res[k].flicker, lag, mv[0], mv[1], tr[0], tr[1], res[k].lights_mean);
        }
        snprintf(path, sizeof path, "%s/%s.svg", out, s.name);
        if (stab_chart(path, &s, methods, nm, res)) r = 1;
        else fprintf(stderr, "  chart: %s\n", path);
        for (k = 0; k < nm; k++) stab_free(&res[k]);
    }
    free(map);
    return r;
}
