/* SPDX-License-Identifier: MIT */
/* The device's frame: a burst in memory to the method's lights, through the core's capture
 * pipeline (ep_capture in envprobe.h). Its tables are built when the calibration or a size
 * changes and at no other frame; a burst then costs fusion, the HEALPix map from its taps and
 * the method. Used by the server (every camera), track --burst, lights --burst, fuse and the
 * stability suite's camera. Host side: the one block of memory is malloc'ed at set-up, never
 * per frame. */
#ifndef EP_PIPELINE_H
#define EP_PIPELINE_H
#include "../../envprobe.h"
#include "track.h"

typedef struct {
    ep_capture cap;
    void *mem;
    size_t mem_bytes;
    int ready;              /* a set-up succeeded: cap holds its tables */
} pipeline;

/* The accuracy default: the area table, the 360x90 probe and a map at order 6 with its taps kept. */
void pipeline_cfg_default(ep_capture_cfg *cfg);
/* The fast path: the nearest sensor pixel for each probe pixel, and each probe pixel whole into
 * one HEALPix pixel (about a third of the default frame's instructions; see docs/speed.md). */
void pipeline_cfg_fast(ep_capture_cfg *cfg);

/* Builds the tables for this calibration and configuration, unless they are the ones built
 * last (then it does nothing). On failure it prints why, returns 1, and keeps the last good
 * tables. */
int pipeline_setup(pipeline *p, const ep_calib *cal, const ep_capture_cfg *cfg);

/* Fuses one burst (times in seconds, their ratios kept exact; see pipeline_times) into
 * p->cap.probe and its map. strict: a burst whose exposures leave most of the probe dark or
 * saturated is an error that names the fix (else a warning into warn, if given). */
int pipeline_burst(pipeline *p, const uint8_t *const *frames, size_t stride, int format, const double *times_s,
                   unsigned n, int motion, int strict, char *warn, size_t warn_cap);

/* The method on the last burst: t's lights, with the pipeline's map when t wants one of its order. */
int pipeline_lights(pipeline *p, trk *t);

/* Exposure times in seconds as whole units of 2^*units_log2 µs, so that every ratio is kept to 2^-16
 * (1/64000 s is 15.625 µs, which whole µs would make 16, 2.4% long). 1 when they cannot be. */
int pipeline_times(const double *times_s, unsigned n, uint32_t *units, int *units_log2);

void pipeline_free(pipeline *p);
#endif
