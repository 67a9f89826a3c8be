/* SPDX-License-Identifier: MIT */
/* The served probe against the served lights of the same frame: /probe.hdr must load in
 * stb_image with the pixels the core reads from it, and the Q2-Tree the server ran (centroids,
 * order 6) must give the served lights again from it, up to the RGBE rounding of the file. That
 * rounding may tip one near-tied split the other way (about one frame in 50 of the built-in scene):
 * then one leaf stands where the other tree has four, so the sets are matched light to light and
 * the lights of one such split, 5, may be unmatched; those on each side must then hold the same
 * light: their power and their power-weighted direction (Σ Y d) alike.
 * Usage: serve_check PROBE.hdr LIGHTS.csv N [TREE.bin FRAME] */
#include <stb/stb_image.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"
#include "check.h"

#define DIR_DEG_MAX 0.25  /* a light's direction, recomputed from the RGBE file (0.06° seen) */
#define POWER_REL_MAX 0.01 /* its luminance, relative (0.09% seen): RGBE keeps 8 bits of mantissa, and a leaf sums many */
#define UNMATCHED_MAX 5    /* one split tipped by the rounding: a leaf against four (5 seen in 5 of 262 frames, else 0) */
#define UNMATCHED_VEC 0.01 /* |Σ Y d| of the unmatched lights, served against recomputed, over their power: a leaf's
                              four children hold its light (a tenth of this seen) */

static uint8_t *slurp(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    uint8_t *b;
    long n;
    if (!f || fseek(f, 0, SEEK_END) || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET)) { if (f) fclose(f); return NULL; }
    b = malloc((size_t)n + 1);
    if (b && fread(b, 1, (size_t)n, f) != (size_t)n) { free(b); b = NULL; }
    fclose(f);
    *len = (size_t)n;
    return b;
}

int main(int argc, char **argv)
{
    size_t len, clen;
    uint8_t *hdr, *csv;
    int w, h, comp, i;
    float *sf;
    ep_image im;
    static uint32_t px[EP_MAX_PROBE_PX * 3];
    if (argc != 4 && argc != 6) { fprintf(stderr, "usage: serve_check PROBE.hdr LIGHTS.csv N [TREE.bin FRAME]\n"); return 2; }
    hdr = slurp(argv[1], &len);
    csv = slurp(argv[2], &clen);
    if (!hdr || !csv) { fprintf(stderr, "serve_check: cannot read the inputs\n"); return 2; }
    csv[clen] = 0;
    ep_image_init(&im, px, EP_MAX_PROBE_PX, 1, 1, EP_SPHERE);
    TEST("/probe.hdr loads in stb_image, with the pixels the core reads") {
        double worst = 0;
        sf = stbi_loadf_from_memory(hdr, (int)len, &w, &h, &comp, 3);
        CHECK(sf != NULL);
        CHECK_EQ(ep_hdr_read(hdr, len, &im, NULL), EP_OK);
        CHECK(sf && w == im.w && h == im.h && im.layout == EP_HEMISPHERE);
        for (i = 0; sf && i < w * h * 3; i++) {
            double a = sf[i], b = ldexp(im.px[i], im.scale_log2), d = fabs(a - b) / (fabs(a) + 1e-30);
            if (a != 0 && d > worst) worst = d;
        }
        printf("  %dx%d; largest relative difference stb/core %.2e\n", w, h, worst);
        CHECK(worst < 1e-6);
        stbi_image_free(sf);
    }
    TEST("the served lights come again from the served probe (the server's Q2-Tree)") {
        static uint64_t work[8 * (12 * 4096 + 1) + 12 * 4096];
        static ep_q2node nodes[4 * 1024 + 12];
        static ep_light l[1100];
        ep_hpx_map m;
        ep_q2tree t;
        ep_lightset ls;
        const char *p = strstr((char *)csv, "x,y,z,r,g,b\n");
        static uint8_t used[1100];
        unsigned n = (unsigned)atoi(argv[3]), k = 0, bad = 0, unmatched = 0, j;
        double worst_deg = 0, worst_pow = 0, sum0 = 0, sum1 = 0, un0[4] = {0, 0, 0, 0}, un1[4] = {0, 0, 0, 0}, dv;
        memset(&t, 0, sizeof t);
        memset(&ls, 0, sizeof ls);
        ls.light = l; ls.cap = 1100;
        CHECK(p == (const char *)csv); /* plain CSV: the header is the first line */
        CHECK_EQ(ep_hpx_map_build(&m, &im, 6, work, sizeof work / sizeof work[0]), EP_OK);
        CHECK_EQ(ep_q2_build(&t, &m, n, nodes, sizeof nodes / sizeof nodes[0]), EP_OK);
        CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
        for (p = p ? strchr(p, '\n') + 1 : NULL; p && *p; p = strchr(p, '\n') + 1, k++) {
            double v[6], y0, best_deg = 1e9, best_pow = 0;
            unsigned best = ls.count;
            if (sscanf(p, "%lf,%lf,%lf,%lf,%lf,%lf", v, v + 1, v + 2, v + 3, v + 4, v + 5) != 6 || k >= 1100) { bad++; break; }
            y0 = 0.2126 * v[3] + 0.7152 * v[4] + 0.0722 * v[5];
            sum0 += y0;
            for (j = 0; j < ls.count; j++) { /* the nearest recomputed light not yet taken */
                double dot = 0, y1, deg;
                int c;
                if (used[j]) continue;
                for (c = 0; c < 3; c++) dot += ls.light[j].dir_q30[c] / 1073741824.0 * v[c];
                deg = acos(dot > 1 ? 1 : dot) * 180 / 3.14159265358979;
                y1 = ldexp(0.2126 * ls.light[j].rgb[0] + 0.7152 * ls.light[j].rgb[1] + 0.0722 * ls.light[j].rgb[2], ls.rgb_log2);
                if (deg < best_deg && fabs(y1 - y0) <= POWER_REL_MAX * y0) { best = j; best_deg = deg; best_pow = fabs(y1 - y0) / y0; }
            }
            if (best < ls.count && best_deg <= DIR_DEG_MAX) {
                used[best] = 1;
                if (best_deg > worst_deg) worst_deg = best_deg;
                if (best_pow > worst_pow) worst_pow = best_pow;
            } else {
                unmatched++;
                for (j = 0; j < 3; j++) un0[j] += y0 * v[j];
                un0[3] += y0;
            }
            if (!strchr(p, '\n')) { k++; break; }
        }
        for (j = 0; j < ls.count; j++) {
            double y1 = ldexp(0.2126 * ls.light[j].rgb[0] + 0.7152 * ls.light[j].rgb[1] + 0.0722 * ls.light[j].rgb[2], ls.rgb_log2);
            int c;
            sum1 += y1;
            if (used[j]) continue;
            for (c = 0; c < 3; c++) un1[c] += y1 * ls.light[j].dir_q30[c] / 1073741824.0;
            un1[3] += y1;
        }
        dv = sqrt((un0[0] - un1[0]) * (un0[0] - un1[0]) + (un0[1] - un1[1]) * (un0[1] - un1[1]) + (un0[2] - un1[2]) * (un0[2] - un1[2]));
        dv = un0[3] + un1[3] > 0 ? 2 * dv / (un0[3] + un1[3]) : 0;
        printf("  %u lights served, %u recomputed, %u of them unmatched (their light %.4f apart); matched within %.4f° and %.3f%% of power; total power %.3f%% apart\n",
               k, ls.count, unmatched, dv, worst_deg, 100 * worst_pow, 100 * fabs(sum1 - sum0) / sum1);
        CHECK_EQ(bad, 0);
        CHECK_EQ(k, ls.count);
        CHECK(unmatched <= UNMATCHED_MAX);
        CHECK(dv <= UNMATCHED_VEC);
        CHECK(worst_deg <= DIR_DEG_MAX);
        CHECK(worst_pow <= POWER_REL_MAX);
        CHECK(fabs(sum1 - sum0) <= POWER_REL_MAX * sum1);
    }
    if (argc == 6) TEST("/q2tree.bin parses (version 2), with the frame id of its X-Frame-Id header") {
        static ep_q2leaf leaf[4096];
        ep_q2compact c;
        size_t tl;
        uint8_t *tb = slurp(argv[4], &tl);
        c.leaf = leaf; c.cap = 4096;
        CHECK(tb != NULL);
        CHECK_EQ(tb ? ep_q2_parse(tb, tl, &c) : EP_E_ARG, EP_OK);
        CHECK(tb && tb[4] == 2 && c.frame == (uint32_t)strtoul(argv[5], NULL, 10) && c.time_us > 0);
        free(tb);
    }
    free(hdr); free(csv);
    return check_summary("serve-check");
}
