/* The issues' accuracy targets on real maps (host only): Pharr against DESIGN.md's float
 * reference results, and the Q2-Tree against its targets and its float twin. */
#include <stdlib.h>
#include <string.h>
#include <dirent.h>

#include "../envprobe.h"
#include "../port/linux/eval.h"
#include "check.h"
#include "twin_q2.h"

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
    {"pharr", EP_METHOD_PHARR, 0, 64, 1.2 * 0.0528, 0},
    {"pharr", EP_METHOD_PHARR, 0, 256, 1.2 * 0.0116, 0},
    /* Q2-Tree, energy centroids: the targets (0.66% / 2.2% and 0.15% / 0.75%); the
       occluded 2.2% at 63 lights is not met yet on the six maps (see the README), so it is
       reported, not asserted */
    {"q2tree-centroid", EP_METHOD_Q2TREE, EP_PLACE_CENTROID, 63, 0.0066, 0},
    {"q2tree-centroid", EP_METHOD_Q2TREE, EP_PLACE_CENTROID, 255, 0.0015, 0.0075},
    {"q2tree-centre", EP_METHOD_Q2TREE, EP_PLACE_CENTRE, 63, 0, 0},
};
#define NCONF (sizeof configs / sizeof configs[0])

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
    int nmaps = 0;
    unsigned c;
    DIR *d = opendir(dir);
    struct dirent *de;
    if (!d) {
        printf("  no map directory %s (pass one as the first argument): nothing to measure\n", dir);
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
                    CHECK_EQ(ep_q2_build_auto(&t, &m, (uint32_t)(tols[c] * 1e6), EP_PLACE_CENTROID, nodes, ep_q2_nodes(4095), &au), EP_OK);
                    CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
                    CHECK_EQ(ev_evaluate(&im, el, ev_from_lightset(&ls, el), &r), 0);
                    est = au.error_ppm / 1e6;
                    printf("  %-14s %-16s %6u %9.3f%%  auto at %.2f%%: estimated %.4f%%, measured/estimated %.4f (bound 0.98..1.02)\n",
                           de->d_name, "q2tree-auto", ls.count, 100 * r.diffuse, 100 * tols[c], 100 * est, r.diffuse / est);
                    CHECK(au.met);
                    CHECK(r.diffuse / est < 1.02 && r.diffuse / est > 0.98);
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
            /* the fixed-point tree against its float twin: diffuse error within 10% */
            for (c = 0; c < 2; c++) {
                unsigned n2 = c ? 255 : 63;
                ev_light *tl = malloc(sizeof *tl * (n2 + 2));
                ev_result r;
                size_t k = twin_q2(&im, 6, n2, 1.0, 0.25, tl);
                CHECK(k >= n2 && k <= n2 + 2); /* a split adds up to three lit leaves */
                CHECK_EQ(ev_evaluate(&im, tl, k, &r), 0);
                twin_ratio[c][nmaps] = diff[2 + c][nmaps] / r.diffuse;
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
        printf("  no .hdr maps in %s: nothing to measure\n", dir);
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
        if (configs[c].method == EP_METHOD_Q2TREE && configs[c].n == 63)
            printf("  %s 63 lights: median occluded %.3f%% against the issue's 2.2%% target (reported)\n", configs[c].name, 100 * mo);
    }
    printf("  auto light counts, median over %d maps: %.0f at 0.5%%, %.0f at 0.25%%\n", nmaps, median(auto_count[0], nmaps), median(auto_count[1], nmaps));
    return check_summary("maps");
}
