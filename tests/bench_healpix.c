/* SPDX-License-Identifier: MIT */
/* make bench, HEALPix against its peer: ep_hpx_ang2pix (integer) and libchealpix's
 * ang2pix_nest (double) on the same 10^6 directions at nside 64, timed in one run (the best of
 * five passes each), with the number of pixels they disagree on. A host tool; may use floats.
 *   bench_healpix */
#define _POSIX_C_SOURCE 200809L
#include <chealpix.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "../envprobe.h"

#define N 1000000
#define ORDER 6

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

int main(void)
{
    static uint32_t th[N], ph[N];
    static double thd[N], phd[N];
    static long ours[N], ref[N];
    double best_ours = 1e30, best_ref = 1e30;
    uint64_t s = 0x9E3779B97F4A7C15ull;
    long i, differ = 0;
    int pass;
    for (i = 0; i < N; i++) { /* θ over [0, π], φ over [0, 2π): Q32 turns and their doubles */
        s ^= s >> 12; s ^= s << 25; s ^= s >> 27;
        th[i] = (uint32_t)((s * 2685821657736338717ull) >> 33);
        s ^= s >> 12; s ^= s << 25; s ^= s >> 27;
        ph[i] = (uint32_t)((s * 2685821657736338717ull) >> 32);
        thd[i] = th[i] * (6.283185307179586 / 4294967296.0);
        phd[i] = ph[i] * (6.283185307179586 / 4294967296.0);
    }
    for (pass = 0; pass < 5; pass++) {
        double t0 = now_ns(), t1;
        for (i = 0; i < N; i++) ours[i] = (long)ep_hpx_ang2pix(ORDER, th[i], ph[i]);
        t1 = now_ns();
        if (t1 - t0 < best_ours) best_ours = t1 - t0;
        t0 = now_ns();
        for (i = 0; i < N; i++) ang2pix_nest(1L << ORDER, thd[i], phd[i], &ref[i]);
        t1 = now_ns();
        if (t1 - t0 < best_ref) best_ref = t1 - t0;
    }
    for (i = 0; i < N; i++) differ += ours[i] != ref[i];
    printf("peer,directions,ns_per_direction,peer_ns_per_direction,peer_over_ours,pixels_differing\n");
    printf("libchealpix ang2pix_nest (nside 64),%d,%.2f,%.2f,%.2f,%ld\n", N, best_ours / N, best_ref / N, best_ref / best_ours, differ);
    return 0;
}
