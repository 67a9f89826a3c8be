/* SPDX-License-Identifier: MIT */
/* The integer HEALPix against Debian's libchealpix (host only): indices of 10^6 random
 * directions, and every pixel centre at nside 64. */
#include <math.h>
#include <stdlib.h>
#include <chealpix.h>

#include "../envprobe.h"
#include "check.h"

#define PI 3.14159265358979323846L

static uint32_t rs = 88172645u;
static uint32_t rnd(void) { rs ^= rs << 13; rs ^= rs >> 17; rs ^= rs << 5; return rs; }

static long double ang(uint32_t a) { return a * (2 * PI / 4294967296.0L); }

/* Distance, in pixel units, from the point to the nearest pixel edge HEALPix computes
 * with (the edge lines of loc2pix), in long double: a mismatch is a tie when it is tiny. */
static long double edge_distance(unsigned order, uint32_t theta, uint32_t phi)
{
    long double nside = (long double)(1u << order), z = cosl(ang(theta)), za = fabsl(z), tt = phi / 1073741824.0L, d;
    long double band = fabsl(za - 2.0L / 3) * nside; /* the belt/cap boundary */
    if (za <= 2.0L / 3) {
        long double t1 = nside * (0.5L + tt), t2 = nside * z * 0.75L;
        long double a = t1 - t2, b = t1 + t2;
        d = fminl(fabsl(a - roundl(a)), fabsl(b - roundl(b)));
    } else {
        long double tp = tt - floorl(tt), tmp = nside * sqrtl(3 * (1 - za));
        long double a = tp * tmp, b = (1 - tp) * tmp;
        d = fminl(fabsl(a - roundl(a)), fabsl(b - roundl(b)));
        d = fminl(d, fabsl(tp) * nside);
    }
    return fminl(d, band);
}

int main(void)
{
    unsigned order;
    TEST("ang2pix agrees with libchealpix ang2pix_nest on 10^6 random directions, except ties") {
        long mismatches = 0, untied = 0, n = 0;
        long double worst_tie = 0;
        for (order = 0; order <= EP_HPX_MAX_ORDER; order++) {
            long count = order == 6 ? 1000000 : 100000, i;
            for (i = 0; i < count; i++, n++) {
                uint32_t th, ph = rnd();
                long ref;
                if (i & 1) th = rnd() >> 1;                                     /* uniform in θ */
                else th = (uint32_t)(acosl(1 - 2 * (rnd() / 4294967296.0L)) / (2 * PI) * 4294967296.0L); /* uniform on the sphere */
                if (th > (1u << 31)) th = 1u << 31;
                ang2pix_nest(1L << order, (double)ang(th), (double)ang(ph), &ref);
                if ((long)ep_hpx_ang2pix(order, th, ph) != ref) {
                    long double d = edge_distance(order, th, ph);
                    mismatches++;
                    if (d > worst_tie) worst_tie = d;
                    if (d > 1e-6L) { untied++; if (untied < 5) printf("  order %u theta %u phi %u: ours %u, chealpix %ld (%.3Lg from an edge)\n", order, th, ph, ep_hpx_ang2pix(order, th, ph), ref, d); }
                }
            }
        }
        printf("  %ld directions at orders 0..%d: %ld mismatches, all within %.2Lg pixel of an edge; %ld elsewhere (bound 0)\n",
               n, EP_HPX_MAX_ORDER, mismatches, worst_tie, untied);
        CHECK_EQ(untied, 0);
    }
    TEST("every pixel centre at nside 64 matches pix2ang_nest, and maps back to its pixel") {
        uint32_t pix, back_bad = 0;
        double worst = 0;
        for (pix = 0; pix < 12u * 64 * 64; pix++) {
            int32_t d[3];
            uint32_t th, ph;
            double rt, rp, e, dot;
            long rpix;
            ep_hpx_pix2vec(6, pix, d, &th, &ph);
            pix2ang_nest(64, pix, &rt, &rp);
            {   /* the angle as atan2(|a×b|, a·b): acos near 1 would turn 1e-9 of length into 4e-5 rad */
                double a[3] = {d[0] / 1073741824.0, d[1] / 1073741824.0, d[2] / 1073741824.0};
                double b[3] = {sin(rt) * cos(rp), sin(rt) * sin(rp), cos(rt)};
                double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2], cz = a[0] * b[1] - a[1] * b[0];
                dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
                e = atan2(sqrt(cx * cx + cy * cy + cz * cz), dot);
            }
            if (e > worst) worst = e;
            ang2pix_nest(64, (double)ang(th), (double)ang(ph), &rpix);
            back_bad += ep_hpx_ang2pix(6, th, ph) != pix || rpix != (long)pix || ep_hpx_vec2pix(6, d) != pix;
        }
        printf("  49152 centres: worst angular error %.3g rad (bound 1e-8); %u do not map back (bound 0)\n", worst, back_bad);
        CHECK(worst < 1e-8);
        CHECK_EQ(back_bad, 0);
    }
    TEST("atan2 within 8 units (1.2e-8 rad) of libm, and isqrt exact") {
        int i, worst = 0;
        for (i = 0; i < 1000000; i++) {
            int32_t y = (int32_t)rnd() >> (rnd() % 30), x = (int32_t)rnd() >> (rnd() % 30);
            double ref = atan2((double)y, (double)x);
            long double r = (ref < 0 ? ref + 2 * PI : ref) / (2 * PI) * 4294967296.0L;
            int64_t e = (int64_t)ep_atan2(y, x) - (int64_t)llroundl(r);
            if (e > 2147483648ll) e -= 4294967296ll;
            if (e < -2147483648ll) e += 4294967296ll;
            if (e < 0) e = -e;
            if (e > worst) worst = (int)e;
        }
        printf("  worst atan2 error %d units of 2^-32 turn (bound 8)\n", worst);
        CHECK_LE(worst, 8);
        for (i = 0; i < 1000000; i++) {
            uint64_t x = ((uint64_t)rnd() << 32 | rnd()) >> (rnd() % 64), r = ep_isqrt64(x);
            CHECK(r * r <= x && (r + 1) * (r + 1) > x);
        }
    }
    return check_summary("healpix");
}
