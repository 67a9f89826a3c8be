/* SPDX-License-Identifier: MIT */
/* The stability scenarios measured for each method (a host tool; floats). */
#ifndef EP_STABILITY_H
#define EP_STABILITY_H
#include "../sim/scenario.h"
#include "../linux/track.h"

typedef struct {
    int camera;        /* 1: each frame through the simulated camera and fusion; 0: probes with noise */
    unsigned frames;   /* 0: the scenario's own (60) */
    uint32_t n;        /* lights (64) */
    int pw, ph;        /* probe size (360 x 90) */
    trk_opts trk;
    int progress;      /* a progress line on stderr */
} stab_opts;

typedef struct {
    unsigned frames;
    double err_mean, err_max; /* diffuse error against each frame's truth */
    double flicker;           /* RMS of ΔE_lights − ΔE_true over frames and normals, over mean E */
    double probe_flicker;     /* the same for the probe itself, as the method saw it (through the camera; 0 without) */
    int lag;                  /* frames until the error is within 1.5x of the steady state after a step; -1: no step */
    double move_mean, move_max; /* degrees: mean movement of lights in the unchanged region (local, noise); -1 n/a */
    double track_mean, track_max; /* degrees: dominant-light tracking error (flashlight, swing); -1 n/a */
    double lights_mean;       /* lights a frame, the mean over frames ... */
    unsigned lights_max;      /* ... and the most */
    double *err_t, *flick_t, *move_t, *track_t; /* per frame, for the charts (malloc'ed) */
} stab_result;

void stab_defaults(stab_opts *o);
/* Runs scenario s on the map for nm methods; res[k] for methods[k]. Returns 0, or prints why and returns 1. */
int stab_run(const scn *s, const float *map, int mw, int mh, const int *methods, int nm, const stab_opts *o, stab_result *res);
void stab_free(stab_result *r);
/* An SVG of the error, flicker and the scenario's own measure over time, one line per method. */
int stab_chart(const char *path, const scn *s, const int *methods, int nm, const stab_result *res);
#endif
