/* SPDX-License-Identifier: MIT */
/* The light budget (host): -n is a cap for every method, in every frame, on any map. Random
 * full-sphere maps of 0 to 64 discs (radius 0.5 to 10°, up to 2^20 times the background, some
 * overlapping, some at the poles and on the horizon); every method at n in {8, 16, 24, 64, 255},
 * single frames and sequences of moving discs: each frame gives at most n lights, their power
 * within 1e-5 of the map's (Hemigon's on single maps, without its low-pass filters, which drop
 * and blend samples by design; live's within 1e-3 in sequences, where it smooths), and no error. And the four-disc scene on which live once failed
 * with "buffer too small", as a named regression. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../port/linux/track.h"
#include "../port/tools/eval.h"
#include "../port/sim/scene.h"
#include "check.h"

#define BG_PI 3.14159265358979323846
#define MAP_W 256
#define MAP_H 128
#define POWER_MAX 1e-5   /* relative, Σ light luminance against the map's ∫ Y dω */
#define POWER_SMOOTHED 1e-3 /* live in a sequence: its smoother keeps part of a light's last power where the change
                               is within the noise it assumes (1% a pixel) */
#define MAPS 24          /* random maps, each a single frame and a sequence */
#define SEQ_FRAMES 8

static const unsigned counts[] = {8, 16, 24, 64, 255};
#define NCOUNTS (sizeof counts / sizeof counts[0])

static uint64_t rng_s = 0x9E3779B97F4A7C15ull;
static double urand(void) /* xorshift64*, uniform in [0, 1) */
{
    rng_s ^= rng_s >> 12; rng_s ^= rng_s << 25; rng_s ^= rng_s >> 27;
    return (double)((rng_s * 2685821657736338717ull) >> 11) / 9007199254740992.0;
}

typedef struct { double theta, phi, radius, rgb[3], dtheta, dphi; } disc;

/* Maps that once made a method fail, each a frame f of its own: a single lit pixel on black, a
 * pixel 1e10 over a uniform 1, a lit horizon row on black, and a map black every other frame. */
enum { SPECIAL_NONE, SPECIAL_PIXEL, SPECIAL_SPIKE, SPECIAL_ROW, SPECIAL_BLINK };
static int special;

static void dir_of(double theta, double phi, double d[3]) { d[0] = sin(theta) * cos(phi); d[1] = sin(theta) * sin(phi); d[2] = cos(theta); }

/* The map at frame f: a background and the discs, each pixel from 2 x 2 samples, and a disc
 * that covers no sample put into its nearest pixel, so that none is lost. */
static void render(float *map, double bg, const disc *d, unsigned nd, unsigned f)
{
    static double (*sample)[3]; /* each pixel's four sample directions, once */
    unsigned u, v, k, s, c;
    if (!sample && (sample = malloc(sizeof *sample * MAP_W * MAP_H * 4)))
        for (v = 0; v < MAP_H; v++)
            for (u = 0; u < MAP_W; u++)
                for (s = 0; s < 4; s++)
                    dir_of(BG_PI * (v + 0.25 + 0.5 * (s >> 1)) / MAP_H, 2 * BG_PI * (u + 0.25 + 0.5 * (s & 1)) / MAP_W, sample[((size_t)v * MAP_W + u) * 4 + s]);
    if (!sample) { fprintf(stderr, "out of memory\n"); exit(1); }
    for (k = 0; k < (unsigned)MAP_W * MAP_H * 3; k++) map[k] = (float)(special == SPECIAL_SPIKE ? 1 : special ? 0 : bg);
    if (special == SPECIAL_PIXEL || special == SPECIAL_SPIKE) /* a pixel that walks along a row */
        for (c = 0; c < 3; c++) map[((size_t)(MAP_H / 5) * MAP_W + 7 * f % MAP_W) * 3 + c] = special == SPECIAL_PIXEL ? 1000.0f : 1e10f;
    if (special == SPECIAL_ROW) for (u = 0; u < MAP_W * 3; u++) map[(size_t)(MAP_H / 2) * MAP_W * 3 + u] = 1000.0f;
    if (special == SPECIAL_BLINK && f % 2) return;
    for (k = 0; k < nd; k++) {
        double th = d[k].theta + f * d[k].dtheta, ph = d[k].phi + f * d[k].dphi, cd[3], cr = cos(d[k].radius * BG_PI / 180);
        unsigned hit = 0;
        if (th < 0) th = -th;
        if (th > BG_PI) th = 2 * BG_PI - th;
        dir_of(th, ph, cd);
        for (v = 0; v < MAP_H; v++)
            for (u = 0; u < MAP_W; u++)
                for (s = 0; s < 4; s++) {
                    const double *p = sample[((size_t)v * MAP_W + u) * 4 + s];
                    if (p[0] * cd[0] + p[1] * cd[1] + p[2] * cd[2] < cr) continue;
                    for (c = 0; c < 3; c++) map[((size_t)v * MAP_W + u) * 3 + c] += (float)(d[k].rgb[c] / 4);
                    hit++;
                }
        if (!hit) { /* smaller than a sample: its power into the nearest pixel */
            unsigned pv = (unsigned)(th / BG_PI * MAP_H), pu = (unsigned)(fmod(ph / (2 * BG_PI) + 1, 1) * MAP_W);
            double r = d[k].radius * BG_PI / 180, pix = 2 * BG_PI / MAP_W * (cos(BG_PI * pv / MAP_H) - cos(BG_PI * (pv + 1) / MAP_H));
            if (pv >= MAP_H) pv = MAP_H - 1;
            if (pu >= MAP_W) pu = MAP_W - 1;
            for (c = 0; c < 3; c++) map[((size_t)pv * MAP_W + pu) * 3 + c] += (float)(d[k].rgb[c] * BG_PI * r * r / pix);
        }
    }
}

/* ∫ Y dω of the map as the methods see it (the stored integers). */
static double map_power(const ep_image *im)
{
    double p = 0;
    unsigned u, v;
    for (v = 0; v < im->h; v++) {
        double dw = 2 * BG_PI / im->w * (cos(BG_PI * v / im->h) - cos(BG_PI * (v + 1) / im->h));
        for (u = 0; u < im->w; u++) {
            size_t i = (size_t)v * im->w + u;
            double c[3] = {ev_px(im, i, 0), ev_px(im, i, 1), ev_px(im, i, 2)};
            p += ev_luminance(c) * dw;
        }
    }
    return p;
}

static double lights_power(const ep_lightset *ls)
{
    double p = 0;
    uint32_t i;
    for (i = 0; i < ls->count; i++) {
        double c[3] = {ldexp(ls->light[i].rgb[0], ls->rgb_log2), ldexp(ls->light[i].rgb[1], ls->rgb_log2), ldexp(ls->light[i].rgb[2], ls->rgb_log2)};
        p += ev_luminance(c);
    }
    return p;
}

/* The worst of a run: the most lights past n, the worst power error, and the first failure. */
typedef struct { unsigned over, frames, errors; double power; char why[160]; } worst;

/* Every method at every count over frames of the scene (bg, discs); the worst into w[method]. */
static void run_scene(const char *what, double bg, const disc *d, unsigned nd, unsigned frames, worst *w)
{
    static float map[MAP_W * MAP_H * 3];
    static uint32_t px[MAP_W * MAP_H * 3];
    ep_image im;
    trk t[TRK_COUNT][NCOUNTS];
    trk_opts o;
    unsigned m, k, f;
    trk_defaults(&o);
    o.unfiltered = frames == 1; /* Hemigon's sampler alone on a single map; its filters on a sequence */
    ep_image_init(&im, px, MAP_W * MAP_H, MAP_W, MAP_H, EP_SPHERE);
    for (m = 0; m < TRK_COUNT; m++)
        for (k = 0; k < NCOUNTS; k++)
            if (trk_init(&t[m][k], (int)m, counts[k], &o)) { w[m].errors++; snprintf(w[m].why, sizeof w[m].why, "%s: init at %u", what, counts[k]); }
    for (f = 0; f < frames; f++) {
        double truth;
        render(map, bg, d, nd, f);
        scene_store(&im, map);
        truth = map_power(&im);
        for (m = 0; m < TRK_COUNT; m++)
            for (k = 0; k < NCOUNTS; k++) {
                double pe;
                w[m].frames++;
                if (!t[m][k].ls.light) continue;
                if (trk_frame(&t[m][k], &im)) {
                    if (!w[m].errors++) snprintf(w[m].why, sizeof w[m].why, "%s, frame %u, n %u: failed", what, f, counts[k]);
                    continue;
                }
                if (t[m][k].ls.count > counts[k]) {
                    if (t[m][k].ls.count - counts[k] > w[m].over) w[m].over = t[m][k].ls.count - counts[k];
                    snprintf(w[m].why, sizeof w[m].why, "%s, frame %u: %u lights for n %u", what, f, t[m][k].ls.count, counts[k]);
                }
                if (m == TRK_HEMIGON && frames > 1) continue; /* its filters drop and blend samples, power too, by design */
                if (truth == 0) { /* a black frame: no lights, and no error */
                    if (t[m][k].ls.count && !w[m].errors++) snprintf(w[m].why, sizeof w[m].why, "%s, frame %u: lights on a black map", what, f);
                    continue;
                }
                pe = fabs(lights_power(&t[m][k].ls) / truth - 1);
                if (pe > w[m].power) w[m].power = pe;
            }
    }
    for (m = 0; m < TRK_COUNT; m++) for (k = 0; k < NCOUNTS; k++) trk_free(&t[m][k]);
}

/* A random scene: 0..64 discs; a few at the poles or on the horizon, a few overlapping another. */
static unsigned random_scene(double *bg, disc *d, int moving)
{
    unsigned nd = (unsigned)(urand() * 65), k, c;
    *bg = pow(2, -8 + 8 * urand());
    for (k = 0; k < nd; k++) {
        double where = urand(), level = *bg * pow(2, 20 * urand());
        d[k].theta = where < 0.1 ? 0.02 * urand() : where < 0.2 ? BG_PI - 0.02 * urand() : where < 0.35 ? BG_PI / 2 + 0.02 * (urand() - 0.5) : acos(1 - 2 * urand());
        d[k].phi = 2 * BG_PI * urand();
        if (k && urand() < 0.2) { d[k].theta = d[k - 1].theta + 0.03 * (urand() - 0.5); d[k].phi = d[k - 1].phi + 0.03 * (urand() - 0.5); }
        d[k].radius = 0.5 + 9.5 * urand() * urand(); /* most of them small */
        for (c = 0; c < 3; c++) d[k].rgb[c] = level * (0.3 + 0.7 * urand());
        d[k].dtheta = moving ? (urand() - 0.5) * 0.1 : 0; /* up to ±3° a frame */
        d[k].dphi = moving ? (urand() - 0.5) * 0.1 : 0;
    }
    return nd;
}

static void report(const char *title, const worst *w, int sequence)
{
    unsigned m;
    for (m = 0; m < TRK_COUNT; m++)
        printf("  %-16s %5u frames: %u errors, at most %u lights past n, worst power %.2e%s%s\n", trk_name[m], w[m].frames, w[m].errors,
               w[m].over, w[m].power, w[m].why[0] ? "; " : "", w[m].why);
    TEST(title)
        for (m = 0; m < TRK_COUNT; m++) {
            CHECK_EQ(w[m].errors, 0);
            CHECK_EQ(w[m].over, 0);
            CHECK(w[m].power <= (sequence && m == TRK_LIVE ? POWER_SMOOTHED : POWER_MAX));
        }
}

int main(void)
{
    static disc d[64];
    worst w[TRK_COUNT];
    double bg;
    unsigned i, nd;
    printf("budget: every method at n = 8, 16, 24, 64 and 255 on %d random maps of discs, still and moving (%ux%u)\n", MAPS, MAP_W, MAP_H);
    memset(w, 0, sizeof w);
    { /* the four-disc scene: 0.05 everywhere, four discs of 2.5° at 200, 25 to 85° from the zenith */
        static const double elev[4] = {31, 47, 62, 78}, az[4] = {10, 100, 190, 280};
        for (i = 0; i < 4; i++) {
            d[i].theta = (90 - elev[i]) * BG_PI / 180; d[i].phi = az[i] * BG_PI / 180; d[i].radius = 2.5;
            d[i].rgb[0] = d[i].rgb[1] = d[i].rgb[2] = 200;
            d[i].dtheta = 0; d[i].dphi = 0.02; /* and then moving, 1.1° a frame */
        }
        run_scene("four discs", 0.05, d, 4, SEQ_FRAMES, w);
        report("the four-disc scene (four 2.5° discs at 4000 times the background, moving): every method, every count, every frame within n", w, 1);
    }
    memset(w, 0, sizeof w);
    for (i = 0; i < MAPS; i++) {
        char what[32];
        nd = random_scene(&bg, d, 0);
        snprintf(what, sizeof what, "map %u (%u discs)", i, nd);
        run_scene(what, bg, d, nd, 1, w);
    }
    report("random maps, single frames: at most n lights, power within 1e-5, no error", w, 0);
    memset(w, 0, sizeof w);
    for (i = 0; i < MAPS / 3; i++) {
        char what[32];
        nd = random_scene(&bg, d, 1);
        snprintf(what, sizeof what, "sequence %u (%u discs)", i, nd);
        run_scene(what, bg, d, nd, SEQ_FRAMES, w);
    }
    report("random sequences of moving discs: every frame at most n lights, power within 1e-5 (live's 1e-3), no error", w, 1);
    memset(w, 0, sizeof w);
    for (i = 0; i < MAPS / 2; i++) { /* on black: the lights are all in a few small quads, and dark quads abound */
        char what[32];
        unsigned k;
        nd = 1 + random_scene(&bg, d, i % 2) % 5;
        for (k = 0; k < nd; k++) d[k].radius = 0.5 + 2.5 * urand();
        snprintf(what, sizeof what, "dark %u (%u discs)", i, nd);
        run_scene(what, 0, d, nd, i % 2 ? SEQ_FRAMES : 1, w);
    }
    report("small discs on black, single frames and sequences: at most n lights, no error (power as above)", w, 1);
    {
        static const char *const name[] = {"", "a lit pixel walking on black", "a pixel 1e10 over a uniform 1", "a lit horizon row on black",
                                           "discs on black, every other frame black"};
        for (special = SPECIAL_PIXEL; special <= SPECIAL_BLINK; special++) {
            char title[160];
            memset(w, 0, sizeof w);
            nd = random_scene(&bg, d, 1) % 4 + 1;
            run_scene(name[special], 0, d, nd, SEQ_FRAMES, w);
            snprintf(title, sizeof title, "%s: every method, every count, every frame within n, and no error", name[special]);
            report(title, w, 1);
        }
        special = SPECIAL_NONE;
    }
    return check_summary("budget");
}
