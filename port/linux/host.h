/* SPDX-License-Identifier: MIT */
/* What the host's code shares, the device's and the command-line tools': messages, whole files,
 * and numbers from text. */
#ifndef EP_HOST_H
#define EP_HOST_H
#include <stddef.h>
#include <stdint.h>
#include "../../envprobe.h"

/* Prints "envprobe: " and the message to stderr; returns 1 (the exit status). */
int fail(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* Reads a whole file; NULL with errno set on failure. */
uint8_t *slurp(const char *path, size_t *len);
/* Writes a whole file (a regular one through a temporary file and a rename, so a failure leaves
 * the old one whole); prints why and returns 1 on failure. */
int write_file(const char *path, const void *data, size_t len);
/* Writes im as a Radiance file; prints why and returns 1 on failure. */
int write_hdr(const char *path, const ep_image *im);
/* Loads a Radiance file into a freshly allocated image; prints why on failure. */
int load_hdr(const char *path, ep_image *im);
/* A whole number in [lo, hi]. */
int parse_count(const char *s, long lo, long hi, long *out);
/* A finite number in [lo, hi], the whole of s; 0 otherwise (NaN, inf, junk after it). */
int parse_real(const char *s, double lo, double hi, double *out);
/* Exposure times in seconds from text[0..len) (separated by commas or blanks), never reading past
 * len: 0, or 1 with the reason in why[cap]. At most EP_MAX_FRAMES, each above 0 and up to 4000. */
int times_parse(const char *text, size_t len, double *t, unsigned *n, char *why, size_t cap);
/* A tolerance: a fraction (0.005) or a percentage (0.5%), above 0 and below 1, in parts per million. */
int parse_tolerance(const char *s, long *ppm);
/* "WxH", whole numbers from 1 to wmax and hmax, nothing after; 0 otherwise. */
int parse_size(const char *s, long wmax, long hmax, long *w, long *h);
#endif
