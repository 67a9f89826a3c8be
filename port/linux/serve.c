/* The device server: a camera loop in its own thread produces frames into a double buffer,
 * and the main thread answers HTTP from the latest complete frame through the core's
 * responder, over poll(). A response is written whole into its connection's own buffer while
 * the frame is held for reading, so a slow client holds nothing but its own buffer. */
#include "serve.h"
#include "cli.h"
#include "http.h"
#include "track.h"
#include "config.h"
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

/* Guessing the token: an address that has sent a few wrong tokens has each further check wait
 * for a turn in one queue shared by all such addresses, a turn every 250 ms and first come first
 * served, so all of them together guess at most 4 times a second whatever connections they open,
 * and a right token waits only for the turns queued before it. Past 64 addresses with wrong
 * tokens, the others share one record; a wait past 5 s is refused (429) rather than held. */
#define SRV_GUESS_FREE 3            /* wrong tokens an address may send before its checks queue */
#define SRV_GUESS_MS 250            /* one queued check per this, for all such addresses together */
#define SRV_GUESS_WAIT_MS 5000      /* a longer wait is refused with 429 and the connection closed */
#define SRV_GUESS_FORGET_MS 60000   /* an address without a wrong token for this long starts afresh */
#define SRV_GUESS_ADDRS 64          /* addresses remembered at once; beyond, the others share one */
typedef struct { uint32_t addr; unsigned fails; double last_ms; } srv_guess;
#define SRV_MAX_ALLOW 8             /* --allow-origin and --allow-host entries, each */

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
    unsigned port;              /* the port it listens on */
    const char *allow_origin[SRV_MAX_ALLOW]; /* --allow-origin: pages elsewhere that may read the camera's view and change the device */
    const char *allow_host[SRV_MAX_ALLOW];   /* --allow-host: names the device is reached by, besides its address */
    unsigned n_origins, n_hosts;
    ep_http_cache bodies;       /* the HTTP thread's alone: each body encoded once a frame */
    srv_guess guess[SRV_GUESS_ADDRS + 1]; /* the HTTP thread's alone: wrong tokens by address, the last the others' */
    double guess_turn;          /* the HTTP thread's alone: the next free turn of the guessers' queue */
    unsigned token_failures;    /* the HTTP thread's alone */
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

/* Address a's record of wrong tokens: its own, a free one with take, or the others' shared one. */
static srv_guess *guess_of(srv *s, uint32_t a, double t, int take)
{
    srv_guess *g = s->guess, *free_one = NULL;
    unsigned k;
    for (k = 0; k <= SRV_GUESS_ADDRS; k++) /* the last is the others' */
        if (g[k].fails && t - g[k].last_ms > SRV_GUESS_FORGET_MS) g[k].fails = 0;
    for (k = 0; k < SRV_GUESS_ADDRS; k++) {
        if (g[k].fails && g[k].addr == a) return &g[k];
        if (!g[k].fails && !free_one) free_one = &g[k];
    }
    if (take && free_one) { free_one->addr = a; return free_one; }
    return &g[SRV_GUESS_ADDRS];
}

/* Whether a change's token is right (in *ok); 1 when the request waits for its turn instead (or
 * was refused, 429): the check of an address past SRV_GUESS_FREE wrong tokens takes the next turn
 * of the queue, and is made when the deferred request comes back. */
static int token_check(srv *s, http_conn *c, const ep_http_req *r, const char *token, int *ok)
{
    double t = now_ms();
    uint32_t a = http_conn_peer(c);
    srv_guess *g = guess_of(s, a, t, 0);
    if (g->fails >= SRV_GUESS_FREE && !http_conn_resumed(c)) {
        double turn = s->guess_turn > t ? s->guess_turn : t;
        if (turn - t > SRV_GUESS_WAIT_MS) {
            ep_http_error(429, "too many wrong tokens from here: wait a few seconds", 0, http_conn_write, c);
            http_conn_close_after(c);
            return 1;
        }
        s->guess_turn = turn + SRV_GUESS_MS;
        if (turn > t) { http_conn_defer(c, turn); return 1; }
    }
    if ((*ok = token_ok(r, token)) != 0) return 0;
    g = guess_of(s, a, t, 1);
    if (g == &s->guess[SRV_GUESS_ADDRS]) g->addr = 0;
    g->fails++; g->last_ms = t; s->token_failures++;
    if (g->fails != SRV_GUESS_FREE) return 0;
    if (g->addr)
        fprintf(stderr, "envprobe serve: %u.%u.%u.%u: %d wrong tokens; its token checks now wait their turn (one every %d ms)\n",
                a >> 24, a >> 16 & 255, a >> 8 & 255, a & 255, SRV_GUESS_FREE, SRV_GUESS_MS);
    else fprintf(stderr, "envprobe serve: more than %d addresses sent wrong tokens: the others' checks now wait their turn (one every %d ms)\n",
                 SRV_GUESS_ADDRS, SRV_GUESS_MS);
    return 0;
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
             "\"clients\":%u,\"method\":\"%s\",\"lights\":%u,\"probe\":[%u,%u],\"tables_built\":%u,\"queued_max\":%zu,\"bodies_encoded\":%u,\"bodies_served\":%u,\"token_failures\":%u}\n",
             f->valid ? f->frame : 0, f->valid ? (unsigned long long)f->time_us : 0ull, fps, f->ms_capture, f->ms_fuse, f->ms_sample, f->ms_frame,
             s->kind == 2 ? "v4l2" : s->kind ? "burst" : "sim", s->what, state, f->nexp, skipped, retries, reopens, dropped, up, clients, trk_name[c.method], f->valid ? f->ls.count : 0,
             s->pw, s->ph, builds, http_queued_max(), s->bodies.encoded, s->bodies.served, s->token_failures);
}

/* Whether two bytes are equal but for the case of a letter (A-Z only). */
static int same_letter(uint8_t a, uint8_t b) { return a == b || ((a | 0x20) == (b | 0x20) && (a | 0x20) >= 'a' && (a | 0x20) <= 'z'); }

/* Whether Host value v names name with port (or name alone on port 80), without regard to case. */
static int host_is(const uint8_t *v, size_t len, const char *name, unsigned port)
{
    char want[300];
    unsigned bare;
    for (bare = 0; bare <= (port == 80); bare++) { /* on port 80 clients may leave the port out */
        int n = bare ? snprintf(want, sizeof want, "%s", name) : snprintf(want, sizeof want, "%s:%u", name, port);
        size_t i;
        if (n <= 0 || (size_t)n != len) continue;
        for (i = 0; i < len && same_letter(v[i], (uint8_t)want[i]); i++) {}
        if (i == len) return 1;
    }
    return 0;
}

/* Whether a Host value names this device as c reached it: the address it connected to, on
 * loopback also localhost and [::1], or an --allow-host name, each with the port. */
static int host_ok(const srv *s, http_conn *c, const uint8_t *v, size_t len)
{
    static const char *const loop[2] = {"localhost", "[::1]"};
    unsigned port, k;
    uint32_t a = http_conn_local(c, &port);
    char ip[20];
    if (!port) port = s->port;
    snprintf(ip, sizeof ip, "%u.%u.%u.%u", a >> 24, a >> 16 & 255, a >> 8 & 255, a & 255);
    if (host_is(v, len, ip, port)) return 1;
    for (k = 0; k < 2 && a >> 24 == 127; k++) if (host_is(v, len, loop[k], port)) return 1;
    for (k = 0; k < s->n_hosts; k++) if (host_is(v, len, s->allow_host[k], port)) return 1;
    return 0;
}

/* The --allow-origin entry that is the request's Origin, or NULL. */
static const char *origin_allowed(const srv *s, const ep_http_req *r)
{
    size_t ol, i;
    const uint8_t *o = ep_http_field_value(r, "origin", &ol);
    unsigned k;
    for (k = 0; o && k < s->n_origins; k++) {
        const char *a = s->allow_origin[k];
        if (strlen(a) != ol) continue;
        for (i = 0; i < ol && same_letter(o[i], (uint8_t)a[i]); i++) {}
        if (i == ol) return a;
    }
    return NULL;
}

/* Whether a request may go on, where a web page could have sent it: its Host must name this
 * device (a page that rebinds its own name to the device's address sends its own), and a change
 * must come from this device's page or an --allow-origin one (a cross-site form sends its site
 * as Origin). */
static const char *web_guard(const srv *s, http_conn *c, const ep_http_req *r, int change)
{
    size_t hl, ol;
    const uint8_t *h = ep_http_field_value(r, "host", &hl), *o;
    if (h && !host_ok(s, c, h, hl)) return "Host does not name this device (the address it was reached at, localhost on loopback, or an --allow-host name, with its port): a rebound name?";
    if (change && (o = ep_http_field_value(r, "origin", &ol)) != NULL && !(h && ol == 7 + hl && !memcmp(o, "http://", 7) && !memcmp(o + 7, h, hl)) && !origin_allowed(s, r))
        return "a change from another site's page (its Origin is neither this device nor given by --allow-origin)";
    return NULL;
}

/* One complete request: its response appended to c->out. */
static void handle(srv *s, http_conn *c, const ep_http_req *r, const char *token, unsigned clients)
{
    int keep = r->keep_alive, head = r->method == EP_HTTP_HEAD;
    char text[4096], cors[300];
    const char *refused = web_guard(s, c, r, r->method == EP_HTTP_POST), *origin = origin_allowed(s, r);
    if (refused) { ep_http_error(403, refused, keep, http_conn_write, c); return; }
    /* a page at an --allow-origin may read what this device serves: the answers say so */
    if (origin) snprintf(cors, sizeof cors, "Access-Control-Allow-Origin: %s\r\nVary: Origin\r\n", origin);
    if (r->method == EP_HTTP_OPTIONS) { /* a CORS preflight: such a page may send the token and a form */
        if (!origin) { ep_http_error(403, "a preflight from an origin not given by --allow-origin", keep, http_conn_write, c); return; }
        snprintf(cors + strlen(cors), sizeof cors - strlen(cors), "Access-Control-Allow-Methods: GET, HEAD, POST\r\nAccess-Control-Allow-Headers: Authorization, Content-Type\r\nAccess-Control-Max-Age: 600\r\n");
        http_send_text(c, 200, NULL, "", 0, keep, 0, cors);
        return;
    }
    if (r->path_len == 1 && r->path[0] == '/') {
        if (r->method == EP_HTTP_POST) { ep_http_error(405, "the page is read with GET", keep, http_conn_write, c); return; }
        http_send_text(c, 200, "text/html; charset=utf-8", srv_page, strlen(srv_page), keep, head, NULL);
        return;
    }
    if (r->path_len == 12 && !memcmp(r->path, "/status.json", 12)) {
        if (r->method == EP_HTTP_POST) { ep_http_error(405, "status is read with GET", keep, http_conn_write, c); return; }
        pthread_rwlock_rdlock(&s->lock);
        status_json(s, &s->fr[s->front], text, sizeof text, clients);
        pthread_rwlock_unlock(&s->lock);
        http_send_text(c, 200, "application/json", text, strlen(text), keep, head, origin ? cors : NULL);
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
            int ok = 1;
            if (token && token_check(s, c, r, token, &ok)) return; /* deferred: this address guessed wrong too often */
            if (!ok) { ep_http_error(401, "a configuration change needs Authorization: Bearer TOKEN", keep, http_conn_write, c); return; }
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
        http_send_text(c, 200, "application/json", text, cfg_json(&cfg, text, sizeof text), keep, head, origin ? cors : NULL);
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
            hf.cache = &s->bodies;
            hf.extra = origin ? cors : NULL;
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
    "serve [--camera sim[:FILE.hdr[:SCENARIO]]|burst:DIR] [--listen ADDR:PORT] [--token T] [--insecure] [--allow-origin URL] [--allow-host NAME] [--method M] [-n N|auto] [--fps F] [--probe WxH] [--sensor WxH]";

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
        else if (!strcmp(argv[i], "--allow-origin") && i + 1 < argc) {
            const char *o = argv[++i], *rest = !strncmp(o, "http://", 7) ? o + 7 : !strncmp(o, "https://", 8) ? o + 8 : NULL;
            if (!rest || !*rest || strpbrk(rest, "/?# ") || strlen(o) > 200)
                return fail("--allow-origin is a page's origin, scheme and host with any port and no path, such as http://studio.example:3000, not '%s'", o);
            if (s.n_origins == SRV_MAX_ALLOW) return fail("--allow-origin: at most %d", SRV_MAX_ALLOW);
            s.allow_origin[s.n_origins++] = o;
        } else if (!strcmp(argv[i], "--allow-host") && i + 1 < argc) {
            const char *h = argv[++i];
            if (!*h || strpbrk(h, ":/?# ") || strlen(h) > 200) return fail("--allow-host is a name the device is reached by, without a port, such as probe.local, not '%s'", h);
            if (s.n_hosts == SRV_MAX_ALLOW) return fail("--allow-host: at most %d", SRV_MAX_ALLOW);
            s.allow_host[s.n_hosts++] = h;
        }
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
    /* room for a frame's five bodies: the probe's RGBE at 4 bytes a pixel, the two text forms,
       the binary lights and a tree (a larger one is streamed) */
    s.bodies.cap = (size_t)4 * s.pw * s.ph + (512u << 10);
    s.bodies.buf = malloc(s.bodies.cap);
    if (!s.bodies.buf) s.bodies.cap = 0;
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
    free(s.bodies.buf);
    burst_free(&s.bst);
    sim_renderer_free(&s.rend);
    if (s.kind == 2 && s.v4l2_up) v4l2_close(&s.v4l2);
    free(s.map);
    pthread_rwlock_destroy(&s.lock);
    pthread_mutex_destroy(&s.cfg_lock);
    return r;
}
