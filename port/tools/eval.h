/* SPDX-License-Identifier: MIT */
/* The error metrics of DESIGN.md, in double precision (a host tool; may use floats). */
#ifndef EP_EVAL_H
#define EP_EVAL_H
#include <stddef.h>
#include "../../envprobe.h"

typedef struct { double dir[3], rgb[3]; } ev_light;

typedef struct {
    double diffuse;   /* relative RMS of luminance irradiance over 1024 Fibonacci normals */
    double occluded;  /* the same with one of 32 caps of 30° blocked at a time, pooled over caps and normals */
    double power;     /* Σ Y_lights / ∫ Y dω − 1 */
    double power_rgb[3]; /* the same per channel */
} ev_result;

/* Rec. 709 luminance of an rgb triple. */
double ev_luminance(const double rgb[3]);

/* Normal i of n on DESIGN.md's Fibonacci sphere: z = 1 − 2(i+0.5)/n, φ = π(1+√5)(i+0.5). */
void ev_fibonacci(unsigned i, unsigned n, double d[3]);

/* Radiance of pixel i, channel c, as a double. */
double ev_px(const ep_image *im, size_t i, unsigned c);

/* Evaluates n lights against the map. Returns 0, or -1 when memory runs out. */
int ev_evaluate(const ep_image *im, const ev_light *lights, size_t n, ev_result *out);

/* The diffuse error (as ev_evaluate's) of any irradiance function, e.g. spherical harmonics:
 * irradiance(ctx, n, &e) gives the luminance irradiance at unit normal n. 0, or -1 without memory. */
int ev_diffuse_of(const ep_image *im, void (*irradiance)(void *ctx, const double n[3], double *e), void *ctx, double *diffuse);

/* Converts a core light set to doubles; returns the count. */
size_t ev_from_lightset(const ep_lightset *ls, ev_light *out);

/* Parses CSV lights ("x,y,z,r,g,b" header, then six numbers a line; lines starting with '#'
 * are comments). A light's direction has length 1
 * (to 1e-3) and each channel of its power lies in [0, 1e30]. Returns the count, at least one,
 * or -1 with a message in err (line number and reason). *out is malloc'ed. */
long ev_parse_csv(const char *text, size_t len, ev_light **out, char *err, size_t errlen);
#endif
