/* SPDX-License-Identifier: MIT */
/* The HTTP side of a server: see http.h. */
#include "http.h"
#include "host.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define SRV_MAX_CLIENTS 256        /* connections at once; one more gets 503 and is closed */
#define SRV_HEAD_MS 5000           /* a request must arrive whole within this of its first byte (slowloris) */
#define SRV_IDLE_MS 30000          /* a kept-alive connection with nothing to do is closed after this */
#define SRV_SEND_MS 30000          /* a client that takes nothing of its response for this long is dropped */
#define SRV_OUT_MAX (16u << 20)    /* bytes a connection may have queued: the largest single response */
#define SRV_OUT_SOFT (256u << 10)  /* past this queued, its pipelined requests wait until the client reads */
#define SRV_LINGER_MS 1000         /* a closing connection reads and drops what still comes for this long */
#define SRV_LINGER_MAX (1u << 20)  /* ... or this many bytes, then closes */
#define SRV_IN (EP_MAX_HEADER_BYTES + EP_MAX_BODY)

double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}


ep_err buf_append(uint8_t **buf, size_t *used, size_t *cap, size_t max, const uint8_t *data, size_t len)
{
    if (*used + len > max) return EP_E_SPACE;
    if (*used + len > *cap) {
        size_t c = (*used + len) * 2;
        uint8_t *p = realloc(*buf, c);
        if (!p) return EP_E_SPACE;
        *buf = p; *cap = c;
    }
    memcpy(*buf + *used, data, len);
    *used += len;
    return EP_OK;
}

struct http_conn {
    int fd;
    uint8_t in[SRV_IN];
    size_t in_len;
    uint8_t *out;
    size_t out_len, out_off, out_cap;
    double first_byte_ms, active_ms;
    int closing;                /* close once the output is sent */
    double linger_ms;           /* when closing: the time it closes at, reading and dropping till then */
    size_t lingered;            /* bytes dropped so */
    uint32_t peer;              /* the client's IPv4 address, host order */
    uint32_t local;             /* the address and port it reached (host order) */
    unsigned local_port;
    double hold_ms;             /* a deferred request: nothing read or answered till then */
    int deferred;               /* the handler deferred the request it was given */
    int resumed;                /* the request now given was deferred before */
};
typedef struct http_conn conn;

static size_t queued_max; /* the HTTP thread's alone */

size_t http_queued_max(void) { return queued_max; }

ep_err http_conn_write(void *ctx, const uint8_t *data, size_t len)
{
    conn *c = ctx;
    ep_err e = buf_append(&c->out, &c->out_len, &c->out_cap, SRV_OUT_MAX, data, len);
    if (c->out_len - c->out_off > queued_max) queued_max = c->out_len - c->out_off;
    return e;
}

size_t http_conn_mark(const http_conn *c) { return c->out_len; }
void http_conn_rollback(http_conn *c, size_t mark) { c->out_len = mark; }
void http_conn_close_after(http_conn *c) { c->closing = 1; }
uint32_t http_conn_peer(const http_conn *c) { return c->peer; }
uint32_t http_conn_local(const http_conn *c, unsigned *port) { *port = c->local_port; return c->local; }
void http_conn_defer(http_conn *c, double until_ms) { c->hold_ms = until_ms; c->deferred = 1; }
int http_conn_resumed(const http_conn *c) { return c->resumed; }

void http_send_text(http_conn *c, uint16_t status, const char *type, const char *body, size_t len, int keep, int head_only, const char *extra)
{
    ep_http_resp h;
    memset(&h, 0, sizeof h);
    h.status = status; h.content_type = type; h.content_length = len; h.keep_alive = (uint8_t)keep; h.extra = extra;
    if (ep_http_head_write(&h, http_conn_write, c) == EP_OK && !head_only) http_conn_write(c, (const uint8_t *)body, len);
}

static void conn_close(conn *c)
{
    close(c->fd);
    free(c->out);
    memset(c, 0, sizeof *c);
    c->fd = -1;
}

/* Its answers sent, a closing connection sends FIN and reads until the client closes (or a
 * second or a megabyte passes): closing at once with unread input would send a reset, and a
 * reset can destroy answers the client has not read yet. */
static void conn_linger(conn *c)
{
    shutdown(c->fd, SHUT_WR);
    c->linger_ms = now_ms() + SRV_LINGER_MS;
    c->in_len = 0;
}

/* Parses and answers what c has received; returns after the first incomplete request. */
static void conn_process(conn *c, http_handler h, void *ctx, unsigned clients)
{
    /* backpressure: a client that pipelines requests without reading their answers holds at
       most SRV_OUT_SOFT and one answer, and its later requests are answered once it reads */
    while (c->in_len && !c->closing && !c->hold_ms && c->out_len - c->out_off < SRV_OUT_SOFT) {
        ep_http_req r;
        ep_err e = ep_http_parse(&r, c->in, c->in_len);
        if (e == EP_E_AGAIN) return;
        if (e != EP_OK) { ep_http_error(r.status ? r.status : 400, r.why, 0, http_conn_write, c); c->closing = 1; return; }
        h(ctx, c, &r, clients);
        if (c->deferred) { c->deferred = 0; c->resumed = 1; return; } /* given again, whole, when its hold ends */
        c->resumed = 0;
        if (!r.keep_alive) c->closing = 1;
        memmove(c->in, c->in + r.total_len, c->in_len - r.total_len);
        c->in_len -= r.total_len;
        c->first_byte_ms = c->in_len ? now_ms() : 0;
    }
}

int http_parse_listen(const char *s, struct sockaddr_in *a)
{
    char host[64];
    const char *colon = strrchr(s, ':');
    long port;
    if (!colon || (size_t)(colon - s) >= sizeof host || !parse_count(colon + 1, 0, 65535, &port)) return 0;
    memcpy(host, s, (size_t)(colon - s));
    host[colon - s] = 0;
    memset(a, 0, sizeof *a);
    a->sin_family = AF_INET;
    a->sin_port = htons((uint16_t)port);
    return inet_pton(AF_INET, host, &a->sin_addr) == 1;
}

int http_listen(const char *at, struct sockaddr_in *bound, char *why, size_t cap)
{
    socklen_t alen = sizeof *bound;
    int lfd, one = 1;
    if (!http_parse_listen(at, bound)) { snprintf(why, cap, "not an IPv4 ADDR:PORT such as 127.0.0.1:8080: '%s'", at); return -1; }
    if ((lfd = socket(AF_INET, SOCK_STREAM, 0)) < 0) { snprintf(why, cap, "socket: %s", strerror(errno)); return -1; }
    setsockopt(lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (bind(lfd, (struct sockaddr *)bound, sizeof *bound) || listen(lfd, 128) || getsockname(lfd, (struct sockaddr *)bound, &alen)) {
        snprintf(why, cap, "cannot listen on %s: %s", at, strerror(errno));
        close(lfd);
        return -1;
    }
    fcntl(lfd, F_SETFL, O_NONBLOCK);
    return lfd;
}

int http_run(int lfd, volatile sig_atomic_t *stop, http_handler h, void *ctx)
{
    static conn cs[SRV_MAX_CLIENTS];
    struct pollfd pfd[SRV_MAX_CLIENTS + 1];
    int i, r = 0, starved = 0;
    double accept_after = 0; /* with no descriptor to spare: the listening socket rests till then */
    /* a descriptor held back: when accept() finds none left, it is let go to take the
       connection, answer 503 and close it, since a connection left in the backlog would wake
       poll at once, forever (a busy loop), and its client would wait for nothing */
    int reserve = open("/dev/null", O_RDONLY);
    for (i = 0; i < SRV_MAX_CLIENTS; i++) cs[i].fd = -1;
    while (!*stop) {
        int np = 0, k, nclients = 0;
        double t = now_ms();
        if (reserve < 0) reserve = open("/dev/null", O_RDONLY); /* taken back as soon as one is free */
        pfd[np].fd = lfd; pfd[np].events = t < accept_after ? 0 : POLLIN; np++;
        for (i = 0; i < SRV_MAX_CLIENTS; i++) {
            conn *c = &cs[i];
            if (c->fd < 0) continue;
            nclients++;
            if (c->linger_ms) { /* closing: only reading, until it is time */
                if (t > c->linger_ms || c->lingered > SRV_LINGER_MAX) { conn_close(c); continue; }
                pfd[np].fd = c->fd; pfd[np].events = POLLIN; np++;
                continue;
            }
            if (c->hold_ms) { /* a deferred request: given to the handler again when its time comes */
                if (t < c->hold_ms) continue;
                c->hold_ms = 0;
                c->first_byte_ms = t; /* its head's timeout starts again */
                if (c->out_off == c->out_len) conn_process(c, h, ctx, (unsigned)nclients);
            }
            /* timeouts: a head that dribbles in, an idle keep-alive, a client that reads nothing */
            if ((c->first_byte_ms && t - c->first_byte_ms > SRV_HEAD_MS && c->out_off == c->out_len) ||
                (!c->in_len && c->out_off == c->out_len && t - c->active_ms > SRV_IDLE_MS) ||
                (c->out_off < c->out_len && t - c->active_ms > SRV_SEND_MS)) {
                if (c->first_byte_ms && c->out_off == c->out_len) { /* tell a slow sender why, best effort */
                    ssize_t w;
                    c->out_len = c->out_off = 0;
                    ep_http_error(408, "the request did not arrive in time", 0, http_conn_write, c);
                    w = send(c->fd, c->out, c->out_len, MSG_DONTWAIT);
                    (void)w;
                }
                conn_close(c);
                continue;
            }
            pfd[np].fd = c->fd;
            pfd[np].events = (short)(c->out_off < c->out_len ? POLLOUT : (c->closing ? 0 : POLLIN));
            np++;
        }
        if (poll(pfd, (nfds_t)np, 100) < 0) { if (errno == EINTR) continue; r = fail("poll: %s", strerror(errno)); break; }
        if (pfd[0].revents & POLLIN) {
            for (;;) { /* accept all that wait */
                struct sockaddr_in pa;
                socklen_t pl = sizeof pa;
                int fd = accept(lfd, (struct sockaddr *)&pa, &pl), full = 0;
                if (fd < 0 && (errno == EMFILE || errno == ENFILE) && reserve >= 0) {
                    close(reserve);
                    fd = accept(lfd, (struct sockaddr *)&pa, &pl);
                    reserve = fd < 0 ? open("/dev/null", O_RDONLY) : -1; /* else once fd is closed below */
                    full = 1;
                    if (!starved++) fprintf(stderr, "envprobe serve: out of file descriptors: new connections get 503 (raise ulimit -n)\n");
                } else if (fd >= 0) starved = 0;
                else if (errno == EMFILE || errno == ENFILE) { accept_after = now_ms() + 100; break; } /* none to spare: rest, not spin */
                if (fd < 0) break;
                fcntl(fd, F_SETFL, O_NONBLOCK);
                for (i = 0; i < SRV_MAX_CLIENTS && cs[i].fd >= 0; i++) {}
                if (full || i == SRV_MAX_CLIENTS) { /* full: say so, and close */
                    uint8_t busy[512];
                    ep_buf b = {busy, sizeof busy, 0};
                    if (ep_http_error(503, full ? "out of file descriptors" : "too many connections", 0, ep_buf_write, &b) == EP_OK) {
                        ssize_t w = send(fd, busy, b.len, MSG_DONTWAIT);
                        (void)w;
                    }
                    close(fd);
                    if (full) reserve = open("/dev/null", O_RDONLY); /* the descriptor just freed */
                    continue;
                }
                memset(&cs[i], 0, sizeof cs[i]);
                cs[i].fd = fd;
                cs[i].peer = pa.sin_family == AF_INET ? ntohl(pa.sin_addr.s_addr) : 0;
                pl = sizeof pa;
                if (!getsockname(fd, (struct sockaddr *)&pa, &pl) && pa.sin_family == AF_INET) { /* the address the client reached */
                    cs[i].local = ntohl(pa.sin_addr.s_addr);
                    cs[i].local_port = ntohs(pa.sin_port);
                }
                cs[i].active_ms = now_ms();
                nclients++;
            }
        }
        for (k = 1; k < np; k++) {
            conn *c = NULL;
            for (i = 0; i < SRV_MAX_CLIENTS; i++) if (cs[i].fd == pfd[k].fd) { c = &cs[i]; break; }
            if (!c || !pfd[k].revents) continue;
            if (pfd[k].revents & (POLLERR | POLLHUP | POLLNVAL) && !(pfd[k].revents & (POLLIN | POLLOUT))) { conn_close(c); continue; }
            if (c->linger_ms) { /* dropped: the answers are all sent */
                ssize_t got = recv(c->fd, c->in, sizeof c->in, 0);
                if (got == 0 || (got < 0 && errno != EAGAIN && errno != EINTR)) conn_close(c);
                else if (got > 0) c->lingered += (size_t)got;
                continue;
            }
            if (pfd[k].revents & POLLIN) {
                ssize_t got = recv(c->fd, c->in + c->in_len, sizeof c->in - c->in_len, 0);
                if (got <= 0) { if (got < 0 && (errno == EAGAIN || errno == EINTR)) continue; conn_close(c); continue; }
                if (!c->in_len) c->first_byte_ms = now_ms();
                c->in_len += (size_t)got;
                c->active_ms = now_ms();
                conn_process(c, h, ctx, (unsigned)nclients);
            }
            if (c->fd >= 0 && c->out_off < c->out_len) {
                ssize_t w = send(c->fd, c->out + c->out_off, c->out_len - c->out_off, MSG_DONTWAIT);
                if (w < 0 && errno != EAGAIN && errno != EINTR) { conn_close(c); continue; }
                if (w > 0) { c->out_off += (size_t)w; c->active_ms = now_ms(); }
                if (c->out_off == c->out_len) {
                    c->out_off = c->out_len = 0;
                    if (c->closing) { conn_linger(c); continue; }
                    conn_process(c, h, ctx, (unsigned)nclients); /* requests that came pipelined */
                }
            }
        }
    }
    for (i = 0; i < SRV_MAX_CLIENTS; i++) if (cs[i].fd >= 0) conn_close(&cs[i]);
    if (reserve >= 0) close(reserve);
    return r;
}

void http_signals(void (*on_stop)(int))
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN); /* a client that goes away is an error from send, not a signal */
}
