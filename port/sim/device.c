/* SPDX-License-Identifier: MIT */
#include "device.h"
#include "scenario.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int sim_device_camera(sim_camera *cam, const float *map, int mw, int mh, const char *name, const char *scenario,
                      unsigned sensor_w, unsigned sensor_h, char *what, size_t what_cap, char *why, size_t why_cap)
{
    double k;
    if (scenario) {
        static scn sc; /* large: off the stack */
        int id = scn_find(scenario);
        if (id < 0) {
            snprintf(why, why_cap, "--camera sim:FILE:SCENARIO: the scenario is flashlight, swing, onoff, local, flicker or noise, not '%s'", scenario);
            return 1;
        }
        scn_setup(&sc, id, map, mw, mh);
        *cam = sc.cam;
        snprintf(what, what_cap, "the simulated camera on %s: %s", name ? name : "the built-in room", sc.what);
    } else {
        sim_default(cam);
        cam->fps = 10;
        /* the built-in room's flashlight, carried round at 60° from the zenith, a turn in 12 s */
        cam->nsrc = 1;
        memset(&cam->src[0], 0, sizeof cam->src[0]);
        cam->src[0].theta_deg = 60; cam->src[0].radius_deg = 4;
        cam->src[0].rgb[0] = 900; cam->src[0].rgb[1] = 850; cam->src[0].rgb[2] = 700;
        cam->src[0].kind = SIM_MOVE; cam->src[0].rate_hz = 1 / 12.0;
        snprintf(what, what_cap, "the simulated camera on %s, with a flashlight carried round it", name ? name : "the built-in room (a window with sky, two ceiling lamps)");
    }
    /* the sensor scaled from the simulator's 640x480 (320x240 for a server: rendered four times
       faster, and still about 1.3 sensor pixels a degree for the 1° probe) */
    k = (double)sensor_w / cam->w;
    cam->w = (int)sensor_w; cam->h = (int)sensor_h;
    cam->cx = (cam->cx + 0.5) * k - 0.5; cam->cy = (cam->cy + 0.5) * k - 0.5; cam->f *= k;
    sim_auto_bracket(cam, map, mw, mh);
    return 0;
}

static int sim_device_burst(port_camera *c, double t_s, const double *times, unsigned n, port_burst *out, char *why, size_t cap)
{
    sim_device *d = (sim_device *)c;
    size_t stride, bytes;
    unsigned k;
    d->shot = d->cam;
    if (n) { d->shot.nexp = n; memcpy(d->shot.times, times, n * sizeof *times); }
    stride = sim_stride(&d->shot);
    bytes = stride * (size_t)d->shot.h;
    if (d->frame_bytes < bytes) { /* once, for every exposure a burst may hold */
        for (k = 0; k < EP_MAX_FRAMES; k++) {
            free(d->frames[k]);
            if (!(d->frames[k] = malloc(bytes))) { d->frame_bytes = 0; snprintf(why, cap, "out of memory"); return 1; }
        }
        d->frame_bytes = bytes;
    }
    sim_renderer_burst(&d->rend, &d->shot, t_s, d->frames);
    out->frames = (const uint8_t *const *)d->frames;
    out->stride = stride; out->format = d->shot.format; out->times = d->shot.times; out->n = d->shot.nexp;
    return 0;
}

static void sim_device_close(port_camera *c)
{
    sim_device *d = (sim_device *)c;
    unsigned k;
    for (k = 0; k < EP_MAX_FRAMES; k++) { free(d->frames[k]); d->frames[k] = NULL; }
    d->frame_bytes = 0;
    sim_renderer_free(&d->rend);
}

int sim_device_open(sim_device *d, const sim_camera *cam, const float *map, int mw, int mh, char *why, size_t cap)
{
    char text[16384];
    unsigned line;
    const char *err;
    memset(d, 0, sizeof *d);
    d->cam = *cam;
    /* the calibration: the lens, the response and the scale of the gain chosen */
    if (!sim_calib_text(&d->cam, text, sizeof text, 1) || ep_calib_parse(&d->base.cal, text, strlen(text), 0, &line, &err) != EP_OK) {
        snprintf(why, cap, "the simulated camera's calibration does not parse");
        return 1;
    }
    if (sim_renderer_init(&d->rend, &d->cam, map, mw, mh)) { snprintf(why, cap, "out of memory"); return 1; }
    d->base.kind = "sim";
    d->base.nexp = d->cam.nexp;
    memcpy(d->base.times, d->cam.times, sizeof d->base.times);
    d->base.burst = sim_device_burst;
    d->base.close = sim_device_close;
    return 0;
}
