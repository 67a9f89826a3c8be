/* SPDX-License-Identifier: MIT */
/* The stability scenarios as tests (host): each published method fails where the paper says it
 * does, and the live method, the default for sequences, passes every scenario within the bounds
 * stated here. Deterministic simulated sequences, so the bounds are on measured values, never on
 * time. On the built-in scene and on every map in the directory given. */
#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../port/tools/stability.h"
#include "../port/tools/tools.h"
#include "check.h"

/* The bounds, in the units the measurements print. Every method holds -n (64) in every frame. */
#define LAG_MAX 0            /* frames, after each step (on/off, the local lamp) */
#define FLICKER_RATIO 0.25   /* of Pharr's flicker with the same n, in every scenario */
#define TRACK_MAX 0.6        /* degrees, mean over the frames (flashlight, swing) */
#define MOVE_RATIO 0.25      /* of Pharr's movement, for lights far from the lamp: a lamp that comes on takes lights
                                from the sources' (and past their idle ones, the tree's) within the cap */
#define STILL_RATIO 1.1      /* live's error on the still map, against the centroid tree's with the same n */

static const int all[TRK_COUNT] = {TRK_PHARR, TRK_HEMIGON, TRK_Q2CENTRE, TRK_Q2CENTROID, TRK_LIVE};

static void print_row(const char *map, const scn *s, int m, const stab_result *r)
{
    printf("  %-10s %-10s %-16s err %7.3f%%  flicker %8.4f%%  lag %2d  move %7.3f°  track %7.3f°  lights %5.1f\n", map, s->name,
           trk_name[m], 100 * r->err_mean, 100 * r->flicker, r->lag, r->move_max, r->track_mean, r->lights_mean);
}

/* All scenarios and methods on one map, probes without the camera; real: a captured map (the
 * paper's Q2-Tree finding needs a bulb that the tree does not resolve to single pixels). */
static void run_map(const char *name, const float *map, int mw, int mh, int real)
{
    static stab_result res[SCN_COUNT][TRK_COUNT];
    stab_opts o;
    scn s[SCN_COUNT];
    int k, m;
    static char title[256]; /* check_name keeps pointing at it */
    stab_defaults(&o);
    o.camera = 0;
    for (k = 0; k < SCN_COUNT; k++) {
        scn_setup(&s[k], k, map, mw, mh);
        if (stab_run(&s[k], map, mw, mh, all, TRK_COUNT, &o, res[k])) { printf("FAIL %s: the run failed\n", name); check_failed++; return; }
        for (m = 0; m < TRK_COUNT; m++) print_row(name, &s[k], m, &res[k][m]);
    }
#define R(sc, me) res[sc][me]
    snprintf(title, sizeof title, "%s: Pharr moves distant lights when a lamp switches on (the paper's finding)", name);
    TEST(title) {
        CHECK(R(SCN_LOCAL, TRK_PHARR).move_max > 3 * R(SCN_NOISE, TRK_PHARR).move_max);
        CHECK(R(SCN_LOCAL, TRK_PHARR).move_max > 0.1);
    }
    snprintf(title, sizeof title, "%s: Hemigon's filters lag behind the main light going off and on (the paper's finding)", name);
    TEST(title) CHECK(R(SCN_ONOFF, TRK_HEMIGON).lag >= 2);
    if (real) {
        snprintf(title, sizeof title, "%s: the Q2-Tree with lights at quad centres does not follow the swinging bulb (the paper's finding)", name);
        TEST(title) CHECK(R(SCN_SWING, TRK_Q2CENTRE).track_mean > TRACK_MAX);
    }
    snprintf(title, sizeof title, "%s: live: within %d frames of each step, the error is back within 1.5x of its steady state", name, LAG_MAX);
    TEST(title) {
        CHECK_LE(R(SCN_ONOFF, TRK_LIVE).lag, LAG_MAX);
        CHECK_LE(R(SCN_LOCAL, TRK_LIVE).lag, LAG_MAX);
    }
    snprintf(title, sizeof title, "%s: every method, every scenario, every frame: at most n = %u lights", name, o.n);
    TEST(title)
        for (k = 0; k < SCN_COUNT; k++)
            for (m = 0; m < TRK_COUNT; m++) CHECK_LE(R(k, m).lights_max, o.n);
    snprintf(title, sizeof title, "%s: live: flicker at most %.2f of Pharr's with the same n, in every scenario", name, FLICKER_RATIO);
    TEST(title)
        for (k = 0; k < SCN_COUNT; k++)
            CHECK(R(k, TRK_LIVE).flicker <= FLICKER_RATIO * R(k, TRK_PHARR).flicker);
    snprintf(title, sizeof title, "%s: live: the flashlight and the swinging bulb tracked within %.1f degree", name, TRACK_MAX);
    TEST(title) {
        CHECK(R(SCN_FLASHLIGHT, TRK_LIVE).track_mean < TRACK_MAX);
        CHECK(R(SCN_SWING, TRK_LIVE).track_mean < TRACK_MAX);
    }
    snprintf(title, sizeof title, "%s: live: when the lamp switches on, lights far from it move at most %.2f of Pharr's (the still scene's: %.3f°)", name,
             MOVE_RATIO, R(SCN_NOISE, TRK_LIVE).move_max);
    TEST(title) CHECK(R(SCN_LOCAL, TRK_LIVE).move_max <= MOVE_RATIO * R(SCN_LOCAL, TRK_PHARR).move_max);
    snprintf(title, sizeof title, "%s: live: on the still map, its error within %.1fx of the centroid tree's with the same n (%.3f%%)", name, STILL_RATIO,
             100 * R(SCN_NOISE, TRK_Q2CENTROID).err_mean);
    TEST(title) CHECK(R(SCN_NOISE, TRK_LIVE).err_mean <= STILL_RATIO * R(SCN_NOISE, TRK_Q2CENTROID).err_mean);
#undef R
    for (k = 0; k < SCN_COUNT; k++)
        for (m = 0; m < TRK_COUNT; m++) stab_free(&res[k][m]);
}

/* Every scenario through the simulated camera and fusion: sensor noise, fusion and the remap
 * are in the loop. Live still follows at once while Hemigon lags, and its flicker is at most a
 * quarter of Pharr's wherever the fused probe itself is steadier than that; where the probe
 * flickers more (its own flicker, measured the same way, is printed beside), live's is held to
 * the probe's. */
static void run_camera(const float *map, int mw, int mh)
{
    static const int three[3] = {TRK_PHARR, TRK_HEMIGON, TRK_LIVE};
    static char title[256];
    stab_result res[SCN_COUNT][3];
    stab_opts o;
    scn s[SCN_COUNT];
    int k, r[SCN_COUNT];
    stab_defaults(&o);
    for (k = 0; k < SCN_COUNT; k++) {
        scn_setup(&s[k], k, map, mw, mh);
        if ((r[k] = stab_run(&s[k], map, mw, mh, three, 3, &o, res[k])) != 0) continue;
        print_row("camera", &s[k], TRK_PHARR, &res[k][0]);
        print_row("camera", &s[k], TRK_HEMIGON, &res[k][1]);
        print_row("camera", &s[k], TRK_LIVE, &res[k][2]);
        printf("  camera     %-10s the fused probe's own flicker %.4f%%, live's %.4f%%, a quarter of Pharr's %.4f%%\n", s[k].name,
               100 * res[k][2].probe_flicker, 100 * res[k][2].flicker, 100 * FLICKER_RATIO * res[k][0].flicker);
    }
    TEST("built-in scene through the camera: every scenario runs") for (k = 0; k < SCN_COUNT; k++) CHECK_EQ(r[k], 0);
    TEST("built-in scene through the camera: live follows the main light at once (lag 0), Hemigon lags 2 or more")
        if (!r[SCN_ONOFF] && !r[SCN_LOCAL]) {
            CHECK(res[SCN_ONOFF][1].lag >= 2);
            CHECK_LE(res[SCN_ONOFF][2].lag, LAG_MAX);
            CHECK_LE(res[SCN_LOCAL][2].lag, LAG_MAX);
        }
    snprintf(title, sizeof title, "built-in scene through the camera: live's flicker at most %.2f of Pharr's, or the fused probe's own where that is more", FLICKER_RATIO);
    TEST(title)
        for (k = 0; k < SCN_COUNT; k++)
            if (!r[k]) {
                double bound = FLICKER_RATIO * res[k][0].flicker;
                CHECK(res[k][2].flicker <= (res[k][2].probe_flicker > bound ? res[k][2].probe_flicker : bound));
            }
    TEST("built-in scene through the camera: every frame at most n lights, the flashlight and the bulb tracked within 0.6 degree")
        for (k = 0; k < SCN_COUNT; k++)
            if (!r[k]) {
                CHECK_LE(res[k][0].lights_max, o.n);
                CHECK_LE(res[k][1].lights_max, o.n);
                CHECK_LE(res[k][2].lights_max, o.n);
                if (k == SCN_FLASHLIGHT || k == SCN_SWING) CHECK(res[k][2].track_mean < TRACK_MAX);
            }
    for (k = 0; k < SCN_COUNT; k++)
        if (!r[k]) { stab_free(&res[k][0]); stab_free(&res[k][1]); stab_free(&res[k][2]); }
}

int main(int argc, char **argv)
{
    int mw, mh;
    float *map = load_map(NULL, 512, &mw, &mh);
    if (!map) return 1;
    printf("stability: six scenarios, 60 frames each, 64 lights on a 360x90 probe\n");
    run_map("built-in", map, mw, mh, 0);
    run_camera(map, mw, mh);
    free(map);
    if (argc > 1) {
        DIR *d = opendir(argv[1]);
        struct dirent *e;
        char path[1024];
        char *names[64];
        int n = 0, i, j;
        while (d && (e = readdir(d)) && n < 64) {
            size_t l = strlen(e->d_name);
            if (l > 4 && !strcmp(e->d_name + l - 4, ".hdr")) names[n++] = strdup(e->d_name);
        }
        if (d) closedir(d);
        for (i = 1; i < n; i++) for (j = i; j > 0 && strcmp(names[j - 1], names[j]) > 0; j--) { char *t = names[j]; names[j] = names[j - 1]; names[j - 1] = t; }
        for (i = 0; i < n; i++) {
            snprintf(path, sizeof path, "%s/%s", argv[1], names[i]);
            if ((map = load_map(path, 512, &mw, &mh))) {
                run_map(names[i], map, mw, mh, 1);
                free(map);
            } else check_failed++;
            free(names[i]);
        }
        if (!d) printf("  (no directory %s: the built-in scene only)\n", argv[1]);
    }
    return check_summary("stability");
}
