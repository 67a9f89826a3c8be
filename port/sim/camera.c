/* SPDX-License-Identifier: MIT */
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

/* The sources at one time, found once for all the points of a frame: each one's centre, gain
 * and the cosine of its radius (the values sim_radiance would find at each point), the radius
 * as an angle, and for the pixels' cones that angle widened by 1e-6 rad with its cosine and
 * sine. live: the sensor draws it (a NaN radius passes no point's test; a gain of 0 adds nothing). */
typedef struct {
    double d[3], gain, cos_r;
    double rad, rad_w, cos_w, sin_w;
    int live;
} src_now;

/* What the sensor looks at: the camera, the map and the sources at one time (nsrc 0: the map alone). */
typedef struct {
    const sim_camera *cam;
    const float *map;
    int mw, mh;
    double rho90;               /* the image radius of 90°, for the vignetting */
    unsigned nsrc, nlive;
    src_now src[SIM_MAX_SOURCES];
} view;

static void view_init(view *v, const sim_camera *c, const float *map, int mw, int mh, double rho90, double t)
{
    unsigned i;
    v->cam = c; v->map = map; v->mw = mw; v->mh = mh; v->rho90 = rho90;
    v->nsrc = c->nsrc < SIM_MAX_SOURCES ? c->nsrc : SIM_MAX_SOURCES;
    v->nlive = 0;
    for (i = 0; i < v->nsrc; i++) {
        src_now *s = &v->src[i];
        double cr;
        sim_source_at(&c->src[i], t, s->d, &s->gain);
        cr = s->cos_r = cos(c->src[i].radius_deg * SIM_PI / 180);
        s->live = cr == cr && s->gain != 0;
        if (!s->live) continue;
        s->rad = acos(cr > 1 ? 1 : cr < -1 ? -1 : cr);
        s->rad_w = s->rad + 1e-6;
        s->cos_w = cos(s->rad_w); s->sin_w = sin(s->rad_w);
        v->nlive++;
    }
}

/* The map plus the sources along d: a disc's radiance adds to the map's. */
static void view_radiance(const view *v, const double d[3], double rgb[3])
{
    unsigned i;
    map_at(v->map, v->mw, v->mh, d, rgb);
    for (i = 0; i < v->nsrc; i++) {
        const src_now *s = &v->src[i];
        int c;
        if (d[0] * s->d[0] + d[1] * s->d[1] + d[2] * s->d[2] >= s->cos_r)
            for (c = 0; c < 3; c++) rgb[c] += s->gain * v->cam->src[i].rgb[c];
    }
}

void sim_radiance(const sim_camera *cam, const float *map, int mw, int mh, const double d[3], double t, double rgb[3])
{
    view v;
    view_init(&v, cam, map, mw, mh, 0, t);
    view_radiance(&v, d, rgb);
}

/* The polar angle of the ray through image radius rho by the lens model alone (no field of
 * view), or -1 where the model has none. */
static double lens_model_theta(const sim_camera *c, double rho)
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
    return th;
}

/* The polar angle of the ray through image radius rho, or -1 where the lens sees nothing. */
static double lens_theta(const sim_camera *c, double rho)
{
    double th = lens_model_theta(c, rho);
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

/* The vignetting's factor at image radius rho. */
static double vignetting(const sim_camera *c, double rho90, double rho)
{
    double r2 = rho * rho / (rho90 * rho90);
    return 1 + c->vig[0] * r2 + c->vig[1] * r2 * r2;
}

/* The sensor exposure of the map at point (px, py) of the image plane (radiance · vignetting,
 * before time and gain); 0 outside the lens circle. The sources are drawn by area (disc_pixel). */
static void sensor_point(const view *v, double px, double py, double out[3])
{
    const sim_camera *c = v->cam;
    double dx = px - c->cx, dy = py - c->cy, rho = sqrt(dx * dx + dy * dy);
    double th = lens_theta(c, rho), ph, d[3], vg;
    int ch;
    out[0] = out[1] = out[2] = 0;
    if (th < 0) return;
    ph = atan2(dy, dx) + c->rot_deg * SIM_PI / 180;
    d[0] = sin(th) * cos(ph); d[1] = sin(th) * sin(ph); d[2] = cos(th);
    map_at(v->map, v->mw, v->mh, d, out);
    vg = vignetting(c, v->rho90, rho);
    for (ch = 0; ch < 3; ch++) out[ch] *= vg;
}

/* The mean of sensor_point over an n x n grid of points in pixel (x, y); max and min get the
 * points' extreme channel sums. */
static void sensor_grid(const view *v, int x, int y, int n, double acc[3], double *max, double *min)
{
    int s, ch;
    acc[0] = acc[1] = acc[2] = 0;
    *max = 0; *min = HUGE_VAL;
    for (s = 0; s < n * n; s++) {
        double rgb[3], sum;
        sensor_point(v, x - 0.5 + (s % n + 0.5) / n, y - 0.5 + (s / n + 0.5) / n, rgb);
        sum = rgb[0] + rgb[1] + rgb[2];
        if (sum > *max) *max = sum;
        if (sum < *min) *min = sum;
        for (ch = 0; ch < 3; ch++) acc[ch] += rgb[ch] / (n * n);
    }
}

/* The map's part of pixel (x, y)'s exposure into out[3]: the mean over 4 x 4 points in the
 * pixel, or over 16 x 16 where those points differ by more than 4x (a hard edge, where the
 * map's texels are squares that 16 points would cover only to within 1/32 of a pixel). */
static void sensor_pixel(const view *v, int x, int y, float *out)
{
    double acc[3], max, min;
    int ch;
    sensor_grid(v, x, y, 4, acc, &max, &min);
    if (max > 4 * min && max > 0) sensor_grid(v, x, y, 16, acc, &max, &min);
    for (ch = 0; ch < 3; ch++) out[ch] = (float)acc[ch];
}

/* ---- The discs by area: the part of each pixel's square whose rays fall inside a source's
 * disc and the lens's field of view, by subdividing the square until each piece is wholly in or
 * out, or the boundaries crossing it are straight to within DISC_SHIFT_PX, with the lens
 * evaluated at the pieces' corners. Two signed functions bound the part: g, a ray's angle from
 * the disc's centre less its radius, and h, its polar angle less half the field of view. */

#define SQUARE_MARGIN 1.25   /* a square's directions lie within its corners' reach of its centre's, but for the lens's curvature */
#define DISC_SHIFT_PX 1e-4   /* a piece is a leaf when its boundaries, taken as straight, are off by at most this (pixels) */
#define DISC_MIN_DEPTH 1     /* a pixel a boundary crosses is always split */
#define DISC_MAX_DEPTH 10
#define DISC_MAX_PIECES 4096 /* a pixel's pieces for one disc, where a wild lens model would split it without end (a smooth rim takes some hundreds) */
#define DISC_NONE 4.0        /* g and h where the lens model gives no ray: beyond any angle */

/* A point of the image plane: its ray's polar angle and direction by the lens model alone
 * (valid: the model has one), and its image radius. */
typedef struct {
    double d[3], th, rho;
    int valid;
} lens_pt;

/* Kannala-Brandt's forward model: the image radius of polar angle th. */
static double kb_rho(const sim_camera *c, double th)
{
    double t2 = th * th;
    return c->f * th * (1 + t2 * (c->k[0] + t2 * (c->k[1] + t2 * (c->k[2] + t2 * c->k[3]))));
}

/* The lens point at (px, py) of the image plane. */
static void lens_point(const sim_camera *c, double px, double py, lens_pt *p)
{
    double dx = px - c->cx, dy = py - c->cy, ph, st;
    p->rho = sqrt(dx * dx + dy * dy);
    p->th = lens_model_theta(c, p->rho);
    p->valid = p->th >= 0 && p->th < HUGE_VAL; /* not NaN, not -1 */
    /* past KB's largest radius Newton wanders: a ray that does not give back rho is none */
    if (p->valid && c->model == EP_LENS_KB) p->valid = fabs(kb_rho(c, p->th) - p->rho) <= 1e-6 * (1 + p->rho);
    if (!p->valid) return;
    ph = atan2(dy, dx) + c->rot_deg * SIM_PI / 180;
    st = sin(p->th);
    p->d[0] = st * cos(ph); p->d[1] = st * sin(ph); p->d[2] = cos(p->th);
}

/* The angle between unit vectors, by the chord: exact for the small angles of a pixel's pieces. */
static double angle_between(const double a[3], const double b[3])
{
    double x = a[0] - b[0], y = a[1] - b[1], z = a[2] - b[2], h = 0.5 * sqrt(x * x + y * y + z * z);
    return 2 * asin(h < 1 ? h : 1);
}

/* A square's five points (centre, then corners): the one its directions are bounded round (the
 * centre, or the first valid corner where the model gives the centre no ray) into *axis, and
 * the largest angle from it to the other valid points; -1 when none is valid. */
static double square_reach(const lens_pt *const pt[5], const lens_pt **axis)
{
    double reach = -1;
    int i;
    *axis = NULL;
    for (i = 0; i < 5; i++) {
        double a;
        if (!pt[i]->valid) continue;
        if (!*axis) { *axis = pt[i]; reach = 0; continue; }
        a = angle_between((*axis)->d, pt[i]->d);
        if (a > reach) reach = a;
    }
    return reach;
}

/* A vertex of a piece of a triangle, in the triangle's coordinates ((0,0), (1,0), (0,1)), with g and h there. */
typedef struct {
    double x, y, f[2];
} clip_v;

/* The part of polygon in (n vertices) where f[k] is at most 0, into out (up to n + 1 vertices). */
static int clip_half(const clip_v *in, int n, int k, clip_v *out)
{
    int i, m = 0, j;
    for (i = 0; i < n; i++) {
        const clip_v *a = &in[i], *b = &in[(i + 1) % n];
        if (a->f[k] <= 0) out[m++] = *a;
        if ((a->f[k] <= 0) != (b->f[k] <= 0)) { /* the edge crosses f[k] = 0: the signs differ, so fa - fb is not 0 */
            double t = a->f[k] / (a->f[k] - b->f[k]);
            out[m].x = a->x + t * (b->x - a->x); out[m].y = a->y + t * (b->y - a->y);
            for (j = 0; j < 2; j++) out[m].f[j] = a->f[j] + t * (b->f[j] - a->f[j]);
            m++;
        }
    }
    return m;
}

/* The part of a triangle where g and h, linear on it with vertex values f0, f1, f2 ({g, h} each), are at most 0. */
static double tri_inside(const double *f0, const double *f1, const double *f2)
{
    clip_v tri[3] = {{0, 0, {f0[0], f0[1]}}, {1, 0, {f1[0], f1[1]}}, {0, 1, {f2[0], f2[1]}}}, in_g[4], in_both[5];
    double twice = 0;
    int n = clip_half(tri, 3, 0, in_g), i;
    n = clip_half(in_g, n, 1, in_both);
    for (i = 0; i < n; i++) twice += in_both[i].x * in_both[(i + 1) % n].y - in_both[(i + 1) % n].x * in_both[i].y;
    return twice; /* the triangle's own area is 1/2 */
}

/* One disc against a pixel: its centre and angular radius, the lens, and the pieces so far. */
typedef struct {
    const sim_camera *cam;
    double rho90, half_fov;
    const src_now *s;
    long pieces;
} disc_job;

static double disc_square(disc_job *j, double x0, double y0, double size, const lens_pt *const corner[4], int depth);

/* A leaf: the square as four triangles round its centre, g and h linear on each, times the
 * vignetting at the centre; f: the centre's and the corners' {g, h}. */
static double disc_leaf(const disc_job *j, const lens_pt *centre, double f[5][2], double size)
{
    double in = tri_inside(f[0], f[1], f[2]) + tri_inside(f[0], f[2], f[4]) + tri_inside(f[0], f[4], f[3]) + tri_inside(f[0], f[3], f[1]);
    return 0.25 * in * size * size * vignetting(j->cam, j->rho90, centre->rho);
}

/* The square's four quarters: the midpoints of its edges and its centre are their new corners. */
static double disc_split(disc_job *j, double x0, double y0, double size, const lens_pt *const corner[4], const lens_pt *centre, int depth)
{
    double h = 0.5 * size;
    lens_pt top, left, right, bottom;
    const lens_pt *q0[4] = {corner[0], &top, &left, centre}, *q1[4] = {&top, corner[1], centre, &right};
    const lens_pt *q2[4] = {&left, centre, corner[2], &bottom}, *q3[4] = {centre, &right, &bottom, corner[3]};
    lens_point(j->cam, x0 + h, y0, &top);
    lens_point(j->cam, x0, y0 + h, &left);
    lens_point(j->cam, x0 + size, y0 + h, &right);
    lens_point(j->cam, x0 + h, y0 + size, &bottom);
    return disc_square(j, x0, y0, h, q0, depth + 1) + disc_square(j, x0 + h, y0, h, q1, depth + 1) +
           disc_square(j, x0, y0 + h, h, q2, depth + 1) + disc_square(j, x0 + h, y0 + h, h, q3, depth + 1);
}

/* How far the boundary f[.][k] = 0 may be from straight across the square, in pixels: the
 * centre's value off the corners' mean, over the square's angular reach. */
static double bend_px(double f[5][2], int k, double reach, double size)
{
    double mean = 0.25 * (f[1][k] + f[2][k] + f[3][k] + f[4][k]);
    return reach > 0 ? fabs(f[0][k] - mean) / reach * size * 0.70710678118654752 : 0;
}

/* ∫ vignetting · [the ray is in the disc and the field of view] over the square [x0, x0 + size]²
 * (pixels²); corner: its points at (x0, y0), (x0 + size, y0), (x0, y0 + size), (x0 + size, y0 + size).
 * A ray's angle from the axis's ray is at most bound, so g and h differ from the axis's by at most that. */
static double disc_square(disc_job *j, double x0, double y0, double size, const lens_pt *const corner[4], int depth)
{
    lens_pt c;
    const lens_pt *pt[5], *axis;
    double reach, bound, g_ax, h_ax, f[5][2], bend = 0, bend_h;
    int i, valid;
    lens_point(j->cam, x0 + 0.5 * size, y0 + 0.5 * size, &c);
    pt[0] = &c;
    valid = c.valid;
    for (i = 0; i < 4; i++) { pt[i + 1] = corner[i]; valid &= corner[i]->valid; }
    reach = square_reach(pt, &axis);
    if (reach < 0) return 0; /* the model has no ray here */
    bound = reach * SQUARE_MARGIN;
    g_ax = angle_between(axis->d, j->s->d) - j->s->rad;
    h_ax = axis->th - j->half_fov;
    if (g_ax - bound > 0 || h_ax - bound > 0) return 0;
    if (valid && g_ax + bound < 0 && h_ax + bound < 0) return size * size * vignetting(j->cam, j->rho90, c.rho);
    for (i = 0; i < 5; i++) {
        f[i][0] = pt[i]->valid ? angle_between(pt[i]->d, j->s->d) - j->s->rad : DISC_NONE;
        f[i][1] = pt[i]->valid ? pt[i]->th - j->half_fov : DISC_NONE;
    }
    if (g_ax + bound >= 0) bend = bend_px(f, 0, reach, size); /* only the boundaries that may cross count */
    if (h_ax + bound >= 0 && (bend_h = bend_px(f, 1, reach, size)) > bend) bend = bend_h;
    if (depth >= DISC_MAX_DEPTH || ++j->pieces > DISC_MAX_PIECES || (valid && depth >= DISC_MIN_DEPTH && bend <= DISC_SHIFT_PX))
        return disc_leaf(j, &c, f, size);
    return disc_split(j, x0, y0, size, corner, &c, depth);
}

/* Pixel (x, y)'s share of source s: ∫ vignetting · [in the disc, seen] over the pixel (area 1). */
static double disc_pixel(const view *v, const src_now *s, int x, int y)
{
    disc_job j;
    lens_pt p[4];
    const lens_pt *corner[4] = {&p[0], &p[1], &p[2], &p[3]};
    int i;
    j.cam = v->cam; j.rho90 = v->rho90; j.s = s; j.pieces = 0;
    j.half_fov = v->cam->fov_deg * SIM_PI / 360;
    for (i = 0; i < 4; i++) lens_point(v->cam, x - 0.5 + (i & 1), y - 0.5 + (i >> 1), &p[i]);
    return disc_square(&j, x - 0.5, y - 0.5, 1, corner, 0);
}

/* ---- Each pixel's cone (6 doubles): an axis and the angle round it that holds the directions of
 * all the pixel's area (the square's reach widened by SQUARE_MARGIN and 1e-6 rad; -1 where the
 * lens model gives none), with that angle's cosine and sine. Found from the lens points of the
 * pixel's centre and corners, the ones disc_square starts from; rows share their corners. */

/* The lens points of the pixel corners on line py of the sensor (w + 1). */
static void corner_row(const sim_camera *c, double py, lens_pt *row)
{
    int x;
    for (x = 0; x <= c->w; x++) lens_point(c, x - 0.5, py, &row[x]);
}

/* Row y's cones (w·6) from its top and bottom corner rows. */
static void cone_row(const sim_camera *c, int y, const lens_pt *top, const lens_pt *bottom, double *cone)
{
    int x, i;
    for (x = 0; x < c->w; x++, cone += 6) {
        lens_pt centre;
        const lens_pt *pt[5] = {&centre, &top[x], &top[x + 1], &bottom[x], &bottom[x + 1]};
        const lens_pt *axis;
        double reach;
        lens_point(c, x, y, &centre);
        reach = square_reach(pt, &axis);
        if (reach < 0) { cone[3] = -1; continue; }
        for (i = 0; i < 3; i++) cone[i] = axis->d[i];
        cone[3] = reach * SQUARE_MARGIN + 1e-6;
        cone[4] = cos(cone[3]); cone[5] = sin(cone[3]);
    }
}

/* Whether a cone can meet source s's disc: its axis's angle from the disc's centre is at most
 * the cone's angle plus the disc's (widened by 1e-6 rad). */
static int cone_meets(const double *cone, const src_now *s)
{
    if (cone[3] < 0) return 0;
    if (cone[3] + s->rad_w >= SIM_PI) return 1;
    return cone[0] * s->d[0] + cone[1] * s->d[1] + cone[2] * s->d[2] >= cone[4] * s->cos_w - cone[5] * s->sin_w;
}

/* The live sources' light added to pixel (x, y)'s exposure out[3] (the map's part), in the
 * source order: the one arithmetic of sim_burst and the renderer. */
static void add_sources(const view *v, int x, int y, const double *cone, float *out)
{
    double acc[3] = {0, 0, 0};
    unsigned i;
    int ch, any = 0;
    for (i = 0; i < v->nsrc; i++) {
        const src_now *s = &v->src[i];
        double share;
        if (!s->live || !cone_meets(cone, s)) continue;
        share = disc_pixel(v, s, x, y);
        if (share == 0) continue;
        for (ch = 0; ch < 3; ch++) acc[ch] += share * s->gain * v->cam->src[i].rgb[ch];
        any = 1;
    }
    if (any)
        for (ch = 0; ch < 3; ch++) out[ch] = (float)(out[ch] + acc[ch]);
}

/* Scratch for the pixels' cones a row at a time: two corner rows and one row of cones. */
typedef struct {
    lens_pt *top, *bottom;
    double *cone;
} cone_scratch;

static int cone_scratch_init(cone_scratch *k, const sim_camera *c)
{
    k->top = malloc(((size_t)c->w + 1) * sizeof *k->top);
    k->bottom = malloc(((size_t)c->w + 1) * sizeof *k->bottom);
    k->cone = malloc((size_t)c->w * 6 * sizeof *k->cone);
    return !k->top || !k->bottom || !k->cone;
}

static void cone_scratch_free(cone_scratch *k) { free(k->top); free(k->bottom); free(k->cone); }

/* Row y's cones into cone (w·6); rows go in order from 0, each reusing the last one's bottom corners. */
static void cone_scratch_row(cone_scratch *k, const sim_camera *c, int y, double *cone)
{
    lens_pt *t;
    if (y == 0) corner_row(c, -0.5, k->top);
    else { t = k->top; k->top = k->bottom; k->bottom = t; }
    corner_row(c, y + 0.5, k->bottom);
    cone_row(c, y, k->top, k->bottom, cone);
}

/* Every pixel's exposure into e (w·h·3): the map's part, and the live sources' over it. */
static int sensor_render(const view *v, float *e)
{
    const sim_camera *c = v->cam;
    cone_scratch k;
    int x, y;
    if (v->nlive && cone_scratch_init(&k, c)) { cone_scratch_free(&k); return 1; }
    for (y = 0; y < c->h; y++) {
        float *row = e + (size_t)y * c->w * 3;
        for (x = 0; x < c->w; x++) sensor_pixel(v, x, y, row + 3 * x);
        if (!v->nlive) continue;
        cone_scratch_row(&k, c, y, k.cone);
        for (x = 0; x < c->w; x++) add_sources(v, x, y, k.cone + 6 * x, row + 3 * x);
    }
    if (v->nlive) cone_scratch_free(&k);
    return 0;
}

float *sim_sensor_radiance(const sim_camera *c, const float *map, int mw, int mh, double t)
{
    float *e = calloc((size_t)c->w * c->h * 3, sizeof *e);
    view v;
    if (!e) return NULL;
    view_init(&v, c, map, mw, mh, lens_rho(c, SIM_PI / 2), t);
    if (sensor_render(&v, e)) { free(e); return NULL; }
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
    /* the shortest exposure holds the peak at SIM_PEAK_WELL; longer ones, 8 times each,
     * until the darkest 2% reach 1/16 of full well in the longest (or EP_MAX_FRAMES) */
    c->nexp = 1;
    c->times[0] = 1.0 / 64;
    c->gain = peak > 0 ? SIM_PEAK_WELL / (peak * c->times[0]) : 1;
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

/* ---- Exposure: the response and the noise, xorshift64* and Box-Muller seeded by the frame and
 * t. sim_expose_reference is the plain arithmetic; sim_expose finds the same codes faster. */

/* The stream's next 53 random bits. */
static uint64_t rng_bits(uint64_t *s)
{
    *s ^= *s >> 12; *s ^= *s << 25; *s ^= *s >> 27;
    return (*s * 2685821657736338717ull) >> 11;
}

/* The normal deviate that Box-Muller makes of two draws. */
static double normal_exact(uint64_t m1, uint64_t m2)
{
    double u1 = m1 * (1.0 / 9007199254740992.0) + 1e-300, u2 = m2 * (1.0 / 9007199254740992.0);
    return sqrt(-2 * log(u1)) * cos(2 * SIM_PI * u2);
}

static int clampi(long v, int hi) { return v < 0 ? 0 : v > hi ? hi : (int)v; }

static int code_exact(const sim_camera *c, double xe, int zmax) { return clampi(lround(sim_response(c, xe) * zmax), zmax); }

/* One channel value's code by the reference arithmetic: exposure xe, and with noise the draws
 * m[0..3], the shot noise's deviate then the read noise's. */
static int value_exact(const sim_camera *c, double xe, const uint64_t m[4], int zmax)
{
    if (c->full_well > 0) { /* Poisson (as a normal of its variance) plus read noise, in electrons */
        double el = xe * c->full_well;
        if (el > 4 * c->full_well) el = 4 * c->full_well;
        el += sqrt(el > 0 ? el : 0) * normal_exact(m[0], m[1]) + c->read_noise * normal_exact(m[2], m[3]);
        xe = el / c->full_well;
    }
    return code_exact(c, xe, zmax);
}

#define LUT_OCTAVE 256     /* threshold cells an octave: the mantissa's top 8 bits */
#define LUT_OCTAVES 64
#define LUT_BAND 1e-7      /* relative: this near a code's threshold, the exact path decides */
#define NORMAL_ERR 1e-5    /* |normal_fast − normal_exact| stays below 7e-7 (see normal_fast) */
#define NORMAL_MAX 8.6     /* |normal_exact| for a first draw above 0: sqrt(−2 ln 2^−53) = 8.5718 */
#define SIM_LN2 0.69314718055994530942

/* The response as thresholds, in the values' unit (electrons with noise, else exposure): code z
 * from lim[z] on, and certainly z between band_hi[z] and band_lo[z + 1]; cells on a log scale
 * give the code at their lower edge so that finding a value's code takes a step or two. With
 * the tables of normal_fast. */
typedef struct {
    int ok, zmax;
    double scale;               /* exposure 1 in the values' unit: from here up, zmax */
    double cell_lo;             /* a power of two: cells cover [cell_lo, scale) */
    uint64_t cell0;             /* cell_lo's bits >> 44 */
    double lim[1025], band_lo[1025], band_hi[1025];
    uint16_t start[LUT_OCTAVES * LUT_OCTAVE];
    double ln[256], inv[256];   /* ln(1 + j/256), 1 / (1 + j/256) */
    double cs[1024], sn[1024];  /* cos, sin of 2π j/1024 */
} expose_lut;

static uint64_t double_bits(double d) { uint64_t b; memcpy(&b, &d, sizeof b); return b; }
static double bits_double(uint64_t b) { double d; memcpy(&d, &b, sizeof d); return d; }

/* The thresholds from the response's inverse, each checked by the exact code on both sides of
 * its band (the computed curve strays from the true one by ~1e-15, far inside the band); ok
 * stays 0, and every value takes the exact path, when a check fails or the camera is unusual. */
static void lut_init(expose_lut *L, const sim_camera *c)
{
    double p = c->resp_p, k = c->resp_c;
    int z, j, e0, e1, zmax;
    long i;
    L->ok = 0;
    if (c->bits < 1 || c->bits > 10 || !(p > 0) || !(k > 0)) return;
    L->zmax = zmax = (1 << c->bits) - 1;
    L->scale = c->full_well > 0 ? c->full_well : 1;
    if (!(L->scale < HUGE_VAL)) return;
    L->lim[0] = L->band_hi[0] = -HUGE_VAL;
    L->lim[zmax + 1] = L->band_lo[zmax + 1] = HUGE_VAL;
    for (z = 1; z <= zmax; z++) {
        double r = (z - 0.5) / zmax, x = pow(k * r / (1 + k - r), 1 / p);
        if (!(x > 0 && x < 1)) return;
        if (code_exact(c, x * (1 - LUT_BAND / 2), zmax) != z - 1 || code_exact(c, x * (1 + LUT_BAND / 2), zmax) != z) return;
        L->lim[z] = x * L->scale;
        L->band_lo[z] = L->lim[z] * (1 - LUT_BAND);
        L->band_hi[z] = L->lim[z] * (1 + LUT_BAND);
        if (z > 1 && !(L->band_lo[z] > L->band_hi[z - 1])) return;
    }
    frexp(L->lim[1], &e0); e0--; /* 2^e0 <= lim[1] */
    frexp(L->scale, &e1);        /* scale <= 2^e1 */
    if (e1 - e0 > LUT_OCTAVES) e0 = e1 - LUT_OCTAVES; /* below the cells, the exact path */
    if (e0 < -1000) return;
    L->cell_lo = ldexp(1, e0);
    L->cell0 = double_bits(L->cell_lo) >> 44;
    for (i = 0, z = 0; i < (long)(e1 - e0) * LUT_OCTAVE; i++) {
        double edge = bits_double((L->cell0 + (uint64_t)i) << 44);
        while (z < zmax && L->lim[z + 1] <= edge) z++;
        L->start[i] = (uint16_t)z;
    }
    for (j = 0; j < 256; j++) { L->ln[j] = log(1 + j / 256.0); L->inv[j] = 1 / (1 + j / 256.0); }
    for (j = 0; j < 1024; j++) { L->cs[j] = cos(2 * SIM_PI * j / 1024); L->sn[j] = sin(2 * SIM_PI * j / 1024); }
    L->ok = 1;
}

/* The code of every value in [lo, hi], or -1 when they may differ (or lo is NaN). */
static inline int lut_code(const expose_lut *L, double lo, double hi)
{
    int z;
    if (hi < L->band_lo[1]) return 0;
    if (lo >= L->scale) return L->zmax; /* exposure 1 or more: the response is 1 */
    if (!(lo >= L->cell_lo)) return -1;
    z = L->start[(double_bits(lo) >> 44) - L->cell0];
    while (lo >= L->lim[z + 1]) z++;
    return lo >= L->band_hi[z] && hi < L->band_lo[z + 1] ? z : -1;
}

/* normal_exact(m1, m2) for m1 > 0 to within 7e-7: the logarithm from a table of 256 and
 * ln(1 + q) to q⁴ (q < 2^-8: error < 2e-13, so < 7e-7 after the square root near 0); the
 * cosine from a table of 1024 and the angle sum to δ³ (δ < 2π/1024: error < 6e-11). */
static inline double normal_fast(const expose_lut *L, uint64_t m1, uint64_t m2)
{
    uint64_t b = double_bits((double)m1);
    int ex = (int)(b >> 52) - 1023;
    unsigned j = (unsigned)(b >> 44) & 255, a = (unsigned)(m2 >> 43);
    double q = (double)(b & 0xFFFFFFFFFFFull) * (1.0 / 4503599627370496.0) * L->inv[j];
    double y = 2 * ((53 - ex) * SIM_LN2 - L->ln[j] - q * (1 - q * (0.5 - q * (1.0 / 3 - q * 0.25))));
    double d = (double)(m2 & 0x7FFFFFFFFFFull) * (2 * SIM_PI / 9007199254740992.0), d2 = d * d;
    return sqrt(y > 0 ? y : 0) * (L->cs[a] * (1 - 0.5 * d2) - L->sn[a] * d * (1 - d2 * (1.0 / 6)));
}

/* value_exact's code, found from the thresholds: a value that the noise at its largest leaves
 * saturated or black needs no deviates; else the fast deviates and their error bound give an
 * interval, and one clear of every band has the exact path's code. The rest take that path. */
static int value_code(const sim_camera *c, const expose_lut *L, double xe, const uint64_t m[4], int zmax)
{
    int z = -1;
    if (!(c->full_well > 0)) z = lut_code(L, xe, xe);
    else if (m[0] && m[2]) {
        double fw = c->full_well, rn = fabs(c->read_noise), el = xe * fw, sq, spread, elf, err;
        if (el > 4 * fw) el = 4 * fw;
        sq = sqrt(el > 0 ? el : 0);
        spread = (sq + rn) * NORMAL_MAX;
        if (el - spread >= L->band_hi[zmax]) return zmax;
        if (el + spread < L->band_lo[1]) return 0;
        elf = el + ((sq > 0 ? sq * normal_fast(L, m[0], m[1]) : 0) + c->read_noise * normal_fast(L, m[2], m[3]));
        err = (sq + rn) * NORMAL_ERR + fabs(el) * 1e-15; /* the deviates' error, and rounding */
        z = lut_code(L, elf - err, elf + err);
    }
    return z >= 0 ? z : value_exact(c, xe, m, zmax);
}

/* Pixel x of a row in the camera's format, from its codes z[3]. */
static void put_pixel(const sim_camera *c, uint8_t *row, int x, const int z[3])
{
    int ch;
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

/* The burst's frames from the sensor radiance e; L NULL (or not ok): every value the exact way. */
static void expose_with(const sim_camera *c, const expose_lut *L, const float *e, double t, uint8_t *const *frames)
{
    size_t stride = sim_stride(c);
    int zmax = (1 << c->bits) - 1, fast = L && L->ok;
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
                    uint64_t m[4] = {0, 0, 0, 0};
                    if (c->full_well > 0) { m[0] = rng_bits(&rng); m[1] = rng_bits(&rng); m[2] = rng_bits(&rng); m[3] = rng_bits(&rng); }
                    z[ch] = fast ? value_code(c, L, xe, m, zmax) : value_exact(c, xe, m, zmax);
                }
                put_pixel(c, row, x, z);
            }
        }
    }
}

void sim_expose_reference(const sim_camera *c, const float *e, double t, uint8_t *const *frames) { expose_with(c, NULL, e, t, frames); }

void sim_expose(const sim_camera *c, const float *e, double t, uint8_t *const *frames)
{
    expose_lut *L = malloc(sizeof *L); /* without memory, the exact path: the same frames, slower */
    if (L) lut_init(L, c);
    expose_with(c, L, e, t, frames);
    free(L);
}

void sim_burst(const sim_camera *c, const float *map, int mw, int mh, double t, uint8_t *const *frames)
{
    float *e = sim_sensor_radiance(c, map, mw, mh, t);
    if (!e) return;
    sim_expose(c, e, t, frames);
    free(e);
}

void sim_truth(const sim_camera *c, const float *map, int mw, int mh, double t, int pw, int ph, float *out)
{
    ep_image src, dst;
    size_t i, n = (size_t)mw * mh;
    int u, v, j, ch;
    unsigned s;
    double *cover;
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
    /* the sources on top, one at a time: the share of each pixel the disc covers, by solid angle,
     * from 32 x 32 points in each pixel it can reach; then a disc wholly above the horizon is
     * scaled to its exact solid angle (points alone miss a 0.25° sun's energy by up to 10%) */
    cover = malloc((size_t)pw * ph * sizeof *cover);
    if (!cover) return;
    for (s = 0; s < c->nsrc; s++) {
        double d0[3], gain, r = c->src[s].radius_deg * SIM_PI / 180, cr = cos(r), dth = SIM_PI / 2 / ph, dph = 2 * SIM_PI / pw;
        double reach = cos(fmin(SIM_PI, r + hypot(dth, dph))), got = 0, scale = 1;
        sim_source_at(&c->src[s], t, d0, &gain);
        for (v = 0; v < ph; v++)
            for (u = 0; u < pw; u++) {
                double thc = dth * (v + 0.5), phc = dph * (u + 0.5), in = 0, wsum = 0;
                double *f = &cover[(size_t)v * pw + u];
                *f = 0;
                if (sin(thc) * cos(phc) * d0[0] + sin(thc) * sin(phc) * d0[1] + cos(thc) * d0[2] < reach) continue;
                for (j = 0; j < 32 * 32; j++) {
                    double th = dth * (v + (j / 32 + 0.5) / 32), phi = dph * (u + (j % 32 + 0.5) / 32), w = sin(th);
                    in += sin(th) * cos(phi) * d0[0] + sin(th) * sin(phi) * d0[1] + cos(th) * d0[2] >= cr ? w : 0;
                    wsum += w;
                }
                *f = in / wsum;
                got += *f * (cos(dth * v) - cos(dth * (v + 1))) * dph;
            }
        if (acos(d0[2] > 1 ? 1 : d0[2]) + r <= SIM_PI / 2) { /* wholly above the horizon: its exact solid angle */
            if (got <= 0) { /* so small it fell between the points: all of it in the pixel of its centre */
                double th = acos(d0[2] > 1 ? 1 : d0[2]), phi = atan2(d0[1], d0[0]);
                int cv = (int)(th / dth), cu = (int)((phi < 0 ? phi + 2 * SIM_PI : phi) / dph);
                cv = cv < ph ? cv : ph - 1; cu = cu < pw ? cu : pw - 1;
                cover[(size_t)cv * pw + cu] = 1;
                got = (cos(dth * cv) - cos(dth * (cv + 1))) * dph;
            }
            scale = 2 * SIM_PI * (1 - cr) / got;
        }
        for (i = 0; i < (size_t)pw * ph; i++)
            if (cover[i] > 0)
                for (ch = 0; ch < 3; ch++) out[i * 3 + ch] += (float)(scale * cover[i] * gain * c->src[s].rgb[ch]);
    }
    free(cover);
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

/* ---- The renderer: the map's part and the pixels' cones cached, the sources added where they can be seen */

/* Whether the fields the sensor radiance depends on hold the same bits (so -0 and 0 differ,
 * and a NaN matches itself: the arithmetic would see the same numbers). */
static int same_lens(const sim_camera *a, const sim_camera *b)
{
    return a->model == b->model && a->w == b->w && a->h == b->h && !memcmp(&a->cx, &b->cx, sizeof a->cx) &&
           !memcmp(&a->cy, &b->cy, sizeof a->cy) && !memcmp(&a->f, &b->f, sizeof a->f) && !memcmp(a->k, b->k, sizeof a->k) &&
           !memcmp(a->ocam, b->ocam, sizeof a->ocam) && !memcmp(&a->fov_deg, &b->fov_deg, sizeof a->fov_deg) &&
           !memcmp(&a->rot_deg, &b->rot_deg, sizeof a->rot_deg) && !memcmp(a->vig, b->vig, sizeof a->vig);
}

void sim_renderer_free(sim_renderer *r)
{
    free(r->map_part); free(r->radiance); free(r->cone);
    r->map_part = r->radiance = NULL;
    r->cone = NULL;
}

/* The cache for cam's lens and sensor: the map's part of every pixel and every pixel's cone
 * (see cone_row): 0, or 1 without memory (and no cache). */
static int renderer_build(sim_renderer *r, const sim_camera *cam)
{
    size_t n = (size_t)cam->w * cam->h;
    sim_camera bare = *cam;
    cone_scratch k;
    view v;
    int x, y;
    sim_renderer_free(r);
    r->lens = *cam;
    r->rho90 = lens_rho(cam, SIM_PI / 2);
    r->map_part = malloc(n * 3 * sizeof *r->map_part);
    r->radiance = malloc(n * 3 * sizeof *r->radiance);
    r->cone = malloc(n * 6 * sizeof *r->cone);
    if (cone_scratch_init(&k, cam) || !r->map_part || !r->radiance || !r->cone) { cone_scratch_free(&k); sim_renderer_free(r); return 1; }
    bare.nsrc = 0;
    view_init(&v, &bare, r->map, r->mw, r->mh, r->rho90, 0);
    for (y = 0; y < cam->h; y++) {
        for (x = 0; x < cam->w; x++) sensor_pixel(&v, x, y, r->map_part + ((size_t)y * cam->w + x) * 3);
        cone_scratch_row(&k, cam, y, r->cone + (size_t)y * cam->w * 6);
    }
    cone_scratch_free(&k);
    r->builds++;
    return 0;
}

int sim_renderer_init(sim_renderer *r, const sim_camera *cam, const float *map, int mw, int mh)
{
    memset(r, 0, sizeof *r);
    r->map = map; r->mw = mw; r->mh = mh;
    return renderer_build(r, cam);
}

/* The map's part from the cache, and the sources added where a pixel's cone meets a disc: what
 * sensor_render finds, by the same code on the same numbers. */
void sim_renderer_burst(sim_renderer *r, const sim_camera *cam, double t, uint8_t *const *frames)
{
    size_t n = (size_t)cam->w * cam->h, p;
    view v;
    if ((!r->map_part || !same_lens(&r->lens, cam)) && renderer_build(r, cam)) { sim_burst(cam, r->map, r->mw, r->mh, t, frames); return; }
    memcpy(r->radiance, r->map_part, n * 3 * sizeof *r->radiance);
    view_init(&v, cam, r->map, r->mw, r->mh, r->rho90, t);
    if (v.nlive)
        for (p = 0; p < n; p++) add_sources(&v, (int)(p % (size_t)cam->w), (int)(p / (size_t)cam->w), r->cone + 6 * p, r->radiance + 3 * p);
    sim_expose(cam, r->radiance, t, frames);
}
