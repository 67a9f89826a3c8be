/* SPDX-License-Identifier: MIT */
/* `envprobe multicam`: the paper's Figure 8 in simulation. Four cameras at the corners of a
 * 1 m square and a reference camera at its centre see a distant map plus two near lights at a
 * distance from the centre; the lights merged from the corners are judged against the centre's
 * map with DESIGN.md's metrics, for each distance: Algorithm 2 on the corners' trees, the
 * per-pixel average of their probes with a tree built from scratch (what the paper compares
 * with), one corner alone, the PDF merge of their Pharr samples, and Algorithm 2 with the near
 * lights triangulated and given back as point lights. --write stores the five probes. */
#include "merge.h"
#include "tools.h"
#include "eval.h"
#include "../sim/scene.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MC_PI 3.14159265358979323846
#define MC_ORDER 6 /* nside 64, as the device's trees */

static const double mc_corner[4][3] = {{-0.5, -0.5, 0}, {0.5, -0.5, 0}, {-0.5, 0.5, 0}, {0.5, 0.5, 0}};

/* The two near lights at distance d from the centre, each a sphere of 4% of d (so it keeps its
 * angular size, 2.3°, and only the parallax changes with d), bright enough that at the centre
 * they bring 30% and 15% of the map's power. */
static void mc_points(double d, double map_power, scene_point *pt)
{
    static const double el[2] = {40, 65}, az[2] = {35, 220}, share[2] = {0.30, 0.15}, col[2][3] = {{1, 0.85, 0.6}, {0.7, 0.8, 1}};
    unsigned i, c;
    for (i = 0; i < 2; i++) {
        double t = (90 - el[i]) * MC_PI / 180, p = az[i] * MC_PI / 180, y = 0.2126 * col[i][0] + 0.7152 * col[i][1] + 0.0722 * col[i][2];
        pt[i].pos[0] = d * sin(t) * cos(p); pt[i].pos[1] = d * sin(t) * sin(p); pt[i].pos[2] = d * cos(t);
        pt[i].radius_m = 0.04 * d;
        for (c = 0; c < 3; c++) pt[i].rgb[c] = share[i] * map_power * d * d * col[i][c] / y;
    }
}

static double map_power(const float *m, int w, int h)
{
    double p = 0;
    int u, v;
    for (v = 0; v < h; v++) {
        double om = 2 * MC_PI / w * (cos(MC_PI * v / h) - cos(MC_PI * (v + 1) / h));
        for (u = 0; u < w; u++) {
            const float *x = m + 3 * ((size_t)v * w + u);
            p += (0.2126 * x[0] + 0.7152 * x[1] + 0.0722 * x[2]) * om;
        }
    }
    return p;
}

static int to_image(const float *rgb, int w, int h, ep_image *im)
{
    im->cap_px = (size_t)w * h;
    if (!(im->px = malloc(im->cap_px * 3 * sizeof *im->px))) return 1;
    ep_image_init(im, im->px, im->cap_px, (uint16_t)w, (uint16_t)h, EP_SPHERE);
    scene_store(im, rgb);
    return 0;
}

/* A camera's compact tree of n lights, as a device sends it. */
static int mc_tree(const ep_image *im, uint32_t n, ep_q2compact *c, size_t *bytes)
{
    ep_hpx_map m;
    ep_q2tree t = {0};
    size_t words = ep_hpx_map_words(MC_ORDER, im->w);
    uint64_t *work = malloc(words * sizeof *work);
    ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(n));
    ep_buf b;
    ep_err e;
    b.cap = (size_t)ep_q2_nodes(n) * 80 + 64; b.len = 0; b.buf = malloc(b.cap);
    e = work && nodes && b.buf ? ep_hpx_map_build(&m, im, MC_ORDER, work, words) : EP_E_SPACE;
    if (e == EP_OK) e = ep_q2_build(&t, &m, n, nodes, ep_q2_nodes(n));
    if (e == EP_OK) e = ep_q2_write_frame(&t, 0, 0, ep_buf_write, &b);
    c->cap = ep_q2_nodes(n);
    c->leaf = malloc(sizeof *c->leaf * c->cap);
    if (e == EP_OK) e = ep_q2_parse(b.buf, b.len, c);
    if (bytes) *bytes = b.len;
    free(work); free(nodes); free(b.buf);
    return e != EP_OK;
}

static int mc_pharr(const ep_image *im, uint32_t n, ep_lightset *ls)
{
    ep_pharr ph;
    size_t words = ep_pharr_work_words(im->w, im->h);
    uint32_t *work = malloc(words * sizeof *work);
    ep_err e;
    ls->light = malloc(sizeof *ls->light * n); ls->cap = n;
    e = ep_pharr_build(&ph, im, work, words);
    if (e == EP_OK) e = ep_pharr_sample(&ph, n, ls);
    free(work);
    return e != EP_OK;
}

static double mc_eval(const ep_image *truth, const ep_lightset *ls, double *occluded)
{
    ev_light *el = malloc(sizeof *el * (ls->count + 1));
    ev_result r;
    size_t n = ev_from_lightset(ls, el);
    ev_evaluate(truth, el, n, &r);
    free(el);
    *occluded = r.occluded;
    return r.diffuse;
}

static int mc_write(const char *dir, const char *name, const float *rgb, int w, int h, int upper)
{
    char path[1024];
    ep_image im;
    int r;
    if (to_image(rgb, w, h, &im)) return fail("out of memory");
    if (upper) { /* a device sees the upper hemisphere only: its reference has nothing below */
        memset(im.px + (size_t)w * (h / 2) * 3, 0, (size_t)w * (h - h / 2) * 3 * sizeof *im.px);
    }
    snprintf(path, sizeof path, "%s/%s", dir, name);
    r = write_hdr(path, &im);
    free(im.px);
    return r;
}

int cmd_multicam(int argc, char **argv)
{
    const char *hdr = NULL, *dir = NULL;
    double dist[16] = {1, 1.5, 2, 3, 5, 10}, write_d = 2;
    unsigned nd = 6, i, j, c;
    long n = 64, width = 512;
    int w, h;
    float *map;
    double P;
    for (i = 0; i < (unsigned)argc; i++) {
        const char *a = argv[i], *v = i + 1 < (unsigned)argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--hdr") && v) { hdr = v; i++; }
        else if (!strcmp(a, "-n") && v) { if (!parse_count(v, 12, 4096, &n)) return fail("-n is 12 to 4096 lights, not '%s'", v); i++; }
        else if (!strcmp(a, "--width") && v) { if (!parse_count(v, 64, 2048, &width)) return fail("--width is 64 to 2048 (the built-in map's), not '%s'", v); i++; }
        else if (!strcmp(a, "--distances") && v) {
            const char *p = v;
            nd = 0;
            while (*p && nd < 16) {
                char *end;
                dist[nd] = strtod(p, &end);
                if (end == p || !(dist[nd] >= 0.75 && dist[nd] <= 1e6) || (*end && *end != ',')) /* NaN fails both tests */
                    return fail("--distances wants metres from 0.75 to 1e6, comma-separated (the corners are 0.71 m from the centre), not '%s'", v);
                nd++;
                p = *end ? end + 1 : end;
            }
            i++;
        } else if (!strcmp(a, "--write") && v) { dir = v; i++; }
        else if (!strcmp(a, "--distance") && v) {
            char *end;
            write_d = strtod(v, &end);
            if (end == v || *end || !(write_d >= 0.75 && write_d <= 1e6)) return fail("--distance wants metres from 0.75 to 1e6, not '%s'", v);
            i++;
        }
        else return fail("multicam: unknown option '%s'\nusage: envprobe multicam [--hdr FILE] [-n N] [--distances D1,D2,...] [--write DIR [--distance D]]", a);
    }
    if (!(map = load_map(hdr, (int)width, &w, &h))) return 1;
    P = map_power(map, w, h);
    if (dir) { /* the five probes for devices: cornerK.hdr, centre.hdr, and centre_upper.hdr (the hemisphere a device sees) */
        scene_point pt[2];
        static const char *const name[4] = {"corner0.hdr", "corner1.hdr", "corner2.hdr", "corner3.hdr"};
        double o[3] = {0, 0, 0};
        float *m;
        int r = 0;
        mc_points(write_d, P, pt);
        for (j = 0; j < 4 && !r; j++) {
            if (!(m = scene_near(map, w, h, pt, 2, mc_corner[j]))) { free(map); return fail("out of memory"); }
            r = mc_write(dir, name[j], m, w, h, 0);
            free(m);
        }
        if (!r && (m = scene_near(map, w, h, pt, 2, o))) {
            r = mc_write(dir, "centre.hdr", m, w, h, 0) || mc_write(dir, "centre_upper.hdr", m, w, h, 1);
            free(m);
        }
        printf("multicam: wrote %s/corner0..3.hdr, centre.hdr and centre_upper.hdr: near lights %.2f m from the centre at (%.3f, %.3f, %.3f) and (%.3f, %.3f, %.3f)\n", dir,
               write_d, pt[0].pos[0], pt[0].pos[1], pt[0].pos[2], pt[1].pos[0], pt[1].pos[1], pt[1].pos[2]);
        free(map);
        return r;
    }
    printf("multicam: %s, %ld lights; four cameras at the corners of a 1 m square, the reference at its centre;\n"
           "two near lights (spheres of 2.3 degrees, 30%% and 15%% of the map's power at the centre) at each distance\n",
           hdr ? hdr : "the built-in scene", n);
    printf("diffuse error against the centre's map (occluded in brackets):\n");
    printf("%8s %16s %16s %16s %16s %16s %16s %9s\n", "distance", "centre's own", "q2 merge", "probe average", "one corner", "pdf merge", "q2 merge+near", "position");
    for (i = 0; i < nd; i++) {
        scene_point pt[2];
        double o[3] = {0, 0, 0}, wq[4] = {0.25, 0.25, 0.25, 0.25}, e[6], oc[6], poserr = 0;
        ep_image cam[4], centre, avg_im;
        ep_q2compact trees[4], own, single, near_trees[4];
        const ep_q2compact *tp[4];
        ep_lightset pharr[4], ls;
        const ep_lightset *sp[4];
        ep_q2merge_info info;
        float *avg = calloc((size_t)w * h * 3, sizeof *avg), *m;
        mg_point found[MG_MAX_POINTS];
        mg_near_cfg cfg;
        unsigned np;
        uint32_t wi[4] = {1, 1, 1, 1};
        mc_points(dist[i], P, pt);
        for (j = 0; j < 4; j++) {
            size_t q;
            m = scene_near(map, w, h, pt, 2, mc_corner[j]);
            for (q = 0; q < (size_t)w * h * 3; q++) avg[q] += m[q] / 4;
            to_image(m, w, h, &cam[j]);
            free(m);
            if (mc_tree(&cam[j], 4 * (uint32_t)n, &trees[j], NULL)) return fail("multicam: camera %u's tree failed", j);
            tp[j] = &trees[j];
            mc_pharr(&cam[j], (uint32_t)n, &pharr[j]);
            sp[j] = &pharr[j];
        }
        m = scene_near(map, w, h, pt, 2, o);
        to_image(m, w, h, &centre);
        free(m);
        to_image(avg, w, h, &avg_im);
        free(avg);
        ls.cap = ep_q2_count((uint32_t)n) + 2 + MG_MAX_POINTS;
        ls.light = malloc(sizeof *ls.light * ls.cap);
        /* the centre's own tree: what a camera at the target would give */
        if (mc_tree(&centre, (uint32_t)n, &own, NULL)) return fail("multicam: the centre's tree failed");
        ep_q2c_lights(&own, EP_PLACE_CENTROID, &ls);
        e[0] = mc_eval(&centre, &ls, &oc[0]);
        mg_merge_q2(tp, wq, 4, (uint32_t)n, EP_PLACE_CENTROID, &ls, NULL, &info);
        e[1] = mc_eval(&centre, &ls, &oc[1]);
        if (mc_tree(&avg_im, (uint32_t)n, &single, NULL)) return fail("multicam: the averaged camera's tree failed");
        ep_q2c_lights(&single, EP_PLACE_CENTROID, &ls);
        e[2] = mc_eval(&centre, &ls, &oc[2]);
        free(single.leaf);
        if (mc_tree(&cam[0], (uint32_t)n, &single, NULL)) return fail("multicam: camera 0's single tree failed");
        ep_q2c_lights(&single, EP_PLACE_CENTROID, &ls);
        e[3] = mc_eval(&centre, &ls, &oc[3]);
        free(single.leaf);
        {
            ep_lightset pm;
            pm.light = malloc(sizeof *pm.light * n); pm.cap = (uint32_t)n;
            ep_lights_merge(sp, wi, 4, &pm);
            e[4] = mc_eval(&centre, &pm, &oc[4]);
            free(pm.light);
        }
        /* near lights triangulated from the trees, the rest merged */
        for (j = 0; j < 4; j++) {
            near_trees[j] = trees[j];
            near_trees[j].leaf = malloc(sizeof *trees[j].leaf * trees[j].cap);
            memcpy(near_trees[j].leaf, trees[j].leaf, sizeof *trees[j].leaf * trees[j].count);
            tp[j] = &near_trees[j];
        }
        mg_near_defaults(&cfg);
        np = mg_near(near_trees, mc_corner, 4, &cfg, found);
        mg_merge_q2(tp, wq, 4, (uint32_t)n, EP_PLACE_CENTROID, &ls, NULL, &info);
        mg_points_as_lights(found, np, o, &ls);
        e[5] = mc_eval(&centre, &ls, &oc[5]);
        for (j = 0; j < 2; j++) { /* each true light's nearest triangulated point */
            double best = 1e9;
            unsigned q;
            for (q = 0; q < np; q++) {
                double dd = 0;
                for (c = 0; c < 3; c++) dd += (found[q].pos[c] - pt[j].pos[c]) * (found[q].pos[c] - pt[j].pos[c]);
                if (sqrt(dd) < best) best = sqrt(dd);
            }
            if (best > poserr) poserr = best;
        }
        printf("%7.2fm", dist[i]);
        for (j = 0; j < 6; j++) printf("  %6.3f%% (%5.2f%%)", 100 * e[j], 100 * oc[j]);
        if (np >= 2 && poserr < 1e8) printf(" %7.1fcm", 100 * poserr); else printf(" %9s", "not found");
        printf("  [%u points]\n", np);
        for (j = 0; j < 4; j++) { free(cam[j].px); free(trees[j].leaf); free(near_trees[j].leaf); free(pharr[j].light); }
        free(centre.px); free(avg_im.px); free(own.leaf); free(ls.light);
    }
    {
        ep_image im;
        size_t b1, b4;
        ep_q2compact t;
        to_image(map, w, h, &im);
        mc_tree(&im, (uint32_t)n, &t, &b1); free(t.leaf);
        mc_tree(&im, 4 * (uint32_t)n, &t, &b4); free(t.leaf);
        printf("bandwidth: a compact tree of %ld lights is %zu bytes, of %ld lights %zu bytes (the merge's input)\n", n, b1, 4 * n, b4);
        free(im.px);
    }
    free(map);
    return 0;
}
