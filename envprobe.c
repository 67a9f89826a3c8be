/* SPDX-License-Identifier: MIT */
/* envprobe — the core. Integer arithmetic only, no malloc, no I/O.
 * Formats and ownership are documented in envprobe.h; this file explains how.
 *
 * Sections:
 *   1. Errors, the version and the configuration
 *   2. Fixed-point helpers: bit lengths, 96-bit products, saturation
 *   3. Trigonometry, directions and the Halton sequence
 *   4. Images, luminance and row solid angles
 *   5. Resampling between equirectangular layouts
 *   6. Radiance .hdr reader
 *   7. Radiance .hdr writer
 *   8. Numbers as text, and light output
 *   9. The Pharr sampler
 *  10. The Hemigon sampler
 *  11. HEALPix
 *  12. Maps of light on the HEALPix grid
 *  13. The Q2-Tree, and an automatic light count
 *  14. The compact tree
 *  15. The Q2-Tree for live sequences
 *  16. Temporal filters
 *  17. Several cameras: merging Q2-Trees and PDF samples
 *  18. Capture: lenses, the remap table, and HDR fusion at remap
 *  19. The HTTP/1.1 responder, and a response parser for clients
 */
#include "envprobe.h"

#include <string.h>

/* ===================================================================== */
/* 1. Errors, the version and the configuration                           */
/* ===================================================================== */

static const char *const ep_err_text[EP_E__COUNT] = {
    "ok",
    "invalid argument",
    "bad signature (not a Radiance file, or not a compact tree)",
    "malformed header",
    "unsupported variant",
    "header line too long",
    "bad image size",
    "beyond a compiled-in limit (EP_MAX_*)",
    "input truncated",
    "bad RLE run",
    "buffer too small",
    "the map holds no light",
    "incomplete input, feed more",
    "the core was built with other EP_* options than its caller: set them alike in both",
};

const char *ep_strerror(ep_err e)
{
    if ((unsigned)e >= (unsigned)EP_E__COUNT) return "unknown error";
    return ep_err_text[e];
}

uint32_t ep_version(void) { return (uint32_t)EP_VERSION; }

uint32_t ep_config_id(void) { return EP_CONFIG_ID; }

/* ===================================================================== */
/* 2. Fixed-point helpers                                                 */
/* ===================================================================== */

/* Number of significant bits: 0 for 0, 64 for values with bit 63 set. */
static unsigned bitlen64(uint64_t x)
{
#if defined(__GNUC__)
    return x ? 64u - (unsigned)__builtin_clzll(x) : 0; /* one instruction (or two) where the core has CLZ */
#else
    unsigned n = 0; /* halving: six steps, not one a bit */
    if (x >> 32) { x >>= 32; n += 32; }
    if (x >> 16) { x >>= 16; n += 16; }
    if (x >> 8) { x >>= 8; n += 8; }
    if (x >> 4) { x >>= 4; n += 4; }
    if (x >> 2) { x >>= 2; n += 2; }
    if (x >> 1) { x >>= 1; n += 1; }
    return n + (unsigned)x;
#endif
}

static uint32_t sat_u32(uint64_t x) { return x > 0xFFFFFFFFu ? 0xFFFFFFFFu : (uint32_t)x; }


/* A 96-bit unsigned value: hi holds bits 64..95. */
typedef struct { uint32_t hi; uint64_t lo; } u96;

static u96 mul_u64_u32(uint64_t a, uint32_t b)
{
    uint64_t lo = (a & 0xFFFFFFFFu) * b;   /* < 2^64 */
    uint64_t mid = (a >> 32) * b;          /* < 2^64 */
    u96 r;
    r.lo = lo + (mid << 32);
    r.hi = (uint32_t)((mid >> 32) + (r.lo < lo ? 1u : 0u));
    return r;
}

/* (a * b) >> s for s in 0..95, saturated to 64 bits. */
static inline uint64_t mulshr_u64(uint64_t a, uint32_t b, unsigned s)
{
    u96 p;
    if (!(a >> 32)) return s >= 64 ? 0 : ((a * b) >> s); /* the product fits 64 bits */
    p = mul_u64_u32(a, b);
    uint64_t hi = p.hi, lo = p.lo;
    if (s >= 64) return hi >> (s - 64);
    if (s == 0) return hi ? UINT64_MAX : lo;
    if ((hi >> s) != 0) return UINT64_MAX;
    return (hi << (64 - s)) | (lo >> s);
}

/* Shifts x right by s with round-half-up (s may be 0..63). */
static uint64_t shr_round(uint64_t x, unsigned s)
{
    if (s == 0) return x;
    if (s >= 64) return 0;
    return (x >> s) + ((x >> (s - 1)) & 1u);
}

/* a * b / d as a mantissa of at most `bits` bits and a binary exponent:
 * result * 2^*exp2 ≈ a * b / d, with about min(bits, 64 - bitlen(d)) good bits. */
static uint32_t muldiv_norm(uint64_t a, uint32_t b, uint64_t d, unsigned bits, int *exp2)
{
    u96 p = mul_u64_u32(a, b);
    uint64_t top;
    int e = 0;
    unsigned len;
    if (d == 0 || (p.hi == 0 && p.lo == 0)) { *exp2 = 0; return 0; }
    /* take the top 64 bits of the product, left-aligned, so the quotient keeps its precision */
    if (p.hi) {
        unsigned sh = 32u - bitlen64(p.hi); /* the left shift that puts bit 95 on top */
        uint64_t hi = (uint64_t)p.hi << sh | (sh ? p.lo >> (64 - sh) : 0);
        uint64_t lo = p.lo << sh;
        top = hi << 32 | lo >> 32;
        e = 32 - (int)sh;
    } else {
        unsigned sh = 64u - bitlen64(p.lo);
        top = p.lo << sh;
        e = -(int)sh;
    }
    top /= d;
    len = bitlen64(top);
    if (len > bits) {
        unsigned s = len - bits;
        top = shr_round(top, s);
        e += (int)s;
        if (bitlen64(top) > bits) { top >>= 1; e++; }
    }
    *exp2 = e;
    return (uint32_t)top;
}

static uint64_t mag_i64(int64_t v) { return v < 0 ? 0 - (uint64_t)v : (uint64_t)v; }
static int64_t signed_i64(int neg, uint64_t m) { if (m > (uint64_t)INT64_MAX) m = (uint64_t)INT64_MAX; return neg ? -(int64_t)m : (int64_t)m; }

/* b · a / d, rounded down and saturated; a and d keep their 32 leading bits (a ≤ d in use,
 * so the result is at most b and keeps 32 good bits). */
static uint64_t muldiv_frac(uint64_t b, uint64_t a, uint64_t d)
{
    unsigned len = bitlen64(a > d ? a : d), sh = len > 32 ? len - 32 : 0;
    u96 p;
    uint64_t q_hi, q_mid, q_lo, r;
    if (a == d) return b;
    a >>= sh; d >>= sh;
    if (!d) return a ? UINT64_MAX : 0;
    p = mul_u64_u32(b, (uint32_t)a);
    /* long division of the 96-bit product by a 32-bit divisor, 32 bits at a time */
    q_hi = p.hi / d; r = p.hi % d;
    q_mid = ((r << 32) | (p.lo >> 32)) / d; r = ((r << 32) | (p.lo >> 32)) % d;
    q_lo = ((r << 32) | (p.lo & 0xFFFFFFFFu)) / d;
    return q_hi ? UINT64_MAX : q_mid << 32 | q_lo;
}

/* ===================================================================== */
/* 3. Trigonometry, directions and the Halton sequence                    */
/* ===================================================================== */

#define Q30_ONE (1 << 30)
#define PI_Q30 3373259426u /* π · 2^30, rounded */

/* Taylor series in Horner form, in Q2.30, for |x| ≤ π/4 (x in radians, Q2.30).
 * The first omitted terms are below 1e-11, so rounding (≤ 1 LSB a step) dominates. */
static int32_t poly_sin(int64_t x)
{
    int64_t x2 = (x * x + (1 << 29)) >> 30;
    static const int div[] = {182, 156, 110, 72, 42, 20, 6};
    int64_t t = Q30_ONE;
    unsigned i;
    for (i = 0; i < sizeof div / sizeof div[0]; i++)
        t = Q30_ONE - ((x2 * t + (1 << 29)) >> 30) / div[i];
    return (int32_t)((x * t + (1 << 29)) >> 30);
}

static int32_t poly_cos(int64_t x)
{
    int64_t x2 = (x * x + (1 << 29)) >> 30;
    static const int div[] = {210, 182, 132, 90, 56, 30, 12, 2};
    int64_t t = Q30_ONE;
    unsigned i;
    for (i = 0; i < sizeof div / sizeof div[0]; i++)
        t = Q30_ONE - ((x2 * t + (1 << 29)) >> 30) / div[i];
    return (int32_t)t;
}

/* Binary angle r (0..2^29, i.e. 0..π/4) to radians in Q2.30. */
/* A binary angle in radians, Q2.30 held in 64 bits (any angle: the product stays below 2^64). */
static int64_t angle_rad_q30(uint32_t r) { return (int64_t)(((uint64_t)r * PI_Q30 + (1u << 30)) >> 31); }

/* sin of r in [0, 2^30] (a quarter turn), folding the upper octant onto cos. */
static int32_t quarter_sin(uint32_t r)
{
    if (r <= (1u << 29)) return poly_sin(angle_rad_q30(r));
    return poly_cos(angle_rad_q30((1u << 30) - r));
}

int32_t ep_sin_q30(uint32_t a)
{
    uint32_t r = a & 0x3FFFFFFFu;
    switch (a >> 30) {
    case 0: return quarter_sin(r);
    case 1: return quarter_sin((1u << 30) - r);
    case 2: return -quarter_sin(r);
    default: return -quarter_sin((1u << 30) - r);
    }
}

int32_t ep_cos_q30(uint32_t a) { return ep_sin_q30(a + (1u << 30)); }

static int32_t mul_q30(int32_t a, int32_t b) { return (int32_t)(((int64_t)a * b + (1 << 29)) >> 30); }

void ep_dir_q30(uint32_t theta, uint32_t phi, int32_t d[3])
{
    int32_t st = ep_sin_q30(theta);
    d[0] = mul_q30(st, ep_cos_q30(phi));
    d[1] = mul_q30(st, ep_sin_q30(phi));
    d[2] = ep_cos_q30(theta);
}

/* atan(2^-i) as binary angles, for CORDIC */
static const uint32_t atan_tab[31] = {
    536870912u, 316933406u, 167458907u, 85004756u, 42667331u, 21354465u, 10679838u, 5340245u, 2670163u,
    1335087u, 667544u, 333772u, 166886u, 83443u, 41722u, 20861u, 10430u, 5215u, 2608u, 1304u, 652u,
    326u, 163u, 81u, 41u, 20u, 10u, 5u, 3u, 1u, 1u};

uint32_t ep_atan2(int32_t y, int32_t x)
{
    /* CORDIC vectoring: rotate (x, y) onto the +x axis by ±atan(2^-i), summing the angles.
       Inputs are scaled up to 2^61 first, so the shifts lose nothing that matters. */
    int64_t X = x, Y = y, t;
    uint32_t ang = 0;
    unsigned i, len;
    uint64_t m;
    if (!x && !y) return 0;
    if (X < 0) { X = -X; Y = -Y; ang = 1u << 31; } /* atan2(y, x) = π + atan2(−y, −x) */
    m = (uint64_t)(X > (Y < 0 ? -Y : Y) ? X : (Y < 0 ? -Y : Y));
    len = bitlen64(m);
    if (len < 60) { X <<= 60 - len; Y *= (int64_t)1 << (60 - len); }
    for (i = 0; i < 31; i++) {
        if (Y > 0) { t = X + (Y >> i); Y -= X >> i; X = t; ang += atan_tab[i]; }
        else if (Y < 0) { t = X - (Y >> i); Y += X >> i; X = t; ang -= atan_tab[i]; }
    }
    return ang;
}

uint32_t ep_isqrt64(uint64_t x)
{
    uint64_t r = 0, bit = 1ull << 62;
    while (bit > x) bit >>= 2;
    while (bit) {
        if (x >= r + bit) { x -= r + bit; r = (r >> 1) + bit; }
        else r >>= 1;
        bit >>= 2;
    }
    return (uint32_t)r;
}

/* v scaled to unit length in Q2.30; 0 (d untouched) when v is zero. */
static int vec_normalize(const int64_t v[3], int32_t d[3])
{
    uint64_t big = 0;
    unsigned c, bl;
    int64_t a[3];
    uint32_t n;
    for (c = 0; c < 3; c++) { /* magnitudes in unsigned arithmetic: −INT64_MIN does not exist */
        uint64_t m = v[c] < 0 ? 0 - (uint64_t)v[c] : (uint64_t)v[c];
        if (m > big) big = m;
    }
    if (!big) return 0;
    /* scale to 30 bits, then divide by the length; small vectors are scaled up, or the length keeps few bits */
    bl = bitlen64(big);
    for (c = 0; c < 3; c++) a[c] = bl > 30 ? v[c] / ((int64_t)1 << (bl - 30)) : v[c] * ((int64_t)1 << (30 - bl));
    n = ep_isqrt64((uint64_t)(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]));
    if (!n) return 0;
    for (c = 0; c < 3; c++) d[c] = (int32_t)(a[c] * Q30_ONE / n);
    return 1;
}

uint32_t ep_halton_q32(uint32_t i, unsigned base)
{
    if (base == 2) { /* the radical inverse in base 2 is a bit reversal */
        i = (i << 16) | (i >> 16);
        i = ((i & 0x00FF00FFu) << 8) | ((i >> 8) & 0x00FF00FFu);
        i = ((i & 0x0F0F0F0Fu) << 4) | ((i >> 4) & 0x0F0F0F0Fu);
        i = ((i & 0x33333333u) << 2) | ((i >> 2) & 0x33333333u);
        i = ((i & 0x55555555u) << 1) | ((i >> 1) & 0x55555555u);
        return i;
    }
    if (base == 3) { /* exact: digits reversed into num / 3^k, then scaled to 2^32 */
        uint64_t num = 0, den = 1;
        while (i) { num = num * 3 + i % 3; den *= 3; i /= 3; }
        /* num / den · 2^32 by two 16-bit steps of long division, as num < den < 3^21 < 2^34 */
        {
            uint64_t q1 = (num << 16) / den, r1 = (num << 16) % den;
            return (uint32_t)((q1 << 16) + (r1 << 16) / den);
        }
    }
    return 0;
}

/* ===================================================================== */
/* 4. Images, luminance and row solid angles                             */
/* ===================================================================== */

ep_err ep_image_init(ep_image *im, uint32_t *px, size_t cap_px, uint16_t w, uint16_t h, uint8_t layout)
{
    if (!im || !px || layout > EP_HEMISPHERE) return EP_E_ARG;
    if (w == 0 || h == 0) return EP_E_SIZE;
    if (w > EP_MAX_WIDTH || h > EP_MAX_HEIGHT) return EP_E_RANGE;
    if ((size_t)w * h > cap_px) return EP_E_SPACE;
    im->px = px;
    im->cap_px = cap_px;
    im->w = w;
    im->h = h;
    im->scale_log2 = 0;
    im->layout = layout;
    memset(px, 0, (size_t)w * h * 3 * sizeof *px);
    return EP_OK;
}

#define Y_R 3566836u  /* 0.2126 · 2^24 */
#define Y_G 11999065u /* 0.7152 · 2^24 */
#define Y_B 1211315u  /* 0.0722 · 2^24; the three sum to 2^24 exactly */

/* Luminance times 2^24, exact (< 2^56). */
static uint64_t luma3_q24(uint32_t r, uint32_t g, uint32_t b) { return Y_R * (uint64_t)r + Y_G * (uint64_t)g + Y_B * (uint64_t)b; }
static uint64_t luma_q24(const uint32_t *rgb) { return luma3_q24(rgb[0], rgb[1], rgb[2]); }

uint32_t ep_luminance(const uint32_t rgb[3]) { return (uint32_t)((luma_q24(rgb) + 0x800000u) >> 24); }

/* Luminance with 8 fraction bits (< 2^40), for sums that must stay exact on dim maps. */
static uint64_t luma_q8(const uint32_t *rgb) { return (luma_q24(rgb) + 0x8000u) >> 16; }

/* Binary angle of the row boundary v of an h-row map: θmax · v / h. */
static uint32_t row_edge(uint32_t v, uint32_t h, uint8_t layout)
{
    uint64_t span = layout == EP_HEMISPHERE ? (1u << 30) : (1u << 31);
    return (uint32_t)(span * v / h);
}

/* (cos a − cos b) / 2 = sin((a+b)/2) · sin((b−a)/2), in Q1.31: a product of sines keeps
 * the relative precision of thin rows near the poles, where the cosines nearly cancel. */
static uint32_t band_share_q31(uint32_t a, uint32_t b)
{
    uint32_t mid = (uint32_t)(((uint64_t)a + b) >> 1);
    uint32_t half = (b - a) >> 1;
    int64_t p = (int64_t)ep_sin_q30(mid) * ep_sin_q30(half);
    return p <= 0 ? 0 : (uint32_t)((p + (1 << 28)) >> 29);
}

uint32_t ep_row_share_q31(uint16_t v, uint16_t h, uint8_t layout)
{
    if (h == 0 || v >= h) return 0;
    return band_share_q31(row_edge(v, h, layout), row_edge(v + 1u, h, layout));
}

/* ===================================================================== */
/* 5. Resampling between equirectangular layouts                          */
/* ===================================================================== */
/* Both grids are separable in θ and φ, so the overlap of two pixels is the product
 * of a column overlap (a length in φ) and a row overlap (a band of solid angle).
 * Columns are measured in units of 1/(ws·wd) turn, where every boundary of both grids
 * is an integer and overlaps are exact; rows in Q1.31 band shares. Each destination
 * pixel is the overlap-weighted mean of its sources, normalised by the sum of the very
 * weights it used, so the mean of a constant map is that constant. */
ep_err ep_resample(const ep_image *src, ep_image *dst)
{
    uint32_t ws, hs, wd, hd, vd, ud;
    if (!src || !dst || !src->px || !dst->px || src->layout > EP_HEMISPHERE || dst->layout > EP_HEMISPHERE)
        return EP_E_ARG;
    ws = src->w; hs = src->h; wd = dst->w; hd = dst->h;
    if (!ws || !hs || !wd || !hd) return EP_E_SIZE;
    if (ws > EP_MAX_WIDTH || hs > EP_MAX_HEIGHT || wd > EP_MAX_WIDTH || hd > EP_MAX_HEIGHT) return EP_E_RANGE;
    if ((size_t)wd * hd > dst->cap_px || (size_t)ws * hs > src->cap_px) return EP_E_SPACE;
    if (src->px == dst->px) return EP_E_ARG;
    dst->scale_log2 = src->scale_log2;
    for (vd = 0; vd < hd; vd++) {
        uint32_t a = row_edge(vd, hd, dst->layout), b = row_edge(vd + 1, hd, dst->layout);
        uint32_t vs0, vs1, vs;
        /* the source rows that can overlap [a, b): v/hs·span_s within it */
        uint64_t span_s = src->layout == EP_HEMISPHERE ? (1u << 30) : (1u << 31);
        vs0 = (uint32_t)((uint64_t)a * hs / span_s);
        vs1 = (uint32_t)(((uint64_t)b * hs + span_s - 1) / span_s);
        if (vs1 > hs) vs1 = hs;
        for (ud = 0; ud < wd; ud++) {
            uint64_t acc[3] = {0, 0, 0}, wsum = 0;
            uint32_t *out = dst->px + ((size_t)vd * wd + ud) * 3;
            /* source columns overlapping [ud·ws, (ud+1)·ws) in units of 1/(ws·wd) turn */
            uint32_t us0 = (uint32_t)((uint64_t)ud * ws / wd);
            uint32_t us1 = (uint32_t)(((uint64_t)(ud + 1) * ws + wd - 1) / wd);
            for (vs = vs0; vs < vs1; vs++) {
                uint32_t sa = row_edge(vs, hs, src->layout), sb = row_edge(vs + 1, hs, src->layout);
                uint32_t lo = sa > a ? sa : a, hi = sb < b ? sb : b;
                uint32_t ovl, us;
                uint64_t row[3] = {0, 0, 0};
                if (hi <= lo) continue;
                ovl = band_share_q31(lo, hi);
                if (!ovl) continue;
                for (us = us0; us < us1; us++) {
                    uint64_t c0 = (uint64_t)us * wd, c1 = c0 + wd; /* source column */
                    uint64_t d0 = (uint64_t)ud * ws, d1 = d0 + ws; /* destination column */
                    const uint32_t *p = src->px + ((size_t)vs * ws + us) * 3;
                    uint64_t len;
                    if (c1 <= d0 || c0 >= d1) continue;
                    len = (c1 < d1 ? c1 : d1) - (c0 > d0 ? c0 : d0);
                    row[0] += p[0] * len; row[1] += p[1] * len; row[2] += p[2] * len; /* ≤ 2^32·ws */
                }
                /* the row's column mean (≤ 2^32) times its band (≤ 2^31): a sum ≤ 2^63 */
                acc[0] += (row[0] + ws / 2) / ws * ovl;
                acc[1] += (row[1] + ws / 2) / ws * ovl;
                acc[2] += (row[2] + ws / 2) / ws * ovl;
                wsum += ovl;
            }
            if (wsum) {
                out[0] = sat_u32((acc[0] + wsum / 2) / wsum);
                out[1] = sat_u32((acc[1] + wsum / 2) / wsum);
                out[2] = sat_u32((acc[2] + wsum / 2) / wsum);
            } else {
                out[0] = out[1] = out[2] = 0;
            }
        }
    }
    return EP_OK;
}

/* ===================================================================== */
/* 6. Radiance .hdr reader                                                */
/* ===================================================================== */
/* A file is a text header ending in an empty line, a resolution line, then h
 * scanlines of w RGBE pixels (value = mantissa · 2^(E−136), E = 0 meaning zero).
 * A scanline is flat (4 bytes a pixel, where a pixel 1,1,1,n repeats the previous
 * one: old-style RLE), or new-style RLE: 2, 2, w>>8, w&255, then each of the four
 * channels in runs (count > 128: count−128 copies of one byte) and literals
 * (count 1..128 bytes). Every byte is read through the cursor below. */

typedef struct {
    const uint8_t *buf;
    size_t len, pos;
    const char *why;
} ep_cur;

static ep_err cur_fail(ep_cur *c, ep_err e, const char *why)
{
    c->why = why;
    return e;
}

static int cur_avail(const ep_cur *c, size_t n) { return c->len - c->pos >= n; }

/* One header line (without its '\n') as [*line, *line + *n). */
static ep_err cur_line(ep_cur *c, const uint8_t **line, size_t *n)
{
    size_t i = c->pos, end = c->len;
    if (end - i > (size_t)EP_MAX_HDR_LINE + 1) end = i + EP_MAX_HDR_LINE + 1;
    while (i < end && c->buf[i] != '\n') i++;
    if (i == end) {
        if (end < c->len || i - c->pos > EP_MAX_HDR_LINE)
            return cur_fail(c, EP_E_LINE, "a header line is longer than EP_MAX_HDR_LINE");
        return cur_fail(c, EP_E_TRUNCATED, "the file ends inside the header");
    }
    *line = c->buf + c->pos;
    *n = i - c->pos;
    c->pos = i + 1;
    return EP_OK;
}

static int line_is(const uint8_t *line, size_t n, const char *s)
{
    size_t k = strlen(s);
    if (n && line[n - 1] == '\r') n--; /* tolerate CRLF headers written on Windows */
    return n == k && memcmp(line, s, k) == 0;
}

static int line_starts(const uint8_t *line, size_t n, const char *s)
{
    size_t k = strlen(s);
    return n >= k && memcmp(line, s, k) == 0;
}

/* A normalised binary number: m * 2^e with bit 31 of m set (m = 0 for zero). */
typedef struct { uint32_t m; int e; } ep_bfloat;

static ep_bfloat bf_norm(uint64_t m, int e)
{
    ep_bfloat r;
    unsigned len = bitlen64(m);
    if (!m) { r.m = 0; r.e = 0; return r; }
    if (len > 32) { m = shr_round(m, len - 32); e += (int)(len - 32); if (m >> 32) { m >>= 1; e++; } }
    else { m <<= 32 - len; e -= (int)(32 - len); }
    r.m = (uint32_t)m; r.e = e;
    return r;
}

static ep_bfloat bf_mul(ep_bfloat a, ep_bfloat b) { return bf_norm((uint64_t)a.m * b.m, a.e + b.e); }

/* A decimal such as "1", "0.5", ".25" or "1.5e-3" (surrounding blanks allowed) into
 * a binary number, without floating point: the digits as an integer, then ten
 * multiplied or divided in at 64-bit precision. 0 when the text is not a number. */
static int parse_decimal(const uint8_t *s, size_t n, ep_bfloat *out)
{
    size_t i = 0;
    uint64_t digits = 0;
    int dexp = 0, any = 0, esign = 1, eval = 0, e2 = 0;
    while (i < n && (s[i] == ' ' || s[i] == '\t')) i++;
    if (i < n && s[i] == '+') i++;
    for (; i < n && s[i] >= '0' && s[i] <= '9'; i++, any = 1) {
        if (digits < 1000000000000000000ull) digits = digits * 10 + (s[i] - '0');
        else dexp++;
    }
    if (i < n && s[i] == '.') {
        for (i++; i < n && s[i] >= '0' && s[i] <= '9'; i++, any = 1)
            if (digits < 1000000000000000000ull) { digits = digits * 10 + (s[i] - '0'); dexp--; }
    }
    if (!any) return 0;
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        int edig = 0;
        i++;
        if (i < n && (s[i] == '+' || s[i] == '-')) { esign = s[i] == '-' ? -1 : 1; i++; }
        for (; i < n && s[i] >= '0' && s[i] <= '9'; i++, edig = 1)
            if (eval < 1000) eval = eval * 10 + (s[i] - '0');
        if (!edig) return 0;
    }
    while (i < n && (s[i] == ' ' || s[i] == '\t' || s[i] == '\r')) i++;
    if (i != n) return 0;
    dexp += esign * eval;
    if (!digits) { out->m = 0; out->e = 0; return 1; }
    if (dexp > 60 || dexp < -80) return 0;
    {
        uint64_t m = digits << (64 - bitlen64(digits)); /* left-aligned: bit 63 set */
        e2 = -(int)(64 - bitlen64(digits));
        for (; dexp > 0; dexp--) { /* m·10 = m·(10/16)·16 */
            m = mulshr_u64(m, 0xA0000000u, 32);
            e2 += 4;
            while (!(m >> 63)) { m <<= 1; e2--; }
        }
        for (; dexp < 0; dexp++) {
            m /= 10;
            while (!(m >> 63)) { m <<= 1; e2--; }
        }
        *out = bf_norm(m, e2);
    }
    return 1;
}

static ep_err parse_header(ep_cur *c, ep_hdr_info *info, ep_bfloat *exposure, uint8_t *layout)
{
    const uint8_t *line;
    size_t n;
    int have_format = 0, told = 0; /* told: an ENVPROBE= line gave the layout */
    ep_err e;
    exposure->m = 1u << 31; exposure->e = -31; /* 1.0 */
    *layout = EP_SPHERE;
    if ((e = cur_line(c, &line, &n)) != EP_OK) {
        if (e == EP_E_TRUNCATED && c->len < 2) return cur_fail(c, EP_E_SIGNATURE, "the file is empty or too short");
        if (!(c->len >= 2 && c->buf[0] == '#' && c->buf[1] == '?')) return cur_fail(c, EP_E_SIGNATURE, "the first line is not #?RADIANCE or #?RGBE");
        return e;
    }
    if (!line_is(line, n, "#?RADIANCE") && !line_is(line, n, "#?RGBE"))
        return cur_fail(c, EP_E_SIGNATURE, "the first line is not #?RADIANCE or #?RGBE");
    for (;;) {
        if ((e = cur_line(c, &line, &n)) != EP_OK) return e;
        if (n == 0 || (n == 1 && line[0] == '\r')) break; /* the empty line ends the header */
        if (line_starts(line, n, "FORMAT=")) {
            if (line_is(line, n, "FORMAT=32-bit_rle_rgbe")) have_format = 1;
            else if (line_is(line, n, "FORMAT=32-bit_rle_xyze"))
                return cur_fail(c, EP_E_UNSUPPORTED, "FORMAT=32-bit_rle_xyze holds CIE XYZ, not RGB; convert it to RGBE first");
            else return cur_fail(c, EP_E_UNSUPPORTED, "unknown FORMAT= (only 32-bit_rle_rgbe is read)");
        } else if (line_starts(line, n, "EXPOSURE=")) {
            ep_bfloat x;
            if (!parse_decimal(line + 9, n - 9, &x) || x.m == 0)
                return cur_fail(c, EP_E_FORMAT, "EXPOSURE= is not a positive number within 1e-80..1e60");
            *exposure = bf_mul(*exposure, x); /* several EXPOSURE lines multiply */
            if (exposure->e > 200 || exposure->e < -300) return cur_fail(c, EP_E_FORMAT, "EXPOSURE= product out of range");
        } else if (line_starts(line, n, "ENVPROBE=")) {
            if (line_is(line, n, "ENVPROBE=hemisphere")) *layout = EP_HEMISPHERE;
            else if (line_is(line, n, "ENVPROBE=sphere")) *layout = EP_SPHERE;
            else return cur_fail(c, EP_E_UNSUPPORTED, "unknown ENVPROBE= (it takes hemisphere or sphere)");
            told = 1;
        }
    }
    if (!have_format) return cur_fail(c, EP_E_FORMAT, "no FORMAT=32-bit_rle_rgbe line in the header");
    if ((e = cur_line(c, &line, &n)) != EP_OK) return e;
    {
        /* the resolution line: "-Y H +X W" */
        const uint8_t *axes[2];
        uint32_t val[2];
        size_t i = 0;
        int k;
        if (n && line[n - 1] == '\r') n--;
        for (k = 0; k < 2; k++) {
            uint32_t v = 0;
            int digits = 0;
            while (i < n && line[i] == ' ') i++;
            if (n - i < 2 || (line[i] != '-' && line[i] != '+') || (line[i + 1] != 'X' && line[i + 1] != 'Y'))
                return cur_fail(c, EP_E_SIZE, "the resolution line is not of the form -Y H +X W");
            axes[k] = line + i;
            i += 2;
            while (i < n && line[i] == ' ') i++;
            if (i < n && (line[i] == '-' || line[i] == '+'))
                return cur_fail(c, EP_E_SIZE, line[i] == '-' ? "a negative image size" : "a signed image size");
            for (; i < n && line[i] >= '0' && line[i] <= '9'; i++, digits++)
                if (v <= 0xFFFFFFu) v = v * 10 + (line[i] - '0'); /* larger values are out of range anyway */
            if (!digits) return cur_fail(c, EP_E_SIZE, "the resolution line has no size");
            val[k] = v;
        }
        while (i < n && line[i] == ' ') i++;
        if (i != n) return cur_fail(c, EP_E_SIZE, "trailing characters after the resolution");
        if (axes[0][1] != 'Y' || axes[1][1] != 'X')
            return cur_fail(c, EP_E_UNSUPPORTED, "column-major resolution (X before Y) is not supported; rotate the image");
        if (axes[0][0] != '-' || axes[1][0] != '+')
            return cur_fail(c, EP_E_UNSUPPORTED, "only the standard orientation -Y H +X W is read; flip the image");
        if (val[0] == 0 || val[1] == 0) return cur_fail(c, EP_E_SIZE, "a zero image size");
        if (val[0] > EP_MAX_HEIGHT || val[1] > EP_MAX_WIDTH)
            return cur_fail(c, EP_E_RANGE, "the image is larger than EP_MAX_WIDTH x EP_MAX_HEIGHT");
        info->h = (uint16_t)val[0];
        info->w = (uint16_t)val[1];
        if (!told && val[1] == 4 * val[0]) *layout = EP_HEMISPHERE; /* 4:1 is a polar probe: a sphere's map is 2:1 */
    }
    info->data_offset = c->pos;
    {
        /* exposure as Q16.16, saturated, for the caller */
        int sh = exposure->e + 16;
        uint64_t q = exposure->m;
        if (sh >= 32) info->exposure_q16 = 0xFFFFFFFFu;
        else if (sh >= 0) info->exposure_q16 = sat_u32(q << sh);
        else info->exposure_q16 = (uint32_t)shr_round(q, (unsigned)-sh);
    }
    return EP_OK;
}

static void info_reset(ep_hdr_info *info)
{
    memset(info, 0, sizeof *info);
    info->exposure_q16 = 65536;
}

ep_err ep_hdr_peek(const uint8_t *buf, size_t len, ep_hdr_info *info)
{
    ep_cur c;
    ep_hdr_info local;
    ep_bfloat x;
    uint8_t layout;
    ep_err e;
    if (!info) info = &local;
    info_reset(info);
    if (!buf && len) return EP_E_ARG;
    c.buf = buf; c.len = len; c.pos = 0; c.why = NULL;
    e = parse_header(&c, info, &x, &layout);
    if (e != EP_OK) { info->why = c.why; info->error_offset = c.pos; }
    return e;
}

/* One RGBE pixel into three words as decode_row leaves them: mantissa | exponent << 8. */
static void stash_rgbe(uint32_t *px, const uint8_t *rgbe)
{
    unsigned c;
    for (c = 0; c < 3; c++) px[c] = rgbe[c] | (uint32_t)rgbe[3] << 8;
}

/* Decodes one scanline. With px == NULL it only validates and raises *emax to the row's
 * largest exponent. With px it stores each pixel as three words, mantissa in bits 0..7
 * and exponent in bits 8..15, for the caller to convert in place. */
static ep_err decode_row(ep_cur *c, uint32_t w, uint32_t *px, uint8_t *emax, uint8_t *rle)
{
    const uint8_t *b = c->buf;
    if (w >= 8 && w <= 0x7FFF && cur_avail(c, 4) && b[c->pos] == 2 && b[c->pos + 1] == 2 && b[c->pos + 2] < 128) {
        unsigned ch;
        if (((uint32_t)b[c->pos + 2] << 8 | b[c->pos + 3]) != w)
            return cur_fail(c, EP_E_FORMAT, "an RLE scanline declares a width other than the image's");
        c->pos += 4;
        *rle = 1;
        for (ch = 0; ch < 4; ch++) {
            uint32_t u = 0;
            while (u < w) {
                uint32_t count, k;
                int run;
                if (!cur_avail(c, 1)) return cur_fail(c, EP_E_TRUNCATED, "the file ends inside an RLE scanline");
                count = b[c->pos++];
                run = count > 128;
                if (run) count -= 128;
                if (count == 0) return cur_fail(c, EP_E_RUN, "an RLE literal of length 0");
                if (count > w - u) return cur_fail(c, EP_E_RUN, "an RLE run passes the end of its row");
                if (!cur_avail(c, run ? 1 : count)) return cur_fail(c, EP_E_TRUNCATED, "the file ends inside an RLE scanline");
                for (k = 0; k < count; k++, u++) {
                    uint8_t v = b[c->pos + (run ? 0 : k)];
                    if (ch == 3) {
                        if (v > *emax) *emax = v;
                        if (px) { px[u * 3] |= (uint32_t)v << 8; px[u * 3 + 1] |= (uint32_t)v << 8; px[u * 3 + 2] |= (uint32_t)v << 8; }
                    } else if (px) {
                        px[u * 3 + ch] = v;
                    }
                }
                c->pos += run ? 1 : count;
            }
        }
        return EP_OK;
    }
    {
        uint32_t u = 0;
        unsigned rshift = 0;
        uint8_t prev[4] = {0, 0, 0, 0};
        while (u < w) {
            const uint8_t *p;
            if (!cur_avail(c, 4)) return cur_fail(c, EP_E_TRUNCATED, "the file ends inside a flat scanline");
            p = b + c->pos;
            c->pos += 4;
            if (p[0] == 1 && p[1] == 1 && p[2] == 1) { /* old-style run: repeat the previous pixel */
                uint64_t count = rshift < 24 ? (uint64_t)p[3] << rshift : UINT64_MAX;
                uint32_t k;
                if (u == 0) return cur_fail(c, EP_E_RUN, "an old-style run at the start of a row has nothing to repeat");
                if (count == 0) return cur_fail(c, EP_E_RUN, "an old-style run of length 0");
                if (count > w - u) return cur_fail(c, EP_E_RUN, "an old-style run passes the end of its row");
                for (k = 0; k < count; k++, u++)
                    if (px) stash_rgbe(px + u * 3, prev);
                rshift += 8;
                continue;
            }
            rshift = 0;
            memcpy(prev, p, 4);
            if (p[3] > *emax) *emax = p[3];
            if (px) stash_rgbe(px + u * 3, p);
            u++;
        }
    }
    return EP_OK;
}

ep_err ep_hdr_read(const uint8_t *buf, size_t len, ep_image *im, ep_hdr_info *info)
{
    ep_cur c;
    ep_hdr_info local;
    ep_bfloat expo;
    uint8_t layout, emax = 0, rle = 0;
    uint32_t v, i, minv16;
    int k;
    size_t npx;
    ep_err e;
    if (!info) info = &local;
    info_reset(info);
    if (!im || !im->px || (!buf && len)) return EP_E_ARG;
    c.buf = buf; c.len = len; c.pos = 0; c.why = NULL;
    e = parse_header(&c, info, &expo, &layout);
    if (e == EP_OK) {
        npx = (size_t)info->w * info->h;
        if (npx > im->cap_px) e = cur_fail(&c, EP_E_SPACE, "the image does not fit the caller's pixel buffer");
    }
    /* pass 1 validates every scanline and finds the largest exponent, before im is touched */
    for (v = 0; e == EP_OK && v < info->h; v++) e = decode_row(&c, info->w, NULL, &emax, &rle);
    if (e != EP_OK) { info->why = c.why; info->error_offset = c.pos; return e; }
    info->rle_rows = rle;
    /* 1/exposure = minv16 · 2^k, minv16 in [2^15, 2^16]: 2^63 / m lies in (2^31, 2^32] */
    minv16 = (uint32_t)(((1ull << 63) / expo.m + 0x8000u) >> 16);
    k = 16 - 63 - expo.e;
    /* pass 2 decodes again into im and converts in place: q = mant · minv16 · 2^(E − emax + 8),
     * which is below 2^32 for E ≤ emax, so the brightest channel lands in the top bits */
    c.pos = info->data_offset;
    for (v = 0; v < info->h; v++) {
        uint32_t *row = im->px + (size_t)v * info->w * 3;
        uint8_t dummy = 0;
        (void)decode_row(&c, info->w, row, &dummy, &rle);
        for (i = 0; i < (uint32_t)info->w * 3; i++) {
            uint32_t mant = row[i] & 0xFF, ex = (row[i] >> 8) & 0xFF;
            uint64_t q = (uint64_t)mant * minv16;
            int sh = (int)ex - (int)emax + 8;
            if (ex == 0 || mant == 0) row[i] = 0;
            else if (sh >= 0) row[i] = sat_u32(q << sh);
            else row[i] = (uint32_t)shr_round(q, (unsigned)-sh);
        }
    }
    im->w = info->w;
    im->h = info->h;
    im->layout = layout;
    im->scale_log2 = (int16_t)((int)emax - 8 - 136 + k);
    return EP_OK;
}

/* ===================================================================== */
/* 7. Radiance .hdr writer                                                */
/* ===================================================================== */

/* Output gathered into pieces of at most sizeof buf bytes, then passed to fn. */
typedef struct {
    ep_write_fn fn;
    void *ctx;
    ep_err err;
    size_t n;
    uint8_t buf[160];
} ep_out;

static void out_flush(ep_out *o)
{
    if (o->n && o->err == EP_OK) o->err = o->fn(o->ctx, o->buf, o->n);
    o->n = 0;
}

static void out_bytes(ep_out *o, const uint8_t *p, size_t n)
{
    while (n && o->err == EP_OK) {
        size_t k = sizeof o->buf - o->n;
        if (k > n) k = n;
        memcpy(o->buf + o->n, p, k);
        o->n += k; p += k; n -= k;
        if (o->n == sizeof o->buf) out_flush(o);
    }
}

static void out_str(ep_out *o, const char *s) { out_bytes(o, (const uint8_t *)s, strlen(s)); }

/* Decimal digits of v into s (no NUL); returns the count. */
static size_t utoa10(char *s, uint64_t v)
{
    char t[20];
    size_t n = 0, i;
    do { t[n++] = (char)('0' + v % 10); v /= 10; } while (v);
    for (i = 0; i < n; i++) s[i] = t[n - 1 - i];
    return n;
}

/* One pixel as RGBE, mantissas truncated as Radiance does, so that decoding a file
 * and writing it again gives the same bytes. */
static void pixel_rgbe(const uint32_t *p, int scale_log2, uint8_t out[4])
{
    uint32_t m = p[0] > p[1] ? p[0] : p[1];
    int b, ex, sh;
    unsigned ch;
    if (p[2] > m) m = p[2];
    if (m == 0) { out[0] = out[1] = out[2] = out[3] = 0; return; }
    b = (int)bitlen64(m);
    ex = b + scale_log2 + 128;
    if (ex > 255) { out[0] = out[1] = out[2] = out[3] = 255; return; } /* saturate, never wrap */
    sh = b - 8;
    if (sh > 0 && shr_round(m, (unsigned)sh) > 255) { sh++; ex++; } /* rounds up to 256: one exponent more */
    if (ex > 255) { out[0] = out[1] = out[2] = out[3] = 255; return; }
    if (ex < 1) { sh += 1 - ex; ex = 1; } /* below the smallest exponent: denormalise */
    for (ch = 0; ch < 3; ch++) /* to nearest: truncating would bias every file 0.2% dark */
        out[ch] = (uint8_t)(sh >= 64 ? 0 : sh > 0 ? shr_round(p[ch], (unsigned)sh) : (uint64_t)p[ch] << -sh);
    out[3] = (uint8_t)ex;
    if (!out[0] && !out[1] && !out[2]) out[3] = 0;
}

/* One channel of one row, new-style RLE: runs of 4 or more equal bytes become runs,
 * the rest literals, each at most 127 or 128 long. */
static void write_rle_channel(ep_out *o, const ep_image *im, uint32_t v, unsigned ch)
{
    uint32_t w = im->w, u = 0;
    const uint32_t *row = im->px + (size_t)v * w * 3;
    uint8_t lit[128];
#define CHAN(x) (pixel_rgbe(row + (size_t)(x) * 3, im->scale_log2, px4), px4[ch])
    uint8_t px4[4];
    while (u < w) {
        /* find the next run of at least 4 starting at or after u */
        uint32_t start = u, run = 0;
        uint8_t val = 0;
        while (start < w) {
            uint32_t k = start + 1;
            val = CHAN(start);
            while (k < w && k - start < 127 && CHAN(k) == val) k++;
            run = k - start;
            if (run >= 4) break;
            start = k;
            run = 0;
        }
        if (start > w) start = w;
        while (u < start) { /* literals before the run */
            uint32_t n = start - u, k;
            uint8_t cnt;
            if (n > 128) n = 128;
            cnt = (uint8_t)n;
            for (k = 0; k < n; k++) lit[k] = CHAN(u + k);
            out_bytes(o, &cnt, 1);
            out_bytes(o, lit, n);
            u += n;
        }
        if (run >= 4) {
            uint8_t hdr[2];
            hdr[0] = (uint8_t)(128 + run);
            hdr[1] = val;
            out_bytes(o, hdr, 2);
            u += run;
        }
    }
#undef CHAN
}

/* The writer; tagged adds the frame id and capture time as header variables (readers skip
 * variables they do not know). */
static ep_err hdr_write(const ep_image *im, int tagged, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx)
{
    ep_out o;
    char line[48];
    size_t n = 0;
    uint32_t v, u;
    if (!im || !im->px || !fn || im->layout > EP_HEMISPHERE) return EP_E_ARG;
    if (!im->w || !im->h) return EP_E_SIZE;
    if ((size_t)im->w * im->h > im->cap_px) return EP_E_ARG;
    o.fn = fn; o.ctx = ctx; o.err = EP_OK; o.n = 0;
    out_str(&o, "#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nSOFTWARE=envprobe\n");
    if (im->layout == EP_HEMISPHERE) out_str(&o, "ENVPROBE=hemisphere\n");
    else if (im->w == 4u * im->h) out_str(&o, "ENVPROBE=sphere\n"); /* a 4:1 sphere, which would read back as a probe */
    if (tagged) {
        memcpy(line, "FRAME=", 6); n = 6;
        n += utoa10(line + n, frame);
        memcpy(line + n, "\nTIME_US=", 9); n += 9;
        n += utoa10(line + n, time_us);
        line[n++] = '\n';
        out_bytes(&o, (const uint8_t *)line, n);
    }
    memcpy(line, "\n-Y ", 4); n = 4;
    n += utoa10(line + n, im->h);
    memcpy(line + n, " +X ", 4); n += 4;
    n += utoa10(line + n, im->w);
    line[n++] = '\n';
    out_bytes(&o, (const uint8_t *)line, n);
    for (v = 0; v < im->h && o.err == EP_OK; v++) {
        if (im->w >= 8 && im->w <= 0x7FFF) {
            uint8_t hdr[4];
            unsigned ch;
            hdr[0] = 2; hdr[1] = 2; hdr[2] = (uint8_t)(im->w >> 8); hdr[3] = (uint8_t)(im->w & 0xFF);
            out_bytes(&o, hdr, 4);
            for (ch = 0; ch < 4; ch++) write_rle_channel(&o, im, v, ch);
        } else { /* the format allows RLE only for widths 8..32767 */
            for (u = 0; u < im->w; u++) {
                uint8_t px4[4];
                pixel_rgbe(im->px + ((size_t)v * im->w + u) * 3, im->scale_log2, px4);
                /* 1,1,1,E would read back as an old-style run. Only the smallest denormal,
                   2^-135 (E = 1; above it the largest mantissa is ≥ 128), can come out so: write zero */
                if (px4[0] == 1 && px4[1] == 1 && px4[2] == 1) px4[0] = px4[1] = px4[2] = px4[3] = 0;
                out_bytes(&o, px4, 4);
            }
        }
    }
    out_flush(&o);
    return o.err;
}

ep_err ep_hdr_write(const ep_image *im, ep_write_fn fn, void *ctx) { return hdr_write(im, 0, 0, 0, fn, ctx); }

ep_err ep_hdr_write_frame(const ep_image *im, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx)
{
    return hdr_write(im, 1, frame, time_us, fn, ctx);
}

ep_err ep_buf_write(void *ctx, const uint8_t *data, size_t len)
{
    ep_buf *b = (ep_buf *)ctx;
    if (!b || (!b->buf && b->cap)) return EP_E_ARG;
    if (len > b->cap - b->len) return EP_E_SPACE;
    memcpy(b->buf + b->len, data, len);
    b->len += len;
    return EP_OK;
}

/* ===================================================================== */
/* 8. Numbers as text, and light output                                   */
/* ===================================================================== */

/* 10^k for k = 0..19, every power of ten a uint64_t holds. */
static const uint64_t pow10_u64[20] = {1ull, 10ull, 100ull, 1000ull, 10000ull, 100000ull, 1000000ull, 10000000ull, 100000000ull,
                                       1000000000ull, 10000000000ull, 100000000000ull, 1000000000000ull, 10000000000000ull,
                                       100000000000000ull, 1000000000000000ull, 10000000000000000ull, 100000000000000000ull,
                                       1000000000000000000ull, 10000000000000000000ull};

/* q · 2^exp2 with 6 significant digits, rounded as printf's %.6g rounds: the value
 * becomes m · 10^d10 with m near 2^60, every step truncating and noting whether it
 * dropped anything, so that the final rounding knows a true tie (to even) from a
 * value just above one. The digits are counted against a table and the six kept are taken
 * in 32 bits: 64-bit divisions are slow on a 32-bit core. */
size_t ep_format_num(char *out, int64_t q, int exp2)
{
    uint64_t m = q < 0 ? (uint64_t)0 - (uint64_t)q : (uint64_t)q, rem, half, p10;
    int d10 = 0, x, i, nd, inexact = 0;
    uint32_t six;
    size_t n = 0;
    char dig[6];
    if (q < 0) out[n++] = '-';
    if (m == 0) { out[n++] = '0'; return n; }
    if (exp2 > EP_NUM_EXP2_MAX) exp2 = EP_NUM_EXP2_MAX; /* saturated: the loops below take a step a bit */
    if (exp2 < -EP_NUM_EXP2_MAX) exp2 = -EP_NUM_EXP2_MAX;
    /* a bit at a time in effect, the shifts taken in one step each (the bits a run of single
       shifts would drop, or'ed at once) */
    while (exp2 > 0) {
        if (m >> 60) { inexact |= m % 10 != 0; m /= 10; d10++; }
        else { unsigned k = 61 - bitlen64(m); if ((int)k > exp2) k = (unsigned)exp2; m <<= k; exp2 -= (int)k; } /* up to 2^60 */
    }
    while (exp2 < 0) {
        if (m < (1ull << 59)) { m *= 10; d10--; }
        else { /* down to below 2^59 */
            unsigned k = bitlen64(m) - 59;
            if ((int)k > -exp2) k = (unsigned)-exp2;
            inexact |= (m & ((1ull << k) - 1)) != 0;
            m >>= k; exp2 += (int)k;
        }
    }
    nd = (int)((bitlen64(m) * 1233) >> 12); /* its digits: ⌊log10 2^bitlen⌋, one short at most (1233/4096 < log10 2) */
    if (nd < 20 && m >= pow10_u64[nd]) nd++;
    if (nd == 0) nd = 1;
    if (nd > 6) {
        p10 = pow10_u64[nd - 6];
        rem = m % p10; half = p10 / 2;
        m /= p10;
        if (rem > half || (rem == half && (inexact || (m & 1)))) m++;
        d10 += nd - 6;
        if (m >= 1000000) { m /= 10; d10++; }
    } else {
        m *= pow10_u64[6 - nd];
        d10 -= 6 - nd;
    }
    six = (uint32_t)m;
    for (i = 5; i >= 0; i--) { dig[i] = (char)('0' + six % 10); six /= 10; }
    x = d10 + 5; /* decimal exponent of the first digit */
    nd = 6;
    while (nd > 1 && dig[nd - 1] == '0') nd--; /* %g drops trailing zeros */
    if (x < -4 || x >= 6) {
        out[n++] = dig[0];
        if (nd > 1) { out[n++] = '.'; for (i = 1; i < nd; i++) out[n++] = dig[i]; }
        out[n++] = 'e';
        out[n++] = x < 0 ? '-' : '+';
        if (x < 0) x = -x;
        nd = x >= 1000 ? 4 : x >= 100 ? 3 : 2; /* two digits at least, as printf; four at most (exp2 saturates) */
        for (i = nd; i > 0; i--, x /= 10) out[n + i - 1] = (char)('0' + x % 10);
        n += (size_t)nd;
    } else if (x < 0) {
        out[n++] = '0'; out[n++] = '.';
        for (i = -1; i > x; i--) out[n++] = '0';
        for (i = 0; i < nd; i++) out[n++] = dig[i];
    } else {
        for (i = 0; i <= x; i++) out[n++] = i < nd ? dig[i] : '0';
        if (nd > x + 1) { out[n++] = '.'; for (i = x + 1; i < nd; i++) out[n++] = dig[i]; }
    }
    return n;
}

/* Text into a caller buffer; once full it only counts, so the caller learns of EP_E_SPACE. */
typedef struct {
    char *buf;
    size_t cap, len;
    int full;
} ep_text;

static void text_put(ep_text *t, const char *s, size_t n)
{
    if (t->full || n >= t->cap - t->len) { t->full = 1; return; } /* keep room for the NUL */
    memcpy(t->buf + t->len, s, n);
    t->len += n;
}

static void text_str(ep_text *t, const char *s) { text_put(t, s, strlen(s)); }

static void text_num(ep_text *t, int64_t q, int exp2)
{
    char s[EP_NUM_CHARS];
    text_put(t, s, ep_format_num(s, q, exp2));
}

static ep_err text_end(ep_text *t, size_t *len)
{
    if (t->full) { t->buf[0] = 0; if (len) *len = 0; return EP_E_SPACE; }
    t->buf[t->len] = 0;
    if (len) *len = t->len;
    return EP_OK;
}

/* Lights a and b as one: powers added (the whole set halved first where a sum would pass 32
 * bits), at the luminance-weighted mean of their directions; b is left to the caller to drop. */
static void light_join(ep_lightset *ls, ep_light *a, const ep_light *b)
{
    uint64_t ya = ep_luminance(a->rgb), yb = ep_luminance(b->rgb);
    int64_t v[3];
    uint32_t i;
    unsigned c;
    for (c = 0; c < 3; c++) v[c] = (int64_t)ya * a->dir_q30[c] + (int64_t)yb * b->dir_q30[c]; /* 2 · 2^32 · 2^30 < 2^63 */
    vec_normalize(v, a->dir_q30); /* opposite directions of equal power keep a's */
    for (c = 0; c < 3; c++)
        if ((uint64_t)a->rgb[c] + b->rgb[c] > 0xFFFFFFFFu) { /* one more bit of scale for the whole set, a and b too */
            unsigned k;
            for (i = 0; i < ls->count; i++) for (k = 0; k < 3; k++) ls->light[i].rgb[k] >>= 1;
            ls->rgb_log2++;
        }
    for (c = 0; c < 3; c++) a->rgb[c] += b->rgb[c];
}

ep_err ep_lights_reduce(ep_lightset *ls, uint32_t n)
{
    if (!ls || (!ls->light && ls->count) || n == 0) return EP_E_ARG;
    while (ls->count > n) {
        uint32_t i, j, bi = 0, bj = 1;
        int64_t best = INT64_MIN;
        for (i = 0; i < ls->count; i++)
            for (j = i + 1; j < ls->count; j++) { /* the smallest angle: the largest dot product */
                const int32_t *a = ls->light[i].dir_q30, *b = ls->light[j].dir_q30;
                int64_t d = (int64_t)a[0] * b[0] + (int64_t)a[1] * b[1] + (int64_t)a[2] * b[2];
                if (d > best) { best = d; bi = i; bj = j; }
            }
        light_join(ls, &ls->light[bi], &ls->light[bj]);
        ls->light[bj] = ls->light[--ls->count]; /* the last light takes the merged one's place */
    }
    return EP_OK;
}

static const char *method_name(uint8_t m)
{
    static const char *const name[] = {"pharr", "q2tree", "hemigon", "live"};
    return m < sizeof name / sizeof name[0] ? name[m] : "unknown";
}

/* The six numbers of one light, separated by sep3 within a triple and mid between them. */
static void text_light(ep_text *t, const ep_lightset *ls, const ep_light *l, const char *sep, const char *mid)
{
    unsigned k;
    for (k = 0; k < 3; k++) { if (k) text_str(t, sep); text_num(t, l->dir_q30[k], -30); }
    text_str(t, mid);
    for (k = 0; k < 3; k++) { if (k) text_str(t, sep); text_num(t, l->rgb[k], ls->rgb_log2); }
}

ep_err ep_lights_csv(const ep_lightset *ls, char *buf, size_t cap, size_t *len)
{
    ep_text t;
    uint32_t i;
    if (!ls || !buf || !cap || (!ls->light && ls->count) || ls->count > ls->cap) return EP_E_ARG;
    t.buf = buf; t.cap = cap; t.len = 0; t.full = 0;
    text_str(&t, "x,y,z,r,g,b\n");
    for (i = 0; i < ls->count; i++) {
        text_light(&t, ls, &ls->light[i], ",", ",");
        text_str(&t, "\n");
    }
    return text_end(&t, len);
}

ep_err ep_lights_json(const ep_lightset *ls, char *buf, size_t cap, size_t *len)
{
    ep_text t;
    char s[20];
    uint32_t i;
    if (!ls || !buf || !cap || (!ls->light && ls->count) || ls->count > ls->cap) return EP_E_ARG;
    t.buf = buf; t.cap = cap; t.len = 0; t.full = 0;
    text_str(&t, "{\"frame\":");
    text_put(&t, s, utoa10(s, ls->frame));
    text_str(&t, ",\"time_us\":");
    text_put(&t, s, utoa10(s, ls->time_us));
    text_str(&t, ",\"method\":\"");
    text_str(&t, method_name(ls->method));
    text_str(&t, "\",\"count\":");
    text_put(&t, s, utoa10(s, ls->count));
    text_str(&t, ",\"lights\":[");
    for (i = 0; i < ls->count; i++) {
        text_str(&t, i ? ",{\"dir\":[" : "{\"dir\":[");
        text_light(&t, ls, &ls->light[i], ",", "],\"rgb\":[");
        text_str(&t, "]}");
    }
    text_str(&t, "]}");
    return text_end(&t, len);
}

/* ===================================================================== */
/* 9. The Pharr sampler                                                   */
/* ===================================================================== */
/* The PDF of pixel (u, v) is its luminance times its exact solid angle. The marginal
 * CDF over rows holds Σ_u Y · share_v, each conditional CDF over one row's columns
 * holds Y, with 8 fraction bits so that dim, unnormalised maps sample as exactly. Both are inclusive running sums in 32 bits: a row shifts its luminance right
 * just enough for its sum to fit, the marginal shifts all rows alike. A Halton point
 * is inverted by binary search, continuously: the remainder inside the found pixel
 * places the light within it. Base 2 picks the row: its first 2^k points split [0, 1)
 * into 2^k equal strata, so at the usual power-of-two counts the marginal, which holds
 * most of the variation (sun height, ground against sky), is sampled exactly evenly;
 * on the six maps this lowers the 256-light diffuse error by a third against base 3. */

size_t ep_pharr_work_words(uint16_t w, uint16_t h) { return EP_PHARR_WORK_WORDS(w, h); }

/* One value of a 2-D PDF: a pixel's luminance (Q8), or a Hemigon cell's luminance power. */
static inline uint64_t pdf_value(const void *src, int cells, size_t i)
{
    return cells ? ((const uint64_t *)src)[i * 4 + 3] : luma_q8((const uint32_t *)src + i * 3);
}

/* The CDFs of a w x h PDF (pixels of an image, or equal cells): each row's inclusive running
 * sums in 32 bits, the row shifted right just enough for its sum to fit; and the marginal over
 * rows of each row's sum times its weight (an image row's share of the sphere, Q31; none for
 * cells), all rows shifted alike. Returns the weighted total (below 2^63). */
static inline uint64_t cdf_build(uint32_t *cond, uint32_t *marg, uint32_t *row_shift, const void *src, int cells,
                          uint32_t w, uint32_t h, uint8_t layout)
{
    uint64_t total = 0;
    uint32_t v, u, acc = 0;
    unsigned mshift;
    for (v = 0; v < h; v++) {
        uint32_t *c = cond + (size_t)v * w, racc = 0;
        uint64_t s = 0;
        unsigned len, sh;
        for (u = 0; u < w; u++) s += pdf_value(src, cells, (size_t)v * w + u);
        len = bitlen64(s);
        sh = len > 32 ? len - 32 : 0;
        for (u = 0; u < w; u++) { racc += (uint32_t)(pdf_value(src, cells, (size_t)v * w + u) >> sh); c[u] = racc; }
        row_shift[v] = sh;
        total += cells ? s : mulshr_u64(s, ep_row_share_q31((uint16_t)v, (uint16_t)h, layout), 31);
    }
    if (total == 0) return 0;
    /* each row's sum is its conditional total shifted back, which misses at most w·2^sh of a
       sum ≥ 2^(31+sh), a relative 2e-6, and agrees with what the row samples */
    mshift = bitlen64(total) > 32 ? bitlen64(total) - 32 : 0;
    for (v = 0; v < h; v++) {
        uint64_t s = (uint64_t)cond[(size_t)v * w + w - 1] << row_shift[v];
        acc += (uint32_t)((cells ? s : mulshr_u64(s, ep_row_share_q31((uint16_t)v, (uint16_t)h, layout), 31)) >> mshift);
        marg[v] = acc;
    }
    return total;
}

ep_err ep_pharr_build(ep_pharr *p, const ep_image *im, uint32_t *work, size_t words)
{
    if (!p || !im || !im->px || !work || im->layout > EP_HEMISPHERE) return EP_E_ARG;
    if (!im->w || !im->h) return EP_E_SIZE;
    if (im->w > EP_MAX_WIDTH || im->h > EP_MAX_HEIGHT) return EP_E_RANGE;
    if (words < ep_pharr_work_words(im->w, im->h)) return EP_E_SPACE;
    p->im = im;
    p->cond = work;
    p->marg = work + (size_t)im->w * im->h;
    p->row_shift = p->marg + im->h;
    p->power = cdf_build(p->cond, p->marg, p->row_shift, im->px, 0, im->w, im->h, im->layout); /* Σ shares ≤ 1: < 2^52 */
    return p->power ? EP_OK : EP_E_EMPTY;
}

/* The first index in c[0..n) with c[i] > t (c inclusive running sums, t < c[n-1]). */
static uint32_t cdf_find(const uint32_t *c, uint32_t n, uint32_t t)
{
    uint32_t lo = 0, hi = n - 1;
    while (lo < hi) {
        uint32_t mid = lo + (hi - lo) / 2;
        if (c[mid] > t) hi = mid; else lo = mid + 1;
    }
    return lo;
}

/* Inverts a point xi (Q0.32) through c[0..n): the index, and the position inside it in Q16. */
static uint32_t cdf_invert(const uint32_t *c, uint32_t n, uint32_t xi, uint32_t *frac_q16)
{
    uint32_t total = c[n - 1], t, i, prev, width;
    if (total == 0) { /* a row with no light: uniform (never chosen by a nonzero marginal) */
        uint64_t x = (uint64_t)xi * n;
        *frac_q16 = (uint32_t)((x >> 16) & 0xFFFF);
        return (uint32_t)(x >> 32);
    }
    t = (uint32_t)(((uint64_t)xi * total) >> 32);
    i = cdf_find(c, n, t);
    prev = i ? c[i - 1] : 0;
    width = c[i] - prev;
    *frac_q16 = (uint32_t)((((uint64_t)(t - prev)) << 16) / width);
    return i;
}

/* A light's colour at luminance y_light: y_light · c / y per channel, via c/y in Q20, where c
 * and y are in the same units except for y_frac more fraction bits in y. Black gives grey. */
static void light_colour(uint32_t y_light, const uint64_t c[3], uint64_t y, unsigned y_frac, uint32_t rgb[3])
{
    unsigned ch;
    for (ch = 0; ch < 3; ch++) {
        uint64_t cc = c[ch], yd = y;
        unsigned len = bitlen64(cc), sh = len > 19 + 24 - y_frac ? len - (19 + 24 - y_frac) : 0;
        if (!yd) { rgb[ch] = y_light; continue; }
        cc >>= sh; yd >>= sh;
        /* c ≤ 13.9 y (the smallest luminance weight is 0.0722), so the ratio fits 24 bits */
        rgb[ch] = sat_u32(shr_round((uint64_t)y_light * (yd ? (cc << (20 + y_frac)) / yd : 0), 20));
    }
}

/* The checks every sampler makes before drawing n lights into out from a map of this power. */
static ep_err sample_args(const ep_lightset *out, uint32_t n, uint64_t power)
{
    if (!out || !out->light || n == 0) return EP_E_ARG;
    if (n > EP_MAX_LIGHTS) return EP_E_RANGE;
    if (n > out->cap) return EP_E_SPACE;
    return power ? EP_OK : EP_E_EMPTY;
}

ep_err ep_pharr_sample(const ep_pharr *p, uint32_t n, ep_lightset *out)
{
    const ep_image *im;
    uint32_t i, w, h, y_light;
    int e_light;
    uint32_t span;
    ep_err e;
    if (!p || !p->im) return EP_E_ARG;
    if ((e = sample_args(out, n, p->power)) != EP_OK) return e;
    im = p->im; w = im->w; h = im->h;
    span = im->layout == EP_HEMISPHERE ? (1u << 30) : (1u << 31);
    /* each light's luminance power: power · 4π / w / n · 2^scale, kept to 27 bits so
       that a channel, at most 1/0.0722 times the luminance, stays below 2^31 */
    y_light = muldiv_norm(p->power, PI_Q30, (uint64_t)w * n, 27, &e_light);
    out->rgb_log2 = (int16_t)(e_light + 2 - 30 - 8 + im->scale_log2); /* 4π = π·2^2, π in Q30, Y in Q8 */
    out->method = EP_METHOD_PHARR;
    out->count = n;
    for (i = 0; i < n; i++) {
        ep_light *l = &out->light[i];
        uint32_t dv, du, v, u, theta, phi;
        const uint32_t *px;
        uint64_t c[3];
        v = cdf_invert(p->marg, h, ep_halton_q32(i, 2), &dv);
        u = cdf_invert(p->cond + (size_t)v * w, w, ep_halton_q32(i, 3), &du);
        theta = (uint32_t)((((uint64_t)v << 16) + dv) * span / ((uint64_t)h << 16));
        phi = (uint32_t)(((((uint64_t)u << 16) + du) << 32) / ((uint64_t)w << 16));
        ep_dir_q30(theta, phi, l->dir_q30);
        px = im->px + ((size_t)v * w + u) * 3;
        c[0] = px[0]; c[1] = px[1]; c[2] = px[2];
        light_colour(y_light, c, luma_q24(px), 24, l->rgb);
    }
    return EP_OK;
}

/* ===================================================================== */
/* 10. The Hemigon sampler                                                */
/* ===================================================================== */
/* Havran et al. (2005) sample the hemisphere through a square: a map of the hemisphere
 * onto [−1, 1]² that is continuous both ways, at the pole and across φ = 0 too (Havran,
 * Dmitriev and Seidel 2003), and keeps area. So the PDF needs no solid-angle weights, and a
 * small change of the distribution moves a sample only a little: nowhere does a sample
 * jump from one edge of the parameter domain to the other, as pbrt's (θ, φ) does at φ = 0.
 * Here the map is the concentric square-to-disc map of Shirley and Chiu, each square ring
 * to a circle, then the disc to the hemisphere by Lambert's equal-area projection
 * (z = 1 − r², sin θ = r √(2 − r²)); both keep area, so equal cells are equal solid angles.
 * A sphere takes two squares, the lower hemisphere mirrored in z, one above the other.
 * The map's pixels are splatted into the cells by their centres, each with its power
 * L·dω, so no sun falls between cells; the cells then carry Pharr's CDFs, inverted
 * continuously inside a cell. */

/* The point (a, b) of the square, Q2.30 in [−1, 1], as a direction (Q2.30), z ≥ 0;
 * negate z for the lower square. */
void ep_hemigon_dir(int32_t a_q30, int32_t b_q30, int32_t d_q30[3])
{
    int64_t a = a_q30, b = b_q30, r, r2, s;
    uint32_t phi;
    /* the ring |a| or |b| is the disc's radius; the position along it is the angle, an
       eighth of a turn (2^29) for each unit of b/a or a/b */
    if (a == 0 && b == 0) { d_q30[0] = d_q30[1] = 0; d_q30[2] = Q30_ONE; return; }
    if ((a < 0 ? -a : a) > (b < 0 ? -b : b)) {
        r = a < 0 ? -a : a;
        phi = (uint32_t)(int32_t)(b * (1 << 29) / a) + (a < 0 ? 0x80000000u : 0u);
    } else {
        r = b < 0 ? -b : b;
        phi = 0x40000000u - (uint32_t)(int32_t)(a * (1 << 29) / b) + (b < 0 ? 0x80000000u : 0u);
    }
    r2 = (r * r + (1 << 29)) >> 30;
    s = (r * (int64_t)ep_isqrt64((uint64_t)((2LL << 30) - r2) << 30) + (1 << 29)) >> 30; /* sin θ = r √(2 − r²) */
    d_q30[0] = (int32_t)((s * ep_cos_q30(phi) + (1 << 29)) >> 30);
    d_q30[1] = (int32_t)((s * ep_sin_q30(phi) + (1 << 29)) >> 30);
    d_q30[2] = (int32_t)(Q30_ONE - r2);
}

/* The inverse for a direction at azimuth phi whose disc radius is r = √(1 − |cos θ|) (Q2.30,
 * the same for a whole row): the square's point. */
static void hemigon_square(int64_t r, uint32_t phi, int32_t *a_q30, int32_t *b_q30)
{
    uint32_t q = (phi + 0x20000000u) >> 30;                             /* the quadrant around +x, +y, −x, −y */
    int64_t t = (int64_t)((phi + 0x20000000u) & 0x3FFFFFFFu) - 0x20000000; /* the angle from its axis, ±2^29 */
    int64_t along = r * t / (1 << 29);                                  /* r · t / (π/4) */
    int64_t a, b;
    switch (q) {
    case 0: a = r; b = along; break;
    case 1: a = -along; b = r; break;
    case 2: a = -r; b = -along; break;
    default: a = along; b = -r; break;
    }
    *a_q30 = (int32_t)a; *b_q30 = (int32_t)b;
}

static uint32_t hemigon_cell_of(int32_t c_q30, uint32_t side)
{
    uint32_t k = (uint32_t)(((int64_t)c_q30 + Q30_ONE) * side >> 31);
    return k >= side ? side - 1 : k;
}

size_t ep_hemigon_work_words(uint16_t side, uint8_t layout) { return EP_HEMIGON_WORK_WORDS(side, layout); } /* 4 sums of 64 bits a cell, the CDFs */

ep_err ep_hemigon_build(ep_hemigon *g, const ep_image *im, uint16_t side, uint32_t *work, size_t words)
{
    uint32_t w, h, v, u, rows, wsh;
    if (!g || !im || !im->px || !work || im->layout > EP_HEMISPHERE) return EP_E_ARG;
    if (side < 2 || side > EP_HEMIGON_MAX_SIDE) return EP_E_RANGE;
    w = im->w; h = im->h;
    if (!w || !h) return EP_E_SIZE;
    if (w > EP_MAX_WIDTH || h > EP_MAX_HEIGHT) return EP_E_RANGE;
    if (words < ep_hemigon_work_words(side, im->layout)) return EP_E_SPACE;
    rows = (uint32_t)side * (im->layout == EP_SPHERE ? 2 : 1);
    g->side = side; g->rows = (uint16_t)rows;
    g->cell = (uint64_t *)(void *)work;
    g->cond = work + (size_t)rows * side * 8;
    g->marg = g->cond + (size_t)rows * side;
    g->row_shift = g->marg + rows;
    memset(g->cell, 0, (size_t)rows * side * 4 * sizeof *g->cell);
    /* a pixel's power is its value times its row's share of the sphere over w; dividing by
       2^wsh ≥ w instead keeps every sum below 2^63 (the shares add up to at most 2^31) */
    wsh = w > 1 ? bitlen64(w - 1u) : 1; /* at least 1: the luminance's shift below, wsh + 8 − (up to 9), stays ≥ 0 */
    for (v = 0; v < h; v++) {
        uint32_t theta = (uint32_t)(((2ull * v + 1) << (im->layout == EP_SPHERE ? 30 : 29)) / h);
        uint32_t share = ep_row_share_q31((uint16_t)v, (uint16_t)h, im->layout);
        unsigned ssh = bitlen64(share) > 23 ? bitlen64(share) - 23 : 0; /* the share to 23 bits: Y (Q8, 40 bits) times it fits 64 */
        uint32_t share23 = share >> ssh;
        int32_t z = ep_cos_q30(theta);
        int64_t r = ep_isqrt64((uint64_t)(Q30_ONE - (z < 0 ? -z : z)) << 30);
        uint32_t lower = z < 0 ? side : 0;
        for (u = 0; u < w; u++) {
            const uint32_t *px = im->px + ((size_t)v * w + u) * 3;
            uint32_t phi = (uint32_t)(((2ull * u + 1) << 31) / w);
            int32_t a, b;
            uint64_t *c;
            hemigon_square(r, phi, &a, &b);
            c = g->cell + ((size_t)(lower + hemigon_cell_of(b, side)) * side + hemigon_cell_of(a, side)) * 4;
            c[0] += ((uint64_t)px[0] * share) >> wsh;
            c[1] += ((uint64_t)px[1] * share) >> wsh;
            c[2] += ((uint64_t)px[2] * share) >> wsh;
            c[3] += (luma_q8(px) * share23) >> (wsh + 8 - ssh); /* Q8 luminance: whole units would tint dim cells */
        }
    }
    /* ∫ Y dω = power · 2^wsh · 4π / (2^31 · w) · 2^scale_log2 */
    g->power_den = w; g->power_log2 = (int16_t)(im->scale_log2 + (int)wsh - 31);
    g->power = cdf_build(g->cond, g->marg, g->row_shift, g->cell, 1, side, rows, EP_SPHERE);
    return g->power ? EP_OK : EP_E_EMPTY;
}

ep_err ep_hemigon_sample(const ep_hemigon *g, uint32_t n, ep_lightset *out)
{
    uint32_t i, side, y_light;
    int e_light;
    ep_err e;
    if (!g || !g->cell) return EP_E_ARG;
    if ((e = sample_args(out, n, g->power)) != EP_OK) return e;
    side = g->side;
    y_light = muldiv_norm(g->power, PI_Q30, (uint64_t)g->power_den * n, 27, &e_light);
    out->rgb_log2 = (int16_t)(e_light + 2 - 30 + g->power_log2); /* 4π = π·2^2, π in Q30 */
    out->method = EP_METHOD_HEMIGON;
    out->count = n;
    for (i = 0; i < n; i++) {
        ep_light *l = &out->light[i];
        uint32_t dv, du, v, u;
        const uint64_t *c;
        int32_t a, b;
        v = cdf_invert(g->marg, g->rows, ep_halton_q32(i, 2), &dv);
        u = cdf_invert(g->cond + (size_t)v * side, side, ep_halton_q32(i, 3), &du);
        a = (int32_t)(((((int64_t)u << 16) + du) << 15) / side) - Q30_ONE;
        b = (int32_t)(((((int64_t)(v % side) << 16) + dv) << 15) / side) - Q30_ONE;
        ep_hemigon_dir(a, b, l->dir_q30);
        if (v >= side) l->dir_q30[2] = -l->dir_q30[2];
        c = g->cell + ((size_t)v * side + u) * 4;
        light_colour(y_light, c, c[3], 0, l->rgb);
    }
    return EP_OK;
}

/* ===================================================================== */
/* 11. HEALPix                                                            */
/* ===================================================================== */
/* The nested scheme of Górski et al., after the formulas of the HEALPix library
 * (loc2pix and xyf2loc), in fixed point. The faces: 0..3 around the north pole, 4..7
 * on the equator, 8..11 around the south pole; jrll and jpll give each face's ring and
 * azimuth offsets. Polar caps measure the distance from the pole by sin(θ/2), which
 * keeps its precision where 1 − |cos θ| would cancel. */

static const uint8_t hpx_jrll[12] = {2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4};
static const uint8_t hpx_jpll[12] = {1, 3, 5, 7, 0, 2, 4, 6, 1, 3, 5, 7};
#define SQRT6_Q30 2630119584u /* √6 · 2^30 */

/* The bits of v spread to the even positions (16 bits in, 32 out) and back. */
static uint32_t spread_bits(uint32_t v)
{
    v &= 0xFFFFu;
    v = (v | v << 8) & 0x00FF00FFu;
    v = (v | v << 4) & 0x0F0F0F0Fu;
    v = (v | v << 2) & 0x33333333u;
    v = (v | v << 1) & 0x55555555u;
    return v;
}

static uint32_t compress_bits(uint32_t v)
{
    v &= 0x55555555u;
    v = (v | v >> 1) & 0x33333333u;
    v = (v | v >> 2) & 0x0F0F0F0Fu;
    v = (v | v >> 4) & 0x00FF00FFu;
    v = (v | v >> 8) & 0x0000FFFFu;
    return v;
}

uint32_t ep_hpx_xyf2nest(unsigned order, unsigned face, uint32_t x, uint32_t y)
{
    return ((uint32_t)face << (2 * order)) + spread_bits(x) + (spread_bits(y) << 1);
}

void ep_hpx_nest2xyf(unsigned order, uint32_t pix, unsigned *face, uint32_t *x, uint32_t *y)
{
    uint32_t in_face = pix & ((1u << (2 * order)) - 1u);
    *face = pix >> (2 * order);
    *x = compress_bits(in_face);
    *y = compress_bits(in_face >> 1);
}

/* What ang2pix needs of θ alone, so that a ring of points at one θ costs little each. */
typedef struct {
    unsigned order;
    int polar;      /* in a polar cap */
    int64_t z;      /* cos θ, Q2.30 */
    uint64_t tmp;   /* in a cap: √6 · sin(θ'/2), Q2.30, θ' from the nearer pole */
} hpx_ring;

static hpx_ring hpx_ring_at(unsigned order, uint32_t theta)
{
    hpx_ring r;
    int64_t za;
    r.order = order;
    r.z = ep_cos_q30(theta);
    za = r.z < 0 ? -r.z : r.z;
    r.polar = 3 * za > ((int64_t)2 << 30);
    r.tmp = 0;
    if (r.polar) {
        /* nside·sqrt(3(1 − |z|)) = nside·√6·sin(θ'/2): the sine keeps its precision near the pole */
        uint32_t tq = theta <= (1u << 30) ? theta : (1u << 31) - theta;
        r.tmp = ((uint64_t)SQRT6_Q30 * (uint32_t)ep_sin_q30(tq >> 1)) >> 30;
    }
    return r;
}

static uint32_t hpx_ring_pix(const hpx_ring *r, uint32_t phi)
{
    unsigned order = r->order;
    uint64_t nside = 1u << order;
    if (!r->polar) {
        /* equatorial belt: the ascending and descending edge lines through the point, in
           units of 2^-32: nside·(0.5 + tt) ∓ nside·0.75·z, with tt = φ in quarter turns */
        uint64_t t1 = nside * (((uint64_t)1 << 29) + phi) * 4;
        int64_t t2 = (int64_t)nside * 3 * r->z;
        uint64_t jp = (uint64_t)((int64_t)t1 - t2) >> 32, jm = (uint64_t)((int64_t)t1 + t2) >> 32;
        uint64_t ifp = jp >> order, ifm = jm >> order;
        unsigned face = ifp == ifm ? (unsigned)(ifp | 4) : ifp < ifm ? (unsigned)ifp : (unsigned)(ifm + 8);
        return ep_hpx_xyf2nest(order, face, (uint32_t)(jm & (nside - 1)), (uint32_t)(nside - (jp & (nside - 1)) - 1));
    } else {
        unsigned ntt = phi >> 30;
        uint64_t tp = phi & 0x3FFFFFFFu;
        uint64_t jp = mulshr_u64(tp * nside, (uint32_t)r->tmp, 60); /* tp·tmp·nside; tmp < √6/2 < 2^32 */
        uint64_t jm = mulshr_u64(((1u << 30) - tp) * nside, (uint32_t)r->tmp, 60);
        if (jp > nside - 1) jp = nside - 1;
        if (jm > nside - 1) jm = nside - 1;
        if (r->z >= 0) return ep_hpx_xyf2nest(order, ntt, (uint32_t)(nside - jm - 1), (uint32_t)(nside - jp - 1));
        return ep_hpx_xyf2nest(order, ntt + 8, (uint32_t)jp, (uint32_t)jm);
    }
}

uint32_t ep_hpx_ang2pix(unsigned order, uint32_t theta, uint32_t phi)
{
    hpx_ring r = hpx_ring_at(order, theta);
    return hpx_ring_pix(&r, phi);
}

uint32_t ep_hpx_vec2pix(unsigned order, const int32_t d[3])
{
    uint32_t r = ep_isqrt64((uint64_t)((int64_t)d[0] * d[0] + (int64_t)d[1] * d[1]));
    return ep_hpx_ang2pix(order, ep_atan2((int32_t)r, d[2]), ep_atan2(d[1], d[0]));
}

void ep_hpx_face_dir(unsigned face, uint32_t fx, uint32_t fy, int32_t d[3], uint32_t *theta_out, uint32_t *phi_out)
{
    int64_t jr = ((int64_t)hpx_jrll[face % 12] << 30) - fx - fy, nr, z, tmp;
    uint32_t sth, phi;
    if (jr < ((int64_t)1 << 30) || jr > ((int64_t)3 << 30)) {
        /* a polar cap: nr is the distance from the pole in rings; sinθ = nr·sqrt((2 − nr²/3)/3) */
        uint64_t nr2;
        nr = jr < ((int64_t)1 << 30) ? jr : ((int64_t)4 << 30) - jr;
        nr2 = (uint64_t)(nr * nr); /* Q60 */
        z = ((int64_t)1 << 30) - (int64_t)((nr2 / 3 + (1u << 29)) >> 30);
        sth = (uint32_t)(((uint64_t)nr * ep_isqrt64((((uint64_t)2 << 60) - nr2 / 3) / 3) + (1u << 29)) >> 30);
        if (jr > ((int64_t)3 << 30)) z = -z;
    } else {
        nr = (int64_t)1 << 30;
        z = ((((int64_t)2 << 30) - jr) * 2) / 3;
        sth = ep_isqrt64((uint64_t)(((int64_t)1 << 60) - z * z));
    }
    tmp = (int64_t)hpx_jpll[face % 12] * nr + fx - fy;
    if (tmp < 0) tmp += (int64_t)8 << 30;
    if (tmp >= ((int64_t)8 << 30)) tmp -= (int64_t)8 << 30;
    phi = nr ? (uint32_t)(((uint64_t)tmp << 29) / (uint64_t)nr) : 0; /* φ = (π/4)·tmp/nr; mod 2^32 is mod 2π */
    d[0] = mul_q30((int32_t)sth, ep_cos_q30(phi));
    d[1] = mul_q30((int32_t)sth, ep_sin_q30(phi));
    d[2] = (int32_t)z;
    if (theta_out) *theta_out = ep_atan2((int32_t)sth, (int32_t)z);
    if (phi_out) *phi_out = phi;
}

void ep_hpx_pix2vec(unsigned order, uint32_t pix, int32_t d[3], uint32_t *theta, uint32_t *phi)
{
    unsigned face;
    uint32_t x, y;
    ep_hpx_nest2xyf(order, pix, &face, &x, &y);
    /* the centre (x + 0.5) / nside as a fraction of the face, exactly */
    ep_hpx_face_dir(face, (2 * x + 1) << (29 - order), (2 * y + 1) << (29 - order), d, theta, phi);
}

/* ===================================================================== */
/* 12. Maps of light on the HEALPix grid                                  */
/* ===================================================================== */

/* log2 x in Q16 (x ≥ 1), by repeated squaring of the normalised mantissa: each square
 * that passes 2 yields the next bit. Exact to the truncated last bit. */
static int64_t log2_q16(uint64_t x)
{
    unsigned n = bitlen64(x), bit;
    uint64_t m = n > 32 ? x >> (n - 32) : x << (32 - n); /* [2^31, 2^32): 1.m in Q31 */
    int64_t r = (int64_t)(n - 1) << 16;
    for (bit = 1u << 15; bit; bit >>= 1) {
        m = (m * m) >> 31;
        if (m >> 32) { m >>= 1; r += bit; }
    }
    return r;
}

static uint32_t hpx_npix(unsigned order) { return (uint32_t)EP_HPX_NPIX(order); }

/* The map's sums: R, G, B, Y and the three moments, npix + 1 words each. */
static size_t hpx_sums_words(uint32_t npix) { return 7 * ((size_t)npix + 1); } /* EP_HPX_SUMS_WORDS by pixels */

/* Array c of those: the four sums, then the moments (as unsigned: the same bits). */
static uint64_t *hpx_array(const ep_hpx_map *m, unsigned c) { return c < 4 ? m->sum[c] : (uint64_t *)m->mom[c - 4]; }

/* How many of the map's cut pixels lie below index x: a binary search of their rising list. */
static uint32_t hpx_cuts_below(const ep_hpx_map *m, uint32_t x)
{
    uint32_t lo = 0, hi = m->cut_n;
    while (lo < hi) {
        uint32_t mid = (lo + hi) / 2;
        if (m->cut_pix[mid] < x) lo = mid + 1;
        else hi = mid;
    }
    return lo;
}

/* Array c's total over pixels [lo, hi), the cut pixels left out: two prefix sums, and two of
 * the cut's running totals when there is one (as unsigned: a moment's bits are the same). */
static uint64_t hpx_range(const ep_hpx_map *m, unsigned c, uint32_t lo, uint32_t hi)
{
    const uint64_t *a = hpx_array(m, c);
    uint64_t s = a[hi] - a[lo];
    if (m->cut_n && hi > m->cut_pix[0] && lo <= m->cut_pix[m->cut_n - 1]) /* a range past either end holds none */
        s -= m->cut_sum[hpx_cuts_below(m, hi)][c] - m->cut_sum[hpx_cuts_below(m, lo)][c];
    return s;
}

/* A moment's total over [lo, hi), signed. */
static int64_t hpx_mom_range(const ep_hpx_map *m, unsigned c, uint32_t lo, uint32_t hi) { return (int64_t)hpx_range(m, 4 + c, lo, hi); }

/* Points per side of a source pixel: enough that a HEALPix pixel gets about four or more
 * from the largest source pixels. The largest pixel is the equator's (or a hemisphere's
 * lowest row); with f its row share, 4·(f/w)/(1/npix) ≤ S² decides S. */
static unsigned hpx_subsamples(const ep_image *src, unsigned order)
{
    uint32_t h = src->h, v = src->layout == EP_HEMISPHERE ? h - 1 : h / 2;
    uint64_t need = ((uint64_t)ep_row_share_q31((uint16_t)v, (uint16_t)h, src->layout) * hpx_npix(order) * 4 / src->w) >> 31;
    unsigned s = 1;
    while (s < 8 && (uint64_t)s * s < need + 1) s++;
    return s;
}

size_t ep_hpx_map_words(unsigned order, uint16_t src_w)
{
    return EP_HPX_MAP_WORDS(order, src_w); /* the sums, and φ, cos φ, sin φ of ≤ 8 columns a pixel */
}

/* φ, cos φ and sin φ of the S columns of points across source pixel u of a w-wide row. */
static void hpx_columns(uint32_t u, uint32_t w, unsigned S, int32_t *trig)
{
    unsigned j;
    for (j = 0; j < S; j++) {
        uint32_t phi = (uint32_t)(((2 * ((uint64_t)u * S + j) + 1) << 31) / ((uint64_t)w * S));
        trig[3 * j] = (int32_t)phi;
        trig[3 * j + 1] = ep_cos_q30(phi);
        trig[3 * j + 2] = ep_sin_q30(phi);
    }
}

/* The S rows of points across source row v: their rings and sines, once for the row. */
static void hpx_rows(unsigned order, uint32_t v, uint32_t h, uint8_t layout, unsigned S, hpx_ring *ring, int32_t *st)
{
    uint64_t span = layout == EP_HEMISPHERE ? (1u << 30) : (1u << 31);
    unsigned i;
    for (i = 0; i < S; i++) {
        uint32_t theta = (uint32_t)(span * (2 * ((uint64_t)v * S + i) + 1) / (2 * (uint64_t)h * S));
        ring[i] = hpx_ring_at(order, theta);
        st[i] = ep_sin_q30(theta);
    }
}

/* The taps of one source pixel: the cells its S x S points fall in, in order of their first
 * point, each with its count of points and their mean direction; returns how many (≤ S²).
 * trig holds the pixel's S columns (hpx_columns), ring and st its S rows (hpx_rows). */
static unsigned hpx_pixel_taps(const hpx_ring *ring, const int32_t *st, const int32_t *trig, unsigned S, ep_hpx_tap *out)
{
    int64_t sum[64][3]; /* Σ d of a tap's points */
    unsigned n = 0, i, j, g, c;
    for (i = 0; i < S; i++)
        for (j = 0; j < S; j++) {
            uint32_t cell = hpx_ring_pix(&ring[i], (uint32_t)trig[3 * j]);
            int32_t d[3];
            d[0] = mul_q30(st[i], trig[3 * j + 1]); d[1] = mul_q30(st[i], trig[3 * j + 2]); d[2] = (int32_t)ring[i].z;
            for (g = n; g > 0 && out[g - 1].cell != cell; g--) {} /* the point's tap, searched from the latest */
            if (g == 0) { g = ++n; out[g - 1].cell = cell; out[g - 1].points = 0; sum[g - 1][0] = sum[g - 1][1] = sum[g - 1][2] = 0; }
            out[g - 1].points++;
            for (c = 0; c < 3; c++) sum[g - 1][c] += d[c];
        }
    for (g = 0; g < n; g++) {
        for (c = 0; c < 3; c++) out[g].d_q30[c] = (int32_t)(sum[g][c] / out[g].points); /* the live method's one-pixel lights sit here: keep it fine */
        out[g].last = g + 1 == n;
    }
    return n;
}

/* Adds a source pixel's power pw (R, G, B, Y) through its taps: each takes pw times its points,
 * so the map counts in units of 1/S² of a pixel's (the unit says so) and a pixel's taps add up
 * to it exactly with no division (a library call on 32-bit cores); the moments take each
 * tap's luminance times its mean direction. */
static void hpx_add(ep_hpx_map *m, const ep_hpx_tap *tap, const uint64_t pw[4])
{
    /* the arrays and the pixel's power in locals: a store through a sum cannot then make the
     * compiler read them again */
    uint64_t *s0 = m->sum[0], *s1 = m->sum[1], *s2 = m->sum[2], *s3 = m->sum[3];
    int64_t *m0 = m->mom[0], *m1 = m->mom[1], *m2 = m->mom[2];
    uint64_t p0 = pw[0], p1 = pw[1], p2 = pw[2], p3 = pw[3];
    unsigned sh = m->mom_shift;
    for (;; tap++) {
        uint32_t pix = tap->cell + 1, n = tap->points;
        uint64_t y = p3 * n;
        int64_t ys = (int64_t)(y >> sh);
        s0[pix] += p0 * n; s1[pix] += p1 * n; s2[pix] += p2 * n; s3[pix] += y;
        m0[pix] += (ys * tap->d_q30[0] + (1 << 29)) >> 30;
        m1[pix] += (ys * tap->d_q30[1] + (1 << 29)) >> 30;
        m2[pix] += (ys * tap->d_q30[2] + (1 << 29)) >> 30;
        if (tap->last) break;
    }
}

static unsigned hpx_mom_shift(uint64_t ytotal) { return bitlen64(ytotal) > 32 ? bitlen64(ytotal) - 32 : 0; } /* Σ (Y >> shift) · |d| < 2^62 */

/* What a map does before its pixels: the arrays laid out, and the shift ps that keeps every
 * channel's total times S² below 2^63; for a build also the sums cleared for adding and mom_shift from a
 * pass of its own (an apply, which writes every sum and has the luminance total before its
 * moments, does neither). */
static unsigned hpx_begin(ep_hpx_map *m, const ep_image *src, unsigned order, unsigned S, uint64_t *work, int build)
{
    uint32_t npix = hpx_npix(order), v, u, w = src->w;
    unsigned ps, c, S2;
    uint64_t ytotal = 0;
    m->order = order;
    m->npix = npix;
    m->cut_n = 0;
    for (c = 0; c < 4; c++) m->sum[c] = work + (size_t)c * (npix + 1);
    for (c = 0; c < 3; c++) m->mom[c] = (int64_t *)(work + (size_t)(4 + c) * (npix + 1));
    m->subsamples = (uint8_t)S;
    S2 = S * S;
    ps = bitlen64(w) + 1 + bitlen64(S2 - 1); /* S² ≤ 2^bitlen(S² − 1): room for the points' counts */
    if (!build) return ps;
    memset(work, 0, hpx_sums_words(npix) * sizeof *work);
    for (v = 0; v < src->h; v++) {
        uint32_t share = ep_row_share_q31((uint16_t)v, src->h, src->layout);
        const uint32_t *row = src->px + (size_t)v * w * 3;
        for (u = 0; u < w; u++) ytotal += mulshr_u64(luma_q24(row + u * 3), share, 24 + ps);
    }
    m->mom_shift = hpx_mom_shift(ytotal * S2);
    return ps;
}

/* Pixel p's power in the map's units (row share `share`), added to the totals tot; 0 when it
 * holds none. every (a constant at each call): 1 for a caller that takes every pixel, where a
 * dark one adds its zeros with no test first. The caller keeps tot in locals, where the sums'
 * stores cannot touch them. */
static inline int hpx_power(const uint32_t *p, uint32_t share, unsigned ps, uint64_t pw[4], uint64_t tot[4], int every)
{
    pw[0] = ((uint64_t)p[0] * share) >> ps; /* 32 x 32 bits: exact in 64 */
    pw[1] = ((uint64_t)p[1] * share) >> ps;
    pw[2] = ((uint64_t)p[2] * share) >> ps;
    pw[3] = mulshr_u64(luma_q24(p), share, 24 + ps);
    if (!every && !(pw[0] | pw[1] | pw[2] | pw[3])) return 0;
    tot[0] += pw[0]; tot[1] += pw[1]; tot[2] += pw[2]; tot[3] += pw[3];
    return 1;
}

/* The totals (in the map's units: S² times the pixels') and the unit; the prefix sums too where
 * the pixels were added in place. */
static ep_err hpx_end(ep_hpx_map *m, const ep_image *src, unsigned ps, const uint64_t tot[4], int finish)
{
    uint32_t S2 = (uint32_t)m->subsamples * m->subsamples;
    unsigned c;
    int e;
    for (c = 0; c < 4; c++) m->source_sum[c] = tot[c] * S2;
    /* radiance·sr of one unit: 2^(scale + ps − 31) · 4π / (w S²) = (π/(w S²)) · 2^(scale + ps − 29) */
    m->unit_mant = muldiv_norm(PI_Q30, 1, (uint64_t)src->w * S2, 32, &e);
    m->unit_log2 = (int16_t)(e - 30 + src->scale_log2 + (int)ps - 29);
    return finish ? ep_hpx_map_finish(m) : EP_OK;
}

static ep_err hpx_check(const ep_image *src, unsigned order)
{
    if (!src || src->layout > EP_HEMISPHERE) return EP_E_ARG;
    if (order > EP_HPX_MAX_ORDER) return EP_E_RANGE;
    if (!src->w || !src->h) return EP_E_SIZE;
    if (src->w > EP_MAX_WIDTH || src->h > EP_MAX_HEIGHT) return EP_E_RANGE;
    return EP_OK;
}

ep_err ep_hpx_map_build(ep_hpx_map *m, const ep_image *src, unsigned order, uint64_t *work, size_t words)
{
    uint32_t w, h, v, u;
    unsigned ps, S;
    int32_t *trig;
    uint64_t tot[4] = {0, 0, 0, 0};
    ep_err e;
    if (!m || !src || !src->px || !work) return EP_E_ARG;
    if ((e = hpx_check(src, order)) != EP_OK) return e;
    if (words < ep_hpx_map_words(order, src->w)) return EP_E_SPACE;
    w = src->w; h = src->h;
    ps = hpx_begin(m, src, order, hpx_subsamples(src, order), work, 1);
    S = m->subsamples;
    trig = (int32_t *)(work + hpx_sums_words(m->npix));
    for (u = 0; u < w; u++) hpx_columns(u, w, S, trig + 3 * S * u);
    for (v = 0; v < h; v++) {
        uint32_t share = ep_row_share_q31((uint16_t)v, (uint16_t)h, src->layout);
        const uint32_t *row = src->px + (size_t)v * w * 3;
        hpx_ring ring[8];
        int32_t st[8];
        hpx_rows(order, v, h, src->layout, S, ring, st);
        for (u = 0; u < w; u++) {
            ep_hpx_tap tap[64];
            uint64_t pw[4];
            if (!hpx_power(row + u * 3, share, ps, pw, tot, 0)) continue;
            hpx_pixel_taps(ring, st, trig + 3 * S * u, S, tap);
            hpx_add(m, tap, pw);
        }
    }
    return hpx_end(m, src, ps, tot, 1);
}

/* ---- A table of taps, for a source of one size frame after frame */

/* Every source pixel's taps, counted (out NULL) or written; returns how many. */
static size_t hpx_table_walk(unsigned order, uint16_t w, uint16_t h, uint8_t layout, unsigned S, ep_hpx_tap *out, size_t cap)
{
    size_t n = 0;
    uint32_t u, v;
    for (v = 0; v < h; v++) {
        hpx_ring ring[8];
        int32_t st[8];
        hpx_rows(order, v, h, layout, S, ring, st);
        for (u = 0; u < w; u++) {
            ep_hpx_tap tap[64];
            int32_t trig[24];
            unsigned k, j;
            hpx_columns(u, w, S, trig);
            k = hpx_pixel_taps(ring, st, trig, S, tap);
            for (j = 0; j < k; j++) tap[j].pixel = v * w + u;
            if (out && n + k <= cap) memcpy(out + n, tap, k * sizeof *tap);
            n += k;
        }
    }
    return n;
}

/* A w x h source as a table sees it, its size alone (all hpx_check and hpx_subsamples read). */
static ep_err hpx_table_source(ep_image *im, unsigned order, uint16_t w, uint16_t h, uint8_t layout)
{
    memset(im, 0, sizeof *im);
    im->w = w; im->h = h; im->layout = layout;
    return hpx_check(im, order);
}

/* Whether tap a goes after tap b: by cell, then by source pixel. */
static int hpx_tap_after(const ep_hpx_tap *a, const ep_hpx_tap *b) { return a->cell != b->cell ? a->cell > b->cell : a->pixel > b->pixel; }

/* Moves tap root of the heap t[0, n) down below its larger children. */
static void hpx_sift(ep_hpx_tap *t, size_t root, size_t n)
{
    size_t child;
    for (; (child = 2 * root + 1) < n; root = child) {
        ep_hpx_tap x;
        if (child + 1 < n && hpx_tap_after(&t[child + 1], &t[child])) child++;
        if (!hpx_tap_after(&t[child], &t[root])) return;
        x = t[root]; t[root] = t[child]; t[child] = x;
    }
}

/* Heap sort of the taps into order of cell: in place and O(n log n), once a table. */
static void hpx_taps_sort(ep_hpx_tap *t, size_t n)
{
    size_t k, end;
    for (k = n / 2; k-- > 0;) hpx_sift(t, k, n);
    for (end = n; end-- > 1;) {
        ep_hpx_tap x = t[0];
        t[0] = t[end]; t[end] = x;
        hpx_sift(t, 0, end);
    }
}

size_t ep_hpx_apply_words(unsigned order, uint16_t w, uint16_t h)
{
    if (order > EP_HPX_MAX_ORDER || !w || !h) return 0;
    return EP_HPX_APPLY_WORDS(order, w, h);
}

/* The points a side a table takes: as asked, or as many as the grid needs (0). */
static unsigned hpx_table_points(const ep_image *im, unsigned order, unsigned points) { return points ? points : hpx_subsamples(im, order); }

size_t ep_hpx_table_taps(unsigned order, uint16_t w, uint16_t h, uint8_t layout, unsigned points)
{
    ep_image im;
    if (points > 8 || hpx_table_source(&im, order, w, h, layout) != EP_OK) return 0;
    return hpx_table_walk(order, w, h, layout, hpx_table_points(&im, order, points), NULL, 0);
}

ep_err ep_hpx_table_build(ep_hpx_table *t, unsigned order, uint16_t w, uint16_t h, uint8_t layout, unsigned points, ep_hpx_tap *taps,
                          size_t cap)
{
    ep_image im;
    size_t n;
    ep_err e;
    if (!t || !taps) return EP_E_ARG;
    if ((e = hpx_table_source(&im, order, w, h, layout)) != EP_OK) return e;
    memset(t, 0, sizeof *t);
    t->order = order; t->w = w; t->h = h; t->layout = layout;
    if (points > 8) return EP_E_RANGE;
    t->subsamples = (uint8_t)hpx_table_points(&im, order, points);
    n = hpx_table_walk(order, w, h, layout, t->subsamples, taps, cap);
    if (n > cap) return EP_E_SPACE;
    hpx_taps_sort(taps, n);
    t->tap = taps;
    t->count = (uint32_t)n;
    return EP_OK;
}

ep_err ep_hpx_map_apply(ep_hpx_map *m, const ep_hpx_table *t, const ep_image *src, uint64_t *work, size_t words)
{
    const ep_hpx_tap *tap, *end;
    uint64_t tot[4] = {0, 0, 0, 0}, *split, *q;
    uint64_t a0 = 0, a1 = 0, a2 = 0, a3 = 0, b0 = 0, b1 = 0, b2 = 0; /* the sums so far (moments as unsigned: the same bits) */
    uint64_t *s0, *s1, *s2, *s3, *m0, *m1, *m2;
    uint32_t v, u, S2, i = 0;
    unsigned ps, sh;
    if (!m || !t || !t->tap || !src || !src->px || !work) return EP_E_ARG;
    if (src->w != t->w || src->h != t->h || src->layout != t->layout) return EP_E_ARG; /* the table is for another size */
    if (t->subsamples < 1 || t->subsamples > 8) return EP_E_ARG; /* not a table ep_hpx_table_build made */
    if (words < ep_hpx_apply_words(t->order, t->w, t->h)) return EP_E_SPACE;
    ps = hpx_begin(m, src, t->order, t->subsamples, work, 0);
    S2 = (uint32_t)t->subsamples * t->subsamples;
    split = work + hpx_sums_words(m->npix);
    /* each source pixel's power, as hpx_add takes it (each tap adds it times its points) */
    for (v = 0, q = split; v < src->h; v++) {
        uint32_t share = ep_row_share_q31((uint16_t)v, src->h, src->layout);
        const uint32_t *row = src->px + (size_t)v * src->w * 3;
        for (u = 0; u < src->w; u++, q += 4) (void)hpx_power(row + u * 3, share, ps, q, tot, 1); /* all 0 for a dark pixel */
    }
    /* then the cells in order: each prefix sum is the total of the taps before it, so nothing
       is cleared first; tot[3] is the build's luminance total, the moments' shift */
    m->mom_shift = hpx_mom_shift(tot[3] * S2);
    s0 = m->sum[0]; s1 = m->sum[1]; s2 = m->sum[2]; s3 = m->sum[3];
    m0 = (uint64_t *)m->mom[0]; m1 = (uint64_t *)m->mom[1]; m2 = (uint64_t *)m->mom[2];
    sh = m->mom_shift;
#define FILL_TO(last) for (; i <= (last); i++) { s0[i] = a0; s1[i] = a1; s2[i] = a2; s3[i] = a3; m0[i] = b0; m1[i] = b1; m2[i] = b2; }
    for (tap = t->tap, end = tap + t->count; tap < end; tap++) {
        uint32_t n = tap->points;
        uint64_t y;
        int64_t ys;
        FILL_TO(tap->cell) /* the prefix sums up to this tap's cell: the totals so far */
        q = split + 4 * (size_t)tap->pixel;
        a0 += q[0] * n; a1 += q[1] * n; a2 += q[2] * n;
        y = q[3] * n;
        a3 += y;
        ys = (int64_t)(y >> sh);
        b0 += (uint64_t)((ys * tap->d_q30[0] + (1 << 29)) >> 30);
        b1 += (uint64_t)((ys * tap->d_q30[1] + (1 << 29)) >> 30);
        b2 += (uint64_t)((ys * tap->d_q30[2] + (1 << 29)) >> 30);
    }
    FILL_TO(m->npix) /* and past the last tap, the totals to the end */
#undef FILL_TO
    return hpx_end(m, src, ps, tot, 0);
}

ep_err ep_hpx_map_finish(ep_hpx_map *m)
{
    unsigned c;
    if (!m || !m->sum[0]) return EP_E_ARG;
    m->cut_n = 0;
    /* prefix sums, in place, one array at a time; npix is a multiple of 12, so four entries a
       step need no tail (moments are summed as unsigned: the same bits, and no signed overflow) */
    for (c = 0; c < 7; c++) {
        uint64_t *p = hpx_array(m, c) + 1, *end = p + m->npix, acc = 0;
        for (; p < end; p += 4) {
            p[0] = acc += p[0];
            p[1] = acc += p[1];
            p[2] = acc += p[2];
            p[3] = acc += p[3];
        }
    }
    return EP_OK;
}

/* ===================================================================== */
/* 13. The Q2-Tree, and an automatic light count                         */
/* ===================================================================== */
/* Algorithm 1: leaves in a max-heap by importance p = L^a · dω^b, compared as logarithms:
 * log2 p = a·log2 L + b·log2 dω, and dω of a level-j quad is (π/3)·4^-j, so with the common
 * constant dropped the key is a·log2 L − 2b·j. */

uint32_t ep_q2_count(uint32_t n) { return EP_Q2_COUNT(n); }

uint32_t ep_q2_nodes(uint32_t n) { return EP_Q2_NODES(n); }

/* The quad's nested range at the map's order. */
static void q2_range(const ep_hpx_map *m, const ep_q2node *q, uint32_t *lo, uint32_t *hi)
{
    unsigned sh = 2 * (m->order - q->level);
    *lo = q->idx << sh;
    *hi = (q->idx + 1) << sh;
}

static uint64_t q2_sum(const ep_hpx_map *m, unsigned c, uint32_t lo, uint32_t hi) { return hpx_range(m, c, lo, hi); }

#define Q2_DARK (INT64_MIN / 4) /* the importance of a quad without light: it is never split */

/* The importance of a level-`level` quad of luminance y (any unit: a unit only shifts every key alike). */
static int64_t q2_key(uint64_t y, int32_t a_q16, int32_t b_q16, unsigned level)
{
    if (!y) return Q2_DARK;
    return ((a_q16 * log2_q16(y)) >> 16) - 2 * (int64_t)b_q16 * level;
}

static int64_t q2_importance(const ep_hpx_map *m, int32_t a_q16, int32_t b_q16, uint32_t idx, unsigned level)
{
    ep_q2node q;
    uint32_t lo, hi;
    q.idx = idx; q.level = (uint8_t)level;
    q2_range(m, &q, &lo, &hi);
    return q2_key(q2_sum(m, 3, lo, hi), a_q16, b_q16, level);
}

static int64_t q2_prio(const ep_q2tree *t, const ep_q2node *q) { return q2_importance(t->map, t->a_q16, t->b_q16, q->idx, q->level); }

/* Heap order: higher importance first; ties to the lower level, then the lower index.
 * (Comparators take the map's order, which only the position order below needs.) */
static int q2_before(const ep_q2node *a, const ep_q2node *b, unsigned order)
{
    (void)order;
    if (a->prio != b->prio) return a->prio > b->prio;
    if (a->level != b->level) return a->level < b->level;
    return a->idx < b->idx;
}

static void q2_sift_down(ep_q2node *h, uint32_t n, uint32_t i, int (*before)(const ep_q2node *, const ep_q2node *, unsigned),
                         unsigned order)
{
    for (;;) {
        uint32_t l = 2 * i + 1, r = l + 1, best = i;
        ep_q2node t;
        if (l < n && before(&h[l], &h[best], order)) best = l;
        if (r < n && before(&h[r], &h[best], order)) best = r;
        if (best == i) return;
        t = h[i]; h[i] = h[best]; h[best] = t;
        i = best;
    }
}

static void q2_push(ep_q2node *h, uint32_t *n, ep_q2node q)
{
    uint32_t i = (*n)++;
    h[i] = q;
    while (i && q2_before(&h[i], &h[(i - 1) / 2], 0)) {
        ep_q2node t = h[i]; h[i] = h[(i - 1) / 2]; h[(i - 1) / 2] = t;
        i = (i - 1) / 2;
    }
}

/* Nested position order (the start of each quad's range at the finest level): the inverse
 * of "before" for a max-heap used as a sort, so the sorted array ascends. */
static int q2_later(const ep_q2node *a, const ep_q2node *b, unsigned order)
{
    return (a->idx << 2 * (order - a->level)) > (b->idx << 2 * (order - b->level));
}

/* A deterministic jitter in [−side/16, side/16) from the quad's identity (a 32-bit mix):
 * enough to break the grid's regularity; a quarter of the side, at 63 lights a 15° move,
 * doubled the diffuse error of the centres on the six maps (1.5% to 3.0%). */
static int32_t q2_jitter(uint32_t idx, unsigned level, unsigned axis, uint32_t side)
{
    uint32_t x = idx * 0x9E3779B9u ^ (level * 0x85EBCA6Bu) ^ (axis * 0xC2B2AE35u);
    x ^= x >> 16; x *= 0x7FEB352Du; x ^= x >> 15; x *= 0x846CA68Bu; x ^= x >> 16;
    return (int32_t)((uint64_t)x * (side / 8) >> 32) - (int32_t)(side / 16);
}

/* A quad's light direction: its energy centroid (the normalised first moment), or where
 * the quad holds no light, or by request, its centre (jittered for EP_PLACE_CENTRE). */
static void q2_dir(const int64_t mv[3], uint32_t idx, unsigned level, uint8_t placement, int32_t d[3])
{
    if (placement == EP_PLACE_CENTROID && vec_normalize(mv, d)) return;
    {
        unsigned face = idx >> (2 * level);
        uint32_t local = idx & ((1u << (2 * level)) - 1u), side = (1u << 30) >> level;
        uint32_t fx = compress_bits(local) * side + side / 2, fy = compress_bits(local >> 1) * side + side / 2;
        if (placement == EP_PLACE_CENTRE) {
            fx = (uint32_t)((int32_t)fx + q2_jitter(idx, level, 0, side));
            fy = (uint32_t)((int32_t)fy + q2_jitter(idx, level, 1, side));
        }
        ep_hpx_face_dir(face, fx, fy, d, NULL, NULL);
    }
}

/* One light from a quad's sums: rgb at the set's shift, direction by placement. */
static void q2_light(const uint64_t sum[3], const int64_t mv[3], uint32_t idx, unsigned level, uint8_t placement,
                     uint32_t unit_mant, unsigned sh, ep_light *l)
{
    unsigned c;
    for (c = 0; c < 3; c++) l->rgb[c] = (uint32_t)mulshr_u64(sum[c], unit_mant, sh);
    q2_dir(mv, idx, level, placement, l->dir_q30);
}

/* The one shift of a light set: the largest channel times unit_mant fits 31 bits. */
static unsigned q2_set_shift(uint64_t peak)
{
    unsigned len = bitlen64(peak) + 32;
    return len > 31 ? len - 31 : 0;
}

/* The tree's lights, at a shift that also fits channels up to peak (lights to be added). */
static ep_err q2_lights_peak(const ep_q2tree *t, uint8_t placement, uint64_t peak, ep_lightset *out)
{
    const ep_hpx_map *m;
    uint32_t i, lo, hi;
    unsigned c, sh;
    uint32_t lit = 0;
    if (!t || !t->map || !t->node || !out || !out->light || placement > EP_PLACE_CENTRE) return EP_E_ARG;
    m = t->map;
    for (i = 0; i < t->count; i++) {
        q2_range(m, &t->node[i], &lo, &hi);
        lit += q2_sum(m, 3, lo, hi) != 0;
        for (c = 0; c < 3; c++) if (q2_sum(m, c, lo, hi) > peak) peak = q2_sum(m, c, lo, hi);
    }
    if (lit > out->cap) return EP_E_SPACE;
    sh = q2_set_shift(peak);
    out->rgb_log2 = (int16_t)(m->unit_log2 + (int)sh);
    out->method = EP_METHOD_Q2TREE;
    out->count = 0;
    for (i = 0; i < t->count; i++) {
        uint64_t sum[3];
        int64_t mv[3];
        q2_range(m, &t->node[i], &lo, &hi);
        for (c = 0; c < 3; c++) { sum[c] = q2_sum(m, c, lo, hi); mv[c] = hpx_mom_range(m, c, lo, hi); }
        if (!q2_sum(m, 3, lo, hi)) continue; /* a dark quad (below a hemisphere probe's horizon) gives no light */
        q2_light(sum, mv, t->node[i].idx, t->node[i].level, placement, m->unit_mant, sh, &out->light[out->count++]);
    }
    return t->n && out->count > t->n ? ep_lights_reduce(out, t->n) : EP_OK; /* below the 12 base quads */
}

ep_err ep_q2_lights(const ep_q2tree *t, uint8_t placement, ep_lightset *out) { return q2_lights_peak(t, placement, 0, out); }

/* The automatic light count: the lights' irradiance on a fixed set of Fibonacci normals,
 * updated split by split, against the map's level-5 quads as point lights. */

#define GOLDEN_TURN 2654435769u /* (√5 − 1)/2 of a turn, 2^32 = one turn */

/* A quad's light, as the estimate sees it: weight Y >> mom_shift, the units of the moments. */
static void auto_light(const ep_hpx_map *m, uint32_t idx, unsigned level, uint8_t placement, int64_t *w, int32_t d[3])
{
    ep_q2node q;
    uint32_t lo, hi;
    int64_t mv[3];
    unsigned c;
    q.idx = idx; q.level = (uint8_t)level;
    q2_range(m, &q, &lo, &hi);
    for (c = 0; c < 3; c++) mv[c] = hpx_mom_range(m, c, lo, hi);
    q2_dir(mv, idx, level, placement, d);
    *w = (int64_t)(q2_sum(m, 3, lo, hi) >> m->mom_shift);
}

/* Adds (sign +1) or removes (−1) a quad's light at every normal of the estimate. */
static void auto_apply(ep_q2auto *a, const ep_hpx_map *m, uint32_t idx, unsigned level, uint8_t placement, int sign)
{
    int64_t w;
    int32_t d[3];
    unsigned k;
    auto_light(m, idx, level, placement, &w, d);
    if (!w) return;
    for (k = 0; k < EP_AUTO_NORMALS; k++) {
        int64_t dot = ((int64_t)a->normal[k][0] * d[0] + (int64_t)a->normal[k][1] * d[1] + (int64_t)a->normal[k][2] * d[2]) >> 30;
        if (dot > 0) a->est[k] += sign * ((w * dot) >> 30); /* w < 2^32, dot ≤ 2^30 */
    }
}

/* Relative RMS of the estimate against the truth, in parts per million. */
static uint32_t auto_error(const ep_q2auto *a)
{
    int64_t peak = 1, mean = 0;
    uint64_t sq = 0, rms;
    unsigned k, sh;
    for (k = 0; k < EP_AUTO_NORMALS; k++) if (a->truth[k] > peak) peak = a->truth[k];
    sh = bitlen64((uint64_t)peak) > 25 ? bitlen64((uint64_t)peak) - 25 : 0; /* 1024 squares of 26 bits fit */
    for (k = 0; k < EP_AUTO_NORMALS; k++) {
        int64_t t = a->truth[k] >> sh, e = (a->est[k] >> sh) - t;
        if (e > ((int64_t)1 << 26)) e = (int64_t)1 << 26;
        if (e < -((int64_t)1 << 26)) e = -((int64_t)1 << 26);
        sq += (uint64_t)(e * e);
        mean += t;
    }
    mean /= EP_AUTO_NORMALS;
    rms = ep_isqrt64(sq / EP_AUTO_NORMALS);
    if (mean <= 0) return 0;
    return sat_u32(rms * 1000000u / (uint64_t)mean);
}

static void auto_start(ep_q2auto *a, const ep_hpx_map *m, uint8_t placement)
{
    uint32_t i, k;
    unsigned tl = m->order; /* the truth at the map's own resolution */
    for (k = 0; k < EP_AUTO_NORMALS; k++) { /* the Fibonacci sphere */
        int32_t z = (int32_t)(Q30_ONE - (int64_t)(2 * k + 1) * Q30_ONE / EP_AUTO_NORMALS);
        uint32_t st = ep_isqrt64((uint64_t)((int64_t)Q30_ONE * Q30_ONE - (int64_t)z * z));
        /* φ = 1.618…·(k + 0.5) turns: (k + 0.5) whole turns leave half a turn, plus 0.618…·(k + 0.5) */
        uint32_t phi = (1u << 31) + (uint32_t)(((2 * (uint64_t)k + 1) * GOLDEN_TURN) >> 1);
        a->normal[k][0] = mul_q30((int32_t)st, ep_cos_q30(phi));
        a->normal[k][1] = mul_q30((int32_t)st, ep_sin_q30(phi));
        a->normal[k][2] = z;
        a->truth[k] = a->est[k] = 0;
    }
    /* the truth: every quad of level tl at its centroid, summed into est, then moved over */
    for (i = 0; i < (12u << 2 * tl); i++) auto_apply(a, m, i, tl, EP_PLACE_CENTROID, 1);
    for (k = 0; k < EP_AUTO_NORMALS; k++) { a->truth[k] = a->est[k]; a->est[k] = 0; }
    for (i = 0; i < 12; i++) auto_apply(a, m, i, 0, placement, 1);
    a->error_ppm = auto_error(a);
}

/* Algorithm 1: split the most important leaf while fewer than `want` leaves exist and, with
 * an estimate a, while its error is above the tolerance; then sort the leaves into nested
 * order. Leaves at full depth retire to the end of the array. */
static ep_err q2_grow(ep_q2tree *t, const ep_hpx_map *m, uint32_t want, ep_q2node *nodes, uint32_t cap,
                      ep_q2auto *a, uint32_t tolerance_ppm, uint8_t placement)
{
    uint32_t heap = 0, done = 0, lit = 0, i, klit;
    int full = 0;
    if (!t->a_q16 && !t->b_q16) { t->a_q16 = 65536; t->b_q16 = 16384; }
    t->map = m; t->node = nodes; t->cap = cap;
    for (i = 0; i < 12; i++) {
        ep_q2node q;
        q.idx = i; q.level = 0;
        q.prio = q2_prio(t, &q);
        lit += q.prio != Q2_DARK;
        q2_push(nodes, &heap, q);
    }
    if (a) auto_start(a, m, placement);
    /* the count is of leaves with light: a dark quad (a hemisphere probe's south) costs none */
    while (heap && lit < want && (!a || a->error_ppm > tolerance_ppm)) {
        ep_q2node top = nodes[0], kid[4];
        nodes[0] = nodes[--heap];
        q2_sift_down(nodes, heap, 0, q2_before, 0);
        if (top.level >= m->order || top.prio == Q2_DARK) { nodes[cap - 1 - done++] = top; continue; }
        for (i = 0, klit = 0; i < 4; i++) {
            kid[i].level = (uint8_t)(top.level + 1);
            kid[i].idx = top.idx * 4 + i;
            kid[i].prio = q2_prio(t, &kid[i]);
            klit += kid[i].prio != Q2_DARK;
        }
        if (lit - 1 + klit > want) { q2_push(nodes, &heap, top); break; } /* the split would pass the count: n is a cap */
        if (heap + done + 4 > cap) { q2_push(nodes, &heap, top); full = 1; break; } /* no room for the children */
        if (a) auto_apply(a, m, top.idx, top.level, placement, -1);
        lit += klit - 1;
        for (i = 0; i < 4; i++) {
            q2_push(nodes, &heap, kid[i]);
            if (a) auto_apply(a, m, kid[i].idx, kid[i].level, placement, 1);
        }
        if (a) a->error_ppm = auto_error(a);
    }
    if (a) a->met = a->error_ppm <= tolerance_ppm;
    memmove(nodes + heap, nodes + cap - done, done * sizeof *nodes); /* the regions may overlap */
    t->count = heap + done;
    /* heapsort into nested order, so lights come out in a fixed spatial order */
    for (i = t->count / 2; i-- > 0;) q2_sift_down(nodes, t->count, i, q2_later, m->order);
    for (i = t->count; i-- > 1;) {
        ep_q2node x = nodes[0]; nodes[0] = nodes[i]; nodes[i] = x;
        q2_sift_down(nodes, i, 0, q2_later, m->order);
    }
    t->lit = lit;
    /* out of room before the count was reached: the tree is whole, with fewer lights than asked */
    return full && !a ? EP_E_SPACE : EP_OK;
}

/* The importance exponents in their documented range, 0 ≤ a, b ≤ 16 (Q16): an uninitialised
 * struct is refused, not taken. */
static int q2_exponents_ok(int32_t a_q16, int32_t b_q16) { return a_q16 >= 0 && a_q16 <= (16 << 16) && b_q16 >= 0 && b_q16 <= (16 << 16); }

ep_err ep_q2_build(ep_q2tree *t, const ep_hpx_map *m, uint32_t n, ep_q2node *nodes, uint32_t cap)
{
    if (!t || !m || !nodes || !m->sum[0] || !q2_exponents_ok(t->a_q16, t->b_q16)) return EP_E_ARG;
    if (n == 0) return EP_E_ARG;
    if (n > EP_MAX_LIGHTS) return EP_E_RANGE;
    if (cap < ep_q2_count(n)) return EP_E_SPACE;
    if (!hpx_range(m, 3, 0, m->npix)) return EP_E_EMPTY;
    t->n = n;
    return q2_grow(t, m, ep_q2_count(n), nodes, cap, NULL, 0, 0);
}

ep_err ep_q2_build_auto(ep_q2tree *t, const ep_hpx_map *m, uint32_t tolerance_ppm, uint32_t max, uint8_t placement,
                        ep_q2node *nodes, uint32_t cap, ep_q2auto *a)
{
    uint32_t limit;
    if (!t || !m || !nodes || !a || !m->sum[0] || placement > EP_PLACE_CENTRE || !q2_exponents_ok(t->a_q16, t->b_q16)) return EP_E_ARG;
    if (cap < 12) return EP_E_SPACE;
    if (!hpx_range(m, 3, 0, m->npix)) return EP_E_EMPTY;
    limit = ep_q2_count(max < cap ? max : cap);
    if (limit > EP_MAX_LIGHTS) limit = ep_q2_count(EP_MAX_LIGHTS);
    t->n = 0;
    /* aim 3% under the tolerance: the estimate sees the map on its grid, and came within
       2.3% of DESIGN.md's metric on the six maps, so the result keeps the tolerance itself */
    return q2_grow(t, m, limit, nodes, cap, a, (uint32_t)((uint64_t)tolerance_ppm * 97 / 100), placement);
}

/* ===================================================================== */
/* 14. The compact tree                                                   */
/* ===================================================================== */
/* Values are the map's sums shifted right so the brightest leaf fits 32 bits (2^-32 of it
 * is the resolution), then written as varints: a dim leaf costs a byte or two. */
/* Both the writer and the parser walk the tree in pre-order without recursion: from a node,
 * the next is its first child (when split), else its next sibling, climbing while the
 * node is a fourth child; the walk ends after base quad 11. */

/* The node after (level, idx) when it is not split; 0 at the end of the walk. */
static int q2_walk_next(unsigned *level, uint32_t *idx)
{
    while (*level > 0 && (*idx & 3) == 3) { (*level)--; *idx >>= 2; }
    (*idx)++;
    return !(*level == 0 && *idx >= 12);
}

static void out_u32le(ep_out *o, uint32_t v)
{
    uint8_t b[4];
    b[0] = (uint8_t)v; b[1] = (uint8_t)(v >> 8); b[2] = (uint8_t)(v >> 16); b[3] = (uint8_t)(v >> 24);
    out_bytes(o, b, 4);
}

static void out_varint(ep_out *o, uint64_t v)
{
    uint8_t b[10];
    size_t n = 0;
    do { b[n] = (uint8_t)(v & 0x7F); v >>= 7; if (v) b[n] |= 0x80; n++; } while (v);
    out_bytes(o, b, n);
}

/* What the writer writes from: a tree with its map, or a compact tree (a parsed or merged one). */
typedef struct {
    const ep_q2tree *t;
    const ep_q2compact *c;
} q2_src;

static uint32_t q2s_count(const q2_src *s) { return s->t ? s->t->count : s->c->count; }

static void q2s_leaf(const q2_src *s, uint32_t i, ep_q2leaf *l)
{
    const ep_hpx_map *m;
    uint32_t lo, hi;
    unsigned c;
    if (s->c) { *l = s->c->leaf[i]; return; }
    m = s->t->map;
    q2_range(m, &s->t->node[i], &lo, &hi);
    l->idx = s->t->node[i].idx;
    l->level = s->t->node[i].level;
    for (c = 0; c < 4; c++) l->sum[c] = q2_sum(m, c, lo, hi);
    for (c = 0; c < 3; c++) l->mom[c] = hpx_mom_range(m, c, lo, hi);
}

/* Version 1, or 2 with the frame id and capture time after the fixed header. */
static ep_err q2_write(const q2_src *s, int tagged, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx)
{
    ep_out o;
    ep_q2leaf l;
    uint8_t hdr[8], bits = 0;
    uint32_t i, p, count = q2s_count(s), unit_mant;
    unsigned c, level, vshift, nb = 0, order, base_shift;
    uint32_t idx;
    uint64_t peak = 0;
    int16_t unit_log2;
    if (count < 12 || (count - 12) % 3) return EP_E_ARG;
    if (s->t) { order = s->t->map->order; base_shift = 0; unit_mant = s->t->map->unit_mant; unit_log2 = s->t->map->unit_log2; hdr[7] = (uint8_t)s->t->map->mom_shift; }
    else { order = s->c->order; base_shift = s->c->value_shift; unit_mant = s->c->unit_mant; unit_log2 = s->c->unit_log2; hdr[7] = s->c->mom_shift; }
    for (i = 0; i < count; i++) {
        q2s_leaf(s, i, &l);
        for (c = 0; c < 4; c++) if (l.sum[c] > peak) peak = l.sum[c];
    }
    vshift = bitlen64(peak) > 32 ? bitlen64(peak) - 32 : 0;
    if (base_shift + vshift > 63) return EP_E_RANGE;
    o.fn = fn; o.ctx = ctx; o.err = EP_OK; o.n = 0;
    memcpy(hdr, "EPQ2", 4);
    hdr[4] = tagged ? 2 : 1; hdr[5] = (uint8_t)order; hdr[6] = 0;
    out_bytes(&o, hdr, 8);
    out_u32le(&o, unit_mant);
    hdr[0] = (uint8_t)((uint16_t)unit_log2 & 0xFF); hdr[1] = (uint8_t)((uint16_t)unit_log2 >> 8);
    hdr[2] = (uint8_t)(base_shift + vshift); hdr[3] = 0;
    out_bytes(&o, hdr, 4);
    out_u32le(&o, count);
    out_u32le(&o, 12 + 4 * ((count - 12) / 3)); /* every split adds four nodes and three leaves */
    if (tagged) {
        out_u32le(&o, frame);
        out_u32le(&o, (uint32_t)time_us);
        out_u32le(&o, (uint32_t)(time_us >> 32));
    }
    /* the structure: walk the tree, the sorted leaves telling where it stops splitting */
    level = 0; idx = 0; p = 0;
    for (;;) {
        int split;
        q2s_leaf(s, p < count ? p : 0, &l);
        split = p < count && !(l.level == level && l.idx == idx) && level < order;
        if (split) bits |= (uint8_t)(1u << nb);
        if (++nb == 8) { out_bytes(&o, &bits, 1); bits = 0; nb = 0; }
        if (split) { level++; idx *= 4; continue; } /* on to the first child */
        p++;
        if (!q2_walk_next(&level, &idx)) break;
    }
    if (nb) out_bytes(&o, &bits, 1);
    for (i = 0; i < count; i++) {
        q2s_leaf(s, i, &l);
        for (c = 0; c < 4; c++) out_varint(&o, l.sum[c] >> vshift);
        for (c = 0; c < 3; c++) { /* moments are already within 32 bits or so (Y >> mom_shift is): kept whole */
            int64_t v = l.mom[c];
            out_varint(&o, v < 0 ? ((uint64_t)(-(v + 1)) << 1) | 1u : (uint64_t)v << 1); /* zigzag */
        }
    }
    out_flush(&o);
    return o.err;
}

static ep_err q2_write_tree(const ep_q2tree *t, int tagged, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx)
{
    q2_src s;
    if (!t || !t->map || !t->node || !fn) return EP_E_ARG;
    s.t = t; s.c = NULL;
    return q2_write(&s, tagged, frame, time_us, fn, ctx);
}

ep_err ep_q2_write(const ep_q2tree *t, ep_write_fn fn, void *ctx) { return q2_write_tree(t, 0, 0, 0, fn, ctx); }

ep_err ep_q2_write_frame(const ep_q2tree *t, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx)
{
    return q2_write_tree(t, 1, frame, time_us, fn, ctx);
}

ep_err ep_q2c_write_frame(const ep_q2compact *c, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx)
{
    q2_src s;
    if (!c || !c->leaf || !fn || c->order > EP_HPX_MAX_ORDER) return EP_E_ARG;
    s.t = NULL; s.c = c;
    return q2_write(&s, 1, frame, time_us, fn, ctx);
}

static uint32_t rd_u32le(const uint8_t *p) { return p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24; }

/* A LEB128 varint of at most 10 bytes whose value fits 64 bits. */
static ep_err cur_varint(ep_cur *c, uint64_t *v)
{
    unsigned i;
    *v = 0;
    for (i = 0; i < 10; i++) {
        uint8_t b;
        if (!cur_avail(c, 1)) return cur_fail(c, EP_E_TRUNCATED, "the tree ends inside a value");
        b = c->buf[c->pos++];
        if (i == 9 && b > 1) return cur_fail(c, EP_E_FORMAT, "a value does not fit 64 bits");
        *v |= (uint64_t)(b & 0x7F) << (7 * i);
        if (!(b & 0x80)) return EP_OK;
    }
    return cur_fail(c, EP_E_FORMAT, "a value longer than 10 bytes");
}

ep_err ep_q2_parse(const uint8_t *buf, size_t len, ep_q2compact *out)
{
    ep_cur c;
    uint32_t leaves, nodes, i, n = 0, bit = 0, idx = 0;
    unsigned level = 0, k;
    size_t start;
    const uint8_t *bits;
    if (!out || !out->leaf || (!buf && len)) return EP_E_ARG;
    c.buf = buf; c.len = len; c.pos = 0; c.why = NULL;
    if (len < 24) return len >= 4 && memcmp(buf, "EPQ2", 4) ? EP_E_SIGNATURE : EP_E_TRUNCATED;
    if (memcmp(buf, "EPQ2", 4)) return EP_E_SIGNATURE;
    if ((buf[4] != 1 && buf[4] != 2) || buf[6] != 0) return EP_E_UNSUPPORTED;
    start = buf[4] == 2 ? 36 : 24; /* version 2 adds the frame id and capture time */
    if (len < start) return EP_E_TRUNCATED;
    if (buf[5] > EP_HPX_MAX_ORDER || buf[14] > 63 || buf[15]) return buf[15] ? EP_E_FORMAT : EP_E_RANGE;
    leaves = rd_u32le(buf + 16);
    nodes = rd_u32le(buf + 20);
    if (leaves < 12 || (leaves - 12) % 3 || nodes != 12 + 4 * ((leaves - 12) / 3)) return EP_E_FORMAT;
    if (leaves > EP_MAX_LIGHTS) return EP_E_RANGE;
    if (leaves > out->cap) return EP_E_SPACE;
    c.pos = start;
    if (!cur_avail(&c, (nodes + 7) / 8)) return EP_E_TRUNCATED;
    bits = buf + start;
    c.pos += (nodes + 7) / 8;
    /* replay the walk from the structure bits */
    for (;;) {
        int split;
        if (bit >= nodes) return EP_E_FORMAT;
        split = bits[bit / 8] >> (bit % 8) & 1;
        bit++;
        if (split) {
            if (level >= buf[5]) return EP_E_FORMAT; /* nothing splits below the finest level */
            level++; idx *= 4;
            continue;
        }
        if (n >= leaves) return EP_E_FORMAT;
        out->leaf[n].idx = idx;
        out->leaf[n].level = (uint8_t)level;
        n++;
        if (!q2_walk_next(&level, &idx)) break;
    }
    if (bit != nodes || n != leaves) return EP_E_FORMAT;
    for (i = 0; i < leaves; i++) {
        for (k = 0; k < 7; k++) {
            uint64_t v;
            ep_err e = cur_varint(&c, &v);
            if (e != EP_OK) return e;
            if (k < 4) out->leaf[i].sum[k] = v;
            else out->leaf[i].mom[k - 4] = (v & 1) ? -(int64_t)(v >> 1) - 1 : (int64_t)(v >> 1);
        }
    }
    if (c.pos != len) return EP_E_FORMAT;
    out->order = buf[5];
    out->mom_shift = buf[7];
    out->unit_mant = rd_u32le(buf + 8);
    out->unit_log2 = (int16_t)(uint16_t)(buf[12] | buf[13] << 8);
    out->value_shift = buf[14];
    out->count = leaves;
    out->frame = start == 36 ? rd_u32le(buf + 24) : 0;
    out->time_us = start == 36 ? rd_u32le(buf + 28) | (uint64_t)rd_u32le(buf + 32) << 32 : 0;
    return EP_OK;
}

ep_err ep_q2c_lights(const ep_q2compact *t, uint8_t placement, ep_lightset *out)
{
    uint64_t peak = 0;
    uint32_t i;
    unsigned c, sh;
    uint32_t lit = 0;
    if (!t || !t->leaf || !out || !out->light || placement > EP_PLACE_CENTRE) return EP_E_ARG;
    for (i = 0; i < t->count; i++) {
        lit += t->leaf[i].sum[3] != 0;
        for (c = 0; c < 3; c++) if (t->leaf[i].sum[c] > peak) peak = t->leaf[i].sum[c];
    }
    if (lit > out->cap) return EP_E_SPACE;
    sh = q2_set_shift(peak);
    out->rgb_log2 = (int16_t)(t->unit_log2 + (int)t->value_shift + (int)sh);
    out->method = EP_METHOD_Q2TREE;
    out->count = 0;
    for (i = 0; i < t->count; i++) {
        const ep_q2leaf *q = &t->leaf[i];
        if (!q->sum[3]) continue; /* as ep_q2_lights: a dark quad gives no light */
        q2_light(q->sum, q->mom, q->idx, q->level, placement, t->unit_mant, sh, &out->light[out->count++]);
    }
    return EP_OK;
}

/* ===================================================================== */
/* 15. The Q2-Tree for live sequences                                     */
/* ===================================================================== */
/* Two heaps with lazy deletion: splittable leaves, best first, and mergeable interior
 * nodes (all four children leaves), worst first. An entry carries its own key, so a stale
 * one (its node changed state, or its slot was reused) is recognised on the way out and
 * dropped; when a heap fills up it is rebuilt from the pool. Pool slots come in blocks of
 * four for the children of a split, kept on a free list when merged. */

#define Q2_FREE 0
#define Q2_LEAF 1
#define Q2_INTERIOR 2
#define Q2_NONE 0xFFFFFFFFu

uint32_t ep_q2dyn_nodes(uint32_t n) { return EP_Q2DYN_NODES(n); /* leaves and interior nodes */ }

ep_err ep_q2dyn_init(ep_q2dyn *d, ep_q2dnode *pool, ep_q2hent *leafheap, ep_q2hent *mergeheap, uint32_t cap)
{
    if (!d || !pool || !leafheap || !mergeheap || cap < 16) return EP_E_ARG;
    memset(d, 0, sizeof *d);
    d->pool = pool; d->leafheap = leafheap; d->mergeheap = mergeheap; d->cap = cap;
    d->free_block = Q2_NONE;
    return EP_OK;
}

/* The build's own order, so that the live tree and a rebuild agree on every tie. */
static int hent_before(const ep_q2hent *a, const ep_q2hent *b) { return q2_before(&a->key, &b->key, 0); }
static int hent_after(const ep_q2hent *a, const ep_q2hent *b) { return hent_before(b, a); }

static void hent_sift_down(ep_q2hent *h, uint32_t n, uint32_t i, int (*first)(const ep_q2hent *, const ep_q2hent *))
{
    for (;;) {
        uint32_t l = 2 * i + 1, r = l + 1, best = i;
        ep_q2hent t;
        if (l < n && first(&h[l], &h[best])) best = l;
        if (r < n && first(&h[r], &h[best])) best = r;
        if (best == i) return;
        t = h[i]; h[i] = h[best]; h[best] = t;
        i = best;
    }
}

static void hent_push(ep_q2hent *h, uint32_t *n, ep_q2hent e, int (*first)(const ep_q2hent *, const ep_q2hent *))
{
    uint32_t i = (*n)++;
    h[i] = e;
    while (i && first(&h[i], &h[(i - 1) / 2])) {
        ep_q2hent t = h[i]; h[i] = h[(i - 1) / 2]; h[(i - 1) / 2] = t;
        i = (i - 1) / 2;
    }
}

static ep_q2hent dyn_entry(const ep_q2dyn *d, uint32_t p)
{
    ep_q2hent e;
    e.key.prio = d->pool[p].prio; e.key.idx = d->pool[p].idx; e.key.level = d->pool[p].level; e.pool = p;
    return e;
}

static int dyn_splittable(const ep_q2dyn *d, uint32_t p)
{
    return d->pool[p].state == Q2_LEAF && d->pool[p].level < d->map->order && d->pool[p].prio != Q2_DARK;
}

static uint32_t dyn_lit(const ep_q2dyn *d, uint32_t p) { return d->pool[p].prio != Q2_DARK; }

/* Lit leaves among the four children of p. */
static uint32_t dyn_lit_children(const ep_q2dyn *d, uint32_t p)
{
    uint32_t c = d->pool[p].child;
    return dyn_lit(d, c) + dyn_lit(d, c + 1) + dyn_lit(d, c + 2) + dyn_lit(d, c + 3);
}

static int dyn_mergeable(const ep_q2dyn *d, uint32_t p)
{
    const ep_q2dnode *n = &d->pool[p];
    unsigned k;
    if (n->state != Q2_INTERIOR) return 0;
    for (k = 0; k < 4; k++) if (d->pool[n->child + k].state != Q2_LEAF) return 0;
    return 1;
}

/* Is the entry still about the node it names, in the state its heap wants? */
static int dyn_live(const ep_q2dyn *d, const ep_q2hent *e, int merge)
{
    const ep_q2dnode *n = &d->pool[e->pool];
    if (n->idx != e->key.idx || n->level != e->key.level || n->prio != e->key.prio) return 0;
    return merge ? dyn_mergeable(d, e->pool) : dyn_splittable(d, e->pool);
}

/* Both heaps afresh from the pool: after a new map, or when one fills up with stale entries. */
static void dyn_reheap(ep_q2dyn *d)
{
    uint32_t p, i;
    d->nheap_leaf = d->nheap_merge = 0;
    for (p = 0; p < d->used; p++) {
        if (dyn_splittable(d, p)) d->leafheap[d->nheap_leaf++] = dyn_entry(d, p);
        else if (dyn_mergeable(d, p)) d->mergeheap[d->nheap_merge++] = dyn_entry(d, p);
    }
    for (i = d->nheap_leaf / 2; i-- > 0;) hent_sift_down(d->leafheap, d->nheap_leaf, i, hent_before);
    for (i = d->nheap_merge / 2; i-- > 0;) hent_sift_down(d->mergeheap, d->nheap_merge, i, hent_after);
}

static void dyn_push(ep_q2dyn *d, uint32_t p, int merge)
{
    if ((merge ? d->nheap_merge : d->nheap_leaf) >= d->cap) dyn_reheap(d); /* the pool state already holds p */
    else if (merge) hent_push(d->mergeheap, &d->nheap_merge, dyn_entry(d, p), hent_after);
    else hent_push(d->leafheap, &d->nheap_leaf, dyn_entry(d, p), hent_before);
}

/* The best live entry of a heap, without removing it; Q2_NONE when there is none. */
static uint32_t dyn_top(ep_q2dyn *d, int merge)
{
    ep_q2hent *h = merge ? d->mergeheap : d->leafheap;
    uint32_t *n = merge ? &d->nheap_merge : &d->nheap_leaf;
    while (*n && !dyn_live(d, &h[0], merge)) {
        h[0] = h[--*n];
        hent_sift_down(h, *n, 0, merge ? hent_after : hent_before);
    }
    return *n ? h[0].pool : Q2_NONE;
}

/* Has an interior node's importance fallen by more than the hysteresis since it was split? With
 * slack, only such nodes (where the light went away) give up their splits while the slack lasts. */
static int dyn_fell(const ep_q2dyn *d, uint32_t p)
{
    return d->slack && d->pool[p].split_prio - (d->pool[p].prio + d->unit_prio) > d->hysteresis;
}

static int64_t dyn_prio(const ep_q2dyn *d, uint32_t idx, unsigned level) { return q2_importance(d->map, d->a_q16, d->b_q16, idx, level); }

/* Would splitting leaf p keep the lit leaves within limit? Its children are looked at only
 * near the limit, where dark ones make the gain less than three. */
static int dyn_fits(const ep_q2dyn *d, uint32_t p, uint32_t limit)
{
    uint32_t lit = d->nlit - dyn_lit(d, p), k;
    if (d->nlit + 3 <= limit) return 1;
    for (k = 0; k < 4; k++) lit += dyn_prio(d, d->pool[p].idx * 4 + k, d->pool[p].level + 1u) != Q2_DARK;
    return lit <= limit;
}

/* The most important leaf whose split keeps the lit leaves within limit, where the best one's
 * would not (its children all lit, a dark one's fewer): a scan of the leaf heap, near the end
 * only. With hysteresis only: at 0 the tree stays a rebuild's, which stops there. */
static uint32_t dyn_best_fit(const ep_q2dyn *d, uint32_t limit)
{
    uint32_t i, best = Q2_NONE;
    for (i = 0; i < d->nheap_leaf; i++) {
        const ep_q2hent *h = &d->leafheap[i];
        if (!dyn_live(d, h, 0) || !dyn_fits(d, h->pool, limit)) continue;
        if (best == Q2_NONE || hent_before(h, &d->leafheap[best])) best = i;
    }
    return best == Q2_NONE ? Q2_NONE : d->leafheap[best].pool;
}

static ep_err dyn_split(ep_q2dyn *d, uint32_t p)
{
    uint32_t c, k;
    if (d->free_block != Q2_NONE) { c = d->free_block; d->free_block = d->pool[c].child; }
    else if (d->used + 4 <= d->cap) { c = d->used; d->used += 4; }
    else return EP_E_SPACE;
    for (k = 0; k < 4; k++) {
        ep_q2dnode *n = &d->pool[c + k];
        n->idx = d->pool[p].idx * 4 + k;
        n->level = (uint8_t)(d->pool[p].level + 1);
        n->state = Q2_LEAF;
        n->parent = p;
        n->child = Q2_NONE;
        n->prio = dyn_prio(d, n->idx, n->level);
    }
    d->pool[p].state = Q2_INTERIOR;
    d->pool[p].split_prio = d->pool[p].prio + d->unit_prio; /* in absolute units: each map has its own */
    d->pool[p].child = c;
    d->nleaf += 3;
    d->nlit += dyn_lit_children(d, p) - dyn_lit(d, p);
    d->splits++;
    for (k = 0; k < 4; k++) if (dyn_splittable(d, c + k)) dyn_push(d, c + k, 0);
    dyn_push(d, p, 1);
    return EP_OK;
}

static void dyn_merge(ep_q2dyn *d, uint32_t p)
{
    uint32_t c = d->pool[p].child, k;
    d->nlit += dyn_lit(d, p) - dyn_lit_children(d, p);
    for (k = 0; k < 4; k++) d->pool[c + k].state = Q2_FREE;
    d->pool[c].child = d->free_block; /* the block goes on the free list */
    d->free_block = c;
    d->pool[p].state = Q2_LEAF;
    d->pool[p].child = Q2_NONE;
    d->nleaf -= 3;
    d->merges++;
    if (dyn_splittable(d, p)) dyn_push(d, p, 0);
    if (d->pool[p].parent != Q2_NONE && dyn_mergeable(d, d->pool[p].parent)) dyn_push(d, d->pool[p].parent, 1);
}

ep_err ep_q2dyn_update(ep_q2dyn *d, const ep_hpx_map *m, uint32_t n)
{
    uint32_t want, p, i;
    int full = 0;
    if (!d || !d->pool || !m || !m->sum[0] || !q2_exponents_ok(d->a_q16, d->b_q16)) return EP_E_ARG;
    if (n == 0) return EP_E_ARG;
    if (n > EP_MAX_LIGHTS) return EP_E_RANGE;
    if (d->used && d->map && d->map->order != m->order) return EP_E_ARG;
    if (!hpx_range(m, 3, 0, m->npix)) return EP_E_EMPTY;
    if (!d->a_q16 && !d->b_q16) { d->a_q16 = 65536; d->b_q16 = 16384; }
    d->map = m;
    d->splits = d->merges = 0;
    /* what the map's unit adds to every importance, a·log2(unit_mant · 2^unit_log2) */
    d->unit_prio = d->a_q16 * (log2_q16(m->unit_mant) + (int64_t)m->unit_log2 * 65536) / 65536;
    want = ep_q2_count(n);
    if (!d->used) { /* the 12 base quads */
        for (i = 0; i < 12; i++) {
            ep_q2dnode *q = &d->pool[i];
            q->idx = i; q->level = 0; q->state = Q2_LEAF; q->parent = Q2_NONE; q->child = Q2_NONE;
        }
        d->used = 12;
        d->nleaf = 12;
        d->nlit = 0;
    }
    d->nlit = 0;
    for (p = 0; p < d->used; p++) /* the new map's importances */
        if (d->pool[p].state != Q2_FREE) {
            d->pool[p].prio = dyn_prio(d, d->pool[p].idx, d->pool[p].level);
            if (d->pool[p].state == Q2_LEAF) d->nlit += dyn_lit(d, p);
        }
    dyn_reheap(d);
    /* first swap, while the best leaf beats the worst interior node: the tree becomes the
       most important splits for its size */
    for (;;) {
        uint32_t leaf, in = dyn_top(d, 1);
        ep_q2hent a, b;
        if (in != Q2_NONE && d->pool[in].prio == Q2_DARK) { dyn_merge(d, in); continue; } /* gone dark: no rebuild splits it */
        leaf = dyn_top(d, 0);
        if (leaf == Q2_NONE || in == Q2_NONE) break;
        a = dyn_entry(d, leaf); b = dyn_entry(d, in);
        if (d->hysteresis ? a.key.prio <= b.key.prio + d->hysteresis : !hent_before(&a, &b)) break;
        if (d->pool[leaf].parent == in) break; /* only with negative exponents, where importance can grow downwards */
        if (dyn_split(d, leaf) != EP_OK) { full = 1; break; } /* no room in the pool (dark quads): the tree stays whole */
        /* within the slack, a split takes no light from a quad whose light did not fall */
        if (d->nlit > want + d->slack || dyn_fell(d, in)) dyn_merge(d, in);
    }
    /* then to the fewest splits that give the asked count of lit leaves: splitting the best
       leaf or merging the worst interior node keeps the tree the most important for its size */
    while (d->nlit < want && (p = dyn_top(d, 0)) != Q2_NONE && (dyn_fits(d, p, want) || (d->hysteresis && (p = dyn_best_fit(d, want)) != Q2_NONE)))
        if (dyn_split(d, p) != EP_OK) { full = 1; break; } /* no room: whole, with fewer lights */
    while ((p = dyn_top(d, 1)) != Q2_NONE && (d->nlit > want + d->slack || dyn_fell(d, p)) &&
           d->nlit - dyn_lit_children(d, p) + dyn_lit(d, p) >= want)
        dyn_merge(d, p); /* and lights of the slack go back where light fell */
    while (d->nlit > want + d->slack && (p = dyn_top(d, 1)) != Q2_NONE)
        dyn_merge(d, p); /* the count and the slack are a cap, even where a merge gains less than a split cost */
    return full ? EP_E_SPACE : EP_OK;
}

ep_err ep_q2dyn_tree(const ep_q2dyn *d, ep_q2tree *t, ep_q2node *nodes, uint32_t cap)
{
    uint32_t p, k = 0, i;
    if (!d || !d->map || !t || !nodes) return EP_E_ARG;
    if (d->nleaf > cap) return EP_E_SPACE;
    /* depth-first from each base quad, children in order: that is nested order */
    for (i = 0; i < 12; i++) {
        p = i;
        for (;;) {
            const ep_q2dnode *q = &d->pool[p];
            if (q->state == Q2_INTERIOR) { p = q->child; continue; }
            nodes[k].idx = q->idx; nodes[k].level = q->level; nodes[k].prio = q->prio;
            k++;
            /* next: the sibling after p, climbing while p is a fourth child */
            while (p >= 12 && (d->pool[p].idx & 3) == 3) p = d->pool[p].parent;
            if (p < 12) break;
            p++;
        }
    }
    t->map = d->map; t->node = nodes; t->cap = cap; t->count = k; t->lit = d->nlit;
    t->a_q16 = d->a_q16; t->b_q16 = d->b_q16;
    t->n = 0; /* the update kept the count */
    return EP_OK;
}

/* ===================================================================== */
/* 16. Temporal filters                                                   */
/* ===================================================================== */
/* Two ways of keeping lights steady from frame to frame.
 * Hemigon's (Havran et al. 2005): sample i of one frame is sample i of the next, drawn from
 * the same quasi-random point, so each sample's trajectory can be low-passed (filter 2), and
 * so can the lights' total energy (filter 1). Both are weighted means over a short history,
 * the newest frame weighted 1 and each older one by a decay; they suppress flicker and
 * jitter, and lag behind abrupt changes by about the history's mean age, as the paper finds.
 * A live Q2-Tree's: a light is its leaf, which lives as long as the tree keeps that split, so
 * a light is smoothed against its own last output while its change is within what the sensor's
 * noise explains for that leaf, and taken as it is when the change is beyond it, with no lag. */

#define DEG_ANGLE 11930465u /* one degree as a binary angle, 2^32 / 360 */

void ep_filter_defaults(ep_filter_cfg *c)
{
    c->history = 4;
    c->energy_decay_q16 = 49152; /* 0.75 */
    c->motion_decay_q16 = 49152;
    c->horizon_z_q30 = -Q30_ONE; /* keep every light */
    c->cluster_angle = DEG_ANGLE;
}

ep_err ep_filter_init(ep_filter *f, const ep_filter_cfg *c)
{
    if (!f || !c) return EP_E_ARG;
    if (c->history < 1 || c->history > EP_FILTER_MAX_HISTORY || c->energy_decay_q16 > 65536 || c->motion_decay_q16 > 65536 ||
        c->horizon_z_q30 < -Q30_ONE || c->horizon_z_q30 > Q30_ONE || c->cluster_angle > 90 * DEG_ANGLE)
        return EP_E_ARG;
    memset(f, 0, sizeof *f);
    f->cfg = *c;
    return EP_OK;
}

static uint32_t light_luma(const ep_light *l) { return ep_luminance(l->rgb); }

/* The history slot of the frame k frames older than the newest. */
static unsigned filter_slot(const ep_filter *f, unsigned k) { return (f->head + f->cfg.history - k) % f->cfg.history; }

/* The history's weights, newest first: 1, d, d², ... in Q16. */
static void filter_weights(uint32_t decay_q16, unsigned frames, uint32_t w[EP_FILTER_MAX_HISTORY])
{
    unsigned k;
    w[0] = 65536;
    for (k = 1; k < frames; k++) w[k] = (uint32_t)(((uint64_t)w[k - 1] * decay_q16) >> 16);
}

/* Merges lights closer than angle into the first light of their group (leader clustering, in
 * order, O(n · groups)), at their luminance-weighted mean direction; returns the new count. */
static uint32_t cluster_lights(ep_light *l, uint32_t n, uint32_t angle, int64_t (*acc)[3])
{
    int32_t cos_max = ep_cos_q30(angle);
    uint32_t i, j, m = 0;
    unsigned c;
    for (i = 0; i < n; i++) {
        int64_t wy = (light_luma(&l[i]) >> 12) + 1; /* 20 bits: 1024 lights' weighted sums stay in 61 */
        for (j = 0; j < m; j++) {
            int64_t dot = (int64_t)l[i].dir_q30[0] * l[j].dir_q30[0] + (int64_t)l[i].dir_q30[1] * l[j].dir_q30[1] +
                          (int64_t)l[i].dir_q30[2] * l[j].dir_q30[2];
            if (dot >> 30 >= cos_max) break;
        }
        if (j == m) { /* a new group, led by this light */
            l[m] = l[i];
            for (c = 0; c < 3; c++) acc[m][c] = wy * l[i].dir_q30[c];
            m++;
            continue;
        }
        for (c = 0; c < 3; c++) {
            uint64_t s = (uint64_t)l[j].rgb[c] + l[i].rgb[c];
            l[j].rgb[c] = sat_u32(s);
            acc[j][c] += wy * l[i].dir_q30[c];
        }
    }
    for (j = 0; j < m; j++) vec_normalize(acc[j], l[j].dir_q30); /* the leader's direction stays if the sum is zero */
    return m;
}

ep_err ep_filter_apply(ep_filter *f, ep_lightset *ls)
{
    uint32_t w[EP_FILTER_MAX_HISTORY], i, n, keep;
    unsigned k, c, h;
    uint64_t ysum = 0;
    if (!f || !ls || !ls->light) return EP_E_ARG;
    n = ls->count;
    if (n > EP_FILTER_MAX_LIGHTS) return EP_E_RANGE;
    h = f->cfg.history;
    if (n != f->n) { f->n = n; f->frames = 0; } /* another sample count: sample i is no longer sample i */
    f->head = f->frames ? (uint8_t)((f->head + 1) % h) : 0;
    if (f->frames < h) f->frames++;
    /* the newest frame into the history: directions, and the energy as a 32-bit mantissa */
    for (i = 0; i < n; i++) {
        for (c = 0; c < 3; c++) f->dir[f->head][i][c] = ls->light[i].dir_q30[c];
        ysum += light_luma(&ls->light[i]);
    }
    {
        unsigned len = bitlen64(ysum), sh = len > 32 ? len - 32 : 0;
        f->energy_mant[f->head] = (uint32_t)(ysum >> sh);
        f->energy_log2[f->head] = (int16_t)(ls->rgb_log2 + (int)sh);
    }
    /* filter 2: each sample's direction, the weighted mean of its last positions */
    if (f->cfg.motion_decay_q16 && f->frames > 1) {
        filter_weights(f->cfg.motion_decay_q16, f->frames, w);
        for (i = 0; i < n; i++) {
            int64_t acc[3] = {0, 0, 0};
            for (k = 0; k < f->frames; k++) {
                const int32_t *d = f->dir[filter_slot(f, k)][i];
                for (c = 0; c < 3; c++) acc[c] += (int64_t)w[k] * d[c];
            }
            vec_normalize(acc, ls->light[i].dir_q30); /* opposite positions that cancel keep the newest */
        }
    }
    /* filter 1: the energy, the weighted mean of the last totals; the lights are scaled to it */
    if (f->cfg.energy_decay_q16 && f->frames > 1 && f->energy_mant[f->head]) {
        int top = -32768, e_r;
        uint64_t num = 0, wsum = 0;
        uint32_t r;
        filter_weights(f->cfg.energy_decay_q16, f->frames, w);
        for (k = 0; k < f->frames; k++) {
            unsigned s = filter_slot(f, k);
            if (f->energy_mant[s] && f->energy_log2[s] > top) top = f->energy_log2[s];
        }
        for (k = 0; k < f->frames; k++) {
            unsigned s = filter_slot(f, k), d = (unsigned)(top - f->energy_log2[s]);
            if (f->energy_mant[s]) num += (uint64_t)w[k] * (d >= 32 ? 0 : f->energy_mant[s] >> d); /* < 2^51 */
            wsum += w[k];
        }
        /* ratio = num · 2^top / (wsum · mant_now · 2^log2_now), as r · 2^e_r · 2^(top − log2_now) */
        r = muldiv_norm(num, 1, wsum * f->energy_mant[f->head], 31, &e_r);
        for (i = 0; i < n; i++)
            for (c = 0; c < 3; c++) ls->light[i].rgb[c] = sat_u32(((uint64_t)ls->light[i].rgb[c] * r) >> 31);
        ls->rgb_log2 = (int16_t)(ls->rgb_log2 + 31 + e_r + top - f->energy_log2[f->head]);
    }
    /* elimination of lights below the horizon or ground plane */
    for (i = keep = 0; i < n; i++)
        if (ls->light[i].dir_q30[2] >= f->cfg.horizon_z_q30) ls->light[keep++] = ls->light[i];
    ls->count = keep;
    if (f->cfg.cluster_angle) ls->count = cluster_lights(ls->light, ls->count, f->cfg.cluster_angle, f->acc);
    return EP_OK;
}

void ep_smooth_defaults(ep_smooth_cfg *c)
{
    c->keep_q16 = 61440; /* 15/16: noise falls to a quarter in frame-to-frame change */
    c->noise_q16 = 655;  /* 1%: a fused pixel's best exposure holds 1/8 to 1 of the full well */
    c->calm_q8 = 512;    /* 2 σ */
    c->real_q8 = 1024;   /* 4 σ */
}

ep_err ep_smooth_init(ep_smooth *s, const ep_smooth_cfg *c)
{
    if (!s || !c || c->keep_q16 > 65535 || c->noise_q16 > 65536 || c->calm_q8 >= c->real_q8 || c->real_q8 > 65536) return EP_E_ARG;
    memset(s, 0, sizeof *s);
    s->cfg = *c;
    return EP_OK;
}

/* rgb at exponent from, as a value at exponent to, saturated. */
static uint32_t rescale_u32(uint32_t v, int from, int to)
{
    int d = from - to;
    if (d >= 0) return d >= 32 ? (v ? 0xFFFFFFFFu : 0) : sat_u32((uint64_t)v << d);
    return -d >= 32 ? 0 : (uint32_t)shr_round(v, (unsigned)-d);
}

/* How far noise moves a leaf's light: its relative noise, Q16, when every pixel carries the
 * relative noise n (independent): n · √(Σ p²) / Σ p over the leaf's pixels p. */
static uint32_t leaf_noise_q16(const ep_hpx_map *m, uint32_t lo, uint32_t hi, uint32_t n_q16)
{
    uint64_t total = q2_sum(m, 3, lo, hi), sq = 0, s2;
    unsigned len = bitlen64(total), sh = len > 31 ? len - 31 : 0; /* (Σ p >> sh)² < 2^62, and so is Σ (p >> sh)² */
    const uint64_t *y = m->sum[3];
    uint64_t prev = y[lo];
    uint32_t i, r2_q30, j;
    if (!total) return n_q16; /* dark (below a hemisphere's horizon): r2 = 1, as the loop would find */
    for (i = lo; i < hi; i++) { /* each pixel's square, from one prefix sum a pixel */
        uint64_t next = y[i + 1], p = (next - prev) >> sh;
        sq += p * p;
        prev = next;
    }
    for (j = hpx_cuts_below(m, lo); j < m->cut_n && m->cut_pix[j] < hi; j++) { /* a cut pixel: what is left of it, in place of its whole */
        uint64_t whole = y[m->cut_pix[j] + 1] - y[m->cut_pix[j]], left = whole - (m->cut_sum[j + 1][3] - m->cut_sum[j][3]);
        sq += (left >> sh) * (left >> sh) - (whole >> sh) * (whole >> sh); /* modulo 2^64, the whole's square cancels exactly */
    }
    s2 = ((total >> sh) * (total >> sh)) >> 30;
    r2_q30 = s2 ? sat_u32(sq / s2) : (1u << 30);
    return (uint32_t)(((uint64_t)n_q16 * ep_isqrt64((uint64_t)r2_q30 << 2)) >> 16); /* √r2 in Q16 */
}

/* A light's angular spread, the RMS angle of its light about its centroid, in radians Q30: from
 * the mean resultant length R = |Σ Y d| / Σ Y of its moments mv (y is Σ Y in the moments' unit),
 * spread² ≈ 1 − R² (2 (1 − R) near R = 1, where concentrated light gives a small spread). Noise
 * moves the centroid by about the light's relative noise times this. */
static uint32_t spread_q30(uint64_t y, const int64_t mv[3])
{
    uint64_t r2 = 0;
    unsigned c, sh = bitlen64(y) > 32 ? bitlen64(y) - 32 : 0;
    if (!(y >> sh)) return 0;
    for (c = 0; c < 3; c++) { /* the centroid vector Σ (Y >> mom_shift) d / Σ (Y >> mom_shift), of length R, Q30 */
        uint64_t a = mag_i64(mv[c]) >> sh, u = a >= y >> sh ? 1u << 30 : (a << 30) / (y >> sh);
        r2 += u * u;
    }
    return r2 >= (1ull << 60) ? 0 : ep_isqrt64((1ull << 60) - r2);
}

static uint32_t leaf_spread_q30(const ep_hpx_map *m, uint32_t lo, uint32_t hi)
{
    int64_t mv[3];
    unsigned c;
    for (c = 0; c < 3; c++) mv[c] = hpx_mom_range(m, c, lo, hi);
    return spread_q30(q2_sum(m, 3, lo, hi) >> m->mom_shift, mv);
}

/* A leaf's key: its first pixel at the map's order. Leaves in nested order have rising keys. */
static uint32_t leaf_key(const ep_q2tree *t, const ep_q2node *q) { return q->idx << (2 * (t->map->order - q->level)); }

/* Was there a light with this key and level last frame? Keys rise, so j only moves on. */
static int smooth_find(const ep_smooth *s, uint32_t *j, uint32_t key, unsigned level)
{
    while (*j < s->n && s->key[*j] < key) (*j)++;
    return *j < s->n && s->key[*j] == key && s->level[*j] == level && s->cfg.keep_q16;
}

/* Light l against its last output j: smoothed while the change is within what its relative
 * noise sigma (and the centroid noise sigma · spread) explains, taken as it is beyond. */
static void smooth_light(ep_smooth *s, uint32_t j, uint32_t sigma_q16, uint32_t spread, int16_t rgb_log2, ep_light *l)
{
    const int32_t *pd = s->dir[j];
    uint32_t prgb[3], yp, yn, z_q8, take;
    uint64_t move_q30 = ((uint64_t)sigma_q16 * spread) >> 16, chord2 = 0, dy, keep = s->cfg.keep_q16;
    int64_t acc[3];
    unsigned c;
    for (c = 0; c < 3; c++) {
        int64_t dd = (int64_t)pd[c] - l->dir_q30[c];
        chord2 += (uint64_t)(dd * dd);
        prgb[c] = rescale_u32(s->rgb[j][c], s->rgb_log2, rgb_log2);
    }
    yp = ep_luminance(prgb); yn = ep_luminance(l->rgb);
    dy = yn > yp ? yn - yp : yp - yn;
    /* the change in σ, the larger of power and direction, Q8; σ is of this frame's light */
    z_q8 = sat_u32(yn && sigma_q16 ? (dy << 24) / ((uint64_t)yn * sigma_q16) : 0xFFFFFFFFu);
    if (move_q30) { uint32_t zd = sat_u32(((uint64_t)ep_isqrt64(chord2) << 8) / move_q30); if (zd > z_q8) z_q8 = zd; }
    else if (chord2) z_q8 = 0xFFFFFFFFu;
    /* the weight of the new value: 1 − keep while the change is calm, rising to 1 where it is real */
    if (z_q8 >= s->cfg.real_q8) take = 65536;
    else if (z_q8 <= s->cfg.calm_q8) take = (uint32_t)(65536 - keep);
    else take = (uint32_t)(65536 - keep + keep * (z_q8 - s->cfg.calm_q8) / (s->cfg.real_q8 - s->cfg.calm_q8));
    if (take == 65536) { s->reset++; return; }
    for (c = 0; c < 3; c++) {
        acc[c] = (int64_t)(65536 - take) * pd[c] + (int64_t)take * l->dir_q30[c];
        l->rgb[c] = (uint32_t)(((uint64_t)(65536 - take) * prgb[c] + (uint64_t)take * l->rgb[c] + 32768) >> 16);
    }
    vec_normalize(acc, l->dir_q30);
    s->kept++;
}

/* Smooths the tree's lights and after them, with lv, the live method's source lights (keyed
 * npix + the first pixel of its quad, after every leaf); then this frame's output becomes the next frame's reference. */
static ep_err smooth_run(ep_smooth *s, const ep_q2tree *t, const ep_live *lv, ep_lightset *ls)
{
    uint32_t i, j = 0, k = 0, lo, hi, nsrc = lv ? lv->ngrp : 0, npix;
    unsigned c;
    if (!s || !t || !t->map || !t->node || !ls || !ls->light) return EP_E_ARG;
    if (ls->count > EP_FILTER_MAX_LIGHTS || t->lit + nsrc != ls->count) return EP_E_ARG;
    npix = t->map->npix;
    s->kept = s->reset = 0;
    /* a leaf's key is its first pixel at the finest order, with its level: the leaves are in
       nested order, so last frame's and this frame's come sorted by it and meet in one walk */
    for (i = 0; i < t->count; i++) {
        const ep_q2node *q = &t->node[i];
        q2_range(t->map, q, &lo, &hi);
        if (!q2_sum(t->map, 3, lo, hi)) continue; /* dark: no light, as in ep_q2_lights */
        if (smooth_find(s, &j, leaf_key(t, q), q->level))
            smooth_light(s, j, leaf_noise_q16(t->map, lo, hi, s->cfg.noise_q16), leaf_spread_q30(t->map, lo, hi), ls->rgb_log2, &ls->light[k]);
        k++;
    }
    for (i = 0; i < nsrc; i++, k++)
        if (smooth_find(s, &j, npix + lv->grp_pix[i], lv->grp_level[i]))
            smooth_light(s, j, lv->grp_noise_q16[i], spread_q30(lv->grp_sum[i][3] >> t->map->mom_shift, lv->grp_mom[i]), ls->rgb_log2,
                         &ls->light[k]);
    for (i = k = 0; i < t->count; i++) {
        const ep_q2node *q = &t->node[i];
        q2_range(t->map, q, &lo, &hi);
        if (!q2_sum(t->map, 3, lo, hi)) continue;
        s->key[k] = leaf_key(t, q);
        s->level[k++] = q->level;
    }
    for (i = 0; i < nsrc; i++, k++) { s->key[k] = npix + lv->grp_pix[i]; s->level[k] = lv->grp_level[i]; }
    for (k = 0; k < ls->count; k++)
        for (c = 0; c < 3; c++) { s->dir[k][c] = ls->light[k].dir_q30[c]; s->rgb[k][c] = ls->light[k].rgb[c]; }
    s->n = ls->count;
    s->rgb_log2 = ls->rgb_log2;
    return EP_OK;
}

ep_err ep_smooth_apply(ep_smooth *s, const ep_q2tree *t, ep_lightset *ls) { return smooth_run(s, t, NULL, ls); }

/* Compact sources apart. A tree's lights sit at its leaves' centroids, which is exact for every
 * normal that sees a whole leaf and wrong near a leaf's horizon; and a bright source that moves
 * changes the tree's structure wherever it goes. So the light that a compact source adds to a
 * pixel becomes a light of its own, one a pixel, and the tree keeps what the pixel held before:
 *  - a pixel brighter than K times the map's mean pixel marks its 16 x 16 quad (at order 6,
 *    15°) as near a source. Where no quad is marked, every pixel's value is remembered;
 *  - in a marked quad, a pixel brighter than (1 + rim) times its remembered value, and by more
 *    than the mean pixel, holds source light: between that and twice that, the share above its
 *    remembered value moves linearly from the tree to its light, so nothing jumps as a source's
 *    edge crosses a pixel. The light is that share, at its centroid; the tree keeps the rest;
 *  - a quad marked when first seen has nothing remembered: its pixels above 4K times the mean
 *    are taken as sources on the mean of its pixels below K, the others as they are;
 *  - K follows the map's mean only when the mean moves by more than a factor 4, so that a lamp
 *    switching on elsewhere does not move pixels in or out of other sources.
 * So a still scene gives the tree what it gave without sources (but for cores seen at the start),
 * and a source that moves or switches on leaves the tree as it was. */

/* A pixel's power in channel c (R, G, B, Y), and its moment on axis c, from the prefix sums. */
#define PX(m, c, i) ((m)->sum[c][(i) + 1] - (m)->sum[c][i])
#define PX_MOM(m, c, i) ((int64_t)((uint64_t)(m)->mom[c][(i) + 1] - (uint64_t)(m)->mom[c][i]))

/* v · 2^d, saturated (d > 0) or rounded down (d < 0). */
static uint64_t shift_sat(uint64_t v, int d)
{
    if (d >= 0) return d >= 64 || v > (UINT64_MAX >> d) ? (v ? UINT64_MAX : 0) : v << d;
    return -d >= 64 ? 0 : v >> -d;
}

/* A remembered luminance in 32 bits: a 26-bit mantissa and a 6-bit exponent. */
static uint32_t mem_encode(uint64_t v)
{
    unsigned b = bitlen64(v), e = b > 26 ? b - 26 : 0;
    return (uint32_t)(e << 26) | (uint32_t)(v >> e);
}

static uint64_t mem_decode(uint32_t w) { return (uint64_t)(w & 0x3FFFFFFu) << (w >> 26); }

/* Pixel i's share of the power above its background b (Y, and R, G, B in the colour of rgb_y),
 * as source light k; the map is left as it is (sources_cut takes the lights out). */
static void source_take(ep_live *lv, const ep_hpx_map *m, uint32_t i, uint64_t b, const uint64_t rgb_y[4], uint64_t start)
{
    uint64_t y = PX(m, 3, i);
    uint32_t k = lv->nsrc++, share_q16 = y - start >= start ? 65536 : (uint32_t)muldiv_frac(65536, y - start, start);
    unsigned c;
    for (c = 0; c < 4; c++) {
        uint64_t p = PX(m, c, i), bc = c == 3 ? b : muldiv_frac(b, rgb_y[c], rgb_y[3]);
        lv->src_sum[k][c] = p > bc ? mulshr_u64(p - bc, share_q16, 16) : 0;
    }
    for (c = 0; c < 3; c++) { /* the moments split as the luminance does */
        int64_t mv = PX_MOM(m, c, i), kept = signed_i64(mv < 0, muldiv_frac(mag_i64(mv), y - lv->src_sum[k][3], y));
        lv->src_mom[k][c] = mv - kept;
    }
    lv->src_pix[k] = i;
    lv->src_y[k] = y;
}

/* Quad qi (pixels q.. q + n) is first seen while marked: what it is remembered as. */
static void source_first(ep_live *lv, const ep_hpx_map *m, uint32_t qi, uint32_t q, uint32_t n, uint64_t k_mean)
{
    uint64_t bg[4] = {0, 0, 0, 0}, core = k_mean > UINT64_MAX / 4 ? UINT64_MAX : 4 * k_mean;
    uint32_t i, nbg = 0;
    unsigned c;
    for (i = q; i < q + n; i++)
        if (PX(m, 3, i) <= k_mean) { nbg++; for (c = 0; c < 4; c++) bg[c] += PX(m, c, i); }
    for (c = 0; c < 4; c++) lv->mem[qi][c] = 0;
    for (i = q; i < q + n; i++) {
        int src = PX(m, 3, i) > core;
        for (c = 0; c < 4; c++) lv->mem[qi][c] += src ? (nbg ? bg[c] / nbg : 0) : PX(m, c, i);
        lv->px_mem[i] = mem_encode(src ? (nbg ? bg[3] / nbg : 0) : PX(m, 3, i));
    }
    lv->mem_ok[qi] = 1;
}

/* The level of the quads whose colour is remembered (8 x 8 pixels), and of those a source marks (one up). */
static unsigned live_fill_level(unsigned order) { return order < 3 ? 0 : order - 3 > EP_LIVE_FILL_LEVEL ? EP_LIVE_FILL_LEVEL : order - 3; }
static unsigned live_mark_level(unsigned order) { return live_fill_level(order) ? live_fill_level(order) - 1 : 0; }

static void live_sources(ep_live *lv, const ep_hpx_map *m, uint32_t max)
{
    uint32_t npix = m->npix, fill_px, mark_px, q, i, p0;
    uint64_t mean, k_mean;
    unsigned c, fl = live_fill_level(m->order), ml = live_mark_level(m->order);
    lv->nsrc = 0;
    if (!lv->cfg.source_k || !lv->px_mem || lv->px_cap < npix) return;
    mean = m->sum[3][npix] / npix;
    if (lv->src_order != m->order + 1 || lv->src_unit_mant != m->unit_mant) { /* another grid or probe: nothing remembered */
        memset(lv->mem_ok, 0, sizeof lv->mem_ok);
        memset(lv->marked, 0, sizeof lv->marked);
        lv->src_order = m->order + 1;
        lv->src_unit_mant = m->unit_mant;
        lv->src_unit_log2 = m->unit_log2;
        lv->src_mean = 0;
    }
    fill_px = 1u << (2 * (m->order - fl));
    mark_px = 1u << (2 * (m->order - ml));
    if (lv->src_unit_log2 != m->unit_log2) { /* each frame has its own unit: the memory into this one's */
        int d = lv->src_unit_log2 - m->unit_log2;
        for (q = 0; q < npix / fill_px; q++) {
            if (!lv->mem_ok[q]) continue;
            for (c = 0; c < 4; c++) lv->mem[q][c] = shift_sat(lv->mem[q][c], d);
            for (i = q * fill_px; i < (q + 1) * fill_px; i++) lv->px_mem[i] = mem_encode(shift_sat(mem_decode(lv->px_mem[i]), d));
        }
        lv->src_mean = shift_sat(lv->src_mean, d);
        lv->src_unit_log2 = m->unit_log2;
    }
    if (mean > 4 * lv->src_mean || 4 * mean < lv->src_mean) lv->src_mean = mean;
    if (!lv->src_mean) return;
    k_mean = lv->src_mean > UINT64_MAX / lv->cfg.source_k ? UINT64_MAX : lv->src_mean * lv->cfg.source_k;
    for (p0 = 0; p0 < npix; p0 += mark_px) {
        uint64_t peak = m->sum[3][p0 + mark_px] - m->sum[3][p0]; /* the quad's total: no pixel is above it */
        uint32_t mq = p0 / mark_px;
        if (peak > k_mean / 4 && (peak > k_mean || lv->marked[mq])) { /* else the peak could change nothing below */
            peak = 0;
            for (i = p0; i < p0 + mark_px; i++) if (PX(m, 3, i) > peak) peak = PX(m, 3, i);
        }
        if (peak > k_mean) lv->marked[mq] = 1;
        else if (peak <= k_mean / 4) lv->marked[mq] = 0; /* a source near K neither comes nor goes */
        if (!lv->marked[mq]) { /* no source near: remember every pixel */
            for (q = p0; q < p0 + mark_px; q += fill_px) {
                uint32_t qi = q / fill_px;
                for (c = 0; c < 4; c++) lv->mem[qi][c] = m->sum[c][q + fill_px] - m->sum[c][q]; /* the block's power: one difference of prefix sums */
                if (!lv->mem[qi][3]) for (i = q; i < q + fill_px; i++) lv->px_mem[i] = 0; /* dark (below a hemisphere's horizon): no pixel to encode */
                else for (i = q; i < q + fill_px; i++) lv->px_mem[i] = mem_encode(PX(m, 3, i));
                lv->mem_ok[qi] = 1;
            }
            continue;
        }
        for (q = p0; q < p0 + mark_px; q += fill_px) {
            uint32_t qi = q / fill_px;
            if (!lv->mem_ok[qi]) source_first(lv, m, qi, q, fill_px, k_mean);
            for (i = q; i < q + fill_px && lv->nsrc < max; i++) {
                uint64_t b = mem_decode(lv->px_mem[i]), rim = b > UINT64_MAX / 256 ? UINT64_MAX / 2 : b * lv->cfg.source_rim;
                uint64_t start = b + (rim > lv->src_mean ? rim : lv->src_mean); /* rim ≤ 255 b: no overflow below 2^63 */
                if (start >= b && PX(m, 3, i) > start) source_take(lv, m, i, b, lv->mem[qi], start);
            }
        }
    }
}

/* The most source lights for n: half of it, and none that would take the tree below its 12
 * base quads; none without the memory that finds them. */
static uint32_t live_source_max(const ep_live *lv, uint32_t n)
{
    uint32_t c = n < 12 || !lv->cfg.source_k || !lv->px_mem ? 0 : n - 12 < n / 2 ? n - 12 : n / 2;
    return c < EP_LIVE_MAX_GROUPS ? c : EP_LIVE_MAX_GROUPS;
}

/* The sources' lights and their reserve. The sources may use src_lights, set on the first
 * frame to want (their share of the power, and a light for each marked quad at least); a source
 * that comes on takes its quads' lights from n/32 more (one at least) kept idle in the reserve,
 * so the tree does not move for it, and the tree gives lights only when those run out. src_lights and the
 * reserve fall back to what is wanted only after EP_LIVE_RESERVE_FRAMES frames in a row that
 * wanted less, so that a source that moves or flickers leaves the tree as it is. */
static void live_reserve(ep_live *lv, uint32_t n, uint32_t want, uint32_t quads)
{
    uint32_t cmax = live_source_max(lv, n), idle = !cmax ? 0 : n < 64 ? 1 : n / 32;
    if (want < quads) want = quads;
    if (lv->reserve_n != n) { lv->reserve_n = n; lv->reserve_calm = 0; lv->src_lights = want; lv->reserve = want + idle; }
    if (quads > lv->src_lights) lv->src_lights = quads; /* from the idle lights */
    if (want >= lv->src_lights) lv->reserve_calm = 0;
    else if (++lv->reserve_calm >= EP_LIVE_RESERVE_FRAMES) { lv->src_lights = want; lv->reserve = want + idle; lv->reserve_calm = 0; }
    if (lv->reserve < lv->src_lights) lv->reserve = lv->src_lights; /* beyond them: the tree gives some */
    if (lv->reserve > cmax) lv->reserve = cmax;
}

/* A run of the source list, lo..hi, whose pixels lie in one quad of 4^(sh/2) pixels. */
typedef struct { uint32_t lo, hi; unsigned sh; } src_run;

/* The source list's pixels lo..hi (in nested order) as runs, one for each quad of 4^(sh/2)
 * pixels that holds some, into out (NULL: only counted); returns how many. */
static uint32_t source_runs(const ep_live *lv, uint32_t lo, uint32_t hi, unsigned sh, src_run *out)
{
    uint32_t i, q = 0;
    for (i = lo; i < hi; i++) {
        if (i == lo || lv->src_pix[i] >> sh != lv->src_pix[i - 1] >> sh) {
            if (out) { out[q].lo = i; out[q].sh = sh; }
            q++;
        }
        if (out) out[q - 1].hi = i + 1;
    }
    return q;
}

static uint64_t run_power(const ep_live *lv, const src_run *r)
{
    uint64_t p = 0;
    uint32_t i;
    for (i = r->lo; i < r->hi; i++) p += lv->src_sum[i][3]; /* at most the map's total: no overflow */
    return p;
}

/* What one light for the run costs: its power times its angular spread (a compact sun's pixels
 * cost little however bright, a source as wide as its quad much). */
static uint64_t run_cost(const ep_live *lv, const ep_hpx_map *m, const src_run *r)
{
    int64_t mv[3] = {0, 0, 0};
    uint64_t p = run_power(lv, r);
    uint32_t i;
    unsigned c;
    for (i = r->lo; i < r->hi; i++) for (c = 0; c < 3; c++) mv[c] += lv->src_mom[i][c];
    return mulshr_u64(p, spread_q30(p >> m->mom_shift, mv), 30);
}

/* The source pixels as lights: those of one quad are one light at their centroid. Each marked
 * quad (15°) starts as one; then, while max lights allow, the light of the most power times
 * angular spread is split into its child quads, down to single pixels: a source becomes a few lights that
 * move with it and show its extent (a 3° source as one light flickered 0.24% of the irradiance
 * as it moved, as 2 x 2 quads 0.03%), and every source pixel is in one. Beyond max marked
 * quads, the weakest ones' pixels stay in the tree (the strongest, ties to the lower quad). */
static void live_groups(ep_live *lv, const ep_hpx_map *m, uint32_t n)
{
    uint32_t max = live_source_max(lv, n), share;
    uint64_t total;
    unsigned top = 2 * (m->order - live_mark_level(m->order)), c;
    src_run run[EP_LIVE_MAX_SOURCE];
    uint64_t power[EP_LIVE_MAX_SOURCE];
    uint8_t keep[EP_LIVE_MAX_SOURCE];
    uint32_t runs = source_runs(lv, 0, lv->nsrc, top, run), nq = 0, i, r, k; /* one run a marked quad */
    for (r = 0; r < runs; r++) { power[r] = run_power(lv, &run[r]); keep[r] = runs <= max && power[r]; }
    for (k = 0; runs > max && k < max; k++) { /* the strongest max quads, one at a time */
        uint32_t best = runs;
        for (r = 0; r < runs; r++) if (!keep[r] && power[r] && (best == runs || power[r] > power[best])) best = r;
        if (best == runs) break;
        keep[best] = 1;
    }
    for (r = k = 0; r < runs; r++) { /* the kept runs' pixels to the front, in order */
        uint32_t lo = k;
        if (!keep[r]) continue;
        for (i = run[r].lo; i < run[r].hi; i++, k++) {
            if (k == i) continue;
            lv->src_pix[k] = lv->src_pix[i]; lv->src_y[k] = lv->src_y[i];
            memcpy(lv->src_sum[k], lv->src_sum[i], sizeof lv->src_sum[k]);
            memcpy(lv->src_mom[k], lv->src_mom[i], sizeof lv->src_mom[k]);
        }
        run[nq].lo = lo; run[nq].hi = k; run[nq].sh = top; power[nq++] = power[r]; /* power follows its run */
    }
    for (r = 0, total = 0; r < nq; r++) total += power[r];
    share = (uint32_t)muldiv_frac(n, total, m->sum[3][m->npix]); /* the sources' share of the lights, as of the power */
    if (share > 2 * k) share = 2 * k; /* a light a pixel, and as many again for a rim that grows */
    live_reserve(lv, n, share > max ? max : share, nq);
    max = lv->src_lights; /* the quads split within what the sources may use, which moves slowly */
    for (r = 0; r < nq; r++) power[r] = run_cost(lv, m, &run[r]); /* from here on, what each light costs */
    lv->nsrc = k; /* the pixels of quads left to the tree are no sources this frame */
    for (;;) { /* split the light that costs most, while its children fit */
        uint32_t best = nq, q = 0, j;
        src_run whole;
        for (r = 0; r < nq; r++) if (run[r].sh && (best == nq || power[r] > power[best])) best = r;
        if (best == nq) break;
        while (run[best].sh && (q = source_runs(lv, run[best].lo, run[best].hi, run[best].sh - 2, NULL)) == 1) run[best].sh -= 2; /* one child: free */
        if (q <= 1) continue; /* down to a pixel; the next */
        if (nq + q - 1 > max) break;
        memmove(&run[best + q], &run[best + 1], (nq - best - 1) * sizeof run[0]); /* the children in its place, in order */
        memmove(&power[best + q], &power[best + 1], (nq - best - 1) * sizeof power[0]);
        whole = run[best];
        source_runs(lv, whole.lo, whole.hi, whole.sh - 2, &run[best]);
        for (j = 0; j < q; j++) power[best + j] = run_cost(lv, m, &run[best + j]);
        nq += q - 1;
    }
    for (r = 0; r < nq; r++) { /* each run's light: sums, moments, noise, key */
        uint64_t sq = 0, ysum = 0, *gs = lv->grp_sum[r];
        int64_t *gm = lv->grp_mom[r];
        unsigned s2;
        lv->grp_pix[r] = lv->src_pix[run[r].lo] >> run[r].sh << run[r].sh; /* its quad's first pixel: a key that stays while the source is in it */
        lv->grp_level[r] = (uint8_t)(m->order - run[r].sh / 2);
        for (c = 0; c < 4; c++) gs[c] = 0;
        for (c = 0; c < 3; c++) gm[c] = 0;
        for (i = run[r].lo; i < run[r].hi; i++) ysum += lv->src_y[i];
        s2 = bitlen64(ysum) > 31 ? bitlen64(ysum) - 31 : 0; /* Σ (y >> s2)² ≤ (Σ y >> s2)² < 2^62 */
        for (i = run[r].lo; i < run[r].hi; i++) {
            uint64_t y = lv->src_y[i] >> s2;
            sq += y * y;
            for (c = 0; c < 4; c++) gs[c] += lv->src_sum[i][c];
            for (c = 0; c < 3; c++) gm[c] += lv->src_mom[i][c];
        }
        /* each pixel's noise is its whole pixel's, so the light's is noise · √(Σ y²) / Σ share */
        lv->grp_noise_q16[r] = sat_u32(muldiv_frac(lv->cfg.smooth.noise_q16, (uint64_t)ep_isqrt64(sq) << s2, gs[3]));
    }
    lv->ngrp = nq;
}

/* The sources' light out of the map, as its cut: every read of its sums then leaves their
 * pixels out, bit for bit as if they had been taken out of the prefix sums, at the cost of two
 * binary searches a read instead of a pass over the seven arrays to take them out and another
 * to put them back. The sources are in rising order of pixel (live_sources takes them so). */
static void sources_cut(ep_live *lv, ep_hpx_map *m)
{
    uint32_t k;
    unsigned c;
    for (c = 0; c < 7; c++) lv->src_cut[0][c] = 0;
    for (k = 0; k < lv->nsrc; k++)
        for (c = 0; c < 7; c++) lv->src_cut[k + 1][c] = lv->src_cut[k][c] + (c < 4 ? lv->src_sum[k][c] : (uint64_t)lv->src_mom[k][c - 4]);
    m->cut_pix = lv->src_pix;
    m->cut_sum = (const uint64_t (*)[7])lv->src_cut;
    m->cut_n = lv->nsrc;
}

void ep_live_defaults(ep_live_cfg *c)
{
    c->hysteresis = 65536; /* a factor of 2 in importance */
    c->slack_q16 = 0;      /* every light of the cap serves the picture */
    c->source_k = 64;     /* a pixel brighter than 64 times the mean: a 3° source holding a twentieth of the sky's light */
    c->source_rim = 3;    /* and round it, pixels 4 times brighter than they were: the rim of a source down to a few % of a pixel */
    ep_smooth_defaults(&c->smooth);
}

uint32_t ep_live_lights(uint32_t n, const ep_live_cfg *c) { (void)c; return EP_LIVE_LIGHTS(n); }

uint32_t ep_live_nodes(uint32_t n, const ep_live_cfg *c) { (void)c; return EP_LIVE_NODES(n); }

uint32_t ep_live_max_n(const ep_live_cfg *c) { return c ? EP_FILTER_MAX_LIGHTS : 0; }

ep_err ep_live_init(ep_live *lv, ep_q2dnode *pool, ep_q2hent *leafheap, ep_q2hent *mergeheap, ep_q2node *nodes, uint32_t cap,
                    const ep_live_cfg *cfg)
{
    ep_err e;
    if (!lv || !nodes || !cfg || cfg->hysteresis < 0 || cfg->slack_q16 > 65536 || cfg->source_rim > 255) return EP_E_ARG;
    memset(lv, 0, sizeof *lv); /* no memory, no sources and no reserve yet */
    if ((e = ep_q2dyn_init(&lv->tree, pool, leafheap, mergeheap, cap)) != EP_OK) return e;
    if ((e = ep_smooth_init(&lv->smooth, &cfg->smooth)) != EP_OK) return e;
    lv->cfg = *cfg;
    lv->tree.hysteresis = cfg->hysteresis;
    lv->nodes = nodes;
    lv->cap = cap;
    return EP_OK;
}

ep_err ep_live_memory(ep_live *lv, uint32_t *px, uint32_t npix)
{
    if (!lv || (!px && npix)) return EP_E_ARG;
    lv->px_mem = px;
    lv->px_cap = npix;
    lv->src_order = 0; /* nothing remembered yet */
    return EP_OK;
}

ep_err ep_live_update(ep_live *lv, ep_hpx_map *m, uint32_t n, ep_lightset *out)
{
    ep_err e;
    uint64_t peak = 0;
    uint32_t k, tree_max, want;
    unsigned c;
    if (!lv || !out || !m || !m->sum[0] || !n) return EP_E_ARG;
    if (n > EP_FILTER_MAX_LIGHTS) return EP_E_RANGE; /* the smoother follows no more */
    if (lv->tree.used && lv->tree.map && lv->tree.map->order != m->order) return EP_E_ARG;
    m->cut_n = 0; /* the sources are found on the whole map */
    live_sources(lv, m, EP_LIVE_MAX_SOURCE);
    live_groups(lv, m, n);
    sources_cut(lv, m);
    if (lv->nsrc && !hpx_range(m, 3, 0, m->npix)) { m->cut_n = 0; lv->nsrc = lv->ngrp = 0; } /* all of it sources: the tree takes it */
    for (k = 0; k < lv->ngrp; k++) for (c = 0; c < 3; c++) if (lv->grp_sum[k][c] > peak) peak = lv->grp_sum[k][c];
    /* the tree holds at most n less the reserve, the count rounded down and the slack below it */
    tree_max = n < 12 + lv->reserve ? 12 : n - lv->reserve;
    want = ep_q2_count(tree_max - (uint32_t)(((uint64_t)tree_max * lv->cfg.slack_q16) >> 16));
    lv->tree.slack = tree_max - want;
    e = ep_q2dyn_update(&lv->tree, m, want);
    if (e == EP_E_SPACE) e = EP_OK; /* the pool ran out among dark quads: a whole tree of fewer lights */
    if (e == EP_OK) e = ep_q2dyn_tree(&lv->tree, &lv->view, lv->nodes, lv->cap);
    if (e == EP_OK) e = q2_lights_peak(&lv->view, EP_PLACE_CENTROID, peak, out);
    if (e == EP_OK && out->count + lv->ngrp > out->cap) e = EP_E_SPACE;
    for (k = 0; e == EP_OK && k < lv->ngrp; k++) /* at the tree's shift, which fits them */
        q2_light(lv->grp_sum[k], lv->grp_mom[k], lv->grp_pix[k] >> 2 * (m->order - lv->grp_level[k]), lv->grp_level[k], EP_PLACE_CENTROID, m->unit_mant,
                 (unsigned)(out->rgb_log2 - m->unit_log2), &out->light[out->count++]);
    if (e == EP_OK) e = smooth_run(&lv->smooth, &lv->view, lv, out);
    m->cut_n = 0; /* the tree's leaves then hold all the light again, for a compact tree of the frame */
    if (e == EP_OK && out->count > n) e = ep_lights_reduce(out, n); /* below the 12 base quads */
    if (e == EP_OK) out->method = EP_METHOD_LIVE;
    return e;
}

/* ===================================================================== */
/* 17. Several cameras: merging Q2-Trees and PDF samples                  */
/* ===================================================================== */
/* The paper's Algorithm 2. Each camera's compact tree is a list of leaves in nested order, so
 * the trees are traversed in parallel as k sorted lists: at each position the deepest of the
 * current leaves is the next leaf of the union, and every node of the union is a node of at
 * least one tree. A node's sum S is what the cameras that hold it as a leaf put there plus the
 * sums of its children; normalising top down, N(child) = S(child) · N(parent) / Σ S(children),
 * shares out a camera's power where its tree stopped above the node, in the proportions of the
 * cameras that went deeper. Where every camera holds a node and its children the ratio is 1,
 * and N is exactly the weighted mean of the cameras' sums. Then the least important interior
 * node whose children are all leaves is cut, in the order Algorithm 1 splits in reverse, while
 * more lights than ep_q2_count(n) remain.
 * Values are carried in one common unit, chosen so a camera's whole power is at most 2^59 of
 * it (eight cameras sum within 2^62); moments Σ Y·d likewise. */

#define Q2M_LEAF 1
#define Q2M_INTERIOR 2
#define Q2M_CUT 3

static uint64_t add_sat_u64(uint64_t a, uint64_t b) { return a > UINT64_MAX - b ? UINT64_MAX : a + b; }
static int64_t add_sat_i64(int64_t a, int64_t b)
{
    if (b > 0 && a > INT64_MAX - b) return INT64_MAX;
    if (b < 0 && a < INT64_MIN - b) return INT64_MIN;
    return a + b;
}

/* v · m · 2^sh, saturated (m below 2^32). */
static uint64_t scale_u64(uint64_t v, uint32_t m, int sh)
{
    uint64_t p;
    if (sh <= 0) return -sh > 95 ? 0 : mulshr_u64(v, m, (unsigned)-sh);
    p = mulshr_u64(v, m, 0);
    return sh >= 64 || p > (UINT64_MAX >> sh) ? UINT64_MAX : p << sh;
}


uint32_t ep_q2_merge_nodes(const ep_q2compact *const *in, unsigned k)
{
    uint64_t n = 0;
    unsigned j;
    if (!in) return 0;
    for (j = 0; j < k; j++) if (in[j] && in[j]->count >= 12) n += 12 + 4 * (uint64_t)((in[j]->count - 12) / 3);
    return sat_u32(n);
}

/* A camera's conversion into the common unit: sums v · m · 2^sh, moments v · m · 2^msh. */
typedef struct { uint32_t m; int sh, msh; } q2m_conv;

static void q2m_add(ep_q2mnode *x, const ep_q2leaf *l, const q2m_conv *cv, unsigned cam)
{
    unsigned c;
    for (c = 0; c < 4; c++) x->sum[c] = add_sat_u64(x->sum[c], scale_u64(l->sum[c], cv->m, cv->sh));
    for (c = 0; c < 3; c++) x->mom[c] = add_sat_i64(x->mom[c], signed_i64(l->mom[c] < 0, scale_u64(mag_i64(l->mom[c]), cv->m, cv->msh)));
    x->cams |= 1u << cam;
}

/* A finished node's sums and cameras into its parent's. */
static void q2m_close(ep_q2mnode *node, uint32_t i, uint32_t end)
{
    ep_q2mnode *x = &node[i];
    unsigned c;
    x->end = end;
    if (x->parent == Q2_NONE) return;
    for (c = 0; c < 4; c++) node[x->parent].sum[c] = add_sat_u64(node[x->parent].sum[c], x->sum[c]);
    for (c = 0; c < 3; c++) node[x->parent].mom[c] = add_sat_i64(node[x->parent].mom[c], x->mom[c]);
    node[x->parent].cams |= x->cams;
}

static ep_q2hent q2m_entry(const ep_q2mnode *node, uint32_t i)
{
    ep_q2hent e;
    e.key.prio = node[i].prio; e.key.idx = node[i].idx; e.key.level = node[i].level;
    e.pool = i;
    return e;
}

static int q2m_mergeable(const ep_q2mnode *node, uint32_t i)
{
    uint32_t c;
    if (node[i].state != Q2M_INTERIOR) return 0;
    for (c = i + 1; c < node[i].end; c = node[c].end) if (node[c].state != Q2M_LEAF) return 0;
    return 1;
}

/* Lit children of a mergeable node, less its own light: what cutting it costs. */
static uint32_t q2m_gain(const ep_q2mnode *node, uint32_t i)
{
    uint32_t c, lit = 0;
    for (c = i + 1; c < node[i].end; c = node[c].end) lit += node[c].sum[3] != 0;
    return lit - (node[i].sum[3] != 0);
}

ep_err ep_q2_merge(const ep_q2compact *const *in, const uint32_t *weight, unsigned k, uint32_t n,
                   ep_q2mnode *node, ep_q2hent *heap, uint32_t cap, ep_q2compact *out, ep_q2merge_info *info)
{
    q2m_conv cv[EP_MAX_CAMERAS];
    uint32_t cur[EP_MAX_CAMERAS], stack[EP_HPX_MAX_ORDER + 2];
    uint64_t wsum = 0, pos = 0, npos;
    uint32_t count = 0, lit = 0, want, nheap = 0, i, full = 0, all = 0;
    unsigned j, c, order = 0, depth = 0, same_order = 1;
    int e_common = INT32_MIN, have_interior = 0, have_leaf = 0;
    ep_q2node worst_interior = {0, 0, 0}, best_leaf = {0, 0, 0};
    int xs[EP_MAX_CAMERAS];
    if (!in || !weight || !node || !heap || !out || !out->leaf || !info || k == 0) return EP_E_ARG;
    if (k > EP_MAX_CAMERAS) return EP_E_RANGE;
    if (n == 0) return EP_E_ARG;
    if (n > EP_MAX_LIGHTS) return EP_E_RANGE;
    memset(info, 0, sizeof *info);
    for (j = 0; j < k; j++) {
        if (!in[j] || !in[j]->leaf || in[j]->count < 12 || in[j]->order > EP_HPX_MAX_ORDER) return EP_E_ARG;
        wsum += weight[j];
        if (j && in[j]->order != in[0]->order) same_order = 0;
        if (in[j]->order > order) order = in[j]->order;
    }
    if (!wsum) return EP_E_ARG;
    if (ep_q2_merge_nodes(in, k) > cap) return EP_E_SPACE;
    /* each camera's unit, weighted: unit_mant · 2^(unit_log2 + value_shift) · w / Σw, as a
       32-bit mantissa and an exponent; then the common unit from the largest camera */
    for (j = 0; j < k; j++) {
        uint64_t f, total = 0;
        unsigned len;
        if (!weight[j]) continue;
        full |= 1u << j;
        f = in[j]->unit_mant * ((((uint64_t)weight[j]) << 32) / wsum); /* below 2^64: the weight share is at most 2^32 */
        len = bitlen64(f);
        if (!len) { full &= ~(1u << j); continue; }
        cv[j].m = (uint32_t)(len > 32 ? f >> (len - 32) : f << (32 - len));
        xs[j] = in[j]->unit_log2 + (int)in[j]->value_shift - 32 + ((int)len - 32);
        for (c = 0; c < 4; c++) {
            uint64_t t = 0;
            for (i = 0; i < in[j]->count; i++) t = add_sat_u64(t, in[j]->leaf[i].sum[c]);
            if (t > total) total = t;
        }
        if ((int)bitlen64(total) + 32 + xs[j] - 59 > e_common) e_common = (int)bitlen64(total) + 32 + xs[j] - 59;
    }
    if (!full) return EP_E_EMPTY;
    for (j = 0; j < k; j++) {
        if (!(full >> j & 1)) continue;
        cv[j].sh = xs[j] - e_common;
        cv[j].msh = cv[j].sh + (int)in[j]->mom_shift - (int)in[j]->value_shift; /* a moment unit is 2^mom_shift map units */
        cur[j] = 0;
    }
    /* steps 1 and 2: the union of the trees, in pre-order, with the sums of present nodes */
    npos = (uint64_t)12 << (2 * order);
    while (pos < npos) {
        unsigned leaf_level = 0, first_level;
        uint32_t first;
        for (j = 0; j < k; j++) {
            const ep_q2leaf *l;
            uint64_t start;
            if (!(full >> j & 1)) continue;
            if (cur[j] >= in[j]->count) return EP_E_FORMAT;
            l = &in[j]->leaf[cur[j]];
            if (l->level > in[j]->order || l->idx >= (12u << (2 * l->level))) return EP_E_FORMAT;
            start = (uint64_t)l->idx << (2 * (order - l->level));
            if (start > pos || start + ((uint64_t)1 << (2 * (order - l->level))) <= pos)
                return EP_E_FORMAT; /* the leaves do not tile the sphere in nested order */
            if (l->level > leaf_level) leaf_level = l->level;
        }
        while (depth) { /* close the open nodes that end before this leaf */
            const ep_q2mnode *t = &node[stack[depth - 1]];
            if (((uint64_t)(t->idx + 1) << (2 * (order - t->level))) > pos) break;
            depth--; q2m_close(node, stack[depth], count);
        }
        first = count;
        first_level = depth ? node[stack[depth - 1]].level + 1u : 0u;
        for (c = first_level; c <= leaf_level; c++) { /* the new ancestors, then the leaf */
            ep_q2mnode *x = &node[count];
            if (count >= cap) return EP_E_SPACE;
            memset(x, 0, sizeof *x);
            x->idx = (uint32_t)(pos >> (2 * (order - c)));
            x->level = (uint8_t)c;
            x->parent = depth ? stack[depth - 1] : Q2_NONE;
            x->state = c == leaf_level ? Q2M_LEAF : Q2M_INTERIOR;
            stack[depth++] = count++;
        }
        for (j = 0; j < k; j++) { /* the cameras whose leaf starts here put their sums on its node */
            const ep_q2leaf *l;
            if (!(full >> j & 1)) continue;
            l = &in[j]->leaf[cur[j]];
            if (((uint64_t)l->idx << (2 * (order - l->level))) != pos) continue;
            if (l->level < first_level) return EP_E_FORMAT;
            q2m_add(&node[first + (l->level - first_level)], l, &cv[j], j);
        }
        depth--; q2m_close(node, stack[depth], count); /* the leaf is done */
        pos += (uint64_t)1 << (2 * (order - leaf_level));
        for (j = 0; j < k; j++) { /* on to the next leaf of each camera whose leaf ends here */
            const ep_q2leaf *l;
            if (!(full >> j & 1)) continue;
            l = &in[j]->leaf[cur[j]];
            if (((uint64_t)(l->idx + 1) << (2 * (order - l->level))) == pos) cur[j]++;
        }
    }
    while (depth) { depth--; q2m_close(node, stack[depth], count); }
    for (j = 0; j < k; j++) if ((full >> j & 1) && cur[j] != in[j]->count) return EP_E_FORMAT;
    info->union_nodes = count;
    /* step 3: normalise top down (pre-order visits a parent before its children) */
    for (i = 0; i < count; i++) {
        ep_q2mnode *p = &node[i];
        uint64_t sub[4] = {0, 0, 0, 0};
        uint32_t ch;
        if (p->state == Q2M_LEAF) { info->union_leaves++; lit += p->sum[3] != 0; continue; }
        for (ch = i + 1; ch < p->end; ch = node[ch].end)
            for (c = 0; c < 4; c++) sub[c] = add_sat_u64(sub[c], node[ch].sum[c]);
        for (ch = i + 1; ch < p->end; ch = node[ch].end) {
            ep_q2mnode *x = &node[ch];
            /* children all dark where a parent is not (only cameras that stopped above saw light): equal shares */
            for (c = 0; c < 4; c++) if (sub[c] != p->sum[c]) x->sum[c] = sub[c] ? muldiv_frac(p->sum[c], x->sum[c], sub[c]) : p->sum[c] / 4;
            if (sub[3] != p->sum[3] && sub[3])
                for (c = 0; c < 3; c++) x->mom[c] = signed_i64(x->mom[c] < 0, muldiv_frac(p->sum[3], mag_i64(x->mom[c]), sub[3]));
        }
    }
    /* step 4: importances, as Algorithm 1 weighs them (a = 1, b = 1/4) */
    for (i = 0; i < count; i++) node[i].prio = q2_key(node[i].sum[3], 65536, 16384, node[i].level);
    for (i = 0; i < count; i++) if (q2m_mergeable(node, i)) hent_push(heap, &nheap, q2m_entry(node, i), hent_after);
    /* step 5: cut the least important mergeable node while more lights than the count remain
       (a build stops before the split that would pass it, so this is the same tree) */
    want = ep_q2_count(n);
    while (nheap && lit > want) {
        uint32_t p = heap[0].pool, gain = q2m_gain(node, heap[0].pool), ch;
        heap[0] = heap[--nheap];
        hent_sift_down(heap, nheap, 0, hent_after);
        for (ch = p + 1; ch < node[p].end; ch = node[ch].end) node[ch].state = Q2M_CUT;
        node[p].state = Q2M_LEAF;
        lit -= gain;
        info->cuts++;
        if (node[p].parent != Q2_NONE && q2m_mergeable(node, node[p].parent)) hent_push(heap, &nheap, q2m_entry(node, node[p].parent), hent_after);
    }
    /* step 6's input: the leaves in nested order, and whether this is the mean map's own tree */
    out->count = 0;
    for (i = 0; i < count;) {
        ep_q2mnode *x = &node[i];
        ep_q2node q;
        q.prio = x->prio; q.idx = x->idx; q.level = x->level;
        if (x->cams != full) info->partial++;
        if (x->state == Q2M_INTERIOR) {
            if (!have_interior || q2_before(&worst_interior, &q, 0)) worst_interior = q;
            have_interior = 1;
            i++;
            continue;
        }
        if (out->count >= out->cap) return EP_E_SPACE;
        out->leaf[out->count].idx = x->idx;
        out->leaf[out->count].level = x->level;
        for (c = 0; c < 4; c++) out->leaf[out->count].sum[c] = x->sum[c];
        for (c = 0; c < 3; c++) out->leaf[out->count].mom[c] = x->mom[c];
        out->count++;
        if (x->sum[3] && x->level < order && (!have_leaf || q2_before(&q, &best_leaf, 0))) { best_leaf = q; have_leaf = 1; }
        all += x->sum[3] != 0;
        i = x->end;
    }
    out->order = order;
    out->mom_shift = 0;
    out->value_shift = 0;
    out->unit_mant = 1u << 31;
    out->unit_log2 = (int16_t)(e_common - 31);
    out->frame = 0; out->time_us = 0;
    info->exact = same_order && !info->partial && (all >= want || !have_leaf) &&
                  (!have_interior || !have_leaf || q2_before(&worst_interior, &best_leaf, 0));
    return EP_OK;
}


/* PDF samples (Pharr, Hemigon): sample i of every camera comes from the same quasi-random
 * point, so the merged sample i is the weighted mean of the cameras' samples i: the direction
 * normalised on the sphere, the colour and power linear. The maps must share the world's
 * azimuth (each device's calibration rotation aligns it). */
ep_err ep_lights_merge(const ep_lightset *const *in, const uint32_t *weight, unsigned k, ep_lightset *out)
{
    uint64_t wsum = 0;
    uint32_t share[EP_MAX_CAMERAS], i, count = 0;
    unsigned j, c, first = k;
    int top = INT32_MIN;
    if (!in || !weight || !out || !out->light || k == 0) return EP_E_ARG;
    if (k > EP_MAX_CAMERAS) return EP_E_RANGE;
    for (j = 0; j < k; j++) {
        if (!in[j] || (!in[j]->light && in[j]->count)) return EP_E_ARG;
        wsum += weight[j];
    }
    if (!wsum) return EP_E_ARG;
    for (j = 0; j < k; j++) {
        uint32_t peak = 0;
        share[j] = (uint32_t)((((uint64_t)weight[j]) << 31) / wsum); /* Q31, the shares summing to at most 1 */
        if (!weight[j]) continue;
        if (first == k) { first = j; count = in[j]->count; }
        else if (in[j]->count != count || in[j]->method != in[first]->method) return EP_E_ARG; /* samples must correspond */
        for (i = 0; i < count; i++) for (c = 0; c < 3; c++) if (in[j]->light[i].rgb[c] > peak) peak = in[j]->light[i].rgb[c];
        if (peak && in[j]->rgb_log2 + (int)bitlen64(peak) > top) top = in[j]->rgb_log2 + (int)bitlen64(peak);
    }
    if (count > out->cap) return EP_E_SPACE;
    if (top == INT32_MIN) top = 0;
    out->rgb_log2 = (int16_t)(top - 32); /* a weighted mean of values below 2^top stays below it */
    for (i = 0; i < count; i++) {
        int64_t d[3] = {0, 0, 0};
        uint64_t rgb[3] = {0, 0, 0};
        for (j = 0; j < k; j++) {
            const ep_light *l;
            if (!weight[j]) continue;
            l = &in[j]->light[i];
            for (c = 0; c < 3; c++) {
                d[c] += (int64_t)l->dir_q30[c] * share[j];
                rgb[c] += scale_u64(l->rgb[c], share[j], in[j]->rgb_log2 - out->rgb_log2 - 31);
            }
        }
        if (!vec_normalize(d, out->light[i].dir_q30)) /* opposite samples cancel: keep the first camera's */
            for (c = 0; c < 3; c++) out->light[i].dir_q30[c] = in[first]->light[i].dir_q30[c];
        for (c = 0; c < 3; c++) out->light[i].rgb[c] = sat_u32(rgb[c]);
    }
    out->count = count;
    out->method = in[first]->method;
    out->frame = 0; out->time_us = 0;
    return EP_OK;
}

/* ===================================================================== */
/* 18. Capture: lenses, the remap table, and HDR fusion at remap          */
/* ===================================================================== */
/* The paper fuses whole frames and then remaps them. Here the remap table comes first:
 * it lists, for each probe pixel, one or four bilinear taps of four sensor pixels each, and
 * fusion touches only those. The table is sorted by sensor row, so a frame can be consumed
 * line by line as a DMA engine delivers it (ep_fuse_rows, the probe pixel weighed on its
 * worst tap), or a burst held in memory fused pixel by pixel two rows at a time
 * (ep_fuse_burst, each sensor pixel on its own weights). */

/* ---- Calibration text */

void ep_calib_default(ep_calib *c)
{
    unsigned z;
    memset(c, 0, sizeof *c);
    c->lens.model = EP_LENS_EQUIDISTANT;
    c->lens.w = 640; c->lens.h = 480;
    c->lens.cx_q16 = (int32_t)(3195 << 16) / 10; /* (w − 1) / 2, (h − 1) / 2 */
    c->lens.cy_q16 = (int32_t)(2395 << 16) / 10;
    c->lens.fov = 0x838E38E4u;                   /* 185° */
    c->lens.f_q16 = 9667051;                     /* 147.5 px/rad: 92.5° at radius 238 px */
    c->lens.scale_q16 = 1u << 16;
    c->bits = 8;
    for (z = 0; z < 256; z++) c->response[z] = (uint16_t)((z * 65535u + 127) / 255);
}

/* One signed decimal token as a fixed-point value with `frac` fraction bits, saturated
 * to ±(2^31 − 1) (the caller checks ranges); 0 when the token is not a number. */
static int parse_fixed(const char *s, size_t n, unsigned frac, int64_t *out)
{
    ep_bfloat b;
    int neg = 0, sh;
    uint64_t v;
    if (n && (s[0] == '-')) { neg = 1; s++; n--; }
    if (!n || !parse_decimal((const uint8_t *)s, n, &b)) return 0;
    sh = b.e + (int)frac;
    if (!b.m) v = 0;
    else if (sh >= 0) v = sh > 31 ? (uint64_t)INT32_MAX + 1 : ((uint64_t)b.m << sh);
    else v = shr_round(b.m, (unsigned)-sh);
    if (v > INT32_MAX) return 0; /* past the fixed-point range: refused, not clamped */
    *out = neg ? -(int64_t)v : (int64_t)v;
    return 1;
}

/* Whether a token that is no fixed-point number at least looks like one (then it is out of range). */
static int looks_numeric(const char *s, size_t n)
{
    if (n && (s[0] == '-' || s[0] == '+')) { s++; n--; }
    return n && ((s[0] >= '0' && s[0] <= '9') || (s[0] == '.' && n > 1 && s[1] >= '0' && s[1] <= '9'));
}

/* Degrees (Q16) to a binary angle, rounded: 2^32 / (360 · 2^16) = 2^16 / 360. */
static uint32_t deg_to_angle(int64_t deg_q16) { return (uint32_t)((((deg_q16 % (360 << 16) + (360 << 16)) << 16) + 180) / 360); }

typedef struct { const char *s; size_t n; } ep_tok;

static int tok_is(ep_tok t, const char *w) { return t.n == strlen(w) && memcmp(t.s, w, t.n) == 0; }

/* The next blank-separated token of [*pos, end), stopping at '#'; 0 at the end of the line. */
static int next_tok(const char *buf, size_t *pos, size_t end, ep_tok *t)
{
    size_t i = *pos;
    while (i < end && (buf[i] == ' ' || buf[i] == '\t' || buf[i] == '\r')) i++;
    if (i == end || buf[i] == '#') { *pos = end; return 0; }
    t->s = buf + i;
    while (i < end && buf[i] != ' ' && buf[i] != '\t' && buf[i] != '\r' && buf[i] != '#') i++;
    t->n = (size_t)(buf + i - t->s);
    *pos = i;
    return 1;
}

ep_err ep_calib_parse(ep_calib *c, const char *buf, size_t len, int keep, unsigned *line_out, const char **why)
{
    ep_calib tmp;
    size_t pos = 0, i;
    unsigned line = 0, resp_n = 0, in_resp = 0, bits_seen = 0;
    const char *err = NULL;
    if (line_out) *line_out = 0;
    if (why) *why = NULL;
    if (!c || (!buf && len)) return EP_E_ARG;
    if (keep) tmp = *c; else ep_calib_default(&tmp);
    for (i = 0; i < len; i++) /* a text file: no control bytes but tab, CR and LF */
        if (((unsigned char)buf[i] < 32 && buf[i] != '\t' && buf[i] != '\r' && buf[i] != '\n') || buf[i] == 127) {
            for (line = 1; pos < i; pos++) line += buf[pos] == '\n';
            err = "a control byte";
            break;
        }
    while (pos < len && !err) {
        ep_tok key, t[6];
        unsigned nt = 0, k;
        int64_t v[5] = {0, 0, 0, 0, 0};
        size_t end = pos, at;
        while (end < len && buf[end] != '\n') end++;
        line++;
        at = pos;
        pos = end < len ? end + 1 : end;
        if (!next_tok(buf, &at, end, &key)) continue;
        /* response values: after the key, and on the lines that follow until 2^bits are read */
        if (tok_is(key, "response") || (in_resp && key.s[0] != '_' && !(key.s[0] >= 'a' && key.s[0] <= 'z'))) {
            ep_tok tv = key;
            int more = !tok_is(key, "response") || next_tok(buf, &at, end, &tv);
            in_resp = 1;
            if (tok_is(key, "response")) resp_n = 0;
            while (more && !err) {
                int64_t g;
                if (!parse_fixed(tv.s, tv.n, 16, &g) || g < 0 || g > 65536) err = "a response value outside [0, 1]";
                else if (resp_n >= (1u << tmp.bits)) err = "more response values than 2^bits";
                else if (resp_n && (g > 65535 ? 65535 : g) < tmp.response[resp_n - 1]) err = "the response decreases";
                else tmp.response[resp_n++] = (uint16_t)(g > 65535 ? 65535 : g);
                more = next_tok(buf, &at, end, &tv);
            }
            continue;
        }
        if (in_resp && resp_n < (1u << tmp.bits)) { err = "fewer response values than 2^bits"; break; }
        in_resp = 0;
        while (next_tok(buf, &at, end, &t[nt < 6 ? nt : 5])) if (++nt > 5) { err = "too many values"; break; }
        if (err) break;
        if (!tok_is(key, "model") && !tok_is(key, "size") && !tok_is(key, "centre") && !tok_is(key, "center") && !tok_is(key, "focal") &&
            !tok_is(key, "fov") && !tok_is(key, "rotation") && !tok_is(key, "scale") && !tok_is(key, "kb") && !tok_is(key, "ocam") &&
            !tok_is(key, "vignetting") && !tok_is(key, "bits")) { err = "unknown key"; break; } /* before its values: they may be anything */
        if (!tok_is(key, "model") && !tok_is(key, "scale") && !tok_is(key, "ocam")) /* those three read their own values */
            for (k = 0; k < nt; k++)
                if (!parse_fixed(t[k].s, t[k].n, tok_is(key, "kb") || tok_is(key, "vignetting") ? 24 : 16, &v[k])) {
                    err = !looks_numeric(t[k].s, t[k].n) ? "not a number"
                        : tok_is(key, "kb") || tok_is(key, "vignetting") ? "a number out of range (|v| below 128)" : "a number out of range (|v| below 32768)";
                    break;
                }
        if (err) break;
#define NEED(n) if (nt != (n)) { err = "wrong number of values"; break; }
        if (tok_is(key, "model")) {
            NEED(1);
            if (tok_is(t[0], "equidistant")) tmp.lens.model = EP_LENS_EQUIDISTANT;
            else if (tok_is(t[0], "equisolid")) tmp.lens.model = EP_LENS_EQUISOLID;
            else if (tok_is(t[0], "kannala-brandt")) tmp.lens.model = EP_LENS_KB;
            else if (tok_is(t[0], "ocam")) tmp.lens.model = EP_LENS_OCAM;
            else err = "unknown lens model (equidistant, equisolid, kannala-brandt or ocam)";
        } else if (tok_is(key, "size")) {
            NEED(2);
            if (v[0] < (2 << 16) || v[1] < (2 << 16) || v[0] > ((int64_t)EP_MAX_WIDTH << 16) ||
                v[1] > ((int64_t)EP_MAX_HEIGHT << 16) || (v[0] & 0xFFFF) || (v[1] & 0xFFFF))
                err = "size wants whole numbers from 2 to EP_MAX_WIDTH x EP_MAX_HEIGHT";
            else { tmp.lens.w = (uint16_t)(v[0] >> 16); tmp.lens.h = (uint16_t)(v[1] >> 16); }
        } else if (tok_is(key, "centre") || tok_is(key, "center")) {
            NEED(2);
            /* a centre off the sensor by more than the largest sensor would overflow its squared distances */
            if (v[0] < -((int64_t)2 * EP_MAX_WIDTH << 16) || v[0] > ((int64_t)2 * EP_MAX_WIDTH << 16) ||
                v[1] < -((int64_t)2 * EP_MAX_WIDTH << 16) || v[1] > ((int64_t)2 * EP_MAX_WIDTH << 16)) err = "centre wants pixels within ±2 EP_MAX_WIDTH";
            else { tmp.lens.cx_q16 = (int32_t)v[0]; tmp.lens.cy_q16 = (int32_t)v[1]; }
        } else if (tok_is(key, "focal")) {
            NEED(1);
            if (v[0] <= 0) err = "focal wants a positive length in pixels";
            else tmp.lens.f_q16 = (int32_t)v[0];
        } else if (tok_is(key, "kb")) {
            NEED(4);
            for (k = 0; k < 4; k++) tmp.lens.k_q24[k] = (int32_t)v[k];
        } else if (tok_is(key, "ocam")) {
            NEED(5);
            for (k = 0; k < 5 && !err; k++) { /* a_k · 256^k in Q16: the same digits with 8k more fraction bits */
                int64_t a;
                if (!parse_fixed(t[k].s, t[k].n, 16 + 8 * k, &a) || a >= INT32_MAX || a <= -INT32_MAX) err = "an ocam coefficient out of range";
                else tmp.lens.ocam_q16[k] = (int32_t)a;
            }
            if (!err && tmp.lens.ocam_q16[0] >= 0) err = "ocam wants a0 < 0 (OCamCalib's sign)";
        } else if (tok_is(key, "fov")) {
            NEED(1);
            if (v[0] <= 0 || v[0] > (360 << 16)) err = "fov wants degrees in (0, 360]";
            else tmp.lens.fov = v[0] == (360 << 16) ? 0xFFFFFFFFu : deg_to_angle(v[0]);
        } else if (tok_is(key, "rotation")) {
            NEED(1);
            tmp.lens.rot = deg_to_angle(v[0]);
        } else if (tok_is(key, "scale")) { /* any magnitude: a mantissa and an exponent */
            ep_bfloat b;
            NEED(1);
            if (!parse_decimal((const uint8_t *)t[0].s, t[0].n, &b) || !b.m || b.e < -200 || b.e > 200) err = "scale wants a positive number";
            else { tmp.lens.scale_q16 = b.m >> 15; tmp.lens.scale_log2 = (int16_t)(b.e + 31); }
        } else if (tok_is(key, "vignetting")) {
            NEED(2);
            tmp.lens.vig_q24[0] = (int32_t)v[0]; tmp.lens.vig_q24[1] = (int32_t)v[1];
        } else if (tok_is(key, "bits")) {
            NEED(1);
            if (v[0] != (8 << 16) && v[0] != (10 << 16)) err = "bits wants 8 or 10";
            else { tmp.bits = (uint8_t)(v[0] >> 16); resp_n = 0; bits_seen = 1; }
        } else err = "unknown key";
#undef NEED
    }
    if (!err && (in_resp || bits_seen) && resp_n < (1u << tmp.bits)) err = "fewer response values than 2^bits";
    if (!err && resp_n && !tmp.response[(1u << tmp.bits) - 1]) err = "the response is 0 at every code: no code would carry light";
    if (err) {
        if (line_out) *line_out = line;
        if (why) *why = err;
        return EP_E_FORMAT;
    }
    *c = tmp;
    return EP_OK;
}

/* ---- Lens projection */


/* The ocam polynomial F(ρ) in pixels, Q16, for ρ in pixels Q16; saturated to ±2^40. */
static int64_t ocam_poly(const ep_lens *l, int64_t rho_q16)
{
    int64_t s = rho_q16 >> 8, p = l->ocam_q16[4]; /* s = ρ / 256 px, Q16 */
    int k;
    for (k = 3; k >= 0; k--) {
        p = (p * s) / 65536 + l->ocam_q16[k];
        if (p > ((int64_t)1 << 40)) p = (int64_t)1 << 40;
        if (p < -((int64_t)1 << 40)) p = -((int64_t)1 << 40);
    }
    return p;
}

/* The polar angle of the ocam ray at radius ρ (Q16 px), as a binary angle. */
static uint32_t ocam_theta(const ep_lens *l, int64_t rho_q16)
{
    int64_t f = -ocam_poly(l, rho_q16), r = rho_q16;
    while (f > INT32_MAX / 2 || f < -INT32_MAX / 2 || r > INT32_MAX / 2) { f /= 2; r /= 2; }
    return ep_atan2((int32_t)r, (int32_t)f);
}

/* ρ(θ) by the model, in pixels Q16 (see lens_rho). */
static int64_t lens_rho_model(const ep_lens *l, uint32_t theta)
{
    int64_t t = angle_rad_q30(theta), f = l->f_q16;
    if (theta > l->fov / 2) return -1;
    switch (l->model) {
    case EP_LENS_EQUIDISTANT: return (f * t) >> 30;
    case EP_LENS_EQUISOLID: return (2 * f * ep_sin_q30(theta / 2)) >> 30;
    case EP_LENS_KB: {
        int64_t t2 = ((t >> 1) * (t >> 1)) >> 28, p = l->k_q24[3], d; /* θ² in Q30: halves first, θ reaches π */ /* θ² in Q30; the polynomial in Q24 */
        int k;
        const int64_t cap = (int64_t)1 << 29; /* ±32: a wild calibration gives nonsense, never overflow */
        if (p > cap) p = cap;
        if (p < -cap) p = -cap;
        for (k = 2; k >= 0; k--) {
            p = ((p * t2) >> 30) + l->k_q24[k];
            if (p > cap) p = cap;
            if (p < -cap) p = -cap;
        }
        p = (1 << 24) + ((p * t2) >> 30);
        if (p > cap) p = cap;
        if (p < 0) return -1; /* the model folds back */
        d = (t * p) >> 24; /* θd, Q30 */
        if (d > ((int64_t)1 << 32)) return -1; /* beyond 4 rad: off any sensor */
        return d < 0 ? -1 : (f * d) >> 30;
    }
    case EP_LENS_OCAM: { /* θ(ρ) rises with ρ over the calibrated range: bisect */
        int64_t lo = 0, hi = (int64_t)(l->w > l->h ? l->w : l->h) << 17; /* twice the sensor size */
        if (ocam_theta(l, hi) < theta) return -1;
        while (hi - lo > 1) {
            int64_t mid = (lo + hi) / 2;
            if (ocam_theta(l, mid) < theta) lo = mid; else hi = mid;
        }
        return hi;
    }
    default: return -1;
    }
}

/* ρ(θ) in pixels, Q16; −1 beyond the field of view, where the model folds back, or past
 * 32768 pixels (off any sensor; it keeps the products below within 64 bits). */
static int64_t lens_rho(const ep_lens *l, uint32_t theta)
{
    int64_t rho = lens_rho_model(l, theta);
    return rho > INT32_MAX ? -1 : rho;
}

int ep_lens_project(const ep_lens *l, uint32_t theta, uint32_t phi, int32_t *x_q16, int32_t *y_q16)
{
    int64_t rho = lens_rho(l, theta), x, y;
    uint32_t a = phi - l->rot;
    if (rho < 0 || rho > INT32_MAX) return 0;
    x = l->cx_q16 + ((rho * ep_cos_q30(a)) >> 30);
    y = l->cy_q16 + ((rho * ep_sin_q30(a)) >> 30);
    if (x < INT32_MIN || x > INT32_MAX || y < INT32_MIN || y > INT32_MAX) return 0;
    *x_q16 = (int32_t)x;
    *y_q16 = (int32_t)y;
    return 1;
}

/* ---- The remap table */

/* A nearest or area table: one nearest sensor pixel a probe pixel, fused pixel by pixel
 * (ep_fuse_burst only), rather than taps sorted by sensor row. */
static int remap_by_pixel(uint8_t taps) { return taps == EP_TAPS_NEAREST || taps == EP_TAPS_AREA; }

/* Photometric scale over vignetting for probe row v, Q16. */
static uint32_t remap_row_gain(const ep_lens *l, int64_t rho, int64_t rho90)
{
    int64_t r2, g, r;
    if (rho < 0) rho = 0; /* an unseen row: its gain is never used */
    if (rho90 <= 0) rho90 = rho > 0 ? rho : 1;
    r = (rho << 12) / rho90; /* ρ/ρ90 in Q12, at most 2 (the polynomial is no model beyond) */
    if (r > (2 << 12)) r = 2 << 12;
    r2 = r * r; /* Q24 */
    g = (1 << 24) + ((l->vig_q24[0] * r2) >> 24) + ((((l->vig_q24[1] * r2) >> 24) * r2) >> 24);
    if (g < (1 << 20)) g = 1 << 20; /* a falloff past 1/16 is a bad calibration: cap the gain */
    g = ((int64_t)l->scale_q16 << 24) / g; /* the scale's exponent goes to the image (ep_fuse_end) */
    return g > 0xFFFFFFFF ? 0xFFFFFFFFu : (uint32_t)g;
}

/* Where the point at radius rho (Q16 px) and azimuth phi falls on the sensor, Q16 px; 0 when it
 * is off the sensor (or beyond the fov, rho < 0). */
static int remap_point(const ep_remap *r, const ep_lens *l, int64_t rho, uint32_t phi, int64_t *x, int64_t *y)
{
    uint32_t a = phi - l->rot;
    *x = l->cx_q16 + ((rho * ep_cos_q30(a)) >> 30);
    *y = l->cy_q16 + ((rho * ep_sin_q30(a)) >> 30);
    return rho >= 0 && *x >= 0 && *y >= 0 && *x <= (int64_t)(r->sw - 1) << 16 && *y <= (int64_t)(r->sh - 1) << 16;
}

/* The tap of probe pixel p at radius rho and azimuth phi, packed; *ok = 0 off the sensor.
 * *row gets the tap's top row. */
static uint32_t remap_tap(const ep_remap *r, const ep_lens *l, int64_t rho, uint32_t phi, uint32_t p, uint16_t *row, int *ok)
{
    int64_t x, y;
    uint32_t fx, fy, x0, y0, one = 1u << r->frac_bits;
    if (!(*ok = remap_point(r, l, rho, phi, &x, &y))) return 0;
    x0 = (uint32_t)(x >> 16); y0 = (uint32_t)(y >> 16);
    fx = (uint32_t)((x & 0xFFFF) + (1u << (15 - r->frac_bits))) >> (16 - r->frac_bits);
    fy = (uint32_t)((y & 0xFFFF) + (1u << (15 - r->frac_bits))) >> (16 - r->frac_bits);
    if (fx == one) { fx = 0; x0++; } /* rounded up to the next pixel */
    if (fy == one) { fy = 0; y0++; }
    if (x0 >= r->sw - 1u) { x0 = r->sw - 2u; fx = one - 1; } /* the last column: lean on it */
    if (y0 >= r->sh - 1u) { y0 = r->sh - 2u; fy = one - 1; }
    *row = (uint16_t)y0;
    return p << (r->x_bits + 2 * r->frac_bits) | x0 << (2 * r->frac_bits) | fx << r->frac_bits | fy;
}

/* The nearest table: entry[p] = y << 16 | x of the sensor pixel nearest probe pixel p's centre,
 * in probe order, or EP_REMAP_UNSEEN. */
static void remap_nearest(ep_remap *r, const ep_lens *l)
{
    uint16_t u, v;
    for (v = 0; v < r->ph; v++) {
        int64_t rho = lens_rho(l, (uint32_t)(((2ull * v + 1) << 29) / r->ph)), x, y;
        for (u = 0; u < r->pw; u++) {
            uint32_t p = (uint32_t)v * r->pw + u, phi = (uint32_t)(((2ull * u + 1) << 31) / r->pw);
            if (!remap_point(r, l, rho, phi, &x, &y)) { r->entry[p] = EP_REMAP_UNSEEN; r->unseen++; continue; }
            r->entry[p] = (uint32_t)((y + 0x8000) >> 16) << 16 | (uint32_t)((x + 0x8000) >> 16);
        }
    }
    r->count = (uint32_t)r->pw * r->ph - r->unseen;
}

/* ---- The area table
 * Each sensor pixel below the horizon gives its value to the probe pixels its footprint
 * overlaps, in shares of their solid angle, so that a probe pixel's value is the mean radiance
 * over its area and a small source keeps its energy L·Ω wherever it falls. The footprint is a
 * box one pixel wide in each direction, radially and around the centre, in probe coordinates
 * (so near the zenith, where a sensor pixel covers many probe columns, it spans them all).
 * At the pole a box fits a square pixel worst (a pixel whose corner is the centre spans a
 * quarter turn, its box less), so there the overlaps are measured instead: each cell of the
 * first rows is cut into points, and each point's solid angle goes to the pixel whose square
 * holds it. Boxes do not tile the sphere exactly, so the overlaps are balanced (Sinkhorn's matrix
 * scaling, AREA_ROUNDS rounds at build time): every sensor pixel's shares add up to its solid
 * angle sinθ / (ρ · dρ/dθ), and every probe pixel's to its own. What is stored is each share
 * as a fraction of its probe pixel (Q15): a frame then needs no division, and a uniform scene
 * stays exactly uniform. Entries, sorted by sensor row and pixel, pack p << 16 | last << 15 | w. */
#define AREA_ROUNDS 12           /* balancing rounds: a sensor pixel's shares then within 0.3% of its solid angle */
#define AREA_CAP_ROUNDS 60       /* and over the polar cap, where the boxes fit worst and the balance comes slowest */
#define AREA_RELAX_Q8 128        /* each factor over-relaxed to f^1.5: as close in half the rounds */
#define AREA_LAST 0x8000u        /* an entry's bit: the last one of its sensor pixel */
#define AREA_W_MAX 0x7FFFu       /* a whole probe pixel, less a 32768th */
#define AREA_POLE_PX 8           /* the polar rows, those that end within 8 px of the centre: shared by points */
#define AREA_POLE_ROWS 8         /* at most so many (a fine probe's rows are thinner than a pixel; 2 KB of stack) */
#define AREA_PT_R 32             /* points a polar cell holds along its row's height (a cell is long and thin) */
#define AREA_PT_A 2              /* and across */

/* The footprint of one sensor pixel: columns [u0, u1) and rows [v0, v1) in probe units (Q16,
 * u may run past pw: it wraps), and its solid angle t (the balancing's units). */
typedef struct { int64_t u0, u1, v0, v1; uint32_t t; } area_box;

/* The rows' top edges as radii on the sensor (Q16 px; the lens's ρ(θ) rises: kept rising), each
 * row's probe pixel in the balancing's units (NULL while only counting), the unit shift that
 * brings every solid angle below 2^30, and the rows the lens sees whole: rows [0, rows), the
 * last one's bottom edge within the fov (a lens of less than 180° ends the table there; the
 * rows past it stay unseen, as the nearest table leaves them). Near the pole a box fits a square
 * pixel worst, so the polar rows [0, pole) are shared by points instead: AREA_PT_R radii a row
 * (pt_rho, Q16 px) and each point's share of its cell (pt_w, the balancing's units). */
typedef struct {
    uint32_t *edge, *sr; unsigned shift; uint16_t pw, ph, rows, pole;
    uint32_t pt_rho[AREA_POLE_ROWS * AREA_PT_R];
    uint32_t pt_w[AREA_POLE_ROWS * AREA_PT_R];
} area_geo;

/* A probe pixel of row v before the shift: its row share of the sphere (Q31) over pw, Q16 more. */
static uint64_t area_pixel_q47(const area_geo *g, uint32_t v) { return ((uint64_t)ep_row_share_q31((uint16_t)v, g->ph, EP_HEMISPHERE) << 16) / g->pw; }

static void area_geo_init(area_geo *g, const ep_remap *r, const ep_lens *l, uint32_t *edge, uint32_t *sr)
{
    uint32_t v;
    uint64_t big = 0, lim;
    int64_t e;
    g->edge = edge; g->sr = sr; g->pw = r->pw; g->ph = r->ph; g->rows = r->ph; g->shift = 0;
    for (v = 0; v <= r->ph; v++) { /* ρ at row v's top edge, θ = (π/2) v / ph, Q16 px */
        e = lens_rho(l, (uint32_t)(((uint64_t)v << 30) / r->ph));
        if (e < 0 && g->rows == r->ph) g->rows = (uint16_t)(v ? v - 1 : 0); /* past the fov */
        edge[v] = e < 0 ? 0xFFFFFFFFu : e > 0xFFFFFFFE ? 0xFFFFFFFEu : (uint32_t)e;
    }
    for (v = 1; v <= r->ph; v++) /* a lens that folds back: keep it rising (and never wrap) */
        if (edge[v] <= edge[v - 1]) edge[v] = edge[v - 1] < 0xFFFFFFFFu ? edge[v - 1] + 1 : 0xFFFFFFFFu;
    for (v = 0; v < r->ph; v++) if (area_pixel_q47(g, v) > big) big = area_pixel_q47(g, v);
    while ((big >> g->shift) >= (1u << 29)) g->shift++; /* sums of a few stay below 2^32 */
    if (sr) for (v = 0; v < r->ph; v++) sr[v] = (uint32_t)(area_pixel_q47(g, v) >> g->shift);
    /* a row is polar while its points stay finer than a pixel: within AREA_POLE_PX radially (a row's height
       over AREA_PT_R), and 0.3 px apart across, ρ · 2π / (pw · AREA_PT_A) ≤ 0.3 (3129 = 2^16 · 0.3 / 2π) */
    lim = (uint64_t)g->pw * AREA_PT_A * 3129;
    if (lim > (uint64_t)AREA_POLE_PX << 16) lim = (uint64_t)AREA_POLE_PX << 16;
    for (g->pole = 0; g->pole < AREA_POLE_ROWS && g->pole < g->rows && g->edge[g->pole + 1] < lim; g->pole++) {
        uint64_t sum = 0, sn[AREA_PT_R];
        unsigned k;
        for (k = 0; k < AREA_PT_R; k++) { /* θ at the point's centre, Q30 a quarter turn: (v + (k + 1/2) / R) / ph */
            uint32_t th = (uint32_t)((((uint64_t)g->pole * 2 * AREA_PT_R + 2 * k + 1) << 29) / ((uint64_t)AREA_PT_R * g->ph));
            int64_t rho = lens_rho(l, th);
            g->pt_rho[g->pole * AREA_PT_R + k] = rho < 0 ? 0 : (uint32_t)rho; /* within 8 px of the centre */
            sum += sn[k] = (uint32_t)ep_sin_q30(th); /* a point's solid angle goes with sinθ */
        }
        for (k = 0; k < AREA_PT_R; k++)
            g->pt_w[g->pole * AREA_PT_R + k] = sr && sum ? (uint32_t)(((uint64_t)sr[g->pole] * sn[k]) / (sum * AREA_PT_A)) : 0;
    }
}

/* The polar cells sensor pixel (x, y) may overlap: rows [*v0, *v1) and *nu columns from *u0
 * (they wrap); 0 when it reaches no polar row. */
static int area_pole_cells(const area_geo *g, const ep_lens *l, uint32_t x, uint32_t y, uint32_t *v0, uint32_t *v1, uint32_t *u0, uint32_t *nu)
{
    int64_t dx = ((int64_t)x << 16) - l->cx_q16, dy = ((int64_t)y << 16) - l->cy_q16, h = 1 << 15;
    int64_t nx = dx > h ? dx - h : dx < -h ? -dx - h : 0, ny = dy > h ? dy - h : dy < -h ? -dy - h : 0; /* the nearest point's offsets */
    int64_t fx = (dx < 0 ? -dx : dx) + h, fy = (dy < 0 ? -dy : dy) + h;                              /* the farthest corner's */
    uint32_t rmin, rmax, v, c;
    if (!g->pole || (uint64_t)(nx * nx + ny * ny) >= (uint64_t)g->edge[g->pole] * g->edge[g->pole]) return 0; /* most pixels: no root taken */
    rmin = ep_isqrt64((uint64_t)(nx * nx + ny * ny)); rmax = ep_isqrt64((uint64_t)(fx * fx + fy * fy));
    for (v = 0; v + 1 < g->pole && g->edge[v + 1] <= rmin; v++) {}
    *v0 = v;
    for (; v < g->pole && g->edge[v] <= rmax; v++) {}
    *v1 = v;
    if (!nx && !ny) { *u0 = 0; *nu = g->pw; return 1; } /* the pixel holds the centre: every azimuth */
    { /* else it spans less than half a turn: its corners' azimuths about its centre's */
        uint32_t ac = ep_atan2((int32_t)(dy >> 4), (int32_t)(dx >> 4)) + l->rot;
        int32_t lo = 0, hi = 0;
        for (c = 0; c < 4; c++) {
            int64_t cx = dx + (c & 1 ? h : -h), cy = dy + (c & 2 ? h : -h);
            int32_t d = (int32_t)(ep_atan2((int32_t)(cy >> 4), (int32_t)(cx >> 4)) + l->rot - ac);
            if (d < lo) lo = d;
            if (d > hi) hi = d;
        }
        *u0 = (uint32_t)(((uint64_t)(ac + (uint32_t)lo) * g->pw) >> 32);
        *nu = (uint32_t)(((uint64_t)(ac + (uint32_t)hi) * g->pw) >> 32) + g->pw - *u0;
        *nu = *nu % g->pw + 1;
    }
    return 1;
}

/* Sensor pixel (x, y)'s shares of the polar cells, as area_shares_of's pairs (out NULL: the
 * candidates counted): each cell's points that fall in the pixel's square, by their solid angle. */
static uint32_t area_pole_shares(const area_geo *g, const ep_lens *l, uint32_t x, uint32_t y, uint32_t *out)
{
    int64_t x0 = ((int64_t)x << 16) - l->cx_q16 - (1 << 15), y0 = ((int64_t)y << 16) - l->cy_q16 - (1 << 15);
    uint32_t v0, v1, u0, nu, v, i, n = 0;
    if (!area_pole_cells(g, l, x, y, &v0, &v1, &u0, &nu)) return 0;
    if (!out) return (v1 - v0) * nu;
    for (v = v0; v < v1; v++)
        for (i = 0; i < nu; i++) {
            uint32_t u = (u0 + i) % g->pw, j, k;
            uint64_t w = 0;
            for (j = 0; j < AREA_PT_A; j++) {
                uint32_t a = (uint32_t)((((uint64_t)u * 2 * AREA_PT_A + 2 * j + 1) << 31) / ((uint64_t)AREA_PT_A * g->pw)) - l->rot;
                int64_t ca = ep_cos_q30(a), sa = ep_sin_q30(a);
                for (k = 0; k < AREA_PT_R; k++) {
                    int64_t rho = (int64_t)g->pt_rho[v * AREA_PT_R + k], px = (rho * ca) >> 30, py = (rho * sa) >> 30;
                    if (px >= x0 && px < x0 + 65536 && py >= y0 && py < y0 + 65536) w += g->pt_w[v * AREA_PT_R + k];
                }
            }
            if (w) { out[2 * n] = v * g->pw + u; out[2 * n + 1] = sat_u32(w); n++; }
        }
    return n;
}

/* Sensor pixel (x, y)'s box; 0 when it lies wholly past the horizon. */
static int area_box_of(const area_geo *g, const ep_lens *l, uint32_t x, uint32_t y, area_box *b)
{
    int64_t dx = ((int64_t)x << 16) - l->cx_q16, dy = ((int64_t)y << 16) - l->cy_q16, de, hu, hv, uc, vc, vce, vis;
    uint32_t rho = ep_isqrt64((uint64_t)(dx * dx + dy * dy)), lo = 0, hi = g->rows, reff, theta;
    uint32_t phi = ep_atan2((int32_t)(dy >> 4), (int32_t)(dx >> 4)) + l->rot; /* >> 4: within atan2's range */
    uint64_t t;
    if (!g->rows || rho >= (uint64_t)g->edge[g->rows] + (1u << 15)) return 0; /* even its inner half is past the horizon (or the fov) */
    if (rho >= g->edge[g->rows]) { lo = g->rows - 1u; }
    else while (hi - lo > 1) { uint32_t m = (lo + hi) / 2; if (g->edge[m] <= rho) lo = m; else hi = m; } /* edge[lo] <= ρ < edge[lo + 1] */
    de = (int64_t)g->edge[lo + 1] - g->edge[lo]; /* px a row here, Q16 */
    vc = ((int64_t)lo << 16) + (((int64_t)rho - g->edge[lo]) << 16) / de;
    uc = (int64_t)(((uint64_t)phi * g->pw) >> 16);
    reff = rho < (1u << 15) ? 1u << 15 : rho; /* the centre pixel: its solid angle as half a pixel out */
    hu = (int64_t)(((((uint64_t)g->pw << 32) / reff) * 5215) >> 16); /* half a pixel around: pw / (4π ρ), 5215 = 2^16 / 4π */
    hv = ((int64_t)1 << 31) / de;                                    /* half a pixel radially, in rows */
    if (hu > (int64_t)g->pw << 15) hu = (int64_t)g->pw << 15;        /* at most the whole circle */
    b->u0 = uc - hu; b->u1 = uc + hu;
    if (b->u0 < 0) { b->u0 += (int64_t)g->pw << 16; b->u1 += (int64_t)g->pw << 16; }
    b->v0 = vc - hv; b->v1 = vc + hv;
    if (b->v0 < 0) b->v0 = 0; /* the pole: the box folds over it, into the same rows */
    vis = (b->v1 > ((int64_t)g->rows << 16) ? ((int64_t)g->rows << 16) : b->v1) - b->v0; /* the part above the horizon */
    if (vis <= 0) return 0;
    /* Ω = sinθ / (ρ ρ'(θ)) sr a px², with ρ' = de · 2ph/π a radian; in a probe pixel's units (Ω/4π,
       Q47, as g->sr): sinθ · 2^46 / (ph · ρ · de), ρ and de in Q16, sinθ in Q30; the part above
       the horizon */
    vce = reff == rho ? vc : ((int64_t)lo << 16) + (((int64_t)reff - g->edge[lo]) << 16) / de;
    theta = (uint32_t)(((uint64_t)vce << 14) / g->ph); /* (π/2) · rows / ph */
    t = ((uint64_t)(uint32_t)ep_sin_q30(theta) << 30) / g->ph;
    t /= ((uint64_t)reff * (uint64_t)de) >> 16 ? ((uint64_t)reff * (uint64_t)de) >> 16 : 1;
    t = ((t >> g->shift) * (uint64_t)vis) / (uint64_t)(b->v1 - b->v0);
    b->t = t > 0x3FFFFFFFu ? 0x3FFFFFFFu : (uint32_t)t;
    if (b->v1 > ((int64_t)g->rows << 16)) b->v1 = (int64_t)g->rows << 16;
    return 1;
}

/* The overlap of [a0, a1) with cell [c, c + 1) in Q16 units of the cell. */
static uint32_t area_overlap(int64_t a0, int64_t a1, int64_t c)
{
    int64_t lo = a0 > (c << 16) ? a0 : c << 16, hi = a1 < ((c + 1) << 16) ? a1 : (c + 1) << 16;
    return hi > lo ? (uint32_t)(hi - lo) : 0;
}

/* Sensor pixel (x, y)'s shares into out as pairs (p | last, W): its points' in the polar rows,
 * then box b's below them, W = (overlap of each probe pixel) · its solid angle; returns how many
 * (at least one: a pixel always has an entry, perhaps of weight 0). */
static uint32_t area_shares_of(const area_geo *g, const ep_lens *l, uint32_t x, uint32_t y, const area_box *b, uint32_t *out)
{
    uint32_t n = area_pole_shares(g, l, x, y, out), v, wv;
    int64_t u;
    for (v = (uint32_t)(b->v0 >> 16) > g->pole ? (uint32_t)(b->v0 >> 16) : g->pole; (int64_t)v << 16 < b->v1 && v < g->rows; v++) {
        uint32_t ov = area_overlap(b->v0, b->v1, v), sr = g->sr[v];
        if (!ov) continue;
        wv = (uint32_t)(((uint64_t)ov * sr) >> 16);
        for (u = b->u0 >> 16; u << 16 < b->u1; u++) {
            uint32_t ou = area_overlap(b->u0, b->u1, u);
            if (!ou) continue;
            if (out) { out[2 * n] = v * g->pw + (uint32_t)(u % g->pw); out[2 * n + 1] = (uint32_t)(((uint64_t)ou * wv) >> 16); }
            n++;
        }
    }
    if (!n) { if (out) { out[0] = 0; out[1] = 0; } n = 1; }
    if (out) out[2 * (n - 1)] |= 1u << 31; /* the pixel's last pair */
    return n;
}

/* The span of sensor row y whose boxes reach above the horizon: [*x0, *x1). */
static void area_span(const area_geo *g, const ep_lens *l, uint32_t sw, uint32_t y, uint32_t *x0, uint32_t *x1)
{
    int64_t dy = ((int64_t)y << 16) - l->cy_q16;
    uint64_t lim = (uint64_t)g->edge[g->rows] + (1u << 15), lim2 = lim * lim;
    uint32_t x;
    *x0 = sw; *x1 = 0;
    if (!g->rows) return;
    if (lim > 0xFFFFFFFFu) lim2 = UINT64_MAX;
    for (x = 0; x < sw; x++) {
        int64_t dx = ((int64_t)x << 16) - l->cx_q16;
        if ((uint64_t)(dx * dx + dy * dy) < lim2) { if (*x0 == sw) *x0 = x; *x1 = x + 1; }
    }
}

/* At most how many entries the area table holds (each pixel's box spans at most its width in
 * columns and rows, plus one each), without the box's azimuth; *pixels gets the sensor pixels. */
static size_t area_bound(const ep_remap *r, const ep_lens *l, uint32_t *edge, size_t *pixels)
{
    area_geo g;
    size_t n = 0;
    uint32_t y, x, x0, x1;
    area_geo_init(&g, r, l, edge, NULL);
    *pixels = 0;
    for (y = 0; y < r->sh; y++) {
        int64_t dy = ((int64_t)y << 16) - l->cy_q16;
        area_span(&g, l, r->sw, y, &x0, &x1);
        for (x = x0; x < x1; x++) {
            int64_t dx = ((int64_t)x << 16) - l->cx_q16;
            uint32_t rho = ep_isqrt64((uint64_t)(dx * dx + dy * dy)), lo = 0, hi = g.rows, reff = rho < (1u << 15) ? 1u << 15 : rho;
            uint64_t de, cols, rows;
            if (rho >= g.edge[g.rows]) lo = g.rows - 1u;
            else while (hi - lo > 1) { uint32_t m = (lo + hi) / 2; if (g.edge[m] <= rho) lo = m; else hi = m; }
            de = (uint64_t)g.edge[lo + 1] - g.edge[lo];
            cols = ((((((uint64_t)g.pw << 32) / reff) * 5215) >> 16) >> 15) + 2; /* 2hu, as area_box_of's */
            rows = (((uint64_t)1 << 32) / de >> 16) + 2;                       /* 2hv */
            n += (cols > g.pw + 1u ? g.pw + 1u : cols) * (rows > g.ph ? g.ph : rows) + area_pole_shares(&g, l, x, y, NULL);
            (*pixels)++;
        }
    }
    return n;
}

/* A run of whole sensor pixels' pairs, [e0, e1), the first pixel being pixel s0. */
typedef struct { uint32_t e0, e1, s0; } area_run;

/* Each probe pixel's total over the runs' pairs into sum (those below plim). */
static void area_totals(const uint32_t *pair, const area_run *run, uint32_t nrun, uint32_t *sum, uint32_t plim)
{
    uint32_t k, i, p;
    memset(sum, 0, sizeof *sum * plim);
    for (k = 0; k < nrun; k++)
        for (i = run[k].e0; i < run[k].e1; i++) { p = pair[2 * i] & 0xFFFFu; if (p < plim) sum[p] = sat_u32((uint64_t)sum[p] + pair[2 * i + 1]); }
}

/* A balancing factor (Q30) over-relaxed, f^AREA_RELAX to first order: the balance comes in fewer
 * rounds; kept within [1/4, 4). */
static uint64_t area_relax(uint64_t f)
{
    int64_t g;
    if (f > 0xFFFFFFFFu) f = 0xFFFFFFFFu; /* the result saturates there anyway; the product below stays in range */
    g = (int64_t)f + ((int64_t)f - (1 << 30)) * AREA_RELAX_Q8 / 256;
    return g < (1 << 28) ? 1u << 28 : g >= ((int64_t)1 << 32) ? 0xFFFFFFFFu : (uint64_t)g;
}

/* One balancing round over the runs: every sensor pixel's shares scaled to its solid angle t,
 * then every probe pixel below plim to its own (col), sum the scratch for their totals and then
 * their factors (Q30: one division a pixel, not a share). */
static void area_balance(uint32_t *pair, const area_run *run, uint32_t nrun, const uint32_t *t, const uint32_t *col, uint32_t *sum, uint32_t plim)
{
    uint32_t k, i, j, s, p;
    for (k = 0; k < nrun; k++)
        for (i = run[k].e0, s = run[k].s0; i < run[k].e1; i = j, s++) { /* rows: each sensor pixel to its solid angle */
            uint64_t tot = 0;
            for (j = i; j < run[k].e1; j++) { tot += pair[2 * j + 1]; if (pair[2 * j] >> 31) { j++; break; } }
            if (tot) { uint64_t f = area_relax(((uint64_t)t[s] << 30) / tot); uint32_t q; for (q = i; q < j; q++) pair[2 * q + 1] = sat_u32((pair[2 * q + 1] * f) >> 30); }
        }
    area_totals(pair, run, nrun, sum, plim);
    for (p = 0; p < plim; p++) sum[p] = sum[p] && col[p] ? (uint32_t)area_relax(((uint64_t)col[p] << 30) / sum[p]) : 1u << 30;
    for (k = 0; k < nrun; k++)
        for (i = run[k].e0; i < run[k].e1; i++) { /* columns: each probe pixel to its own */
            p = pair[2 * i] & 0xFFFFu;
            if (p < plim) pair[2 * i + 1] = sat_u32((pair[2 * i + 1] * (uint64_t)sum[p]) >> 30);
        }
}

/* The polar cap's runs: in each sensor row, the pixels within rc (Q16 px) of the centre, those that
 * share into the cap's rows; returns how many. soff[y]: row y's first pixel. */
static uint32_t area_cap_runs(const ep_remap *r, const ep_lens *l, const uint32_t *pair, const uint32_t *soff, uint64_t rc, area_run *run)
{
    uint32_t y, nrun = 0;
    for (y = 0; y < r->sh; y++) {
        int64_t dy = ((int64_t)y << 16) - l->cy_q16;
        uint32_t x = r->row_span[y] & 0xFFFF, i = r->row_start[y], s = soff[y];
        area_run cur = {0, 0, 0};
        int in = 0;
        if ((uint64_t)(dy < 0 ? -dy : dy) >= rc) continue;
        while (i < r->row_start[y + 1]) {
            int64_t dx = ((int64_t)x << 16) - l->cx_q16;
            int near = (uint64_t)(dx * dx + dy * dy) < rc * rc;
            if (near && !in) { cur.e0 = i; cur.s0 = s; in = 1; }
            if (!near && in) break;
            while (!(pair[2 * i] >> 31)) i++; /* past the pixel's pairs */
            i++; x++; s++;
        }
        if (in) { cur.e1 = i; run[nrun++] = cur; }
    }
    return nrun;
}

/* Builds the area table: the pairs and targets, the balancing (then more rounds over the polar
 * cap, the first tenth of the rows, where the boxes fit the pixels worst and the balance comes
 * slowest), then each share as a fraction of its probe pixel, in place. tmp holds edges (ph + 1),
 * the rows' pixel units (ph), the pixels' targets, two words a probe pixel (targets, totals), the
 * rows' first pixels (sh + 1) and the cap's runs (3 sh). */
static void remap_area(ep_remap *r, const ep_lens *l, uint32_t *pair, uint32_t *tmp, size_t pixels)
{
    uint32_t npx = (uint32_t)r->pw * r->ph, y, x, x0, x1, p, round, nrun, vcap;
    uint32_t *edge = tmp, *sr = edge + r->ph + 1u, *t = sr + r->ph, *col = t + pixels, *sum = col + npx, *soff = sum + npx;
    area_run *run = (area_run *)(soff + r->sh + 1u), all;
    size_t n = 0, s = 0, i;
    uint64_t tt = 0, tc = 0;
    area_geo g;
    area_geo_init(&g, r, l, edge, sr);
    r->row_start[0] = 0;
    for (y = 0; y < r->sh; y++) {
        area_span(&g, l, r->sw, y, &x0, &x1);
        r->row_span[y] = x1 > x0 ? x0 | x1 << 16 : 0; /* an empty row as 0, 0: even, so no 4:2:2 row starts there */
        soff[y] = (uint32_t)s;
        for (x = x0; x < x1; x++) {
            area_box b;
            if (area_box_of(&g, l, x, y, &b)) { n += area_shares_of(&g, l, x, y, &b, pair + 2 * n); t[s] = b.t; }
            else { pair[2 * n] = 1u << 31; pair[2 * n + 1] = 0; n++; t[s] = 0; }
            tt += t[s++];
        }
        r->row_start[y + 1] = (uint32_t)n;
    }
    /* the probe pixels' targets, those the sensor covers at least half of, in the pixels' total */
    all.e0 = 0; all.e1 = (uint32_t)n; all.s0 = 0;
    area_totals(pair, &all, 1, sum, npx);
    for (p = 0; p < npx; p++) { uint32_t full = sr[p / r->pw]; col[p] = 2 * (uint64_t)sum[p] >= full ? full : sum[p]; tc += col[p]; }
    for (p = 0; p < npx && tc; p++) col[p] = (uint32_t)muldiv_frac(col[p], tt, tc);
    for (round = 0; round < AREA_ROUNDS; round++) area_balance(pair, &all, 1, t, col, sum, npx);
    vcap = r->ph / 9 ? r->ph / 9 : 1;
    nrun = area_cap_runs(r, l, pair, soff, (uint64_t)edge[vcap] + (2u << 16), run);
    for (round = 0; round < AREA_CAP_ROUNDS; round++) area_balance(pair, run, nrun, t, col, sum, vcap * r->pw);
    /* each share as a fraction of its probe pixel's total, Q15, in place; col[p] gathers the
       pixel's shares (bits 0..16) and its largest (from bit 17) */
    area_totals(pair, &all, 1, sum, npx);
    memset(r->area_w, 0, sizeof *r->area_w * npx);
    memset(col, 0, sizeof *col * npx);
    for (i = 0; i < n; i++) {
        uint32_t last = pair[2 * i] >> 31, w;
        p = pair[2 * i] & 0xFFFFu;
        w = sum[p] ? (uint32_t)((((uint64_t)pair[2 * i + 1] << 15) + sum[p] / 2) / sum[p]) : 0;
        if (w > AREA_W_MAX) w = AREA_W_MAX;
        if (w > col[p] >> 17) col[p] = (col[p] & 0x1FFFFu) | w << 17;
        col[p] += w; /* below 2^17: the shares of a pixel add up to about 2^15 */
        r->area_idx[i] = p << 16 | (last ? AREA_LAST : 0) | w;
    }
    /* then the rounding's residual to each pixel's largest share, so its shares add up to 2^15
       (to 2^15 - 1 where one share is the whole pixel): a uniform scene fuses uniform */
    for (i = 0; i < n; i++) {
        uint32_t e = r->area_idx[i], w = e & AREA_W_MAX, c;
        int32_t fixed;
        p = e >> 16;
        c = col[p];
        if (!w || w != c >> 17) continue;
        fixed = (int32_t)w + (int32_t)(1u << 15) - (int32_t)(c & 0x1FFFFu);
        w = fixed < 1 ? 1 : fixed > (int32_t)AREA_W_MAX ? AREA_W_MAX : (uint32_t)fixed;
        r->area_idx[i] = (e & ~AREA_W_MAX) | w;
        col[p] = c & 0x1FFFFu; /* its largest share: taken (0 is no share's) */
    }
    for (i = 0; i < n; i++) if (r->area_idx[i] & AREA_W_MAX) r->area_w[r->area_idx[i] >> 16] = 1;
    r->count = (uint32_t)n;
}

/* An area table: the nearest table, row_span (sh), area_w (pw·ph), then while it is built the pairs
 * (two words an entry; one once built), the rows' edges (ph + 1), the sensor pixels' solid angles
 * and two words a probe pixel. */
static size_t remap_words_of(const ep_lens *l, uint16_t pw, uint16_t ph, uint8_t taps, size_t *n, size_t *pixels)
{
    size_t npx = (size_t)pw * ph, base;
    uint32_t edge[EP_AREA_MAX_ROWS + 1];
    ep_remap r;
    *n = *pixels = 0;
    if (!l) return 0;
    base = EP_REMAP_WORDS(pw, ph, l->h, taps == EP_TAPS_AREA ? EP_TAPS_NEAREST : taps); /* an area table adds to the nearest one */
    if (taps != EP_TAPS_AREA) return base;
    if (!pw || !ph || ph > EP_AREA_MAX_ROWS || l->w < 2 || l->h < 2 || l->w > EP_MAX_WIDTH || l->h > EP_MAX_HEIGHT) return 0;
    memset(&r, 0, sizeof r);
    r.pw = pw; r.ph = ph; r.sw = l->w; r.sh = l->h;
    *n = area_bound(&r, l, edge, pixels);
    return base + l->h + npx + 2 * *n + ph + 1u + ph + *pixels + 2 * npx + l->h + 1u + 3u * l->h;
}

size_t ep_remap_words(const ep_lens *l, uint16_t pw, uint16_t ph, uint8_t taps)
{
    size_t n, pixels;
    return remap_words_of(l, pw, ph, taps, &n, &pixels);
}

ep_err ep_remap_build(ep_remap *r, const ep_lens *l, uint16_t pw, uint16_t ph, uint8_t taps, uint32_t *work, size_t words)
{
    uint32_t npx = (uint32_t)pw * ph, y, total = 0;
    size_t n, pixels;
    uint16_t u, v;
    unsigned pass, bits, side = taps == 16 ? 4 : taps == 4 ? 2 : 1, s, t;
    int64_t rho90;
    if (!r || !l || !work || !pw || !ph || l->w < 2 || l->h < 2 || (taps > 2 && taps != 4 && taps != 16)) return EP_E_ARG;
    if (npx > EP_MAX_PROBE_PX || l->w > EP_MAX_WIDTH || l->h > EP_MAX_HEIGHT) return EP_E_RANGE;
    if (taps == EP_TAPS_AREA && (npx > 65535u || ph > EP_AREA_MAX_ROWS)) return EP_E_RANGE; /* an area entry holds the probe index in 16 bits */
    if (words < remap_words_of(l, pw, ph, taps, &n, &pixels)) return EP_E_SPACE;
    memset(r, 0, sizeof *r);
    r->pw = pw; r->ph = ph; r->sw = l->w; r->sh = l->h; r->taps = taps;
    r->idx_bits = (uint8_t)bitlen64(npx - 1);
    r->x_bits = (uint8_t)bitlen64(l->w - 1u);
    bits = 32u - r->idx_bits - r->x_bits;
    r->frac_bits = (uint8_t)(bits / 2 > 8 ? 8 : bits / 2);
    if (taps && r->frac_bits < 2) return EP_E_RANGE; /* a probe and sensor this large need a wider entry */
    r->entry = work;
    r->row_start = work + (size_t)(remap_by_pixel(taps) ? 1 : taps) * npx;
    r->row_gain_q16 = r->row_start + l->h + 1;
    memset(r->row_start, 0, sizeof *r->row_start * (l->h + 1u));
    rho90 = lens_rho(l, 1u << 30);
    if (rho90 <= 0) rho90 = lens_rho(l, l->fov / 2);
    for (v = 0; v < ph; v++) r->row_gain_q16[v] = remap_row_gain(l, lens_rho(l, (uint32_t)(((2ull * v + 1) << 29) / ph)), rho90);
    if (remap_by_pixel(taps)) remap_nearest(r, l);
    if (taps == EP_TAPS_AREA) {
        r->row_span = r->row_gain_q16 + ph;
        r->area_w = r->row_span + l->h;
        r->area_idx = r->area_w + npx;
        remap_area(r, l, r->area_idx, r->area_idx + 2 * n, pixels); /* the work past the pairs' bound */
    }
    if (remap_by_pixel(taps)) return EP_OK;
    /* pass 0 counts the entries of each tap row, pass 1 places them (a counting sort). With
     * four taps, each sits at the centre of a quarter of the probe pixel */
    for (pass = 0; pass < 2; pass++) {
        for (v = 0; v < ph; v++) {
            int64_t rho[4];
            for (s = 0; s < side; s++) /* θ = (π/2)(v + (2s + 1)/(2 side))/ph, π/2 being 2^30 */
                rho[s] = lens_rho(l, (uint32_t)(((2ull * side * v + 2 * s + 1) << 30) / (2ull * side * ph)));
            for (u = 0; u < pw; u++) {
                uint32_t p = (uint32_t)v * pw + u;
                int seen = 0;
                for (s = 0; s < side; s++)
                    for (t = 0; t < side; t++) {
                        uint32_t phi = (uint32_t)(((2ull * side * u + 2 * t + 1) << 32) / (2ull * side * pw));
                        uint16_t row;
                        int ok;
                        uint32_t e = remap_tap(r, l, rho[s], phi, p, &row, &ok);
                        if (!ok) continue;
                        seen = 1;
                        if (pass == 0) r->row_start[row + 1]++;
                        else r->entry[r->row_start[row]++] = e;
                    }
                if (pass == 0 && !seen) r->unseen++;
            }
        }
        if (pass == 0) {
            for (y = 0; y < l->h; y++) { total += r->row_start[y + 1]; r->row_start[y + 1] = total; }
            r->count = total; /* row_start[y] is now where row y begins; pass 1 advances it to its end */
        }
    }
    /* each row_start[y] now holds row y's end, which is row y + 1's start: shift back */
    for (y = l->h; y > 0; y--) r->row_start[y] = r->row_start[y - 1];
    r->row_start[0] = 0;
    return EP_OK;
}

/* ---- Fusion at remap */

#define FUSE_W_MAX 31      /* the hat weight's peak: EP_MAX_FRAMES · 31 stays below the two markers */
#define FUSE_DARK_FB 254   /* wsum marker: no frame was exposed well; the longest one's value is held */
#define FUSE_SAT_FB 255    /* wsum marker: every frame saturated; the shortest one's value is held */
typedef char fuse_markers_fit[EP_MAX_FRAMES * FUSE_W_MAX < FUSE_DARK_FB ? 1 : -1];

/* x / 2^shift, rounded: a truncation would pull every dim value down, by up to a step, and a
 * long burst's darkest well-exposed values are only some tens of steps. */
static uint64_t fuse_round_shift(uint64_t x, unsigned shift) { return (x + ((uint64_t)1 << shift >> 1)) >> shift; }

/* Motion's noise floor for frame k: two code values of a linear response, in the sums' units. */
static uint32_t fuse_floor2(const ep_fuse *f, unsigned k) { return (uint32_t)((((uint64_t)2 << 16 >> f->bits) * f->m_q8[k]) >> f->shift); }

ep_err ep_fuse_begin(ep_fuse *f, const ep_remap *map, const ep_calib *cal, uint8_t format,
                     const uint32_t *times_us, unsigned n, ep_image *probe, uint8_t *wsum,
                     uint8_t *flags, uint32_t *best)
{
    uint32_t npx, z, zmax, lo, hi, k;
    uint64_t bound = 0;
    if (!f || !map || !cal || !times_us || !probe || !probe->px || !wsum) return EP_E_ARG;
    if (n == 0 || n > EP_MAX_FRAMES || format > EP_PIX_RGB16) return EP_E_ARG;
    if ((cal->bits != 8 && cal->bits != 10) || (cal->bits != 8 && format != EP_PIX_RGB16)) return EP_E_ARG;
    if (probe->w != map->pw || probe->h != map->ph || probe->layout != EP_HEMISPHERE) return EP_E_ARG;
    if ((format == EP_PIX_YUYV || format == EP_PIX_UYVY) && (map->sw & 1)) return EP_E_ARG; /* 4:2:2 comes in whole pairs */
    memset(f, 0, sizeof *f);
    f->map = map; f->probe = probe; f->wsum = wsum; f->flags = flags; f->best = best;
    f->g = cal->response; f->bits = cal->bits; f->scale_log2 = cal->lens.scale_log2; f->format = format; f->nframes = (uint8_t)n;
    f->motion_q8 = 16; /* a fused value 1/16 away from the best-exposed frame (plus two code values) moved */
    f->motion = best != NULL;
    for (k = 0; k < n; k++) {
        if (!times_us[k]) return EP_E_ARG;
        if (times_us[k] > times_us[f->longest]) f->longest = (uint8_t)k;
        if (times_us[k] < times_us[f->shortest]) f->shortest = (uint8_t)k;
    }
    for (k = 0; k < n; k++) {
        uint64_t m = ((uint64_t)times_us[f->longest] << 8) / times_us[k];
        if (m > (1u << 24)) return EP_E_RANGE; /* exposures more than 65536 : 1 apart */
        f->m_q8[k] = (uint32_t)m;
        bound += (uint64_t)FUSE_W_MAX * 65535u * m;
    }
    f->shift = (uint8_t)(bitlen64(bound) > 32 ? bitlen64(bound) - 32 : 0);
    f->time_unit_q16 = (uint32_t)((1000000ull << 16) / times_us[f->longest]);
    /* the hat over code values, 31 at mid-range; zero in the top 1/32 (saturation) and where
     * the linear exposure is below 1/256 of full scale (there read noise and quantisation
     * dominate, however steep the response's toe spreads those codes) */
    zmax = (1u << f->bits) - 1;
    for (lo = 0; lo < zmax && cal->response[lo] < 256; lo++) {}
    hi = zmax - zmax / 32;
    if (lo + 2 > hi) return EP_E_ARG; /* a response without a usable range */
    for (z = 0; z <= zmax; z++)
        f->wlut[z] = (uint8_t)(z < lo || z > hi ? 0 : 1 + (FUSE_W_MAX - 1) * (z - lo < hi - z ? z - lo : hi - z) / ((hi - lo + 1) / 2));
    npx = (uint32_t)map->pw * map->ph;
    if (!remap_by_pixel(map->taps)) { /* the nearest and area paths write every pixel and need no sums */
        memset(probe->px, 0, sizeof *probe->px * 3u * npx);
        memset(wsum, 0, 3u * npx);
    }
    if (flags) memset(flags, 0, npx);
    if (best) memset(best, 0, sizeof *best * 4u * npx);
    return EP_OK;
}

/* Inlined into each caller: a loop per pixel format, so its fetches become a few loads. */
#if defined(__GNUC__)
#define EP_ALWAYS_INLINE static inline __attribute__((always_inline))
#define EP_NOINLINE __attribute__((noinline))
#else
#define EP_ALWAYS_INLINE static inline
#define EP_NOINLINE
#endif

/* One call per pixel format with the format a constant, so each loop's fetches inline to a few
 * loads: CALL(fmt) is a macro of the caller. */
#define FUSE_BY_FORMAT(format, CALL) switch (format) { \
    case EP_PIX_RGB888: CALL(EP_PIX_RGB888); break; \
    case EP_PIX_YUYV: CALL(EP_PIX_YUYV); break; \
    case EP_PIX_UYVY: CALL(EP_PIX_UYVY); break; \
    case EP_PIX_RGB565: CALL(EP_PIX_RGB565); break; \
    default: CALL(EP_PIX_RGB16); break; }

/* Unrolls the loop over the three channels, so per-channel arrays stay in registers. */
#if defined(__GNUC__) && (__GNUC__ >= 8 || defined(__clang__))
#define EP_UNROLL _Pragma("GCC unroll 4")
#else
#define EP_UNROLL
#endif

/* BT.601 full range in Q8, by chroma byte c: each product and its rounding term once, in a
 * table, not per pixel (four multiplies a fetch); as a macro list, so the tables are constant. */
#define YUV_R(c) (((359 * ((c) - 128) + 128) >> 8))
#define YUV_B(c) (((454 * ((c) - 128) + 128) >> 8))
#define YUV_GU(c) (-88 * ((c) - 128))
#define YUV_GV(c) (127 - 183 * ((c) - 128)) /* the two add up to 255 - (G's term + 128): >> 8 is then -(that >> 8) */
#define YUV4(F, c) F(c), F(c + 1), F(c + 2), F(c + 3)
#define YUV16(F, c) YUV4(F, c), YUV4(F, c + 4), YUV4(F, c + 8), YUV4(F, c + 12)
#define YUV64(F, c) YUV16(F, c), YUV16(F, c + 16), YUV16(F, c + 32), YUV16(F, c + 48)
#define YUV256(F) {YUV64(F, 0), YUV64(F, 64), YUV64(F, 128), YUV64(F, 192)}
/* A code clamped to 0..255, at index code + 256: every Y plus a term above lies in -256..511. */
#define YUV_CLAMP(c) ((c) < 256 ? 0 : (c) > 511 ? 255 : ((c) - 256) & 255) /* the mask: every branch in range, for the compilers */
static const struct {
    int16_t lut[4][256]; /* R by V, B by U, G by U and by V */
    uint8_t clamp[768];
} yuv = {{YUV256(YUV_R), YUV256(YUV_B), YUV256(YUV_GU), YUV256(YUV_GV)}, /* one object: one base address in the loops */
         {YUV64(YUV_CLAMP, 0), YUV64(YUV_CLAMP, 64), YUV64(YUV_CLAMP, 128), YUV64(YUV_CLAMP, 192),
          YUV64(YUV_CLAMP, 256), YUV64(YUV_CLAMP, 320), YUV64(YUV_CLAMP, 384), YUV64(YUV_CLAMP, 448),
          YUV64(YUV_CLAMP, 512), YUV64(YUV_CLAMP, 576), YUV64(YUV_CLAMP, 640), YUV64(YUV_CLAMP, 704)}};

/* What the chroma of the 4:2:2 pair at q adds to Y in R, G and B. */
EP_ALWAYS_INLINE void yuv_terms(uint8_t fmt, const uint8_t *q, ptrdiff_t t[3]) /* as offsets: no widening per pixel */
{
    uint32_t cu = fmt == EP_PIX_YUYV ? q[1] : q[0], cv = fmt == EP_PIX_YUYV ? q[3] : q[2];
    t[0] = yuv.lut[0][cv]; t[1] = ((ptrdiff_t)yuv.lut[2][cu] + yuv.lut[3][cv]) >> 8; t[2] = yuv.lut[1][cu];
}

/* The Y of pixel j (0 or 1) of the pair at q. */
EP_ALWAYS_INLINE uint32_t yuv_y(uint8_t fmt, const uint8_t *q, uint32_t j) { return fmt == EP_PIX_YUYV ? q[2 * j] : q[1 + 2 * j]; }

/* Y plus each term, clamped to a code by the table at Y. */
EP_ALWAYS_INLINE void yuv_codes(uint32_t y, const ptrdiff_t t[3], uint32_t z[3])
{
    const uint8_t *cl = yuv.clamp + 256 + y;
    z[0] = cl[t[0]]; z[1] = cl[t[1]]; z[2] = cl[t[2]];
}

/* The code values of pixel x of a row. */
EP_ALWAYS_INLINE void fuse_fetch(uint8_t fmt, uint32_t zmax, const uint8_t *row, uint32_t x, uint32_t z[3])
{
    switch (fmt) {
    case EP_PIX_RGB888: row += 3 * x; z[0] = row[0]; z[1] = row[1]; z[2] = row[2]; return;
    case EP_PIX_RGB565: {
        uint32_t p = row[2 * x] | (uint32_t)row[2 * x + 1] << 8, r5 = p >> 11, g6 = (p >> 5) & 63, b5 = p & 31;
        z[0] = r5 << 3 | r5 >> 2; z[1] = g6 << 2 | g6 >> 4; z[2] = b5 << 3 | b5 >> 2; /* replicate: 31 → 255 */
        return;
    }
    case EP_PIX_RGB16: {
        uint32_t c;
        row += 6 * x;
        for (c = 0; c < 3; c++) { z[c] = row[2 * c] | (uint32_t)row[2 * c + 1] << 8; if (z[c] > zmax) z[c] = zmax; }
        return;
    }
    default: { /* YUYV, UYVY: two pixels share U and V */
        const uint8_t *q = row + 4 * (x >> 1);
        ptrdiff_t t[3];
        yuv_terms(fmt, q, t);
        yuv_codes(yuv_y(fmt, q, x & 1), t, z);
        return;
    }
    }
}

/* What the loop reads, copied out of the state so the compiler may keep it in registers
 * (stores into the probe could otherwise alias the state's fields). */
typedef struct {
    const uint16_t *g;
    const uint8_t *wlut;
    uint32_t *px, *best;
    uint8_t *wsum;
    uint32_t m, mid, k;
    unsigned shift;
    int fb_short, fb_long; /* this frame is the shortest, the longest */
} fuse_loop;

/* One channel of one probe pixel: bilinear in the linear domain, weighed by the worst of the
 * four taps, added to the probe's sums. */
EP_ALWAYS_INLINE void fuse_channel(const fuse_loop *L, uint32_t p, unsigned c, uint32_t a, uint32_t b, uint32_t d, uint32_t e,
                                   uint32_t w00, uint32_t w01, uint32_t w10, uint32_t w11, unsigned fb2)
{
    uint32_t lin = (L->g[a] * w00 + L->g[b] * w01 + L->g[d] * w10 + L->g[e] * w11) >> fb2;
    uint32_t zm = a > b ? a : b, zn = d > e ? d : e, wt, val;
    uint32_t *px = L->px + 3 * p + c;
    uint8_t *ws = L->wsum + 3 * p + c;
    if (zn > zm) zm = zn;
    wt = L->wlut[zm];
    val = (uint32_t)fuse_round_shift((uint64_t)lin * L->m, L->shift);
    if (wt) {
        uint64_t acc;
        if (*ws >= FUSE_DARK_FB) { *ws = 0; *px = 0; } /* a real sample replaces a fallback */
        acc = *px + (uint64_t)wt * val;
        *px = acc > 0xFFFFFFFFu ? 0xFFFFFFFFu : (uint32_t)acc;
        *ws = (uint8_t)(*ws + wt);
        if (L->best) { /* the best-exposed frame so far, for motion rejection */
            uint32_t *bp = L->best + 4 * p, bw = (bp[3] >> (5 * c)) & 31;
            if (wt > bw || (wt == bw && L->k < ((bp[3] >> (15 + 3 * c)) & 7))) { /* ties to the lower frame: any order gives one answer */
                bp[c] = val;
                bp[3] = (bp[3] & ~(31u << (5 * c)) & ~(7u << (15 + 3 * c))) | wt << (5 * c) | L->k << (15 + 3 * c);
            }
        }
    } else if (*ws == 0 || *ws >= FUSE_DARK_FB) { /* no good sample yet: hold a fallback */
        if (zm >= L->mid && L->fb_short) { *px = val; *ws = FUSE_SAT_FB; }
        else if (zm < L->mid && L->fb_long && *ws != FUSE_SAT_FB) { *px = val; *ws = FUSE_DARK_FB; }
    }
}

/* The entries [i, end) of one tap row in frame k. */
EP_ALWAYS_INLINE void fuse_span(ep_fuse *f, uint8_t fmt, unsigned k, uint32_t i, uint32_t end, const uint8_t *row0, const uint8_t *row1)
{
    const ep_remap *r = f->map;
    const uint32_t *entry = r->entry;
    uint32_t fb = r->frac_bits, fmask = (1u << fb) - 1, xmask = (1u << r->x_bits) - 1, one = 1u << fb;
    uint32_t zmax = (1u << f->bits) - 1;
    unsigned pshift = r->x_bits + 2 * fb;
    fuse_loop L;
    L.g = f->g; L.wlut = f->wlut; L.px = f->probe->px; L.best = f->best; L.wsum = f->wsum;
    L.m = f->m_q8[k]; L.mid = 1u << (f->bits - 1); L.k = k; L.shift = f->shift;
    L.fb_short = k == f->shortest; L.fb_long = k == f->longest;
    for (; i < end; i++) {
        uint32_t e = entry[i], p = e >> pshift, x = (e >> (2 * fb)) & xmask;
        uint32_t fx = (e >> fb) & fmask, fy = e & fmask;
        uint32_t w00 = (one - fx) * (one - fy), w01 = fx * (one - fy), w10 = (one - fx) * fy, w11 = fx * fy;
        uint32_t z00[3], z01[3], z10[3], z11[3];
        fuse_fetch(fmt, zmax, row0, x, z00); fuse_fetch(fmt, zmax, row0, x + 1, z01);
        fuse_fetch(fmt, zmax, row1, x, z10); fuse_fetch(fmt, zmax, row1, x + 1, z11);
        fuse_channel(&L, p, 0, z00[0], z01[0], z10[0], z11[0], w00, w01, w10, w11, 2 * fb);
        fuse_channel(&L, p, 1, z00[1], z01[1], z10[1], z11[1], w00, w01, w10, w11, 2 * fb);
        fuse_channel(&L, p, 2, z00[2], z01[2], z10[2], z11[2], w00, w01, w10, w11, 2 * fb);
    }
}

ep_err ep_fuse_rows(ep_fuse *f, unsigned k, uint16_t y, const uint8_t *row0, const uint8_t *row1)
{
    uint32_t i, end;
    if (!f || !f->map || !row0 || !row1 || k >= f->nframes) return EP_E_ARG;
    if (y + 1u >= f->map->sh || f->map->taps != 1) return EP_E_ARG; /* 4 taps: ep_fuse_burst */
    i = f->map->row_start[y];
    end = f->map->row_start[y + 1];
#define SPAN(fmt) fuse_span(f, fmt, k, i, end, row0, row1)
    FUSE_BY_FORMAT(f->format, SPAN)
#undef SPAN
    return EP_OK;
}

ep_err ep_fuse_frame(ep_fuse *f, unsigned k, const uint8_t *frame, size_t stride)
{
    uint16_t y;
    ep_err e;
    if (!f || !f->map || !frame) return EP_E_ARG;
    for (y = 0; y + 1u < f->map->sh; y++)
        if ((e = ep_fuse_rows(f, k, y, frame + y * stride, frame + (y + 1u) * stride)) != EP_OK) return e;
    return EP_OK;
}

/* ---- Fusion of a whole burst at once: each tap pixel fused on its own, then interpolated */

/* Work memory: per frame a table g(z)·m_k >> shift, and two sensor rows of fused values with a
 * flag byte each (as words); the pixel paths' packed tables instead, and with an area table
 * wide ones (three times), the probe's 64-bit sums (and a word to align them) and a sensor
 * row's packed sums (EP_FUSE_BURST_WORDS). */
static size_t fuse_words(uint16_t sensor_w, size_t npx, uint8_t taps, unsigned nframes, unsigned bits)
{
    return EP_FUSE_BURST_WORDS(sensor_w, npx, 1, taps, nframes, bits); /* as npx x 1: only the pixels count */
}

size_t ep_fuse_burst_words(const ep_remap *map, unsigned nframes, unsigned bits)
{
    return map ? fuse_words(map->sw, (size_t)map->pw * map->ph, map->taps, nframes, bits) : 0;
}

typedef struct {
    uint32_t *val[2];   /* fused R, G, B of the sensor row held in each slot */
    uint8_t *fl[2];     /* its EP_FUSE_* bits */
    int32_t row[2];     /* which sensor row a slot holds (−1: none) */
    uint32_t lo[2], hi[2]; /* the fused span [lo, hi) of that row */
    const uint32_t *gm; /* per frame, 2^bits entries */
} fuse_rows_cache;

/* What the per-pixel merge reads, in locals: stores through the outputs could alias f. */
typedef struct {
    const uint8_t *wlut, *rows[EP_MAX_FRAMES];
    const uint32_t *gm[EP_MAX_FRAMES]; /* frame k's g(z)/t_k table */
    uint32_t floor2[EP_MAX_FRAMES];    /* two code values of frame k, for motion */
    uint32_t zmax, mid, ks, kl, motion, motion_q8, sat, dark, moved;
} burst_loop;

/* One sensor pixel x across n frames, per channel: Σ w g/t / Σ w over its own codes (the
 * textbook per-pixel merge), with the fallbacks and, when asked, motion rejection. n is a
 * constant where it is inlined for the default burst of three, so the loops unroll. */
EP_ALWAYS_INLINE uint8_t burst_pixel(burst_loop *L, uint8_t fmt, uint32_t n, uint32_t x, uint32_t *out)
{
    uint32_t z[EP_MAX_FRAMES][3], k, c;
    uint8_t flags = 0;
    for (k = 0; k < n; k++) fuse_fetch(fmt, L->zmax, L->rows[k], x, z[k]);
    for (c = 0; c < 3; c++) {
        uint32_t num = 0, den = 0, v;
        for (k = 0; k < n; k++) {
            uint32_t w = L->wlut[z[k][c]];
            num += w * L->gm[k][z[k][c]]; /* the bound chosen in ep_fuse_begin keeps this within 32 bits */
            den += w;
        }
        if (L->motion && den) { /* frames that disagree with the best-exposed one beyond the noise moved: drop them */
            uint32_t best = 0, bw = 0, vb;
            for (k = 0; k < n; k++) if (L->wlut[z[k][c]] > bw) { bw = L->wlut[z[k][c]]; best = k; }
            vb = L->gm[best][z[best][c]];
            num = den = 0;
            for (k = 0; k < n; k++) {
                uint32_t w = L->wlut[z[k][c]], d;
                if (!w) continue;
                v = L->gm[k][z[k][c]];
                d = v > vb ? v - vb : vb - v;
                if ((uint64_t)d > (((uint64_t)vb * L->motion_q8) >> 8) + (L->floor2[k] > L->floor2[best] ? L->floor2[k] : L->floor2[best])) {
                    flags |= EP_FUSE_MOTION; L->moved++; continue;
                }
                num += w * v;
                den += w;
            }
        }
        if (den) v = (num + den / 2) / den;
        else if (z[L->ks][c] >= L->mid) { v = L->gm[L->ks][z[L->ks][c]]; flags |= EP_FUSE_SATURATED; L->sat++; }
        else { v = L->gm[L->kl][z[L->kl][c]]; flags |= EP_FUSE_DARK; L->dark++; }
        out[c] = v;
    }
    return flags;
}

static void burst_loop_init(const ep_fuse *f, burst_loop *L, const uint32_t *gm)
{
    uint32_t k, nz = 1u << f->bits;
    L->wlut = f->wlut; L->zmax = nz - 1; L->mid = nz / 2; L->ks = f->shortest; L->kl = f->longest;
    L->motion = f->motion; L->motion_q8 = f->motion_q8; L->sat = L->dark = L->moved = 0;
    for (k = 0; k < f->nframes; k++) {
        L->gm[k] = gm + (size_t)k * nz;
        L->floor2[k] = fuse_floor2(f, k);
    }
}

/* Sensor pixels [x0, x1) of the row at row_off, fused into out (3 a pixel) and fl. */
EP_ALWAYS_INLINE void fuse_span_burst(ep_fuse *f, uint8_t fmt, const uint8_t *const *frames, size_t row_off,
                                      uint32_t x0, uint32_t x1, const uint32_t *gm, uint32_t *out, uint8_t *fl)
{
    burst_loop L;
    uint32_t x, k, n = f->nframes;
    burst_loop_init(f, &L, gm);
    for (k = 0; k < n; k++) L.rows[k] = frames[k] + row_off;
    if (n == 3) for (x = x0; x < x1; x++) fl[x] = burst_pixel(&L, fmt, 3, x, out + 3 * x);
    else for (x = x0; x < x1; x++) fl[x] = burst_pixel(&L, fmt, n, x, out + 3 * x);
    f->saturated += L.sat; f->dark += L.dark; f->moved += L.moved;
    f->samples += 3 * (x1 - x0);
}

/* Makes slot y & 1 hold row y fused over at least [x0, x1). */
static void fuse_cache_row(ep_fuse *f, fuse_rows_cache *rc, const uint8_t *const *frames, size_t stride, uint32_t y, uint32_t x0, uint32_t x1)
{
    unsigned s = y & 1;
    size_t off = (size_t)y * stride;
    uint32_t *out = rc->val[s];
    uint8_t *fl = rc->fl[s];
    if (rc->row[s] != (int32_t)y) { rc->row[s] = (int32_t)y; rc->lo[s] = rc->hi[s] = x0; }
#define SPAN(fmt) fuse_span_burst(f, fmt, frames, off, a, b, rc->gm, out, fl)
    if (x0 < rc->lo[s]) { uint32_t a = x0, b = rc->lo[s]; FUSE_BY_FORMAT(f->format, SPAN) rc->lo[s] = x0; }
    if (x1 > rc->hi[s]) { uint32_t a = rc->hi[s], b = x1; FUSE_BY_FORMAT(f->format, SPAN) rc->hi[s] = x1; }
#undef SPAN
}

/* ---- Fusion of a whole burst pixel by pixel: the nearest path (fast) and the area path */

/* The exponent that brings every row's gain times 1/t_longest below 2^24 (see fuse_row_gain). */
static int fuse_gain_exp(const ep_fuse *f)
{
    uint64_t gmax = 0;
    uint16_t v;
    for (v = 0; v < f->map->ph; v++) {
        uint64_t g = (uint64_t)f->map->row_gain_q16[v] * f->time_unit_q16;
        if (g > gmax) gmax = g;
    }
    return (int)bitlen64(gmax) - 24;
}

/* Probe row v's gain over 2^e, below 2^24: a fused value times it, >> 24, is the output. */
static uint32_t fuse_row_gain(const ep_fuse *f, uint16_t v, int e)
{
    uint64_t g = (uint64_t)f->map->row_gain_q16[v] * f->time_unit_q16;
    return (uint32_t)(e >= 0 ? g >> e : g << -e);
}

/* Entry z of frame k's packed table: (w(z) · g(z) m_k >> shift + w(z)/2) << 12 | (w(z) > 0) << 8 | w(z),
 * so a single 64-bit add sums a frame's numerator (below 2^32), how many frames gave weight (at
 * most EP_MAX_FRAMES, below 16) and their weight (below 256, fuse_markers_fit). memcpy reads it
 * from the word array without breaking C's aliasing rules; it compiles to loads. */
#define PACKED_NUM 12          /* the numerator's shift */
#define PACKED_TWO_FRAMES 0xE00u /* a count field of 2 or more (it is at most 8) */
EP_ALWAYS_INLINE uint64_t packed_wg(const uint8_t *wg, ptrdiff_t z) { uint64_t v; memcpy(&v, wg + 8 * z, sizeof v); return v; }

/* The general merge of one sensor pixel, which rejects frames that moved: out of line, so the
 * fast loop keeps its registers. */
static uint8_t pixel_motion(burst_loop *L, uint8_t fmt, uint32_t n, const uint8_t *const *fr, size_t off, uint32_t x, uint32_t out[3])
{
    uint32_t k;
    for (k = 0; k < n; k++) L->rows[k] = fr[k] + off;
    return burst_pixel(L, fmt, n, x, out);
}

/* The rare pixel where no frame exposed the channels in mask well: the shortest frame's value
 * where it saturated, the longest one's where it was dark. */
static uint8_t pixel_fallback(ep_fuse *f, const uint8_t *const *fr, size_t off, uint32_t x, const uint32_t *gm, unsigned mask, uint32_t out[3])
{
    uint32_t zs[3], zl[3], c, zmax = (1u << f->bits) - 1;
    uint8_t fl = 0;
    fuse_fetch(f->format, zmax, fr[f->shortest] + off, x, zs);
    fuse_fetch(f->format, zmax, fr[f->longest] + off, x, zl);
    for (c = 0; c < 3; c++) {
        if (!(mask >> c & 1)) continue;
        if (zs[c] > zmax / 2) { out[c] = gm[((uint32_t)f->shortest << f->bits) + zs[c]]; fl |= EP_FUSE_SATURATED; f->saturated++; }
        else { out[c] = gm[((uint32_t)f->longest << f->bits) + zl[c]]; fl |= EP_FUSE_DARK; f->dark++; }
    }
    return fl;
}

/* A fused value times a row's gain mr / 2^24. */
static uint32_t fuse_scale(uint32_t v, uint32_t mr) { return (uint32_t)fuse_round_shift((uint64_t)v * mr, 24); }

/* Whether the two best-exposed frames' greens disagree beyond the noise (burst_pixel's test, on
 * one channel and the two frames that weigh most): the screen before the per-channel merge that
 * drops the frames which moved. Asked only where two frames gave green weight, which the packed
 * sums count, so the common pixel pays a compare for it; out of line (green_moved), so the hot
 * loops keep their registers, with one copy per format, so each fetches green alone. */
EP_ALWAYS_INLINE int green_moved_as(const burst_loop *L, uint8_t fmt, uint32_t n, const uint8_t *const *fr, size_t off, uint32_t x)
{
    uint32_t k, z[3], zg[EP_MAX_FRAMES], w1 = 0, w2 = 0, k1 = 0, k2 = 0, v1, v2, d;
    for (k = 0; k < n; k++) {
        uint32_t w;
        fuse_fetch(fmt, L->zmax, fr[k] + off, x, z);
        zg[k] = z[1]; w = L->wlut[z[1]];
        if (w > w1) { w2 = w1; k2 = k1; w1 = w; k1 = k; } /* the two frames that weigh most in green */
        else if (w > w2) { w2 = w; k2 = k; }
    }
    v1 = L->gm[k1][zg[k1]]; v2 = L->gm[k2][zg[k2]]; d = v1 > v2 ? v1 - v2 : v2 - v1;
    return (uint64_t)d > (((uint64_t)v1 * L->motion_q8) >> 8) + (L->floor2[k1] > L->floor2[k2] ? L->floor2[k1] : L->floor2[k2]);
}

static EP_NOINLINE int green_moved(const burst_loop *L, uint8_t fmt, uint32_t n, const uint8_t *const *fr, size_t off, uint32_t x)
{
    int moved;
#define GREEN(F) moved = green_moved_as(L, F, n, fr, off, x)
    FUSE_BY_FORMAT(fmt, GREEN)
#undef GREEN
    return moved;
}

/* Bytes between two frames' packed tables, which are one array: a constant for 8-bit codes. A
 * wide table (the area path's) also holds the codes below 0 and past the top, as clamped, so a
 * 4:2:2 code is looked up at Y plus its chroma term with no clamp first. */
EP_ALWAYS_INLINE size_t packed_stride(const ep_fuse *f, uint8_t fmt, int wide) { return ((size_t)8 << (fmt == EP_PIX_RGB16 ? f->bits : 8)) * (wide ? 3 : 1); }

/* One sensor pixel (x of the row at off) from its packed sums s0, s1, s2 (per channel: Σ w g m_k
 * << 12 | frames with weight << 8 | Σ w) into r[3], times the gain mr/2^24: rtab[Σw] is
 * mr · 2^8 / Σw (the row's table), or 2^32 / Σw with mr = 2^24 (the value itself). With motion,
 * a pixel whose green differs between its two best-exposed frames takes the per-channel merge
 * that drops the frames which moved (pixel_motion); the others, nearly all, the sums. */
EP_ALWAYS_INLINE uint8_t fuse_finish(ep_fuse *f, burst_loop *L, uint8_t fmt, uint32_t n, int motion, const uint8_t *const *fr,
                                     size_t off, uint32_t x, uint64_t s0, uint64_t s1, uint64_t s2, const uint32_t *rtab, uint32_t mr,
                                     const uint32_t *gm, uint32_t r[3])
{
    uint32_t out[3];
    uint8_t fl = 0;
    if (motion && (s1 & PACKED_TWO_FRAMES) && green_moved(L, fmt, n, fr, off, x)) {
        fl = pixel_motion(L, fmt, n, fr, off, x, out);
        r[0] = fuse_scale(out[0], mr); r[1] = fuse_scale(out[1], mr); r[2] = fuse_scale(out[2], mr); /* no loop: r stays in registers */
        return fl;
    }
    r[0] = (uint32_t)(((s0 >> PACKED_NUM) * rtab[s0 & 0xFF]) >> 32);
    r[1] = (uint32_t)(((s1 >> PACKED_NUM) * rtab[s1 & 0xFF]) >> 32);
    r[2] = (uint32_t)(((s2 >> PACKED_NUM) * rtab[s2 & 0xFF]) >> 32);
    if (!(s0 & 0xFF) || !(s1 & 0xFF) || !(s2 & 0xFF)) { /* rare: no frame exposed a channel well */
        fl = pixel_fallback(f, fr, off, x, gm, (unsigned)!(s0 & 0xFF) | (unsigned)!(s1 & 0xFF) << 1 | (unsigned)!(s2 & 0xFF) << 2, out);
        if (!(s0 & 0xFF)) r[0] = fuse_scale(out[0], mr);
        if (!(s1 & 0xFF)) r[1] = fuse_scale(out[1], mr);
        if (!(s2 & 0xFF)) r[2] = fuse_scale(out[2], mr);
    }
    return fl;
}

/* One sensor pixel fused on its own codes (fuse_finish has the arguments). */
EP_ALWAYS_INLINE uint8_t fuse_one(ep_fuse *f, burst_loop *L, uint8_t fmt, uint32_t n, int motion, const uint8_t *const *fr,
                                  const uint8_t *const *tab, int wide, size_t off, uint32_t x, const uint32_t *rtab, uint32_t mr,
                                  const uint32_t *gm, uint32_t r[3])
{
    uint32_t k, zmax = (1u << f->bits) - 1;
    uint64_t s0 = 0, s1 = 0, s2 = 0;
    size_t stride = packed_stride(f, fmt, wide);
    EP_UNROLL
    for (k = 0; k < n; k++) {
        uint32_t z[3];
        const uint8_t *t = tab[0] + k * stride;
        fuse_fetch(fmt, zmax, fr[k] + off, x, z);
        s0 += packed_wg(t, z[0]); s1 += packed_wg(t, z[1]); s2 += packed_wg(t, z[2]);
    }
    return fuse_finish(f, L, fmt, n, motion, fr, off, x, s0, s1, s2, rtab, mr, gm, r);
}

/* The frames and each frame's packed table (at its code 0), in locals of the caller. */
static void pixel_setup(const ep_fuse *f, const uint8_t *const *frames, const uint32_t *wg, int wide, const uint8_t **fr, const uint8_t **tab)
{
    uint32_t k;
    size_t nz = (size_t)1 << f->bits;
    for (k = 0; k < f->nframes; k++) { fr[k] = frames[k]; tab[k] = (const uint8_t *)(wg + 2 * (wide ? 3 * k * nz + nz : k * nz)); }
}

/* Zeros into p[0, n), four words a step, as a 32-bit core stores them: callgrind counts a
 * large memset by the byte (x86's rep stosb), which would overstate the bench's device frame
 * (gcc keeps this a loop; clang makes it a memset, which costs no more on a device). */
static void clear_u64(uint64_t *p, size_t n)
{
    for (; n >= 4; n -= 4, p += 4) { p[0] = 0; p[1] = 0; p[2] = 0; p[3] = 0; }
    for (; n; n--) *p++ = 0;
}

/* Half h of an area entry (1: its probe pixel; 0: last and share): where the core is little-endian,
 * a 16-bit load, which spares the shifts and copies of one 32-bit load. */
EP_ALWAYS_INLINE uint32_t area_half(const uint32_t *e, unsigned h)
{
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
    uint16_t v;
    memcpy(&v, (const uint8_t *)e + 2 * h, sizeof v);
    return v;
#else
    return h ? *e >> 16 : *e & 0xFFFF;
#endif
}

/* A fused sensor pixel v added into the sums of the probe pixels its entries from e share it into,
 * by its share, its flags or'ed in where it gave weight; returns the entry after its last. */
EP_ALWAYS_INLINE const uint32_t *area_add(const uint32_t *e, const uint32_t v[3], uint8_t fl, uint64_t *acc, uint8_t *flags)
{
    const uint32_t *e0 = e;
    uint32_t en;
    do {
        uint64_t *a = acc + 3 * (size_t)area_half(e, 1), w;
        en = area_half(e++, 0);
        w = en & AREA_W_MAX;
        a[0] += v[0] * w; a[1] += v[1] * w; a[2] += v[2] * w;
    } while (!(en & AREA_LAST));
    if (fl && flags) /* rare */
        for (; e0 < e; e0++) if (*e0 & AREA_W_MAX) flags[*e0 >> 16] |= fl;
    return e;
}

/* The packed sums of one pixel's entries at t + 8 z[c] into o: the first frame stores them. */
EP_ALWAYS_INLINE void sums_add_at(uint64_t *o, const uint8_t *t, const ptrdiff_t z[3], int first)
{
    if (first) { o[0] = packed_wg(t, z[0]); o[1] = packed_wg(t, z[1]); o[2] = packed_wg(t, z[2]); }
    else { o[0] += packed_wg(t, z[0]); o[1] += packed_wg(t, z[1]); o[2] += packed_wg(t, z[2]); }
}

EP_ALWAYS_INLINE void sums_add(uint64_t *o, const uint8_t *t, const uint32_t z[3], int first)
{
    ptrdiff_t d[3];
    d[0] = z[0]; d[1] = z[1]; d[2] = z[2];
    sums_add_at(o, t, d, first);
}

/* The packed sums of sensor pixels [x0, x1) of the row at off into s (3 a pixel), frame by frame,
 * so that few values are live at once; a 4:2:2 row by pairs, whose chroma each frame looks up
 * once for both pixels. */
EP_ALWAYS_INLINE void area_sums(const ep_fuse *f, uint8_t fmt, uint32_t n, const uint8_t *const *fr, const uint8_t *const *tab,
                                size_t off, uint32_t x0, uint32_t x1, uint64_t *s)
{
    uint32_t k, x, z[3], zmax = (1u << f->bits) - 1;
    size_t stride = packed_stride(f, fmt, 1);
    EP_UNROLL
    for (k = 0; k < n; k++) {
        const uint8_t *row = fr[k] + off, *t = tab[0] + k * stride;
        uint64_t *o = s;
        x = x0;
        if (fmt == EP_PIX_YUYV || fmt == EP_PIX_UYVY) {
            if (x & 1) { fuse_fetch(fmt, zmax, row, x, z); sums_add(o, t, z, k == 0); x++; o += 3; } /* x < x1: an empty row is 0, 0 */
            for (; x + 1 < x1; x += 2, o += 6) {
                const uint8_t *p = row + 2 * (size_t)x;
                ptrdiff_t ch[3];
                yuv_terms(fmt, p, ch);
                sums_add_at(o, t + 8 * (size_t)yuv_y(fmt, p, 0), ch, k == 0); /* the wide table at Y, by each term */
                sums_add_at(o + 3, t + 8 * (size_t)yuv_y(fmt, p, 1), ch, k == 0);
            }
        }
        for (; x < x1; x++, o += 3) { fuse_fetch(fmt, zmax, row, x, z); sums_add(o, t, z, k == 0); }
    }
}

/* An area table's first pass: every sensor pixel below the horizon fused (its packed sums a row
 * at a time, in sums) and added into the 64-bit sums of the probe pixels it shares into, by its
 * share (Q15 of each: a probe pixel's shares add up to 2^15, so its sum over 2^15 is its mean),
 * flags or'ed in where it gave weight. */
EP_ALWAYS_INLINE void area_rows(ep_fuse *f, uint8_t fmt, uint32_t n, int motion, const uint8_t *const *frames, size_t stride,
                                const uint32_t *gm, const uint32_t *wg, const uint32_t *recip, uint64_t *acc, uint64_t *sums)
{
    const ep_remap *m = f->map;
    const uint32_t *idx = m->area_idx;
    const uint8_t *fr[EP_MAX_FRAMES], *tab[EP_MAX_FRAMES];
    uint32_t y, pixels = 0;
    uint8_t *flags = f->flags;
    burst_loop L;
    burst_loop_init(f, &L, gm);
    pixel_setup(f, frames, wg, 1, fr, tab);
    clear_u64(acc, 3u * m->pw * m->ph);
    for (y = 0; y < m->sh; y++) {
        size_t off = (size_t)y * stride;
        uint32_t x, x0 = m->row_span[y] & 0xFFFF, x1 = m->row_span[y] >> 16, v[3];
        const uint64_t *q = sums;
        const uint32_t *e = idx + m->row_start[y];
        if (fmt == EP_PIX_YUYV || fmt == EP_PIX_UYVY) { /* the row's sums first: its pairs' chroma once a frame */
            area_sums(f, fmt, n, fr, tab, off, x0, x1, sums);
            for (x = x0; x < x1; x++, q += 3)
                e = area_add(e, v, fuse_finish(f, &L, fmt, n, motion, fr, off, x, q[0], q[1], q[2], recip, 1u << 24, gm, v), acc, flags);
        } else /* three loads a frame: the sums stay in registers */
            for (x = x0; x < x1; x++) e = area_add(e, v, fuse_one(f, &L, fmt, n, motion, fr, tab, 1, off, x, recip, 1u << 24, gm, v), acc, flags);
        pixels += x1 - x0;
    }
    f->saturated += L.sat; f->dark += L.dark; f->moved += L.moved;
    f->samples += 3 * pixels;
}

/* Every probe pixel to the output: with an area table the mean of its sensor pixels, otherwise
 * (or where none fell) its nearest sensor pixel fused, each scaled by its row's gain at once, so
 * ep_fuse_end has nothing left (luminance goes to f->luma as it is written). n is a constant
 * where it is inlined; what the loop reads sits in locals, since a store through flags (bytes)
 * could alias any field. */
EP_ALWAYS_INLINE void probe_rows(ep_fuse *f, uint8_t fmt, uint32_t n, int motion, const uint64_t *acc, const uint8_t *const *frames, size_t stride,
                                   const uint32_t *gm, const uint32_t *wg, const uint32_t *recip, uint32_t *rowrecip)
{
    const uint32_t *entry = f->map->entry;
    const uint8_t *fr[EP_MAX_FRAMES], *tab[EP_MAX_FRAMES];
    uint32_t *px = f->probe->px, pw = f->map->pw, ph = f->map->ph, dmax = n * FUSE_W_MAX, u, v, d, fused = 0;
    uint32_t *luma = f->luma;
    uint8_t *flags = f->flags;
    int e = fuse_gain_exp(f);
    burst_loop L;
    burst_loop_init(f, &L, gm);
    pixel_setup(f, frames, wg, acc != NULL, fr, tab);
    for (v = 0; v < ph; v++) {
        uint32_t mr = fuse_row_gain(f, (uint16_t)v, e), *o = px + 3 * pw * v, *lu = luma ? luma + pw * v : NULL;
        const uint32_t *ent = entry + pw * v;
        const uint32_t *aw = acc ? f->map->area_w + pw * v : NULL;
        const uint64_t *ac = acc ? acc + 3 * pw * v : NULL;
        uint8_t *fo = flags ? flags + pw * v : NULL;
        for (d = 0; d <= dmax; d++) rowrecip[d] = (uint32_t)(((uint64_t)recip[d] * mr + (1u << 23)) >> 24); /* the row's gain over Σw, or over a count */
        for (u = 0; u < pw; u++, o += 3) {
            uint32_t sp = ent[u], r[3];
            uint8_t fl = 0;
            if (acc && aw[u]) { /* the mean of the sensor pixels that share into it, over its area */
                unsigned c;
                EP_UNROLL
                for (c = 0; c < 3; c++) r[c] = fuse_scale((uint32_t)((ac[3 * u + c] + (1u << 14)) >> 15), mr); /* the mean is below 2^32 / 31 */
                if (fo) fl = *fo; /* what area_rows or'ed in */
            } else if (sp == EP_REMAP_UNSEEN) r[0] = r[1] = r[2] = 0;
            else { fl = fuse_one(f, &L, fmt, n, motion, fr, tab, acc != NULL, (size_t)(sp >> 16) * stride, sp & 0xFFFF, rowrecip, mr, gm, r); fused++; }
            o[0] = r[0]; o[1] = r[1]; o[2] = r[2];
            if (lu) *lu++ = (uint32_t)((luma3_q24(r[0], r[1], r[2]) + 0x800000u) >> 24); /* ep_luminance, from registers */
            if (fo) *fo++ = fl;
        }
    }
    f->saturated += L.sat; f->dark += L.dark; f->moved += L.moved; /* what the motion path counted */
    f->samples += 3 * fused;
    f->probe->scale_log2 = (int16_t)(e + f->shift - 32 + f->scale_log2);
}

/* The per-pixel merge's tables in wg: each frame's packed entries (2 words each; wide, for codes
 * -2^bits .. 2^(bits+1) - 1, clamped), then 1/Σw (256 words); returns where 1/Σw starts. */
EP_ALWAYS_INLINE uint32_t *fuse_tables(const ep_fuse *f, uint32_t *wg, int wide)
{
    uint32_t k, i, nz = 1u << f->bits, zmax = nz - 1, span = wide ? 3 * nz : nz, lo = wide ? nz : 0;
    uint32_t *recip = wg + 2 * (size_t)f->nframes * span;
    for (k = 0; k < f->nframes; k++)
        for (i = 0; i < span; i++) {
            /* w·g·m_k shifted once (not w times a shifted g·m_k), plus w/2: the sum over the
             * frames then holds Σw/2 more, and the truncating divide by Σw rounds */
            uint32_t z = i < lo ? 0 : i - lo > zmax ? zmax : i - lo, w = f->wlut[z];
            uint64_t v = (fuse_round_shift((uint64_t)w * f->g[z] * f->m_q8[k], f->shift) + w / 2) << PACKED_NUM | (uint64_t)(w > 0) << 8 | w;
            memcpy(wg + 2 * ((size_t)k * span + i), &v, sizeof v);
        }
    recip[0] = 0;
    for (i = 1; i < 256; i++) recip[i] = (uint32_t)((0xFFFFFFFFull + i / 2) / i); /* 2^32/Σw: no division per pixel; the product is truncated, within 1 of the quotient */
    return recip;
}

/* work: gm (frames · 2^bits words), the packed tables (twice that), 1/Σw and the row's gain over
 * Σw (256 words each). */
static void fuse_pixels(ep_fuse *f, const uint8_t *const *frames, size_t stride, const uint32_t *gm, uint32_t *wg)
{
    uint32_t *recip = fuse_tables(f, wg, f->map->taps == EP_TAPS_AREA), *rowrecip = recip + 256;
    if (f->map->taps == EP_TAPS_AREA) { /* the sensor pass specialised like the nearest loop below; the probe pass generic */
        uint64_t *acc = (uint64_t *)(rowrecip + 256 + (((uintptr_t)(rowrecip + 256) & 7) ? 1 : 0)), *sums = acc + 3 * (size_t)f->map->pw * f->map->ph; /* 8-byte aligned */
#define AREA(fmt) area_rows(f, fmt, f->nframes, f->motion, frames, stride, gm, wg, recip, acc, sums)
#define AREA3(fmt) area_rows(f, fmt, 3, f->motion, frames, stride, gm, wg, recip, acc, sums)
        if (f->nframes == 3) { FUSE_BY_FORMAT(f->format, AREA3) } /* the default burst: its frame loop unrolls */
        else { FUSE_BY_FORMAT(f->format, AREA) } /* the format a constant in each copy: its fetches inline to a few loads */
#undef AREA3
#undef AREA
        probe_rows(f, f->format, f->nframes, f->motion, acc, frames, stride, gm, wg, recip, rowrecip);
    } else if (f->nframes != 3) { /* one loop for every format and burst length */
        probe_rows(f, f->format, f->nframes, f->motion, NULL, frames, stride, gm, wg, recip, rowrecip);
    } else { /* the default burst of three: one loop per format, its frame loop unrolled */
#define NEAREST(fmt) probe_rows(f, fmt, 3, f->motion, NULL, frames, stride, gm, wg, recip, rowrecip)
        FUSE_BY_FORMAT(f->format, NEAREST)
#undef NEAREST
    }
}

static void grid_burst(ep_fuse *f, const uint8_t *const *frames, size_t stride, const uint32_t *gm, uint32_t *wg);

ep_err ep_fuse_burst(ep_fuse *f, const uint8_t *const *frames, size_t stride, uint32_t *work, size_t words)
{
    const ep_remap *r;
    fuse_rows_cache rc;
    uint32_t fb, fmask, xmask, one, y, i, k, z, nz, *gm;
    if (!f || !f->map || !frames || !work) return EP_E_ARG;
    for (k = 0; k < f->nframes; k++) if (!frames[k]) return EP_E_ARG;
    r = f->map;
    if (words < ep_fuse_burst_words(r, f->nframes, f->bits)) return EP_E_SPACE;
    if (f->grid) { /* the map's layout, which the grid's cells fill */
        const ep_grid *g = f->grid;
        if (r->taps != EP_TAPS_NEAREST || !f->grid_map || !f->grid_sums || !g->cell || g->pw != r->pw || g->ph != r->ph) return EP_E_ARG;
        if (words < ep_fuse_burst_words(r, f->nframes, f->bits) + 3 * ((size_t)g->n + 1)) return EP_E_SPACE; /* and each cell's value */
        memset(f->grid_map, 0, sizeof *f->grid_map);
        (void)hpx_begin(f->grid_map, f->probe, g->order, g->subsamples, f->grid_sums, 0);
    }
    fb = r->frac_bits; fmask = (1u << fb) - 1; xmask = (1u << r->x_bits) - 1; one = 1u << fb;
    nz = 1u << f->bits;
    gm = work;
    f->burst = 1;
    f->saturated = f->dark = f->moved = f->samples = 0; /* here they count sensor samples: pixels and channels */
    for (k = 0; k < f->nframes; k++) /* g(z)/t_k in the sums' units, once a burst */
        for (z = 0; z < nz; z++) gm[k * nz + z] = (uint32_t)fuse_round_shift((uint64_t)f->g[z] * f->m_q8[k], f->shift);
    if (f->grid) { grid_burst(f, frames, stride, gm, gm + (size_t)f->nframes * nz); return EP_OK; } /* straight onto the map's grid */
    if (remap_by_pixel(r->taps)) { fuse_pixels(f, frames, stride, gm, gm + (size_t)f->nframes * nz); return EP_OK; }
    rc.gm = gm;
    rc.val[0] = work + (size_t)f->nframes * nz;
    rc.val[1] = rc.val[0] + 3u * r->sw;
    rc.fl[0] = (uint8_t *)(rc.val[1] + 3u * r->sw);
    rc.fl[1] = rc.fl[0] + r->sw;
    rc.row[0] = rc.row[1] = -1;
    rc.lo[0] = rc.lo[1] = rc.hi[0] = rc.hi[1] = 0;
    for (y = 0; y + 1u < r->sh; y++) {
        uint32_t x0 = 0xFFFFFFFFu, x1 = 0, b0 = r->row_start[y], b1 = r->row_start[y + 1];
        const uint32_t *v0, *v1;
        const uint8_t *f0, *f1;
        if (b0 == b1) continue;
        for (i = b0; i < b1; i++) { /* the span this row's taps need */
            uint32_t x = (r->entry[i] >> (2 * fb)) & xmask;
            if (x < x0) x0 = x;
            if (x + 2 > x1) x1 = x + 2;
        }
        fuse_cache_row(f, &rc, frames, stride, y, x0, x1);
        fuse_cache_row(f, &rc, frames, stride, y + 1, x0, x1);
        v0 = rc.val[y & 1]; v1 = rc.val[(y + 1) & 1];
        f0 = rc.fl[y & 1]; f1 = rc.fl[(y + 1) & 1];
        for (i = b0; i < b1; i++) {
            uint32_t e = r->entry[i], p = e >> (r->x_bits + 2 * fb), x = (e >> (2 * fb)) & xmask;
            uint32_t fx = (e >> fb) & fmask, fy = e & fmask, c;
            uint64_t w00 = (one - fx) * (one - fy), w01 = fx * (one - fy), w10 = (one - fx) * fy, w11 = fx * fy;
            for (c = 0; c < 3; c++) {
                uint64_t lin = (w00 * v0[3 * x + c] + w01 * v0[3 * x + 3 + c] + w10 * v1[3 * x + c] + w11 * v1[3 * x + 3 + c]) >> (2 * fb);
                uint64_t acc = f->probe->px[3 * p + c] + lin;
                f->probe->px[3 * p + c] = acc > 0xFFFFFFFFu ? 0xFFFFFFFFu : (uint32_t)acc;
                f->wsum[3 * p + c]++; /* taps counted, so ep_fuse_end averages them */
            }
            if (f->flags) f->flags[p] |= f0[x] | f0[x + 1] | f1[x] | f1[x + 1];
        }
    }
    return EP_OK;
}

ep_err ep_fuse_end(ep_fuse *f, uint32_t *luma)
{
    const ep_remap *r;
    int e;
    uint16_t u, v;
    uint32_t p, npx;
    if (!f || !f->map) return EP_E_ARG;
    r = f->map;
    npx = (uint32_t)r->pw * r->ph;
    if (remap_by_pixel(r->taps)) { /* fuse_pixels wrote the output, and f->luma if it was set */
        if (!f->burst) return EP_E_ARG; /* these tables fuse whole bursts (ep_fuse_rows refuses them): nothing was fused */
        if (luma && (luma != f->luma || f->grid)) for (p = 0; p < npx; p++) luma[p] = ep_luminance(f->probe->px + 3 * p); /* (a grid writes none) */
        return EP_OK;
    }
    e = fuse_gain_exp(f);
    if (!f->burst) { f->saturated = f->dark = f->moved = 0; f->samples = 3 * (npx - r->unseen); }
    for (v = 0; v < r->ph; v++) {
        uint32_t mr = fuse_row_gain(f, v, e);
        for (u = 0; u < r->pw; u++) {
            uint32_t c, *px;
            uint8_t fl = 0;
            p = (uint32_t)v * r->pw + u; px = f->probe->px + 3 * p;
            for (c = 0; c < 3; c++) {
                uint32_t ws = f->wsum[3 * p + c], val = px[c];
                if (f->burst) val = ws ? (val + ws / 2) / ws : 0; /* the mean of the taps, each fused already */
                else if (ws == FUSE_SAT_FB) { f->saturated++; fl |= EP_FUSE_SATURATED; }
                else if (ws == FUSE_DARK_FB) { f->dark++; fl |= EP_FUSE_DARK; }
                else if (ws) {
                    val = (val + ws / 2) / ws;
                    if (f->best) { /* frames that disagree beyond the noise: keep the best-exposed one */
                        const uint32_t *b = f->best + 4 * p;
                        uint32_t bk = (b[3] >> (15 + 3 * c)) & 7, bv = b[c];
                        uint32_t floor2 = fuse_floor2(f, bk);
                        uint32_t diff = val > bv ? val - bv : bv - val;
                        if ((uint64_t)diff > (((uint64_t)bv * f->motion_q8) >> 8) + floor2) { val = bv; f->moved++; fl |= EP_FUSE_MOTION; }
                    }
                }
                px[c] = fuse_scale(val, mr);
            }
            if (f->flags && !f->burst) f->flags[p] = fl;
            if (luma) luma[p] = ep_luminance(px);
        }
    }
    f->probe->scale_log2 = (int16_t)(e + f->shift - 32 + f->scale_log2);
    return EP_OK;
}

/* ---- Fusion straight onto the HEALPix grid (the fast path's map)
 * The nearest path fuses one sensor pixel a probe pixel, and the map then resamples the probe
 * onto the grid. Here each cell takes one sensor pixel instead, weighted by its solid angle and
 * row gain, so a burst lands in the map's sums with no probe between; the probe is drawn from
 * the cells. The table is measured with the probe's points (as the table of taps is): which
 * cells each probe pixel's points fall in, which of them the sensor sees, at what row gain. */

#define GRID_DIR_SHIFT 10 /* directions summed in Q20 while measuring: weight · d stays within 64 bits */

/* The cells a point above the horizon can fall in: every one north of the equator's ring, and that ring. */
static uint32_t grid_cap(unsigned order) { return (uint32_t)EP_GRID_CELLS(order); }

size_t ep_grid_words(unsigned order, uint16_t pw, uint16_t ph)
{
    if (order > EP_HPX_MAX_ORDER || !pw || !ph) return 0;
    return EP_GRID_WORDS(order, pw, ph); /* the cells (grid_cap of them), then each probe pixel's */
}

/* What the measuring adds up per cell (in the points' units: points x row share): the seen
 * points' weight (times row gain, over 2^gs), their area, every point's area, the seen points'
 * weight times direction, and the largest seen probe pixel's area and which pixel that is
 * (later the cell's index in the table). 7 words a cell of the scratch. */
typedef struct {
    uint64_t *wsum, *seen, *all;
    int64_t *dsum;
    uint32_t *best, *who;
} grid_tally;

/* A probe row's weight per point: its row gain times its solid angle, over 2^gs. */
static uint64_t grid_row_weight(const ep_remap *r, uint16_t v, unsigned gs)
{
    return ((uint64_t)r->row_gain_q16[v] * ep_row_share_q31(v, r->ph, EP_HEMISPHERE)) >> gs;
}

/* Every probe pixel's points into their cells (S x S a pixel), and into of_px the cell that
 * covers most of each pixel (EP_REMAP_UNSEEN off the sensor). */
static void grid_measure(const ep_remap *r, unsigned order, unsigned S, unsigned gs, const grid_tally *a, uint32_t *of_px)
{
    unsigned v, u, j, k;
    for (v = 0; v < r->ph; v++) {
        uint64_t gw = grid_row_weight(r, (uint16_t)v, gs);
        uint32_t share = ep_row_share_q31((uint16_t)v, r->ph, EP_HEMISPHERE);
        hpx_ring ring[8];
        int32_t st[8];
        hpx_rows(order, v, r->ph, EP_HEMISPHERE, S, ring, st);
        for (u = 0; u < r->pw; u++) {
            ep_hpx_tap tap[64];
            int32_t trig[24];
            uint32_t p = v * r->pw + u;
            unsigned most = 0;
            int on = r->entry[p] != EP_REMAP_UNSEEN; /* off the sensor: no light, no weight, black in the probe */
            hpx_columns(u, r->pw, S, trig);
            k = hpx_pixel_taps(ring, st, trig, S, tap);
            for (j = 0; j < k; j++) if (tap[j].points > tap[most].points) most = j;
            of_px[p] = on ? tap[most].cell : EP_REMAP_UNSEEN;
            for (j = 0; j < k; j++) {
                uint64_t om = tap[j].points * gw, pa = (uint64_t)tap[j].points * share;
                uint32_t c = tap[j].cell;
                a->all[c] += pa;
                if (!on) continue;
                a->wsum[c] += om;
                a->seen[c] += pa;
                a->dsum[3 * c] += (int64_t)om * (tap[j].d_q30[0] >> GRID_DIR_SHIFT);
                a->dsum[3 * c + 1] += (int64_t)om * (tap[j].d_q30[1] >> GRID_DIR_SHIFT);
                a->dsum[3 * c + 2] += (int64_t)om * (tap[j].d_q30[2] >> GRID_DIR_SHIFT);
                if ((uint32_t)(pa >> 6) > a->best[c]) { a->best[c] = (uint32_t)(pa >> 6); a->who[c] = p; } /* 64 points x 2^31 over 2^6: 32 bits */
            }
        }
    }
}

/* A cell's weight: its exact solid angle above the horizon (4π / npix, cell_area in the points'
 * units; half on the equator's ring) times its mean row gain and the share of its points the
 * sensor sees. The points measure that share and the gain; the area they would leave a few per
 * cent off, cell by cell. 0 for a cell the sensor does not see. */
static uint64_t grid_weight(const grid_tally *a, uint32_t c, unsigned order, uint64_t cell_area)
{
    int32_t d[3];
    uint32_t th, ph;
    if (!a->best[c] || !a->wsum[c]) return 0;
    ep_hpx_pix2vec(order, c, d, &th, &ph);
    return muldiv_frac(a->wsum[c], d[2] ? cell_area : cell_area / 2, a->all[c]);
}

ep_err ep_grid_build(ep_grid *g, const ep_remap *r, unsigned order, unsigned points, uint32_t *mem, size_t words,
                     uint64_t *scratch, size_t scratch_words)
{
    uint32_t npix, p, c, cap, v;
    uint64_t wmax = 0, gmax = 0, cell_area;
    unsigned S, gs, j;
    int wl;
    grid_tally a;
    ep_image im;
    ep_err e;
    if (!g || !r || !mem || !scratch || !r->entry || r->taps != EP_TAPS_NEAREST) return EP_E_ARG;
    if (points > 8) return EP_E_RANGE;
    if ((e = hpx_table_source(&im, order, r->pw, r->ph, EP_HEMISPHERE)) != EP_OK) return e;
    npix = hpx_npix(order);
    if (words < ep_grid_words(order, r->pw, r->ph) || scratch_words < hpx_sums_words(npix)) return EP_E_SPACE;
    memset(g, 0, sizeof *g);
    g->order = order; g->pw = r->pw; g->ph = r->ph;
    S = hpx_table_points(&im, order, points);
    g->subsamples = (uint8_t)S;
    cap = grid_cap(order);
    g->cell = (ep_grid_cell *)mem;
    g->of_px = mem + (size_t)cap * (sizeof(ep_grid_cell) / 4);
    memset(scratch, 0, hpx_sums_words(npix) * sizeof *scratch);
    a.wsum = scratch; a.seen = a.wsum + npix; a.all = a.seen + npix;
    a.dsum = (int64_t *)(a.all + npix);
    a.best = (uint32_t *)(a.dsum + 3 * (size_t)npix);
    a.who = a.best + npix;
    for (v = 0; v < r->ph; v++) if (grid_row_weight(r, (uint16_t)v, 0) > gmax) gmax = grid_row_weight(r, (uint16_t)v, 0);
    gs = bitlen64(gmax) > 24 ? bitlen64(gmax) - 24 : 0; /* a point's weight below 2^24, times 64 points and d in Q20 */
    grid_measure(r, order, S, gs, &a, g->of_px);
    /* in the points' units, 4π / npix sr is pw S² 2^31 / npix (a point of a row is share · π / (pw S² 2^29) sr) */
    cell_area = ((uint64_t)r->pw * S * S << 31) / npix;
    for (c = 0; c < npix; c++) if (grid_weight(&a, c, order, cell_area) > wmax) wmax = grid_weight(&a, c, order, cell_area);
    if (!wmax) return EP_E_RANGE; /* no cell sees the sky */
    wl = (int)bitlen64(wmax) - 16; /* weights below 2^16: a 32-bit value times one stays below 2^48 */
    g->w_log2 = (int16_t)(wl + (int)gs); /* a unit of weight: 2^w_log2 of points times row gain (Q16) times share (Q31) */
    for (c = 0; c < npix; c++) { /* the table, in cell order */
        ep_grid_cell *x = &g->cell[g->n];
        uint64_t w = grid_weight(&a, c, order, cell_area);
        if (!w) { a.who[c] = EP_REMAP_UNSEEN; continue; }
        if (g->n == cap) return EP_E_SPACE; /* cannot happen: every point is above the horizon */
        x->cell = c;
        x->w = (uint32_t)(wl >= 0 ? shr_round(w, (unsigned)wl) : w << -wl);
        x->gain_q16 = (uint32_t)muldiv_frac(a.wsum[c], (uint64_t)1 << gs, a.seen[c]); /* its mean row gain (wsum << gs could pass 64 bits) */
        for (j = 0; j < 3; j++) x->d_q30[j] = (int32_t)(a.dsum[3 * c + j] / (int64_t)a.wsum[c] * (1 << GRID_DIR_SHIFT));
        x->sp = r->entry[a.who[c]]; /* the nearest sensor pixel of its largest probe pixel, which is then exact in the probe */
        a.who[c] = g->n++; /* from here, the cell's index in the table */
    }
    for (p = 0; p < (uint32_t)r->pw * r->ph; p++) { /* each probe pixel's cell in the table; n, black, off the sensor */
        c = g->of_px[p];
        g->of_px[p] = c == EP_REMAP_UNSEEN || a.who[c] == EP_REMAP_UNSEEN ? g->n : a.who[c];
    }
    return EP_OK;
}

/* a[from..to] = x: a prefix sum past the last cell that sees the sky, four words a step. */
static void grid_fill(uint64_t *a, uint32_t from, uint32_t to, uint64_t x)
{
    uint64_t *p = a + from, *end = a + to + 1;
    for (; end - p >= 4; p += 4) { p[0] = x; p[1] = x; p[2] = x; p[3] = x; }
    for (; p < end; p++) *p = x;
}

#define GRID_MOM_SHIFT_MIN 16 /* a cell's Y is below 2^48 (a value below 2^32 times a weight of at most 2^16): Y >> 16 times d stays in 64 bits */

/* (ys · d) / 2^30, rounded, as the moments add it. Computed in unsigned arithmetic, which wraps:
 * with a shift guessed too small the product can pass 64 bits, and those moments are then
 * computed again (a wrong guess is always redone), but never through signed overflow. */
static uint64_t grid_moment(uint64_t ys, int32_t d)
{
    uint64_t p = ys * (uint64_t)(int64_t)d + ((uint64_t)1 << 29);
    return (uint64_t)((int64_t)p >> 30); /* as a signed shift: d may be negative */
}

/* Every cell fused from its sensor pixel straight into the map's seven prefix sums (each entry
 * the total before it, as the table apply writes them; the cells below the horizon repeat it),
 * the moments at shift sh (the one the luminance total will set, as guessed: the last burst's),
 * and its probe value (the fused one times its row gain, as a probe row's) into out, 3 words a
 * cell. n is a constant where it is inlined; what the loop reads sits in locals. */
EP_ALWAYS_INLINE void grid_cells(ep_fuse *f, uint8_t fmt, uint32_t n, int motion, const uint8_t *const *frames, size_t stride,
                                 const uint32_t *gm, const uint32_t *wg, const uint32_t *recip, unsigned sh, uint32_t *out)
{
    const ep_grid *g = f->grid;
    const ep_grid_cell *x = g->cell, *end = x + g->n;
    const uint8_t *fr[EP_MAX_FRAMES], *tab[EP_MAX_FRAMES];
    ep_hpx_map *m = f->grid_map;
    uint64_t *s0 = m->sum[0], *s1 = m->sum[1], *s2 = m->sum[2], *s3 = m->sum[3];
    uint64_t *m0 = (uint64_t *)m->mom[0], *m1 = (uint64_t *)m->mom[1], *m2 = (uint64_t *)m->mom[2]; /* as unsigned: the same bits */
    uint64_t a0 = 0, a1 = 0, a2 = 0, a3 = 0, b0 = 0, b1 = 0, b2 = 0, tu;
    uint32_t i = 0;
    int e = fuse_gain_exp(f);
    tu = e >= 16 ? (uint64_t)f->time_unit_q16 >> (e - 16) : (uint64_t)f->time_unit_q16 << (16 - e); /* gain · t_unit >> e, as one product >> 16 (≈: to 2^-19) */
    burst_loop L;
    burst_loop_init(f, &L, gm);
    pixel_setup(f, frames, wg, 0, fr, tab);
    for (; x < end; x++, i++, out += 3) {
        uint32_t v[3], sp = x->sp, w = x->w, mr;
        uint64_t y, ys;
        (void)fuse_one(f, &L, fmt, n, motion, fr, tab, 0, (size_t)(sp >> 16) * stride, sp & 0xFFFF, recip, 1u << 24, gm, v);
        for (; i < x->cell; i++) { s0[i] = a0; s1[i] = a1; s2[i] = a2; s3[i] = a3; m0[i] = b0; m1[i] = b1; m2[i] = b2; }
        s0[i] = a0; s1[i] = a1; s2[i] = a2; s3[i] = a3; m0[i] = b0; m1[i] = b1; m2[i] = b2;
        y = ((luma3_q24(v[0], v[1], v[2]) >> 8) * w) >> 16; /* Y below 2^56 before the shift: the product fits */
        ys = y >> sh;
        a0 += (uint64_t)v[0] * w; a1 += (uint64_t)v[1] * w; a2 += (uint64_t)v[2] * w; a3 += y;
        b0 += grid_moment(ys, x->d_q30[0]); b1 += grid_moment(ys, x->d_q30[1]); b2 += grid_moment(ys, x->d_q30[2]);
        mr = (uint32_t)((x->gain_q16 * tu) >> 16); /* as a probe row's gain */
        out[0] = fuse_scale(v[0], mr); out[1] = fuse_scale(v[1], mr); out[2] = fuse_scale(v[2], mr);
    }
    grid_fill(s0, i, m->npix, a0); grid_fill(s1, i, m->npix, a1); grid_fill(s2, i, m->npix, a2); grid_fill(s3, i, m->npix, a3);
    grid_fill(m0, i, m->npix, b0); grid_fill(m1, i, m->npix, b1); grid_fill(m2, i, m->npix, b2);
    f->saturated += L.sat; f->dark += L.dark; f->moved += L.moved;
    f->samples += 3 * g->n;
    f->probe->scale_log2 = (int16_t)(e + f->shift - 32 + f->scale_log2);
}

/* The moments' prefix sums again, from the cells' luminance (Y's sums) at the map's shift:
 * Y >> shift is then below 2^32 (shift from the total), so times d it stays in 64 bits. */
static void grid_moments(const ep_grid *g, ep_hpx_map *m)
{
    const ep_grid_cell *x = g->cell, *end = x + g->n;
    const uint64_t *s3 = m->sum[3];
    uint64_t *m0 = (uint64_t *)m->mom[0], *m1 = (uint64_t *)m->mom[1], *m2 = (uint64_t *)m->mom[2];
    uint64_t b0 = 0, b1 = 0, b2 = 0; /* as unsigned: the same bits */
    unsigned sh = m->mom_shift;
    uint32_t i = 0;
    for (; x < end; x++, i++) {
        uint64_t ys = (s3[x->cell + 1] - s3[x->cell]) >> sh;
        for (; i < x->cell; i++) { m0[i] = b0; m1[i] = b1; m2[i] = b2; }
        m0[i] = b0; m1[i] = b1; m2[i] = b2;
        b0 += grid_moment(ys, x->d_q30[0]); b1 += grid_moment(ys, x->d_q30[1]); b2 += grid_moment(ys, x->d_q30[2]);
    }
    grid_fill(m0, i, m->npix, b0); grid_fill(m1, i, m->npix, b1); grid_fill(m2, i, m->npix, b2);
}

/* The probe from the cells' values (out[3n..3n+2] black, for the pixels off the sensor). */
static void grid_probe(const ep_grid *g, uint32_t *out, uint32_t *px)
{
    const uint32_t *of = g->of_px, *end = of + (size_t)g->pw * g->ph;
    out[3 * g->n] = out[3 * g->n + 1] = out[3 * g->n + 2] = 0;
    for (; of < end; of++, px += 3) { const uint32_t *o = out + 3 * (size_t)*of; px[0] = o[0]; px[1] = o[1]; px[2] = o[2]; }
}

/* A burst onto the grid: the cells into the sums and the probe, and the unit. A unit of the
 * sums is a fused value times a unit of weight: a fused value v is v · 2^(shift + scale − 56)
 * · t_unit radiance over the row gain, a unit of weight 2^w_log2 · (π / (pw · S² · 2^29)) sr
 * times it. The cells' probe values sit past fusion's tables in work. */
/* fuse_tables out of line: inlined here, it costs the cells' loop registers (0.2M a frame) */
static EP_NOINLINE uint32_t *grid_tables(const ep_fuse *f, uint32_t *wg) { return fuse_tables(f, wg, 0); }

static void grid_burst(ep_fuse *f, const uint8_t *const *frames, size_t stride, const uint32_t *gm, uint32_t *wg)
{
    const ep_grid *g = f->grid;
    ep_hpx_map *m = f->grid_map;
    const uint32_t *recip = grid_tables(f, wg);
    uint32_t *out = wg + 2 * ((size_t)f->nframes << f->bits) + 512; /* past 1/Σw and the row's table, which a grid does not use */
    unsigned c;
    int e;
    unsigned guess = f->grid_mom_shift ? f->grid_mom_shift : GRID_MOM_SHIFT_MIN; /* with none, a shift that cannot overflow */
#define GRID(fmt) grid_cells(f, fmt, f->nframes, f->motion, frames, stride, gm, wg, recip, guess, out)
#define GRID3(fmt) grid_cells(f, fmt, 3, f->motion, frames, stride, gm, wg, recip, guess, out)
    if (f->nframes == 3) { FUSE_BY_FORMAT(f->format, GRID3) } /* the default burst: its frame loop unrolls */
    else { FUSE_BY_FORMAT(f->format, GRID) }
#undef GRID3
#undef GRID
    grid_probe(g, out, f->probe->px);
    /* the moments' shift as every map has it (Y >> shift below 2^32, which the tree's sums and the
       automatic count rely on); a wrong guess costs a pass over the cells, the guess then kept */
    m->mom_shift = hpx_mom_shift(m->sum[3][m->npix]);
    if (m->mom_shift != guess) grid_moments(g, m);
    f->grid_mom_shift = (uint8_t)m->mom_shift;
    for (c = 0; c < 4; c++) m->source_sum[c] = m->sum[c][m->npix];
    m->unit_mant = muldiv_norm(PI_Q30, f->time_unit_q16, (uint64_t)g->pw * g->subsamples * g->subsamples, 32, &e);
    m->unit_log2 = (int16_t)(e - 30 + f->shift + f->scale_log2 - 56 + g->w_log2 - 29);
}


/* ---- The capture pipeline */

/* The pieces of one block, in 8-byte words: the map's sums (with fusion's weights and work
 * inside them while a burst is fused: the two are never needed at once), the remap table, the
 * probe, the map's taps. Each returns its size; all 0 when a size is out of range. */
typedef struct { size_t map, remap, probe, taps, fuse; } capture_layout;

/* A grid needs a nearest table and a map; fusion's tables then sit apart (the sums fill as it runs). */
static int capture_grid(const ep_capture_cfg *cfg) { return cfg->grid && cfg->order != EP_CAPTURE_NO_MAP; }

static int capture_layout_of(const ep_capture_cfg *cfg, const ep_calib *cal, int count_taps, capture_layout *L)
{
    size_t npx = (size_t)cfg->pw * cfg->ph, scratch;
    memset(L, 0, sizeof *L);
    if (!cfg->pw || !cfg->ph || npx > EP_MAX_PROBE_PX || cal->lens.w < 2 || cal->lens.h < 2) return 0;
    if (cfg->order != EP_CAPTURE_NO_MAP && cfg->order > EP_HPX_MAX_ORDER) return 0;
    L->fuse = fuse_words(cal->lens.w, npx, cfg->taps, EP_MAX_FRAMES, cal->bits);
    scratch = (L->fuse * 4 + 3 * npx + 7) / 8;
    L->probe = (3 * npx + 1) / 2;
    if (capture_grid(cfg)) {
        if (cfg->taps != EP_TAPS_NEAREST || !(L->taps = ep_grid_words(cfg->order, cfg->pw, cfg->ph))) return 0;
        L->map = hpx_sums_words(hpx_npix(cfg->order)); /* the sums, and the grid's scratch while it is built */
        L->fuse += 3 * ((size_t)grid_cap(cfg->order) + 1); /* and each cell's probe value, and black */
        L->taps = (L->taps + 1) / 2 + (L->fuse + 1) / 2; /* the grid, then fusion's */
    } else {
        if (cfg->order != EP_CAPTURE_NO_MAP) {
            L->map = cfg->map_table ? ep_hpx_apply_words(cfg->order, cfg->pw, cfg->ph) : ep_hpx_map_words(cfg->order, cfg->pw);
            if (cfg->map_table && count_taps && !(L->taps = ep_hpx_table_taps(cfg->order, cfg->pw, cfg->ph, EP_HEMISPHERE, cfg->map_points))) return 0;
        }
        if (L->map < scratch) L->map = scratch;
        L->taps = (L->taps * sizeof(ep_hpx_tap) + 7) / 8;
    }
    if (!(L->remap = ep_remap_words(&cal->lens, cfg->pw, cfg->ph, cfg->taps))) return 0;
    L->remap = (L->remap + 1) / 2;
    return 1;
}

size_t ep_capture_bytes(const ep_capture_cfg *cfg, const ep_calib *cal)
{
    capture_layout L;
    if (!cfg || !cal || !capture_layout_of(cfg, cal, 1, &L)) return 0;
    return 8 * (L.map + L.remap + L.probe + L.taps);
}

ep_err ep_capture_init(ep_capture *c, const ep_capture_cfg *cfg, const ep_calib *cal, void *mem, size_t bytes)
{
    capture_layout L;
    uint64_t *w = mem;
    uint32_t builds;
    ep_err e;
    if (!c || !cfg || !cal || !mem || ((uintptr_t)mem & 7)) return EP_E_ARG;
    if (cfg->map_points > 8) return EP_E_RANGE;
    if (cfg->grid && cfg->order != EP_CAPTURE_NO_MAP && cfg->taps != EP_TAPS_NEAREST) return EP_E_ARG; /* a grid takes one sensor pixel a cell */
    if (!capture_layout_of(cfg, cal, 0, &L)) return EP_E_RANGE; /* the taps take what is left: their build says if it is enough */
    if (bytes < 8 * (L.map + L.remap + L.probe + (capture_grid(cfg) ? L.taps : 0))) return EP_E_SPACE; /* a grid's size is known */
    L.taps = bytes / 8 - (L.map + L.remap + L.probe);
    builds = c->builds; /* a rebuild keeps counting */
    memset(c, 0, sizeof *c);
    c->cfg = *cfg;
    c->cal = *cal;
    c->builds = builds + 1;
    c->map_work = w; c->map_words = L.map;
    c->fuse_work = (uint32_t *)w; c->fuse_words = L.fuse;
    c->remap_work = (uint32_t *)(w + L.map); c->remap_words = 2 * L.remap;
    e = ep_image_init(&c->probe, (uint32_t *)(w + L.map + L.remap), 3 * (size_t)cfg->pw * cfg->ph, cfg->pw, cfg->ph, EP_HEMISPHERE);
    if (e == EP_OK) e = ep_remap_build(&c->remap, &c->cal.lens, cfg->pw, cfg->ph, cfg->taps, c->remap_work, c->remap_words);
    if (e == EP_OK && capture_grid(cfg)) {
        size_t gw = ep_grid_words(cfg->order, cfg->pw, cfg->ph);
        c->fuse_work = (uint32_t *)(w + L.map + L.remap + L.probe) + gw + (gw & 1); /* the map's memory fills as fusion runs */
        e = ep_grid_build(&c->grid, &c->remap, cfg->order, cfg->map_points, (uint32_t *)(w + L.map + L.remap + L.probe), gw,
                          c->map_work, c->map_words);
    } else if (e == EP_OK && cfg->order != EP_CAPTURE_NO_MAP && cfg->map_table)
        e = ep_hpx_table_build(&c->hpx, cfg->order, cfg->pw, cfg->ph, EP_HEMISPHERE, cfg->map_points, (ep_hpx_tap *)(w + L.map + L.remap + L.probe),
                               L.taps * 8 / sizeof(ep_hpx_tap));
    if (e != EP_OK) c->remap.entry = NULL; /* half built: ep_capture_begin refuses it */
    return e;
}

ep_err ep_capture_begin(ep_capture *c, uint8_t format, const uint32_t *times, int times_log2, unsigned n, uint8_t motion)
{
    uint8_t *wsum;
    ep_err e;
    if (!c || !c->remap.entry || times_log2 < -30 || times_log2 > 30) return EP_E_ARG;
    uint8_t guess = c->fuse.grid_mom_shift; /* the last grid burst's moment shift, which ep_fuse_begin clears */
    wsum = capture_grid(&c->cfg) ? (uint8_t *)c->map_work : (uint8_t *)(c->fuse_work + c->fuse_words); /* (a nearest table writes none) */
    if ((e = ep_fuse_begin(&c->fuse, &c->remap, &c->cal, format, times, n, &c->probe, wsum, NULL, NULL)) != EP_OK) return e;
    if (capture_grid(&c->cfg)) { /* onto the grid, the moments' shift guessed as the last burst's */
        c->fuse.grid = &c->grid; c->fuse.grid_map = &c->map; c->fuse.grid_sums = c->map_work; c->fuse.grid_mom_shift = guess;
    }
    c->fuse.scale_log2 = (int16_t)(c->fuse.scale_log2 - times_log2); /* fusion took the units for µs: values 2^times_log2 too large */
    c->fuse.motion = motion ? 1 : 0; /* ep_fuse_burst rejects motion pixel by pixel, without a buffer */
    memset(&c->map, 0, sizeof c->map); /* its memory now holds fusion's */
    return EP_OK;
}

ep_err ep_capture_end(ep_capture *c)
{
    ep_err e;
    if (!c || !c->fuse.map) return EP_E_ARG;
    if ((e = ep_fuse_end(&c->fuse, NULL)) != EP_OK) return e;
    c->bursts++;
    if (c->cfg.order == EP_CAPTURE_NO_MAP || capture_grid(&c->cfg)) return EP_OK; /* a grid's burst wrote the map */
    if (c->cfg.map_table) return ep_hpx_map_apply(&c->map, &c->hpx, &c->probe, c->map_work, c->map_words);
    return ep_hpx_map_build(&c->map, &c->probe, c->cfg.order, c->map_work, c->map_words);
}

ep_err ep_capture_burst(ep_capture *c, const uint8_t *const *frames, size_t stride, uint8_t format,
                        const uint32_t *times, int times_log2, unsigned n, uint8_t motion)
{
    ep_err e = ep_capture_begin(c, format, times, times_log2, n, motion);
    if (e == EP_OK) e = ep_fuse_burst(&c->fuse, frames, stride, c->fuse_work, c->fuse_words);
    return e == EP_OK ? ep_capture_end(c) : e;
}


/* ===================================================================== */
/* 19. The HTTP/1.1 responder, and a response parser for clients       */
/* ===================================================================== */
/* A request is parsed from the bytes received so far, each call from the start (the head is
 * at most EP_MAX_HEADER_BYTES, so a rescan costs little), and nothing is copied: the fields
 * point into buf. A fault is reported as soon as the byte that makes it arrives, so a prefix
 * of a bad request is already bad, and a prefix of a good one is only incomplete. */

static int http_tchar(uint8_t c) /* RFC 9110's token characters */
{
    return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') ||
           (c && strchr("!#$%&'*+-.^_`|~", c) != NULL);
}

static uint8_t http_lower(uint8_t c) { return c >= 'A' && c <= 'Z' ? (uint8_t)(c + 32) : c; }

static int http_same(const uint8_t *a, size_t n, const char *b) /* case-insensitive, b lower case */
{
    size_t i;
    for (i = 0; i < n; i++) if (!b[i] || http_lower(a[i]) != (uint8_t)b[i]) return 0;
    return b[n] == 0;
}

static ep_err http_bad(ep_http_req *r, uint16_t status, const char *why)
{
    r->status = status;
    r->why = why;
    return EP_E_FORMAT;
}

/* The next line from pos: its length without CRLF in *n, EP_E_AGAIN while it has no end yet.
 * Bytes below 0x20 (but HT) and DEL are faults, and so is a CR not followed by LF. */
static ep_err http_line(ep_http_req *r, const uint8_t *buf, size_t len, size_t pos, size_t limit, size_t *n)
{
    size_t i;
    for (i = pos; i < len && i - pos <= limit; i++) {
        uint8_t c = buf[i];
        if (c == '\r') {
            if (i + 1 == len) return EP_E_AGAIN;
            if (buf[i + 1] != '\n') return http_bad(r, 400, "a CR that is not followed by LF");
            *n = i - pos;
            return EP_OK;
        }
        if (c == '\n') return http_bad(r, 400, "a line that ends in LF without CR");
        if ((c < 0x20 && c != '\t') || c == 0x7F) return http_bad(r, 400, "a control byte");
    }
    return i - pos > limit ? EP_E_RANGE : EP_E_AGAIN;
}

/* The request line: METHOD SP /target SP HTTP/d.d, one space each. */
static ep_err http_request_line(ep_http_req *r, const uint8_t *p, size_t n)
{
    size_t i = 0, m, t0, t1;
    while (i < n && http_tchar(p[i])) i++;
    m = i;
    if (!m || i == n || p[i] != ' ') return http_bad(r, 400, "no method token and single space at the start");
    t0 = ++i;
    while (i < n && p[i] > 0x20 && p[i] < 0x7F) i++;
    t1 = i;
    if (t1 == t0 || i == n || p[i] != ' ') return http_bad(r, 400, "no target and single space after the method");
    if (p[t0] != '/') return http_bad(r, 400, "the target does not start with /");
    i++;
    if (n - i != 8 || memcmp(p + i, "HTTP/", 5) || p[i + 5] < '0' || p[i + 5] > '9' || p[i + 6] != '.' || p[i + 7] < '0' || p[i + 7] > '9')
        return http_bad(r, 400, "the version is not HTTP/d.d");
    if (p[i + 5] != '1') return http_bad(r, 505, "only HTTP/1.x is spoken");
    r->version = (uint8_t)(10 + (p[i + 7] - '0'));
    if (m == 3 && !memcmp(p, "GET", 3)) r->method = EP_HTTP_GET;
    else if (m == 4 && !memcmp(p, "HEAD", 4)) r->method = EP_HTTP_HEAD;
    else if (m == 4 && !memcmp(p, "POST", 4)) r->method = EP_HTTP_POST;
    else if (m == 7 && !memcmp(p, "OPTIONS", 7)) r->method = EP_HTTP_OPTIONS;
    else return http_bad(r, 405, "the method is not GET, HEAD, POST or OPTIONS");
    r->path = p + t0;
    for (i = t0; i < t1 && p[i] != '?'; i++) {}
    r->path_len = i - t0;
    r->query = i < t1 ? p + i + 1 : p + t1;
    r->query_len = i < t1 ? t1 - i - 1 : 0;
    return EP_OK;
}

/* Content-Length's digits, saturated (it is compared with EP_MAX_BODY, never used raw). */
static int http_length(const uint8_t *v, size_t n, size_t *out)
{
    size_t i, x = 0;
    if (!n) return 0;
    for (i = 0; i < n; i++) {
        if (v[i] < '0' || v[i] > '9') return 0;
        x = x > ((size_t)-1 - 9) / 10 ? (size_t)-1 : x * 10 + (size_t)(v[i] - '0');
    }
    *out = x;
    return 1;
}

/* Connection: a comma-separated list; close and keep-alive are the options that matter. */
static void http_connection(ep_http_req *r, const uint8_t *v, size_t n, int *closing)
{
    size_t i = 0;
    while (i < n) {
        size_t a, b;
        while (i < n && (v[i] == ' ' || v[i] == '\t' || v[i] == ',')) i++;
        a = i;
        while (i < n && v[i] != ',') i++;
        b = i;
        while (b > a && (v[b - 1] == ' ' || v[b - 1] == '\t')) b--;
        if (http_same(v + a, b - a, "close")) *closing = 1;
        else if (http_same(v + a, b - a, "keep-alive")) r->keep_alive = 1;
    }
}

/* The header fields from pos to the blank line (pos then after it), for a request or a response. */
static ep_err http_fields(ep_http_req *r, const uint8_t *buf, size_t len, size_t *pos_io, size_t *cl, int *have_host)
{
    size_t pos = *pos_io, n;
    int have_cl = 0, have_te = 0, closing = 0;
    ep_err e;
    for (;;) {
        const uint8_t *p = buf + pos, *v;
        size_t i = 0, vn;
        if (pos >= EP_MAX_HEADER_BYTES) return http_bad(r, 431, "the header is longer than EP_MAX_HEADER_BYTES");
        e = http_line(r, buf, len, pos, EP_MAX_HEADER_BYTES - pos, &n);
        if (e == EP_E_RANGE || (e == EP_OK && pos + n + 2 > EP_MAX_HEADER_BYTES))
            return http_bad(r, 431, "the header is longer than EP_MAX_HEADER_BYTES");
        if (e == EP_E_AGAIN && pos < len && (buf[pos] == ' ' || buf[pos] == '\t'))
            return http_bad(r, 400, "a folded header line (obsolete)");
        if (e != EP_OK) return e;
        if (n == 0) { pos += 2; break; } /* the blank line: the head ends */
        if (p[0] == ' ' || p[0] == '\t') return http_bad(r, 400, "a folded header line (obsolete)");
        while (i < n && http_tchar(p[i])) i++;
        if (!i || i == n || p[i] != ':') return http_bad(r, 400, "a header line without a name and a colon");
        if (r->nfields == EP_MAX_HEADERS) return http_bad(r, 431, "more header fields than EP_MAX_HEADERS");
        v = p + i + 1; vn = n - i - 1;
        while (vn && (v[0] == ' ' || v[0] == '\t')) { v++; vn--; }
        while (vn && (v[vn - 1] == ' ' || v[vn - 1] == '\t')) vn--;
        r->field[r->nfields].name = p; r->field[r->nfields].name_len = (uint16_t)i;
        r->field[r->nfields].value = v; r->field[r->nfields].value_len = (uint16_t)vn;
        r->nfields++;
        if (http_same(p, i, "content-length")) {
            if (have_cl) return http_bad(r, 400, "a second Content-Length");
            if (!http_length(v, vn, cl)) return http_bad(r, 400, "a Content-Length that is not digits");
            have_cl = 1;
        } else if (http_same(p, i, "transfer-encoding")) have_te = 1;
        else if (http_same(p, i, "connection")) http_connection(r, v, vn, &closing);
        else if (http_same(p, i, "host")) {
            if (*have_host) return http_bad(r, 400, "a second Host field (RFC 9112)");
            *have_host = 1;
        }
        if (have_cl && have_te) return http_bad(r, 400, "Content-Length together with Transfer-Encoding");
        pos += n + 2;
    }
    if (have_te) return http_bad(r, 400, "Transfer-Encoding is not accepted: send Content-Length");
    if (closing) r->keep_alive = 0; /* close wins, wherever it stands among the options */
    *pos_io = pos;
    return EP_OK;
}

/* The body after a head of pos bytes: Content-Length cl of it, or EP_E_AGAIN until it has come. */
static ep_err http_take_body(ep_http_req *r, const uint8_t *buf, size_t len, size_t pos, size_t cl)
{
    r->head_len = pos;
    if (len - pos < cl) return EP_E_AGAIN;
    r->body = buf + pos;
    r->body_len = cl;
    r->total_len = pos + cl;
    return EP_OK;
}

ep_err ep_http_parse(ep_http_req *r, const uint8_t *buf, size_t len)
{
    size_t pos = 0, n, cl = 0;
    int have_host = 0;
    ep_err e;
    if (!r || (!buf && len)) return EP_E_ARG;
    memset(r, 0, sizeof *r);
    e = http_line(r, buf, len, 0, EP_MAX_REQUEST_LINE, &n);
    if (e == EP_E_RANGE) return http_bad(r, 414, "the request line is longer than EP_MAX_REQUEST_LINE");
    if (e != EP_OK) return e;
    if ((e = http_request_line(r, buf, n)) != EP_OK) return e;
    r->keep_alive = r->version >= 11;
    pos = n + 2;
    if ((e = http_fields(r, buf, len, &pos, &cl, &have_host)) != EP_OK) return e;
    if (r->version >= 11 && !have_host) return http_bad(r, 400, "an HTTP/1.1 request without Host");
    if (cl > EP_MAX_BODY) return http_bad(r, 413, "the body is longer than EP_MAX_BODY");
    return http_take_body(r, buf, len, pos, cl);
}

ep_err ep_http_parse_response(ep_http_resp_in *rs, const uint8_t *buf, size_t len, size_t max_body)
{
    ep_http_req *r = &rs->head;
    size_t pos, n, cl = 0;
    int have_host = 0, have_cl;
    ep_err e;
    if (!rs || (!buf && len)) return EP_E_ARG;
    memset(rs, 0, sizeof *rs);
    e = http_line(r, buf, len, 0, EP_MAX_REQUEST_LINE, &n);
    if (e == EP_E_RANGE) return http_bad(r, 0, "the status line is longer than EP_MAX_REQUEST_LINE");
    if (e != EP_OK) return e;
    /* HTTP/1.x SP ddd SP reason */
    if (n < 12 || memcmp(buf, "HTTP/1.", 7) || buf[7] < '0' || buf[7] > '9' || buf[8] != ' ' ||
        buf[9] < '1' || buf[9] > '5' || buf[10] < '0' || buf[10] > '9' || buf[11] < '0' || buf[11] > '9' || (n > 12 && buf[12] != ' '))
        return http_bad(r, 0, "the status line is not HTTP/1.x, a 3-digit status and a reason");
    r->version = (uint8_t)(10 + (buf[7] - '0'));
    rs->status = (uint16_t)((buf[9] - '0') * 100 + (buf[10] - '0') * 10 + (buf[11] - '0'));
    r->keep_alive = r->version >= 11;
    pos = n + 2;
    cl = (size_t)-1;
    if ((e = http_fields(r, buf, len, &pos, &cl, &have_host)) != EP_OK) { r->status = 0; return e; }
    have_cl = cl != (size_t)-1;
    if (!have_cl) return http_bad(r, 0, "a response without Content-Length");
    if (cl > max_body) return http_bad(r, 0, "the body is longer than the caller allows");
    if ((e = http_take_body(r, buf, len, pos, cl)) != EP_OK) return e;
    {
        const uint8_t *v;
        size_t vn, x;
        if ((v = ep_http_field_value(r, "x-frame-id", &vn)) && http_length(v, vn, &x)) { rs->frame = sat_u32(x); rs->has_frame = 1; }
    }
    return EP_OK;
}

const uint8_t *ep_http_field_value(const ep_http_req *r, const char *name_lower, size_t *len)
{
    uint32_t i;
    if (!r || !name_lower) return NULL;
    for (i = 0; i < r->nfields; i++)
        if (http_same(r->field[i].name, r->field[i].name_len, name_lower)) {
            if (len) *len = r->field[i].value_len;
            return r->field[i].value;
        }
    return NULL;
}

static int http_hex(uint8_t c) { return c >= '0' && c <= '9' ? c - '0' : (c | 32) >= 'a' && (c | 32) <= 'f' ? (c | 32) - 'a' + 10 : -1; }

ep_err ep_http_param(const uint8_t *q, size_t qlen, const char *name, char *out, size_t cap, size_t *outlen)
{
    size_t i = 0, nl;
    if ((!q && qlen) || !name || !out || !cap) return EP_E_ARG;
    nl = strlen(name);
    while (i < qlen) {
        size_t a = i, eq, o = 0;
        while (i < qlen && q[i] != '&') i++;
        for (eq = a; eq < i && q[eq] != '='; eq++) {}
        if (eq - a == nl && !memcmp(q + a, name, nl)) {
            size_t k = eq < i ? eq + 1 : i;
            for (; k < i; k++) {
                int c = q[k];
                if (c == '+') c = ' ';
                else if (c == '%') {
                    int h = k + 2 < i ? http_hex(q[k + 1]) : -1, l = h >= 0 ? http_hex(q[k + 2]) : -1;
                    if (l < 0) return EP_E_FORMAT;
                    c = h * 16 + l;
                    k += 2;
                }
                if (c < 0x20 || c == 0x7F) return EP_E_FORMAT; /* no control bytes in a value */
                if (o + 1 >= cap) return EP_E_SPACE;
                out[o++] = (char)c;
            }
            out[o] = 0;
            if (outlen) *outlen = o;
            return EP_OK;
        }
        if (i < qlen) i++;
    }
    return EP_E_EMPTY;
}

const char *ep_http_reason(uint16_t status)
{
    switch (status) {
    case 200: return "OK";
    case 204: return "No Content";
    case 400: return "Bad Request";
    case 401: return "Unauthorized";
    case 403: return "Forbidden";
    case 404: return "Not Found";
    case 405: return "Method Not Allowed";
    case 408: return "Request Timeout";
    case 413: return "Content Too Large";
    case 414: return "URI Too Long";
    case 429: return "Too Many Requests";
    case 431: return "Request Header Fields Too Large";
    case 500: return "Internal Server Error";
    case 503: return "Service Unavailable";
    case 505: return "HTTP Version Not Supported";
    default: return "Unknown";
    }
}

static void out_num(ep_out *o, uint64_t v)
{
    char s[20];
    out_bytes(o, (const uint8_t *)s, utoa10(s, v));
}

static void http_head(ep_out *o, const ep_http_resp *h)
{
    out_str(o, "HTTP/1.1 ");
    out_num(o, h->status);
    out_str(o, " ");
    out_str(o, ep_http_reason(h->status));
    out_str(o, "\r\nServer: envprobe\r\nCache-Control: no-store\r\nContent-Type: ");
    out_str(o, h->content_type ? h->content_type : "text/plain; charset=utf-8");
    out_str(o, "\r\nContent-Length: ");
    out_num(o, h->content_length);
    out_str(o, h->keep_alive ? "\r\nConnection: keep-alive\r\n" : "\r\nConnection: close\r\n");
    if (h->has_frame) {
        out_str(o, "X-Frame-Id: "); out_num(o, h->frame);
        out_str(o, "\r\nX-Capture-Time-Us: "); out_num(o, h->time_us);
        out_str(o, "\r\n");
    }
    if (h->status == 405) out_str(o, "Allow: GET, HEAD, POST, OPTIONS\r\n");
    if (h->status == 401) out_str(o, "WWW-Authenticate: Bearer\r\n");
    if (h->extra) out_str(o, h->extra);
    out_str(o, "\r\n");
}

ep_err ep_http_head_write(const ep_http_resp *h, ep_write_fn fn, void *ctx)
{
    ep_out o;
    if (!h || !fn) return EP_E_ARG;
    o.fn = fn; o.ctx = ctx; o.err = EP_OK; o.n = 0;
    http_head(&o, h);
    out_flush(&o);
    return o.err;
}

ep_err ep_http_error(uint16_t status, const char *why, int keep_alive, ep_write_fn fn, void *ctx)
{
    ep_http_resp h;
    ep_out o;
    const char *reason = ep_http_reason(status);
    if (!fn) return EP_E_ARG;
    memset(&h, 0, sizeof h);
    h.status = status;
    h.keep_alive = (uint8_t)keep_alive;
    h.content_length = 3 + 1 + strlen(reason) + (why ? 2 + strlen(why) : 0) + 1;
    o.fn = fn; o.ctx = ctx; o.err = EP_OK; o.n = 0;
    http_head(&o, &h);
    out_num(&o, status); /* "404 Not Found: why\n" */
    out_str(&o, " ");
    out_str(&o, reason);
    if (why) { out_str(&o, ": "); out_str(&o, why); }
    out_str(&o, "\n");
    out_flush(&o);
    return o.err;
}

/* ---- The data endpoints */

static void out_u64le(ep_out *o, uint64_t v) { out_u32le(o, (uint32_t)v); out_u32le(o, (uint32_t)(v >> 32)); }

ep_err ep_lights_bin_write(const ep_lightset *ls, ep_write_fn fn, void *ctx)
{
    ep_out o;
    uint8_t b[4];
    uint32_t i;
    unsigned c;
    if (!ls || !fn || (!ls->light && ls->count) || ls->count > ls->cap) return EP_E_ARG;
    o.fn = fn; o.ctx = ctx; o.err = EP_OK; o.n = 0;
    out_bytes(&o, (const uint8_t *)"EPL1", 4);
    out_u32le(&o, ls->frame);
    out_u64le(&o, ls->time_us);
    out_u32le(&o, ls->count);
    b[0] = (uint8_t)((uint16_t)ls->rgb_log2 & 0xFF); b[1] = (uint8_t)((uint16_t)ls->rgb_log2 >> 8);
    b[2] = ls->method; b[3] = 0;
    out_bytes(&o, b, 4);
    for (i = 0; i < ls->count; i++) {
        for (c = 0; c < 3; c++) out_u32le(&o, (uint32_t)ls->light[i].dir_q30[c]);
        for (c = 0; c < 3; c++) out_u32le(&o, ls->light[i].rgb[c]);
    }
    out_flush(&o);
    return o.err;
}

ep_err ep_lights_bin_parse(const uint8_t *buf, size_t len, ep_lightset *out)
{
    uint32_t count, i;
    unsigned c;
    if (!out || !out->light || (!buf && len)) return EP_E_ARG;
    if (len < 24) return len >= 4 && memcmp(buf, "EPL1", 4) ? EP_E_SIGNATURE : EP_E_TRUNCATED;
    if (memcmp(buf, "EPL1", 4)) return EP_E_SIGNATURE;
    count = rd_u32le(buf + 16);
    if (buf[22] > EP_METHOD_LIVE || buf[23]) return EP_E_FORMAT;
    if (count > EP_MAX_LIGHTS) return EP_E_RANGE;
    if (count > out->cap) return EP_E_SPACE;
    if ((len - 24) / 24 < count) return EP_E_TRUNCATED;
    if (len - 24 != (size_t)count * 24) return EP_E_FORMAT; /* bytes after the last light */
    for (i = 0; i < count; i++) {
        const uint8_t *q = buf + 24 + (size_t)i * 24;
        for (c = 0; c < 3; c++) {
            int32_t d = (int32_t)rd_u32le(q + 4 * c);
            if (d > Q30_ONE || d < -Q30_ONE) return EP_E_FORMAT; /* not a component of a unit vector */
            out->light[i].dir_q30[c] = d;
            out->light[i].rgb[c] = rd_u32le(q + 12 + 4 * c);
        }
    }
    out->frame = rd_u32le(buf + 4);
    out->time_us = rd_u32le(buf + 8) | (uint64_t)rd_u32le(buf + 12) << 32;
    out->count = count;
    out->rgb_log2 = (int16_t)(uint16_t)(buf[20] | buf[21] << 8);
    out->method = buf[22];
    return EP_OK;
}

static ep_err http_count(void *ctx, const uint8_t *data, size_t len)
{
    (void)data;
    *(size_t *)ctx += len;
    return EP_OK;
}

enum { BODY_JSON, BODY_CSV, BODY_BIN, BODY_HDR, BODY_TREE };

/* One body through fn: the endpoints' writers in one place, so the length and the bytes come
 * from the same code. */
static ep_err http_body(int kind, const ep_http_frame *f, const ep_lightset *ls, size_t text_len, ep_write_fn fn, void *ctx)
{
    switch (kind) {
    case BODY_JSON:
    case BODY_CSV: return fn(ctx, (const uint8_t *)f->text, text_len);
    case BODY_BIN: return ep_lights_bin_write(ls, fn, ctx);
    case BODY_HDR: return ep_hdr_write_frame(f->probe, f->frame, f->time_us, fn, ctx);
    default: return f->tree ? ep_q2_write_frame(f->tree, f->frame, f->time_us, fn, ctx) : fn(ctx, f->tree_bin, f->tree_len);
    }
}

/* The JSON or CSV form of the frame's lights into f->text, its length in *text_len; other
 * bodies need none. The CSV is plain (RFC 4180: the header first, no comment line), so any CSV
 * reader takes it; its frame and time are in the headers, as the JSON has them in its body. */
static ep_err http_text(int kind, const ep_http_frame *f, const ep_lightset *ls, size_t *text_len)
{
    char *t = f->text;
    if (kind != BODY_JSON && kind != BODY_CSV) return EP_OK;
    if (!t || f->text_cap < 64) return EP_E_SPACE;
    return kind == BODY_CSV ? ep_lights_csv(ls, t, f->text_cap, text_len) : ep_lights_json(ls, t, f->text_cap, text_len);
}

/* Whether body k of the frame is in its cache (which forgets another frame's). */
static int http_cached(ep_http_cache *c, unsigned k, const ep_http_frame *f)
{
    if (c->frame != f->frame || c->time_us != f->time_us) { c->frame = f->frame; c->time_us = f->time_us; c->have = 0; c->used = 0; }
    return c->have >> k & 1;
}

/* Body k written into the cache; whether it fit (if not, it is streamed). */
static int http_cache_put(ep_http_cache *c, unsigned k, int kind, const ep_http_frame *f, const ep_lightset *ls, size_t text_len)
{
    ep_buf b;
    if (!c->buf) return 0;
    b.buf = c->buf + c->used; b.cap = c->cap - c->used; b.len = 0;
    if (http_body(kind, f, ls, text_len, ep_buf_write, &b) != EP_OK) return 0;
    c->off[k] = c->used; c->len[k] = b.len;
    c->used += b.len;
    c->have |= (uint8_t)(1u << k);
    c->encoded++;
    return 1;
}

ep_err ep_http_data(const ep_http_req *r, const ep_http_frame *f, int keep_alive, ep_write_fn fn, void *ctx)
{
    static const struct { const char *path, *type; int kind; } ep[] = {
        {"/lights.json", "application/json", BODY_JSON}, {"/lights.csv", "text/csv", BODY_CSV},
        {"/lights.bin", "application/octet-stream", BODY_BIN}, {"/probe.hdr", "image/vnd.radiance", BODY_HDR},
        {"/q2tree.bin", "application/octet-stream", BODY_TREE}};
    ep_http_resp h;
    ep_lightset ls;
    size_t k, text_len = 0, len = 0;
    int cached = 0;
    ep_err e = EP_OK;
    if (!r || !f || !fn) return EP_E_ARG;
    for (k = 0; k < sizeof ep / sizeof ep[0]; k++)
        if (r->path_len == strlen(ep[k].path) && !memcmp(r->path, ep[k].path, r->path_len)) break;
    if (k == sizeof ep / sizeof ep[0]) return EP_E_EMPTY;
    if (r->method == EP_HTTP_POST || r->method == EP_HTTP_OPTIONS) return ep_http_error(405, "the data endpoints are read with GET or HEAD", keep_alive, fn, ctx);
    if (!f->lights || (ep[k].kind == BODY_HDR && !f->probe))
        return ep_http_error(503, "no frame yet: the camera has not delivered one", keep_alive, fn, ctx);
    if (ep[k].kind == BODY_TREE && !f->tree && !f->tree_bin) return ep_http_error(404, "the method in force builds no Q2-Tree", keep_alive, fn, ctx);
    ls = *f->lights; /* the frame's id and time, whatever the set carried */
    ls.frame = f->frame;
    ls.time_us = f->time_us;
    if (f->cache) cached = http_cached(f->cache, (unsigned)k, f);
    if (!cached) {
        if (http_text(ep[k].kind, f, &ls, &text_len) != EP_OK)
            return ep_http_error(500, "the light set does not fit the text buffer", keep_alive, fn, ctx);
        if (f->cache) cached = http_cache_put(f->cache, (unsigned)k, ep[k].kind, f, &ls, text_len);
    }
    if (cached) len = f->cache->len[k];
    else if ((e = http_body(ep[k].kind, f, &ls, text_len, http_count, &len)) != EP_OK) return e; /* the length first */
    memset(&h, 0, sizeof h);
    h.status = 200; h.content_type = ep[k].type; h.content_length = len; h.keep_alive = (uint8_t)keep_alive;
    h.has_frame = 1; h.frame = f->frame; h.time_us = f->time_us;
    h.extra = ep[k].kind == BODY_JSON || ep[k].kind == BODY_CSV || ep[k].kind == BODY_BIN ? "Access-Control-Allow-Origin: *\r\n" : f->extra;
    if ((e = ep_http_head_write(&h, fn, ctx)) != EP_OK || r->method == EP_HTTP_HEAD) return e;
    if (cached) { f->cache->served++; return fn(ctx, f->cache->buf + f->cache->off[k], len); }
    return http_body(ep[k].kind, f, &ls, text_len, fn, ctx);
}
