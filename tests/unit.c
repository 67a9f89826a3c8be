/* SPDX-License-Identifier: MIT */
/* Unit tests of the core. The integer tests run everywhere (host with ASan and UBSan,
 * armhf under qemu-arm, Cortex-M3 under qemu-system-arm); the float twins need
 * EP_TEST_FLOAT (host and armhf). */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"
#include "check.h"
#ifdef EP_TEST_FLOAT
#include "twin.h"
#endif
#include "golden.h"     /* EP_GOLDEN_*: hashes the host build printed (unit --golden), or 0 on the host */
#include "probe_data.h" /* ep_probe_hdr[]: the built-in scene at 64x32, written by the host tool */

/* ---- A test-side Radiance writer, independent of the core's, for crafting files. */
typedef struct { uint8_t *p; size_t n, cap; } tbuf;

static void tb_put(tbuf *b, const void *s, size_t n)
{
    if (b->n + n <= b->cap) memcpy(b->p + b->n, s, n);
    b->n += n;
}
static void tb_str(tbuf *b, const char *s) { tb_put(b, s, strlen(s)); }
static void tb_byte(tbuf *b, unsigned v) { uint8_t c = (uint8_t)v; tb_put(b, &c, 1); }

static void tb_header(tbuf *b, const char *extra, unsigned w, unsigned h)
{
    char line[64];
    tb_str(b, "#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n");
    if (extra) tb_str(b, extra);
    snprintf(line, sizeof line, "\n-Y %u +X %u\n", h, w);
    tb_str(b, line);
}

/* A row of RGBE pixels (w*4 bytes) as new-style RLE: channel by channel, in literals of
 * up to 128 bytes, except that a channel whose bytes are all equal is sent as runs. */
static void tb_rle_row(tbuf *b, const uint8_t *rgbe, unsigned w)
{
    unsigned ch, u;
    tb_byte(b, 2); tb_byte(b, 2); tb_byte(b, w >> 8); tb_byte(b, w & 255);
    for (ch = 0; ch < 4; ch++) {
        int same = 1;
        for (u = 1; u < w; u++) same &= rgbe[u * 4 + ch] == rgbe[ch];
        for (u = 0; u < w;) {
            unsigned n = w - u, k;
            if (same) { if (n > 127) n = 127; tb_byte(b, 128 + n); tb_byte(b, rgbe[ch]); }
            else { if (n > 128) n = 128; tb_byte(b, n); for (k = 0; k < n; k++) tb_byte(b, rgbe[(u + k) * 4 + ch]); }
            u += n;
        }
    }
}

/* Deterministic pseudo-random numbers (xorshift32). */
static uint32_t rng_state = 2463534242u;
static uint32_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

/* RGBE pixels with exponents in emax-24..emax (the range a frame holds exactly). */
static void random_rgbe(uint8_t *px, unsigned n, unsigned emax)
{
    unsigned i;
    for (i = 0; i < n; i++) {
        uint8_t *p = px + i * 4;
        p[3] = (uint8_t)(emax - rng() % 25);
        p[0] = (uint8_t)(rng() % 256); p[1] = (uint8_t)(rng() % 256); p[2] = (uint8_t)(128 + rng() % 128);
        if (i % 7 == 0) p[0] = p[1] = p[2] = p[3] = 0;
    }
}

static uint32_t hash32(uint32_t h, const void *data, size_t n)
{
    const uint8_t *p = (const uint8_t *)data;
    while (n--) { h ^= *p++; h *= 16777619u; } /* FNV-1a */
    return h;
}

#define MAXW 64
#define MAXH 32
static uint32_t px_a[MAXW * MAXH * 3];
/* scratch that tests take turns with, so the whole suite fits a 256 KiB microcontroller */
static union {
    uint32_t px[MAXW * MAXH * 3];
    ep_q2leaf q2[200];
    struct { ep_q2dnode pool[280]; ep_q2hent a[280], b[280]; ep_q2node tree[200]; } dyn;
    uint32_t hemigon[16 * 32 * 9 + 2 * 32]; /* ep_hemigon_work_words(16, EP_SPHERE) */
    ep_filter filter;
    char text[1024 * 80]; /* light sets as CSV and JSON */
    struct { uint8_t big[EP_MAX_HEADER_BYTES + EP_MAX_BODY + 64], out[2048]; char text[1024]; uint32_t px[16 * 4 * 3], back[16 * 4 * 3]; } http;
    struct { ep_q2leaf a[64], b[64], out[64]; ep_q2mnode node[EP_Q2_MERGE_NODES(2, 63)]; ep_q2hent heap[EP_Q2_MERGE_NODES(2, 63)]; } merge;
} scratch;
#define px_b scratch.px
static uint8_t file_a[MAXW * MAXH * 6 + 512], file_b[MAXW * MAXH * 6 + 512];
static uint8_t rgbe_a[MAXW * MAXH * 4];

#if EP_VERSION < 0x000900 /* the version is a preprocessor number: an application may test it so */
#error "EP_VERSION is not usable in #if"
#endif

static void test_errors(void)
{
    TEST("the core's version is the header's, and the header's parts make it up") {
        CHECK_EQ(ep_version(), EP_VERSION);
        CHECK_EQ(EP_VERSION, (uint32_t)(EP_VERSION_MAJOR * 65536 + EP_VERSION_MINOR * 256 + EP_VERSION_PATCH));
        CHECK(EP_VERSION_MINOR < 256 && EP_VERSION_PATCH < 256);
    }
    TEST("every error code has its own text") {
        int e, f;
        for (e = 0; e < EP_E__COUNT; e++) {
            CHECK(ep_strerror((ep_err)e) != NULL);
            for (f = 0; f < e; f++) CHECK(strcmp(ep_strerror((ep_err)e), ep_strerror((ep_err)f)) != 0);
        }
        CHECK(strcmp(ep_strerror((ep_err)999), "unknown error") == 0);
    }
}

/* The compile-time sizes: usable in static declarations (these compile only if they are
 * constant expressions), and equal to their run-time functions over their ranges. */
static uint64_t static_map[EP_HPX_MAP_WORDS(3, 64)];
static ep_q2node static_nodes[EP_Q2_NODES(24)];
static char static_csv[EP_LIGHTS_CSV_BYTES(24)], static_json[EP_LIGHTS_JSON_BYTES(24)];
typedef char sizes_are_constant[EP_Q2_NODES(63) == 4 * 63 + 12 && EP_REMAP_WORDS(160, 40, 240, 1) == 160 * 40 + 281 ? 1 : -1];

static void test_sizes(void)
{
    TEST("a 4:2:2 format on a sensor of odd width is refused (its last pair would be half outside the row)") {
        static uint32_t px[4 * 2 * 3];
        static uint8_t ws[4 * 2 * 3];
        static const uint32_t t_us[1] = {1000};
        ep_remap r;
        ep_image im;
        ep_fuse f;
        ep_calib cal;
        ep_calib_default(&cal);
        memset(&r, 0, sizeof r);
        r.pw = 4; r.ph = 2; r.sw = 161; r.sh = 120; r.taps = EP_TAPS_NEAREST;
        CHECK_EQ(ep_image_init(&im, px, 8, 4, 2, EP_HEMISPHERE), EP_OK);
        CHECK_EQ(ep_fuse_begin(&f, &r, &cal, EP_PIX_YUYV, t_us, 1, &im, ws, NULL, NULL), EP_E_ARG);
        CHECK_EQ(ep_fuse_begin(&f, &r, &cal, EP_PIX_UYVY, t_us, 1, &im, ws, NULL, NULL), EP_E_ARG);
        CHECK_EQ(ep_fuse_begin(&f, &r, &cal, EP_PIX_RGB888, t_us, 1, &im, ws, NULL, NULL), EP_OK);
        r.sw = 160;
        CHECK_EQ(ep_fuse_begin(&f, &r, &cal, EP_PIX_UYVY, t_us, 1, &im, ws, NULL, NULL), EP_OK);
    }
    TEST("every size macro equals its function over its range, and static buffers take it") {
        static const uint16_t widths[] = {1, 2, 7, 64, 90, 160, 360, 511, 512, 4096};
        static const uint8_t taps[] = {EP_TAPS_NEAREST, 1, 4, 16, EP_TAPS_AREA};
        uint32_t n, bad = 0;
        unsigned o, i, j, k, t, b;
        ep_calib cal;
        ep_remap r;
        ep_calib_default(&cal);
        for (n = 0; n <= 70000; n++)
            bad += EP_Q2_COUNT(n) != ep_q2_count(n) || EP_Q2_NODES(n) != ep_q2_nodes(n) || EP_Q2DYN_NODES(n) != ep_q2dyn_nodes(n) ||
                   EP_LIVE_LIGHTS(n) != ep_live_lights(n, NULL) || EP_LIVE_NODES(n) != ep_live_nodes(n, NULL);
        for (o = 0; o <= EP_HPX_MAX_ORDER; o++)
            for (i = 0; i < sizeof widths / sizeof widths[0]; i++) {
                bad += EP_HPX_MAP_WORDS(o, widths[i]) != ep_hpx_map_words(o, widths[i]);
                for (j = 0; j < sizeof widths / sizeof widths[0]; j++) {
                    bad += EP_HPX_APPLY_WORDS(o, widths[i], widths[j]) != ep_hpx_apply_words(o, widths[i], widths[j]);
                    bad += EP_GRID_WORDS(o, widths[i], widths[j]) != ep_grid_words(o, widths[i], widths[j]);
                    bad += EP_PHARR_WORK_WORDS(widths[i], widths[j]) != ep_pharr_work_words(widths[i], widths[j]);
                }
            }
        for (i = 1; i <= EP_HEMIGON_MAX_SIDE; i++)
            bad += EP_HEMIGON_WORK_WORDS(i, EP_SPHERE) != ep_hemigon_work_words((uint16_t)i, EP_SPHERE) ||
                   EP_HEMIGON_WORK_WORDS(i, EP_HEMISPHERE) != ep_hemigon_work_words((uint16_t)i, EP_HEMISPHERE);
        for (i = 0; i < sizeof widths / sizeof widths[0]; i++)
            for (j = 0; j < sizeof widths / sizeof widths[0]; j++)
                for (t = 0; t < 4; t++) /* every table but the area one, whose size follows the lens */
                    bad += EP_REMAP_WORDS(widths[i], widths[j], cal.lens.h, taps[t]) != ep_remap_words(&cal.lens, widths[i], widths[j], taps[t]);
        CHECK_EQ(EP_REMAP_WORDS(360, 90, 480, EP_TAPS_AREA), 0);
        memset(&r, 0, sizeof r);
        for (i = 0; i < sizeof widths / sizeof widths[0]; i++)
            for (t = 0; t < 5; t++)
                for (k = 1; k <= EP_MAX_FRAMES; k++)
                    for (b = 8; b <= 10; b += 2) {
                        r.sw = widths[i]; r.pw = 360; r.ph = 90; r.taps = taps[t];
                        bad += EP_FUSE_BURST_WORDS(widths[i], 360, 90, taps[t], k, b) != ep_fuse_burst_words(&r, k, b);
                    }
        CHECK_EQ(bad, 0);
        CHECK_EQ(sizeof static_map / sizeof static_map[0], ep_hpx_map_words(3, 64));
        CHECK_EQ(sizeof static_nodes / sizeof static_nodes[0], ep_q2_nodes(24));
    }
    TEST("the light set's text fits EP_LIGHTS_CSV_BYTES and EP_LIGHTS_JSON_BYTES at its longest numbers") {
        static ep_light l[24];
        ep_lightset ls;
        size_t len;
        unsigned i;
        for (i = 0; i < 24; i++) { /* the longest forms: -9.31323e-10 and 4.29497e-894 */
            l[i].dir_q30[0] = l[i].dir_q30[1] = l[i].dir_q30[2] = -1;
            l[i].rgb[0] = l[i].rgb[1] = l[i].rgb[2] = 0xFFFFFFFFu;
        }
        memset(&ls, 0, sizeof ls);
        ls.light = l; ls.cap = 24; ls.count = 24; ls.rgb_log2 = -3000; ls.frame = 0xFFFFFFFFu; ls.time_us = UINT64_MAX; ls.method = 255;
        CHECK_EQ(ep_lights_csv(&ls, static_csv, sizeof static_csv, &len), EP_OK);
        printf("  24 lights: CSV %zu of %zu bytes", len + 1, sizeof static_csv);
        CHECK(len + 1 <= sizeof static_csv && (len + 1) * 5 >= sizeof static_csv * 4); /* within the bound, and not loose by a quarter */
        CHECK_EQ(ep_lights_json(&ls, static_json, sizeof static_json, &len), EP_OK);
        printf(", JSON %zu of %zu\n", len + 1, sizeof static_json);
        CHECK(len + 1 <= sizeof static_json && (len + 1) * 5 >= sizeof static_json * 4);
    }
}

static void test_fixed(void)
{
    TEST("sin and cos hit the exact values at the quarter turns") {
        CHECK_EQ(ep_sin_q30(0), 0);
        CHECK_EQ(ep_sin_q30(1u << 30), 1 << 30);
        CHECK_EQ(ep_cos_q30(0), 1 << 30);
        CHECK_EQ(ep_sin_q30(1u << 31), 0);
        CHECK_EQ(ep_sin_q30(3u << 30), -(1 << 30));
    }
    TEST("sin^2 + cos^2 = 1 within 8 LSB of Q30") {
        int i;
        for (i = 0; i < 20000; i++) {
            uint32_t a = rng();
            int64_t s = ep_sin_q30(a), c = ep_cos_q30(a);
            int64_t one = (s * s + c * c) >> 30;
            CHECK_LE(one - (1 << 30) < 0 ? (1 << 30) - one : one - (1 << 30), 8);
        }
    }
    TEST("Halton base 2 is the bit reversal, base 3 the ternary reversal") {
        CHECK_EQ(ep_halton_q32(0, 2), 0);
        CHECK_EQ(ep_halton_q32(1, 2), 1u << 31);
        CHECK_EQ(ep_halton_q32(3, 2), 3u << 30);
        CHECK_EQ(ep_halton_q32(1, 3), 1431655765u); /* 1/3 · 2^32, truncated */
        CHECK_EQ(ep_halton_q32(3, 3), 477218588u);  /* 1/9 */
        CHECK_EQ(ep_halton_q32(5, 7), 0);           /* only bases 2 and 3 */
    }
    TEST("luminance weights sum to one: grey stays grey, and never exceeds the largest channel") {
        uint32_t g[3] = {0xFFFFFFFFu, 0xFFFFFFFFu, 0xFFFFFFFFu}, b[3] = {0, 0, 0xFFFFFFFFu};
        int i;
        CHECK_EQ(ep_luminance(g), 0xFFFFFFFFu);
        CHECK_EQ(ep_luminance(b), 310096640u); /* 1211315/2^24 of 2^32-1, rounded */
        for (i = 0; i < 10000; i++) {
            uint32_t p[3] = {rng(), rng(), rng()}, m = p[0];
            if (p[1] > m) m = p[1];
            if (p[2] > m) m = p[2];
            CHECK(ep_luminance(p) <= m);
        }
    }
    TEST("row shares of a map add up to the whole sphere or hemisphere, within 1e-5") {
        unsigned hs[] = {1, 2, 3, 90, 256, 1000, 2048}, k, v;
        for (k = 0; k < sizeof hs / sizeof hs[0]; k++) {
            uint64_t sum = 0, hemi = 0;
            for (v = 0; v < hs[k]; v++) {
                sum += ep_row_share_q31((uint16_t)v, (uint16_t)hs[k], EP_SPHERE);
                hemi += ep_row_share_q31((uint16_t)v, (uint16_t)hs[k], EP_HEMISPHERE);
            }
            CHECK_LE(sum > (1u << 31) ? sum - (1u << 31) : (1u << 31) - sum, 21475);
            CHECK_LE(hemi > (1u << 30) ? hemi - (1u << 30) : (1u << 30) - hemi, 10738);
        }
        CHECK_EQ(ep_row_share_q31(5, 5, EP_SPHERE), 0);
    }
    TEST("directions are unit vectors within 4 LSB") {
        int i;
        for (i = 0; i < 10000; i++) {
            int32_t d[3];
            int64_t n2;
            ep_dir_q30(rng() >> 1, rng(), d);
            n2 = ((int64_t)d[0] * d[0] + (int64_t)d[1] * d[1] + (int64_t)d[2] * d[2]) >> 30;
            CHECK_LE(n2 > (1 << 30) ? n2 - (1 << 30) : (1 << 30) - n2, 4);
        }
    }
#ifdef EP_TEST_FLOAT
    TEST("twin: sin and cos within 3 LSB of Q30 of libm, over 10^6 angles") {
        int i, worst = 0;
        for (i = 0; i < 1000000; i++) {
            uint32_t a = i < 64 ? (uint32_t)i << 26 : rng();
            double x = twin_angle(a);
            int es = (int)fabs(ep_sin_q30(a) - sin(x) * 1073741824.0);
            int ec = (int)fabs(ep_cos_q30(a) - cos(x) * 1073741824.0);
            if (es > worst) worst = es;
            if (ec > worst) worst = ec;
        }
        printf("  worst sin/cos error %d LSB (bound 3)\n", worst);
        CHECK_LE(worst, 3);
    }
    TEST("twin: Halton within 1 LSB of Q32 of the double radical inverse") {
        uint32_t i;
        for (i = 0; i < 100000; i++) {
            uint32_t idx = i < 50000 ? i : rng();
            CHECK_LE(fabs(ep_halton_q32(idx, 2) - twin_radinv(idx, 2) * 4294967296.0), 1);
            CHECK_LE(fabs(ep_halton_q32(idx, 3) - twin_radinv(idx, 3) * 4294967296.0), 1);
        }
    }
    TEST("twin: luminance within 1 LSB + 3e-8 (R+G+B) of the Rec. 709 weights in double") {
        int i;
        for (i = 0; i < 100000; i++) {
            uint32_t p[3] = {rng(), rng() >> (rng() % 32), rng() >> 8};
            double t = twin_luminance(p[0], p[1], p[2]);
            CHECK(fabs(ep_luminance(p) - t) <= 1.0 + 3e-8 * ((double)p[0] + p[1] + p[2]));
        }
    }
    TEST("twin: row shares within 1 LSB + 1e-5 relative of (cos θ0 − cos θ1)/2") {
        unsigned hs[] = {1, 7, 90, 256, 2048}, k, v, worst_v = 0;
        double worst = 0;
        for (k = 0; k < 5; k++)
            for (v = 0; v < hs[k]; v++) {
                unsigned l;
                for (l = 0; l < 2; l++) {
                    double t = twin_row_share(v, hs[k], (uint8_t)l) * 2147483648.0;
                    double e = (fabs(ep_row_share_q31((uint16_t)v, (uint16_t)hs[k], (uint8_t)l) - t) - 1) / t;
                    if (e > worst) { worst = e; worst_v = v; }
                }
            }
        printf("  worst relative row-share error beyond 1 LSB %.2e (row %u; bound 1e-5)\n", worst, worst_v);
        CHECK(worst < 1e-5);
    }
    TEST("twin: numbers format exactly as printf %.6g") {
        int i, bad = 0;
        for (i = 0; i < 200000; i++) {
            int64_t q = (int64_t)(rng() >> (rng() % 32));
            int e = (int)(rng() % 120) - 60;
            char a[EP_NUM_CHARS + 1], b[64];
            size_t n;
            if (i & 1) q = -q;
            if (i % 5 == 0) q = (int64_t)((uint64_t)rng() << 31 | rng()); /* large mantissas */
            n = ep_format_num(a, q, e);
            a[n] = 0;
            snprintf(b, sizeof b, "%.6g", ldexp((double)q, e));
            if (strcmp(a, b) != 0 && bad++ < 5) printf("  %lld*2^%d: '%s' vs '%s'\n", (long long)q, e, a, b);
        }
        CHECK_EQ(bad, 0);
    }
#endif
}

static void test_healpix(void)
{
    TEST("HEALPix: nested index and face coordinates round-trip at every order") {
        unsigned order, face, f;
        uint32_t x, y, xx, yy;
        for (order = 0; order <= EP_HPX_MAX_ORDER; order++)
            for (face = 0; face < 12; face++) {
                x = rng() & ((1u << order) - 1); y = rng() & ((1u << order) - 1);
                ep_hpx_nest2xyf(order, ep_hpx_xyf2nest(order, face, x, y), &f, &xx, &yy);
                CHECK(f == face && xx == x && yy == y);
            }
        CHECK_EQ(ep_hpx_xyf2nest(2, 11, 3, 3), 11 * 16 + 15);
    }
    TEST("HEALPix: every centre at nside 16 is a unit vector in its own pixel") {
        uint32_t pix;
        for (pix = 0; pix < 12u * 16 * 16; pix++) {
            int32_t d[3];
            int64_t n2;
            ep_hpx_pix2vec(4, pix, d, NULL, NULL);
            n2 = ((int64_t)d[0] * d[0] + (int64_t)d[1] * d[1] + (int64_t)d[2] * d[2]) >> 30;
            CHECK_LE(n2 > (1 << 30) ? n2 - (1 << 30) : (1 << 30) - n2, 8);
            CHECK_EQ(ep_hpx_vec2pix(4, d), pix);
        }
    }
}

/* ---- Radiance files */

/* Builds a w x h file whose rows are flat or RLE by the pattern bits (bit v%8). */
static size_t make_file(uint8_t *out, size_t cap, const uint8_t *rgbe, unsigned w, unsigned h, unsigned rle_bits, const char *extra)
{
    tbuf b;
    unsigned v;
    b.p = out; b.n = 0; b.cap = cap;
    tb_header(&b, extra, w, h);
    for (v = 0; v < h; v++) {
        if (rle_bits >> (v % 8) & 1) tb_rle_row(&b, rgbe + v * w * 4, w);
        else tb_put(&b, rgbe + v * w * 4, w * 4);
    }
    return b.n;
}

static ep_err read_into(const uint8_t *buf, size_t len, ep_image *im, uint32_t *px, ep_hdr_info *info)
{
    im->px = px;
    im->cap_px = MAXW * MAXH;
    return ep_hdr_read(buf, len, im, info);
}

/* Checks that pixel values equal mantissa · 2^(E−136) exactly. */
static int pixels_match_rgbe(const ep_image *im, const uint8_t *rgbe)
{
    unsigned i, c, bad = 0;
    for (i = 0; i < (unsigned)im->w * im->h; i++)
        for (c = 0; c < 3; c++) {
            const uint8_t *p = rgbe + i * 4;
            /* value = q·2^s must equal m·2^(E−136): compare q·2^(s−E+136) with m */
            int sh = im->scale_log2 - p[3] + 136;
            uint64_t q = im->px[i * 3 + c], m = p[3] ? p[c] : 0;
            if (m == 0) { bad += q != 0; continue; }
            if (sh >= 0) bad += (q << sh) != m;
            else bad += (m << -sh) != q;
        }
    return bad == 0;
}

/* q · 2^sh as an integer (sh may be negative; the low bits must be zero). */
static long long ldexp_check(uint32_t q, int sh)
{
    if (sh >= 0) return (long long)q << sh;
    return (q & ((1u << -sh) - 1)) ? -1 : (long long)(q >> -sh);
}

static void test_hdr(void)
{
    ep_image im, im2;
    ep_hdr_info info;
    size_t n, n2;
    ep_buf sink;

    TEST("flat, RLE and mixed rows decode to the exact RGBE values (a flat row after RLE rows included)") {
        unsigned pattern;
        random_rgbe(rgbe_a, 40 * 12, 200);
        for (pattern = 0; pattern < 4; pattern++) {
            unsigned bits = pattern == 0 ? 0u : pattern == 1 ? 0xFFu : pattern == 2 ? 0x55u : 0x0Fu;
            n = make_file(file_a, sizeof file_a, rgbe_a, 40, 12, bits, NULL);
            CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
            CHECK_EQ(im.w, 40);
            CHECK_EQ(im.h, 12);
            CHECK_EQ(info.rle_rows, bits != 0);
            CHECK(pixels_match_rgbe(&im, rgbe_a));
        }
    }
    TEST("#?RGBE is accepted like #?RADIANCE") {
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 12, 0x55, NULL);
        memcpy(file_a, "#?RGBE\n", 7); /* same length as "#?RADIANCE\n" minus 4: rebuild below */
        {
            tbuf b; unsigned v;
            b.p = file_a; b.n = 0; b.cap = sizeof file_a;
            tb_str(&b, "#?RGBE\nFORMAT=32-bit_rle_rgbe\n\n-Y 12 +X 40\n");
            for (v = 0; v < 12; v++) tb_put(&b, rgbe_a + v * 160, 160);
            n = b.n;
        }
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK(pixels_match_rgbe(&im, rgbe_a));
    }
    TEST("a frame holds 2^24:1 exactly: the brightest and a pixel 2^24 dimmer keep their mantissas") {
        uint8_t p[8 * 4];
        unsigned i;
        for (i = 0; i < 8; i++) { p[i * 4] = 255; p[i * 4 + 1] = 129; p[i * 4 + 2] = 128; p[i * 4 + 3] = (uint8_t)(230 - (i ? 24 : 0)); }
        n = make_file(file_a, sizeof file_a, p, 8, 1, 1, NULL);
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK(pixels_match_rgbe(&im, p));
        CHECK_EQ(px_a[0], 255u << 24);  /* the brightest channel lands in the top byte */
        CHECK_EQ(px_a[3 * 7], 255u);    /* 2^24 dimmer: still all eight bits */
    }
    TEST("EXPOSURE= is divided out, and several lines multiply") {
        uint32_t ref[40 * 12 * 3];
        ep_image r;
        unsigned i;
        int sh;
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 12, 0x55, NULL);
        CHECK_EQ(read_into(file_a, n, &r, px_b, &info), EP_OK);
        memcpy(ref, px_b, sizeof ref);
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 12, 0x55, "EXPOSURE=2\nEXPOSURE= 2.0e0\n");
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK_EQ(info.exposure_q16, 4u << 16);
        /* the same values, four times smaller: compare at a common scale */
        sh = (r.scale_log2) - (im.scale_log2) - 2;
        CHECK(sh >= 0);
        for (i = 0; i < 40 * 12 * 3; i++) CHECK_EQ((uint64_t)ref[i] << sh, px_a[i]);
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 12, 0, "EXPOSURE=.25\n");
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK_EQ(info.exposure_q16, 1u << 14);
        sh = (im.scale_log2) - (r.scale_log2) - 2 + 0; /* four times larger */
        for (i = 0; i < 40 * 12 * 3; i++)
            CHECK_EQ(sh >= 0 ? (uint64_t)px_a[i] << sh : (uint64_t)px_a[i] >> -sh, ref[i]);
    }
    TEST("write then read gives the same values, and writing again the same bytes") {
        unsigned w;
        for (w = 1; w <= 64; w += 9) {
            random_rgbe(rgbe_a, w * 5, 150);
            n = make_file(file_a, sizeof file_a, rgbe_a, w, 5, w >= 8 ? 0xAA : 0, "ENVPROBE=hemisphere\n");
            CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
            CHECK_EQ(im.layout, EP_HEMISPHERE);
            sink.buf = file_b; sink.cap = sizeof file_b; sink.len = 0;
            CHECK_EQ(ep_hdr_write(&im, ep_buf_write, &sink), EP_OK);
            CHECK_EQ(read_into(file_b, sink.len, &im2, px_b, &info), EP_OK);
            CHECK_EQ(im2.w, w);
            CHECK_EQ(im2.layout, EP_HEMISPHERE);
            CHECK(pixels_match_rgbe(&im2, rgbe_a));
            n2 = sink.len;
            sink.buf = file_a; sink.len = 0; sink.cap = sizeof file_a;
            CHECK_EQ(ep_hdr_write(&im2, ep_buf_write, &sink), EP_OK);
            CHECK_EQ(sink.len, n2);
            CHECK(memcmp(file_a, file_b, n2) == 0);
        }
    }
    TEST("the layout: ENVPROBE= says it; without it a 4:1 image is a polar probe, any other the sphere") {
        random_rgbe(rgbe_a, 40 * 10, 150);
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 10, 0, NULL); /* 4:1, as another tool writes a probe */
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK_EQ(im.layout, EP_HEMISPHERE);
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 10, 0, "ENVPROBE=sphere\n"); /* told otherwise */
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK_EQ(im.layout, EP_SPHERE);
        sink.buf = file_b; sink.cap = sizeof file_b; sink.len = 0; /* and written so, it reads back so */
        CHECK_EQ(ep_hdr_write(&im, ep_buf_write, &sink), EP_OK);
        CHECK_EQ(read_into(file_b, sink.len, &im2, px_b, &info), EP_OK);
        CHECK_EQ(im2.layout, EP_SPHERE);
        n = make_file(file_a, sizeof file_a, rgbe_a, 20, 10, 0, NULL); /* 2:1 */
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK_EQ(im.layout, EP_SPHERE);
        n = make_file(file_a, sizeof file_a, rgbe_a, 20, 10, 0, "ENVPROBE=hemisphere\n");
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        CHECK_EQ(im.layout, EP_HEMISPHERE);
        n = make_file(file_a, sizeof file_a, rgbe_a, 40, 10, 0, "ENVPROBE=cube\n");
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_E_UNSUPPORTED);
        CHECK(info.why != NULL && strstr(info.why, "ENVPROBE=") != NULL);
    }
    TEST("a flat row never writes a pixel that reads as an old-style run (found by the fuzzer)") {
        /* at scale 2^-150, 2^15 is 2^-135: the smallest RGBE value, whose encoding is 1,1,1,1 */
        uint32_t p[4 * 3] = {1u << 15, 1u << 15, 1u << 15, 3u << 30, 1u << 30, 1u << 29, 0, 0, 0, 1u << 15, 1u << 15, 1u << 15};
        ep_image t;
        t.px = p; t.cap_px = 4; t.w = 4; t.h = 1; t.scale_log2 = -150; t.layout = EP_SPHERE;
        sink.buf = file_b; sink.cap = sizeof file_b; sink.len = 0;
        CHECK_EQ(ep_hdr_write(&t, ep_buf_write, &sink), EP_OK);
        CHECK_EQ(read_into(file_b, sink.len, &im2, px_b, &info), EP_OK);
        CHECK_EQ(px_b[0], 0);
        CHECK_EQ(px_b[9], 0);
        CHECK_EQ(ldexp_check(px_b[3], im2.scale_log2 + 150), 3ll << 30);
    }
    TEST("RLE output is compact on smooth rows and the writer reports a full buffer") {
        unsigned i;
        for (i = 0; i < 64 * 4; i++) rgbe_a[i] = (uint8_t)(i % 4 == 3 ? 140 : 100);
        n = make_file(file_a, sizeof file_a, rgbe_a, 64, 1, 0, NULL);
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
        sink.buf = file_b; sink.cap = sizeof file_b; sink.len = 0;
        CHECK_EQ(ep_hdr_write(&im, ep_buf_write, &sink), EP_OK);
        CHECK_LE(sink.len, 80 + 4 + 8); /* header, row marker, one run a channel */
        for (i = 0; i < sink.len; i++) {
            ep_buf small;
            small.buf = file_b; small.cap = i; small.len = 0;
            CHECK_EQ(ep_hdr_write(&im, ep_buf_write, &small), EP_E_SPACE);
        }
    }
    TEST("old-style RLE (1,1,1,n) repeats the previous pixel, counts shifting by 8") {
        tbuf b;
        uint8_t px[4] = {10, 20, 30, 130}, run[4] = {1, 1, 1, 2}, run2[4] = {1, 1, 1, 1};
        unsigned u;
        b.p = file_a; b.n = 0; b.cap = sizeof file_a;
        tb_header(&b, NULL, 300, 1);
        tb_put(&b, px, 4); tb_put(&b, run, 4);  /* 1 + 2 */
        tb_put(&b, run2, 4);                     /* then 1 << 8 = 256 more: 259 */
        for (u = 259; u < 300; u++) tb_put(&b, px, 4);
        CHECK_EQ(read_into(file_a, b.n, &im, px_a, &info), EP_OK);
        for (u = 0; u < 300; u++) CHECK_EQ(px_a[u * 3 + 2], px_a[2]);
        CHECK_EQ(px_a[0] * 3, px_a[2]);
    }
}

/* The malformed inputs the issue names, each with its own code. */
static void test_hdr_errors(void)
{
    ep_image im;
    ep_hdr_info info;
    size_t n;
    tbuf b;
    static char longline[EP_MAX_HDR_LINE + 40];
#define FILE_ERR(text, want) do { const char *t_ = (text); \
        CHECK_EQ(read_into((const uint8_t *)t_, strlen(t_), &im, px_a, &info), want); CHECK(info.why != NULL); } while (0)
    TEST("a bad signature is EP_E_SIGNATURE") {
        FILE_ERR("", EP_E_SIGNATURE);
        FILE_ERR("P6\n", EP_E_SIGNATURE);
        FILE_ERR("#?RADIANCEX\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_SIGNATURE);
        FILE_ERR("#!RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_SIGNATURE);
    }
    TEST("a missing FORMAT is EP_E_FORMAT, XYZE and unknown ones EP_E_UNSUPPORTED") {
        FILE_ERR("#?RADIANCE\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_FORMAT);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_UNSUPPORTED);
        CHECK(strstr(info.why, "XYZ") != NULL);
        FILE_ERR("#?RADIANCE\nFORMAT=16-bit\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_UNSUPPORTED);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=-1\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_FORMAT);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=abc\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_FORMAT);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=0\n\n-Y 1 +X 1\n\1\1\1\1", EP_E_FORMAT);
    }
    TEST("a header line longer than EP_MAX_HDR_LINE is EP_E_LINE") {
        memset(longline, 'a', sizeof longline - 1);
        memcpy(longline, "#?RADIANCE\n#", 12);
        CHECK_EQ(read_into((const uint8_t *)longline, strlen(longline), &im, px_a, &info), EP_E_LINE);
        longline[11 + EP_MAX_HDR_LINE] = '\n'; /* exactly EP_MAX_HDR_LINE: accepted, then truncated */
        CHECK_EQ(read_into((const uint8_t *)longline, 12 + EP_MAX_HDR_LINE, &im, px_a, &info), EP_E_TRUNCATED);
    }
    TEST("zero, negative, oversized and malformed sizes") {
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 0 +X 1\n", EP_E_SIZE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 0\n", EP_E_SIZE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y -4 +X 1\n", EP_E_SIZE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X\n", EP_E_SIZE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X 4 x\n", EP_E_SIZE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X 99999999999\n", EP_E_RANGE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 5000 +X 4\n", EP_E_RANGE);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n+Y 4 +X 4\n", EP_E_UNSUPPORTED);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n+X 4 -Y 4\n", EP_E_UNSUPPORTED);
        FILE_ERR("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 100 +X 100\n", EP_E_SPACE); /* beyond the caller's buffer */
    }
    TEST("RLE runs of length 0 or past the row end are EP_E_RUN") {
        static const uint8_t zero_lit[] = {2, 2, 0, 8, 0};
        static const uint8_t long_run[] = {2, 2, 0, 8, 128 + 9, 5};
        static const uint8_t long_lit[] = {2, 2, 0, 8, 9, 1, 2, 3, 4, 5, 6, 7, 8, 9};
        static const uint8_t run_zero[] = {2, 2, 0, 8, 128, 5};
        static const uint8_t wrong_w[] = {2, 2, 0, 9, 128 + 8, 5};
        static const uint8_t old_first[] = {1, 1, 1, 5};
        const uint8_t *rows[] = {zero_lit, long_run, long_lit, run_zero, wrong_w, old_first};
        size_t lens[] = {sizeof zero_lit, sizeof long_run, sizeof long_lit, sizeof run_zero, sizeof wrong_w, sizeof old_first};
        ep_err want[] = {EP_E_RUN, EP_E_RUN, EP_E_RUN, EP_E_RUN, EP_E_FORMAT, EP_E_RUN};
        unsigned k;
        for (k = 0; k < 6; k++) {
            b.p = file_a; b.n = 0; b.cap = sizeof file_a;
            tb_header(&b, NULL, 8, 1);
            tb_put(&b, rows[k], lens[k]);
            CHECK_EQ(read_into(file_a, b.n, &im, px_a, &info), want[k]);
        }
        /* an old-style run that passes the end of the row */
        b.p = file_a; b.n = 0; b.cap = sizeof file_a;
        tb_header(&b, NULL, 4, 1);
        tb_put(&b, "\x10\x10\x10\x80\1\1\1\5", 8);
        CHECK_EQ(read_into(file_a, b.n, &im, px_a, &info), EP_E_RUN);
    }
    TEST("every truncated prefix fails cleanly and leaves the image untouched") {
        size_t k;
        int ok = 1;
        random_rgbe(rgbe_a, 16 * 6, 180);
        n = make_file(file_a, sizeof file_a, rgbe_a, 16, 6, 0x35, "EXPOSURE=1.5\n");
        for (k = 0; k < n; k++) {
            ep_err e;
            uint8_t *exact = malloc(k ? k : 1); /* exactly k bytes, so ASan sees any read past len */
            memcpy(exact, file_a, k);
            memset(px_a, 0xA5, sizeof px_a);
            im.w = 3; im.h = 3;
            e = read_into(exact, k, &im, px_a, &info);
            free(exact);
            if (k < 11) ok &= e == EP_E_SIGNATURE || e == EP_E_TRUNCATED;
            else ok &= e == EP_E_TRUNCATED;
            ok &= px_a[0] == 0xA5A5A5A5u && im.w == 3 && info.error_offset <= k;
        }
        CHECK(ok);
        CHECK_EQ(read_into(file_a, n, &im, px_a, &info), EP_OK);
    }
#undef FILE_ERR
}

static void test_resample(void)
{
    ep_image src, dst;
    unsigned i;
    TEST("resampling conserves Σ L dω, sphere to hemisphere and back, within 1e-5") {
        unsigned sizes[][4] = {{64, 32, 36, 9}, {40, 20, 64, 13}, {17, 9, 5, 3}, {64, 32, 64, 16}};
        unsigned k;
        for (k = 0; k < 4; k++) {
            uint64_t ps = 0, pd = 0;
            unsigned v, u;
            ep_image_init(&src, px_a, MAXW * MAXH, (uint16_t)sizes[k][0], (uint16_t)sizes[k][1], EP_SPHERE);
            for (i = 0; i < sizes[k][0] * sizes[k][1] * 3u; i++) px_a[i] = rng() >> (rng() % 24);
            ep_image_init(&dst, px_b, MAXW * MAXH, (uint16_t)sizes[k][2], (uint16_t)sizes[k][3], EP_HEMISPHERE);
            CHECK_EQ(ep_resample(&src, &dst), EP_OK);
            /* power ∝ Σ_v share_v · Σ_u L / w, over the upper half of the source */
            for (v = 0; v < src.h; v++) {
                uint64_t row = 0;
                if (2 * v + 1 > src.h) break;
                for (u = 0; u < src.w; u++) row += px_a[(v * src.w + u) * 3 + 1];
                /* a row that straddles the horizon (odd h) counts by the half of it above */
                if (2 * v + 1 == src.h) ps += row / src.w * (ep_row_share_q31((uint16_t)v, src.h, EP_SPHERE) / 2) >> 16;
                else ps += row / src.w * ep_row_share_q31((uint16_t)v, src.h, EP_SPHERE) >> 16;
            }
            for (v = 0; v < dst.h; v++) {
                uint64_t row = 0;
                for (u = 0; u < dst.w; u++) row += px_b[(v * dst.w + u) * 3 + 1];
                pd += row / dst.w * ep_row_share_q31((uint16_t)v, dst.h, EP_HEMISPHERE) >> 16;
            }
            CHECK_LE((ps > pd ? ps - pd : pd - ps) * 100000, ps);
        }
    }
    TEST("a constant map resamples to the same constant, to 1 LSB") {
        ep_image_init(&src, px_a, MAXW * MAXH, 50, 25, EP_SPHERE);
        for (i = 0; i < 50 * 25 * 3; i++) px_a[i] = 0xFFFFFFF0u;
        ep_image_init(&dst, px_b, MAXW * MAXH, 36, 9, EP_HEMISPHERE);
        CHECK_EQ(ep_resample(&src, &dst), EP_OK);
        for (i = 0; i < 36 * 9 * 3; i++) CHECK_LE(px_b[i] > 0xFFFFFFF0u ? px_b[i] - 0xFFFFFFF0u : 0xFFFFFFF0u - px_b[i], 1);
    }
    TEST("resampling rejects bad arguments") {
        CHECK_EQ(ep_resample(&src, &src), EP_E_ARG);
        CHECK_EQ(ep_resample(NULL, &dst), EP_E_ARG);
        dst.cap_px = 3;
        CHECK_EQ(ep_resample(&src, &dst), EP_E_SPACE);
    }
#ifdef EP_TEST_FLOAT
    TEST("twin: resampled pixels within 1e-6 of the max of exact-overlap means in double") {
        double *ref = malloc(sizeof(double) * 36 * 9 * 3), worst = 0, peak = 0;
        ep_image_init(&src, px_a, MAXW * MAXH, 64, 32, EP_SPHERE);
        for (i = 0; i < 64 * 32 * 3; i++) px_a[i] = rng() >> (rng() % 24);
        src.scale_log2 = -20;
        ep_image_init(&dst, px_b, MAXW * MAXH, 36, 9, EP_HEMISPHERE);
        CHECK_EQ(ep_resample(&src, &dst), EP_OK);
        twin_resample(&src, 36, 9, EP_HEMISPHERE, ref);
        for (i = 0; i < 36 * 9 * 3; i++) {
            double e = fabs(ldexp(px_b[i], dst.scale_log2) - ref[i]);
            if (e > worst) worst = e;
            if (ref[i] > peak) peak = ref[i];
        }
        printf("  worst error %.2e of the peak (bound 1e-6)\n", worst / peak);
        CHECK(worst / peak < 1e-6);
        free(ref);
    }
#endif
}

static ep_light lights[512], lights2[512];
static uint64_t hpx_work[7 * (12 * 16 + 1) + MAXW * 12]; /* ep_hpx_map_words(2, MAXW) */
static ep_q2node q2nodes[256];
static uint32_t work[MAXW * MAXH + 2 * MAXH];

/* A small procedural sky: a sun, a window-like patch and a blue gradient. Integer only. */
static void small_scene(ep_image *im, uint16_t w, uint16_t h)
{
    unsigned u, v;
    ep_image_init(im, px_a, MAXW * MAXH, w, h, EP_SPHERE);
    for (v = 0; v < h; v++)
        for (u = 0; u < w; u++) {
            uint32_t *p = px_a + (v * w + u) * 3;
            uint32_t sky = v < h / 2 ? 4000u + 300u * v : 500u;
            p[0] = sky / 2; p[1] = sky * 3 / 4; p[2] = sky;
            if (v == h / 5 && u == w / 3) { p[0] = 5000000u; p[1] = 4800000u; p[2] = 4000000u; }
            if (v > h / 3 && v < h / 2 && u > w / 2 && u < w / 2 + w / 8) { p[0] += 60000u; p[1] += 60000u; p[2] += 70000u; }
        }
    im->scale_log2 = -12;
}

static uint32_t hashes[5]; /* decoded scene pixels, Pharr lights, embedded probe lights, Q2 lights, captured probe */

/* floor(a · b / 2^s) for a < 2^64, b < 2^32, without 128-bit types. */
static uint64_t mulshr_test(uint64_t a, uint32_t b, unsigned s)
{
    uint64_t lo = (a & 0xFFFFFFFFu) * b, hi = (a >> 32) * b; /* a·b = hi·2^32 + lo */
    uint64_t mid = (hi & 0xFFFFFFFFu) + (lo >> 32);           /* bits 32..64+ */
    uint64_t top = (hi >> 32) + (mid >> 32);                  /* bits 64.. */
    uint64_t low = (mid & 0xFFFFFFFFu) << 32 | (lo & 0xFFFFFFFFu);
    if (s >= 64) return top >> (s - 64);
    return s ? (top << (64 - s)) | (low >> s) : low;
}

static void test_q2tree(void)
{
    ep_image im;
    ep_hpx_map m;
    ep_q2tree t;
    ep_lightset ls;
    uint32_t i;
    ls.light = lights; ls.cap = 512;
    small_scene(&im, 64, 32);
    TEST("HEALPix map: the grid's integer power equals the source's, exactly") {
        unsigned c;
        CHECK_EQ(ep_hpx_map_words(2, 64), sizeof hpx_work / sizeof hpx_work[0]);
        CHECK_EQ(ep_hpx_map_build(&m, &im, 2, hpx_work, 100), EP_E_SPACE);
        CHECK_EQ(ep_hpx_map_build(&m, &im, EP_HPX_MAX_ORDER + 1, hpx_work, 1u << 30), EP_E_RANGE);
        CHECK_EQ(ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]), EP_OK);
        for (c = 0; c < 4; c++) { CHECK(m.sum[c][m.npix] == m.source_sum[c]); CHECK(m.source_sum[c] > 0); }
        CHECK_EQ(m.npix, 192);
    }
    TEST("Q2-Tree: counts go 12 + 3k, leaves tile the sphere in nested order, power is kept") {
        static const uint32_t asks[] = {1, 12, 13, 14, 15, 63, 64, 100};
        unsigned k;
        for (k = 0; k < sizeof asks / sizeof asks[0]; k++) {
            uint64_t cover = 0;
            t.a_q16 = t.b_q16 = 0;
            CHECK_EQ(ep_q2_build(&t, &m, asks[k], q2nodes, 256), EP_OK);
            CHECK_EQ(t.count, ep_q2_count(asks[k]));
            CHECK_EQ(t.count % 3, 0);
            for (i = 0; i < t.count; i++) {
                uint32_t lo = t.node[i].idx << 2 * (2 - t.node[i].level);
                CHECK_EQ(lo, cover); /* sorted, disjoint and without gaps */
                cover = lo + (1u << 2 * (2 - t.node[i].level));
            }
            CHECK_EQ(cover, 192);
        }
        CHECK_EQ(ep_q2_count(64), 63);
        CHECK_EQ(ep_q2_count(256), 255);
        CHECK_EQ(ep_q2_count(5), 12);
    }
    TEST("Q2-Tree: a leaf at full depth is never split; a request beyond the grid stops at it") {
        t.a_q16 = t.b_q16 = 0;
        CHECK_EQ(ep_q2_build(&t, &m, 255, q2nodes, 256), EP_OK);
        CHECK_EQ(t.count, 192);
        for (i = 0; i < t.count; i++) CHECK_EQ(t.node[i].level, 2);
        CHECK_EQ(ep_q2_build(&t, &m, 63, q2nodes, 62), EP_E_SPACE);
    }
    TEST("Q2-Tree: lights carry the quads' power; centroids and centres are unit vectors") {
        unsigned p, c;
        t.a_q16 = t.b_q16 = 0;
        CHECK_EQ(ep_q2_build(&t, &m, 63, q2nodes, 256), EP_OK);
        for (p = 0; p < 2; p++) {
            uint64_t tot[3] = {0, 0, 0};
            CHECK_EQ(ep_q2_lights(&t, (uint8_t)p, &ls), EP_OK);
            CHECK_EQ(ls.method, EP_METHOD_Q2TREE);
            for (i = 0; i < ls.count; i++) {
                const int32_t *d = ls.light[i].dir_q30;
                int64_t n2 = ((int64_t)d[0] * d[0] + (int64_t)d[1] * d[1] + (int64_t)d[2] * d[2]) >> 30;
                CHECK_LE(n2 > (1 << 30) ? n2 - (1 << 30) : (1 << 30) - n2, 64);
                for (c = 0; c < 3; c++) tot[c] += ls.light[i].rgb[c];
            }
            /* Σ rgb against the map's total at the set's scale, floor(S · unit_mant / 2^sh): each
               light rounds down by less than one of its units */
            for (c = 0; c < 3; c++) {
                int sh = ls.rgb_log2 - m.unit_log2;
                uint64_t want = mulshr_test(m.sum[c][m.npix], m.unit_mant, (unsigned)sh);
                CHECK(sh >= 0 && sh < 96);
                CHECK(tot[c] <= want && tot[c] + ls.count >= want);
            }
        }
    }
    TEST("Q2-Tree: a hemisphere probe's dark quads give no light and cost none") {
        ep_image hemi;
        uint32_t j;
        ep_image_init(&hemi, px_b, MAXW * MAXH, 36, 9, EP_HEMISPHERE);
        ep_resample(&im, &hemi);
        CHECK_EQ(ep_hpx_map_build(&m, &hemi, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]), EP_OK);
        t.a_q16 = t.b_q16 = 0;
        CHECK_EQ(ep_q2_build(&t, &m, 63, q2nodes, 256), EP_OK);
        CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
        CHECK(ls.count < t.count);                   /* dark leaves stay in the tree */
        CHECK(ls.count >= 63 && ls.count <= 65);     /* but the light budget goes to the lit half */
        CHECK_EQ(ls.count, t.lit);
        for (j = 0; j < ls.count; j++) CHECK(ls.light[j].rgb[0] | ls.light[j].rgb[1] | ls.light[j].rgb[2]);
        for (j = 0; j < ls.count; j++) CHECK(ls.light[j].dir_q30[2] > -(1 << 20)); /* none below the horizon */
        ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
    }
    TEST("Q2-Tree: bit-exact across platforms, and the same on a rebuild") {
        uint32_t h1;
        t.a_q16 = t.b_q16 = 0;
        CHECK_EQ(ep_q2_build(&t, &m, 63, q2nodes, 256), EP_OK);
        CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
        h1 = hash32(hash32(2166136261u, lights, 63 * sizeof lights[0]), &ls.rgb_log2, sizeof ls.rgb_log2);
        CHECK_EQ(ep_q2_build(&t, &m, 63, q2nodes, 256), EP_OK);
        CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
        hashes[3] = hash32(hash32(2166136261u, lights, 63 * sizeof lights[0]), &ls.rgb_log2, sizeof ls.rgb_log2);
        CHECK_EQ(h1, hashes[3]);
        if (EP_GOLDEN_Q2) CHECK_EQ(hashes[3], EP_GOLDEN_Q2);
    }
}

#define q2leaves scratch.q2 /* the compact-tree test needs neither px_b nor file_b */
#define q2bytes file_b

static void test_q2compact(void)
{
    ep_image im;
    ep_hpx_map m;
    ep_q2tree t;
    ep_q2compact c;
    ep_lightset a, b;
    ep_buf sink;
    uint32_t i, k;
    a.light = lights; a.cap = 512; b.light = lights2; b.cap = 512;
    small_scene(&im, 64, 32);
    ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
    TEST("compact tree version 2: the frame id and capture time, then the same leaves as version 1; every prefix refused") {
        static uint8_t v1[4096];
        size_t n1, j;
        t.a_q16 = t.b_q16 = 0;
        CHECK_EQ(ep_q2_build(&t, &m, 63, q2nodes, 256), EP_OK);
        sink.buf = v1; sink.cap = sizeof v1; sink.len = 0;
        CHECK_EQ(ep_q2_write(&t, ep_buf_write, &sink), EP_OK);
        n1 = sink.len;
        sink.buf = q2bytes; sink.cap = sizeof q2bytes; sink.len = 0;
        CHECK_EQ(ep_q2_write_frame(&t, 77, 0x123456789ull, ep_buf_write, &sink), EP_OK);
        CHECK_EQ(sink.len, n1 + 12);
        CHECK_EQ(q2bytes[4], 2);
        CHECK(memcmp(q2bytes + 36, v1 + 24, n1 - 24) == 0);
        c.leaf = q2leaves; c.cap = 200;
        CHECK_EQ(ep_q2_parse(q2bytes, sink.len, &c), EP_OK);
        CHECK(c.frame == 77 && c.time_us == 0x123456789ull && c.count == t.count);
        for (j = 0; j < sink.len; j++) CHECK(ep_q2_parse(q2bytes, j, &c) != EP_OK);
        CHECK_EQ(ep_q2_parse(v1, n1, &c), EP_OK);
        CHECK(c.frame == 0 && c.time_us == 0);
    }
    TEST("compact tree: write, parse, and the same leaves and lights") {
        static const uint32_t asks[] = {12, 63, 120, 192};
        for (k = 0; k < 4; k++) {
            t.a_q16 = t.b_q16 = 0;
            CHECK_EQ(ep_q2_build(&t, &m, asks[k], q2nodes, 256), EP_OK);
            sink.buf = q2bytes; sink.cap = sizeof q2bytes; sink.len = 0;
            CHECK_EQ(ep_q2_write(&t, ep_buf_write, &sink), EP_OK);
            c.leaf = q2leaves; c.cap = 200;
            CHECK_EQ(ep_q2_parse(q2bytes, sink.len, &c), EP_OK);
            CHECK_EQ(c.count, t.count);
            CHECK_EQ(c.order, 2);
            for (i = 0; i < c.count; i++) CHECK(c.leaf[i].idx == t.node[i].idx && c.leaf[i].level == t.node[i].level);
            CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &a), EP_OK);
            CHECK_EQ(ep_q2c_lights(&c, EP_PLACE_CENTROID, &b), EP_OK);
            CHECK_EQ(a.count, b.count);
            for (i = 0; i < a.count && i < b.count; i++) {
                unsigned ch;
                CHECK(memcmp(a.light[i].dir_q30, b.light[i].dir_q30, sizeof a.light[i].dir_q30) == 0);
                for (ch = 0; ch < 3; ch++) { /* the same power, to 2^-20 of the brightest light */
                    int64_t x = ldexp_check(a.light[i].rgb[ch], a.rgb_log2 - b.rgb_log2 + 8), y = (int64_t)b.light[i].rgb[ch] << 8;
                    if (a.rgb_log2 < b.rgb_log2) { x = (int64_t)a.light[i].rgb[ch] << 8; y = ldexp_check(b.light[i].rgb[ch], b.rgb_log2 - a.rgb_log2 + 8); }
                    CHECK_LE(x > y ? x - y : y - x, (1 << 8) * 4 + ((int64_t)1 << 19));
                }
            }
            printf("  %u leaves: %u bytes\n", (unsigned)c.count, (unsigned)sink.len);
        }
    }
    TEST("compact tree: every truncation and every malformed header is refused") {
        size_t n = sink.len, j;
        int ok = 1;
        uint8_t save;
        for (j = 0; j < n; j++) {
            uint8_t *exact = malloc(j ? j : 1);
            ep_err e;
            memcpy(exact, q2bytes, j);
            e = ep_q2_parse(exact, j, &c);
            ok &= e == EP_E_TRUNCATED || e == EP_E_FORMAT || e == EP_E_SIGNATURE;
            free(exact);
        }
        CHECK(ok);
        save = q2bytes[0]; q2bytes[0] = 'X'; CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_E_SIGNATURE); q2bytes[0] = save;
        q2bytes[4] = 3; CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_E_UNSUPPORTED); q2bytes[4] = 1;
        q2bytes[5] = 9; CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_E_RANGE); q2bytes[5] = 1; /* order 1: a split too deep */
        CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_E_FORMAT); q2bytes[5] = 2;
        q2bytes[16]++; CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_E_FORMAT); q2bytes[16]--;
        c.cap = 100; CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_E_SPACE); c.cap = 200;
        q2bytes[n] = 0; CHECK_EQ(ep_q2_parse(q2bytes, n + 1, &c), EP_E_FORMAT); /* trailing bytes */
        q2bytes[24] ^= 1; CHECK(ep_q2_parse(q2bytes, n, &c) != EP_OK); q2bytes[24] ^= 1;
        CHECK_EQ(ep_q2_parse(q2bytes, n, &c), EP_OK);
    }
}

/* The merge in integers, on every platform: a map's trees of 63 and 30 lights merged to 30 give
 * the 30-light tree back (the deeper tree holds the shallower, so the condition holds), with the
 * same lights; the merged tree writes and parses again. */
static void test_q2merge(void)
{
    ep_image im;
    ep_hpx_map m;
    ep_q2tree t;
    ep_q2compact c[2], out;
    const ep_q2compact *in[2] = {&c[0], &c[1]};
    ep_q2merge_info info;
    ep_lightset a, b;
    ep_buf sink;
    uint32_t w[2] = {1, 3}, i, k;
    static const uint32_t asks[2] = {63, 30};
    small_scene(&im, 64, 32);
    ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
    TEST("q2 merge (Algorithm 2): trees of 63 and 30 lights of one map merged to 30 are its 30-light tree, exactly") {
        c[0].leaf = scratch.merge.a; c[1].leaf = scratch.merge.b;
        for (k = 0; k < 2; k++) {
            t.a_q16 = t.b_q16 = 0;
            CHECK_EQ(ep_q2_build(&t, &m, asks[k], q2nodes, 256), EP_OK);
            sink.buf = q2bytes; sink.cap = sizeof q2bytes; sink.len = 0;
            CHECK_EQ(ep_q2_write(&t, ep_buf_write, &sink), EP_OK);
            c[k].cap = 64;
            CHECK_EQ(ep_q2_parse(q2bytes, sink.len, &c[k]), EP_OK);
        }
        CHECK_LE(ep_q2_merge_nodes(in, 2), EP_Q2_MERGE_NODES(2, 63));
        out.leaf = scratch.merge.out; out.cap = 64;
        CHECK_EQ(ep_q2_merge(in, w, 2, 30, scratch.merge.node, scratch.merge.heap, EP_Q2_MERGE_NODES(2, 63), &out, &info), EP_OK);
        CHECK_EQ(info.exact, 1);
        CHECK_EQ(info.partial, 0);
        CHECK_EQ(out.count, c[1].count);
        for (i = 0; i < out.count && i < c[1].count; i++) CHECK(out.leaf[i].idx == c[1].leaf[i].idx && out.leaf[i].level == c[1].leaf[i].level);
        a.light = lights; a.cap = 64; b.light = lights2; b.cap = 64;
        CHECK_EQ(ep_q2c_lights(&out, EP_PLACE_CENTROID, &a), EP_OK);
        CHECK_EQ(ep_q2c_lights(&c[1], EP_PLACE_CENTROID, &b), EP_OK);
        CHECK_EQ(a.count, b.count);
        for (i = 0; i < a.count && i < b.count; i++) {
            unsigned j;
            for (j = 0; j < 3; j++) {
                int sh = a.rgb_log2 - b.rgb_log2;
                uint64_t x = a.light[i].rgb[j], y = b.light[i].rgb[j];
                if (sh > 0) y >>= sh; else x >>= -sh;
                CHECK_LE(a.light[i].dir_q30[j] - b.light[i].dir_q30[j], 64); /* 6e-8 rad */
                CHECK_LE(b.light[i].dir_q30[j] - a.light[i].dir_q30[j], 64);
                CHECK_LE((long long)(x > y ? x - y : y - x), 2 + (long long)(y >> 16)); /* a light's rgb keeps 31 bits */
            }
        }
        sink.buf = q2bytes; sink.cap = sizeof q2bytes; sink.len = 0;
        CHECK_EQ(ep_q2c_write_frame(&out, 5, 6, ep_buf_write, &sink), EP_OK);
        c[0].cap = 64;
        CHECK_EQ(ep_q2_parse(q2bytes, sink.len, &c[0]), EP_OK);
        CHECK_EQ(c[0].count, out.count);
        CHECK_EQ(c[0].frame, 5);
        /* not a tiling: a leaf moved */
        c[1].leaf[3].idx ^= 2;
        CHECK_EQ(ep_q2_merge(in, w, 2, 30, scratch.merge.node, scratch.merge.heap, EP_Q2_MERGE_NODES(2, 63), &out, &info), EP_E_FORMAT);
    }
}

#define dpool scratch.dyn.pool /* the incremental test needs neither px_b nor the compact leaves */
#define dheap_a scratch.dyn.a
#define dheap_b scratch.dyn.b

/* Frame f of a sequence: the small scene with a lamp that moves, switches and changes. */
static void sequence_frame(ep_image *im, unsigned f)
{
    uint32_t *p;
    small_scene(im, 64, 32);
    p = px_a + ((size_t)(4 + f % 20) * 64 + (f * 3) % 64) * 3;
    if (f % 7 != 3) { p[0] += 900000u + 40000u * f; p[1] += 800000u; p[2] += 500000u; }
}

static void test_q2dyn(void)
{
    ep_image im;
    ep_hpx_map m;
    ep_q2tree t, r;
    ep_q2dyn d;
    unsigned f;
    ep_q2node *a_nodes = scratch.dyn.tree;
    TEST("incremental Q2-Tree: with hysteresis 0, every frame equals a rebuild") {
        uint32_t swaps = 0, rebuild = 0, k;
        CHECK_EQ(ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 280), EP_OK);
        for (f = 0; f < 40; f++) {
            uint32_t n = f < 20 ? 63 : f < 30 ? 120 : 30; /* the light count changes too */
            sequence_frame(&im, f);
            ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
            CHECK_EQ(ep_q2dyn_update(&d, &m, n), EP_OK);
            CHECK_EQ(ep_q2dyn_tree(&d, &t, a_nodes, 200), EP_OK);
            r.a_q16 = r.b_q16 = 0;
            CHECK_EQ(ep_q2_build(&r, &m, n, q2nodes, 256), EP_OK);
            CHECK_EQ(t.count, r.count);
            for (k = 0; k < t.count && k < r.count; k++) CHECK(t.node[k].idx == r.node[k].idx && t.node[k].level == r.node[k].level);
            if (f) { swaps += d.splits + d.merges; rebuild += (r.count - 12) / 3; }
        }
        printf("  39 updates: %u splits and merges in all, where rebuilds would split %u times\n", (unsigned)swaps, (unsigned)rebuild);
        CHECK(swaps < rebuild);
    }
    TEST("incremental Q2-Tree: a hysteresis keeps the structure through a flicker that flips it without") {
        uint32_t changed[2] = {0, 0}, hy;
        for (hy = 0; hy < 2; hy++) {
            ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 280);
            d.hysteresis = hy ? 65536 / 2 : 0; /* a factor √2 in importance */
            for (f = 0; f < 10; f++) {
                small_scene(&im, 64, 32);
                px_a[(12 * 64 + 15) * 3 + 1] += 20000u * (f % 2); /* a dim lamp by a quad near the split threshold flickers */
                ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
                CHECK_EQ(ep_q2dyn_update(&d, &m, 63), EP_OK);
                if (f) changed[hy] += d.splits + d.merges;
            }
        }
        printf("  splits and merges over 9 flickering frames: %u without hysteresis, %u with\n", (unsigned)changed[0], (unsigned)changed[1]);
        CHECK(changed[0] > 0);
        CHECK_EQ(changed[1], 0);
        CHECK_EQ(ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 8), EP_E_ARG);
        ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 40);
        CHECK_EQ(ep_q2dyn_update(&d, &m, 63), EP_E_SPACE);
    }
}

static void test_q2auto(void)
{
    static ep_q2auto a;
    ep_image im;
    ep_hpx_map m;
    ep_q2tree t, r;
    TEST("auto count: the tolerance is met, the tree is Algorithm 1's at that count, looser needs no more") {
        static const uint32_t tol[] = {200000, 50000, 20000, 10000, 5000};
        uint32_t k, i, prev = 0;
        small_scene(&im, 64, 32);
        ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
        for (k = 0; k < 5; k++) {
            t.a_q16 = t.b_q16 = 0;
            CHECK_EQ(ep_q2_build_auto(&t, &m, tol[k], 256, EP_PLACE_CENTROID, q2nodes, 256, &a), EP_OK);
            printf("  tolerance %lu ppm: %u lights, estimate %lu ppm%s\n", (unsigned long)tol[k], (unsigned)t.count,
                   (unsigned long)a.error_ppm, a.met ? "" : " (not met)");
            CHECK(!a.met || a.error_ppm <= tol[k]);
            CHECK(t.count >= prev); /* a tighter tolerance never needs fewer lights */
            prev = t.count;
            r.a_q16 = r.b_q16 = 0;
            CHECK_EQ(ep_q2_build(&r, &m, t.count, q2nodes + 256 - 200, 200), EP_OK);
            CHECK_EQ(r.count, t.count);
            for (i = 0; i < t.count && i < r.count; i++) CHECK(t.node[i].idx == r.node[i].idx && t.node[i].level == r.node[i].level);
        }
        CHECK(a.met || t.count == 192);
        t.a_q16 = t.b_q16 = 0;
        CHECK_EQ(ep_q2_build_auto(&t, &m, 1, 30, EP_PLACE_CENTROID, q2nodes, 256, &a), EP_OK); /* unreachable: stops at the limit, max 30 */
        CHECK_EQ(t.count, 30);
        CHECK_EQ(a.met, 0);
    }
}

/* Random sparse maps: a dim floor, a few lamps, sometimes one bright pixel at a pole. */
static void random_map(ep_image *im)
{
    unsigned i, lamps = 1 + rng() % 6;
    ep_image_init(im, px_a, MAXW * MAXH, 64, 32, (uint8_t)(rng() % 4 == 0));
    for (i = 0; i < 64 * 32 * 3; i++) px_a[i] = rng() % 3 ? 0 : rng() >> (20 + rng() % 12);
    for (i = 0; i < lamps; i++) {
        uint32_t *p = px_a + (size_t)(rng() % (64 * 32)) * 3, v = rng() >> (rng() % 16);
        p[0] = v; p[1] = v / 2 + (rng() >> 8); p[2] = v / 3;
    }
    if (rng() % 5 == 0) { px_a[0] = px_a[1] = px_a[2] = 0xFFFFFFFFu; } /* the pole, saturated */
    im->scale_log2 = (int16_t)((int)(rng() % 40) - 30);
}

static void test_q2_random(void)
{
    ep_image im;
    ep_hpx_map m;
    ep_q2tree t, r;
    ep_q2dyn d;
    ep_lightset ls;
    unsigned k, f;
    ls.light = lights; ls.cap = 512;
    TEST("Q2-Tree on 60 random sparse maps: power kept, leaves tile the sphere, live = rebuild") {
        ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 280);
        for (f = 0; f < 60; f++) {
            uint32_t n = 12 + rng() % 150, i;
            uint64_t cover = 0, tot = 0, want;
            int sh;
            random_map(&im);
            CHECK_EQ(ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]), EP_OK);
            CHECK(m.sum[1][m.npix] == m.source_sum[1]);
            r.a_q16 = r.b_q16 = 0;
            CHECK_EQ(ep_q2_build(&r, &m, n, q2nodes, 256), EP_OK);
            for (i = 0; i < r.count; i++) {
                uint32_t lo = r.node[i].idx << 2 * (2 - r.node[i].level);
                CHECK_EQ(lo, cover);
                cover = lo + (1u << 2 * (2 - r.node[i].level));
            }
            CHECK_EQ(cover, 192);
            CHECK_EQ(ep_q2_lights(&r, EP_PLACE_CENTROID, &ls), EP_OK);
            for (i = 0; i < ls.count; i++) tot += ls.light[i].rgb[1];
            sh = ls.rgb_log2 - m.unit_log2;
            want = mulshr_test(m.sum[1][m.npix], m.unit_mant, (unsigned)sh);
            CHECK(tot <= want && tot + ls.count >= want);
            CHECK_EQ(ep_q2dyn_update(&d, &m, n), EP_OK); /* the live tree follows the random frames */
            CHECK_EQ(ep_q2dyn_tree(&d, &t, scratch.dyn.tree, 200), EP_OK);
            CHECK_EQ(t.count, r.count);
            for (k = 0; k < t.count && k < r.count; k++) CHECK(t.node[k].idx == r.node[k].idx && t.node[k].level == r.node[k].level);
        }
    }
    TEST("Q2-Tree refuses a map with no light, like Pharr") {
        ep_image_init(&im, px_a, MAXW * MAXH, 64, 32, EP_SPHERE);
        CHECK_EQ(ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]), EP_OK);
        r.a_q16 = r.b_q16 = 0;
        CHECK_EQ(ep_q2_build(&r, &m, 63, q2nodes, 256), EP_E_EMPTY);
        ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 280);
        CHECK_EQ(ep_q2dyn_update(&d, &m, 63), EP_E_EMPTY);
    }
    TEST("Q2-Tree: importance exponents outside 0..16 are refused (an uninitialised struct is not taken)") {
        static const int32_t bad[][2] = {{-65536, 0}, {0, -1}, {0x7fffffff, 16384}, {65536, (16 << 16) + 1}};
        static ep_q2auto au;
        unsigned i;
        random_map(&im);
        CHECK_EQ(ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]), EP_OK);
        for (i = 0; i < sizeof bad / sizeof bad[0]; i++) {
            r.a_q16 = bad[i][0]; r.b_q16 = bad[i][1];
            CHECK_EQ(ep_q2_build(&r, &m, 63, q2nodes, 256), EP_E_ARG);
            CHECK_EQ(ep_q2_build_auto(&r, &m, 10000, 63, EP_PLACE_CENTROID, q2nodes, 256, &au), EP_E_ARG);
            ep_q2dyn_init(&d, dpool, dheap_a, dheap_b, 280);
            d.a_q16 = bad[i][0]; d.b_q16 = bad[i][1];
            CHECK_EQ(ep_q2dyn_update(&d, &m, 63), EP_E_ARG);
        }
        r.a_q16 = 16 << 16; r.b_q16 = 16 << 16; /* the ends of the range are taken */
        CHECK_EQ(ep_q2_build(&r, &m, 63, q2nodes, 256), EP_OK);
        r.a_q16 = 0; r.b_q16 = 16384;
        CHECK_EQ(ep_q2_build(&r, &m, 63, q2nodes, 256), EP_OK);
    }
}

static void test_embedded_probe(void)
{
    ep_image im;
    ep_hdr_info info;
    ep_pharr ph;
    ep_lightset ls;
    TEST("the embedded probe decodes and samples, bit-exact with the host") {
        uint32_t i, y = 0, y0;
        CHECK_EQ(read_into(ep_probe_hdr, sizeof ep_probe_hdr, &im, px_a, &info), EP_OK);
        CHECK_EQ(im.w, 64);
        CHECK_EQ(im.h, 32);
        CHECK_EQ(info.rle_rows, 1);
        ls.light = lights; ls.cap = 512;
        CHECK_EQ(ep_pharr_build(&ph, &im, work, sizeof work / sizeof work[0]), EP_OK);
        CHECK_EQ(ep_pharr_sample(&ph, 64, &ls), EP_OK);
        y0 = ep_luminance(lights[0].rgb);
        for (i = 0; i < 64; i++) {
            y = ep_luminance(lights[i].rgb);
            CHECK_LE((y > y0 ? y - y0 : y0 - y) * 1000000ull, y0);
        }
        /* the sun, 2^20 brighter than the ground, takes most samples: most lights point up */
        for (i = 0, y = 0; i < 64; i++) y += lights[i].dir_q30[2] > 0;
        CHECK(y > 48);
        hashes[2] = hash32(hash32(2166136261u, lights, 64 * sizeof lights[0]), &ls.rgb_log2, sizeof ls.rgb_log2);
        if (EP_GOLDEN_PROBE) CHECK_EQ(hashes[2], EP_GOLDEN_PROBE);
    }
}

#ifdef EP_TEST_FLOAT
/* A light set against its float twin's: the worst relative luminance, the mean and worst angle, the sum. */
static void twin_compare(const ep_lightset *ls, const twin_light *ref, unsigned n, double *worst_p, double *mean_a, double *worst_a, double *sum)
{
    unsigned i;
    *worst_p = *mean_a = *worst_a = *sum = 0;
    for (i = 0; i < n; i++) {
        const ep_light *l = &ls->light[i];
        double y = twin_luminance(ldexp(l->rgb[0], ls->rgb_log2), ldexp(l->rgb[1], ls->rgb_log2), ldexp(l->rgb[2], ls->rgb_log2));
        double d = ldexp(l->dir_q30[0], -30) * ref[i].dir[0] + ldexp(l->dir_q30[1], -30) * ref[i].dir[1] + ldexp(l->dir_q30[2], -30) * ref[i].dir[2];
        double a = acos(d > 1 ? 1 : d), pe = fabs(y / ref[i].y - 1);
        *sum += y;
        if (pe > *worst_p) *worst_p = pe;
        if (a > *worst_a) *worst_a = a;
        *mean_a += a / n;
    }
}
#endif

#ifdef EP_TEST_FLOAT
/* A sampler's lights against its float twin, compared and printed (the tests hold the bounds). */
static void twin_report(const ep_lightset *ls, const twin_light *ref, unsigned n, double total, double *worst_p, double *mean_a,
                        double *worst_a, double *sum)
{
    twin_compare(ls, ref, n, worst_p, mean_a, worst_a, sum);
    printf("  power: worst light %.2e, total %.2e; direction: mean %.2e, worst %.2e rad\n", *worst_p, fabs(*sum / total - 1), *mean_a, *worst_a);
}
#endif

static void test_pharr(void)
{
    ep_image im;
    ep_pharr ph;
    ep_lightset ls;
    ls.light = lights; ls.cap = 512; ls.frame = 7; ls.time_us = 0;
    small_scene(&im, 64, 32);
    TEST("Pharr builds and samples; every light carries 1/n of the luminance power") {
        uint32_t i;
        CHECK_EQ(ep_pharr_work_words(64, 32), 64 * 32 + 64);
        CHECK_EQ(ep_pharr_build(&ph, &im, work, sizeof work / sizeof work[0]), EP_OK);
        CHECK_EQ(ep_pharr_sample(&ph, 256, &ls), EP_OK);
        CHECK_EQ(ls.count, 256);
        for (i = 1; i < ls.count; i++) {
            /* equal power: the luminance of each light's rgb agrees to rounding (5e-7 of it) */
            uint32_t y0 = ep_luminance(ls.light[0].rgb), yi = ep_luminance(ls.light[i].rgb);
            CHECK_LE((y0 > yi ? y0 - yi : yi - y0) * 2000000ull, y0);
        }
    }
    TEST("Pharr is deterministic, and a local change moves distant lights (the paper's finding)") {
        ep_lightset ls2;
        uint32_t i, moved = 0;
        ls2.light = lights2; ls2.cap = 512;
        CHECK_EQ(ep_pharr_sample(&ph, 256, &ls2), EP_OK);
        CHECK(memcmp(lights, lights2, 256 * sizeof lights[0]) == 0);
        px_a[(28 * 64 + 5) * 3 + 1] += 3000000u; /* a lamp switches on near the nadir */
        CHECK_EQ(ep_pharr_build(&ph, &im, work, sizeof work / sizeof work[0]), EP_OK);
        CHECK_EQ(ep_pharr_sample(&ph, 256, &ls2), EP_OK);
        for (i = 0; i < 256; i++)
            if (lights[i].dir_q30[2] > 0 && memcmp(lights[i].dir_q30, lights2[i].dir_q30, sizeof lights[i].dir_q30)) moved++;
        CHECK(moved > 50); /* lights in the upper hemisphere, far from the change, moved */
        small_scene(&im, 64, 32);
        CHECK_EQ(ep_pharr_build(&ph, &im, work, sizeof work / sizeof work[0]), EP_OK);
    }
    TEST("Pharr refuses bad arguments and dark maps") {
        ep_image dark;
        ep_pharr pd;
        ls.cap = 10;
        CHECK_EQ(ep_pharr_sample(&ph, 11, &ls), EP_E_SPACE);
        CHECK_EQ(ep_pharr_sample(&ph, 0, &ls), EP_E_ARG);
        ls.cap = 512;
        CHECK_EQ(ep_pharr_build(&ph, &im, work, 100), EP_E_SPACE);
        ep_image_init(&dark, px_b, MAXW * MAXH, 8, 4, EP_SPHERE);
        CHECK_EQ(ep_pharr_build(&pd, &dark, work, sizeof work / sizeof work[0]), EP_E_EMPTY);
        CHECK_EQ(ep_pharr_sample(&pd, 4, &ls), EP_E_EMPTY);
        CHECK_EQ(ep_pharr_build(&ph, &im, work, sizeof work / sizeof work[0]), EP_OK);
    }
    TEST("CSV and JSON: exact text, and EP_E_SPACE for every buffer that is too small") {
        char *const text = scratch.text;
        size_t len, k, len2;
        CHECK_EQ(ep_pharr_sample(&ph, 3, &ls), EP_OK);
        CHECK_EQ(ep_lights_csv(&ls, text, sizeof scratch.text, &len), EP_OK);
        CHECK(strncmp(text, "x,y,z,r,g,b\n", 12) == 0);
        CHECK_EQ(len, strlen(text));
        { unsigned lines = 0; for (k = 0; k < len; k++) lines += text[k] == '\n'; CHECK_EQ(lines, 4); }
        for (k = 1; k <= len; k++) CHECK_EQ(ep_lights_csv(&ls, text, k, &len2), EP_E_SPACE);
        CHECK_EQ(text[0], 0);
        CHECK_EQ(ep_lights_json(&ls, text, sizeof scratch.text, &len), EP_OK);
        CHECK(strncmp(text, "{\"frame\":7,\"time_us\":0,\"method\":\"pharr\",\"count\":3,\"lights\":[{\"dir\":[", 67) == 0);
        CHECK(strcmp(text + len - 3, "]}]") == 0 || strcmp(text + len - 4, "]}]}") == 0);
        for (k = 1; k <= len; k++) CHECK_EQ(ep_lights_json(&ls, text, k, &len2), EP_E_SPACE);
        {
            char s[EP_NUM_CHARS + 1];
            s[ep_format_num(s, 1 << 30, -30)] = 0; CHECK(strcmp(s, "1") == 0);
            s[ep_format_num(s, -3, -2)] = 0; CHECK(strcmp(s, "-0.75") == 0);
            s[ep_format_num(s, 1, -40)] = 0; CHECK(strcmp(s, "9.09495e-13") == 0);
            s[ep_format_num(s, 0x7FFFFFFFFFFFFFFFll, 60)] = 0; CHECK(strcmp(s, "1.06338e+37") == 0);
            s[ep_format_num(s, 0, 5)] = 0; CHECK(strcmp(s, "0") == 0);
            /* past any double: four-digit exponents (the references from exact decimal arithmetic), and exp2 saturated */
            s[ep_format_num(s, 1, 3322)] = 0; CHECK(strcmp(s, "1.0511e+1000") == 0);
            s[ep_format_num(s, INT64_MIN, -3382)] = 0; CHECK(strcmp(s, "-7.61105e-1000") == 0);
            s[ep_format_num(s, 3, -4000)] = 0; CHECK(strcmp(s, "2.27582e-1204") == 0);
            s[ep_format_num(s, 1, 2147483647)] = 0; CHECK(strcmp(s, "1.3182e+1204") == 0);
            s[ep_format_num(s, 1, -2147483647 - 1)] = 0; CHECK(strcmp(s, "7.58608e-1205") == 0);
        }
    }
    TEST("bit-exact across platforms: decoded pixels and Pharr lights hash as on the host") {
        CHECK_EQ(ep_pharr_sample(&ph, 256, &ls), EP_OK);
        hashes[0] = hash32(2166136261u, px_a, 64 * 32 * 3 * sizeof px_a[0]);
        hashes[1] = hash32(hash32(2166136261u, lights, 256 * sizeof lights[0]), &ls.rgb_log2, sizeof ls.rgb_log2);
        if (EP_GOLDEN_PIXELS) CHECK_EQ(hashes[0], EP_GOLDEN_PIXELS);
        if (EP_GOLDEN_LIGHTS) CHECK_EQ(hashes[1], EP_GOLDEN_LIGHTS);
    }
#ifdef EP_TEST_FLOAT
    TEST("twin: Pharr lights match the double-precision sampler: power 1e-6, directions 1e-4 rad") {
        twin_light *ref = malloc(sizeof(twin_light) * 1000);
        double worst_p, mean_a, worst_a, sum, total = twin_power(&im, 3);
        unsigned n = 1000;
        ls.light = malloc(sizeof(ep_light) * n); ls.cap = n;
        CHECK_EQ(ep_pharr_sample(&ph, n, &ls), EP_OK);
        twin_pharr(&im, n, ref);
        twin_report(&ls, ref, n, total, &worst_p, &mean_a, &worst_a, &sum);
        CHECK(worst_p < 1e-5);
        CHECK(fabs(sum / total - 1) < 1e-6);
        CHECK(mean_a < 1e-4);
        CHECK(worst_a < 2 * TWIN_PI / 64); /* a point on a CDF step may land one pixel over */
        free(ls.light);
        free(ref);
        ls.light = lights; ls.cap = 512;
    }
#endif
}

/* ---- Hemigon */
#define hemigon_work scratch.hemigon

/* The squared chord between two Q2.30 directions, Q60. */
static uint64_t chord2_q60(const int32_t a[3], const int32_t b[3])
{
    uint64_t s = 0;
    unsigned c;
    for (c = 0; c < 3; c++) { int64_t d = (int64_t)a[c] - b[c]; s += (uint64_t)(d * d); }
    return s;
}

static void test_hemigon(void)
{
    ep_image im;
    ep_hemigon g;
    ep_lightset ls;
    ls.light = lights; ls.cap = 512; ls.frame = 0;
    TEST("Hemigon's square: unit directions, continuous at the pole, across phi = 0 and the diagonals") {
        const int32_t step = 1 << 14; /* 1.5e-5 of the square */
        int32_t a, b, d0[3], d1[3];
        uint64_t worst = 0, bad_norm = 0;
        for (a = -(1 << 30); a <= (1 << 30) - step; a += (1 << 30) / 37)
            for (b = -(1 << 30); b <= (1 << 30) - step; b += (1 << 30) / 41) {
                int64_t n2;
                ep_hemigon_dir(a, b, d0);
                n2 = (int64_t)d0[0] * d0[0] + (int64_t)d0[1] * d0[1] + (int64_t)d0[2] * d0[2];
                if ((n2 > (1ll << 60) ? n2 - (1ll << 60) : (1ll << 60) - n2) > (1ll << 34) || d0[2] < 0) bad_norm++;
                ep_hemigon_dir(a + step, b, d1); if (chord2_q60(d0, d1) > worst) worst = chord2_q60(d0, d1);
                ep_hemigon_dir(a, b + step, d1); if (chord2_q60(d0, d1) > worst) worst = chord2_q60(d0, d1);
            }
        {   /* the places a polar (θ, φ) parametrisation tears: the pole, and φ = 0 (b = 0, a > 0); and the diagonals */
            static const int32_t at[][2] = {{0, 0}, {-(1 << 13), -(1 << 13)}, {1 << 29, -(1 << 13)}, {1 << 29, 1 << 29}, {-(1 << 29), 1 << 29}, {(1 << 30) - (1 << 14), -(1 << 13)}};
            unsigned k;
            for (k = 0; k < sizeof at / sizeof at[0]; k++) {
                ep_hemigon_dir(at[k][0], at[k][1], d0);
                ep_hemigon_dir(at[k][0] + step, at[k][1] + step, d1);
                if (chord2_q60(d0, d1) > worst) worst = chord2_q60(d0, d1);
            }
        }
        CHECK_EQ(bad_norm, 0);
        /* the map's stretch is at most π/2 · √2 per unit of the square (the Lambert part at the rim) */
        CHECK_LE(worst, (uint64_t)(3 * step) * (3 * step));
    }
    TEST("Hemigon builds and samples: equal powers, and a one-pixel map puts every sample near that pixel") {
        uint32_t i, y0;
        small_scene(&im, 64, 32);
        CHECK_EQ(ep_hemigon_work_words(16, EP_SPHERE), sizeof hemigon_work / sizeof hemigon_work[0]);
        CHECK_EQ(ep_hemigon_build(&g, &im, 16, hemigon_work, sizeof hemigon_work / sizeof hemigon_work[0]), EP_OK);
        CHECK_EQ(ep_hemigon_sample(&g, 256, &ls), EP_OK);
        CHECK_EQ(ls.count, 256);
        CHECK_EQ(ls.method, EP_METHOD_HEMIGON);
        y0 = ep_luminance(ls.light[0].rgb);
        for (i = 1; i < ls.count; i++) {
            uint32_t yi = ep_luminance(ls.light[i].rgb);
            CHECK_LE((uint64_t)(y0 > yi ? y0 - yi : yi - y0) * 1000u, y0); /* each light's colour is its cell's, the luminance the same */
        }
        memset(px_a, 0, 64 * 32 * 3 * sizeof px_a[0]);
        px_a[(20 * 64 + 9) * 3 + 1] = 1000000u; /* one pixel below the horizon: the lower square */
        CHECK_EQ(ep_hemigon_build(&g, &im, 16, hemigon_work, sizeof hemigon_work / sizeof hemigon_work[0]), EP_OK);
        CHECK_EQ(ep_hemigon_sample(&g, 64, &ls), EP_OK);
        {
            int32_t c[3];
            ep_dir_q30((uint32_t)(((2ull * 20 + 1) << 30) / 32), (uint32_t)(((2ull * 9 + 1) << 31) / 64), c);
            for (i = 0; i < 64; i++) CHECK_LE(chord2_q60(ls.light[i].dir_q30, c), (uint64_t)(0.3 * (1 << 30)) * (uint64_t)(0.3 * (1 << 30))); /* a cell of 16² is 0.16 rad */
        }
        small_scene(&im, 64, 32);
    }
    TEST("Hemigon refuses bad arguments and dark maps") {
        ep_image dark;
        ep_hemigon gd;
        CHECK_EQ(ep_hemigon_build(&g, &im, 1, hemigon_work, sizeof hemigon_work / sizeof hemigon_work[0]), EP_E_RANGE);
        CHECK_EQ(ep_hemigon_build(&g, &im, EP_HEMIGON_MAX_SIDE + 1, hemigon_work, sizeof hemigon_work / sizeof hemigon_work[0]), EP_E_RANGE);
        CHECK_EQ(ep_hemigon_build(&g, &im, 16, hemigon_work, 100), EP_E_SPACE);
        static uint32_t dark_px[8 * 4 * 3];
        ep_image_init(&dark, dark_px, 8 * 4, 8, 4, EP_HEMISPHERE);
        CHECK_EQ(ep_hemigon_build(&gd, &dark, 16, hemigon_work, sizeof hemigon_work / sizeof hemigon_work[0]), EP_E_EMPTY);
        CHECK_EQ(ep_hemigon_build(&g, &im, 16, hemigon_work, sizeof hemigon_work / sizeof hemigon_work[0]), EP_OK);
        ls.cap = 10;
        CHECK_EQ(ep_hemigon_sample(&g, 11, &ls), EP_E_SPACE);
        ls.cap = 512;
        CHECK_EQ(ep_hemigon_sample(&g, 0, &ls), EP_E_ARG);
    }
#ifdef EP_TEST_FLOAT
    TEST("twin: Hemigon's square matches the double-precision map within 4e-9 rad") {
        double worst = 0;
        int i, j;
        for (i = 0; i <= 64; i++)
            for (j = 0; j <= 64; j++) {
                int32_t a = (int32_t)(((int64_t)i << 31) / 64 - (1 << 30)), b = (int32_t)(((int64_t)j << 31) / 64 - (1 << 30)), d[3];
                double t[3], e = 0;
                unsigned c;
                if (i == 64) a = (1 << 30) - 1;
                if (j == 64) b = (1 << 30) - 1;
                ep_hemigon_dir(a, b, d);
                twin_hemigon_dir(ldexp(a, -30), ldexp(b, -30), t);
                for (c = 0; c < 3; c++) e += (ldexp(d[c], -30) - t[c]) * (ldexp(d[c], -30) - t[c]);
                if (sqrt(e) > worst) worst = sqrt(e); /* the chord: acos near 1 cannot resolve 1e-8 in double */
            }
        printf("  worst angle %.2e rad\n", worst);
        CHECK(worst < 4e-9);
    }
    TEST("twin: Hemigon lights match the double-precision sampler: power 1e-5, directions 1e-4 rad") {
        twin_light *ref = malloc(sizeof(twin_light) * 1000);
        double worst_p, mean_a, worst_a, sum, total = twin_power(&im, 3);
        unsigned n = 1000;
        ls.light = malloc(sizeof(ep_light) * n); ls.cap = n;
        CHECK_EQ(ep_hemigon_sample(&g, n, &ls), EP_OK);
        twin_hemigon(&im, 16, n, ref);
        twin_report(&ls, ref, n, total, &worst_p, &mean_a, &worst_a, &sum);
        CHECK(worst_p < 1e-5);
        CHECK(fabs(sum / total - 1) < 1e-5);
        CHECK(mean_a < 1e-4);
        CHECK(worst_a < 1e-3);
        free(ls.light);
        free(ref);
        ls.light = lights; ls.cap = 512;
    }
#endif
}

/* ---- Temporal filters and the live method */
#define filt scratch.filter

/* A light set of n lights towards (θ, φ) = (40° + 10° i, 30° i), luminance y each (grey). */
static void filter_lights(ep_lightset *ls, uint32_t n, uint32_t y)
{
    uint32_t i;
    ls->count = n; ls->rgb_log2 = -10;
    for (i = 0; i < n; i++) {
        ep_dir_q30((40u + 10u * i) * 11930465u, 30u * i * 11930465u, ls->light[i].dir_q30);
        ls->light[i].rgb[0] = ls->light[i].rgb[1] = ls->light[i].rgb[2] = y;
    }
}

static uint64_t set_luma(const ep_lightset *ls)
{
    uint64_t s = 0;
    uint32_t i;
    for (i = 0; i < ls->count; i++) s += ep_luminance(ls->light[i].rgb);
    return s;
}

static void test_filters(void)
{
    ep_filter_cfg cfg;
    ep_lightset ls;
    ls.light = lights; ls.cap = 512; ls.frame = 0;
    ep_filter_defaults(&cfg);
    TEST("filter 1: after a step in energy the lights' total is the weighted mean of the history") {
        unsigned f;
        uint64_t got;
        /* weights 1, 0.75, 0.5625, 0.421875: (2 + 0.75 + 0.5625 + 0.421875) / 2.734375 of the old total */
        const uint64_t want_q16 = (uint64_t)(2 * 65536 + 49152 + 36864 + 27648) * 65536 / (65536 + 49152 + 36864 + 27648);
        cfg.cluster_angle = 0;
        CHECK_EQ(ep_filter_init(&filt, &cfg), EP_OK);
        for (f = 0; f < 4; f++) {
            filter_lights(&ls, 4, f < 3 ? 100000u : 200000u);
            CHECK_EQ(ep_filter_apply(&filt, &ls), EP_OK);
        }
        got = set_luma(&ls);
        if (ls.rgb_log2 > -10) got <<= ls.rgb_log2 + 10; else got >>= -10 - ls.rgb_log2;
        CHECK_EQ(ls.count, 4);
        /* against 400000 · want: within 0.01% */
        CHECK_LE((got * 65536 > 400000ull * want_q16 ? got * 65536 - 400000ull * want_q16 : 400000ull * want_q16 - got * 65536) * 10000, 400000ull * want_q16);
        filter_lights(&ls, 5, 100000u); /* another count: a new history, nothing to filter */
        CHECK_EQ(ep_filter_apply(&filt, &ls), EP_OK);
        CHECK_EQ(filt.frames, 1);
        CHECK_EQ(set_luma(&ls), 500000u);
    }
    TEST("filter 2: a sample jumping between two places settles between them; off, it is left alone") {
        unsigned f, k;
        int32_t a[3], b[3];
        ep_dir_q30(30u * 11930465u, 0, a);
        ep_dir_q30(34u * 11930465u, 0, b); /* 4° apart */
        for (k = 0; k < 2; k++) {
            cfg.motion_decay_q16 = k ? 0 : 49152;
            CHECK_EQ(ep_filter_init(&filt, &cfg), EP_OK);
            for (f = 0; f < 8; f++) {
                filter_lights(&ls, 1, 100000u);
                memcpy(ls.light[0].dir_q30, f % 2 ? b : a, sizeof a);
                CHECK_EQ(ep_filter_apply(&filt, &ls), EP_OK);
            }
            if (k) CHECK(memcmp(ls.light[0].dir_q30, b, sizeof b) == 0);
            else { /* 1° or more from both: within (4° / 2)², and beyond 1° */
                CHECK(chord2_q60(ls.light[0].dir_q30, a) < chord2_q60(a, b));
                CHECK(chord2_q60(ls.light[0].dir_q30, b) > chord2_q60(a, b) / 16);
            }
        }
        ep_filter_defaults(&cfg);
    }
    TEST("filters: lights below the horizon are dropped, and lights closer than the angle merge") {
        int32_t d[3];
        cfg.history = 1;
        cfg.horizon_z_q30 = 186453294; /* sin 10° */
        CHECK_EQ(ep_filter_init(&filt, &cfg), EP_OK);
        filter_lights(&ls, 3, 100000u); /* at 40°, 50° and 60° from the zenith */
        ep_dir_q30(85u * 11930465u, 0, ls.light[2].dir_q30); /* 5° above the horizon: dropped */
        ep_dir_q30(40u * 11930465u + 11930465u / 2, 0, ls.light[1].dir_q30); /* 0.5° from the first: merged */
        CHECK_EQ(ep_filter_apply(&filt, &ls), EP_OK);
        CHECK_EQ(ls.count, 1);
        CHECK_EQ(ls.light[0].rgb[1], 200000u);
        ep_dir_q30(40u * 11930465u + 11930465u / 4, 0, d); /* the mean of the two */
        CHECK_LE(chord2_q60(ls.light[0].dir_q30, d), 1ull << 30);
        filter_lights(&ls, 2, 100000u); /* 10° apart: both stay */
        CHECK_EQ(ep_filter_apply(&filt, &ls), EP_OK);
        CHECK_EQ(ls.count, 2);
        cfg.history = 0;
        CHECK_EQ(ep_filter_init(&filt, &cfg), EP_E_ARG);
        cfg.history = EP_FILTER_MAX_HISTORY + 1;
        CHECK_EQ(ep_filter_init(&filt, &cfg), EP_E_ARG);
        ep_filter_defaults(&cfg);
        cfg.cluster_angle = 91u * 11930465u;
        CHECK_EQ(ep_filter_init(&filt, &cfg), EP_E_ARG);
    }
}

static ep_live live;

/* A noisy copy of the small scene: every channel times 1 + 1% noise (uniform, deterministic). */
static void noisy_scene(ep_image *im, unsigned f)
{
    uint32_t i;
    small_scene(im, 64, 32);
    rng_state = 12345u + 977u * f;
    for (i = 0; i < 64 * 32 * 3; i++) {
        int64_t n = (int64_t)(rng() % 2001) - 1000; /* ±1000: ±1.7% uniform, 1% RMS */
        px_a[i] = (uint32_t)((int64_t)px_a[i] + (int64_t)px_a[i] * n * 17 / 1000000);
    }
}

/* One frame of the live method on im (30 lights), and the centroid lights of a rebuild beside it. */
static void live_and_rebuild(const ep_image *im, ep_hpx_map *m, ep_lightset *ls, ep_lightset *raw)
{
    ep_q2tree r;
    ep_hpx_map_build(m, im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
    CHECK_EQ(ep_live_update(&live, m, 30, ls), EP_OK);
    r.a_q16 = r.b_q16 = 0;
    CHECK_EQ(ep_q2_build(&r, m, 30, q2nodes, 256), EP_OK);
    CHECK_EQ(ep_q2_lights(&r, EP_PLACE_CENTROID, raw), EP_OK);
}

static void test_live(void)
{
    ep_image im;
    ep_hpx_map m;
    ep_live_cfg cfg;
    ep_lightset ls, raw;
    unsigned f;
    uint32_t k, cap;
    ls.light = lights; ls.cap = 512;
    raw.light = lights2; raw.cap = 512;
    ep_live_defaults(&cfg);
    cap = ep_live_nodes(30, &cfg);
    TEST("live, without hysteresis, slack or smoothing: every frame's lights are a rebuild's") {
        cfg.hysteresis = 0; cfg.slack_q16 = 0; cfg.smooth.keep_q16 = 0;
        CHECK_LE(cap, 280);
        CHECK_EQ(ep_live_init(&live, dpool, dheap_a, dheap_b, scratch.dyn.tree, 280, &cfg), EP_OK);
        for (f = 0; f < 20; f++) {
            sequence_frame(&im, f);
            live_and_rebuild(&im, &m, &ls, &raw);
            CHECK_EQ(ls.count, raw.count);
            CHECK_EQ(ls.method, EP_METHOD_LIVE);
            CHECK(memcmp(ls.light, raw.light, raw.count * sizeof raw.light[0]) == 0);
        }
    }
    TEST("live: noise in a still scene is damped to under a third of the rebuild's frame-to-frame change") {
        uint64_t dl = 0, dr = 0;
        static ep_light prev_l[64], prev_r[64];
        ep_live_defaults(&cfg);
        CHECK_EQ(ep_live_init(&live, dpool, dheap_a, dheap_b, scratch.dyn.tree, 280, &cfg), EP_OK);
        for (f = 0; f < 16; f++) {
            noisy_scene(&im, f);
            live_and_rebuild(&im, &m, &ls, &raw);
            CHECK_EQ(live.tree.splits + live.tree.merges, f ? 0 : live.tree.splits); /* the structure holds still */
            if (f > 4 && ls.count == raw.count && ls.rgb_log2 == raw.rgb_log2)
                for (k = 0; k < ls.count && k < 64; k++) {
                    uint32_t a = ep_luminance(ls.light[k].rgb), b = ep_luminance(prev_l[k].rgb);
                    uint32_t c = ep_luminance(raw.light[k].rgb), d = ep_luminance(prev_r[k].rgb);
                    dl += a > b ? a - b : b - a;
                    dr += c > d ? c - d : d - c;
                }
            memcpy(prev_l, ls.light, (ls.count < 64 ? ls.count : 64) * sizeof prev_l[0]);
            memcpy(prev_r, raw.light, (raw.count < 64 ? raw.count : 64) * sizeof prev_r[0]);
        }
        printf("  frame-to-frame luminance change, summed: live %lu, rebuilt %lu\n", (unsigned long)dl, (unsigned long)dr);
        CHECK(dr > 0);
        CHECK_LE(dl * 3, dr);
    }
    TEST("live: a lamp switching on is taken at once, and within the slack no leaf elsewhere changes") {
        ep_q2node before[200];
        uint32_t nb, i, j, lamp_leaf = 0, found = 0;
        ep_live_defaults(&cfg);
        cfg.slack_q16 = 32768; /* half the tree's share kept free */
        CHECK_EQ(ep_live_init(&live, dpool, dheap_a, dheap_b, scratch.dyn.tree, 280, &cfg), EP_OK);
        small_scene(&im, 64, 32);
        ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
        CHECK_EQ(ep_live_update(&live, &m, 30, &ls), EP_OK);
        nb = live.view.count;
        memcpy(before, live.view.node, nb * sizeof before[0]);
        px_a[(26 * 64 + 50) * 3 + 0] += 40000000u; /* a lamp below the horizon */
        px_a[(26 * 64 + 50) * 3 + 1] += 40000000u;
        ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
        CHECK_EQ(ep_live_update(&live, &m, 30, &ls), EP_OK);
        CHECK(live.tree.splits > 0);
        CHECK_EQ(live.tree.merges, 0);
        /* every leaf of before is still a leaf, unless it held the lamp (it was split) */
        {
            int32_t d[3];
            uint32_t pix;
            ep_dir_q30((uint32_t)(((2ull * 26 + 1) << 30) / 32), (uint32_t)(((2ull * 50 + 1) << 31) / 64), d);
            pix = ep_hpx_vec2pix(2, d);
            for (i = 0; i < nb; i++) {
                int kept = 0;
                for (j = 0; j < live.view.count; j++) kept |= live.view.node[j].idx == before[i].idx && live.view.node[j].level == before[i].level;
                if (!kept) { found++; CHECK_EQ(pix >> (2 * (2 - before[i].level)), before[i].idx); }
            }
        }
        CHECK(found >= 1);
        /* and the lamp's light is exactly the centroid light of its leaf: no smoothing lag */
        CHECK_EQ(ep_q2_lights(&live.view, EP_PLACE_CENTROID, &raw), EP_OK);
        for (i = 0; i < raw.count; i++)
            if (ep_luminance(raw.light[i].rgb) > ep_luminance(raw.light[lamp_leaf].rgb)) lamp_leaf = i;
        CHECK(memcmp(&raw.light[lamp_leaf], &ls.light[lamp_leaf], sizeof raw.light[0]) == 0);
        small_scene(&im, 64, 32);
    }
}

/* The scene with a lamp of `gain` at image pixel (u, v) added to every channel; no sun when sunless. */
static void lamp_scene(ep_image *im, int sunless, unsigned u, unsigned v, uint32_t gain)
{
    unsigned c;
    small_scene(im, 64, 32);
    if (sunless) for (c = 0; c < 3; c++) px_a[(6 * 64 + 21) * 3 + c] = px_a[(6 * 64 + 20) * 3 + c];
    for (c = 0; c < 3; c++) px_a[(v * 64 + u) * 3 + c] += gain;
}

static uint32_t live_mem[12 * 16]; /* a word a pixel at order 2 */

/* A hash of a tree's leaves: which quads they are. */
static uint32_t tree_shape(const ep_q2tree *t)
{
    uint32_t h = 2166136261u, i;
    for (i = 0; i < t->count; i++) {
        h = hash32(h, &t->node[i].idx, sizeof t->node[i].idx);
        h = hash32(h, &t->node[i].level, sizeof t->node[i].level);
    }
    return h;
}

static void test_live_sources(void)
{
#ifdef EP_TEST_FLOAT
    static uint64_t before[4][12 * 16];
    static uint32_t mem_before[12 * 16];
#endif
    ep_image im;
    ep_hpx_map m;
    ep_live_cfg cfg;
    ep_lightset ls;
    unsigned f, c;
    uint32_t n0 = 0, h0 = 0, k;
    ls.light = lights; ls.cap = 512;
    ep_live_defaults(&cfg);
    TEST("live, compact sources: a lamp moving round the sky leaves the tree as it was, and the map comes back bit for bit") {
        CHECK_EQ(ep_live_init(&live, dpool, dheap_a, dheap_b, scratch.dyn.tree, 280, &cfg), EP_OK);
        CHECK_EQ(ep_live_memory(&live, live_mem, 12 * 16), EP_OK);
        for (f = 0; f < 8; f++) {
            uint64_t total[4], moved[4] = {0, 0, 0, 0};
            uint32_t shape; /* a hash of the map: it comes back as it went in */
            lamp_scene(&im, 0, 4 + 8 * f, 10, f ? 30000000u : 0); /* 8 px a frame: 45° */
            ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
            for (c = 0; c < 4; c++) total[c] = m.sum[c][m.npix];
            shape = hash32(2166136261u, m.sum[3], (m.npix + 1) * sizeof m.sum[3][0]);
            shape = hash32(shape, m.mom[2], (m.npix + 1) * sizeof m.mom[2][0]);
#ifdef EP_TEST_FLOAT
            for (c = 0; c < 4; c++) for (k = 0; k < m.npix; k++) before[c][k] = m.sum[c][k + 1] - m.sum[c][k];
            memcpy(mem_before, live_mem, sizeof live_mem);
#endif
            CHECK_EQ(ep_live_update(&live, &m, 30, &ls), EP_OK);
            CHECK_EQ(ls.count, live.view.lit + live.nsrc);
            for (k = 0; k < live.nsrc; k++) for (c = 0; c < 4; c++) moved[c] += live.src_sum[k][c];
            for (c = 0; c < 4; c++) { CHECK(moved[c] < total[c]); CHECK_EQ(m.sum[c][m.npix], total[c]); }
            CHECK_EQ(hash32(hash32(2166136261u, m.sum[3], (m.npix + 1) * sizeof m.sum[3][0]), m.mom[2], (m.npix + 1) * sizeof m.mom[2][0]), shape);
            if (!f) { /* the sun marks its face, but is no core (4K) when first seen: it stays in the tree */
                n0 = live.view.count;
                h0 = tree_shape(&live.view);
                CHECK_EQ(live.nsrc, 0);
                continue;
            }
            CHECK(live.nsrc >= 1);
            CHECK_EQ(live.view.count, n0);
            CHECK_EQ(tree_shape(&live.view), h0); /* the same leaves */
#ifdef EP_TEST_FLOAT
            /* each source light against its definition in double: the share above the pixel's
               remembered value, ramping from start = b + max(rim · b, mean) to twice that */
            for (k = 0; k < live.nsrc; k++) {
                uint32_t p = live.src_pix[k], q = p >> 4; /* order 2: the fill quads are the base faces */
                double y = (double)before[3][p], b = (double)(mem_before[p] & 0x3FFFFFFu) * (double)(1u << (mem_before[p] >> 26));
                double start = b + (b * cfg.source_rim > (double)live.src_mean ? b * cfg.source_rim : (double)live.src_mean);
                double share = y >= 2 * start ? 1 : (y - start) / start;
                CHECK(y > start);
                for (c = 0; c < 4; c++) {
                    double bc = c == 3 ? b : b * (double)live.mem[q][c] / (double)live.mem[q][3];
                    double want = share * ((double)before[c][p] > bc ? (double)before[c][p] - bc : 0);
                    CHECK_LE(fabs((double)live.src_sum[k][c] - want), 1e-6 * (double)before[c][p] + 2);
                }
            }
#endif
        }
    }
    TEST("live, compact sources: a still scene without a core gives the tree's lights bit for bit, one light kept idle for sources") {
        static uint32_t count[8], sum[8]; /* each frame's light count and a hash of its lights */
        unsigned pass;
        for (pass = 0; pass < 2; pass++) {
            CHECK_EQ(ep_live_init(&live, dpool, dheap_a, dheap_b, scratch.dyn.tree, 280, &cfg), EP_OK);
            if (pass) CHECK_EQ(ep_live_memory(&live, live_mem, 12 * 16), EP_OK);
            for (f = 0; f < 8; f++) {
                lamp_scene(&im, 1, 0, 0, 0);
                ep_hpx_map_build(&m, &im, 2, hpx_work, sizeof hpx_work / sizeof hpx_work[0]);
                CHECK_EQ(ep_live_update(&live, &m, pass ? 30 : 29, &ls), EP_OK); /* the idle light, without sources */
                CHECK_EQ(live.nsrc, 0);
                if (!pass) { count[f] = ls.count; sum[f] = hash32(2166136261u, ls.light, ls.count * sizeof ls.light[0]); }
                else { CHECK_EQ(ls.count, count[f]); CHECK_EQ(hash32(2166136261u, ls.light, ls.count * sizeof ls.light[0]), sum[f]); }
            }
        }
        CHECK_EQ(ep_live_memory(&live, NULL, 1), EP_E_ARG);
        small_scene(&im, 64, 32);
    }
}

#ifndef EP_NO_CAPTURE
#include "capture_stream.h"
#endif


/* Strings joined into out (the MCU build keeps sprintf's and strtoul's state out of its RAM). */
static size_t join(char *out, const char *a, const char *b, const char *c)
{
    size_t n = 0;
    const char *parts[3];
    unsigned k;
    parts[0] = a; parts[1] = b; parts[2] = c;
    for (k = 0; k < 3; k++) if (parts[k]) { size_t l = strlen(parts[k]); memcpy(out + n, parts[k], l); n += l; }
    out[n] = 0;
    return n;
}

static const char *dec(unsigned v, char *buf) /* v in decimal */
{
    char t[12];
    int n = 0, i = 0;
    do { t[n++] = (char)('0' + v % 10); v /= 10; } while (v);
    while (n) buf[i++] = t[--n];
    buf[i] = 0;
    return buf;
}

static unsigned long undec(const char *p)
{
    unsigned long v = 0;
    while (*p >= '0' && *p <= '9') v = v * 10 + (unsigned long)(*p++ - '0');
    return v;
}

/* Every prefix of a good request is incomplete, and the whole is complete; every prefix of a
 * bad one from the byte that spoils it gives the same status. */
static int http_prefixes(const char *req, ep_err want, uint16_t status)
{
    size_t len = strlen(req), k, first_bad = len;
    ep_http_req r;
    int bad = 0;
    for (k = 0; k < len; k++) {
        ep_err e = ep_http_parse(&r, (const uint8_t *)req, k);
        if (e == EP_E_FORMAT && first_bad == len) first_bad = k;
        if (e == EP_E_AGAIN) { if (first_bad != len) bad++; }
        else if (e != EP_E_FORMAT || want != EP_E_FORMAT || r.status != status) bad++;
    }
    if (ep_http_parse(&r, (const uint8_t *)req, len) != want) bad++;
    if (want == EP_E_FORMAT && (r.status != status || !r.why)) bad++;
    return bad;
}

static void test_http(void)
{
    uint8_t *big = scratch.http.big; /* the HTTP tests need none of the others' scratch */
    TEST("HTTP: a GET with a query, keep-alive by default in 1.1, fields in place, every prefix incomplete") {
        const char *q = "GET /config?method=live&n=32 HTTP/1.1\r\nHost: dev\r\nUser-Agent: t\r\nAuthorization: Bearer  abc \r\n\r\n";
        ep_http_req r;
        size_t n;
        const uint8_t *v;
        CHECK_EQ(http_prefixes(q, EP_OK, 0), 0);
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)q, strlen(q)), EP_OK);
        CHECK_EQ(r.method, EP_HTTP_GET);
        CHECK_EQ(r.version, 11);
        CHECK_EQ(r.keep_alive, 1);
        CHECK(r.path_len == 7 && !memcmp(r.path, "/config", 7));
        CHECK(r.query_len == 16 && !memcmp(r.query, "method=live&n=32", 16));
        CHECK_EQ(r.nfields, 3);
        CHECK_EQ(r.total_len, strlen(q));
        v = ep_http_field_value(&r, "authorization", &n);
        CHECK(v && n == 11 && !memcmp(v, "Bearer  abc", 11)); /* surrounding blanks trimmed, inner kept */
        CHECK(ep_http_field_value(&r, "cookie", &n) == NULL);
    }
    TEST("HTTP: POST with a body, HTTP/1.0 closes unless asked, Connection lists, pipelined requests") {
        const char *q = "POST /config HTTP/1.0\r\nContent-Length: 6\r\nConnection: foo, Keep-Alive\r\n\r\nn=auto";
        const char *two = "GET /a HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\nGET /b HTTP/1.1\r\nHost: x\r\n\r\n";
        ep_http_req r;
        CHECK_EQ(http_prefixes(q, EP_OK, 0), 0);
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)q, strlen(q)), EP_OK);
        CHECK_EQ(r.method, EP_HTTP_POST);
        CHECK_EQ(r.keep_alive, 1);
        CHECK(r.body_len == 6 && !memcmp(r.body, "n=auto", 6));
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)"HEAD / HTTP/1.0\r\n\r\n", 19), EP_OK);
        CHECK_EQ(r.keep_alive, 0);
        CHECK_EQ(r.method, EP_HTTP_HEAD);
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)two, strlen(two)), EP_OK);
        CHECK_EQ(r.keep_alive, 0);
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)two + r.total_len, strlen(two) - r.total_len), EP_OK);
        CHECK(r.path_len == 2 && r.path[1] == 'b');
    }
    TEST("HTTP: close wins among the Connection options wherever it stands; a second Host is 400 (RFC 9112)") {
        static const char *const closing[2] = {"GET / HTTP/1.1\r\nHost: x\r\nConnection: close, keep-alive\r\n\r\n",
                                               "GET / HTTP/1.1\r\nHost: x\r\nConnection: keep-alive\r\nConnection: close\r\n\r\n"};
        const char *hosts = "GET / HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n";
        ep_http_req r;
        unsigned k;
        for (k = 0; k < 2; k++) {
            CHECK_EQ(ep_http_parse(&r, (const uint8_t *)closing[k], strlen(closing[k])), EP_OK);
            CHECK_EQ(r.keep_alive, 0);
        }
        CHECK(ep_http_parse(&r, (const uint8_t *)hosts, strlen(hosts)) != EP_OK);
        CHECK_EQ(r.status, 400);
    }
    TEST("HTTP: malformed requests get their status as soon as the faulty byte arrives, and keep it") {
        static const struct { const char *req; uint16_t status; } bad[] = {
            {"GET / HTTP/1.1\rHost: x\r\n\r\n", 400},              /* bare CR */
            {"GET / HTTP/1.1\nHost: x\r\n\r\n", 400},              /* bare LF */
            {"GET / HTTP/1.1\r\nHost: x\x01y\r\n\r\n", 400},       /* control byte */
            {"GET /\x7f HTTP/1.1\r\nHost: x\r\n\r\n", 400},        /* DEL in the target */
            {"GET / HTTP/1.1\r\nHost: x\r\n folded\r\n\r\n", 400}, /* obs-fold */
            {"POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 1\r\nContent-Length: 1\r\n\r\nx", 400},
            {"POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 1\r\nTransfer-Encoding: chunked\r\n\r\nx", 400},
            {"POST / HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n", 400},
            {"POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 1x\r\n\r\n", 400},
            {"GET / HTTP/1\r\nHost: x\r\n\r\n", 400},
            {"GET / HTTP/1.10\r\nHost: x\r\n\r\n", 400},
            {"GET / HTTPS/1.1\r\nHost: x\r\n\r\n", 400},
            {"GET / HTTP/2.0\r\nHost: x\r\n\r\n", 505},
            {"GET  / HTTP/1.1\r\nHost: x\r\n\r\n", 400},
            {"GET x HTTP/1.1\r\nHost: x\r\n\r\n", 400},
            {"GET / HTTP/1.1\r\nHost : x\r\n\r\n", 400},
            {"GET / HTTP/1.1\r\n\r\n", 400},                       /* 1.1 without Host */
            {"PUT / HTTP/1.1\r\nHost: x\r\n\r\n", 405},
            {"get / HTTP/1.1\r\nHost: x\r\n\r\n", 405},
            {"POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 99999999999999999999999\r\n\r\n", 413},
        };
        size_t k;
        for (k = 0; k < sizeof bad / sizeof bad[0]; k++) {
            int n = http_prefixes(bad[k].req, EP_E_FORMAT, bad[k].status);
            if (n) printf("  case %u: %d prefixes wrong\n", (unsigned)k, n);
            CHECK_EQ(n, 0);
        }
    }
    TEST("HTTP: limits: 414 for a long request line, 431 for many or long fields, 413 past EP_MAX_BODY") {
        ep_http_req r;
        size_t n, k;
        memcpy(big, "GET /", 5);
        memset(big + 5, 'a', EP_MAX_REQUEST_LINE);
        CHECK_EQ(ep_http_parse(&r, big, EP_MAX_REQUEST_LINE + 5), EP_E_FORMAT);
        CHECK_EQ(r.status, 414);
        n = join((char *)big, "GET / HTTP/1.1\r\nHost: x\r\n", NULL, NULL);
        for (k = 0; k < EP_MAX_HEADERS; k++) { char d[12]; n += join((char *)big + n, "X-", dec((unsigned)k, d), ": y\r\n"); }
        memcpy(big + n, "\r\n", 2);
        CHECK_EQ(ep_http_parse(&r, big, n + 2), EP_E_FORMAT);
        CHECK_EQ(r.status, 431);
        n = join((char *)big, "GET / HTTP/1.1\r\nHost: x\r\nX: ", NULL, NULL);
        memset(big + n, 'v', EP_MAX_HEADER_BYTES);
        CHECK_EQ(ep_http_parse(&r, big, EP_MAX_HEADER_BYTES + n), EP_E_FORMAT);
        CHECK_EQ(r.status, 431);
        { char d[12]; n = join((char *)big, "POST / HTTP/1.1\r\nHost: x\r\nContent-Length: ", dec(EP_MAX_BODY + 1, d), "\r\n\r\n"); }
        CHECK_EQ(ep_http_parse(&r, big, n), EP_E_FORMAT);
        CHECK_EQ(r.status, 413);
        { char d[12]; n = join((char *)big, "POST / HTTP/1.1\r\nHost: x\r\nContent-Length: ", dec(EP_MAX_BODY, d), "\r\n\r\n"); }
        memset(big + n, 'b', EP_MAX_BODY);
        CHECK_EQ(ep_http_parse(&r, big, n + EP_MAX_BODY - 1), EP_E_AGAIN);
        CHECK_EQ(ep_http_parse(&r, big, n + EP_MAX_BODY), EP_OK);
    }
    TEST("HTTP: parameters are found and %XX / + decoded; bad escapes and small buffers are errors") {
        const char *q = "a=1&exposures=0.5%2C0.0625&b=x+y&c&d=%4";
        char v[16];
        size_t n;
        CHECK_EQ(ep_http_param((const uint8_t *)q, strlen(q), "exposures", v, sizeof v, &n), EP_OK);
        CHECK(n == 10 && !strcmp(v, "0.5,0.0625"));
        CHECK_EQ(ep_http_param((const uint8_t *)q, strlen(q), "b", v, sizeof v, &n), EP_OK);
        CHECK(!strcmp(v, "x y"));
        CHECK_EQ(ep_http_param((const uint8_t *)q, strlen(q), "c", v, sizeof v, &n), EP_OK);
        CHECK_EQ(n, 0);
        CHECK_EQ(ep_http_param((const uint8_t *)q, strlen(q), "d", v, sizeof v, &n), EP_E_FORMAT);
        CHECK_EQ(ep_http_param((const uint8_t *)q, strlen(q), "e", v, sizeof v, &n), EP_E_EMPTY);
        CHECK_EQ(ep_http_param((const uint8_t *)q, strlen(q), "exposures", v, 10, &n), EP_E_SPACE);
        CHECK_EQ(ep_http_param((const uint8_t *)"x=%0a", 5, "x", v, sizeof v, &n), EP_E_FORMAT);
    }
    TEST("HTTP: the data endpoints: Content-Length equals the body, frame id in the headers and the body, HEAD, 404, 405, 503") {
        uint8_t *out = scratch.http.out;
        char *text = scratch.http.text;
        uint32_t *px = scratch.http.px;
        ep_light l[2] = {{{0, 0, 1 << 30}, {100, 200, 300}}, {{1 << 30, 0, 0}, {5, 5, 5}}};
        ep_lightset ls;
        ep_image im;
        ep_http_frame f;
        ep_http_req r;
        ep_buf b;
        static const char *const paths[] = {"/lights.json", "/lights.csv", "/lights.bin", "/probe.hdr"};
        unsigned k, i;
        memset(&ls, 0, sizeof ls);
        ls.light = l; ls.cap = 2; ls.count = 2; ls.rgb_log2 = -4;
        for (i = 0; i < 16 * 4 * 3; i++) px[i] = 1000 + i;
        ep_image_init(&im, px, 64, 16, 4, EP_HEMISPHERE);
        memset(&f, 0, sizeof f);
        f.lights = &ls; f.probe = &im; f.frame = 42; f.time_us = 1234567; f.text = text; f.text_cap = sizeof scratch.http.text;
        for (k = 0; k < 4; k++) {
            char req[64], *body;
            size_t hl;
            unsigned long cl = 0;
            join(req, "GET ", paths[k], " HTTP/1.1\r\nHost: x\r\n\r\n");
            CHECK_EQ(ep_http_parse(&r, (const uint8_t *)req, strlen(req)), EP_OK);
            b.buf = out; b.cap = sizeof scratch.http.out - 1; b.len = 0;
            CHECK_EQ(ep_http_data(&r, &f, 1, ep_buf_write, &b), EP_OK);
            out[b.len] = 0;
            body = strstr((char *)out, "\r\n\r\n");
            CHECK(body != NULL);
            if (!body) continue;
            hl = (size_t)(body + 4 - (char *)out);
            CHECK(strncmp((char *)out, "HTTP/1.1 200 OK\r\n", 17) == 0);
            CHECK(strstr((char *)out, "X-Frame-Id: 42\r\n") != NULL && strstr((char *)out, "X-Capture-Time-Us: 1234567\r\n") != NULL);
            { const char *p = strstr((char *)out, "Content-Length: "); CHECK(p != NULL); if (p) cl = undec(p + 16); }
            CHECK_EQ(cl, b.len - hl);
            if (k == 0) CHECK(strstr(body, "\"frame\":42,\"time_us\":1234567,") != NULL);
            if (k == 1) CHECK(strncmp(body + 4, "x,y,z,r,g,b\n", 12) == 0 && !strchr(body + 4, '#')); /* plain CSV: the header first */
            if (k == 2) { CHECK(!memcmp(body + 4, "EPL1\x2a\0\0\0", 8)); CHECK_EQ(b.len - hl, 24 + 2 * 24); }
            if (k == 3) {
                ep_image back;
                ep_image_init(&back, scratch.http.back, 64, 1, 1, EP_SPHERE);
                CHECK(strstr(body, "FRAME=42\nTIME_US=1234567\n") != NULL);
                CHECK_EQ(ep_hdr_read((const uint8_t *)body + 4, b.len - hl, &back, NULL), EP_OK);
                CHECK(back.w == 16 && back.h == 4 && back.layout == EP_HEMISPHERE);
            }
            join(req, "HEAD ", paths[k], " HTTP/1.1\r\nHost: x\r\n\r\n");
            CHECK_EQ(ep_http_parse(&r, (const uint8_t *)req, strlen(req)), EP_OK);
            b.len = 0;
            CHECK_EQ(ep_http_data(&r, &f, 1, ep_buf_write, &b), EP_OK);
            CHECK_EQ(b.len, hl); /* the same head, no body */
        }
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)"GET /q2tree.bin HTTP/1.0\r\n\r\n", 28), EP_OK);
        b.len = 0;
        CHECK_EQ(ep_http_data(&r, &f, 0, ep_buf_write, &b), EP_OK);
        CHECK(strncmp((char *)out, "HTTP/1.1 404 Not Found\r\n", 24) == 0);
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)"GET /other HTTP/1.0\r\n\r\n", 23), EP_OK);
        b.len = 0;
        CHECK_EQ(ep_http_data(&r, &f, 0, ep_buf_write, &b), EP_E_EMPTY);
        CHECK_EQ(b.len, 0);
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)"POST /lights.json HTTP/1.0\r\n\r\n", 30), EP_OK);
        CHECK_EQ(ep_http_data(&r, &f, 0, ep_buf_write, &b), EP_OK);
        CHECK(strncmp((char *)out, "HTTP/1.1 405 Method Not Allowed\r\n", 33) == 0 && strstr((char *)out, "Allow: GET, HEAD, POST, OPTIONS\r\n"));
        f.lights = NULL;
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)"GET /lights.csv HTTP/1.0\r\n\r\n", 28), EP_OK);
        b.len = 0;
        CHECK_EQ(ep_http_data(&r, &f, 0, ep_buf_write, &b), EP_OK);
        CHECK(strncmp((char *)out, "HTTP/1.1 503 Service Unavailable\r\n", 34) == 0);
        b.cap = 40; b.len = 0; /* a sink that fills up: its error comes back, not a partial success */
        f.lights = &ls;
        CHECK_EQ(ep_http_data(&r, &f, 0, ep_buf_write, &b), EP_E_SPACE);
    }
    TEST("HTTP: bodies from the frame's cache are the bytes streamed, each encoded once a frame; a new frame encodes again; too big streams") {
        uint8_t *out = scratch.http.out, *again = scratch.http.big, *room = scratch.http.big + 4096;
        char *text = scratch.http.text;
        uint32_t *px = scratch.http.px;
        ep_light l[2] = {{{0, 0, 1 << 30}, {100, 200, 300}}, {{1 << 30, 0, 0}, {5, 5, 5}}};
        static const char *const paths[] = {"/lights.json", "/lights.csv", "/lights.bin", "/probe.hdr"};
        ep_lightset ls;
        ep_image im;
        ep_http_frame f;
        ep_http_cache cache;
        ep_http_req r;
        ep_buf b, b2;
        unsigned k, i, round;
        memset(&ls, 0, sizeof ls);
        ls.light = l; ls.cap = 2; ls.count = 2; ls.rgb_log2 = -4;
        for (i = 0; i < 16 * 4 * 3; i++) px[i] = 3000 + 7 * i;
        ep_image_init(&im, px, 64, 16, 4, EP_HEMISPHERE);
        memset(&f, 0, sizeof f);
        memset(&cache, 0, sizeof cache);
        cache.buf = room; cache.cap = 2048;
        f.lights = &ls; f.probe = &im; f.frame = 7; f.time_us = 99; f.text = text; f.text_cap = sizeof scratch.http.text;
        for (round = 0; round < 3; round++) { /* the frame, the frame again, then the next frame */
            if (round == 2) f.frame = 8;
            for (k = 0; k < 4; k++) {
                char req[64];
                join(req, "GET ", paths[k], " HTTP/1.1\r\nHost: x\r\n\r\n");
                CHECK_EQ(ep_http_parse(&r, (const uint8_t *)req, strlen(req)), EP_OK);
                f.cache = NULL; /* streamed */
                b.buf = out; b.cap = sizeof scratch.http.out; b.len = 0;
                CHECK_EQ(ep_http_data(&r, &f, 1, ep_buf_write, &b), EP_OK);
                f.cache = &cache;
                b2.buf = again; b2.cap = 4096; b2.len = 0;
                CHECK_EQ(ep_http_data(&r, &f, 1, ep_buf_write, &b2), EP_OK);
                CHECK(b.len == b2.len && !memcmp(out, again, b.len));
            }
            CHECK_EQ(cache.encoded, round < 2 ? 4u : 8u); /* once a body a frame */
            CHECK_EQ(cache.served, 4 * (round + 1));
        }
        cache.cap = 64; cache.have = 0; cache.frame = 0; /* too small for the probe: streamed, the same bytes */
        CHECK_EQ(ep_http_parse(&r, (const uint8_t *)"GET /probe.hdr HTTP/1.1\r\nHost: x\r\n\r\n", 41), EP_OK);
        f.cache = NULL; b.len = 0;
        CHECK_EQ(ep_http_data(&r, &f, 1, ep_buf_write, &b), EP_OK);
        f.cache = &cache; b2.len = 0;
        CHECK_EQ(ep_http_data(&r, &f, 1, ep_buf_write, &b2), EP_OK);
        CHECK(b.len == b2.len && !memcmp(out, again, b.len));
        CHECK_EQ(cache.served, 12u);
    }
}

int main(int argc, char **argv)
{
    int golden = argc > 1 && strcmp(argv[1], "--golden") == 0;
    test_errors();
    test_sizes();
    test_fixed();
    test_healpix();
    test_hdr();
    test_hdr_errors();
    test_resample();
    test_pharr();
    test_embedded_probe();
    test_q2tree();
    test_q2compact();
    test_q2merge();
    test_q2dyn();
    test_q2auto();
    test_q2_random();
    test_hemigon();
    test_filters();
    test_live();
    test_live_sources();
    test_http();
#ifndef EP_NO_CAPTURE
    test_capture_stream(&hashes[4]);
#endif
    if (golden) { /* the header the ARM builds compare against */
        printf("#define EP_GOLDEN_PIXELS 0x%08lxu\n#define EP_GOLDEN_LIGHTS 0x%08lxu\n#define EP_GOLDEN_PROBE 0x%08lxu\n#define EP_GOLDEN_Q2 0x%08lxu\n#define EP_GOLDEN_CAPTURE 0x%08lxu\n",
               (unsigned long)hashes[0], (unsigned long)hashes[1], (unsigned long)hashes[2], (unsigned long)hashes[3], (unsigned long)hashes[4]);
        return check_failed ? 1 : 0;
    }
    return check_summary("unit");
}
