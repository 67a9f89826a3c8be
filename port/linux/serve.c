/* The device server: a camera loop in its own thread produces frames into a double buffer,
 * and the main thread answers HTTP from the latest complete frame through the core's
 * responder, over poll(). A response is written whole into its connection's own buffer while
 * the frame is held for reading, so a slow client holds nothing but its own buffer. */
#include "serve.h"
#include "cli.h"
#include "http.h"
#include "track.h"
#include "../sim/camera.h"
#include "../sim/scene.h"
#include "../sim/scenario.h"
#include "../sim/v4l2_emu.h"
#include "v4l2.h"

#include <arpa/inet.h>
#include <errno.h>
#include <linux/videodev2.h>
#include <fcntl.h>
#include <math.h>
#include <netinet/in.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static volatile sig_atomic_t srv_stop;
static void on_signal(int sig) { (void)sig; srv_stop = 1; }

static uint64_t wall_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* ---- The configuration in force, and parsing a change to it */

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

static void cfg_defaults(srv_cfg *c)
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

static void cfg_trk(const srv_cfg *c, trk_opts *o)
{
    trk_defaults(o);
    o->tolerance_ppm = c->tolerance_ppm;
    o->auto_max = c->max;
    o->auto_period = c->fps >= 1 ? (uint32_t)(c->fps + 0.5) : 1; /* live's count: re-estimated once a second */
    o->live.smooth.keep_q16 = (uint32_t)(c->keep * 65536 + 0.5);
    o->filter.energy_decay_q16 = o->filter.motion_decay_q16 = (uint32_t)(c->decay * 65536 + 0.5);
    o->filter.history = (uint8_t)c->history;
}

static int num(const char *s, double lo, double hi, double *v)
{
    char *end;
    *v = strtod(s, &end);
    return end != s && !*end && *v >= lo && *v <= hi;
}

/* Applies one setting to c; returns NULL or the reason it is refused (into why). */
static const char *cfg_set(srv_cfg *c, const char *name, const char *val, char *why, size_t cap)
{
    double v;
    if (!strcmp(name, "method")) {
        int m = trk_find(val);
        if (m < 0) return snprintf(why, cap, "method is pharr, hemigon, q2tree, q2tree-centre, q2tree-centroid or live, not '%s'", val), why;
        c->method = m;
    } else if (!strcmp(name, "n")) {
        if (!strcmp(val, "auto")) c->n = 0;
        else if (!num(val, 1, 1024, &v) || v != floor(v)) return snprintf(why, cap, "n is a whole number from 1 to 1024, or auto, not '%s'", val), why;
        else c->n = (uint32_t)v;
    } else if (!strcmp(name, "tolerance")) {
        char t[64];
        size_t l = strlen(val);
        int pct = l && val[l - 1] == '%';
        snprintf(t, sizeof t, "%.*s", (int)(l - pct), val);
        if (l >= sizeof t || !num(t, 1e-6, pct ? 99 : 0.99, &v)) return snprintf(why, cap, "tolerance is a fraction (0.005) or a percentage (0.5%%), not '%s'", val), why;
        c->tolerance_ppm = (uint32_t)((pct ? v / 100 : v) * 1e6 + 0.5);
    } else if (!strcmp(name, "exposures")) {
        const char *p = val;
        unsigned k = 0;
        if (!strcmp(val, "auto")) { c->nexp = 0; return NULL; }
        while (*p) {
            char *end;
            double t = strtod(p, &end);
            if (end == p || !(t >= 1e-6 && t <= 10) || k == EP_MAX_FRAMES || (*end && *end != ','))
                return snprintf(why, cap, "exposures is auto or 1 to %d times in seconds (1e-6 to 10), comma-separated, longest first, not '%s'", EP_MAX_FRAMES, val), why;
            if (k && t >= c->times[k - 1]) return snprintf(why, cap, "exposures go from the longest to the shortest: '%s'", val), why;
            c->times[k++] = t;
            p = *end ? end + 1 : end;
        }
        if (!k) return snprintf(why, cap, "exposures is empty"), why;
        c->nexp = k;
    } else if (!strcmp(name, "keep")) {
        if (!num(val, 0, 0.999, &v)) return snprintf(why, cap, "keep (live smoothing) is 0 to 0.999, not '%s'", val), why;
        c->keep = v;
    } else if (!strcmp(name, "decay")) {
        if (!num(val, 0, 1, &v)) return snprintf(why, cap, "decay (hemigon filters) is 0 to 1, not '%s'", val), why;
        c->decay = v;
    } else if (!strcmp(name, "history")) {
        if (!num(val, 1, EP_FILTER_MAX_HISTORY, &v) || v != floor(v)) return snprintf(why, cap, "history (hemigon filters) is 1 to %d frames, not '%s'", EP_FILTER_MAX_HISTORY, val), why;
        c->history = (unsigned)v;
    } else if (!strcmp(name, "max")) {
        if (!num(val, 12, 1024, &v) || v != floor(v)) return snprintf(why, cap, "max (for n auto) is a whole number from 12 (the tree's base quads) to 1024, not '%s'", val), why;
        c->max = (uint32_t)v;
    } else if (!strcmp(name, "fps")) {
        if (!num(val, 0.1, 60, &v)) return snprintf(why, cap, "fps is 0.1 to 60, not '%s'", val), why;
        c->fps = v;
    } else return snprintf(why, cap, "unknown setting '%s' (method, n, tolerance, max, exposures, keep, decay, history, fps)", name), why;
    return NULL;
}

/* What no one setting shows, checked on the whole new configuration (so the keys' order does not
 * matter): NULL, or why it cannot run. A configuration taken must run every frame. */
static const char *cfg_check(const srv_cfg *c, char *why, size_t cap)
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
static const char *cfg_form(srv_cfg *c, const uint8_t *q, size_t len, char *why, size_t cap)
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

static size_t cfg_json(const srv_cfg *c, char *s, size_t cap)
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

/* ---- The camera loop */

typedef struct {                /* one frame's results: a half of the double buffer */
    ep_image probe;
    ep_lightset ls;
    uint8_t *tree;              /* the compact Q2-Tree, or tree_len 0 */
    size_t tree_len, tree_cap;
    uint32_t frame;
    uint64_t time_us;
    double ms_capture, ms_fuse, ms_sample, ms_frame;
    unsigned nexp;
    int valid;
} srv_frame;

typedef struct {
    /* the camera */
    int kind;                   /* 0 sim, 1 burst, 2 V4L2 (a device, or the emulated one) */
    const char *what;           /* for the page and /status.json */
    const char *burst_dir;
    float *map;
    int mw, mh;
    sim_camera cam;
    unsigned pw, ph;
    unsigned sensor_w, sensor_h; /* the simulated sensor (320x240) */
    ep_calib cal;                /* the camera's lens and response, parsed once */
    /* V4L2: the device, and reopening it when it goes */
    v4l2_cam v4l2;
    const v4l2_sys *v4l2_sys;
    char v4l2_path[128];
    int v4l2_up;
    unsigned reopens, attempt;
    double retry_at_ms;
    unsigned st_skipped, st_retries, st_reopens; /* the V4L2 counters for /status.json, under cfg_lock */
    unsigned st_builds;         /* the capture tables built so far, under cfg_lock: once per calibration */
    /* the capture pipeline, and the burst's buffers (the camera thread's alone) */
    pipeline pl;
    ep_capture_cfg pcfg;
    uint8_t *frames[EP_MAX_FRAMES];
    size_t frame_bytes;
    double got[EP_MAX_FRAMES];  /* the exposure times the V4L2 device took */
    sim_camera shot;            /* the simulated camera of this burst */
    sim_renderer rend;          /* its scene, rendered once where nothing moves */
    burst bst;                  /* --camera burst:DIR, loaded once */
    char warn[160];             /* what the last burst's exposures left unexposed, or "" */
    /* the double buffer: the loop fills fr[1 - front], then swaps under the write lock */
    pthread_rwlock_t lock;
    srv_frame fr[2];
    int front;
    /* the configuration: the HTTP side changes it, the loop takes it at its next frame */
    pthread_mutex_t cfg_lock;
    srv_cfg cfg;
    unsigned cfg_version;
    /* counters, under cfg_lock */
    double fps, start_ms;
    uint32_t dropped;
    char state[320];
    int quit;                   /* under cfg_lock: the main thread's word to the loop to stop */
    pthread_t thread;
    unsigned port;              /* the port it listens on, and whether on loopback alone */
    int loopback;
} srv;

static int srv_quit(srv *s)
{
    int q;
    pthread_mutex_lock(&s->cfg_lock);
    q = s->quit;
    pthread_mutex_unlock(&s->cfg_lock);
    return q;
}

/* Sleeps ms in slices of at most 100 ms, and returns early when the loop is told to stop. */
static void sleep_ms(srv *s, double ms)
{
    while (ms > 0 && !srv_quit(s)) {
        double d = ms < 100 ? ms : 100;
        struct timespec ts;
        ts.tv_sec = 0;
        ts.tv_nsec = (long)(d * 1e6);
        nanosleep(&ts, NULL);
        ms -= d;
    }
}

static void srv_state(srv *s, const char *fmt, const char *arg)
{
    pthread_mutex_lock(&s->cfg_lock);
    snprintf(s->state, sizeof s->state, fmt, arg);
    pthread_mutex_unlock(&s->cfg_lock);
}

static ep_err grow_write(void *ctx, const uint8_t *data, size_t len)
{
    srv_frame *f = ctx;
    return buf_append(&f->tree, &f->tree_len, &f->tree_cap, (size_t)-1 / 2, data, len);
}

/* The burst's buffers, allocated once (at the first frame) for every exposure a burst may hold. */
static int srv_frames(srv *s, size_t bytes)
{
    unsigned k;
    if (s->frame_bytes >= bytes) return 0;
    for (k = 0; k < EP_MAX_FRAMES; k++) {
        free(s->frames[k]);
        if (!(s->frames[k] = malloc(bytes))) { s->frame_bytes = 0; return 1; }
    }
    s->frame_bytes = bytes;
    return 0;
}

/* The V4L2 device, reopened when it went: waiting 0.5, 1, 2 ... 8 s between attempts. 0 when it is up. */
static int srv_v4l2_up(srv *s)
{
    char msg[300];
    if (s->v4l2_up) return 0;
    if (now_ms() < s->retry_at_ms) { sleep_ms(s, 100); return 1; }
    if (v4l2_open(&s->v4l2, s->v4l2_sys, s->v4l2_path, s->cam.w, s->cam.h)) {
        double wait = 500.0 * (1u << (s->attempt < 4 ? s->attempt : 4));
        s->attempt++;
        s->retry_at_ms = now_ms() + wait;
        snprintf(msg, sizeof msg, "reopening %.60s: attempt %u failed (%.150s), next in %.1f s", s->v4l2_path, s->attempt, s->v4l2.why, wait / 1000);
        srv_state(s, "%s", msg);
        return 1;
    }
    s->v4l2_up = 1; s->attempt = 0; s->reopens++;
    return 0;
}

/* One burst from the camera into s->frames (the burst directory's stays where it was loaded):
 * *format, *times and *n say what it holds. 0, or 1 with the reason in s->state. */
static int grab(srv *s, const srv_cfg *c, double t_s, int *format, const double **times, unsigned *n, size_t *stride)
{
    if (s->kind == 1) {
        *format = s->bst.format; *times = s->bst.times; *n = s->bst.n; *stride = s->bst.stride;
        return 0;
    }
    if (s->kind == 2) {
        int r;
        *times = c->nexp ? c->times : s->cam.times;
        *n = c->nexp ? c->nexp : s->cam.nexp;
        if (srv_v4l2_up(s)) return 1;
        if (srv_frames(s, s->v4l2.stride * s->v4l2.h)) { srv_state(s, "%s", "out of memory"); return 1; }
        r = v4l2_burst(&s->v4l2, *times, *n, s->frames, s->got);
        if (r == -2) { /* the device went away: say so, and reopen it from the next frame on */
            char msg[300];
            snprintf(msg, sizeof msg, "device gone (%.150s); reopening", s->v4l2.why);
            v4l2_close(&s->v4l2);
            s->v4l2_up = 0;
            s->retry_at_ms = now_ms() + 500;
            srv_state(s, "%s", msg);
        } else if (r) srv_state(s, "%s", s->v4l2.why);
        *format = s->v4l2.ep_format; *times = s->got; *stride = s->v4l2.stride;
        return r != 0;
    }
    s->shot = s->cam;
    if (c->nexp) { s->shot.nexp = c->nexp; memcpy(s->shot.times, c->times, sizeof s->shot.times); }
    *stride = sim_stride(&s->shot);
    if (srv_frames(s, *stride * s->shot.h)) { srv_state(s, "%s", "out of memory"); return 1; }
    sim_renderer_burst(&s->rend, &s->shot, t_s, s->frames);
    *format = s->shot.format; *times = s->shot.times; *n = s->shot.nexp;
    return 0;
}

/* One burst through the capture pipeline into s->pl's probe and map; 0 or 1 with the reason in s->state. */
static int capture(srv *s, const srv_cfg *c, double t_s, srv_frame *f)
{
    double t0 = now_ms(), t1;
    const double *times;
    unsigned n;
    int format;
    size_t stride;
    const uint8_t *const *frames = (const uint8_t *const *)(s->kind == 1 ? s->bst.frame : s->frames);
    if (grab(s, c, t_s, &format, &times, &n, &stride)) return 1;
    t1 = now_ms();
    f->ms_capture = t1 - t0;
    if (pipeline_setup(&s->pl, s->kind == 1 ? &s->bst.cal : &s->cal, &s->pcfg) ||
        pipeline_burst(&s->pl, frames, stride, format, times, n, 1, 0, s->warn, sizeof s->warn)) {
        srv_state(s, "%s", "fusion failed (see the server's log)");
        return 1;
    }
    f->ms_fuse = now_ms() - t1;
    f->nexp = n;
    return 0;
}

/* Copies this frame's results into the back half. */
static int publish(const ep_image *probe, const trk *t, srv_frame *b)
{
    size_t npx = (size_t)probe->w * probe->h;
    if (b->probe.cap_px < npx) {
        uint32_t *p = realloc(b->probe.px, npx * 3 * sizeof *p);
        if (!p) return 1;
        b->probe.px = p;
    }
    ep_image_init(&b->probe, b->probe.px, npx, probe->w, probe->h, probe->layout);
    memcpy(b->probe.px, probe->px, npx * 3 * sizeof *probe->px);
    b->probe.scale_log2 = probe->scale_log2;
    if (b->ls.cap < t->ls.count) {
        ep_light *l = realloc(b->ls.light, t->ls.count * sizeof *l);
        if (!l) return 1;
        b->ls.light = l; b->ls.cap = t->ls.count;
    }
    {
        ep_light *keep = b->ls.light;
        uint32_t cap = b->ls.cap;
        b->ls = t->ls;
        b->ls.light = keep; b->ls.cap = cap;
        memcpy(keep, t->ls.light, t->ls.count * sizeof *keep);
    }
    b->tree_len = 0;
    if (t->has_tree && ep_q2_write_frame(&t->tree, b->frame, b->time_us, grow_write, b) != EP_OK) return 1;
    return 0;
}

static void *camera_loop(void *arg)
{
    srv *s = arg;
    srv_cfg c;
    trk t;
    unsigned version = ~0u;
    double next = now_ms(), last = 0;
    int have_trk = 0;
    uint32_t frame = 0;
    while (!srv_quit(s)) {
        srv_frame *b = &s->fr[1 - s->front];
        double t0 = now_ms(), t2, interval;
        uint64_t captured_us = wall_us(); /* the capture time the frame carries: when its burst began */
        pthread_mutex_lock(&s->cfg_lock);
        c = s->cfg;
        if (s->cfg_version != version) {
            trk_opts o;
            version = s->cfg_version;
            if (have_trk) trk_free(&t);
            cfg_trk(&c, &o);
            have_trk = !trk_init(&t, c.method, c.n, &o);
            if (!have_trk) snprintf(s->state, sizeof s->state, "the method could not start (see the server's log)");
        }
        pthread_mutex_unlock(&s->cfg_lock);
        interval = 1000 / c.fps;
        if (!have_trk || capture(s, &c, (t0 - s->start_ms) / 1000, b)) { sleep_ms(s, 200); continue; }
        t2 = now_ms();
        if (pipeline_lights(&s->pl, &t)) { srv_state(s, "%s", "the sampler failed (see the server's log)"); sleep_ms(s, 200); continue; }
        b->ms_sample = now_ms() - t2;
        b->frame = frame;
        b->time_us = captured_us;
        t.ls.frame = frame;
        t.ls.time_us = b->time_us;
        if (publish(&s->pl.cap.probe, &t, b)) { srv_state(s, "%s", "out of memory"); sleep_ms(s, 200); continue; }
        b->ms_frame = now_ms() - t0;
        b->valid = 1;
        pthread_rwlock_wrlock(&s->lock);
        s->front = 1 - s->front;
        pthread_rwlock_unlock(&s->lock);
        frame++;
        pthread_mutex_lock(&s->cfg_lock);
        if (last > 0) s->fps = s->fps ? 0.8 * s->fps + 0.2 * (1000 / (t0 - last)) : 1000 / (t0 - last);
        s->st_skipped = s->v4l2.skipped; s->st_retries = s->v4l2.retries;
        s->st_reopens = s->reopens > 0 ? s->reopens - 1 : 0; /* the first open is not a reopen */
        s->st_builds = s->pl.cap.builds;
        if (s->warn[0]) snprintf(s->state, sizeof s->state, "running; %s", s->warn);
        else snprintf(s->state, sizeof s->state, "running");
        pthread_mutex_unlock(&s->cfg_lock);
        last = t0;
        /* pace to the frame rate; frames the loop was too slow for are dropped, and counted */
        next += interval;
        {
            double w = next - now_ms();
            if (w > 0) sleep_ms(s, w);
            else {
                uint32_t missed = (uint32_t)(-w / interval);
                pthread_mutex_lock(&s->cfg_lock);
                s->dropped += missed;
                pthread_mutex_unlock(&s->cfg_lock);
                next += missed * interval;
                if (next < now_ms() - interval) next = now_ms();
            }
        }
    }
    if (have_trk) trk_free(&t);
    return NULL;
}

extern const char srv_page[];

static int token_ok(const ep_http_req *r, const char *token)
{
    size_t len, i, tl = strlen(token);
    const uint8_t *v = ep_http_field_value(r, "authorization", &len);
    unsigned diff = 0;
    if (!v || len != 7 + tl || v[6] != ' ') return 0;
    for (i = 0; i < 6; i++) if ((v[i] | 0x20) != (uint8_t)"bearer"[i]) return 0; /* the scheme is case-insensitive (RFC 9110) */
    for (i = 0; i < tl; i++) diff |= (unsigned)(v[7 + i] ^ (uint8_t)token[i]); /* the same time for any mismatch */
    return diff == 0;
}

static void status_json(srv *s, const srv_frame *f, char *out, size_t cap, unsigned clients)
{
    srv_cfg c;
    double fps, up;
    uint32_t dropped;
    unsigned skipped, retries, reopens, builds;
    char state[320];
    pthread_mutex_lock(&s->cfg_lock);
    c = s->cfg; fps = s->fps; dropped = s->dropped;
    skipped = s->st_skipped; retries = s->st_retries; reopens = s->st_reopens; builds = s->st_builds;
    memcpy(state, s->state, sizeof state);
    up = (now_ms() - s->start_ms) / 1000;
    pthread_mutex_unlock(&s->cfg_lock);
    snprintf(out, cap,
             "{\"frame\":%u,\"time_us\":%llu,\"fps\":%.2f,\"stage_ms\":{\"capture\":%.2f,\"fuse\":%.2f,\"sample\":%.2f,\"frame\":%.2f},"
             "\"camera\":{\"kind\":\"%s\",\"what\":\"%s\",\"state\":\"%s\",\"exposures\":%u,\"settle_skipped\":%u,\"retries\":%u,\"reopens\":%u},\"dropped\":%u,\"uptime_s\":%.1f,"
             "\"clients\":%u,\"method\":\"%s\",\"lights\":%u,\"probe\":[%u,%u],\"tables_built\":%u,\"queued_max\":%zu}\n",
             f->valid ? f->frame : 0, f->valid ? (unsigned long long)f->time_us : 0ull, fps, f->ms_capture, f->ms_fuse, f->ms_sample, f->ms_frame,
             s->kind == 2 ? "v4l2" : s->kind ? "burst" : "sim", s->what, state, f->nexp, skipped, retries, reopens, dropped, up, clients, trk_name[c.method], f->valid ? f->ls.count : 0,
             s->pw, s->ph, builds, http_queued_max());
}

/* Whether a Host value names this device on a loopback listen: 127.0.0.1, localhost or [::1],
 * with its port. */
static int local_host(const uint8_t *v, size_t len, unsigned port)
{
    static const char *const names[3] = {"127.0.0.1", "localhost", "[::1]"};
    char want[80];
    unsigned k, bare;
    for (k = 0; k < 3; k++)
        for (bare = 0; bare <= (port == 80); bare++) { /* on port 80 clients may leave the port out */
            int n = bare ? snprintf(want, sizeof want, "%s", names[k]) : snprintf(want, sizeof want, "%s:%u", names[k], port);
            size_t i;
            if (n <= 0 || (size_t)n != len) continue;
            for (i = 0; i < len && (v[i] | 0x20) == (uint8_t)(want[i] | 0x20); i++) {} /* host names are case-insensitive */
            if (i == len) return 1;
        }
    return 0;
}

/* Whether a request may go on, where a web page could have sent it: on a loopback listen its Host
 * must name this device (a page that rebinds its own name to 127.0.0.1 sends its own), and a
 * change must come from this device's page (a cross-site form sends its site as Origin). */
static const char *web_guard(const srv *s, const ep_http_req *r, int change)
{
    size_t hl, ol;
    const uint8_t *h = ep_http_field_value(r, "host", &hl), *o;
    if (s->loopback && h && !local_host(h, hl, s->port)) return "Host does not name this device (127.0.0.1, localhost or [::1] with its port): a rebound name?";
    if (change && (o = ep_http_field_value(r, "origin", &ol)) != NULL && !(h && ol == 7 + hl && !memcmp(o, "http://", 7) && !memcmp(o + 7, h, hl)))
        return "a change from another site's page (its Origin is not this device)";
    return NULL;
}

/* One complete request: its response appended to c->out. */
static void handle(srv *s, http_conn *c, const ep_http_req *r, const char *token, unsigned clients)
{
    int keep = r->keep_alive, head = r->method == EP_HTTP_HEAD;
    char text[4096];
    const char *refused = web_guard(s, r, r->method == EP_HTTP_POST);
    if (refused) { ep_http_error(403, refused, keep, http_conn_write, c); return; }
    if (r->path_len == 1 && r->path[0] == '/') {
        if (r->method == EP_HTTP_POST) { ep_http_error(405, "the page is read with GET", keep, http_conn_write, c); return; }
        http_send_text(c, 200, "text/html; charset=utf-8", srv_page, strlen(srv_page), keep, head);
        return;
    }
    if (r->path_len == 12 && !memcmp(r->path, "/status.json", 12)) {
        if (r->method == EP_HTTP_POST) { ep_http_error(405, "status is read with GET", keep, http_conn_write, c); return; }
        pthread_rwlock_rdlock(&s->lock);
        status_json(s, &s->fr[s->front], text, sizeof text, clients);
        pthread_rwlock_unlock(&s->lock);
        http_send_text(c, 200, "application/json", text, strlen(text), keep, head);
        return;
    }
    if (r->path_len == 7 && !memcmp(r->path, "/config", 7)) {
        const uint8_t *form = r->body;
        size_t flen = r->method == EP_HTTP_POST ? r->body_len : 0;
        srv_cfg cfg;
        if (r->method != EP_HTTP_POST && r->query_len) { /* a link or an image could send it */
            ep_http_error(405, "a change is a POST (form-encoded); GET only reads the configuration", keep, http_conn_write, c);
            return;
        }
        if (flen) { /* a change */
            char why[320];
            if (token && !token_ok(r, token)) { ep_http_error(401, "a configuration change needs Authorization: Bearer TOKEN", keep, http_conn_write, c); return; }
            pthread_mutex_lock(&s->cfg_lock);
            cfg = s->cfg;
            if (cfg_form(&cfg, form, flen, why, sizeof why)) {
                pthread_mutex_unlock(&s->cfg_lock);
                ep_http_error(400, why, keep, http_conn_write, c);
                return;
            }
            s->cfg = cfg;
            s->cfg_version++;
            pthread_mutex_unlock(&s->cfg_lock);
        } else {
            pthread_mutex_lock(&s->cfg_lock);
            cfg = s->cfg;
            pthread_mutex_unlock(&s->cfg_lock);
        }
        http_send_text(c, 200, "application/json", text, cfg_json(&cfg, text, sizeof text), keep, head);
        return;
    }
    {
        ep_http_frame hf;
        ep_err e;
        size_t mark = http_conn_mark(c);
        static uint8_t scratch[1600 * 160]; /* the text forms of up to 1024 lights (about 150 bytes a JSON light); only the HTTP thread uses it */
        pthread_rwlock_rdlock(&s->lock);
        {
            const srv_frame *f = &s->fr[s->front];
            memset(&hf, 0, sizeof hf);
            if (f->valid) {
                hf.lights = &f->ls; hf.probe = &f->probe;
                hf.tree_bin = f->tree_len ? f->tree : NULL; hf.tree_len = f->tree_len;
                hf.frame = f->frame; hf.time_us = f->time_us;
            }
            hf.text = scratch; hf.text_cap = sizeof scratch;
            e = ep_http_data(r, &hf, keep, http_conn_write, c);
        }
        pthread_rwlock_unlock(&s->lock);
        if (e == EP_E_EMPTY) ep_http_error(404, "no such resource (/, /lights.json, /lights.csv, /lights.bin, /probe.hdr, /q2tree.bin, /status.json, /config)", keep, http_conn_write, c);
        else if (e != EP_OK) { http_conn_rollback(c, mark); ep_http_error(500, ep_strerror(e), 0, http_conn_write, c); http_conn_close_after(c); }
    }
}

typedef struct { srv *s; const char *token; } srv_http;

static void srv_handle(void *ctx, http_conn *c, const ep_http_req *r, unsigned clients)
{
    srv_http *h = ctx;
    handle(h->s, c, r, h->token, clients);
}

/* The simulated camera's scene: a map (or the built-in room) and a scenario (or the room's
 * flashlight), seen by the --sensor size (320x240), auto-bracketed. 0, or 1 after saying why. */
static int sim_scene(srv *sv, const char *file, const char *scen, char *what, size_t cap)
{
    if (*file) { if (!(sv->map = load_map(file, 0, &sv->mw, &sv->mh))) return 1; }
    else { sv->mw = 512; sv->mh = 256; if (!(sv->map = scene_room(sv->mw, sv->mh))) return fail("out of memory"); }
    if (scen) {
        static scn sc;
        int id = scn_find(scen);
        if (id < 0) { free(sv->map); sv->map = NULL; return fail("--camera sim:FILE:SCENARIO: the scenario is flashlight, swing, onoff, local, flicker or noise, not '%s'", scen); }
        scn_setup(&sc, id, sv->map, sv->mw, sv->mh);
        sv->cam = sc.cam;
        snprintf(what, cap, "the simulated camera on %s: %s", file, sc.what);
    } else {
        sim_default(&sv->cam);
        sv->cam.fps = 10;
        /* the built-in room's flashlight, carried round at 60° from the zenith, a turn in 12 s */
        sv->cam.nsrc = 1;
        memset(&sv->cam.src[0], 0, sizeof sv->cam.src[0]);
        sv->cam.src[0].theta_deg = 60; sv->cam.src[0].radius_deg = 4;
        sv->cam.src[0].rgb[0] = 900; sv->cam.src[0].rgb[1] = 850; sv->cam.src[0].rgb[2] = 700;
        sv->cam.src[0].kind = SIM_MOVE; sv->cam.src[0].rate_hz = 1 / 12.0;
        snprintf(what, cap, "the simulated camera on %s, with a flashlight carried round it", *file ? file : "the built-in room (a window with sky, two ceiling lamps)");
    }
    /* the sensor scaled from the simulator's 640x480 (320x240 by default: rendered four times
       faster, and still about 1.3 sensor pixels a degree for the 1° probe) */
    {
        double k = (double)sv->sensor_w / sv->cam.w;
        sv->cam.w = (int)sv->sensor_w; sv->cam.h = (int)sv->sensor_h;
        sv->cam.cx = (sv->cam.cx + 0.5) * k - 0.5; sv->cam.cy = (sv->cam.cy + 0.5) * k - 0.5; sv->cam.f *= k;
    }
    sim_auto_bracket(&sv->cam, sv->map, sv->mw, sv->mh);
    if (sim_renderer_init(&sv->rend, &sv->cam, sv->map, sv->mw, sv->mh)) { free(sv->map); sv->map = NULL; return fail("out of memory"); }
    { /* the calibration, once: the lens, the response and the scale of the gain just chosen */
        char text[16384];
        unsigned line;
        const char *why;
        if (!sim_calib_text(&sv->cam, text, sizeof text, 1) || ep_calib_parse(&sv->cal, text, strlen(text), 0, &line, &why) != EP_OK) {
            free(sv->map); sv->map = NULL;
            return fail("the simulated camera's calibration does not parse");
        }
    }
    return 0;
}

static const char serve_usage[] =
    "serve [--camera sim[:FILE.hdr[:SCENARIO]]|burst:DIR] [--listen ADDR:PORT] [--token T] [--insecure] [--method M] [-n N|auto] [--fps F] [--probe WxH] [--sensor WxH]";

int cmd_serve(int argc, char **argv)
{
    static srv s;
    srv_http hs;
    const char *camera = "sim", *listen_at = "127.0.0.1:8080", *token = NULL, *calib = NULL;
    struct sockaddr_in addr;
    int i, lfd, r = 0, insecure = 0;
    char what[600];
    memset(&s, 0, sizeof s);
    cfg_defaults(&s.cfg);
    s.pw = 360; s.ph = 90;
    pipeline_cfg_default(&s.pcfg);
    s.sensor_w = 320; s.sensor_h = 240;
    for (i = 0; i < argc; i++) {
        char why[320];
        const char *bad = NULL;
        if (!strcmp(argv[i], "--camera") && i + 1 < argc) camera = argv[++i];
        else if (!strcmp(argv[i], "--listen") && i + 1 < argc) listen_at = argv[++i];
        else if (!strcmp(argv[i], "--calib") && i + 1 < argc) calib = argv[++i];
        else if (!strcmp(argv[i], "--token") && i + 1 < argc) { token = argv[++i]; if (!*token) return fail("--token is empty"); }
        else if (!strcmp(argv[i], "--insecure")) insecure = 1;
        else if (!strcmp(argv[i], "--method") && i + 1 < argc) bad = cfg_set(&s.cfg, "method", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "-n") && i + 1 < argc) bad = cfg_set(&s.cfg, "n", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--fps") && i + 1 < argc) bad = cfg_set(&s.cfg, "fps", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--tolerance") && i + 1 < argc) bad = cfg_set(&s.cfg, "tolerance", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--max") && i + 1 < argc) bad = cfg_set(&s.cfg, "max", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--probe") && i + 1 < argc) {
            unsigned w, h;
            char extra;
            if (sscanf(argv[++i], "%ux%u%c", &w, &h, &extra) != 2 || w < 8 || h < 2 || w > 720 || (size_t)w * h > EP_MAX_PROBE_PX)
                return fail("--probe wants WxH, 8 to 720 wide and at most %d pixels, not '%s'", EP_MAX_PROBE_PX, argv[i]);
            s.pw = w; s.ph = h;
        } else if (!strcmp(argv[i], "--sensor") && i + 1 < argc) {
            unsigned w, h;
            char extra;
            if (sscanf(argv[++i], "%ux%u%c", &w, &h, &extra) != 2 || w < 32 || w > 1280 || h * 4 != w * 3)
                return fail("--sensor wants the simulated sensor as WxH, 4:3, 32 to 1280 wide (320x240), not '%s'", argv[i]);
            s.sensor_w = w; s.sensor_h = h;
        } else return fail("serve: unknown option '%s'\nusage: envprobe %s", argv[i], serve_usage);
        if (bad) return fail("%s", bad);
    }
    {
        char why[320];
        if (cfg_check(&s.cfg, why, sizeof why)) return fail("%s", why);
    }
    if (!http_parse_listen(listen_at, &addr)) return fail("--listen wants an IPv4 ADDR:PORT such as 127.0.0.1:8080, not '%s'", listen_at);
    if ((ntohl(addr.sin_addr.s_addr) >> 24) != 127 && !token && !insecure) /* other machines could change it, and read the camera's view */
        return fail("--listen %s is reachable from other machines: give --token T (changes then need it), or --insecure to serve without one", listen_at);
    /* the camera */
    s.pcfg.pw = (uint16_t)s.pw; s.pcfg.ph = (uint16_t)s.ph;
    if (!strncmp(camera, "burst:", 6)) {
        s.kind = 1; s.burst_dir = camera + 6;
        if (burst_load(s.burst_dir, &s.bst)) return 1;
        snprintf(what, sizeof what, "the burst in %s, loaded once and fused again each frame", s.burst_dir);
    } else if (!strncmp(camera, "sim", 3) && (!camera[3] || camera[3] == ':')) {
        char file[512] = "";
        const char *scen = NULL;
        const char *spec = strchr(camera, ':');
        if (spec) {
            const char *c2 = strchr(++spec, ':');
            size_t fl = c2 ? (size_t)(c2 - spec) : strlen(spec);
            if (fl >= sizeof file) return fail("--camera: the file name is too long");
            memcpy(file, spec, fl); file[fl] = 0;
            scen = c2 ? c2 + 1 : NULL;
        }
        if (sim_scene(&s, file, scen, what, sizeof what)) return 1;
    } else if (!strncmp(camera, "v4l2:", 5) || !strncmp(camera, "v4l2-emu", 8)) {
        int emulated = camera[4] == '-';
        s.kind = 2;
        if (emulated) { /* the emulated device: the simulated camera behind the V4L2 protocol */
            v4l2_emu_cfg ec;
            const char *p = camera + 8;
            char text[16384];
            unsigned line;
            const char *why;
            memset(&ec, 0, sizeof ec);
            ec.fourcc = V4L2_PIX_FMT_YUYV; ec.latency = 2; ec.eagain_every = 7;
            while (*p == ':') {
                p++;
                if (!strncmp(p, "yuyv", 4)) { ec.fourcc = V4L2_PIX_FMT_YUYV; p += 4; }
                else if (!strncmp(p, "uyvy", 4)) { ec.fourcc = V4L2_PIX_FMT_UYVY; p += 4; }
                else if (!strncmp(p, "rgb24", 5)) { ec.fourcc = V4L2_PIX_FMT_RGB24; p += 5; }
                else if (!strncmp(p, "mjpeg", 5)) { ec.fourcc = V4L2_PIX_FMT_MJPEG; p += 5; }
                else if (!strncmp(p, "noexposure", 10)) { ec.no_exposure = 1; p += 10; }
                else if (!strncmp(p, "unplug=", 7)) { ec.unplug_after = (unsigned)strtoul(p + 7, (char **)&p, 10); ec.unplug_opens = 3; }
                else return fail("--camera v4l2-emu[:yuyv|uyvy|rgb24|mjpeg][:noexposure][:unplug=FRAMES], not '%s'", camera);
            }
            if (*p) return fail("--camera v4l2-emu[:yuyv|uyvy|rgb24|mjpeg][:noexposure][:unplug=FRAMES], not '%s'", camera);
            if (sim_scene(&s, "", NULL, what, sizeof what)) return 1;
            { /* the bracket in the device's range (100 µs steps, at most 1 s): the longest 0.5 s, the gain to match */
                double k = 0.5 / s.cam.times[0];
                unsigned j;
                for (j = 0; j < s.cam.nexp; j++) s.cam.times[j] *= k;
                s.cam.gain /= k;
            }
            ec.cam = s.cam; ec.map = s.map; ec.mw = s.mw; ec.mh = s.mh;
            v4l2_emu_setup(&ec);
            s.v4l2_sys = &v4l2_emu_sys;
            snprintf(s.v4l2_path, sizeof s.v4l2_path, "%s", V4L2_EMU_PATH);
            if (!sim_calib_text(&s.cam, text, sizeof text, 1) || ep_calib_parse(&s.cal, text, strlen(text), 0, &line, &why) != EP_OK)
                return fail("the emulated camera's calibration does not parse");
            snprintf(what, sizeof what, "an emulated V4L2 device (%s) rendering the built-in room with its flashlight", camera[8] ? camera + 9 : "yuyv");
        } else {
            s.v4l2_sys = &v4l2_kernel;
            snprintf(s.v4l2_path, sizeof s.v4l2_path, "%s", camera + 5);
            /* until configured: three exposures 8x apart, 11 stops with an 8-bit sensor's 8 */
            s.cam.nexp = 3; s.cam.times[0] = 1 / 30.0; s.cam.times[1] = 1 / 240.0; s.cam.times[2] = 1 / 1920.0;
            if (!calib) return fail("--camera v4l2: needs --calib FILE, the lens and response of the camera (see envprobe fuse and calibrate-response)");
            {
                size_t len;
                uint8_t *text = slurp(calib, &len);
                unsigned line;
                const char *why;
                if (!text) return fail("%s: %s", calib, strerror(errno));
                if (ep_calib_parse(&s.cal, (const char *)text, len, 0, &line, &why) != EP_OK) { free(text); return fail("%s:%u: %s", calib, line, why); }
                free(text);
            }
            snprintf(what, sizeof what, "the V4L2 camera %s", s.v4l2_path);
        }
        if (v4l2_open(&s.v4l2, s.v4l2_sys, s.v4l2_path, s.cal.lens.w ? s.cal.lens.w : 640, s.cal.lens.h ? s.cal.lens.h : 480)) {
            free(s.map);
            return fail("%s", s.v4l2.why);
        }
        s.v4l2_up = 1; s.reopens = 1;
        if (s.v4l2.w != s.cal.lens.w || s.v4l2.h != s.cal.lens.h) {
            unsigned w = s.v4l2.w, h = s.v4l2.h;
            v4l2_close(&s.v4l2); free(s.map);
            return fail("%s gives %ux%u frames, the calibration is for %ux%u", s.v4l2_path, w, h, (unsigned)s.cal.lens.w, (unsigned)s.cal.lens.h);
        }
    } else return fail("--camera is sim[:FILE.hdr[:SCENARIO]], burst:DIR, v4l2:/dev/videoN (with --calib FILE) or v4l2-emu[:FORMAT], not '%s'", camera);
    s.what = what;
    /* the socket */
    {
        char why[300];
        if ((lfd = http_listen(listen_at, &addr, why, sizeof why)) < 0) { free(s.map); return fail("%s", why); }
        s.port = ntohs(addr.sin_port);
        s.loopback = (ntohl(addr.sin_addr.s_addr) >> 24) == 127;
    }
    http_signals(on_signal);
    srv_stop = 0;
    pthread_rwlock_init(&s.lock, NULL);
    pthread_mutex_init(&s.cfg_lock, NULL);
    s.start_ms = now_ms();
    snprintf(s.state, sizeof s.state, "starting");
    if (pthread_create(&s.thread, NULL, camera_loop, &s)) { close(lfd); free(s.map); return fail("cannot start the camera thread"); }
    {
        char ip[32];
        char n[16];
        if (s.cfg.n) snprintf(n, sizeof n, "%u", s.cfg.n); else snprintf(n, sizeof n, "auto");
        inet_ntop(AF_INET, &addr.sin_addr, ip, sizeof ip);
        printf("envprobe serve: http://%s:%u/\n  camera: %s\n  method %s, %s lights, %ux%u probe%s; Ctrl-C stops\n", ip, ntohs(addr.sin_port), what,
               trk_name[s.cfg.method], n, s.pw, s.ph, token ? "; a configuration change needs the token" : "");
        fflush(stdout);
    }
    hs.s = &s; hs.token = token;
    r = http_run(lfd, &srv_stop, srv_handle, &hs);
    printf("envprobe serve: stopping\n");
    fflush(stdout);
    pthread_mutex_lock(&s.cfg_lock);
    s.quit = 1;
    pthread_mutex_unlock(&s.cfg_lock);
    pthread_join(s.thread, NULL);
    close(lfd);
    for (i = 0; i < 2; i++) { free(s.fr[i].probe.px); free(s.fr[i].ls.light); free(s.fr[i].tree); }
    for (i = 0; i < EP_MAX_FRAMES; i++) free(s.frames[i]);
    pipeline_free(&s.pl);
    burst_free(&s.bst);
    sim_renderer_free(&s.rend);
    if (s.kind == 2 && s.v4l2_up) v4l2_close(&s.v4l2);
    free(s.map);
    pthread_rwlock_destroy(&s.lock);
    pthread_mutex_destroy(&s.cfg_lock);
    return r;
}
