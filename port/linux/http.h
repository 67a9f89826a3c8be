/* SPDX-License-Identifier: MIT */
/* The HTTP side of a server (host, POSIX): connections over poll(), each request parsed by the
 * core and answered by a handler into the connection's own buffer, so a slow client holds
 * nothing but that buffer. The device (serve.c) and the merging client (merge.c) share it. */
#ifndef EP_HTTP_PORT_H
#define EP_HTTP_PORT_H
#include <netinet/in.h>
#include <signal.h>
#include <stddef.h>
#include "../../envprobe.h"

typedef struct http_conn http_conn;

/* Answers one complete request r on c (its response appended through http_conn_write). */
typedef void (*http_handler)(void *ctx, http_conn *c, const ep_http_req *r, unsigned clients);

/* An ep_write_fn into the connection's output. */
ep_err http_conn_write(void *conn, const uint8_t *data, size_t len);
/* The most bytes any connection has had queued so far (what a client can make the server hold). */
size_t http_queued_max(void);
/* The output written so far, to take back a response that failed half way. */
size_t http_conn_mark(const http_conn *c);
void http_conn_rollback(http_conn *c, size_t mark);
/* Close once the output is sent. */
void http_conn_close_after(http_conn *c);
/* The client's IPv4 address (host order). */
uint32_t http_conn_peer(const http_conn *c);
/* The IPv4 address (host order) and port the client connected to. */
uint32_t http_conn_local(const http_conn *c, unsigned *port);
/* From a handler that answers nothing: the request is given to it again, whole, at until_ms
 * (now_ms's clock), and until then nothing more is read from c or answered on it. */
void http_conn_defer(http_conn *c, double until_ms);
/* Whether the request a handler is given now is one it deferred. */
int http_conn_resumed(const http_conn *c);
/* A whole 200-style answer; extra: more header lines (CRLF each), or NULL. */
void http_send_text(http_conn *c, uint16_t status, const char *type, const char *body, size_t len, int keep, int head_only, const char *extra);

/* IPv4 ADDR:PORT; 1 when it parses. */
int http_parse_listen(const char *s, struct sockaddr_in *a);
/* A non-blocking listening socket on at (port 0: any free one, told in *bound); -1 with the reason in why. */
int http_listen(const char *at, struct sockaddr_in *bound, char *why, size_t cap);
/* Serves on lfd until *stop: at most 256 connections (then 503), 5 s for a request head
 * (408), 30 s idle, 30 s for a client that reads nothing. 0, or 1 when poll fails. */
int http_run(int lfd, volatile sig_atomic_t *stop, http_handler h, void *ctx);

/* SIGINT and SIGTERM call on_stop (which sets the stop flag); SIGPIPE is ignored. */
void http_signals(void (*on_stop)(int));

/* Appends data to a growing buffer (doubling), up to max bytes in all. */
ep_err buf_append(uint8_t **buf, size_t *used, size_t *cap, size_t max, const uint8_t *data, size_t len);
double now_ms(void);
#endif
