/* SPDX-License-Identifier: MIT */
/* The simulated camera as a device's camera (port/camera.h): a scene rendered through the
 * simulated lens and sensor at each burst's exposures, what moves in it at the burst's time. */
#ifndef EP_SIM_DEVICE_H
#define EP_SIM_DEVICE_H
#include "../camera.h"
#include "camera.h"

typedef struct {
    port_camera base;           /* first: the camera functions cast back to this */
    sim_camera cam;             /* its lens, response, scene and bracket */
    sim_camera shot;            /* the camera of the last burst */
    sim_renderer rend;          /* the scene, rendered once where nothing moves */
    uint8_t *frames[EP_MAX_FRAMES];
    size_t frame_bytes;         /* of each frame buffer, grown once to the largest burst */
} sim_device;

/* The camera of a device on the full-sphere map (mw x mh, named name, or NULL for the built-in
 * room): the stability scenario called scenario, or without one the room's flashlight carried
 * round; its sensor scaled from 640x480 to sensor_w x sensor_h, auto-bracketed. what gets a
 * line about it. 0, or 1 with why (an unknown scenario). */
int sim_device_camera(sim_camera *cam, const float *map, int mw, int mh, const char *name, const char *scenario,
                      unsigned sensor_w, unsigned sensor_h, char *what, size_t what_cap, char *why, size_t why_cap);
/* The device's camera d on cam and the map, which must outlive it; its calibration from cam.
 * 0, or 1 with why. */
int sim_device_open(sim_device *d, const sim_camera *cam, const float *map, int mw, int mh, char *why, size_t cap);
#endif
