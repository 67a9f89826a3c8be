/* Helpers shared by the command-line tools (host only). */
#ifndef EP_CLI_H
#define EP_CLI_H
#include <stddef.h>
#include <stdint.h>
#include "../../envprobe.h"
#include "pipeline.h"

/* Prints "envprobe: " and the message to stderr; returns 1 (the exit status). */
int fail(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* Reads a whole file; NULL with errno set on failure. */
uint8_t *slurp(const char *path, size_t *len);
/* Writes a whole file (a regular one through a temporary file and a rename, so a failure leaves
 * the old one whole); prints why and returns 1 on failure. */
int write_file(const char *path, const void *data, size_t len);
/* Writes im as a Radiance file; prints why and returns 1 on failure. */
int write_hdr(const char *path, const ep_image *im);
/* Loads a Radiance file into a freshly allocated image; prints why on failure. */
int load_hdr(const char *path, ep_image *im);
/* A full-sphere map as float RGB (malloc'ed): from a Radiance file, or with path NULL the
 * built-in scene at scene_w x scene_w/2; prints why and returns NULL on failure. */
float *load_map(const char *path, int scene_w, int *w, int *h);
/* A whole number in [lo, hi]. */
int parse_count(const char *s, long lo, long hi, long *out);
/* A finite number in [lo, hi], the whole of s; 0 otherwise (NaN, inf, junk after it). */
int parse_real(const char *s, double lo, double hi, double *out);
/* Exposure times in seconds from text[0..len) (separated by commas or blanks), never reading past
 * len: 0, or 1 with the reason in why[cap]. At most EP_MAX_FRAMES, each above 0 and up to 4000. */
int times_parse(const char *text, size_t len, double *t, unsigned *n, char *why, size_t cap);
/* A tolerance: a fraction (0.005) or a percentage (0.5%), above 0 and below 1, in parts per million. */
int parse_tolerance(const char *s, long *ppm);
/* "WxH", whole numbers from 1 to wmax and hmax, nothing after; 0 otherwise. */
int parse_size(const char *s, long wmax, long hmax, long *w, long *h);
/* An RGB PNG of w x h (stride bytes a row), written as write_file writes (port/linux/capture.c,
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
#endif
