/* SPDX-License-Identifier: MIT */
/* The device server: a camera loop in its own thread produces frames into a double buffer,
 * and the main thread answers HTTP from the latest complete frame through the core's
 * responder, over poll(). A response is written whole into its connection's own buffer while
 * the frame is held for reading, so a slow client holds nothing but its own buffer. */
#include "serve.h"
#include "host.h"
#include "http.h"
#include "track.h"
#include "pipeline.h"

#include <arpa/inet.h>
#include <errno.h>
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

typedef struct {
    /* the camera, and the capture pipeline (the camera thread's alone) */
    port_camera *cam;
    const char *what;           /* for the page and /status.json */
    unsigned pw, ph;
    unsigned st_skipped, st_retries, st_reopens; /* the camera's counters for /status.json, under cfg_lock */
    unsigned st_builds;         /* the capture tables built so far, under cfg_lock: once per calibration */
    pipeline pl;
    ep_capture_cfg pcfg;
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
    const char *allow_origin[SERVE_MAX_ALLOW]; /* pages elsewhere that may read the camera's view and change the device */
    const char *allow_host[SERVE_MAX_ALLOW];   /* names the device is reached by, besides its address */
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

/* One burst from the camera through the capture pipeline into s->pl's probe and map; 0 or 1 with
 * the reason in s->state. */
static int capture(srv *s, const srv_cfg *c, double t_s, srv_frame *f)
{
    double t0 = now_ms(), t1;
    port_burst b;
    char why[300];
    if (s->cam->burst(s->cam, t_s, c->times, c->nexp, &b, why, sizeof why)) { srv_state(s, "%s", why); return 1; }
    t1 = now_ms();
    f->ms_capture = t1 - t0;
    if (pipeline_setup(&s->pl, &s->cam->cal, &s->pcfg) ||
        pipeline_burst(&s->pl, b.frames, b.stride, b.format, b.times, b.n, 1, 0, s->warn, sizeof s->warn)) {
        srv_state(s, "%s", "fusion failed (see the server's log)");
        return 1;
    }
    f->ms_fuse = now_ms() - t1;
    f->nexp = b.n;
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
            o.order = s->pcfg.order; /* the capture's map, handed to the sampler */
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
        s->st_skipped = s->cam->skipped; s->st_retries = s->cam->retries; s->st_reopens = s->cam->reopens;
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
             "\"clients\":%u,\"method\":\"%s\",\"lights\":%u,\"probe\":[%u,%u],\"fusion\":\"%s\",\"tables_built\":%u,\"queued_max\":%zu,\"bodies_encoded\":%u,\"bodies_served\":%u,\"token_failures\":%u}\n",
             f->valid ? f->frame : 0, f->valid ? (unsigned long long)f->time_us : 0ull, fps, f->ms_capture, f->ms_fuse, f->ms_sample, f->ms_frame,
             s->cam->kind, s->what, state, f->nexp, skipped, retries, reopens, dropped, up, clients, trk_name[c.method], f->valid ? f->ls.count : 0,
             s->pw, s->ph, s->pcfg.taps == EP_TAPS_NEAREST ? "fast" : "area", builds, http_queued_max(), s->bodies.encoded, s->bodies.served, s->token_failures);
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
        static char scratch[1600 * 160]; /* the text forms of up to 1024 lights (about 150 bytes a JSON light); only the HTTP thread uses it */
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

int serve_check(const serve_opts *o)
{
    struct sockaddr_in addr;
    char why[320];
    if (cfg_check(&o->cfg, why, sizeof why)) return fail("%s", why);
    if (!http_parse_listen(o->listen_at, &addr)) return fail("--listen wants an IPv4 ADDR:PORT such as 127.0.0.1:8080, not '%s'", o->listen_at);
    if ((ntohl(addr.sin_addr.s_addr) >> 24) != 127 && !o->token && !o->insecure) /* other machines could change it, and read the camera's view */
        return fail("--listen %s is reachable from other machines: give --token T (changes then need it), or --insecure to serve without one", o->listen_at);
    return 0;
}

int serve_run(const serve_opts *o, port_camera *cam)
{
    static srv s;
    srv_http hs;
    struct sockaddr_in addr;
    int i, lfd, r = 0;
    memset(&s, 0, sizeof s);
    s.cfg = o->cfg;
    s.pw = o->pw; s.ph = o->ph;
    s.cam = cam; s.what = o->what;
    if (o->fast) pipeline_cfg_fast(&s.pcfg); else pipeline_cfg_default(&s.pcfg);
    s.pcfg.pw = (uint16_t)s.pw; s.pcfg.ph = (uint16_t)s.ph;
    memcpy(s.allow_origin, o->allow_origin, sizeof s.allow_origin); s.n_origins = o->n_origins;
    memcpy(s.allow_host, o->allow_host, sizeof s.allow_host); s.n_hosts = o->n_hosts;
    if (serve_check(o)) return 1;
    {
        char why[300];
        if ((lfd = http_listen(o->listen_at, &addr, why, sizeof why)) < 0) return fail("%s", why);
        s.port = ntohs(addr.sin_port);
    }
    http_signals(on_signal);
    srv_stop = 0;
    pthread_rwlock_init(&s.lock, NULL);
    pthread_mutex_init(&s.cfg_lock, NULL);
    s.start_ms = now_ms();
    snprintf(s.state, sizeof s.state, "starting");
    if (pthread_create(&s.thread, NULL, camera_loop, &s)) { close(lfd); return fail("cannot start the camera thread"); }
    {
        char ip[32];
        char n[16];
        if (s.cfg.n) snprintf(n, sizeof n, "%u", s.cfg.n); else snprintf(n, sizeof n, "auto");
        inet_ntop(AF_INET, &addr.sin_addr, ip, sizeof ip);
        printf("envprobe serve: http://%s:%u/\n  camera: %s\n  method %s, %s lights, %ux%u probe%s; Ctrl-C stops\n", ip, ntohs(addr.sin_port), s.what,
               trk_name[s.cfg.method], n, s.pw, s.ph, o->token ? "; a configuration change needs the token" : "");
        fflush(stdout);
    }
    hs.s = &s; hs.token = o->token;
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
    pipeline_free(&s.pl);
    free(s.bodies.buf);
    pthread_rwlock_destroy(&s.lock);
    pthread_mutex_destroy(&s.cfg_lock);
    return r;
}
