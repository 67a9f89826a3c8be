/* SPDX-License-Identifier: MIT */
/* envprobe — a live light probe in portable, integer-only C.
 *
 * The whole public API. Every item says its units, its fixed-point format
 * and who owns its memory. The core (envprobe.c) uses no malloc, no floating
 * point and no I/O; every buffer belongs to the caller. A call either only uses a buffer
 * while it runs or keeps a pointer into it: each says which, and docs/api.md has the table
 * of what is free for reuse after which call. Where a buffer's size follows from sizes
 * alone, an EP_*_WORDS / EP_*_NODES / EP_*_BYTES macro gives it at compile time.
 *
 * Conventions (shared/DESIGN.md):
 *  - World frame right-handed, +Z up. A direction is
 *    (sin θ cos φ, sin θ sin φ, cos θ), θ from +Z, φ from +X towards +Y.
 *  - Equirectangular maps: row v has θ = θmax (v+0.5)/H, column u has
 *    φ = 2π (u+0.5)/W. θmax = π for a full sphere, π/2 for the polar
 *    hemisphere probe (the paper's 360 x 90).
 *  - A light is (d, rgb): d a unit direction towards the light, rgb the
 *    radiance of its region integrated over its solid angle, so that
 *    E(n) = Σ max(0, n·d_i) rgb_i and Σ rgb_i = ∫ L dω.
 *
 * Fixed-point formats used throughout:
 *  - Radiance: uint32_t per channel, value = q · 2^scale_log2 in the file's
 *    radiance unit; scale_log2 is per image. A frame maps its brightest
 *    channel into the top bit, so values within 2^24 : 1 of it keep their
 *    full 8-bit RGBE mantissa and nothing can overflow (range 2^32 : 1,
 *    resolution 1 LSB = 2^scale_log2).
 *  - Luminance: uint32_t in the same units as the radiance it came from.
 *  - Angles: uint32_t binary angle, 2^32 = one turn (resolution 1.5e-9 rad);
 *    wrapping is the intended modular arithmetic of a circle.
 *  - Unit vectors: int32_t Q2.30 (1.0 = 2^30), resolution 9.3e-10.
 *  - Solid-angle fractions: uint32_t Q1.31 share of the whole sphere
 *    (2^31 = 4π sr).
 *  - Light rgb: uint32_t per channel, value = q · 2^rgb_log2 radiance·sr;
 *    rgb_log2 is per light set.
 */
#ifndef ENVPROBE_H
#define ENVPROBE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- Version: this header's, semantic (a minor release adds, a major one may break; see
 * docs/changelog.md). ep_version() returns the core's EP_VERSION, so an application can check at
 * start-up that the core it links was built from the header it includes. */
#define EP_VERSION_MAJOR 0
#define EP_VERSION_MINOR 9
#define EP_VERSION_PATCH 0
#define EP_VERSION (EP_VERSION_MAJOR * 65536L + EP_VERSION_MINOR * 256 + EP_VERSION_PATCH) /* usable in #if */
uint32_t ep_version(void);

/* ---- Limits: override with -D before including, in both the core and its users (EP_CHECK_CONFIG,
 * at the end of this header, checks that they agree; docs/config.md lists every option). */
#ifndef EP_MAX_WIDTH
#define EP_MAX_WIDTH 4096      /* pixels; keeps a row's luminance sum (8 fraction bits) below 2^52 */
#endif
#ifndef EP_MAX_HEIGHT
#define EP_MAX_HEIGHT 2048     /* pixels */
#endif
#ifndef EP_MAX_HDR_LINE
#define EP_MAX_HDR_LINE 1024   /* bytes in one Radiance header line, newline excluded */
#endif
#ifndef EP_MAX_LIGHTS
#define EP_MAX_LIGHTS 65536    /* lights one sampler call may produce */
#endif

/* ---- Errors. Every call that can fail returns one; EP_OK is 0. */
typedef enum {
    EP_OK = 0,
    EP_E_ARG,         /* a NULL pointer or an argument outside its documented range */
    EP_E_SIGNATURE,   /* a bad signature: no #?RADIANCE or #?RGBE first line, or no EPQ2 magic */
    EP_E_FORMAT,      /* missing FORMAT= line, or a malformed header */
    EP_E_UNSUPPORTED, /* well formed, but not handled: FORMAT=32-bit_rle_xyze, an orientation other than -Y H +X W, a compact-tree version other than 1 or 2 */
    EP_E_LINE,        /* a header line longer than EP_MAX_HDR_LINE */
    EP_E_SIZE,        /* a zero, negative or unreadable image size */
    EP_E_RANGE,       /* a size or count beyond its EP_MAX_* limit */
    EP_E_TRUNCATED,   /* the input ends before it is complete */
    EP_E_RUN,         /* a Radiance RLE run of length 0, or one that passes the end of its row */
    EP_E_SPACE,       /* a caller buffer is too small; nothing was truncated silently */
    EP_E_EMPTY,       /* nothing to sample: the map holds no light */
    EP_E_AGAIN,       /* incomplete input: feed more (streaming parsers) */
    EP_E_CONFIG,      /* the core was built with other EP_* options than its caller (EP_CHECK_CONFIG) */
    EP_E__COUNT
} ep_err;

/* A short English description of e ("ok", "buffer too small", ...); never NULL. */
const char *ep_strerror(ep_err e);

/* ---- Fixed-point helpers */

/* sin and cos of a binary angle (2^32 = one turn), in Q2.30; error ≤ 3 LSB. */
int32_t ep_sin_q30(uint32_t angle);
int32_t ep_cos_q30(uint32_t angle);

/* The unit direction for polar angle theta and azimuth phi (binary angles), Q2.30. */
void ep_dir_q30(uint32_t theta, uint32_t phi, int32_t dir_q30[3]);

/* atan2(y, x) as a binary angle in [0, 2^32) (x, y in any common scale, |x|,|y| < 2^31),
 * by CORDIC; error ≤ 8 units (1.2e-8 rad). 0 for (0, 0). */
uint32_t ep_atan2(int32_t y, int32_t x);

/* Integer square root: floor(sqrt(x)). */
uint32_t ep_isqrt64(uint64_t x);

/* Radical inverse of i in base 2 or 3 (the Halton sequence), Q0.32 in [0, 1). */
uint32_t ep_halton_q32(uint32_t i, unsigned base);

/* ---- Images: equirectangular maps of linear radiance */
enum { EP_SPHERE = 0, EP_HEMISPHERE = 1 };

typedef struct {
    uint32_t *px;       /* w*h pixels, 3 words each (R, G, B); row 0 is the zenith. Owned by the caller. */
    size_t cap_px;      /* capacity of px, in pixels */
    uint16_t w, h;      /* size in pixels */
    int16_t scale_log2; /* radiance = px * 2^scale_log2 */
    uint8_t layout;     /* EP_SPHERE (θ in [0, π]) or EP_HEMISPHERE (θ in [0, π/2]) */
} ep_image;

/* Sets up im over the caller's pixel storage (cap_px pixels), size w x h, all zero,
 * scale_log2 = 0. EP_E_SIZE for a zero size, EP_E_RANGE beyond EP_MAX_*,
 * EP_E_SPACE when w*h > cap_px. */
ep_err ep_image_init(ep_image *im, uint32_t *px, size_t cap_px, uint16_t w, uint16_t h, uint8_t layout);

/* Rec. 709 luminance Y = 0.2126 R + 0.7152 G + 0.0722 B of one pixel,
 * weights in Q24 (3566836, 11999065, 1211315; they sum to exactly 2^24, so grey stays
 * grey and the result never exceeds the largest channel), rounded to nearest:
 * within 1 LSB + 3e-8 · (R + G + B) of the exact weights. */
uint32_t ep_luminance(const uint32_t rgb[3]);

/* The share of the whole sphere that row v of an h-row map in the given layout
 * covers, (cos θ0 − cos θ1) / 2, in Q1.31; error below 1 LSB + 1e-5 relative
 * (a product of sines, so thin rows near the poles keep their precision). */
uint32_t ep_row_share_q31(uint16_t v, uint16_t h, uint8_t layout);

/* Resamples src into dst, whose px, cap_px, w, h and layout the caller has set
 * (ep_image_init). Each destination pixel takes the solid-angle-weighted mean of the
 * source pixels it overlaps, so Σ L dω over dst equals Σ L dω over the part of src
 * that dst covers (a sphere into a hemisphere keeps θ ≤ π/2), to within rounding:
 * half an LSB per pixel and a relative 1e-5 from the row shares. Any sizes, either way. */
ep_err ep_resample(const ep_image *src, ep_image *dst);

/* ---- HEALPix (Górski et al. 2005), nested scheme, nside = 2^order
 * Twelve base faces of equal area, each split into nside x nside pixels with face
 * coordinates (x, y); the nested index is face · nside² + the bits of x and y interleaved
 * (x in the even bits), so every quad at every level is one contiguous index range. */
#ifndef EP_HPX_MAX_ORDER
#define EP_HPX_MAX_ORDER 7     /* nside up to 128: 196608 pixels */
#endif

uint32_t ep_hpx_xyf2nest(unsigned order, unsigned face, uint32_t x, uint32_t y);
void ep_hpx_nest2xyf(unsigned order, uint32_t pix, unsigned *face, uint32_t *x, uint32_t *y);

/* The pixel containing direction (theta, phi), binary angles, theta in [0, 2^31]. Agrees with
 * libchealpix's ang2pix_nest except within about 1e-8 of a pixel edge (tested). */
uint32_t ep_hpx_ang2pix(unsigned order, uint32_t theta, uint32_t phi);

/* The pixel containing unit direction d (Q2.30). */
uint32_t ep_hpx_vec2pix(unsigned order, const int32_t d_q30[3]);

/* The direction (Q2.30) of a point of face `face` at face coordinates (fx, fy), each a fraction
 * of the face's side in Q2.30 ([0, 2^30]); pixel centres, quad centres and jittered points
 * inside a quad are all such points. Also returns theta and phi (binary angles) if non-NULL. */
void ep_hpx_face_dir(unsigned face, uint32_t fx_q30, uint32_t fy_q30, int32_t d_q30[3], uint32_t *theta, uint32_t *phi);

/* The centre of a pixel (or of a quad at level `order`), as direction and angles. */
void ep_hpx_pix2vec(unsigned order, uint32_t pix, int32_t d_q30[3], uint32_t *theta, uint32_t *phi);

/* ---- Radiance .hdr (RGBE) files */
typedef struct {
    uint16_t w, h;        /* size from the resolution line */
    uint32_t exposure_q16;/* product of EXPOSURE= values, Q16.16, saturated; 65536 when absent */
    uint8_t rle_rows;     /* 1 when at least one scanline used new-style RLE */
    size_t data_offset;   /* byte offset of the first scanline */
    size_t error_offset;  /* on error: the byte offset where reading stopped */
    const char *why;      /* on error: a one-line explanation (static string); else NULL */
} ep_hdr_info;

/* Reads the header of a Radiance file from buf[0..len) into info (size, EXPOSURE)
 * without decoding pixels. Never reads past len. */
ep_err ep_hdr_peek(const uint8_t *buf, size_t len, ep_hdr_info *info);

/* Decodes a whole Radiance file from buf[0..len) into im, whose px and cap_px the
 * caller has set. Accepts #?RADIANCE and #?RGBE, FORMAT=32-bit_rle_rgbe, EXPOSURE=
 * (divided out, so im holds the scene radiance), the orientation -Y H +X W, and
 * flat, old-style-RLE and new-style-RLE scanlines, mixed freely row by row. The layout
 * (im->layout) is the header line ENVPROBE=hemisphere (the polar probe: θ over [0, π/2]) or
 * ENVPROBE=sphere, which ep_hdr_write writes; without one, a 4:1 image is a hemisphere and any
 * other the full sphere (2:1 equirectangular). Another ENVPROBE= value is EP_E_UNSUPPORTED.
 * The file is validated in full before im is written, so on any error im is
 * untouched. info (may be NULL) receives the header and, on error, where and why. */
ep_err ep_hdr_read(const uint8_t *buf, size_t len, ep_image *im, ep_hdr_info *info);

/* A byte sink: called with consecutive pieces of the output, in order. Return
 * EP_OK to go on; any other code stops the writer, which returns it. */
typedef ep_err (*ep_write_fn)(void *ctx, const uint8_t *data, size_t len);

/* Writes im as a Radiance file with new-style RLE scanlines (flat where the width
 * is outside 8..32767, as the format requires), through fn. Pieces are at most
 * 160 bytes, so no row needs to be held in memory. */
ep_err ep_hdr_write(const ep_image *im, ep_write_fn fn, void *ctx);
/* The same, with the header variables FRAME= and TIME_US= (µs) that the device serves. */
ep_err ep_hdr_write_frame(const ep_image *im, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx);

/* A sink into a caller buffer; use ep_buf_write as the ep_write_fn. */
typedef struct {
    uint8_t *buf;
    size_t cap, len; /* len grows with each write; EP_E_SPACE when it would pass cap */
} ep_buf;
ep_err ep_buf_write(void *ep_buf_ctx, const uint8_t *data, size_t len);

/* ---- Lights */
typedef struct {
    int32_t dir_q30[3]; /* unit vector towards the light, Q2.30 */
    uint32_t rgb[3];    /* power of the region, q * 2^rgb_log2 radiance·sr */
} ep_light;

enum { EP_METHOD_PHARR = 0, EP_METHOD_Q2TREE = 1, EP_METHOD_HEMIGON = 2, EP_METHOD_LIVE = 3 };

typedef struct {
    ep_light *light;    /* cap entries, owned by the caller */
    uint32_t cap;       /* capacity of light */
    uint32_t count;     /* lights in use */
    int16_t rgb_log2;   /* rgb scale of every light in this set */
    uint8_t method;     /* EP_METHOD_* that produced the set */
    uint32_t frame;     /* frame id, copied into the text forms */
    uint64_t time_us;   /* capture time, µs on the device's clock (JSON "time_us") */
} ep_lightset;

/* Merges the two lights of the smallest angle between them (ties: the lower indices) into one,
 * their powers added and their luminance-weighted mean direction, until at most n remain
 * (n ≥ 1): the total power stays as it was, to a unit of the set's scale. O(count³): for a
 * dozen lights, as below the Q2-Tree's 12 base quads. */
ep_err ep_lights_reduce(ep_lightset *ls, uint32_t n);

/* The light set as CSV (header "x,y,z,r,g,b", one light a line, '\n' endings)
 * or JSON as DESIGN.md gives it, written into buf[0..cap) with a terminating NUL.
 * *len receives the length without the NUL. Numbers carry 6 significant digits,
 * formatted from the fixed-point values without printf. EP_E_SPACE when the text
 * does not fit; buf then holds an empty string. EP_LIGHTS_CSV_BYTES(n) and
 * EP_LIGHTS_JSON_BYTES(n) bytes always hold n lights (each number is below EP_NUM_CHARS):
 * a compile-time size for a static buffer. */
#define EP_LIGHTS_CSV_BYTES(n) (13 + (size_t)(n) * (6 * (EP_NUM_CHARS - 1) + 6))   /* header, NUL; 6 numbers, 6 separators a light */
#define EP_LIGHTS_JSON_BYTES(n) (112 + (size_t)(n) * (6 * (EP_NUM_CHARS - 1) + 24)) /* frame, time, method, count, NUL; a light's */
ep_err ep_lights_csv(const ep_lightset *ls, char *buf, size_t cap, size_t *len);
ep_err ep_lights_json(const ep_lightset *ls, char *buf, size_t cap, size_t *len);

/* Formats q * 2^exp2 exactly as printf("%.6g") would (tested) into out, which must hold
 * at least EP_NUM_CHARS bytes; returns the length. exp2 saturates at ±EP_NUM_EXP2_MAX (past
 * any double, and every light's scale): the decimal exponent then has four digits at most. */
#define EP_NUM_CHARS 16
#define EP_NUM_EXP2_MAX 4000
size_t ep_format_num(char *out, int64_t q, int exp2);

/* ---- Pharr sampler (pbrt's infinite area light: luminance CDFs, Halton points) */
typedef struct {
    const ep_image *im;  /* the map that was built; must stay unchanged while sampling */
    uint32_t *cond;      /* h rows of w inclusive cumulative (Y·2^8 >> row_shift[v]) */
    uint32_t *marg;      /* h inclusive cumulative row weights (Σ_u Y·2^8 · share_v >> a common shift) */
    uint32_t *row_shift; /* h per-row shifts keeping each row's sum within 32 bits */
    uint64_t power;      /* Σ_v share_v Σ_u Y·2^8: the map's luminance power ∫ Y dω is
                            power · 4π / w · 2^(scale_log2 − 8) radiance·sr */
} ep_pharr;

/* Words of work memory ep_pharr_build needs for a w x h map: w*h + 2*h. */
#define EP_PHARR_WORK_WORDS(w, h) ((size_t)(w) * (h) + 2 * (size_t)(h))
size_t ep_pharr_work_words(uint16_t w, uint16_t h);

/* Builds the marginal and conditional CDFs of luminance × row solid angle in
 * O(w·h). work (words long) is owned by the caller and must outlive sampling.
 * EP_E_EMPTY when the map holds no light. */
ep_err ep_pharr_build(ep_pharr *p, const ep_image *im, uint32_t *work, size_t words);

/* Draws n lights (1..EP_MAX_LIGHTS, at most out->cap) from Halton (2, 3) points 0..n-1
 * (base 2 for the row, base 3 for the column),
 * the same every frame, inverted by binary search in O(n (log w + log h)). Each light
 * carries an equal share of the luminance power and the colour of its pixel;
 * out->rgb_log2 is set so the largest channel fits. */
ep_err ep_pharr_sample(const ep_pharr *p, uint32_t n, ep_lightset *out);

/* ---- Hemigon sampler (Havran et al. 2005): the hemisphere through a square
 * A bicontinuous, equal-area map of the hemisphere onto the square [−1, 1]² (the concentric
 * square-to-disc map of Shirley and Chiu, then Lambert's disc-to-hemisphere projection, as
 * Havran, Dmitriev and Seidel 2003 propose): continuous at the pole and across φ = 0, so a
 * small change of the distribution moves a sample only a little. The map's power is
 * splatted into side x side equal cells (two squares, one above the other, for a sphere: the
 * lower hemisphere mirrored in z), and the cells carry Pharr's CDFs. Temporal filtering is
 * separate (ep_filter), as the paper's two low-pass filters. */
#ifndef EP_HEMIGON_MAX_SIDE
#define EP_HEMIGON_MAX_SIDE 256 /* cells a side of each square */
#endif

typedef struct {
    uint16_t side, rows;  /* cells a side; rows: side for a hemisphere, 2·side for a sphere */
    uint64_t *cell;       /* rows·side cells of 4 sums (R, G, B, Y) of pixel power, in caller work */
    uint32_t *cond, *marg, *row_shift; /* the CDFs, as ep_pharr's, over the cells */
    uint64_t power;       /* Σ Y: ∫ Y dω = power · 4π / power_den · 2^power_log2 radiance·sr */
    uint32_t power_den;
    int16_t power_log2;
} ep_hemigon;

/* The direction (Q2.30, z ≥ 0) of point (a, b) of the square, each in [−1, 1] (Q2.30);
 * error below 4e-9 rad (tested against a float twin). The lower square negates z. */
void ep_hemigon_dir(int32_t a_q30, int32_t b_q30, int32_t d_q30[3]);

/* 32-bit words of work memory for a build with side x side cells a square:
 * 9 a cell and 2 a row of cells (side 64: 37 K words for a hemisphere, 74 K for a sphere). */
#define EP_HEMIGON_WORK_WORDS(side, layout) \
    (9 * (size_t)(side) * (side) * ((layout) == EP_SPHERE ? 2 : 1) + 2 * (size_t)(side) * ((layout) == EP_SPHERE ? 2 : 1))
size_t ep_hemigon_work_words(uint16_t side, uint8_t layout);

/* Splats every pixel of im (its power L·dω, by its centre) into the cells, then builds the
 * CDFs, in O(w·h + side²). side 2..EP_HEMIGON_MAX_SIDE; work (words long) must outlive
 * sampling. EP_E_EMPTY when the map holds no light. */
ep_err ep_hemigon_build(ep_hemigon *g, const ep_image *im, uint16_t side, uint32_t *work, size_t words);

/* Draws n lights from Halton (2, 3) points 0..n-1, the same every frame (base 2 for the row
 * of cells, base 3 for the column), inverted continuously inside a cell: each light carries an
 * equal share of the luminance power and its cell's colour. O(n (log side)). */
ep_err ep_hemigon_sample(const ep_hemigon *g, uint32_t n, ep_lightset *out);

/* ---- HEALPix maps of light */
/* A map of light on the HEALPix grid, as nested-order prefix sums: the power of any quad at
 * any level is one subtraction, since a quad is one contiguous range of nested indices (a
 * prefix array over that order serves all levels at once, where per-face 2-D summed-area
 * tables would need the quad's four corners and a mapping from nested to (x, y)).
 * Held per pixel: R, G, B and luminance power, and the first moments Y·d of luminance
 * (d the direction of the light) for energy centroids. */
typedef struct {
    unsigned order;     /* nside = 2^order */
    uint32_t npix;      /* 12 · 4^order */
    uint64_t *sum[4];   /* R, G, B, Y: npix + 1 prefix sums each, sum[c][i] = Σ_{j<i} power */
    int64_t *mom[3];    /* x, y, z: npix + 1 prefix sums of (Y >> mom_shift) · d (Q2.30) */
    unsigned mom_shift;
    uint32_t unit_mant; /* one unit of sum is unit_mant · 2^unit_log2 radiance·sr */
    int16_t unit_log2;
    uint8_t subsamples; /* each source pixel was split into subsamples² points */
    uint64_t source_sum[4]; /* Σ over the source of its integer L·dω per channel; equals sum[c][npix] */
    /* Pixels that every read of the sums leaves out (the live method's compact sources, while its
     * tree sees the map without them; none otherwise): cut_n pixels in rising order, and
     * cut_n + 1 running totals of what they hold, R, G, B, Y and then the moments as unsigned
     * (the same bits). Owned by whoever cuts them. Every build, apply and ep_hpx_map_finish sets
     * cut_n to 0; a map filled by hand must too (zero the struct first). */
    uint32_t cut_n;
    const uint32_t *cut_pix;
    const uint64_t (*cut_sum)[7];
} ep_hpx_map;

/* 64-bit words of work memory for a map at this order from sources up to src_w wide: the seven
 * prefix sums (npix + 1 each), and 12 a source column. */
#define EP_HPX_NPIX(order) ((size_t)12 << (2 * (order)))
#define EP_HPX_SUMS_WORDS(order) (7 * (EP_HPX_NPIX(order) + 1))
#define EP_HPX_MAP_WORDS(order, src_w) (EP_HPX_SUMS_WORDS(order) + 12 * (size_t)(src_w))
size_t ep_hpx_map_words(unsigned order, uint16_t src_w);

/* Maps an equirectangular image (sphere or hemisphere) onto the HEALPix grid. Each source
 * pixel's power L·dω, an integer, is split into S x S points spread evenly over the pixel
 * (S from 1 to 8, so that a HEALPix pixel receives about four points or more); each HEALPix
 * pixel its points fall in takes their share (the first also the remainder), and their mean
 * direction for the moments. So
 * the grid's integer sum equals the source's, to the unit. O(w·h·S²). work is owned by the
 * caller and holds the sums for as long as the map is used. */
ep_err ep_hpx_map_build(ep_hpx_map *m, const ep_image *src, unsigned order, uint64_t *work, size_t words);

/* A map of one source size frame after frame: the build's points cached. Each source pixel's
 * S x S points fall in a few HEALPix pixels; a tap is one of those with its count of points
 * and their mean direction, so a frame costs a few taps a source pixel instead of S² points
 * (S = 4 for the 360x90 probe at order 6: about 3 taps where there were 16 points). The
 * table holds them in order of cell, so a frame writes each prefix sum once, in order. */
typedef struct {
    uint32_t cell;      /* nested index at the table's order */
    uint32_t pixel;     /* the source pixel, v · w + u */
    int32_t d_q30[3];   /* the mean direction of its points, Q2.30 */
    uint8_t points;     /* how many of the source pixel's S² points fall in the cell */
    uint8_t last;       /* 1 on a source pixel's last tap */
} ep_hpx_tap;

typedef struct {
    const ep_hpx_tap *tap; /* every source pixel's taps, row by row */
    uint32_t count;
    unsigned order;
    uint16_t w, h;
    uint8_t layout, subsamples;
} ep_hpx_table;

/* Taps a w x h source (layout EP_SPHERE or EP_HEMISPHERE) needs at this order with points x
 * points points a source pixel (0: as many as the grid needs, as ep_hpx_map_build takes; 1:
 * each pixel whole into the HEALPix pixel of its centre, a third of the taps at 360x90 and
 * still exact in power; at most 8); 0 for a size, order or count out of range. O(w·h·S²): as
 * long as the build itself. */
size_t ep_hpx_table_taps(unsigned order, uint16_t w, uint16_t h, uint8_t layout, unsigned points);

/* Builds the table into taps[cap] (owned by the caller, read by every apply); EP_E_SPACE when
 * cap is below ep_hpx_table_taps. Once per source size and order. */
ep_err ep_hpx_table_build(ep_hpx_table *t, unsigned order, uint16_t w, uint16_t h, uint8_t layout, unsigned points, ep_hpx_tap *taps,
                          size_t cap);

/* Words of work ep_hpx_map_apply needs: the map's 7·(npix + 1) and each source pixel's power
 * (4 words); 0 for a size or order out of range. */
#define EP_HPX_APPLY_WORDS(order, w, h) (EP_HPX_SUMS_WORDS(order) + 4 * (size_t)(w) * (h))
size_t ep_hpx_apply_words(unsigned order, uint16_t w, uint16_t h);

/* ep_hpx_map_build through a table: the same map (each tap's share and moments as the build
 * gives them) in O(taps + npix), each prefix sum written once. src must have the table's size
 * and layout; work: ep_hpx_apply_words. */
ep_err ep_hpx_map_apply(ep_hpx_map *m, const ep_hpx_table *t, const ep_image *src, uint64_t *work, size_t words);

/* The last step of a build: turns per-pixel values (pixel i's in sum[c][i + 1] and
 * mom[c][i + 1], index 0 zero) into the prefix sums, in place, in O(npix). For a source that
 * fills the grid itself (a remap straight from the camera onto HEALPix). */
ep_err ep_hpx_map_finish(ep_hpx_map *m);

/* ---- Q2-Tree (Wan et al. 2005; the paper's Algorithm 1) */
typedef struct {
    int64_t prio;   /* importance, a log2 in Q16: a·log2 L − 2b·level (the constant of dω dropped) */
    uint32_t idx;   /* nested index of the quad at its level: face · 4^level + position */
    uint8_t level;  /* 0 for the 12 base quads .. the map's order */
} ep_q2node;

typedef struct {
    const ep_hpx_map *map;
    ep_q2node *node;     /* the leaves, in nested order after a build; owned by the caller */
    uint32_t cap, count; /* capacity and leaves in use */
    uint32_t lit;        /* leaves that hold light: the lights ep_q2_lights gives */
    int32_t a_q16, b_q16;/* importance p = L^a · dω^b, 0 ≤ a, b ≤ 16 (else EP_E_ARG); 0, 0: 65536 and 16384 (a = 1, b = 1/4) */
    uint32_t n;          /* the lights asked for (ep_q2_build sets it; 0: as many as the leaves) */
} ep_q2tree;

enum { EP_PLACE_CENTROID = 0, EP_PLACE_CENTRE = 1 };

/* The lights a request for n gives on a map with light everywhere: counts go 12 + 3k, and n
 * is rounded down (never more lights than asked), with 12 at the least. Where quads are dark,
 * a split gains one, two or three lights; the build stops before a split that would pass
 * this, so a tree never holds more. Below 12, ep_q2_lights merges the base quads' lights down
 * to n. */
#define EP_Q2_COUNT(n) ((n) <= 12 ? 12u : 12u + ((uint32_t)(n) - 12) / 3 * 3)
uint32_t ep_q2_count(uint32_t n);

/* Node entries a build of n lights needs: ep_q2_count(n) where the map has light everywhere;
 * where it has dark quads (a hemisphere probe's south, black regions), those are leaves too but
 * cost no light, so more: this allows three dark leaves for every lit one. */
#define EP_Q2_NODES(n) (4 * EP_Q2_COUNT(n) + 12)
uint32_t ep_q2_nodes(uint32_t n);

/* Builds the tree over m: from the 12 base quads, splits the leaf of highest importance into
 * its four children until ep_q2_count(n) leaves hold light, or the next split would pass that
 * (dark leaves do not count, and are never split: a split gains one to three lights); a leaf at the map's order is never split (so a request beyond 12 · 4^order
 * stops there). Ties go to the lower level, then the lower index, so the result is one and the
 * same everywhere. O(n log n) with a heap in nodes (cap entries, at least ep_q2_count(n);
 * EP_E_SPACE, with a whole tree of fewer lights, where dark leaves need more: ep_q2_nodes).
 * a_q16 and b_q16 must be set (or 0 for the defaults) before the call. EP_E_EMPTY when the
 * map holds no light (as for Pharr). */
ep_err ep_q2_build(ep_q2tree *t, const ep_hpx_map *m, uint32_t n, ep_q2node *nodes, uint32_t cap);

/* One light per leaf that holds light (luminance), in the leaves' order, so t->lit of them (a
 * hemisphere probe's dark southern quads give none; out->cap must hold t->lit), merged down to
 * t->n where that is below them (a request below 12): rgb the quad's integrated
 * power; the direction its energy centroid (the normalised first moment), or its centre moved
 * by a deterministic jitter of up to 1/16 of the quad's side. */
ep_err ep_q2_lights(const ep_q2tree *t, uint8_t placement, ep_lightset *out);

/* ---- An automatic light count: no more lights than the scene needs
 * The tree grows split by split in Algorithm 1's order; after each split the lights'
 * irradiance on a fixed set of Fibonacci normals is updated (one light out, four in), and the
 * first count whose estimated diffuse error (DESIGN.md's relative RMS, on its own 1024
 * Fibonacci normals) is at most 97% of the tolerance is kept. The truth is the map at its full
 * order, each pixel as a point light at its energy centroid; on the six maps this estimate
 * came within 2.3% of DESIGN.md's metric (whose truth is the source map reduced to 256 wide),
 * which the 3% margin covers (the tests hold the estimate to 3% of the metric, and the result
 * to the tolerance). */
#ifndef EP_AUTO_NORMALS
#define EP_AUTO_NORMALS 1024 /* DESIGN.md's own normal set; at most 1024 (the error sum's headroom) */
#endif

typedef struct {
    int32_t normal[EP_AUTO_NORMALS][3]; /* Q2.30 */
    int64_t truth[EP_AUTO_NORMALS], est[EP_AUTO_NORMALS];
    uint32_t error_ppm;  /* the estimated diffuse error of the result, parts per million */
    uint8_t met;         /* 1 when the tolerance was met, 0 when the limit came first */
} ep_q2auto;

/* Like ep_q2_build, but with the fewest leaves (at most cap, at most 12 · 4^order, and lights
 * at most ep_q2_count(max)) whose estimated diffuse error for this placement is at most 97% of
 * tolerance_ppm. a->error_ppm
 * and a->met (the tolerance itself was met) report the outcome. a is caller-owned work (28 bytes a normal: 28 KB at 1024). */
ep_err ep_q2_build_auto(ep_q2tree *t, const ep_hpx_map *m, uint32_t tolerance_ppm, uint32_t max, uint8_t placement,
                        ep_q2node *nodes, uint32_t cap, ep_q2auto *a);

/* ---- Q2-Tree for live sequences: updated in place from frame to frame
 * Importance falls from a quad to its children (L and dω both shrink), so the tree Algorithm
 * 1 builds is exactly the set of the most important splittable quads. An update therefore
 * re-evaluates every node on the new map, then swaps: it splits the most important leaf and
 * merges the least important interior node whose children are all leaves, while the leaf
 * comes first. With hysteresis 0 the result is the tree a rebuild would give (tested on
 * sequences); a hysteresis h (Q16 log2 units: 65536 is a factor of 2 in importance) swaps
 * only when the leaf beats the interior node by more than h, so small changes leave the
 * structure alone. */
typedef struct {
    int64_t prio, split_prio;    /* importance on this map, and when it was split (absolute: + unit_prio) */
    uint32_t idx, parent, child; /* pool indices; a split node's four children are child..child+3 */
    uint8_t level, state;        /* state: 0 free, 1 leaf, 2 interior */
} ep_q2dnode;

typedef struct {
    ep_q2node key;  /* the node's importance, index and level, ordered as the build orders them */
    uint32_t pool;  /* its slot in the pool */
} ep_q2hent;

typedef struct {
    const ep_hpx_map *map;
    ep_q2dnode *pool;     /* cap nodes, owned by the caller */
    ep_q2hent *leafheap, *mergeheap; /* cap entries each, owned by the caller */
    uint32_t cap, used, free_block, nleaf, nlit, nheap_leaf, nheap_merge;
    int32_t a_q16, b_q16; /* importance exponents, 0 ≤ a, b ≤ 16 (else EP_E_ARG; 0, 0: a = 1, b = 1/4) */
    int64_t hysteresis;   /* Q16 log2 units; 0 reproduces a rebuild */
    uint32_t slack;       /* lit leaves beyond ep_q2_count(n) the tree may keep, and never more (0: at most the
                             count, as a rebuild): within it, splits take lights only from quads whose importance
                             fell by more than the hysteresis, so a local change moves no light elsewhere */
    uint32_t splits, merges; /* done by the last update */
    int64_t unit_prio;    /* what the map's unit adds to an importance: maps differ in scale */
} ep_q2dyn;

/* Node pool entries a tree of up to n lights needs: every leaf (dark ones too, as
 * ep_q2_nodes allows) and every interior node. */
#define EP_Q2DYN_NODES(n) (EP_Q2_NODES(n) + EP_Q2_NODES(n) / 3 + 12)
uint32_t ep_q2dyn_nodes(uint32_t n);

/* Sets up an empty tree over caller memory: pool and both heaps of cap entries. */
ep_err ep_q2dyn_init(ep_q2dyn *d, ep_q2dnode *pool, ep_q2hent *leafheap, ep_q2hent *mergeheap, uint32_t cap);

/* Brings the tree to at most ep_q2_count(n) lit leaves (and the slack) on map m (which may
 * change between calls, at the same order), as ep_q2_build would; with hysteresis, where the
 * best leaf's split would pass the count, the best one whose split does not is split instead.
 * The first call builds it from the 12 base quads. O(n) to re-evaluate, plus O(log n) for each
 * split or merge. EP_E_SPACE when the pool ran out (dark quads need more: ep_q2dyn_nodes), the
 * tree then whole with fewer lights. */
ep_err ep_q2dyn_update(ep_q2dyn *d, const ep_hpx_map *m, uint32_t n);

/* The leaves in nested order, as an ep_q2tree for ep_q2_lights and ep_q2_write. */
ep_err ep_q2dyn_tree(const ep_q2dyn *d, ep_q2tree *t, ep_q2node *nodes, uint32_t cap);

/* ---- Temporal filters
 * Hemigon's two low-pass filters (Havran et al. 2005), over a history of a few frames kept in
 * the filter itself: sample i of a frame is sample i of the last (the same quasi-random point),
 * so filter 2 replaces each sample's direction by the weighted mean of its last positions, and
 * filter 1 scales all lights so their total luminance is the weighted mean of the last totals
 * (it suppresses flicker such as fluorescent tubes). Weights: the newest frame 1, each older one
 * the decay times the next newer's. Then lights below a horizon are dropped, and lights closer
 * than an angle are merged. These filters lag behind abrupt changes (the paper's finding; the
 * tests show it). */
#ifndef EP_FILTER_MAX_LIGHTS
#define EP_FILTER_MAX_LIGHTS 1024 /* lights a filter or a smoother follows */
#endif
#ifndef EP_FILTER_MAX_HISTORY
#define EP_FILTER_MAX_HISTORY 8   /* frames a filter remembers */
#endif

typedef struct {
    uint8_t history;           /* frames the filters span, 1..EP_FILTER_MAX_HISTORY (default 4) */
    uint32_t energy_decay_q16; /* filter 1: an older frame's weight against the next newer's, Q16, 0..65536 (0.75); 0 off */
    uint32_t motion_decay_q16; /* filter 2: the same for sample directions (0.75); 0 off */
    int32_t horizon_z_q30;     /* lights whose z is below this (the sine of an elevation) are dropped; −2^30 keeps all (default) */
    uint32_t cluster_angle;    /* lights closer than this binary angle merge, power added, at their luminance-weighted
                                  mean direction; at most 90°, 0 off (default 1°) */
} ep_filter_cfg;

typedef struct {
    ep_filter_cfg cfg;
    uint32_t n;                /* samples a frame; another count starts the history afresh */
    uint8_t frames, head;      /* frames held, and the newest one's slot */
    int32_t dir[EP_FILTER_MAX_HISTORY][EP_FILTER_MAX_LIGHTS][3]; /* each frame's raw directions, Q2.30 */
    uint32_t energy_mant[EP_FILTER_MAX_HISTORY];  /* each frame's total luminance, mant · 2^log2 radiance·sr */
    int16_t energy_log2[EP_FILTER_MAX_HISTORY];
    int64_t acc[EP_FILTER_MAX_LIGHTS][3]; /* clustering work */
} ep_filter;

void ep_filter_defaults(ep_filter_cfg *c);
/* EP_E_ARG for a value outside its range. */
ep_err ep_filter_init(ep_filter *f, const ep_filter_cfg *c);
/* Filters this frame's samples in place (in sample order, as ep_pharr_sample and
 * ep_hemigon_sample give them); ls->count may fall (elimination, clustering). O(n · history),
 * plus O(n · groups) for clustering. EP_E_RANGE beyond EP_FILTER_MAX_LIGHTS samples. */
ep_err ep_filter_apply(ep_filter *f, ep_lightset *ls);

/* Smoothing a live Q2-Tree's lights: a light is its leaf, which lasts while the tree keeps that
 * split. Each pixel is taken to carry an independent relative noise (HDR fusion takes each
 * pixel from its best exposure, so the relative noise is about the same everywhere), so a leaf's
 * power has the relative noise σ = noise · √(Σ p²) / Σ p over its pixels, and its centroid moves
 * by about σ times the angular spread of its light (from its moments). A light whose leaf was
 * there last frame and whose power and direction changed by at most calm σ becomes keep · last
 * output + (1 − keep) · new: noise is damped. One that changed by real σ or more is taken as it
 * is, so real changes pass at once; in between, the new value's weight rises linearly. */
typedef struct {
    uint32_t keep_q16;     /* weight of the last output, Q16, below 65536 (default 15/16); 0 off */
    uint32_t noise_q16;    /* relative noise of one probe pixel, Q16 (default 0.01) */
    uint32_t calm_q8;      /* changes up to this many σ (Q8) are noise: smoothed with keep (default 2) */
    uint32_t real_q8;      /* changes from this many σ (Q8) are real: taken as they are (default 4), above calm */
} ep_smooth_cfg;

typedef struct {
    ep_smooth_cfg cfg;
    uint32_t n;                          /* lights of the last output */
    uint32_t key[EP_FILTER_MAX_LIGHTS];  /* each one's leaf: its first pixel at the map's order */
    uint8_t level[EP_FILTER_MAX_LIGHTS];
    int32_t dir[EP_FILTER_MAX_LIGHTS][3];
    uint32_t rgb[EP_FILTER_MAX_LIGHTS][3];
    int16_t rgb_log2;
    uint32_t kept, reset;                /* the last frame's smoothed lights, and those taken as they were */
} ep_smooth;

void ep_smooth_defaults(ep_smooth_cfg *c);
ep_err ep_smooth_init(ep_smooth *s, const ep_smooth_cfg *c);
/* Smooths ls, the lights ep_q2_lights gave for t, in place: O(n), plus one pass over the pixels
 * of the leaves that were there last frame (their noise). A smoothed light's power is partly
 * last frame's, so the set's power follows the frame's within the noise it damps. */
ep_err ep_smooth_apply(ep_smooth *s, const ep_q2tree *t, ep_lightset *ls);

/* ---- The live method (EP_METHOD_LIVE), the default for sequences: a Q2-Tree updated in
 * place (ep_q2dyn) with split/merge hysteresis, a light at each leaf's energy centroid,
 * per-light smoothing that takes real changes at once (ep_smooth), and compact sources apart:
 * the light a bright source adds to a pixel leaves the tree, which keeps what the pixel held
 * before, so a source that moves leaves the tree as it was; a source's pixels in one quad (a
 * pixel, 2 x 2, ... up to 15°) are one light, which moves with it. n is a cap on the whole set,
 * every frame. On the first frame the sources take their share of n as of their share of the
 * power (at most n/2, and n − 12, and two lights a source pixel, for a rim that grows), with n/32
 * more (one at least) kept idle; the tree holds the rest. A source that comes on later takes a
 * light for each of its quads from the idle ones, so the tree does not move for it (it is not
 * given its power share: that would take lights from the tree); where those run out the tree
 * merges its least important quads; where the sources want less for EP_LIVE_RESERVE_FRAMES
 * frames, the tree gets the lights back. Below 12 the base quads' lights are merged down to n (ep_lights_reduce). At
 * n = 64 it passes every stability scenario of tests/stability.c, where Pharr, Hemigon and the
 * paper's Q2-Tree each fail one. */
typedef struct {
    int64_t hysteresis;    /* ep_q2dyn's, Q16 log2 units (default 1: a factor of 2 in importance) */
    uint32_t slack_q16;    /* the share of the tree's lights kept free for local changes, Q16 (default 0: with sources
                              apart, no scenario needed it, and every light of the cap serves the picture) */
    uint32_t source_k;     /* compact sources: a pixel brighter than source_k times the mean starts one (0: none; default 64) */
    uint32_t source_rim;   /* ... and near it, pixels brighter than 1 + source_rim times what they were join it (0..255; default 3) */
    ep_smooth_cfg smooth;
} ep_live_cfg;

#ifndef EP_LIVE_MAX_SOURCE
#define EP_LIVE_MAX_SOURCE 256 /* pixels of compact sources a frame */
#endif
#ifndef EP_LIVE_MAX_GROUPS
#define EP_LIVE_MAX_GROUPS 64  /* source lights a frame at most: one for each quad that holds source pixels */
#endif
#ifndef EP_LIVE_RESERVE_FRAMES
#define EP_LIVE_RESERVE_FRAMES 16 /* frames with fewer source lights before their reserve goes back to the tree */
#endif
#ifndef EP_LIVE_FILL_LEVEL
#define EP_LIVE_FILL_LEVEL 3   /* the coarsest level of the quads whose colour is remembered: 768 of them, 7° */
#endif
#if EP_LIVE_FILL_LEVEL < 1 || EP_LIVE_FILL_LEVEL > EP_HPX_MAX_ORDER
#error "EP_LIVE_FILL_LEVEL is 1 to EP_HPX_MAX_ORDER"
#endif

typedef struct {
    ep_live_cfg cfg;
    ep_q2dyn tree;
    ep_smooth smooth;
    ep_q2node *nodes;  /* cap entries for the leaves, owned by the caller */
    uint32_t cap;
    ep_q2tree view;    /* the last update's leaves */
    uint32_t nsrc;     /* the last update's source pixels: index, power, the share that is their light, and its moments */
    uint32_t src_pix[EP_LIVE_MAX_SOURCE];
    uint64_t src_y[EP_LIVE_MAX_SOURCE];
    uint64_t src_sum[EP_LIVE_MAX_SOURCE][4];
    int64_t src_mom[EP_LIVE_MAX_SOURCE][3];
    uint64_t src_cut[EP_LIVE_MAX_SOURCE + 1][7]; /* ... and their running totals, the map's cut (ep_hpx_map) */
    uint32_t ngrp;     /* ... and their lights: each one's first pixel, power, moments and relative noise (Q16) */
    uint32_t grp_pix[EP_LIVE_MAX_GROUPS];
    uint64_t grp_sum[EP_LIVE_MAX_GROUPS][4];
    int64_t grp_mom[EP_LIVE_MAX_GROUPS][3];
    uint32_t grp_noise_q16[EP_LIVE_MAX_GROUPS];
    uint8_t grp_level[EP_LIVE_MAX_GROUPS]; /* ... and the level of its quad */
    uint32_t src_lights, reserve, reserve_calm, reserve_n; /* the sources' lights, with the idle ones their share of n,
                                                              frames they have wanted less, and for which n */
    uint32_t *px_mem;  /* each pixel's remembered luminance, owned by the caller (ep_live_memory) */
    uint32_t px_cap;
    uint64_t mem[12u << (2 * EP_LIVE_FILL_LEVEL)][4]; /* each 8 x 8 quad's remembered power, for the colour of its background */
    uint8_t mem_ok[12u << (2 * EP_LIVE_FILL_LEVEL)];
    uint8_t marked[12u << (2 * EP_LIVE_FILL_LEVEL - 2)]; /* each quad a level up: is a source near? */
    unsigned src_order;  /* the map order the memory is for, plus 1 (0: none) */
    uint32_t src_unit_mant; /* ... and the unit its values are in */
    int16_t src_unit_log2;
    uint64_t src_mean;   /* the mean pixel that K multiplies */
} ep_live;

void ep_live_defaults(ep_live_cfg *c);
/* The light set's capacity an update for n needs (n, and 12 below 12: the base quads before
 * they are merged), and the pool entries it needs (a swap splits before it merges: three
 * leaves more for a moment). */
#define EP_LIVE_LIGHTS(n) ((n) < 12 ? 12u : (uint32_t)(n))
#define EP_LIVE_NODES(n) EP_Q2DYN_NODES(EP_LIVE_LIGHTS(n) + 3)
uint32_t ep_live_lights(uint32_t n, const ep_live_cfg *c);
uint32_t ep_live_nodes(uint32_t n, const ep_live_cfg *c);
/* The largest n the live method serves: the smoother's EP_FILTER_MAX_LIGHTS; ep_live_update
 * refuses more with EP_E_RANGE. */
uint32_t ep_live_max_n(const ep_live_cfg *c);
/* pool, both heaps and nodes: cap entries each, at least ep_live_nodes(n). */
ep_err ep_live_init(ep_live *lv, ep_q2dnode *pool, ep_q2hent *leafheap, ep_q2hent *mergeheap, ep_q2node *nodes, uint32_t cap,
                    const ep_live_cfg *cfg);
/* Compact sources need a word of memory a pixel: npix at the map's order (12 · 4^order). Without
 * it, or with source_k 0, there are none. */
ep_err ep_live_memory(ep_live *lv, uint32_t *px, uint32_t npix);
/* This frame's lights on map m: at most n of them (and fewer only where the tree's counts of
 * 12 + 3k, dark quads or the sources' reserve leave some unused). With compact sources, m's
 * cut holds them while the tree is updated on what remains (every read of its sums leaves them
 * out; the sums themselves are never written), and is cleared before the call returns. */
ep_err ep_live_update(ep_live *lv, ep_hpx_map *m, uint32_t n, ep_lightset *out);

/* ---- The compact tree, to send over the network
 * Little-endian, version 1:
 *   0  "EPQ2"        magic
 *   4  u8 version    1
 *   5  u8 order      nside = 2^order
 *   6  u8 base       0: the 12 base quads in HEALPix face order 0..11
 *   7  u8 mom_shift  of the map the tree was built on
 *   8  u32 unit_mant, 12 i16 unit_log2: one unit of power is unit_mant · 2^unit_log2 radiance·sr
 *  14  u8 value_shift: every stored value is the map's >> value_shift (so the largest fits 32 bits)
 *  15  u8 0
 *  16  u32 leaves, 20 u32 nodes
 *  24  structure: one bit a node in pre-order (1: split into four, 0: a leaf), LSB first
 *      then for each leaf in pre-order: R, G, B, Y (>> value_shift) as unsigned LEB128
 *      varints, and the moments x, y, z (as the map holds them) as zigzag LEB128 varints.
 * An interior node's values are the sums of its children's. Version 2, which the device
 * serves, is version 1 with 24 u32 frame and 28 u64 time_us (µs) before the structure at 36. */
typedef struct {
    uint32_t idx;     /* nested index at its level */
    uint8_t level;
    uint64_t sum[4];  /* R, G, B, Y, in units of 2^value_shift map units */
    int64_t mom[3];   /* first moments, as in the map */
} ep_q2leaf;

typedef struct {
    unsigned order;
    uint8_t mom_shift, value_shift;
    uint32_t unit_mant;
    int16_t unit_log2;
    ep_q2leaf *leaf;     /* cap entries, owned by the caller */
    uint32_t cap, count; /* capacity and leaves in use (nested order) */
    uint32_t frame;      /* version 2: the frame id and capture time; 0 in version 1 */
    uint64_t time_us;
} ep_q2compact;

/* Writes the compact form of a built tree through fn (pieces of at most 160 bytes). */
ep_err ep_q2_write(const ep_q2tree *t, ep_write_fn fn, void *ctx);
/* The same as version 2, with the frame id and capture time. */
ep_err ep_q2_write_frame(const ep_q2tree *t, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx);

/* Parses a compact tree from buf[0..len) into out (leaf and cap set by the caller); never
 * reads past len. EP_E_SIGNATURE (magic), EP_E_UNSUPPORTED (version or base), EP_E_RANGE
 * (order or counts beyond the limits), EP_E_SPACE (more leaves than cap), EP_E_TRUNCATED,
 * EP_E_FORMAT (structure bits that do not make a tree of the stated size, a split below
 * the finest level, an overlong varint, or bytes after the end). */
ep_err ep_q2_parse(const uint8_t *buf, size_t len, ep_q2compact *out);

/* The lights of a parsed tree, exactly as ep_q2_lights gives them from the map. */
ep_err ep_q2c_lights(const ep_q2compact *c, uint8_t placement, ep_lightset *out);
/* A compact tree (parsed, or merged by ep_q2_merge) written again as version 2. */
ep_err ep_q2c_write_frame(const ep_q2compact *c, uint32_t frame, uint64_t time_us, ep_write_fn fn, void *ctx);

/* ---- Several cameras (the paper's section 4)
 * Q2-Trees: the paper's Algorithm 2. The k trees (compact forms, from ep_q2_parse) are
 * traversed in parallel into their union, each node holding the weighted sum of the cameras
 * that have it (as a leaf or an interior node); normalised top down, a child gets
 * L_i' = L_i · L_P / Σ L_siblings, which shares a camera's power where its tree stopped above
 * the node; importances are evaluated as Algorithm 1 does (a = 1, b = 1/4); then the least
 * important interior node whose children are all leaves is cut, repeatedly, while
 * ep_q2_count(n) lights remain. O(m log m) for m nodes in the union.
 * When it is exact: with equal orders, the result is the tree ep_q2_build gives on the
 * weighted per-pixel mean of the cameras' maps, with the same sums (up to each tree's rounding
 * of its values), provided every node of that tree is a node of every camera's tree:
 * the cameras' trees must be deep enough wherever the mean's tree splits. Sufficient, and
 * what info->exact checks on the result: every node of the result is in every weighted
 * camera's tree (so its sums are exact), and every interior node of the result outranks its
 * every splittable leaf (so Algorithm 1 on the mean would split exactly these); it holds if
 * and only if the condition does. A complete tree (every pixel a leaf) always meets it; on 18
 * real maps, trees of 4x the merge's lights met it wherever the cameras saw nearly the same
 * distant light (tests/merge.c). */
#ifndef EP_MAX_CAMERAS
#define EP_MAX_CAMERAS 8 /* cameras one merge takes; at most 32 */
#endif

typedef struct {
    uint64_t sum[4];   /* R, G, B, Y in the merge's common unit: summed, then normalised */
    int64_t mom[3];    /* first moments Σ Y·d, likewise */
    int64_t prio;      /* importance, as ep_q2node's */
    uint32_t idx, parent, end; /* nested index; parent node; end: the node after this one's subtree (pre-order) */
    uint32_t cams;     /* bit j: camera j's tree has this node */
    uint8_t level, state;
} ep_q2mnode;

typedef struct {
    uint8_t exact;          /* 1: the result is ep_q2_build's on the weighted mean of the maps (see above) */
    uint32_t union_nodes, union_leaves; /* the union of the trees, before the cuts */
    uint32_t cuts;          /* interior nodes cut to reach the count */
    uint32_t partial;       /* nodes of the result some weighted camera lacks: their sums were shared out */
} ep_q2merge_info;

/* Node entries (and heap entries) a merge of these trees needs: the sum of their nodes; at
 * compile time, for static arrays, EP_Q2_MERGE_NODES(k, leaves) for k trees of up to that many
 * leaves each (12 + 3s leaves come with 12 + 4s nodes). */
uint32_t ep_q2_merge_nodes(const ep_q2compact *const *in, unsigned k);
#define EP_Q2_MERGE_NODES(k, leaves) ((k) * (12u + 4u * (((leaves) - 12u) / 3u)))

/* Merges k ≤ EP_MAX_CAMERAS compact trees with weights (any scale; 0 leaves a camera out, at
 * least one must not be 0) into out (leaf and cap set by the caller: at least
 * ep_q2_nodes(n) entries), whose lights ep_q2c_lights gives: at most ep_q2_count(n) of them, as a build
 * of n. node and heap: cap entries each, at least ep_q2_merge_nodes. The result's unit is
 * common (unit_mant 2^31, a unit_log2 of its own). EP_E_FORMAT when a tree's leaves do not tile
 * the sphere in nested order; EP_E_EMPTY when no weighted camera holds light. */
ep_err ep_q2_merge(const ep_q2compact *const *in, const uint32_t *weight, unsigned k, uint32_t n,
                   ep_q2mnode *node, ep_q2hent *heap, uint32_t cap, ep_q2compact *out, ep_q2merge_info *info);

/* PDF samples (Pharr, Hemigon): the cameras' light sets, each of the same count and method
 * from the same quasi-random sequence, so that sample i corresponds across cameras; sample i
 * of out is their weighted mean: direction normalised on the sphere (the first weighted
 * camera's where they cancel), colour and power linear. The probes must share the world's
 * azimuth, as each device's calibration rotation makes them. O(k · count). EP_E_ARG for
 * sets that differ in count or method. */
ep_err ep_lights_merge(const ep_lightset *const *in, const uint32_t *weight, unsigned k, ep_lightset *out);


/* ---- Capture: a fisheye lens, its remap table, and HDR fusion at remap
 * The camera looks up (+Z). Image coordinates follow OpenCV: x right, y down, the centre
 * of pixel (i, j) at (i, j). A world direction at polar angle θ and azimuth φ lands at
 * radius ρ(θ) from the principal point, at image angle φ − rot:
 *   (x, y) = (cx + ρ cos(φ − rot), cy + ρ sin(φ − rot)).
 * Lens models, ρ in pixels:
 *   equidistant      ρ = f θ
 *   equisolid        ρ = 2 f sin(θ / 2)
 *   kannala-brandt   ρ = f θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)   (OpenCV's fisheye model, fx = fy)
 *   ocam             the ray of radius ρ is (ρ, −F(ρ)) with F(ρ) = a0 + a1 ρ + ... + a4 ρ⁴
 *                    (Scaramuzza's OCamCalib; a0 < 0), so θ = atan2(ρ, −F(ρ)), inverted numerically. */
#ifndef EP_MAX_FRAMES
#define EP_MAX_FRAMES 8        /* exposures in one burst */
#endif
#ifndef EP_MAX_PROBE_PX
#define EP_MAX_PROBE_PX 65536  /* probe pixels (360 x 180 at most for 1° pixels); indexes fit 16 bits */
#endif
#define EP_RESPONSE_MAX 1024   /* response table entries: 10-bit sensors */

enum { EP_LENS_EQUIDISTANT = 0, EP_LENS_EQUISOLID, EP_LENS_KB, EP_LENS_OCAM };

typedef struct {
    uint8_t model;           /* EP_LENS_* */
    uint16_t w, h;           /* sensor size in pixels */
    int32_t cx_q16, cy_q16;  /* principal point, pixels, Q16.16 */
    int32_t f_q16;           /* focal length, pixels per radian, Q16.16 (not ocam) */
    int32_t k_q24[4];        /* kannala-brandt k1..k4, Q8.24 */
    int32_t ocam_q16[5];     /* ocam a0..a4 with ρ counted in units of 256 pixels (a_i · 256^i), Q16.16 */
    uint32_t fov;            /* full field of view, binary angle; directions beyond fov/2 are not seen */
    uint32_t rot;            /* azimuth rotation (binary angle): the world azimuth of image +x */
    uint32_t scale_q16;      /* photometric scale: probe radiance = scale · fused sensor value, */
    int16_t scale_log2;      /* scale = scale_q16 / 2^16 · 2^scale_log2, scale_q16 in [2^16, 2^17) */
    int32_t vig_q24[2];      /* vignetting: the sensor sees L (1 + v1 r² + v2 r⁴), r = ρ / ρ(90°); divided out */
} ep_lens;

/* A calibration: the lens, and the camera's response table (code value to linear). */
typedef struct {
    ep_lens lens;
    uint8_t bits;                      /* code values 0 .. 2^bits − 1 (8 or 10; the default is 8, linear) */
    uint16_t response[EP_RESPONSE_MAX];/* g(z): linear exposure of code z, Q0.16 of full scale, non-decreasing */
} ep_calib;

/* Reads a calibration text from buf[0..len): one "key values..." a line, '#' comments:
 *   model equidistant|equisolid|kannala-brandt|ocam     size W H       centre CX CY
 *   focal F        kb K1 K2 K3 K4      ocam A0 A1 A2 A3 A4 (OCamCalib's pixel units)
 *   fov DEGREES    rotation DEGREES    scale S          vignetting V1 V2
 *   bits B         response G0 G1 ... (2^B values in [0, 1], over as many lines as needed)
 * Keys missing keep the defaults of ep_calib_default. Lens and response may be in one file
 * or two (parse the second into the same ep_calib with keep = 1). Never reads past len;
 * on error *line gets the 1-based line and *why a reason. */
ep_err ep_calib_parse(ep_calib *c, const char *buf, size_t len, int keep, unsigned *line, const char **why);

/* Defaults: equidistant, 640 x 480, centred, 185° within the height, rotation 0, scale 1,
 * no vignetting, an 8-bit linear response. */
void ep_calib_default(ep_calib *c);

/* The remap table: for every probe pixel one bilinear tap at its centre (taps = 1), or 4 or 16
 * at the centres of a 2 x 2 or 4 x 4 split of it (the pixel's footprint, a 1° probe pixel
 * covering about 2.6 x 0.1..4 sensor pixels, is sampled instead of its centre alone; 16 taps
 * catch the energy of a sun about one sensor pixel wide), each tap being
 * four sensor pixels. Sorted by the tap's top row, so frames can stream in line by line
 * (ep_fuse_rows). An entry packs (probe index, x, fx, fy) into 32 bits; fx, fy are the
 * bilinear fractions in frac_bits bits (what the index and x leave of the word, at most 8).
 * taps = EP_TAPS_NEAREST instead stores, in probe order, the one sensor pixel nearest each probe
 * pixel's centre (y << 16 | x): the fast path of ep_fuse_burst, a point sample that aliases
 * fine texture and small suns more than the taps do. taps = EP_TAPS_AREA adds, for every sensor
 * pixel below the horizon, the probe pixels its footprint (a pixel wide radially and around the
 * centre: near the zenith, many probe columns) overlaps, each with its share of that probe
 * pixel's solid angle, balanced at build time so that every sensor pixel's shares add up to its
 * own solid angle and every probe pixel's to its own: ep_fuse_burst fuses each sensor pixel
 * once and adds it by these shares, so a probe pixel is the mean radiance over its area, a
 * uniform scene stays uniform and a small source keeps its energy L·Ω at any angle from the
 * zenith (the nearest pixel where no sensor pixel falls). The probe must have fewer than 65536
 * pixels, and an area table at most EP_AREA_MAX_ROWS rows. */
typedef struct {
    uint32_t *entry;      /* count entries, sorted by tap row */
    uint32_t *row_start;  /* sensor h + 1: the entries of tap row y are [row_start[y], row_start[y+1]) */
    uint32_t *row_gain_q16; /* per probe row: photometric scale over vignetting, Q16.16 */
    uint16_t pw, ph;      /* probe size (hemisphere layout) */
    uint16_t sw, sh;      /* sensor size */
    uint8_t idx_bits, x_bits, frac_bits;
    uint8_t taps;         /* 1, 4 or 16 a probe pixel, EP_TAPS_NEAREST or EP_TAPS_AREA */
    uint32_t count;       /* entries: taps on the sensor */
    uint32_t unseen;      /* probe pixels outside the field of view or the sensor: left at zero */
    uint32_t *area_idx;   /* EP_TAPS_AREA: per sensor row y, from its first pixel x0, each sensor pixel's shares,
                             p << 16 | last << 15 | w: probe pixel p takes w / 2^15 of its value from it
                             (last: the pixel's last share); row y's are [row_start[y], row_start[y+1]) */
    uint32_t *row_span;   /* EP_TAPS_AREA: sh words, x0 | x1 << 16: the pixels [x0, x1) of row y share */
    uint32_t *area_w;     /* EP_TAPS_AREA: per probe pixel, 1 where sensor pixels share into it (0: entry[p], the nearest) */
} ep_remap;

#define EP_TAPS_NEAREST 0        /* taps: the nearest sensor pixel of each probe pixel's centre, the fast path */
#define EP_TAPS_AREA 2           /* taps: every sensor pixel shared among the probe pixels its footprint overlaps (a box filter) */
#define EP_AREA_MAX_ROWS 720     /* probe rows of an area table (an eighth of a degree): its build keeps ρ at each row edge */
#define EP_REMAP_UNSEEN 0xFFFFFFFFu /* a nearest entry off the sensor, or a sensor pixel no probe pixel takes */

/* 32-bit words of work memory for a pw x ph probe from this lens's sensor; 0 for sizes out of
 * range. An EP_TAPS_AREA table holds a word a share (about 2 a sensor pixel below the horizon,
 * 2.1 for the default lens on 640x480 into 360x90) and twice that while it is built: counting
 * them walks the sensor once. For every other table the size follows from the sizes alone:
 * EP_REMAP_WORDS (sh: the sensor's height), a compile-time size for a static buffer. */
#define EP_REMAP_WORDS(pw, ph, sh, taps) /* 0 for EP_TAPS_AREA, whose size follows the lens (ep_remap_words) */ \
    ((taps) == EP_TAPS_AREA ? 0 : (size_t)((taps) == EP_TAPS_NEAREST ? 1 : (taps)) * (pw) * (ph) + (size_t)(sh) + 1 + (size_t)(ph))
size_t ep_remap_words(const ep_lens *lens, uint16_t pw, uint16_t ph, uint8_t taps);

/* Builds the table once per calibration, in O(taps·pw·ph + sh) (an area table: O(sensor
 * pixels · AREA_ROUNDS), the balancing). */
ep_err ep_remap_build(ep_remap *r, const ep_lens *lens, uint16_t pw, uint16_t ph, uint8_t taps, uint32_t *work, size_t words);

/* Where the lens puts direction (θ, φ): *x, *y in pixels Q16.16; 0 when outside the fov. */
int ep_lens_project(const ep_lens *lens, uint32_t theta, uint32_t phi, int32_t *x_q16, int32_t *y_q16);

/* Sensor pixel formats. */
enum {
    EP_PIX_RGB888 = 0, /* 3 bytes: R, G, B */
    EP_PIX_YUYV,       /* 4 bytes for 2 pixels: Y0 U Y1 V (BT.601 full range, as UVC webcams) */
    EP_PIX_UYVY,       /* 4 bytes for 2 pixels: U Y0 V Y1 (the N900) */
    EP_PIX_RGB565,     /* 2 bytes little-endian: R 5, G 6, B 5 bits (microcontroller sensors) */
    EP_PIX_RGB16       /* 6 bytes: R, G, B as little-endian u16 holding `bits` bits (10-bit sensors) */
};

/* Fusion state. E = Σ_k w(z_k) g(z_k) / t_k / Σ_k w(z_k), per channel, where z_k is the code
 * value at the probe pixel in frame k and w a hat weight (zero in the top 1/32 of codes and
 * below 1/256 of full-scale exposure). Frame by frame, the weight comes from the largest code
 * of the four taps (a tap near saturation spoils the interpolation) and the sums accumulate in
 * the probe image itself and in 3 bytes per probe pixel, so frames may arrive in any order,
 * whole or line by line, and the burst never needs to sit in RAM. */
typedef struct {
    const ep_remap *map;
    ep_image *probe;          /* the output; accumulates Σ w g m_k >> shift until ep_fuse_end */
    uint8_t *wsum;            /* 3 per probe pixel: Σ w (w ≤ 31, at most EP_MAX_FRAMES frames) */
    uint8_t *flags;           /* optional (NULL), 1 per probe pixel: EP_FUSE_* bits */
    uint32_t *best;           /* optional (NULL): 4 words per probe pixel for motion rejection */
    const uint16_t *g;        /* response, 2^bits entries */
    uint8_t wlut[EP_RESPONSE_MAX];
    uint32_t m_q8[EP_MAX_FRAMES]; /* t_longest / t_k, Q24.8 */
    uint8_t nframes, bits, format, shift, longest, shortest;
    uint8_t burst;            /* set by ep_fuse_burst (with a nearest or area table it has written the output) */
    uint8_t motion;           /* motion rejection: set by ep_fuse_begin when best is given; ep_fuse_burst
                                 needs no buffer for it, so set it to 1 after ep_fuse_begin there */
    int16_t scale_log2;       /* the lens scale's exponent */
    uint16_t motion_q8;       /* motion tolerance: relative disagreement that counts as motion, Q8.8 */
    uint32_t saturated, dark, moved; /* probe pixel-channels flagged by ep_fuse_end (sensor samples after ep_fuse_burst) */
    uint32_t samples;         /* the samples (pixel-channels) those counts are out of: what share is unexposed */
    uint32_t time_unit_q16;   /* 1 / t_longest in s⁻¹, Q16.16 (scaled into the output exponent) */
    uint32_t *luma;           /* optional (NULL), set after ep_fuse_begin: the nearest path of ep_fuse_burst
                                 writes luminance here as it goes, and ep_fuse_end(f, f->luma) keeps it */
    const struct ep_grid_s *grid; /* optional (NULL), set after ep_fuse_begin with a nearest table: ep_fuse_burst
                                 then fuses straight into grid_map (its sums in grid_sums, 7·(npix + 1)
                                 words) and the probe (see ep_grid_build) */
    ep_hpx_map *grid_map;
    uint64_t *grid_sums;
    uint8_t grid_mom_shift;   /* in: a guess of the map's moment shift (the last burst's; 0: none), out: the shift */
} ep_fuse;

enum { EP_FUSE_SATURATED = 1, EP_FUSE_DARK = 2, EP_FUSE_MOTION = 4 };

/* Starts a burst of n frames with exposure times in microseconds onto probe (ep_image_init,
 * hemisphere layout, the table's size). wsum holds 3 bytes per probe pixel; flags and best
 * (4 words per probe pixel: motion rejection, 0 to disable) may be NULL. A 4:2:2 format (YUYV,
 * UYVY) needs an even sensor width (EP_E_ARG otherwise): its pixels come in pairs. */
ep_err ep_fuse_begin(ep_fuse *f, const ep_remap *map, const ep_calib *cal, uint8_t format,
                     const uint32_t *times_us, unsigned n, ep_image *probe, uint8_t *wsum,
                     uint8_t *flags, uint32_t *best);

/* Feeds sensor rows y and y + 1 of frame k (rows in the given format); call for each y from
 * 0 to h − 2 as lines arrive, keeping the previous line. Needs a table of 1 tap. */
ep_err ep_fuse_rows(ep_fuse *f, unsigned k, uint16_t y, const uint8_t *row0, const uint8_t *row1);

/* Feeds a whole frame k: rows stride bytes apart. */
ep_err ep_fuse_frame(ep_fuse *f, unsigned k, const uint8_t *frame, size_t stride);

/* Fuses a whole burst at once (frames[k] for every k of ep_fuse_begin, rows stride bytes
 * apart), for ports that hold it in memory (V4L2 mmap buffers): each sensor pixel the taps
 * need is fused once on its own weights, Σ w g/t / Σ w over its codes, and only then
 * interpolated, so a probe pixel where a sun meets the sky takes each from the frames that
 * expose it. Works with 1, 4 or 16 taps, with a nearest table (the fast path: about 90
 * instructions a probe pixel for 3 RGB888 frames, rows scaled as they are written, luminance
 * into f->luma if set, no division) and with an area table (each sensor pixel below the
 * horizon fused once and shared by overlap; f->luma as on the fast path). Motion rejection (f->motion) drops, pixel by pixel, the
 * frames that disagree with the best-exposed one, without the best buffer. The
 * counts in f then count sensor samples (pixels and channels). work holds
 * ep_fuse_burst_words(map, frames, bits) words (tables per frame, two fused rows; with an area
 * table wider tables, the probe's 64-bit sums and a sensor row's). EP_FUSE_BURST_WORDS gives
 * the same from the sizes (sw: the sensor's width), for a static buffer. */
#define EP_FUSE_TABLES_(nframes, bits) ((size_t)(nframes) << (bits))
#define EP_FUSE_ROWS_(sw) (6 * (size_t)(sw) + 2 * (((size_t)(sw) + 3) / 4))
#define EP_FUSE_PIXEL_(sw, pw, ph, taps, nframes, bits) \
    (2 * EP_FUSE_TABLES_(nframes, bits) + 512 +                                                                             \
     ((taps) == EP_TAPS_AREA ? 4 * EP_FUSE_TABLES_(nframes, bits) + 6 * (size_t)(pw) * (ph) + 1 + 6 * (size_t)(sw) : 0))
#define EP_FUSE_BURST_WORDS(sw, pw, ph, taps, nframes, bits)                                                               \
    (EP_FUSE_TABLES_(nframes, bits) + (EP_FUSE_ROWS_(sw) > EP_FUSE_PIXEL_(sw, pw, ph, taps, nframes, bits)              \
                                           ? EP_FUSE_ROWS_(sw) : EP_FUSE_PIXEL_(sw, pw, ph, taps, nframes, bits)))
size_t ep_fuse_burst_words(const ep_remap *map, unsigned nframes, unsigned bits);
ep_err ep_fuse_burst(ep_fuse *f, const uint8_t *const *frames, size_t stride, uint32_t *work, size_t words);

/* Ends the burst: divides out the weights, falls back to the shortest exposure where every
 * one saturated and to the longest where every one was dark (both flagged), applies the
 * row gains and sets probe->scale_log2 so radiance is in units of (full-scale code) / second
 * times the photometric scale. luma (NULL or one word a probe pixel) receives luminance.
 * EP_E_ARG with a nearest or area table when no ep_fuse_burst came between (they fuse whole bursts). */
ep_err ep_fuse_end(ep_fuse *f, uint32_t *luma);

/* ---- Fusion straight onto the HEALPix grid (the fast path)
 * A table that gives each cell of a HEALPix grid above the horizon one sensor pixel (the
 * nearest one of the probe pixel that covers most of the cell), its weight (its solid angle
 * above the horizon times its row gain) and its mean direction. A burst is then fused into
 * the map's prefix sums cell by cell: no pass over taps between fusion and the tree. The probe
 * is written from the same values: each probe pixel the radiance of the cell that covers most
 * of it. */
typedef struct {
    uint32_t cell;      /* its index in the map (nested order), rising through the table */
    uint32_t sp;        /* the sensor pixel it takes: y << 16 | x */
    int32_t d_q30[3];   /* its mean direction, weighted as its weight */
    uint32_t w;         /* weight, in units of 2^w_log2 points x row gain (Q16) x row share (Q31); at most 2^16 */
    uint32_t gain_q16;  /* its mean row gain (the probe's value is the fused one times it) */
} ep_grid_cell;

typedef struct ep_grid_s {
    unsigned order;
    uint16_t pw, ph;    /* the probe it writes (hemisphere layout) */
    uint8_t subsamples; /* points a side of a probe pixel that measured the cells */
    int16_t w_log2;
    uint32_t n;         /* cells that see the sky */
    ep_grid_cell *cell;
    uint32_t *of_px;    /* per probe pixel: the index in cell of the cell that covers most of it (n: off the sensor, black) */
} ep_grid;

/* 32-bit words of an order-`order` grid for a pw x ph probe (its cells, at most the cells above
 * the horizon and the equator's ring, and its probe index). */
#define EP_GRID_CELLS(order) (EP_HPX_NPIX(order) / 2 + ((size_t)4 << (order)))
#define EP_GRID_WORDS(order, pw, ph) (EP_GRID_CELLS(order) * (sizeof(ep_grid_cell) / 4) + (size_t)(pw) * (ph))
size_t ep_grid_words(unsigned order, uint16_t pw, uint16_t ph);

/* Builds g from a nearest remap table (EP_TAPS_NEAREST) into mem (words long), measuring each
 * cell with points x points points a probe pixel (0: as many as the grid needs, at most 8).
 * scratch: 7·(npix + 1) 64-bit words, free again when it returns (a map's sums can lend it).
 * Fusing onto it: ep_fuse_begin, then set f.grid, f.grid_map, f.grid_sums (and f.grid_mom_shift,
 * the last burst's, to save a pass); ep_fuse_burst writes the map and the probe (no flags). */
ep_err ep_grid_build(ep_grid *g, const ep_remap *r, unsigned order, unsigned points, uint32_t *mem, size_t words,
                     uint64_t *scratch, size_t scratch_words);

/* ---- The capture pipeline: calibration → tables → fusion → the probe and its HEALPix map
 * What a device runs every frame, with everything that depends only on the calibration and
 * the sizes built once, at ep_capture_init: the remap table and the table of HEALPix taps (or,
 * with cfg.grid, the grid the burst is fused onto).
 * A burst then costs fusion and a pass over the taps; no table is touched again until the
 * calibration or a size changes (a new ep_capture_init; `builds` counts them). All memory is
 * the caller's, one block of ep_capture_bytes. */
#define EP_CAPTURE_NO_MAP 0xFF    /* order: fuse the probe only (Pharr, Hemigon) */
typedef struct {
    uint16_t pw, ph;    /* the polar probe (hemisphere layout) */
    uint8_t taps;       /* EP_TAPS_AREA (the accuracy default), EP_TAPS_NEAREST (the fast path), 1, 4 or 16 */
    uint8_t order;      /* HEALPix order of the map, or EP_CAPTURE_NO_MAP */
    uint8_t map_table;  /* 1: keep the map's taps (a few words a probe pixel; a map then costs
                           O(taps)); 0: build the map point by point each burst (less memory) */
    uint8_t map_points; /* with map_table, points a side of a probe pixel for the taps (see
                           ep_hpx_table_taps), or with grid for measuring the cells: 0 as the
                           grid needs, at most 8; without either the map takes as many as the
                           grid needs */
    uint8_t grid;       /* 1 (with EP_TAPS_NEAREST and a map): fuse straight onto the map's grid
                           (ep_grid_build; the fast path) */
} ep_capture_cfg;

typedef struct {
    ep_capture_cfg cfg;
    ep_calib cal;       /* a copy: the tables were built from it */
    ep_remap remap;
    ep_hpx_table hpx;   /* cfg.map_table */
    ep_grid grid;       /* cfg.grid */
    ep_image probe;     /* the last burst's probe */
    ep_hpx_map map;     /* and its map, valid from ep_capture_end to the next ep_capture_begin */
    ep_fuse fuse;       /* the burst in progress, or the last one (its counts) */
    uint32_t *remap_work, *fuse_work;
    size_t remap_words, fuse_words, map_words;
    uint64_t *map_work; /* the map's sums; fusion's weights and tables while a burst is fused */
    uint32_t builds;    /* tables built so far */
    uint32_t bursts;    /* bursts fused so far */
} ep_capture;

/* Bytes of memory for this configuration and calibration (8-byte aligned), 0 when it cannot
 * be served (a size out of range). Counting the map's taps walks the points once. */
size_t ep_capture_bytes(const ep_capture_cfg *cfg, const ep_calib *cal);

/* Builds the tables into mem (bytes long, 8-byte aligned, owned by the caller for as long as
 * c is used). EP_E_SPACE when bytes is below ep_capture_bytes. */
ep_err ep_capture_init(ep_capture *c, const ep_capture_cfg *cfg, const ep_calib *cal, void *mem, size_t bytes);

/* A burst line by line (a microcontroller's DMA): ep_capture_begin, then ep_fuse_rows or
 * ep_fuse_frame on &c->fuse for every frame (a table of one tap), then ep_capture_end, which
 * finishes the probe and builds the map. n ≤ EP_MAX_FRAMES exposure times, in units of
 * 2^times_log2 µs (0: µs; −4 keeps 1/64000 s exact as 250 units of 1/16 µs); their ratios
 * are what fusion needs, the unit only scales the result. motion: reject pixels that moved
 * between exposures (ep_capture_burst only). */
ep_err ep_capture_begin(ep_capture *c, uint8_t format, const uint32_t *times, int times_log2, unsigned n, uint8_t motion);
ep_err ep_capture_end(ep_capture *c);

/* A burst held in memory (frames[k], rows stride bytes apart): begin, ep_fuse_burst, end. */
ep_err ep_capture_burst(ep_capture *c, const uint8_t *const *frames, size_t stride, uint8_t format,
                        const uint32_t *times, int times_log2, unsigned n, uint8_t motion);

/* ---- The HTTP/1.1 responder: a request parsed in place, responses through an ep_write_fn
 * Zero-copy: a parsed request points into the caller's buffer. ep_http_parse takes all the
 * bytes received so far and returns EP_OK (complete: the request took total_len bytes, and
 * any after it belong to the next one), EP_E_AGAIN (incomplete: feed more) or EP_E_FORMAT
 * (malformed: answer status with why, then close). Hardened as mongoose is: a bare CR or LF,
 * a control byte, a folded line, a second Content-Length, Content-Length with
 * Transfer-Encoding, and any version that is not HTTP/d.d are all rejected. */
#ifndef EP_MAX_REQUEST_LINE
#define EP_MAX_REQUEST_LINE 1024  /* bytes of the request line, CRLF excluded (414 beyond) */
#endif
#ifndef EP_MAX_HEADERS
#define EP_MAX_HEADERS 32         /* header fields (431 beyond) */
#endif
#ifndef EP_MAX_HEADER_BYTES
#define EP_MAX_HEADER_BYTES 4096  /* the whole head: request line, fields, blank line (431 beyond) */
#endif
#ifndef EP_MAX_BODY
#define EP_MAX_BODY 4096          /* a request body, e.g. a configuration form (413 beyond) */
#endif
#if EP_MAX_HEADER_BYTES > 65535
#error "EP_MAX_HEADER_BYTES must fit ep_http_field's 16-bit lengths"
#endif

enum { EP_HTTP_GET = 0, EP_HTTP_HEAD, EP_HTTP_POST, EP_HTTP_OPTIONS }; /* OPTIONS: a CORS preflight, the port's to answer */

typedef struct {
    const uint8_t *name, *value; /* into the request buffer; the value without surrounding blanks */
    uint16_t name_len, value_len;
} ep_http_field;

typedef struct {
    uint8_t method;         /* EP_HTTP_* */
    uint8_t version;        /* 10 or 11 (HTTP/1.0, HTTP/1.1; other 1.x count as 11 and up) */
    uint8_t keep_alive;     /* the version's default, changed by Connection: close / keep-alive */
    const uint8_t *path;    /* the target up to '?' (not decoded) */
    size_t path_len;
    const uint8_t *query;   /* after '?' (ep_http_param reads it) */
    size_t query_len;
    ep_http_field field[EP_MAX_HEADERS];
    uint32_t nfields;
    const uint8_t *body;    /* Content-Length bytes after the head */
    size_t body_len, head_len, total_len;
    uint16_t status;        /* on EP_E_FORMAT: 400, 405, 413, 414, 431 or 505 */
    const char *why;        /* on EP_E_FORMAT: the reason, a static string */
} ep_http_req;

ep_err ep_http_parse(ep_http_req *r, const uint8_t *buf, size_t len);
/* The value of the first field named name_lower (compared without case), or NULL. */
const uint8_t *ep_http_field_value(const ep_http_req *r, const char *name_lower, size_t *len);

/* A response, for a client (the merging client reads devices with it): the status line
 * HTTP/1.x ddd reason, then the head as a request's (fields in head.field, the same limits and
 * faults), a Content-Length required and at most max_body; head.body and head.total_len as for
 * a request. Zero-copy, never reads past len; EP_E_AGAIN until the body is whole, EP_E_FORMAT
 * with the reason in head.why. */
typedef struct {
    ep_http_req head;
    uint16_t status;      /* 100..599 */
    uint8_t has_frame;    /* an X-Frame-Id field came */
    uint32_t frame;
} ep_http_resp_in;
ep_err ep_http_parse_response(ep_http_resp_in *rs, const uint8_t *buf, size_t len, size_t max_body);
/* The value of parameter name in a query or form body (a=1&b=2), %XX and + decoded into
 * out[0..cap) with a NUL. EP_E_EMPTY when absent, EP_E_FORMAT for a bad escape or a control byte, EP_E_SPACE. */
ep_err ep_http_param(const uint8_t *q, size_t qlen, const char *name, char *out, size_t cap, size_t *outlen);
const char *ep_http_reason(uint16_t status);

typedef struct {
    uint16_t status;
    const char *content_type;   /* NULL: text/plain */
    uint64_t content_length;
    uint8_t keep_alive;
    uint8_t has_frame;          /* adds X-Frame-Id and X-Capture-Time-Us */
    uint32_t frame;
    uint64_t time_us;
    const char *extra;          /* more header lines, each ending in CRLF, or NULL */
} ep_http_resp;

/* The status line and headers (Content-Length always; Allow on 405; WWW-Authenticate on 401;
 * no Access-Control-Allow-Origin unless extra has it). */
ep_err ep_http_head_write(const ep_http_resp *h, ep_write_fn fn, void *ctx);
/* A whole error response: the head and the body "STATUS Reason: why\n". */
ep_err ep_http_error(uint16_t status, const char *why, int keep_alive, ep_write_fn fn, void *ctx);

/* The compact light set served as /lights.bin, little-endian: "EPL1", u32 frame, u64 time_us,
 * u32 count, i16 rgb_log2, u8 method, u8 0, then per light 3 x i32 dir_q30 and 3 x u32 rgb. */
ep_err ep_lights_bin_write(const ep_lightset *ls, ep_write_fn fn, void *ctx);
/* Reads it back from buf[0..len) into out (light and cap set by the caller); never reads past
 * len. EP_E_SIGNATURE, EP_E_TRUNCATED, EP_E_RANGE, EP_E_SPACE, or EP_E_FORMAT (a reserved
 * byte, an unknown method, a direction component beyond ±1, or bytes after the last light). */
ep_err ep_lights_bin_parse(const uint8_t *buf, size_t len, ep_lightset *out);

/* Each frame's bodies kept once written, so a body is encoded once a frame however many clients
 * ask for it (caller memory, zeroed to start; a body that does not fit is streamed as before).
 * Its fields are ep_http_data's: read encoded to count the bodies written. */
typedef struct {
    uint8_t *buf;
    size_t cap, used;
    uint32_t frame;             /* whose bodies buf holds, with time_us */
    uint64_t time_us;
    size_t off[5], len[5];      /* by endpoint, in the order of ep_http_data's list */
    uint8_t have;               /* bit k: body k is in buf */
    uint32_t encoded, served;   /* bodies written into buf, and answered from it */
} ep_http_cache;

/* What the data endpoints serve: one frame's results, read-only while a response is written. */
typedef struct {
    const ep_lightset *lights;  /* NULL until the first frame: 503 */
    const ep_image *probe;      /* /probe.hdr */
    const ep_q2tree *tree;      /* /q2tree.bin from a tree and its map (ep_q2_write), or */
    const uint8_t *tree_bin;    /* from its compact form, written before; both NULL when the method builds none: 404 */
    size_t tree_len;
    uint32_t frame;
    uint64_t time_us;
    char *text;                 /* scratch for the JSON and CSV forms (EP_LIGHTS_JSON_BYTES), the caller's */
    size_t text_cap;
    ep_http_cache *cache;       /* NULL: every answer encodes its body again */
    const char *extra;          /* more header lines for each answer (CRLF each), or NULL */
} ep_http_frame;

/* Answers GET or HEAD of /lights.json, /lights.csv, /lights.bin, /probe.hdr and /q2tree.bin
 * (POST, OPTIONS: 405); the light sets carry Access-Control-Allow-Origin: * (any page may read
 * them), the probe and the tree, the camera's view, only what f->extra adds, with the frame id and capture time in the headers
 * (X-Frame-Id, X-Capture-Time-Us) and in the JSON, the probe's and the tree's bodies (the CSV is plain: header first); bodies come
 * from f->cache, written there at the frame's first request, or else are streamed from the
 * frame (each written twice: once to count its length). EP_E_EMPTY, with
 * nothing written, for any other path: the port answers those. */
ep_err ep_http_data(const ep_http_req *r, const ep_http_frame *f, int keep_alive, ep_write_fn fn, void *ctx);

/* ---- One configuration, checked. The EP_* options above size structs and arrays that the core
 * and its callers share, so both must be built with the same values (docs/config.md lists them):
 * EP_CONFIG_ID hashes them all, and ep_config_id() returns the core's. An application calls
 * EP_CHECK_CONFIG() once at start-up: EP_OK, or EP_E_CONFIG where the two were built apart
 * (a mismatch would otherwise corrupt memory without a word). */
#define EP_CONFIG_MIX(h, v) ((uint32_t)(h) * 2654435761u + (uint32_t)(v)) /* Knuth's multiplier: each option moves every bit */
#define EP_CONFIG_ID                                                                                                                    \
    EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX( \
    EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX(EP_CONFIG_MIX( \
    EP_VERSION, EP_MAX_WIDTH), EP_MAX_HEIGHT), EP_MAX_HDR_LINE), EP_MAX_LIGHTS), EP_HPX_MAX_ORDER), EP_HEMIGON_MAX_SIDE), EP_AUTO_NORMALS), \
    EP_FILTER_MAX_LIGHTS), EP_FILTER_MAX_HISTORY), EP_LIVE_MAX_SOURCE), EP_LIVE_MAX_GROUPS), EP_LIVE_RESERVE_FRAMES), EP_LIVE_FILL_LEVEL),  \
    EP_MAX_CAMERAS), EP_MAX_FRAMES), EP_MAX_PROBE_PX), EP_MAX_REQUEST_LINE), EP_MAX_HEADERS), EP_MAX_HEADER_BYTES), EP_MAX_BODY)
uint32_t ep_config_id(void);
#define EP_CHECK_CONFIG() (ep_config_id() == (uint32_t)(EP_CONFIG_ID) ? EP_OK : EP_E_CONFIG)

#ifdef __cplusplus
}
#endif
#endif /* ENVPROBE_H */
