/* SPDX-License-Identifier: MIT */
/* Stand-ins for devices that misbehave, on the port's own HTTP side, serving a compact tree (and
 * a light set made from it) from a file:
 *   frozen: the same X-Frame-Id every time: the merging client must drop it once its frame is
 *           --stale-ms old, though every fetch succeeds;
 *   flaky:  a new frame id each request, and every other tree cut off half way (a well-formed
 *           response whose body is a truncated tree): the client must refuse those, keep the
 *           last good tree, and carry on.
 * Usage: frozen_device frozen|flaky TREE.bin ADDR:PORT (port 0: any; it prints its URL). */
#include <arpa/inet.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "../envprobe.h"
#include "../port/linux/host.h"
#include "../port/linux/http.h"

static volatile sig_atomic_t stop;
static void on_signal(int sig) { (void)sig; stop = 1; }

static ep_http_frame frame;
static char text[1 << 20];
static int flaky;
static size_t tree_len;

static void handle(void *ctx, http_conn *c, const ep_http_req *r, unsigned clients)
{
    (void)ctx; (void)clients;
    if (flaky) { /* the next frame, whole or cut off, in turn */
        frame.frame++;
        frame.tree_len = frame.frame % 2 ? tree_len / 2 : tree_len;
    }
    if (ep_http_data(r, &frame, r->keep_alive, http_conn_write, c) == EP_E_EMPTY) ep_http_error(404, "a test device: /q2tree.bin and /lights.*", r->keep_alive, http_conn_write, c);
}

int main(int argc, char **argv)
{
    static ep_q2leaf leaves[EP_MAX_LIGHTS];
    static ep_light lights[EP_MAX_LIGHTS];
    static ep_lightset ls;
    ep_q2compact t;
    struct sockaddr_in a;
    char why[300], ip[32];
    size_t len;
    uint8_t *tree;
    int lfd;
    if (argc != 4 || (strcmp(argv[1], "frozen") && strcmp(argv[1], "flaky"))) { fprintf(stderr, "usage: frozen_device frozen|flaky TREE.bin ADDR:PORT\n"); return 2; }
    flaky = !strcmp(argv[1], "flaky");
    argv++;
    if (!(tree = slurp(argv[1], &len))) { perror(argv[1]); return 1; }
    tree_len = len;
    t.leaf = leaves; t.cap = EP_MAX_LIGHTS;
    ls.light = lights; ls.cap = EP_MAX_LIGHTS;
    if (ep_q2_parse(tree, len, &t) != EP_OK || ep_q2c_lights(&t, EP_PLACE_CENTROID, &ls) != EP_OK) { fprintf(stderr, "%s: not a compact tree\n", argv[1]); return 1; }
    frame.lights = &ls; frame.tree_bin = tree; frame.tree_len = len;
    frame.frame = 7; frame.time_us = 1000000; /* the same frame, always */
    frame.text = text; frame.text_cap = sizeof text;
    if ((lfd = http_listen(argv[2], &a, why, sizeof why)) < 0) { fprintf(stderr, "%s\n", why); return 1; }
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);
    inet_ntop(AF_INET, &a.sin_addr, ip, sizeof ip);
    printf("%s device: http://%s:%u/\n", flaky ? "flaky" : "frozen", ip, ntohs(a.sin_port));
    fflush(stdout);
    http_run(lfd, &stop, handle, NULL);
    close(lfd);
    free(tree);
    return 0;
}
