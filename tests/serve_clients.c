/* SPDX-License-Identifier: MIT */
/* Clients against a running `envprobe serve` (tests/serve.sh starts it): many at once, a
 * slowloris, a client that never reads, a malformed request, more connections than the
 * server takes. Usage: serve_clients PORT. Waits are functional limits with wide margins
 * (what must happen eventually), never speed targets. */
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "check.h"

static int port;

/* A GET of path with a Host that names the server (one that does not is refused, 403), into req. */
static size_t get_req(char *req, size_t cap, const char *path)
{
    int n = snprintf(req, cap, "GET %s HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n", path, port);
    return n > 0 && (size_t)n < cap ? (size_t)n : 0;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec / 1e9;
}

static void nap_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

/* A connection to the server from loopback address src (host order; 0: any). */
static int dial_from(uint32_t src)
{
    struct sockaddr_in a;
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    memset(&a, 0, sizeof a);
    if (fd >= 0 && src) {
        a.sin_family = AF_INET;
        a.sin_addr.s_addr = htonl(src);
        if (bind(fd, (struct sockaddr *)&a, sizeof a)) { close(fd); return -1; }
        memset(&a, 0, sizeof a);
    }
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(0x7F000001);
    if (fd < 0 || connect(fd, (struct sockaddr *)&a, sizeof a)) { if (fd >= 0) close(fd); return -1; }
    return fd;
}

static int dial(void) { return dial_from(0); }

/* A POST /config of body with the bearer token tok, into req. */
static size_t post_req(char *req, size_t cap, const char *tok, const char *body)
{
    int n = snprintf(req, cap, "POST /config HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nAuthorization: Bearer %s\r\n"
                     "Content-Type: application/x-www-form-urlencoded\r\nContent-Length: %zu\r\n\r\n%s", port, tok, strlen(body), body);
    return n > 0 && (size_t)n < cap ? (size_t)n : 0;
}

/* How many times s occurs in b[0..len). */
static int count_in(const char *b, size_t len, const char *s)
{
    size_t k, n = strlen(s);
    int c = 0;
    for (k = 0; k + n <= len; k++) if (!memcmp(b + k, s, n)) c++;
    return c;
}

static int send_all(int fd, const char *s, size_t n)
{
    while (n) {
        ssize_t w = send(fd, s, n, MSG_NOSIGNAL);
        if (w <= 0) return -1;
        s += w; n -= (size_t)w;
    }
    return 0;
}

/* One response from fd into buf (head and Content-Length body); its status, or -1. */
static int read_response(int fd, char *buf, size_t cap, double timeout_s, size_t *len_out)
{
    size_t len = 0, need = 0;
    double end = now_s() + timeout_s;
    for (;;) {
        struct pollfd p = {fd, POLLIN, 0};
        ssize_t got;
        char *h = len ? strstr(buf, "\r\n\r\n") : NULL;
        if (h && !need) {
            const char *cl = strstr(buf, "Content-Length: ");
            need = (size_t)(h + 4 - buf) + (cl ? strtoul(cl + 16, NULL, 10) : 0);
        }
        if (need && len >= need) break;
        if (now_s() > end || poll(&p, 1, 100) < 0) return -1;
        if (!(p.revents & POLLIN)) continue;
        if (len + 1 >= cap) return -1;
        got = recv(fd, buf + len, cap - 1 - len, 0);
        if (got <= 0) return -1;
        len += (size_t)got;
        buf[len] = 0;
    }
    if (len_out) *len_out = need;
    return atoi(buf + 9);
}

/* Reads want pipelined responses from fd, head by head (each with its Content-Length body);
 * returns how many, and how many of them were 200 OK in *ok. */
static int read_pipelined(int fd, int want, double timeout_s, int *ok)
{
    static char b[1 << 21];
    size_t len = 0, pos = 0;
    int got = 0;
    double end = now_s() + timeout_s;
    *ok = 0;
    while (got < want && now_s() < end) {
        struct pollfd p = {fd, POLLIN, 0};
        ssize_t n;
        b[len] = 0;
        if (len > pos) {
            const char *h = strstr(b + pos, "\r\n\r\n"), *cl = strstr(b + pos, "Content-Length: ");
            if (h && cl && cl < h) {
                size_t need = (size_t)(h + 4 - (b + pos)) + strtoul(cl + 16, NULL, 10);
                if (len - pos >= need) { *ok += !strncmp(b + pos, "HTTP/1.1 200", 12); got++; pos += need; continue; }
            }
        }
        memmove(b, b + pos, len - pos); len -= pos; pos = 0;
        if (poll(&p, 1, 100) <= 0 || !(p.revents & POLLIN)) continue;
        if ((n = recv(fd, b + len, sizeof b - 1 - len, 0)) <= 0) break;
        len += (size_t)n;
    }
    return got;
}

/* The number /status.json reports for key (such as "\"frame\":"), or -1. */
static long status_num(const char *key)
{
    static char buf[8192];
    char req[128];
    int fd = dial(), st;
    const char *p;
    if (fd < 0) return -1;
    send_all(fd, req, get_req(req, sizeof req, "/status.json"));
    st = read_response(fd, buf, sizeof buf, 10, NULL);
    close(fd);
    p = strstr(buf, key);
    return st == 200 && p ? atol(p + strlen(key)) : -1;
}

static long frame_now(void) { return status_num("\"frame\":"); }

/* Whether the server closes fd within timeout_s (reading and dropping what it sends). */
static int closed_within(int fd, double timeout_s, char *seen, size_t cap)
{
    double end = now_s() + timeout_s;
    size_t len = 0;
    while (now_s() < end) {
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 100) > 0) {
            ssize_t got = recv(fd, seen + len, cap - 1 - len, 0);
            if (got <= 0) { seen[len] = 0; return 1; }
            len += (size_t)got;
            if (len + 1 >= cap) len = 0;
        }
    }
    seen[len] = 0;
    return 0;
}

/* Against a server started with few descriptors (ulimit -n): n idle clients use them up. */
static int out_of_descriptors(int n)
{
    static char buf[4096];
    TEST("out of descriptors (ulimit -n), one more client is answered 503 and closed, not left waiting; then all are served again") {
        static int fd[512];
        int k, more, answered;
        for (k = 0; k < n && k < 512; k++) fd[k] = dial();
        nap_ms(500);
        more = dial();
        CHECK(more >= 0);
        answered = more >= 0 && closed_within(more, 10, buf, sizeof buf);
        CHECK(answered);
        CHECK(strncmp(buf, "HTTP/1.1 503", 12) == 0);
        if (more >= 0) close(more);
        for (k = 0; k < n && k < 512; k++) if (fd[k] >= 0) close(fd[k]);
        for (k = 0; k < 100 && frame_now() < 0; k++) nap_ms(100); /* until it has closed its ends (a liveness limit) */
        CHECK(frame_now() >= 0);
    }
    return check_summary("serve-descriptors");
}

int main(int argc, char **argv)
{
    static char buf[1 << 20];
    if (argc == 4 && !strcmp(argv[2], "emfile")) { port = atoi(argv[1]); return out_of_descriptors(atoi(argv[3])); }
    if (argc != 2) { fprintf(stderr, "usage: serve_clients PORT [emfile N]\n"); return 2; }
    port = atoi(argv[1]);
    TEST("64 clients connected at once, each served three keep-alive requests") {
        int fd[64], k, round, ok = 0;
        char req[128];
        size_t rl = get_req(req, sizeof req, "/lights.json");
        for (k = 0; k < 64; k++) fd[k] = dial();
        for (round = 0; round < 3; round++)
            for (k = 0; k < 64; k++) {
                if (fd[k] < 0) continue;
                send_all(fd[k], req, rl);
                if (read_response(fd[k], buf, sizeof buf, 20, NULL) == 200 && strstr(buf, "\"lights\":[")) ok++;
            }
        for (k = 0; k < 64; k++) if (fd[k] >= 0) close(fd[k]);
        CHECK_EQ(ok, 3 * 64);
    }
    TEST("a slowloris (a byte every 300 ms) is cut off with 408, while others are served") {
        int fd = dial(), k, cut = 0, others = 1;
        static const char req[] = "GET /status.json HTTP/1.1\r\nHost: slow\r\nX-Slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa\r\n\r\n";
        double t0 = now_s();
        CHECK(fd >= 0);
        for (k = 0; fd >= 0 && k < (int)sizeof req - 1 && now_s() - t0 < 20; k++) {
            struct pollfd p = {fd, POLLIN, 0};
            if (send(fd, req + k, 1, MSG_NOSIGNAL) != 1) { cut = 1; break; }
            if (poll(&p, 1, 300) > 0) { /* the server spoke: it must be the 408, then the close */
                cut = closed_within(fd, 5, buf, sizeof buf) && strstr(buf, "408") != NULL;
                break;
            }
            if (k % 5 == 0 && frame_now() < 0) others = 0;
        }
        CHECK(cut);
        CHECK(others);
        CHECK_LE(now_s() - t0, 15); /* the server allows 5 s for a head; far less than the 31 s this one would take */
        if (fd >= 0) close(fd);
    }
    TEST("a client that never reads its 50 responses holds up neither the camera nor other clients") {
        int fd = dial(), k;
        long f0, f1 = -1;
        double end;
        char req[128];
        size_t rl = get_req(req, sizeof req, "/probe.hdr");
        for (k = 0; k < 50 && fd >= 0; k++) send_all(fd, req, rl);
        f0 = frame_now();
        end = now_s() + 20;
        while (now_s() < end && (f1 = frame_now()) < f0 + 3) nap_ms(200);
        CHECK(f0 >= 0);
        CHECK(f1 >= f0 + 3);
        if (fd >= 0) close(fd);
    }
    TEST("200 pipelined GET /probe.hdr read only afterwards: all 200 answered 200 OK, none refused (backpressure, not a growing buffer), the body encoded once a frame") {
        int fd = dial(), k, ok = 0;
        char req[128];
        size_t rl = get_req(req, sizeof req, "/probe.hdr"), all = 0;
        static char many[200 * 128];
        long f0 = frame_now(), e0 = status_num("\"bodies_encoded\":"), s0 = status_num("\"bodies_served\":"), f1, e1, s1;
        for (k = 0; k < 200; k++) { memcpy(many + all, req, rl); all += rl; }
        CHECK(fd >= 0 && send_all(fd, many, all) == 0);
        nap_ms(500); /* the server has them all: it answers as the client reads */
        k = fd >= 0 ? read_pipelined(fd, 200, 60, &ok) : 0;
        printf("  %d answers, %d of them 200 OK\n", k, ok);
        CHECK_EQ(ok, 200);
        if (fd >= 0) close(fd);
        f1 = frame_now(); e1 = status_num("\"bodies_encoded\":"); s1 = status_num("\"bodies_served\":");
        printf("  bodies encoded %ld, answered from the frame's cache %ld, over %ld frames\n", e1 - e0, s1 - s0, f1 - f0);
        CHECK_LE(200, s1 - s0); /* every answer a copy of its frame's body */
        CHECK_LE(e1 - e0, f1 - f0 + 1); /* the probe encoded at most once a frame, not once an answer */
        { /* what it made the server hold: the queue's bound and one answer, not every answer */
            static char st[8192];
            int sfd = dial();
            long q = -1;
            const char *p;
            if (sfd >= 0 && send_all(sfd, req, get_req(req, sizeof req, "/status.json")) == 0 && read_response(sfd, st, sizeof st, 20, NULL) == 200 &&
                (p = strstr(st, "\"queued_max\":"))) q = atol(p + 13);
            if (sfd >= 0) close(sfd);
            printf("  the most any connection had queued: %ld bytes\n", q);
            CHECK(q > 0 && q <= 512 * 1024);
        }
    }
    TEST("Connection: close with 60 KB more that the server never reads: the whole answer, then a clean close, no reset") {
        int fd = dial(), clean = 0, st = -1;
        char req[160];
        static char junk[60000];
        size_t len = 0;
        int n = snprintf(req, sizeof req, "GET /probe.hdr HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nConnection: close\r\n\r\n", port);
        memset(junk, 'x', sizeof junk);
        CHECK(fd >= 0 && n > 0 && send_all(fd, req, (size_t)n) == 0 && send_all(fd, junk, sizeof junk) == 0);
        nap_ms(300); /* the answer is sent; the junk lies unread at the server */
        for (;;) {
            ssize_t got = recv(fd, buf + (len < sizeof buf - 65536 ? len : 0), 65536, 0);
            if (got == 0) { clean = 1; break; }
            if (got < 0) { if (errno == EINTR) continue; printf("  recv: %s after %zu bytes\n", strerror(errno), len); break; }
            if (!len) st = atoi(buf + 9);
            len += (size_t)got;
        }
        printf("  %zu bytes, status %d, %s\n", len, st, clean ? "then EOF" : "then an error");
        CHECK_EQ(st, 200);
        CHECK(clean);
        if (fd >= 0) close(fd);
    }
    TEST("guessing the token: past 3 wrong ones an address gets at most 4 answers a second (below 10); another address with the right token is answered at once") {
        int fd = dial(), k, got = 0, over = 0, legit = -1, legit_after = -1;
        char req[256];
        static char many[24 * 256], in[24 * 512];
        size_t rl = post_req(req, sizeof req, "wrong-guess", "fps=4"), all = 0, len = 0;
        long fails0 = status_num("\"token_failures\":"), fails1;
        double t0, e;
        for (k = 0; k < 24; k++) { memcpy(many + all, req, rl); all += rl; }
        CHECK(fd >= 0 && send_all(fd, many, all) == 0);
        t0 = now_s();
        while (got < 24 && (e = now_s() - t0) < 60) {
            struct pollfd p = {fd, POLLIN, 0};
            ssize_t n = 0;
            if (got > 3 + 1 + 10 * e) over = 1; /* 3 free, then fewer than 10 a second (a busy machine only slows it) */
            if (got >= 8 && legit < 0) { /* another address, the right token: not queued behind the guesser */
                int lf = dial_from(0x7F000002);
                if (lf >= 0 && send_all(lf, req, post_req(req, sizeof req, "s3cret", "fps=4")) == 0) legit = read_response(lf, buf, sizeof buf, 20, NULL);
                else legit = 0;
                if (lf >= 0) close(lf);
                while ((n = recv(fd, in + len, sizeof in - len, MSG_DONTWAIT)) > 0) len += (size_t)n; /* the guesser's answers meanwhile */
                legit_after = got = count_in(in, len, "HTTP/1.1 401");
            }
            if (poll(&p, 1, 100) <= 0 || !(p.revents & POLLIN)) continue;
            if ((n = recv(fd, in + len, sizeof in - len, 0)) <= 0) break;
            len += (size_t)n;
            got = count_in(in, len, "HTTP/1.1 401");
        }
        e = now_s() - t0;
        fails1 = status_num("\"token_failures\":");
        printf("  24 wrong tokens answered 401 in %.2f s (%.1f a second after the first 3); the right one from 127.0.0.2: %d, after %d of them; token_failures +%ld\n",
               e, (got - 3) / (e > 0 ? e : 1), legit, legit_after, fails1 - fails0);
        CHECK_EQ(got, 24);
        CHECK(!over);
        CHECK_EQ(legit, 200);
        CHECK(legit_after >= 8 && legit_after < 24);
        CHECK_EQ(fails1 - fails0, 24);
        if (fd >= 0) close(fd);
    }
    TEST("guessing: the right token from the guessing address waits only for the turns before it; 68 addresses together get no more than 4 queued checks a second") {
        int fd = dial(), k, got = 0, legit = -1, during = -1;
        char req[256];
        static char in[64 * 512];
        size_t rl = post_req(req, sizeof req, "wrong-guess", "fps=4"), len = 0;
        double t0, e;
        CHECK(fd >= 0);
        for (k = 0; k < 8 && fd >= 0; k++) send_all(fd, req, rl); /* 127.0.0.1 is past its 3 already: these queue */
        nap_ms(300);
        { /* the right token from 127.0.0.1 itself, on its own connection */
            int lf = dial();
            ssize_t n;
            while ((n = recv(fd, in + len, sizeof in - len, MSG_DONTWAIT)) > 0) len += (size_t)n;
            got = count_in(in, len, "HTTP/1.1 401");
            if (lf >= 0 && send_all(lf, req, post_req(req, sizeof req, "s3cret", "fps=4")) == 0) legit = read_response(lf, buf, sizeof buf, 20, NULL);
            if (lf >= 0) close(lf);
            while ((n = recv(fd, in + len, sizeof in - len, MSG_DONTWAIT)) > 0) len += (size_t)n;
            during = count_in(in, len, "HTTP/1.1 401") - got;
        }
        printf("  the right token from the guessing address: %d, with %d of its guesses answered meanwhile\n", legit, during);
        CHECK_EQ(legit, 200);
        CHECK_LE(during, 3); /* the turns queued before it, not the 8 behind */
        if (fd >= 0) close(fd);
        /* 68 fresh addresses, 3 wrong tokens each, one request at a time: 64 are remembered with
           3 free each, the 4 others share one record, whose checks past its 3 take turns */
        t0 = now_s(); got = 0;
        for (k = 0; k < 68 * 3; k++) {
            int af = dial_from(0x7F010000u + 1 + (uint32_t)(k / 3));
            rl = post_req(req, sizeof req, "wrong-guess", "fps=4");
            if (af >= 0 && send_all(af, req, rl) == 0 && read_response(af, buf, sizeof buf, 20, NULL) == 401) got++;
            if (af >= 0) close(af);
        }
        e = now_s() - t0;
        printf("  68 addresses x 3 wrong tokens: %d answered 401 in %.2f s (the last 9 took turns)\n", got, e);
        CHECK_EQ(got, 68 * 3);
        CHECK(e >= 8 * 0.25); /* the 9 past the shared record's 3 free: at most 4 a second */
    }
    TEST("a malformed request gets its status and reason, and the connection closes") {
        int fd = dial();
        const char *bad = "POST /config HTTP/1.1\r\nHost: t\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\nab";
        send_all(fd, bad, strlen(bad));
        CHECK(closed_within(fd, 10, buf, sizeof buf));
        CHECK(strncmp(buf, "HTTP/1.1 400 Bad Request\r\n", 26) == 0);
        CHECK(strstr(buf, "a second Content-Length") != NULL);
        close(fd);
    }
    TEST("past 256 connections the server answers 503 and closes, and still serves afterwards") {
        static int fd[300];
        int k, busy = 0;
        for (k = 0; k < 300; k++) fd[k] = dial();
        nap_ms(500);
        for (k = 0; k < 300; k++) {
            struct pollfd p = {fd[k], POLLIN, 0};
            if (fd[k] >= 0 && poll(&p, 1, 0) > 0 && recv(fd[k], buf, 200, MSG_DONTWAIT) > 0 && !strncmp(buf, "HTTP/1.1 503", 12)) busy++;
        }
        for (k = 0; k < 300; k++) if (fd[k] >= 0) close(fd[k]);
        CHECK(busy >= 300 - 256 - 2); /* the other tests' connections may still be closing */
        nap_ms(300);
        CHECK(frame_now() >= 0);
    }
    return check_summary("serve-clients");
}
