/* SPDX-License-Identifier: MIT */
/* Merging several cameras (host only): the paper's claim for Algorithm 2 as a property test,
 * the merge's own exactness flag held to it, the PDF merge against a float twin, the merged
 * tree's compact form, and the errors. Maps: the .hdr files in the directory given (real
 * maps), else the built-in scene's variants. */
#include <dirent.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"
#include "../port/sim/scene.h"
#include "check.h"

#define ORDER 5     /* nside 32: 12288 pixels, enough for trees of a few hundred lights */
#define MAXMAPS 16
#define CAMS 4

typedef struct {
    ep_image im;
    ep_hpx_map m;
    uint64_t *work;
} cam_map;

static int load(const char *path, ep_image *im)
{
    FILE *f = fopen(path, "rb");
    uint8_t *buf;
    long n;
    ep_hdr_info info;
    int r;
    if (!f) return 1;
    fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)n);
    if (fread(buf, 1, (size_t)n, f) != (size_t)n) n = 0;
    fclose(f);
    r = ep_hdr_peek(buf, (size_t)n, &info) != EP_OK;
    if (!r) {
        im->cap_px = (size_t)info.w * info.h;
        im->px = malloc(im->cap_px * 3 * sizeof *im->px);
        r = ep_hdr_read(buf, (size_t)n, im, &info) != EP_OK;
    }
    free(buf);
    return r;
}

/* A copy of src turned by `quarter` quarters of a turn in azimuth and, for add, with a bright
 * lamp of 3x3 pixels added at (u, v): a probe deliberately unlike the others. */
static void variant(const ep_image *src, ep_image *dst, unsigned quarter, int add, unsigned u0, unsigned v0)
{
    uint32_t x, y;
    unsigned c;
    dst->cap_px = (size_t)src->w * src->h;
    dst->px = malloc(dst->cap_px * 3 * sizeof *dst->px);
    ep_image_init(dst, dst->px, dst->cap_px, src->w, src->h, src->layout);
    dst->scale_log2 = src->scale_log2;
    for (y = 0; y < src->h; y++)
        for (x = 0; x < src->w; x++) {
            size_t s = (size_t)y * src->w + (x + quarter * src->w / 4) % src->w, d = (size_t)y * src->w + x;
            for (c = 0; c < 3; c++) dst->px[3 * d + c] = src->px[3 * s + c];
        }
    if (add)
        for (y = v0; y < v0 + 3 && y < src->h; y++)
            for (x = u0; x < u0 + 3 && x < src->w; x++)
                for (c = 0; c < 3; c++) dst->px[3 * ((size_t)y * src->w + x) + c] = 0x40000000u >> c; /* far above the map */
}

/* Turns a map by `px` columns in azimuth. */
static void shift_cols(ep_image *im, unsigned px)
{
    uint32_t y, x, *row = malloc((size_t)im->w * 3 * sizeof *row);
    for (y = 0; y < im->h; y++) {
        uint32_t *r = im->px + (size_t)y * im->w * 3;
        memcpy(row, r, (size_t)im->w * 3 * sizeof *row);
        for (x = 0; x < im->w; x++) memcpy(r + 3 * x, row + 3 * ((x + px) % im->w), 3 * sizeof *row);
    }
    free(row);
}

/* 10% brighter, saturating. */
static void brighten(ep_image *im)
{
    size_t i;
    for (i = 0; i < (size_t)im->w * im->h * 3; i++) im->px[i] = im->px[i] > 0xE0000000u ? 0xFFFFFFFFu : im->px[i] + im->px[i] / 10;
}

static void map_build(cam_map *cm)
{
    size_t words = ep_hpx_map_words(ORDER, cm->im.w);
    cm->work = malloc(words * sizeof *cm->work);
    if (ep_hpx_map_build(&cm->m, &cm->im, ORDER, cm->work, words) != EP_OK) { printf("  map build failed\n"); exit(1); }
}

/* The weighted per-pixel mean of k maps, as a map of its own (long double sums, rounded once). */
static void mean_map(cam_map *const *cm, const double *w, unsigned k, ep_hpx_map *out, uint64_t **mem)
{
    uint32_t npix = cm[0]->m.npix, i;
    unsigned c, j;
    long double wsum = 0, peak = 0, scale, mscale;
    for (j = 0; j < k; j++) wsum += w[j];
    for (j = 0; j < k; j++) {
        long double u = ldexpl(cm[j]->m.unit_mant, cm[j]->m.unit_log2), t = (long double)cm[j]->m.sum[3][npix] * u * w[j] / wsum;
        if (t > peak) peak = t;
    }
    memset(out, 0, sizeof *out);
    out->order = ORDER; out->npix = npix; out->subsamples = 1;
    out->unit_mant = 1u << 31;
    out->unit_log2 = (int16_t)(ilogbl(peak) - 50 - 31); /* the whole map in about 2^50 units */
    out->mom_shift = 0; /* moments Σ Y·d within 2^50 */
    scale = ldexpl(1, -(out->unit_log2 + 31));
    mscale = ldexpl(scale, -(int)out->mom_shift);
    *mem = calloc((size_t)7 * (npix + 1), sizeof **mem);
    for (c = 0; c < 4; c++) out->sum[c] = *mem + (size_t)c * (npix + 1);
    for (c = 0; c < 3; c++) out->mom[c] = (int64_t *)(*mem + (size_t)(4 + c) * (npix + 1));
    for (i = 0; i < npix; i++) {
        for (c = 0; c < 7; c++) {
            long double v = 0;
            for (j = 0; j < k; j++) {
                const ep_hpx_map *m = &cm[j]->m;
                long double u = ldexpl(m->unit_mant, m->unit_log2) * w[j] / wsum;
                if (c < 4) v += (long double)(m->sum[c][i + 1] - m->sum[c][i]) * u;
                else v += (long double)(m->mom[c - 4][i + 1] - m->mom[c - 4][i]) * ldexpl(u, (int)m->mom_shift);
            }
            if (c < 4) out->sum[c][i + 1] = (uint64_t)llroundl(v * scale);
            else out->mom[c - 4][i + 1] = (int64_t)llroundl(v * mscale);
        }
    }
    for (c = 0; c < 4; c++) out->source_sum[c] = 0;
    ep_hpx_map_finish(out);
    for (c = 0; c < 4; c++) out->source_sum[c] = out->sum[c][npix];
}

/* A camera's compact tree of n lights, through the wire form and back. */
static int compact_of(const ep_hpx_map *m, uint32_t n, ep_q2compact *c)
{
    ep_q2tree t = {0};
    ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(n));
    static uint8_t buf[1 << 20];
    ep_buf b = {buf, sizeof buf, 0};
    int r = ep_q2_build(&t, m, n, nodes, ep_q2_nodes(n)) != EP_OK || ep_q2_write(&t, ep_buf_write, &b) != EP_OK;
    free(nodes);
    if (r) return 1;
    c->cap = ep_q2_nodes(n);
    c->leaf = malloc(sizeof *c->leaf * c->cap);
    return ep_q2_parse(buf, b.len, c) != EP_OK;
}

/* The angle between two directions, from the cross product (acos loses half the digits near 0). */
static double angle_d(const double a[3], const double b[3])
{
    double x = a[1] * b[2] - a[2] * b[1], y = a[2] * b[0] - a[0] * b[2], z = a[0] * b[1] - a[1] * b[0];
    return atan2(sqrt(x * x + y * y + z * z), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
}

static double angle(const int32_t a[3], const int32_t b[3])
{
    double x[3], y[3];
    unsigned c;
    for (c = 0; c < 3; c++) { x[c] = a[c]; y[c] = b[c]; }
    return angle_d(x, y);
}

static double power(const ep_light *l, int16_t log2) { return ldexp((double)l->rgb[0] + l->rgb[1] + l->rgb[2], log2); }

typedef struct { unsigned cases, exact, equal, flagged_wrong; double worst_angle, worst_power; } tally;

/* One case: cameras cm[0..k) with weights w, trees of n_in lights merged to n, against
 * Algorithm 1 on their weighted mean. Returns 1 when merged and mean-built trees are the same. */
static int one_case(cam_map *const *cm, const double *w, unsigned k, uint32_t n_in, uint32_t n, tally *t)
{
    ep_q2compact in[CAMS], out;
    const ep_q2compact *inp[CAMS];
    uint32_t wq[CAMS], cap, i;
    ep_q2mnode *node;
    ep_q2hent *heap;
    ep_q2merge_info info;
    ep_hpx_map mean;
    uint64_t *mem;
    ep_q2tree tm = {0};
    ep_q2node *nodes = malloc(sizeof *nodes * ep_q2_nodes(n));
    ep_lightset a, b;
    unsigned j;
    int same = 1;
    for (j = 0; j < k; j++) {
        CHECK_EQ(compact_of(&cm[j]->m, n_in, &in[j]), 0);
        inp[j] = &in[j];
        wq[j] = (uint32_t)(w[j] * 65536 + 0.5);
    }
    cap = ep_q2_merge_nodes(inp, k);
    node = malloc(sizeof *node * cap);
    heap = malloc(sizeof *heap * cap);
    out.cap = ep_q2_nodes(n);
    out.leaf = malloc(sizeof *out.leaf * out.cap);
    CHECK_EQ(ep_q2_merge(inp, wq, k, n, node, heap, cap, &out, &info), EP_OK);
    {
        double wr[CAMS];
        for (j = 0; j < k; j++) wr[j] = wq[j]; /* the weights as the merge saw them */
        mean_map(cm, wr, k, &mean, &mem);
    }
    CHECK_EQ(ep_q2_build(&tm, &mean, n, nodes, ep_q2_nodes(n)), EP_OK);
    if (tm.count != out.count) same = 0;
    for (i = 0; same && i < out.count; i++) same = tm.node[i].idx == out.leaf[i].idx && tm.node[i].level == out.leaf[i].level;
    t->cases++;
    t->exact += info.exact;
    t->equal += same;
    if (info.exact && !same) t->flagged_wrong++;
    if (same && info.exact) { /* then the lights agree but for the trees' rounding */
        double total = 0, wa = 0, wp = 0, wsum = 0;
        uint32_t l;
        for (j = 0; j < k; j++) wsum += wq[j];
        a.light = malloc(sizeof *a.light * out.count); a.cap = out.count;
        b.light = malloc(sizeof *b.light * out.count); b.cap = out.count;
        CHECK_EQ(ep_q2c_lights(&out, EP_PLACE_CENTROID, &a), EP_OK);
        CHECK_EQ(ep_q2_lights(&tm, EP_PLACE_CENTROID, &b), EP_OK);
        CHECK_EQ(a.count, b.count);
        for (i = 0; i < b.count; i++) total += power(&b.light[i], b.rgb_log2);
        for (i = 0, l = 0; i < a.count && i < b.count; i++, l++) {
            double pa = 0, pb = power(&b.light[i], b.rgb_log2), slack = 0;
            unsigned c;
            while (!out.leaf[l].sum[3]) l++; /* lights are the lit leaves */
            { /* the powers from the sums themselves: a light set's rgb keeps 31 bits of its brightest light */
                uint32_t lo = tm.node[l].idx << 2 * (ORDER - tm.node[l].level), hi = (tm.node[l].idx + 1) << 2 * (ORDER - tm.node[l].level);
                double tb = 0;
                for (c = 0; c < 3; c++) {
                    pa += ldexp((double)out.leaf[l].sum[c] * out.unit_mant, out.unit_log2 + out.value_shift);
                    tb += ldexp((double)(mean.sum[c][hi] - mean.sum[c][lo]) * mean.unit_mant, mean.unit_log2);
                }
                pb = tb;
            }
            /* the trees' rounding: each camera leaf inside this light lost under 2^value_shift units a channel */
            for (j = 0; j < k; j++) {
                uint64_t lo = (uint64_t)out.leaf[l].idx << 2 * (ORDER - out.leaf[l].level), hi = lo + (1ull << 2 * (ORDER - out.leaf[l].level));
                uint32_t q, inside = 0;
                for (q = 0; q < in[j].count; q++) {
                    uint64_t st = (uint64_t)in[j].leaf[q].idx << 2 * (ORDER - in[j].leaf[q].level);
                    inside += st >= lo && st < hi;
                }
                slack += wq[j] / wsum * inside * 3 * ldexp(in[j].unit_mant, in[j].unit_log2 + in[j].value_shift);
            }
            if (pb < 1e-6 * total) continue; /* a light of a millionth of the map: its centroid is a few pixels' rounding */
            if (angle(a.light[i].dir_q30, b.light[i].dir_q30) > wa) wa = angle(a.light[i].dir_q30, b.light[i].dir_q30);
            if (fabs(pa / pb - 1) - slack / pb > wp) wp = fabs(pa / pb - 1) - slack / pb;
        }
        if (wa > t->worst_angle) t->worst_angle = wa;
        if (wp > t->worst_power) t->worst_power = wp;
        if (wa > 1e-6 || wp > 1e-6) t->flagged_wrong++; /* exact, so its values too */
        free(a.light); free(b.light);
    }
    for (j = 0; j < k; j++) free(in[j].leaf);
    free(node); free(heap); free(out.leaf); free(nodes); free(mem);
    return same;
}

/* The PDF merge against its float twin: the weighted mean direction, normalised, and the
 * weighted mean power, from the same Pharr samples. */
static void pdf_twin(cam_map *const *cm, const double *w, unsigned k, uint32_t n, double *worst_angle, double *worst_power)
{
    ep_lightset s[CAMS], out;
    const ep_lightset *sp[CAMS];
    uint32_t wq[CAMS], i;
    unsigned j, c;
    double wsum = 0;
    for (j = 0; j < k; j++) {
        ep_pharr ph;
        size_t words = ep_pharr_work_words(cm[j]->im.w, cm[j]->im.h);
        uint32_t *work = malloc(words * sizeof *work);
        s[j].light = malloc(sizeof *s[j].light * n); s[j].cap = n;
        CHECK_EQ(ep_pharr_build(&ph, &cm[j]->im, work, words), EP_OK);
        CHECK_EQ(ep_pharr_sample(&ph, n, &s[j]), EP_OK);
        free(work);
        sp[j] = &s[j];
        wq[j] = (uint32_t)(w[j] * 65536 + 0.5);
        wsum += wq[j];
    }
    out.light = malloc(sizeof *out.light * n); out.cap = n;
    CHECK_EQ(ep_lights_merge(sp, wq, k, &out), EP_OK);
    CHECK_EQ(out.count, n);
    for (i = 0; i < n && i < out.count; i++) {
        double d[3] = {0, 0, 0}, rgb[3] = {0, 0, 0}, dir[3], got[3], pe;
        for (j = 0; j < k; j++)
            for (c = 0; c < 3; c++) {
                d[c] += wq[j] / wsum * s[j].light[i].dir_q30[c] / 1073741824.0;
                rgb[c] += wq[j] / wsum * ldexp(s[j].light[i].rgb[c], s[j].rgb_log2);
            }
        for (c = 0; c < 3; c++) dir[c] = out.light[i].dir_q30[c];
        if (angle_d(d, dir) > *worst_angle) *worst_angle = angle_d(d, dir);
        for (c = 0; c < 3; c++) {
            got[c] = ldexp(out.light[i].rgb[c], out.rgb_log2);
            pe = rgb[c] > 0 ? fabs(got[c] / rgb[c] - 1) : 0;
            if (rgb[c] > ldexp(1, out.rgb_log2 + 12) && pe > *worst_power) *worst_power = pe; /* channels of 2^12 units or more */
        }
    }
    for (j = 0; j < k; j++) free(s[j].light);
    free(out.light);
}

int main(int argc, char **argv)
{
    const char *dir = argc > 1 ? argv[1] : "../shared/hdri";
    static cam_map maps[MAXMAPS];
    cam_map var[3];
    unsigned nmaps = 0, i, j;
    DIR *d = opendir(dir);
    static const double eq[CAMS] = {1, 1, 1, 1}, bil[CAMS] = {0.21, 0.09, 0.49, 0.21}; /* bilinear at (0.3, 0.7) */
    if (d) {
        struct dirent *de;
        char path[1024];
        while ((de = readdir(d)) && nmaps < MAXMAPS) {
            size_t len = strlen(de->d_name);
            if (len < 5 || strcmp(de->d_name + len - 4, ".hdr")) continue;
            snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
            if (!load(path, &maps[nmaps].im)) nmaps++;
        }
        closedir(d);
    }
    if (nmaps < 2) { /* a fresh machine: the built-in scene's variants */
        printf("  no maps in %s: the built-in scene's variants instead\n", dir);
        for (nmaps = 0; nmaps < 4; nmaps++) {
            ep_image *im = &maps[nmaps].im;
            im->cap_px = 256 * 128;
            im->px = malloc(im->cap_px * 3 * sizeof *im->px);
            ep_image_init(im, im->px, im->cap_px, 256, 128, EP_SPHERE);
            scene_render(im, nmaps);
        }
    }
    for (i = 0; i < nmaps; i++) map_build(&maps[i]);
    printf("  %u maps at HEALPix order %d\n", nmaps, ORDER);

    /* The paper's claim: merging the trees of k probes gives the tree Algorithm 1 builds on
       their per-pixel mean, provided every camera's tree holds every node of the mean's tree
       (deep enough wherever the mean's tree splits). Two sets of four probes per map: "near",
       what displaced cameras under distant light see (the map, turned by one and by two
       pixels, and 10% brighter), and "different", deliberately unlike (the map, the next map,
       the map turned a quarter, and the map with a lamp 2^30 times its pixels added). Each
       camera's tree is built with 1x, 4x and 16x the merge's lights, and complete (every pixel
       a leaf, which always meets the condition). */
    TEST("q2 merge: the mean map's own tree, exactly, when the trees are deep enough") {
        static const uint32_t counts[] = {63, 255}, factor[] = {1, 4, 16, 0};
        static const char *const set_name[] = {"near", "different"};
        tally t[2][4];
        unsigned f, set;
        memset(t, 0, sizeof t);
        for (i = 0; i < nmaps; i++) {
            cam_map *cm[CAMS];
            for (set = 0; set < 2; set++) {
                if (set == 0) {
                    variant(&maps[i].im, &var[0].im, 0, 0, 0, 0); shift_cols(&var[0].im, 1);
                    variant(&maps[i].im, &var[1].im, 0, 0, 0, 0); shift_cols(&var[1].im, 2);
                    variant(&maps[i].im, &var[2].im, 0, 0, 0, 0); var[2].im.scale_log2 = maps[i].im.scale_log2; brighten(&var[2].im);
                    cm[0] = &maps[i]; cm[1] = &var[0]; cm[2] = &var[1]; cm[3] = &var[2];
                } else {
                    variant(&maps[i].im, &var[0].im, 1, 0, 0, 0);
                    variant(&maps[i].im, &var[1].im, 0, 1, maps[i].im.w / 3, maps[i].im.h / 3);
                    variant(&maps[i].im, &var[2].im, 0, 0, 0, 0);
                    cm[0] = &maps[i]; cm[1] = &maps[(i + 1) % nmaps]; cm[2] = &var[0]; cm[3] = &var[1];
                }
                for (j = 0; j < 3; j++) map_build(&var[j]);
                for (f = 0; f < 4; f++)
                    for (j = 0; j < 2; j++) {
                        uint32_t n_in = factor[f] ? factor[f] * counts[j] : 12u << (2 * ORDER);
                        one_case(cm, eq, CAMS, n_in, counts[j], &t[set][f]);
                        one_case(cm, bil, CAMS, n_in, counts[j], &t[set][f]);
                        one_case(cm, eq, 2, n_in, counts[j], &t[set][f]); /* two cameras */
                    }
                for (j = 0; j < 3; j++) { free(var[j].im.px); free(var[j].work); }
            }
        }
        printf("  %-10s %-9s %6s %8s %8s %12s %12s\n", "probes", "trees", "cases", "exact", "equal", "worst rad", "worst power");
        for (set = 0; set < 2; set++)
            for (f = 0; f < 4; f++) {
                char name[16];
                if (factor[f]) snprintf(name, sizeof name, "%ux", factor[f]); else snprintf(name, sizeof name, "complete");
                printf("  %-10s %-9s %6u %8u %8u %12.2e %12.2e\n", set_name[set], name, t[set][f].cases, t[set][f].exact, t[set][f].equal,
                       t[set][f].worst_angle, t[set][f].worst_power);
                /* the flag never claims what does not hold: exact means the same tree, and the same
                   lights to 1e-6 rad, and in power to 1e-6 beyond the trees' own rounding (the
                   column: the worst relative excess over it, negative when within) */
                CHECK_EQ(t[set][f].flagged_wrong, 0);
            }
        /* complete trees always meet the condition */
        CHECK_EQ(t[0][3].exact, t[0][3].cases);
        CHECK_EQ(t[1][3].exact, t[1][3].cases);
        /* a deeper tree holds the shallower one (Algorithm 1 only adds splits), so the condition,
           once met, stays met: exact cases never fall with depth */
        for (set = 0; set < 2; set++)
            for (f = 1; f < 4; f++) CHECK_LE(t[set][f - 1].exact, t[set][f].exact);
        /* and it is needed: a lamp that one camera sees makes the mean's tree split deeper there
           than the others' trees of the same count go */
        CHECK(t[1][0].exact < t[1][0].cases);
    }

    TEST("q2 merge: one camera, or k copies of it, gives its own tree back") {
        for (i = 0; i < nmaps && i < 3; i++) {
            cam_map *cm[CAMS] = {&maps[i], &maps[i], &maps[i], &maps[i]};
            tally t = {0};
            one_case(cm, eq, 1, 255, 255, &t);
            one_case(cm, bil, CAMS, 63, 63, &t);
            CHECK_EQ(t.exact, t.cases);
            CHECK_EQ(t.equal, t.cases);
            CHECK_EQ(t.flagged_wrong, 0);
        }
    }

    TEST("q2 merge: the merged tree's compact form reads back the same") {
        ep_q2compact in[2], out, back;
        const ep_q2compact *inp[2];
        uint32_t w[2] = {1, 3}, cap;
        ep_q2mnode *node;
        ep_q2hent *heap;
        ep_q2merge_info info;
        static uint8_t buf[1 << 20];
        ep_buf b = {buf, sizeof buf, 0};
        CHECK_EQ(compact_of(&maps[0].m, 400, &in[0]), 0);
        CHECK_EQ(compact_of(&maps[1].m, 200, &in[1]), 0);
        inp[0] = &in[0]; inp[1] = &in[1];
        cap = ep_q2_merge_nodes(inp, 2);
        node = malloc(sizeof *node * cap); heap = malloc(sizeof *heap * cap);
        out.cap = back.cap = ep_q2_nodes(255);
        out.leaf = malloc(sizeof *out.leaf * out.cap); back.leaf = malloc(sizeof *back.leaf * back.cap);
        CHECK_EQ(ep_q2_merge(inp, w, 2, 255, node, heap, cap, &out, &info), EP_OK);
        CHECK_EQ(ep_q2c_write_frame(&out, 7, 1234567, ep_buf_write, &b), EP_OK);
        CHECK_EQ(ep_q2_parse(buf, b.len, &back), EP_OK);
        CHECK_EQ(back.count, out.count);
        CHECK_EQ(back.frame, 7);
        for (i = 0; i < out.count && i < back.count; i++) {
            unsigned c;
            CHECK_EQ(back.leaf[i].idx, out.leaf[i].idx);
            for (c = 0; c < 4; c++) /* values within the one shift that fits them into 32 bits */
                CHECK_LE((long long)(out.leaf[i].sum[c] - (back.leaf[i].sum[c] << back.value_shift)), (1ll << back.value_shift));
        }
        {
            ep_lightset ls;
            uint32_t lit = 0;
            ls.light = malloc(sizeof *ls.light * out.count); ls.cap = out.count;
            CHECK_EQ(ep_q2c_lights(&out, EP_PLACE_CENTROID, &ls), EP_OK);
            for (i = 0; i < out.count; i++) lit += out.leaf[i].sum[3] != 0;
            CHECK_EQ(ls.count, lit);
            CHECK_EQ(ls.count, ep_q2_count(255)); /* full-sphere maps: light everywhere, so exactly the count */
            free(ls.light);
        }
        printf("  merged 400 + 200 lights into %u leaves: %u union nodes, %u cuts, %zu bytes on the wire\n", out.count, info.union_nodes,
               info.cuts, b.len);
        /* errors: leaves that do not tile the sphere, no weight, too many cameras */
        in[1].leaf[5].idx ^= 1;
        CHECK_EQ(ep_q2_merge(inp, w, 2, 255, node, heap, cap, &out, &info), EP_E_FORMAT);
        in[1].leaf[5].idx ^= 1;
        w[0] = w[1] = 0;
        CHECK_EQ(ep_q2_merge(inp, w, 2, 255, node, heap, cap, &out, &info), EP_E_ARG);
        w[0] = 1;
        CHECK_EQ(ep_q2_merge(inp, w, EP_MAX_CAMERAS + 1, 255, node, heap, cap, &out, &info), EP_E_RANGE);
        CHECK_EQ(ep_q2_merge(inp, w, 2, 255, node, heap, cap - 1, &out, &info), EP_E_SPACE);
        /* a camera with weight 0 is left out: the other's tree comes back */
        CHECK_EQ(ep_q2_merge(inp, w, 2, 255, node, heap, cap, &out, &info), EP_OK);
        CHECK_EQ(info.exact, 1);
        free(node); free(heap); free(out.leaf); free(back.leaf); free(in[0].leaf); free(in[1].leaf);
    }

    TEST("pdf merge: the weighted mean of corresponding samples, against its float twin (1e-6 rad, 1e-6)") {
        double wa = 0, wp = 0;
        for (i = 0; i + 1 < nmaps; i++) {
            cam_map *cm[CAMS] = {&maps[i], &maps[i + 1], &maps[(i + 2) % nmaps], &maps[(i + 3) % nmaps]};
            pdf_twin(cm, bil, CAMS, 256, &wa, &wp);
            pdf_twin(cm, eq, 2, 64, &wa, &wp);
        }
        printf("  pdf merge: worst direction %.2e rad, worst channel %.2e\n", wa, wp);
        CHECK(wa < 1e-6);
        CHECK(wp < 1e-6);
    }

    TEST("pdf merge: sets that do not correspond are refused") {
        ep_light la[4], lb[3], lo[4];
        ep_lightset a, b, o;
        const ep_lightset *in[2] = {&a, &b};
        uint32_t w[2] = {1, 1};
        memset(la, 0, sizeof la); memset(lb, 0, sizeof lb);
        a.light = la; a.cap = a.count = 4; a.rgb_log2 = 0; a.method = EP_METHOD_PHARR;
        b.light = lb; b.cap = b.count = 3; b.rgb_log2 = 0; b.method = EP_METHOD_PHARR;
        o.light = lo; o.cap = 4;
        CHECK_EQ(ep_lights_merge(in, w, 2, &o), EP_E_ARG);
        b.count = 4; b.light = la; b.method = EP_METHOD_HEMIGON;
        CHECK_EQ(ep_lights_merge(in, w, 2, &o), EP_E_ARG);
        b.method = EP_METHOD_PHARR; o.cap = 3;
        CHECK_EQ(ep_lights_merge(in, w, 2, &o), EP_E_SPACE);
    }
    TEST("the client's response parser: whole, incomplete and bad responses") {
        static const char ok[] = "HTTP/1.1 200 OK\r\nContent-Length: 5\r\nX-Frame-Id: 42\r\n\r\nhello";
        ep_http_resp_in r;
        size_t n;
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)ok, strlen(ok), 100), EP_OK);
        CHECK_EQ(r.status, 200);
        CHECK_EQ(r.head.body_len, 5);
        CHECK(!memcmp(r.head.body, "hello", 5));
        CHECK_EQ(r.has_frame, 1);
        CHECK_EQ(r.frame, 42);
        for (n = 0; n < strlen(ok); n++) CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)ok, n, 100), EP_E_AGAIN); /* every prefix waits */
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)ok, strlen(ok), 4), EP_E_FORMAT); /* over the caller's limit */
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)"HTTP/1.1 200 OK\r\n\r\n", 19, 100), EP_E_FORMAT);
        CHECK(r.head.why && strstr(r.head.why, "Content-Length"));
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)"HTTP/2 200 OK\r\n", 15, 100), EP_E_FORMAT);
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)"HTTP/1.1 20 OK\r\n", 16, 100), EP_E_FORMAT);
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n", 47, 100), EP_E_FORMAT);
        CHECK_EQ(ep_http_parse_response(&r, (const uint8_t *)"HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n", 45, 100), EP_OK);
        CHECK_EQ(r.status, 404);
        CHECK_EQ(r.head.keep_alive, 0);
    }

    TEST("the light set's wire form reads back, and bad forms are refused") {
        ep_light l[3], back[3];
        ep_lightset a, b;
        uint8_t buf[256];
        ep_buf o = {buf, sizeof buf, 0};
        memset(l, 0, sizeof l);
        for (i = 0; i < 3; i++) { l[i].dir_q30[2] = 1 << 30; l[i].rgb[0] = 100 + i; l[i].rgb[2] = 7; }
        l[1].dir_q30[0] = -(1 << 29);
        a.light = l; a.cap = a.count = 3; a.rgb_log2 = -12; a.method = EP_METHOD_HEMIGON; a.frame = 9; a.time_us = 1ull << 40;
        b.light = back; b.cap = 3;
        CHECK_EQ(ep_lights_bin_write(&a, ep_buf_write, &o), EP_OK);
        CHECK_EQ(ep_lights_bin_parse(buf, o.len, &b), EP_OK);
        CHECK_EQ(b.count, 3); CHECK_EQ(b.rgb_log2, -12); CHECK_EQ(b.method, EP_METHOD_HEMIGON); CHECK_EQ(b.frame, 9);
        CHECK(b.time_us == 1ull << 40);
        CHECK(!memcmp(back, l, sizeof l));
        CHECK_EQ(ep_lights_bin_parse(buf, o.len - 1, &b), EP_E_TRUNCATED);
        b.cap = 2;
        CHECK_EQ(ep_lights_bin_parse(buf, o.len, &b), EP_E_SPACE);
        b.cap = 3;
        buf[0] = 'X';
        CHECK_EQ(ep_lights_bin_parse(buf, o.len, &b), EP_E_SIGNATURE);
        buf[0] = 'E'; buf[24] = 0xFF; buf[27] = 0x7F; /* a direction component far beyond 1 */
        CHECK_EQ(ep_lights_bin_parse(buf, o.len, &b), EP_E_FORMAT);
    }
    for (i = 0; i < nmaps; i++) { free(maps[i].im.px); free(maps[i].work); }
    return check_summary("merge");
}
