/* SPDX-License-Identifier: MIT */
/* Stability scenarios: deterministic sequences of a real map plus synthetic sources, where the
 * published samplers fail (the paper's section 5; DESIGN.md). A host tool; may use floats. */
#ifndef EP_SCENARIO_H
#define EP_SCENARIO_H
#include "camera.h"

enum { SCN_FLASHLIGHT = 0, SCN_SWING, SCN_ONOFF, SCN_LOCAL, SCN_FLICKER, SCN_NOISE, SCN_COUNT };
#define SCN_MAX_STEPS 4

typedef struct {
    int id;
    const char *name;     /* flashlight, swing, onoff, local, flicker, noise */
    const char *what;     /* one line about it */
    unsigned frames;      /* 60 by default */
    sim_camera cam;       /* the camera, and the sources on top of the map (cam.fps the frame rate) */
    int tracked;          /* the source whose direction is tracked, (a) and (b); -1 none */
    int region;           /* the source whose region changes, (d); -1: the whole scene is unchanged, (f) */
    double region_deg;    /* lights farther than this from that source are in the unchanged region */
    unsigned nsteps, step[SCN_MAX_STEPS]; /* frames where the light steps, (c) and (d) */
    double noise;         /* relative noise of each probe pixel without the camera: 1% in (f), 0 in the others */
} scn;

/* The scenario called name; -1 if there is none. */
int scn_find(const char *name);

/* Sets up scenario id on a full-sphere float map (mw x mh): each source's power is a stated
 * multiple of the map's upper-hemisphere power, so every map gets the same situation. */
void scn_setup(scn *s, int id, const float *map, int mw, int mh);

/* The time of frame f, seconds: the middle of its frame interval. */
double scn_time(const scn *s, unsigned f);

/* The ground-truth probe of frame f: base (the map's pw x ph polar probe, from sim_truth without
 * sources) plus the sources at that time, each pixel's mean over 8 x 8 points. */
void scn_truth(const scn *s, const float *base, unsigned f, int pw, int ph, float *out);

/* The probe as a camera-less run sees it: the truth with the scenario's noise (seeded by f). */
void scn_noisy(const scn *s, const float *truth, unsigned f, int pw, int ph, float *out);
#endif
