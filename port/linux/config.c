/* SPDX-License-Identifier: MIT */
/* The device's configuration: see config.h. */
#include "config.h"
#include "host.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>


void cfg_defaults(srv_cfg *c)
{
    trk_opts o;
    trk_defaults(&o);
    memset(c, 0, sizeof *c);
    c->method = TRK_LIVE;
    c->n = 64;
    c->tolerance_ppm = o.tolerance_ppm;
    c->max = 255;
    c->keep = o.live.smooth.keep_q16 / 65536.0;
    c->decay = o.filter.energy_decay_q16 / 65536.0;
    c->history = o.filter.history;
    c->fps = 10; /* the simulated camera renders what moves alone: a frame takes about 45 ms on a 2-core host */
}

void cfg_trk(const srv_cfg *c, trk_opts *o)
{
    trk_defaults(o);
    o->tolerance_ppm = c->tolerance_ppm;
    o->auto_max = c->max;
    o->auto_period = c->fps >= 1 ? (uint32_t)(c->fps + 0.5) : 1; /* live's count: re-estimated once a second */
    o->live.smooth.keep_q16 = (uint32_t)(c->keep * 65536 + 0.5);
    o->filter.energy_decay_q16 = o->filter.motion_decay_q16 = (uint32_t)(c->decay * 65536 + 0.5);
    o->filter.history = (uint8_t)c->history;
}

/* Applies one setting to c; returns NULL or the reason it is refused (into why). */
const char *cfg_set(srv_cfg *c, const char *name, const char *val, char *why, size_t cap)
{
    double v;
    long k;
    if (!strcmp(name, "method")) {
        int m = trk_find(val);
        if (m < 0) return snprintf(why, cap, "method is pharr, hemigon, q2tree, q2tree-centre, q2tree-centroid or live, not '%s'", val), why;
        c->method = m;
    } else if (!strcmp(name, "n")) {
        if (!strcmp(val, "auto")) c->n = 0;
        else if (!parse_count(val, 1, 1024, &k)) return snprintf(why, cap, "n is a whole number from 1 to 1024, or auto, not '%s'", val), why;
        else c->n = (uint32_t)k;
    } else if (!strcmp(name, "tolerance")) {
        if (!parse_tolerance(val, &k) || k < 1) return snprintf(why, cap, "tolerance is a fraction (0.005) or a percentage (0.5%%) above 1e-6 and below 1, not '%s'", val), why;
        c->tolerance_ppm = (uint32_t)k;
    } else if (!strcmp(name, "exposures")) {
        const char *p = val;
        unsigned j = 0;
        if (!strcmp(val, "auto")) { c->nexp = 0; return NULL; }
        while (*p) {
            char *end;
            double t = strtod(p, &end);
            if (end == p || !(t >= 1e-6 && t <= 10) || j == EP_MAX_FRAMES || (*end && *end != ','))
                return snprintf(why, cap, "exposures is auto or 1 to %d times in seconds (1e-6 to 10), comma-separated, longest first, not '%s'", EP_MAX_FRAMES, val), why;
            if (j && t >= c->times[j - 1]) return snprintf(why, cap, "exposures go from the longest to the shortest: '%s'", val), why;
            c->times[j++] = t;
            p = *end ? end + 1 : end;
        }
        if (!j) return snprintf(why, cap, "exposures is empty"), why;
        c->nexp = j;
    } else if (!strcmp(name, "keep")) {
        if (!parse_real(val, 0, 0.999, &v)) return snprintf(why, cap, "keep (live smoothing) is 0 to 0.999, not '%s'", val), why;
        c->keep = v;
    } else if (!strcmp(name, "decay")) {
        if (!parse_real(val, 0, 1, &v)) return snprintf(why, cap, "decay (hemigon filters) is 0 to 1, not '%s'", val), why;
        c->decay = v;
    } else if (!strcmp(name, "history")) {
        if (!parse_count(val, 1, EP_FILTER_MAX_HISTORY, &k)) return snprintf(why, cap, "history (hemigon filters) is 1 to %d frames, not '%s'", EP_FILTER_MAX_HISTORY, val), why;
        c->history = (unsigned)k;
    } else if (!strcmp(name, "max")) {
        if (!parse_count(val, 12, 1024, &k)) return snprintf(why, cap, "max (for n auto) is a whole number from 12 (the tree's base quads) to 1024, not '%s'", val), why;
        c->max = (uint32_t)k;
    } else if (!strcmp(name, "fps")) {
        if (!parse_real(val, 0.1, 60, &v)) return snprintf(why, cap, "fps is 0.1 to 60, not '%s'", val), why;
        c->fps = v;
    } else return snprintf(why, cap, "unknown setting '%s' (method, n, tolerance, max, exposures, keep, decay, history, fps)", name), why;
    return NULL;
}

/* What no one setting shows, checked on the whole new configuration (so the keys' order does not
 * matter): NULL, or why it cannot run. A configuration taken must run every frame. */
const char *cfg_check(const srv_cfg *c, char *why, size_t cap)
{
    trk_opts o;
    cfg_trk(c, &o);
    if (c->n == 0 && c->method != TRK_Q2CENTRE && c->method != TRK_Q2CENTROID && c->method != TRK_LIVE)
        return snprintf(why, cap, "n auto is for the q2tree methods and live"), why;
    if (c->method == TRK_LIVE && (c->n ? c->n : c->max) > ep_live_max_n(&o.live))
        return snprintf(why, cap, "n for live is 1 to %u (the most lights its smoother follows)", ep_live_max_n(&o.live)), why;
    return NULL;
}

/* Every name=value of a form or query onto a copy of c; all or nothing. */
const char *cfg_form(srv_cfg *c, const uint8_t *q, size_t len, char *why, size_t cap)
{
    srv_cfg t = *c;
    size_t i = 0;
    while (i < len) {
        char name[32], val[256];
        size_t a = i, eq;
        ep_err e;
        while (i < len && q[i] != '&') i++;
        for (eq = a; eq < i && q[eq] != '='; eq++) {}
        if (eq - a == 0 || eq - a >= sizeof name) return snprintf(why, cap, "a setting without a name, or with a name over 31 bytes"), why;
        memcpy(name, q + a, eq - a);
        name[eq - a] = 0;
        e = ep_http_param(q + a, i - a, name, val, sizeof val, NULL);
        if (e != EP_OK) return snprintf(why, cap, "%s: %s", name, e == EP_E_SPACE ? "value over 255 bytes" : "a bad %XX escape or a control byte"), why;
        if (cfg_set(&t, name, val, why, cap)) return why;
        if (i < len) i++;
    }
    if (cfg_check(&t, why, cap)) return why;
    *c = t;
    return NULL;
}

size_t cfg_json(const srv_cfg *c, char *s, size_t cap)
{
    size_t n = (size_t)snprintf(s, cap, "{\"method\":\"%s\",\"n\":", trk_name[c->method]);
    unsigned k;
    if (c->n) n += (size_t)snprintf(s + n, cap - n, "%u", c->n);
    else n += (size_t)snprintf(s + n, cap - n, "\"auto\"");
    n += (size_t)snprintf(s + n, cap - n, ",\"tolerance\":%g,\"max\":%u,\"exposures\":", c->tolerance_ppm / 1e6, c->max);
    if (!c->nexp) n += (size_t)snprintf(s + n, cap - n, "\"auto\"");
    else for (k = 0; k < c->nexp; k++) n += (size_t)snprintf(s + n, cap - n, "%s%g%s", k ? "," : "[", c->times[k], k + 1 == c->nexp ? "]" : "");
    n += (size_t)snprintf(s + n, cap - n, ",\"keep\":%g,\"decay\":%g,\"history\":%u,\"fps\":%g}\n", c->keep, c->decay, c->history, c->fps);
    return n < cap ? n : cap - 1;
}
