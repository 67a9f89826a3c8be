/* SPDX-License-Identifier: MIT */
/* The issues' accuracy targets on real maps (host only): Pharr against DESIGN.md's float
 * reference results, and the Q2-Tree against its targets and its float twin. */
#include <stdlib.h>
#include <string.h>
#include <dirent.h>

#include "../envprobe.h"
#include "../port/tools/eval.h"
#include "check.h"
#include "twin.h"
#include "twin_q2.h"

/* DESIGN.md's float reference rows on the six maps: diffuse median and max, occluded median
 * and max. Scoring the float twins' light sets, the metric reproduces the 63-light Q2-Tree rows
 * to 2% (asserted: every number of both, 1.1% at worst when measured). The other rows are
 * reported: there the twins are not the reference's implementations (Pharr's maxima and the
 * 255-light maxima differ by 4 to 37% while the medians agree to 2.4%, and no Halton offset or
 * order of bases, nor nside 128 for the tree, brought them closer). */
typedef struct { const char *name; int pharr, centre; unsigned n; double ref[4]; } ref_row;
static const ref_row refs[] = {
    {"Pharr (Halton + CDF, equal power)", 1, 0, 64, {0.0528, 0.1125, 0.0620, 0.1182}},
    {"Pharr", 1, 0, 256, {0.0116, 0.0122, 0.0147, 0.0165}},
    {"Q2-Tree, light at quad centre", 0, 1, 63, {0.0149, 0.0316, 0.0340, 0.0426}},
    {"Q2-Tree, light at energy centroid", 0, 0, 63, {0.0066, 0.0076, 0.0218, 0.0236}},
    {"Q2-Tree, quad centre", 0, 1, 255, {0.0041, 0.0061, 0.0091, 0.0113}},
    {"Q2-Tree, energy centroid", 0, 0, 255, {0.0012, 0.0014, 0.0071, 0.0080}},
};
#define NREF (sizeof refs / sizeof refs[0])
#define REF_TOL 0.02

/* The twin's lights for a reference row, scored. */
static int score_twin(const ep_image *im, const ref_row *rr, ev_result *r)
{
    ev_light *el = malloc(sizeof *el * (rr->n + 3));
    size_t k, n;
    int e;
    if (!el) return -1;
    if (rr->pharr) {
        twin_light *tl = malloc(sizeof *tl * rr->n);
        if (!tl) { free(el); return -1; }
        twin_pharr(im, rr->n, tl);
        for (k = 0; k < rr->n; k++) { memcpy(el[k].dir, tl[k].dir, sizeof el[k].dir); el[k].rgb[0] = el[k].rgb[1] = el[k].rgb[2] = tl[k].y; }
        n = rr->n;
        free(tl);
    } else n = twin_q2_placed(im, 6, rr->n, 1.0, 0.25, rr->centre, el);
    e = ev_evaluate(im, el, n, r);
    free(el);
    return e;
}

static double max_of(const double *v, int n) { double m = v[0]; int i; for (i = 1; i < n; i++) if (v[i] > m) m = v[i]; return m; }

#define MAXMAPS 64

/* One way of making lights, its light count, and what its median must meet (0: report only). */
typedef struct {
    const char *name;
    int method, placement;
    unsigned n;
    double max_diffuse, max_occluded;
} config;

static const config configs[] = {
    /* Pharr: 1.2 times DESIGN.md's float medians (5.28% and 1.16%) */
    {"pharr", EP_METHOD_PHARR, 0, 16, 0, 0},
    {"pharr", EP_METHOD_PHARR, 0, 64, 1.2 * 0.0528, 0},
    {"pharr", EP_METHOD_PHARR, 0, 256, 1.2 * 0.0116, 0},
    /* Q2-Tree, energy centroids: the targets (0.66% / 2.2% and 0.15% / 0.75%), under
       DESIGN.md's metric with its turned caps; 16 lights (15 for the tree) are reported */
    {"q2tree-centroid", EP_METHOD_Q2TREE, EP_PLACE_CENTROID, 15, 0, 0},
    {"q2tree-centroid", EP_METHOD_Q2TREE, EP_PLACE_CENTROID, 63, 0.0066, 0.022},
    {"q2tree-centroid", EP_METHOD_Q2TREE, EP_PLACE_CENTROID, 255, 0.0015, 0.0075},
    {"q2tree-centre", EP_METHOD_Q2TREE, EP_PLACE_CENTRE, 15, 0, 0},
    {"q2tree-centre", EP_METHOD_Q2TREE, EP_PLACE_CENTRE, 63, 0, 0},
};
#define NCONF (sizeof configs / sizeof configs[0])

/* The centroid tree's configuration of n lights. */
static unsigned conf_index(int placement, unsigned n)
{
    unsigned c;
    for (c = 0; c < NCONF; c++) if (configs[c].method == EP_METHOD_Q2TREE && configs[c].placement == placement && configs[c].n == n) break;
    return c;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

/* Lights from one configuration; 0 on success. */
static int make_lights(const ep_image *im, const config *cf, ep_lightset *ls)
{
    ep_err e;
    ls->light = malloc(sizeof *ls->light * (cf->n + 2));
    ls->cap = cf->n + 2;
    if (cf->method == EP_METHOD_PHARR) {
        ep_pharr ph;
        size_t words = ep_pharr_work_words(im->w, im->h);
        uint32_t *work = malloc(words * sizeof *work);
        e = ep_pharr_build(&ph, im, work, words);
        if (e == EP_OK) e = ep_pharr_sample(&ph, cf->n, ls);
        free(work);
    } else {
        ep_hpx_map m;
        ep_q2tree t = {0};
        size_t words = ep_hpx_map_words(6, im->w);
        uint64_t *work = malloc(words * sizeof *work);
        ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(cf->n));
        e = ep_hpx_map_build(&m, im, 6, work, words);
        if (e == EP_OK) {
            /* the map's integer sum equals the source's, exactly */
            unsigned c;
            for (c = 0; c < 4; c++) CHECK(m.sum[c][m.npix] == m.source_sum[c]);
            e = ep_q2_build(&t, &m, cf->n, nodes, ep_q2_nodes(cf->n));
        }
        if (e == EP_OK) e = ep_q2_lights(&t, (uint8_t)cf->placement, ls);
        free(work);
        free(nodes);
    }
    return e != EP_OK;
}

int main(int argc, char **argv)
{
    const char *dir = argc > 1 ? argv[1] : "../shared/hdri";
    double diff[NCONF][MAXMAPS], occ[NCONF][MAXMAPS], twin_ratio[2][MAXMAPS], auto_count[2][MAXMAPS];
    static double ref_d[NREF][MAXMAPS], ref_o[NREF][MAXMAPS];
    int nmaps = 0;
    unsigned c;
    DIR *d = opendir(dir);
    struct dirent *de;
    if (!d) { /* a suite that measured nothing must not pass: "0 failed" would mean nothing ran */
        TEST("the maps suite has maps to measure") { printf("  no map directory %s (pass one as the first argument)\n", dir); CHECK(d != NULL); }
        return check_summary("maps");
    }
    printf("  %-14s %-16s %6s %10s %10s %10s\n", "map", "method", "lights", "diffuse", "occluded", "power");
    while ((de = readdir(d)) && nmaps < MAXMAPS) {
        size_t len = strlen(de->d_name);
        char path[1024];
        FILE *f;
        uint8_t *buf;
        long n;
        ep_image im;
        ep_hdr_info info;
        if (len < 5 || strcmp(de->d_name + len - 4, ".hdr")) continue;
        snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
        if (!(f = fopen(path, "rb"))) continue;
        fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
        buf = malloc((size_t)n);
        if (fread(buf, 1, (size_t)n, f) != (size_t)n) n = 0;
        fclose(f);
        if (ep_hdr_peek(buf, (size_t)n, &info) != EP_OK) { free(buf); continue; }
        im.cap_px = (size_t)info.w * info.h;
        im.px = malloc(im.cap_px * 3 * sizeof *im.px);
        TEST(de->d_name) {
            CHECK_EQ(ep_hdr_read(buf, (size_t)n, &im, &info), EP_OK);
            for (c = 0; c < NCONF; c++) {
                ep_lightset ls;
                ev_light *el = malloc(sizeof *el * configs[c].n);
                ev_result r;
                CHECK_EQ(make_lights(&im, &configs[c], &ls), 0);
                CHECK_EQ(ev_evaluate(&im, el, ev_from_lightset(&ls, el), &r), 0);
                printf("  %-14s %-16s %6u %9.3f%% %9.3f%% %+9.4f%%\n", de->d_name, configs[c].name, ls.count, 100 * r.diffuse,
                       100 * r.occluded, 100 * r.power);
                CHECK(r.power < 0.005 && r.power > -0.005); /* every method keeps the power; bound 0.5% */
                diff[c][nmaps] = r.diffuse;
                occ[c][nmaps] = r.occluded;
                free(el);
                free(ls.light);
            }
            /* the automatic count: its own estimate against the full metric, and the tolerance kept */
            {
                static ep_q2auto au;
                static const double tols[2] = {0.005, 0.0025};
                ep_hpx_map m;
                ep_q2tree t = {0};
                ep_lightset ls;
                ev_result r;
                size_t words = ep_hpx_map_words(6, im.w);
                uint64_t *work = malloc(words * sizeof *work);
                ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(4095));
                ev_light *el = malloc(sizeof *el * 4097);
                ls.light = malloc(sizeof *ls.light * 4097); ls.cap = 4097;
                CHECK_EQ(ep_hpx_map_build(&m, &im, 6, work, words), EP_OK);
                for (c = 0; c < 2; c++) {
                    double est;
                    CHECK_EQ(ep_q2_build_auto(&t, &m, (uint32_t)(tols[c] * 1e6), 4095, EP_PLACE_CENTROID, nodes, ep_q2_nodes(4095), &au), EP_OK);
                    CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
                    CHECK_EQ(ev_evaluate(&im, el, ev_from_lightset(&ls, el), &r), 0);
                    est = au.error_ppm / 1e6;
                    printf("  %-14s %-16s %6u %9.3f%%  auto at %.2f%%: estimated %.4f%%, measured/estimated %.4f (bound 0.97..1.03)\n",
                           de->d_name, "q2tree-auto", ls.count, 100 * r.diffuse, 100 * tols[c], 100 * est, r.diffuse / est);
                    CHECK(au.met);
                    CHECK(r.diffuse / est < 1.03 && r.diffuse / est > 0.97);
                    CHECK(r.diffuse <= tols[c]); /* the tolerance holds by the full metric */
                    auto_count[c][nmaps] = ls.count;
                }
                free(work); free(nodes); free(el); free(ls.light);
            }
            /* a live sequence: the map turns by a column a frame while a lamp switches; the
               incremental tree must equal a rebuild at every frame */
            {
                ep_hpx_map m;
                ep_q2dyn d;
                ep_q2tree t = {0}, r = {0};
                size_t words = ep_hpx_map_words(6, im.w), np = (size_t)im.w * im.h;
                uint64_t *work = malloc(words * sizeof *work);
                uint32_t cap = ep_q2dyn_nodes(255), nn = ep_q2_nodes(255), f, k, same = 1, swaps = 0;
                ep_q2dnode *pool = malloc(sizeof *pool * cap);
                ep_q2hent *ha = malloc(sizeof *ha * cap), *hb = malloc(sizeof *hb * cap);
                ep_q2node *a = malloc(sizeof *a * nn), *b = malloc(sizeof *b * nn);
                ep_image fr = im;
                fr.px = malloc(np * 12);
                ep_q2dyn_init(&d, pool, ha, hb, cap);
                for (f = 0; f < 8; f++) {
                    size_t v, u;
                    for (v = 0; v < im.h; v++)
                        for (u = 0; u < im.w; u++)
                            memcpy(fr.px + (v * im.w + u) * 3, im.px + (v * im.w + (u + f) % im.w) * 3, 12);
                    if (f % 3 == 1) fr.px[(im.h / 3 * im.w + im.w / 5) * 3 + 1] |= 0xF0000000u; /* a lamp */
                    ep_hpx_map_build(&m, &fr, 6, work, words);
                    CHECK_EQ(ep_q2dyn_update(&d, &m, 255), EP_OK);
                    ep_q2dyn_tree(&d, &t, a, nn);
                    r.a_q16 = r.b_q16 = 0;
                    ep_q2_build(&r, &m, 255, b, nn);
                    same &= t.count == r.count;
                    for (k = 0; k < t.count && k < r.count; k++) same &= a[k].idx == b[k].idx && a[k].level == b[k].level;
                    if (f) swaps += d.splits + d.merges;
                }
                printf("  %-14s %-16s %6u  8 frames turning and switching: equal to rebuilds %s, %u splits and merges against %u\n",
                       de->d_name, "q2tree-live", 255u, same ? "yes" : "NO", (unsigned)swaps, 7u * 81);
                CHECK(same);
                free(work); free(pool); free(ha); free(hb); free(a); free(b); free(fr.px);
            }
            /* the device's map of its 360x90 probe from a table of taps: with the points the grid
               needs, the point-by-point map exactly; with one point a pixel (the fast path), the
               power exact and 63 lights nearly as good */
            {
                enum { TW = 360, TH = 90 };
                static uint32_t ppx[TW * TH * 3];
                ep_image pr;
                ep_hpx_map mb, ma;
                ep_hpx_table tb;
                ep_q2tree t = {0};
                ep_lightset ls;
                ev_result r[2];
                size_t wb = ep_hpx_map_words(6, TW), wa = ep_hpx_apply_words(6, TW, TH), ntap;
                uint64_t *work_b = malloc(wb * sizeof *work_b), *work_a = malloc(wa * sizeof *work_a);
                ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(63));
                ev_light *el = malloc(sizeof *el * 66);
                unsigned pts, k, same = 1, exact = 1;
                ls.light = malloc(sizeof *ls.light * 66); ls.cap = 66;
                ep_image_init(&pr, ppx, (size_t)TW * TH, TW, TH, EP_HEMISPHERE);
                CHECK_EQ(ep_resample(&im, &pr), EP_OK);
                CHECK_EQ(ep_hpx_map_build(&mb, &pr, 6, work_b, wb), EP_OK);
                for (pts = 0; pts < 2; pts++) {
                    ep_hpx_tap *taps = malloc(sizeof *taps * (ntap = ep_hpx_table_taps(6, TW, TH, EP_HEMISPHERE, pts)));
                    CHECK_EQ(ep_hpx_table_build(&tb, 6, TW, TH, EP_HEMISPHERE, pts, taps, ntap), EP_OK);
                    CHECK_EQ(ep_hpx_map_apply(&ma, &tb, &pr, work_a, wa), EP_OK);
                    for (c = 0; c < 4; c++) exact &= ma.sum[c][ma.npix] == ma.source_sum[c];
                    if (!pts)
                        for (c = 0; c < 4; c++)
                            for (k = 0; k <= ma.npix; k++) same &= ma.sum[c][k] == mb.sum[c][k] && (c == 3 || ma.mom[c][k] == mb.mom[c][k]);
                    CHECK_EQ(ep_q2_build(&t, &ma, 63, nodes, ep_q2_nodes(63)), EP_OK);
                    CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
                    CHECK_EQ(ev_evaluate(&pr, el, ev_from_lightset(&ls, el), &r[pts]), 0);
                    if (pts) printf("  %-14s %-16s %6u  the 360x90 probe's map from taps: equal to the point-by-point map %s; one point a pixel (%zu taps): "
                                    "diffuse %.3f%% against %.3f%% (ratio %.3f, bound 1.15), power %s\n", de->d_name, "q2tree-taps", ls.count,
                                    same ? "yes" : "NO", ntap, 100 * r[1].diffuse, 100 * r[0].diffuse, r[1].diffuse / r[0].diffuse, exact ? "exact" : "NOT exact");
                    free(taps);
                }
                CHECK(same);
                CHECK(exact);
                CHECK(r[1].diffuse <= 1.15 * r[0].diffuse);
                free(work_b); free(work_a); free(nodes); free(el); free(ls.light);
            }
            for (c = 0; c < NREF; c++) { /* the float twins, for DESIGN.md's reference rows */
                ev_result r;
                CHECK_EQ(score_twin(&im, &refs[c], &r), 0);
                ref_d[c][nmaps] = r.diffuse;
                ref_o[c][nmaps] = r.occluded;
            }
            /* the fixed-point tree against its float twin: diffuse error within 10% */
            for (c = 0; c < 2; c++) {
                unsigned n2 = c ? 255 : 63;
                ev_light *tl = malloc(sizeof *tl * (n2 + 2));
                ev_result r;
                size_t k = twin_q2(&im, 6, n2, 1.0, 0.25, tl);
                CHECK(k >= n2 && k <= n2 + 2); /* a split adds up to three lit leaves */
                CHECK_EQ(ev_evaluate(&im, tl, k, &r), 0);
                twin_ratio[c][nmaps] = diff[conf_index(EP_PLACE_CENTROID, n2)][nmaps] / r.diffuse;
                printf("  %-14s %-16s %6u %9.3f%% %9.3f%% %+9.4f%%  (integer/float %.3f, bound 0.9..1.1)\n", de->d_name,
                       "q2tree-float", n2, 100 * r.diffuse, 100 * r.occluded, 100 * r.power, twin_ratio[c][nmaps]);
                CHECK(twin_ratio[c][nmaps] < 1.1 && twin_ratio[c][nmaps] > 0.9);
                free(tl);
            }
        }
        nmaps++;
        free(im.px);
        free(buf);
    }
    closedir(d);
    if (!nmaps) {
        TEST("the maps suite has maps to measure") { printf("  no .hdr maps in %s\n", dir); CHECK(nmaps > 0); }
        return check_summary("maps");
    }
    for (c = 0; c < NCONF; c++) {
        char name[128];
        double md = median(diff[c], nmaps), mo = median(occ[c], nmaps);
        {
            int k = snprintf(name, sizeof name, "%s %u lights: median diffuse %.3f%%", configs[c].name, configs[c].n, 100 * md);
            if (configs[c].max_diffuse) k += snprintf(name + k, sizeof name - (size_t)k, " (bound %.3f%%)", 100 * configs[c].max_diffuse);
            k += snprintf(name + k, sizeof name - (size_t)k, ", occluded %.3f%%", 100 * mo);
            if (configs[c].max_occluded) snprintf(name + k, sizeof name - (size_t)k, " (bound %.3f%%)", 100 * configs[c].max_occluded);
        }
        if (!configs[c].max_diffuse && !configs[c].max_occluded) {
            printf("  %s %u lights, %d maps: median diffuse %.3f%%, occluded %.3f%% (reported)\n", configs[c].name, configs[c].n, nmaps, 100 * md, 100 * mo);
            continue;
        }
        TEST(name) {
            if (configs[c].max_diffuse) CHECK(md <= configs[c].max_diffuse);
            if (configs[c].max_occluded) CHECK(mo <= configs[c].max_occluded);
        }
    }
    printf("  auto light counts, median over %d maps: %.0f at 0.5%%, %.0f at 0.25%%\n", nmaps, median(auto_count[0], nmaps), median(auto_count[1], nmaps));
    /* DESIGN.md's float reference table, from the float twins' lights under this metric */
    printf("  %-36s %6s %22s %22s %22s %22s\n", "float reference row (twin)", "lights", "diffuse median", "diffuse max", "occluded median", "occluded max");
    for (c = 0; c < NREF; c++) {
        double got[4], worst = 0;
        unsigned q;
        char title[200];
        got[1] = max_of(ref_d[c], nmaps); got[3] = max_of(ref_o[c], nmaps);
        got[0] = median(ref_d[c], nmaps); got[2] = median(ref_o[c], nmaps);
        printf("  %-36s %6u", refs[c].name, refs[c].n);
        for (q = 0; q < 4; q++) {
            double rel = got[q] / refs[c].ref[q] - 1;
            printf("   %6.3f%% (ref %5.2f%%)", 100 * got[q], 100 * refs[c].ref[q]);
            if (fabs(rel) > worst) worst = fabs(rel);
        }
        printf("\n");
        if (nmaps != 6 || refs[c].pharr || refs[c].n != 63) continue; /* the rows are of the six maps */
        snprintf(title, sizeof title, "eval reproduces DESIGN.md's row \"%s, %u\" within %.0f%% (worst %.1f%%)", refs[c].name, refs[c].n, 100 * REF_TOL, 100 * worst);
        TEST(title) CHECK(worst <= REF_TOL);
    }
    return check_summary("maps");
}
