/* SPDX-License-Identifier: MIT */
/* make bench, the speed-against-accuracy chart (host; may use floats): for each method and light
 * count, one frame's sampling time (median of repeated runs) and its DESIGN.md errors, on every
 * map given; writes results.csv (one row a map, method and count) and speed-accuracy.svg
 * (medians over maps, log-log, the Pareto front dashed) in OUTDIR.
 *   bench_chart OUTDIR MAP.hdr...
 * A frame here is what a device does once a probe is ready: Pharr builds its CDFs and draws;
 * Hemigon splats the map into its 64² cells a square, builds their CDFs and draws (no filters);
 * the Q2-Tree resamples onto HEALPix (nside 64), builds its tree and places its lights; live
 * resamples and updates its tree in place (the second frame of a still map: the re-evaluation
 * a sequence pays, with no split to make); median cut (Debevec 2005, a float peer in
 * tests/peers.h) builds its summed-area table and cuts. SH9 (nine spherical harmonics, also in
 * peers.h) has no lights: its diffuse error is drawn as a level line. */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "../envprobe.h"
#include "../port/tools/eval.h"
#include "peers.h"

#define MAXMAPS 32
#define NMETHODS 6
#define LIVE 4      /* the live method, one update on a still map after a first */
#define MEDIANCUT 5 /* the peer in tests/peers.h */
#define NCOUNTS 7
#define AUTO 0 /* the count that -n auto --tolerance 1% picks */

static const char *const method_names[NMETHODS] = {"pharr", "hemigon", "q2tree-centre", "q2tree-centroid", "live", "median-cut (peer)"};
static const char *const colours[NMETHODS] = {"#d62728", "#ff7f0e", "#1f77b4", "#2ca02c", "#9467bd", "#7f7f7f"};
static const unsigned counts[NCOUNTS] = {16, 64, 200, 256, 1000, 10000, AUTO};

typedef struct { double ms, diffuse, occluded, lights; int ok; } point;

static double now_ms(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

static int cmp_double(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
static double median(double *v, int n) { qsort(v, (size_t)n, sizeof *v, cmp_double); return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2; }

/* One frame of method m with n lights (AUTO: the automatic count at 1%) into ls. */
static ep_err frame(const ep_image *im, int m, unsigned n, ep_lightset *ls, uint32_t *pw, uint64_t *hw, ep_q2node *nodes, uint32_t ncap, ep_q2auto *au)
{
    ep_err e;
    if (m == 0) {
        ep_pharr ph;
        e = ep_pharr_build(&ph, im, pw, ep_pharr_work_words(im->w, im->h));
        return e == EP_OK ? ep_pharr_sample(&ph, n, ls) : e;
    } else if (m == 1) { /* one frame: Hemigon's filters need a sequence, so they are not here */
        ep_hemigon g;
        e = ep_hemigon_build(&g, im, 64, pw, ep_hemigon_work_words(64, im->layout));
        return e == EP_OK ? ep_hemigon_sample(&g, n, ls) : e;
    } else if (m == LIVE) {
        static ep_live lv;
        static ep_q2dnode *pool;
        static ep_q2hent *lh, *mh;
        static ep_q2node *lnodes;
        static uint32_t px_mem[12u << 12]; /* a word a pixel at order 6, for compact sources */
        static const ep_image *last_im;
        static unsigned last_n;
        static ep_hpx_map map;
        ep_live_cfg cfg;
        uint32_t cap;
        ep_live_defaults(&cfg);
        cap = ep_live_nodes(n, &cfg);
        if (im != last_im || n != last_n) { /* a new sequence: its first frame, untimed by the caller's median */
            free(pool); free(lh); free(mh); free(lnodes);
            pool = malloc(cap * sizeof *pool); lh = malloc(cap * sizeof *lh); mh = malloc(cap * sizeof *mh); lnodes = malloc(cap * sizeof *lnodes);
            if (!pool || !lh || !mh || !lnodes) return EP_E_SPACE;
            if ((e = ep_live_init(&lv, pool, lh, mh, lnodes, cap, &cfg)) != EP_OK) return e;
            if ((e = ep_live_memory(&lv, px_mem, 12u << 12)) != EP_OK) return e;
            if ((e = ep_hpx_map_build(&map, im, 6, hw, ep_hpx_map_words(6, im->w))) != EP_OK) return e;
            if ((e = ep_live_update(&lv, &map, n, ls)) != EP_OK) return e;
            last_im = im; last_n = n;
        }
        e = ep_hpx_map_build(&map, im, 6, hw, ep_hpx_map_words(6, im->w));
        return e == EP_OK ? ep_live_update(&lv, &map, n, ls) : e;
    } else {
        ep_hpx_map map;
        ep_q2tree t = {0};
        uint8_t place = m == 2 ? EP_PLACE_CENTRE : EP_PLACE_CENTROID;
        e = ep_hpx_map_build(&map, im, 6, hw, ep_hpx_map_words(6, im->w));
        if (e == EP_OK) e = n == AUTO ? ep_q2_build_auto(&t, &map, 10000, ncap, place, nodes, ncap, au) : ep_q2_build(&t, &map, n, nodes, ncap);
        return e == EP_OK ? ep_q2_lights(&t, place, ls) : e;
    }
}

static int load(const char *path, ep_image *im)
{
    FILE *f = fopen(path, "rb");
    uint8_t *buf;
    long n;
    ep_hdr_info info;
    int ok = 0;
    if (!f) return 0;
    fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)n);
    if (buf && fread(buf, 1, (size_t)n, f) == (size_t)n && ep_hdr_peek(buf, (size_t)n, &info) == EP_OK) {
        im->cap_px = (size_t)info.w * info.h;
        im->px = malloc(im->cap_px * 3 * sizeof *im->px);
        ok = im->px && ep_hdr_read(buf, (size_t)n, im, &info) == EP_OK;
    }
    fclose(f);
    free(buf);
    return ok;
}

/* Log-scale position of v in [lo, hi] on an axis of len pixels (clamped to the axis). */
static double logpos(double v, double lo, double hi, double len)
{
    double p = len * (log10(v > lo ? v : lo) - log10(lo)) / (log10(hi) - log10(lo));
    return p < len ? p : len;
}

static double sh_level = -1; /* SH9's median diffuse error, %: a level line on the diffuse panel */

/* One panel: x time (ms), y error (%), each method a line through its counts, the front dashed. */
static void panel(FILE *o, double x0, double y0, const char *title, point med[NMETHODS][NCOUNTS], int which)
{
    const double W = 420, H = 320, xlo = 0.01, xhi = 1000, ylo = 0.001, yhi = 100;
    double d;
    int m, k;
    fprintf(o, "<g transform='translate(%g,%g)'>\n<rect width='%g' height='%g' fill='none' stroke='#444'/>\n", x0, y0, W, H);
    fprintf(o, "<text x='%g' y='-8' font-size='13' text-anchor='middle'>%s</text>\n", W / 2, title);
    for (d = xlo; d <= xhi * 1.01; d *= 10) {
        double x = logpos(d, xlo, xhi, W);
        fprintf(o, "<line x1='%.1f' y1='0' x2='%.1f' y2='%g' stroke='#ddd'/><text x='%.1f' y='%g' font-size='10' text-anchor='middle'>%g</text>\n", x, x, H, x, H + 14, d);
    }
    for (d = ylo; d <= yhi * 1.01; d *= 10) {
        double y = H - logpos(d, ylo, yhi, H);
        fprintf(o, "<line x1='0' y1='%.1f' x2='%g' y2='%.1f' stroke='#ddd'/><text x='-4' y='%.1f' font-size='10' text-anchor='end'>%g%%</text>\n", y, W, y, y + 3, d);
    }
    fprintf(o, "<text x='%g' y='%g' font-size='11' text-anchor='middle'>one frame on this host, ms (median over maps)</text>\n", W / 2, H + 30);
    if (!which && sh_level > 0) {
        double y = H - logpos(sh_level, ylo, yhi, H);
        fprintf(o, "<line x1='0' y1='%.1f' x2='%g' y2='%.1f' stroke='#8c564b' stroke-dasharray='2 4'/><text x='%g' y='%.1f' font-size='10' fill='#8c564b' text-anchor='end'>SH9 irradiance (9 numbers, no lights, no shadows): %.2f%%</text>\n",
                y, W, y, W - 4, y - 4, sh_level);
    }
    for (m = 0; m < NMETHODS; m++) {
        fprintf(o, "<polyline fill='none' stroke='%s' stroke-width='1.5' points='", colours[m]);
        for (k = 0; k < NCOUNTS - 1; k++)
            if (med[m][k].ok) fprintf(o, "%.1f,%.1f ", logpos(med[m][k].ms, xlo, xhi, W), H - logpos(which ? med[m][k].occluded : med[m][k].diffuse, ylo, yhi, H));
        fprintf(o, "'/>\n");
        for (k = 0; k < NCOUNTS; k++) {
            double x, y;
            if (!med[m][k].ok) continue;
            x = logpos(med[m][k].ms, xlo, xhi, W); y = H - logpos(which ? med[m][k].occluded : med[m][k].diffuse, ylo, yhi, H);
            if (counts[k] == AUTO) fprintf(o, "<rect x='%.1f' y='%.1f' width='7' height='7' fill='%s'/>", x - 3.5, y - 3.5, colours[m]);
            else fprintf(o, "<circle cx='%.1f' cy='%.1f' r='3' fill='%s'/>", x, y, colours[m]);
            fprintf(o, "<text x='%.1f' y='%.1f' font-size='9' fill='%s'>%s%.0f</text>\n", x + 4, y - 4, colours[m], counts[k] == AUTO ? "auto " : "", med[m][k].lights);
        }
    }
    { /* the Pareto front: points no other point beats on both time and error */
        double px[NMETHODS * NCOUNTS], py[NMETHODS * NCOUNTS];
        int n = 0, i, j;
        for (m = 0; m < NMETHODS; m++)
            for (k = 0; k < NCOUNTS; k++) {
                int dominated = 0, m2, k2;
                double e = which ? med[m][k].occluded : med[m][k].diffuse;
                if (!med[m][k].ok) continue;
                for (m2 = 0; m2 < NMETHODS; m2++)
                    for (k2 = 0; k2 < NCOUNTS; k2++) {
                        double e2 = which ? med[m2][k2].occluded : med[m2][k2].diffuse;
                        if (med[m2][k2].ok && (m2 != m || k2 != k) && med[m2][k2].ms <= med[m][k].ms && e2 <= e && (med[m2][k2].ms < med[m][k].ms || e2 < e)) dominated = 1;
                    }
                if (!dominated) { px[n] = med[m][k].ms; py[n++] = e; }
            }
        for (i = 1; i < n; i++) /* by time */
            for (j = i; j > 0 && px[j] < px[j - 1]; j--) { double t = px[j]; px[j] = px[j - 1]; px[j - 1] = t; t = py[j]; py[j] = py[j - 1]; py[j - 1] = t; }
        fprintf(o, "<polyline fill='none' stroke='#000' stroke-dasharray='4 3' points='");
        for (i = 0; i < n; i++) fprintf(o, "%.1f,%.1f ", logpos(px[i], xlo, xhi, W), H - logpos(py[i], ylo, yhi, H));
        fprintf(o, "'/>\n");
    }
    fprintf(o, "</g>\n");
}

int main(int argc, char **argv)
{
    const char *out = argc > 1 ? argv[1] : "build/bench";
    static point res[MAXMAPS][NMETHODS][NCOUNTS];
    static double sh_ms[MAXMAPS], sh_diffuse[MAXMAPS];
    ep_live_cfg live_cfg;
    point med[NMETHODS][NCOUNTS];
    char names[MAXMAPS][64], path[1024];
    int nmaps = 0, m, k, i, a;
    FILE *csv, *svg;
    uint32_t ncap = ep_q2_nodes(10000 + 2);
    ep_q2node *nodes = malloc(sizeof *nodes * ncap);
    ep_q2auto *au = malloc(sizeof *au);
    ep_lightset ls;
    ev_light *el = malloc(sizeof *el * 15020);
    ls.light = malloc(sizeof *ls.light * 15020);
    ls.cap = 15020; /* live's slack: half as many again */
    ep_live_defaults(&live_cfg);
    if (argc < 3) { fprintf(stderr, "usage: bench_chart OUTDIR MAP.hdr...\n"); return 2; }
    snprintf(path, sizeof path, "%s/results.csv", out);
    if (!(csv = fopen(path, "w"))) { fprintf(stderr, "bench-chart: cannot write %s\n", path); return 1; }
    fprintf(csv, "map,method,lights_asked,lights,ms,diffuse_percent,occluded_percent,power_percent\n");
    for (a = 2; a < argc && nmaps < MAXMAPS; a++) {
        const char *name = strrchr(argv[a], '/') ? strrchr(argv[a], '/') + 1 : argv[a];
        ep_image im;
        uint32_t *pw;
        uint64_t *hw;
        if (!load(argv[a], &im)) { fprintf(stderr, "bench-chart: %s: not a readable map, skipped\n", argv[a]); continue; }
        snprintf(names[nmaps], sizeof names[0], "%.63s", name);
        pw = malloc((ep_pharr_work_words(im.w, im.h) > ep_hemigon_work_words(64, im.layout) ? ep_pharr_work_words(im.w, im.h)
                                                                                            : ep_hemigon_work_words(64, im.layout)) * sizeof *pw);
        hw = malloc(ep_hpx_map_words(6, im.w) * sizeof *hw);
        fprintf(stderr, "bench-chart: map %d of %d, %s (%ux%u):", nmaps + 1, argc - 2, name, im.w, im.h);
        for (m = 0; m < NMETHODS; m++)
            for (k = 0; k < NCOUNTS; k++) {
                point *p = &res[nmaps][m][k];
                double t[7];
                int runs = counts[k] >= 1000 || counts[k] == AUTO ? 3 : 7, r;
                ev_result er;
                p->ok = 0;
                long nl = 0;
                if ((m <= 1 || m >= LIVE) && counts[k] == AUTO) continue; /* the automatic count is the Q2-Tree's */
                if (m == LIVE && ep_live_lights(counts[k], &live_cfg) > EP_FILTER_MAX_LIGHTS) continue; /* its smoother's limit */
                if (m == LIVE) frame(&im, m, counts[k], &ls, pw, hw, nodes, ncap, au); /* the sequence's first frame */
                for (r = 0; r < runs; r++) {
                    double t0 = now_ms();
                    if (m == MEDIANCUT) { if ((nl = median_cut(&im, counts[k], el)) < 0) break; }
                    else if (frame(&im, m, counts[k], &ls, pw, hw, nodes, ncap, au) != EP_OK) break;
                    t[r] = now_ms() - t0;
                }
                if (m != MEDIANCUT && r == runs) nl = (long)ev_from_lightset(&ls, el);
                if (r < runs || ev_evaluate(&im, el, (size_t)nl, &er) != 0) { fprintf(stderr, " [%s %u failed]", method_names[m], counts[k]); continue; }
                p->ms = median(t, runs); p->diffuse = 100 * er.diffuse; p->occluded = 100 * er.occluded; p->lights = (double)nl; p->ok = 1;
                fprintf(csv, "%s,%s,%s%u,%ld,%.4f,%.4f,%.4f,%.5f\n", name, method_names[m], counts[k] == AUTO ? "auto:" : "", counts[k] == AUTO ? 1u : counts[k],
                        nl, p->ms, p->diffuse, p->occluded, 100 * er.power);
                fprintf(stderr, ".");
            }
        { /* SH9: accuracy only (no lights to time against the others, nor to occlude) */
            sh9 sh;
            double t0 = now_ms(), d;
            sh9_project(&im, &sh);
            sh_ms[nmaps] = now_ms() - t0;
            if (ev_diffuse_of(&im, sh9_irradiance, &sh, &d) == 0) {
                sh_diffuse[nmaps] = 100 * d;
                fprintf(csv, "%s,sh9,9 coefficients,0,%.4f,%.4f,,\n", name, sh_ms[nmaps], sh_diffuse[nmaps]);
            }
        }
        fprintf(stderr, "\n");
        free(pw); free(hw); free(im.px);
        nmaps++;
    }
    fclose(csv);
    if (!nmaps) { fprintf(stderr, "bench-chart: no readable maps\n"); return 1; }
    printf("%-16s %7s %8s %10s %10s %10s\n", "method", "lights", "(median)", "ms", "diffuse", "occluded");
    for (m = 0; m < NMETHODS; m++)
        for (k = 0; k < NCOUNTS; k++) {
            double v[4][MAXMAPS];
            int n = 0;
            for (i = 0; i < nmaps; i++)
                if (res[i][m][k].ok) { v[0][n] = res[i][m][k].ms; v[1][n] = res[i][m][k].diffuse; v[2][n] = res[i][m][k].occluded; v[3][n++] = res[i][m][k].lights; }
            med[m][k].ok = n == nmaps;
            if (!med[m][k].ok) continue;
            med[m][k].ms = median(v[0], n); med[m][k].diffuse = median(v[1], n); med[m][k].occluded = median(v[2], n); med[m][k].lights = median(v[3], n);
            printf("%-16s %7s %8.0f %10.3f %9.3f%% %9.3f%%\n", method_names[m], counts[k] == AUTO ? "auto 1%" : "", med[m][k].lights, med[m][k].ms, med[m][k].diffuse, med[m][k].occluded);
        }
    {
        double v[MAXMAPS], t[MAXMAPS];
        for (i = 0; i < nmaps; i++) { v[i] = sh_diffuse[i]; t[i] = sh_ms[i]; }
        sh_level = median(v, nmaps);
        printf("%-16s %7s %8s %10.3f %9.3f%% %10s\n", "sh9 (peer)", "", "9 coef", median(t, nmaps), sh_level, "-");
    }
    snprintf(path, sizeof path, "%s/speed-accuracy.svg", out);
    if (!(svg = fopen(path, "w"))) { fprintf(stderr, "bench-chart: cannot write %s\n", path); return 1; }
    fprintf(svg, "<svg xmlns='http://www.w3.org/2000/svg' width='1000' height='470' font-family='sans-serif'>\n<rect width='1000' height='470' fill='#fff'/>\n");
    fprintf(svg, "<text x='500' y='20' font-size='14' text-anchor='middle'>envprobe: speed against accuracy, medians over %d maps</text>\n", nmaps);
    fprintf(svg, "<text x='500' y='38' font-size='11' text-anchor='middle'>dots: 16, 64, 200, 256, 1000, 10000 lights asked (labels: lights given); squares: -n auto --tolerance 1%%; dashed: the Pareto front</text>\n");
    panel(svg, 70, 70, "diffuse error", med, 0);
    panel(svg, 560, 70, "occluded error", med, 1);
    for (m = 0; m < NMETHODS; m++)
        fprintf(svg, "<text x='%d' y='460' font-size='12' fill='%s'>&#9679; %s</text>\n", 60 + 150 * m, colours[m], method_names[m]);
    fprintf(svg, "</svg>\n");
    fclose(svg);
    fflush(stdout);
    fprintf(stderr, "bench-chart: wrote %s/results.csv and %s\n", out, path);
    free(nodes); free(au); free(el); free(ls.light);
    return 0;
}
