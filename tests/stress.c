/* SPDX-License-Identifier: MIT */
/* The overflow claims at the compiled limits (host only): an EP_MAX_WIDTH x EP_MAX_HEIGHT map
 * with channels at 0xFFFFFFFF beside values 2^31 times dimmer, through the resampler, both
 * samplers and the HEALPix map at the finest order. Every sum must stay exact (no wrap). */
#include <stdlib.h>

#include "../envprobe.h"
#include "check.h"
#include "twin.h"

int main(void)
{
    static ep_image im;
    size_t n = (size_t)EP_MAX_WIDTH * EP_MAX_HEIGHT, i;
    uint32_t s = 1;
    double truth;
    im.px = malloc(n * 3 * sizeof *im.px);
    ep_image_init(&im, im.px, n, EP_MAX_WIDTH, EP_MAX_HEIGHT, EP_SPHERE);
    for (i = 0; i < n * 3; i++) { s = s * 1103515245u + 12345u; im.px[i] = (s >> 8) >> (s >> 27); }
    for (i = 0; i < 4096 * 3; i++) im.px[i + n] = 0xFFFFFFFFu; /* a saturated band across the map */
    im.scale_log2 = -20;
    truth = twin_power(&im, 3);
    TEST("Pharr at 4096x2048 with saturated channels: power within the row shares' 1e-5") {
        ep_pharr ph;
        ep_lightset ls;
        size_t words = ep_pharr_work_words(im.w, im.h);
        uint32_t *work = malloc(words * sizeof *work), k;
        double y = 0;
        ls.light = malloc(sizeof *ls.light * 4096); ls.cap = 4096;
        CHECK_EQ(ep_pharr_build(&ph, &im, work, words), EP_OK);
        CHECK_EQ(ep_pharr_sample(&ph, 4096, &ls), EP_OK);
        for (k = 0; k < ls.count; k++)
            y += twin_luminance(ldexp(ls.light[k].rgb[0], ls.rgb_log2), ldexp(ls.light[k].rgb[1], ls.rgb_log2), ldexp(ls.light[k].rgb[2], ls.rgb_log2));
        printf("  luminance power: lights/truth - 1 = %.2e (bound 1e-5, the row shares' precision; a wrap would be gross)\n", y / truth - 1);
        CHECK(fabs(y / truth - 1) < 1e-5);
        free(work); free(ls.light);
    }
    TEST("HEALPix map at order 7 and the Q2-Tree: sums exact, power within 1e-5") {
        ep_hpx_map m;
        ep_q2tree t = {0};
        ep_lightset ls;
        size_t words = ep_hpx_map_words(EP_HPX_MAX_ORDER, im.w);
        uint64_t *work = malloc(words * sizeof *work);
        ep_q2node *nodes = malloc(sizeof *nodes * 10000);
        unsigned c, k;
        double y = 0;
        ls.light = malloc(sizeof *ls.light * 10000); ls.cap = 10000;
        CHECK_EQ(ep_hpx_map_build(&m, &im, EP_HPX_MAX_ORDER, work, words), EP_OK);
        for (c = 0; c < 4; c++) CHECK(m.sum[c][m.npix] == m.source_sum[c]);
        CHECK_EQ(ep_q2_build(&t, &m, 10000, nodes, 10000), EP_OK);
        CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
        for (k = 0; k < ls.count; k++)
            y += twin_luminance(ldexp(ls.light[k].rgb[0], ls.rgb_log2), ldexp(ls.light[k].rgb[1], ls.rgb_log2), ldexp(ls.light[k].rgb[2], ls.rgb_log2));
        printf("  %u lights: luminance power lights/truth - 1 = %.2e (bound 1e-5)\n", (unsigned)ls.count, y / truth - 1);
        CHECK(fabs(y / truth - 1) < 1e-5);
        free(work); free(nodes); free(ls.light);
    }
    TEST("resampling 4096x2048 into the 360x90 probe keeps the upper half's power to 1e-5") {
        ep_image probe;
        static uint32_t px[360 * 90 * 3];
        double up = 0, pr;
        unsigned v, u;
        ep_image_init(&probe, px, 360 * 90, 360, 90, EP_HEMISPHERE);
        CHECK_EQ(ep_resample(&im, &probe), EP_OK);
        for (v = 0; v < im.h / 2; v++) {
            double row = 0;
            for (u = 0; u < im.w; u++) row += twin_luminance(twin_px(&im, u, v, 0), twin_px(&im, u, v, 1), twin_px(&im, u, v, 2));
            up += row * 4 * TWIN_PI * twin_row_share(v, im.h, EP_SPHERE) / im.w;
        }
        pr = twin_power(&probe, 3);
        printf("  probe/upper half - 1 = %.2e (bound 1e-5)\n", pr / up - 1);
        CHECK(fabs(pr / up - 1) < 1e-5);
    }
    free(im.px);
    return check_summary("stress");
}
