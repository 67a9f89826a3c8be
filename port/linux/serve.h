/* SPDX-License-Identifier: MIT */
/* The device server: the camera loop and the HTTP side (host, POSIX threads). */
#ifndef EP_SERVE_H
#define EP_SERVE_H
#include "../camera.h"
#include "config.h"

#define SERVE_MAX_ALLOW 8           /* allowed origins and host names, each */
typedef struct {
    const char *listen_at;          /* IPv4 ADDR:PORT */
    const char *token;              /* a configuration change needs it (NULL: none) */
    int insecure;                   /* 1: listen beyond loopback without a token */
    const char *allow_origin[SERVE_MAX_ALLOW]; /* pages elsewhere that may read the camera's view and change the device */
    const char *allow_host[SERVE_MAX_ALLOW];   /* names the device is reached by, besides its address */
    unsigned n_origins, n_hosts;
    srv_cfg cfg;                    /* the method, count, rate and bracket to start with */
    unsigned pw, ph;                /* the probe */
    int fast;                       /* 1: the fast path's fusion and map (pipeline_cfg_fast) */
    const char *what;               /* a line about the camera, for the page and /status.json (not NULL) */
} serve_opts;

/* Whether o can be served (the configuration, and a listening address beyond loopback only with a
 * token or insecure): 0, or prints why and returns 1. */
int serve_check(const serve_opts *o);
/* Serves cam's frames until SIGINT or SIGTERM; the camera stays the caller's. 0, or prints why
 * and returns 1. */
int serve_run(const serve_opts *o, port_camera *cam);
#endif
