/* SPDX-License-Identifier: MIT */
/* The Q2-Tree in double precision (host only): the same definitions as the core, written
 * independently, with libchealpix for the pixel lookup. The tests hold the integer tree's
 * error to within 10% of this one's. */
#ifndef EP_TWIN_Q2_H
#define EP_TWIN_Q2_H
#include <chealpix.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"
#include "../port/tools/eval.h"

#define TQ_PI 3.14159265358979323846

typedef struct { double p; int level; long idx; } tq_node;

static inline int tq_before(const tq_node *a, const tq_node *b)
{
    if (a->p != b->p) return a->p > b->p;
    if (a->level != b->level) return a->level < b->level;
    return a->idx < b->idx;
}

/* n lights (rounded down to 12 + 3k; leaves without light neither count nor split) from im at
 * nside 2^order, each at its leaf's energy centroid, or with centre, at the leaf's centre (no
 * jitter: the paper's placement); returns the lights written (at most n + 2). */
static inline size_t twin_q2_placed(const ep_image *im, unsigned order, unsigned n, double a, double b, int centre, ev_light *out)
{
    long nside = 1L << order, npix = 12 * nside * nside, i;
    unsigned w = im->w, h = im->h, u, v, S = 4, si, sj, c;
    double tm = im->layout == EP_HEMISPHERE ? TQ_PI / 2 : TQ_PI;
    double (*acc)[7] = calloc((size_t)npix + 1, sizeof *acc), (*pre)[7] = calloc((size_t)npix + 1, sizeof *pre);
    tq_node *leaf = malloc(sizeof *leaf * (4 * n + 16));
    size_t count = 12, want = n <= 12 ? 12 : 12 + (n - 12) / 3 * 3, k, lit = 0, out_n = 0;
    for (v = 0; v < h; v++) {
        double dom = 2 * TQ_PI / w * (cos(tm * v / h) - cos(tm * (v + 1) / h)) / (S * S);
        for (u = 0; u < w; u++) {
            double rgb[3];
            for (c = 0; c < 3; c++) rgb[c] = ldexp(im->px[((size_t)v * w + u) * 3 + c], im->scale_log2) * dom;
            for (si = 0; si < S; si++)
                for (sj = 0; sj < S; sj++) {
                    double th = tm * (v + (si + 0.5) / S) / h, ph = 2 * TQ_PI * (u + (sj + 0.5) / S) / w;
                    double y = 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2];
                    long pix;
                    ang2pix_nest(nside, th, ph, &pix);
                    for (c = 0; c < 3; c++) acc[pix][c] += rgb[c];
                    acc[pix][3] += y;
                    acc[pix][4] += y * sin(th) * cos(ph); acc[pix][5] += y * sin(th) * sin(ph); acc[pix][6] += y * cos(th);
                }
        }
    }
    for (i = 0; i < npix; i++) for (c = 0; c < 7; c++) pre[i + 1][c] = pre[i][c] + acc[i][c];
#define TQ_SUM(q, ch) (pre[((q).idx + 1) << (2 * (order - (q).level))][ch] - pre[(q).idx << (2 * (order - (q).level))][ch])
#define TQ_PRIO(q) (TQ_SUM(q, 3) > 0 ? pow(TQ_SUM(q, 3), a) * pow(TQ_PI / 3 / pow(4, (q).level), b) : -1)
    for (i = 0; i < 12; i++) { leaf[i].level = 0; leaf[i].idx = i; leaf[i].p = TQ_PRIO(leaf[i]); lit += leaf[i].p > 0; }
    while (lit < want) { /* only leaves with light count, and only they split; a linear scan is plenty */
        size_t best = count;
        for (k = 0; k < count; k++)
            if (leaf[k].level < (int)order && leaf[k].p > 0 && (best == count || tq_before(&leaf[k], &leaf[best]))) best = k;
        if (best == count) break;
        {
            tq_node p = leaf[best];
            leaf[best] = leaf[--count];
            lit--;
            for (i = 0; i < 4; i++) {
                tq_node q; q.level = p.level + 1; q.idx = p.idx * 4 + i; q.p = TQ_PRIO(q);
                lit += q.p > 0;
                leaf[count++] = q;
            }
        }
    }
    for (k = 0; k < count; k++) { /* one light a leaf with light */
        double mx = TQ_SUM(leaf[k], 4), my = TQ_SUM(leaf[k], 5), mz = TQ_SUM(leaf[k], 6), len = sqrt(mx * mx + my * my + mz * mz);
        ev_light *o = &out[out_n];
        if (!(leaf[k].p > 0)) continue;
        for (c = 0; c < 3; c++) o->rgb[c] = TQ_SUM(leaf[k], c);
        if (len > 0 && !centre) { o->dir[0] = mx / len; o->dir[1] = my / len; o->dir[2] = mz / len; }
        else { /* the quad's centre */
            double th, ph;
            pix2ang_nest(1L << leaf[k].level, leaf[k].idx, &th, &ph);
            o->dir[0] = sin(th) * cos(ph); o->dir[1] = sin(th) * sin(ph); o->dir[2] = cos(th);
        }
        out_n++;
    }
#undef TQ_SUM
#undef TQ_PRIO
    free(acc); free(pre); free(leaf);
    return out_n;
}

static inline size_t twin_q2(const ep_image *im, unsigned order, unsigned n, double a, double b, ev_light *out)
{
    return twin_q2_placed(im, order, n, a, b, 0, out);
}
#endif
