/* SPDX-License-Identifier: MIT */
/* The device's configuration (`envprobe serve`'s /config): what is in force, a form-encoded
 * change to it checked whole (all or nothing), and its JSON. No threads or sockets here, so the
 * parser can be fuzzed alone (tests/fuzz_config.c). */
#ifndef EP_CONFIG_H
#define EP_CONFIG_H
#include <stddef.h>
#include <stdint.h>
#include "../../envprobe.h"
#include "track.h"

typedef struct {
    int method;              /* TRK_* */
    uint32_t n;              /* lights; 0: auto (the q2tree methods and live) */
    uint32_t tolerance_ppm;  /* for auto */
    uint32_t max;            /* ... and the most lights it may choose */
    unsigned nexp;           /* 0: auto-bracketing */
    double times[EP_MAX_FRAMES];
    double keep;             /* live: smoothing weight */
    double decay;            /* hemigon: the filters' decay */
    unsigned history;        /* hemigon: frames the filters span */
    double fps;              /* the most frames a second the loop runs */
} srv_cfg;

void cfg_defaults(srv_cfg *c);
/* The tracker's options for configuration c. */
void cfg_trk(const srv_cfg *c, trk_opts *o);
/* One setting onto c (the command line's --method, -n, ...): NULL, or why it is refused. */
const char *cfg_set(srv_cfg *c, const char *name, const char *val, char *why, size_t cap);
/* What no one setting shows, on the whole configuration: NULL, or why it cannot run. */
const char *cfg_check(const srv_cfg *c, char *why, size_t cap);
/* Every name=value of form q[0..len) onto c, all or nothing: NULL, or the reason (in why[cap])
 * nothing changed. Numbers are read as on the command line (whole numbers in decimal). */
const char *cfg_form(srv_cfg *c, const uint8_t *q, size_t len, char *why, size_t cap);
/* c as JSON with a newline, into s[cap]; its length. */
size_t cfg_json(const srv_cfg *c, char *s, size_t cap);
#endif
