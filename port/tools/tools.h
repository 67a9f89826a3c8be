/* SPDX-License-Identifier: MIT */
/* The command-line tools (host only): each command, and what they share beyond port/linux/host.h. */
#ifndef EP_TOOLS_H
#define EP_TOOLS_H
#include "../linux/host.h"
#include "../linux/pipeline.h"
#include "../camera.h"
/* A full-sphere map as float RGB (malloc'ed): from a Radiance file, or with path NULL the
 * built-in scene at scene_w x scene_w/2; prints why and returns NULL on failure. */
float *load_map(const char *path, int scene_w, int *w, int *h);
/* An RGB PNG of w x h (stride bytes a row), written as write_file writes (capture.c,
 * beside the other use of stb). */
int write_png(const char *path, int w, int h, const uint8_t *rgb, int stride);

/* The preview (render.c). */
int cmd_render(int argc, char **argv);
/* The sequence commands (stability.c). */
int cmd_track(int argc, char **argv);
int cmd_stability(int argc, char **argv);
/* The capture commands (capture.c). */
int cmd_sim(int argc, char **argv);
int cmd_fuse(int argc, char **argv);
int cmd_calibrate(int argc, char **argv);
/* Debevec-Malik: the log exposure g(z) of each 8-bit code (g(128) = 0) from n RGB888
 * frames of w x h with exposure times in seconds, smoothness lambda. Returns the samples
 * used, 0 when too few. */
int calibrate_response(uint8_t *const *frames, int w, int h, const double *times, unsigned n, double lambda, double *g_out);
/* The response table from g: linear exposure, 1 at code 255, 0 at code 0, non-decreasing. */
void response_linear(const double *g, double *lin);
/* Fuses a burst held in memory through p (set up for cal and cfg, the tables kept when they
 * are the last ones): the whole burst at once, or with stream frame by frame with one tap, as a
 * microcontroller streams it. verbose prints the flag counts, and makes a burst that leaves most
 * of the probe dark or saturated an error. Prints why and returns 1 on failure. */
int fuse_frames(pipeline *p, const ep_calib *cal, const ep_capture_cfg *cfg, int format, uint8_t *const *frames, unsigned n,
                const double *times, int motion, int stream, int verbose);
/* A burst directory as `sim` writes it (lens.txt, response.txt, times.txt, frame0.png, ...),
 * loaded whole. */
typedef struct {
    ep_calib cal;
    uint8_t *frame[EP_MAX_FRAMES];
    unsigned n;
    double times[EP_MAX_FRAMES];
    int format;
    size_t stride;
} burst;
int burst_load(const char *dir, burst *b);
void burst_free(burst *b);
/* Loads directory dir and fuses it through p into p->cap.probe and its map. */
int burst_fuse(pipeline *p, const char *dir, const ep_capture_cfg *cfg);
/* The device server's command line (serve.c): the camera it names, then port/linux/serve.c. */
int cmd_serve(int argc, char **argv);
/* A burst directory as a device's camera: loaded once, every burst is the one loaded. Prints why
 * and returns 1 on failure. */
typedef struct {
    port_camera base;       /* first: the camera functions cast back to this */
    burst b;
} burst_device;
int burst_device_open(burst_device *d, const char *dir);
#endif
