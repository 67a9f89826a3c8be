/* Helpers shared by the command-line tools (host only). */
#ifndef EP_CLI_H
#define EP_CLI_H
#include <stddef.h>
#include <stdint.h>
#include "../../envprobe.h"

/* Prints "envprobe: " and the message to stderr; returns 1 (the exit status). */
int fail(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* Reads a whole file; NULL with errno set on failure. */
uint8_t *slurp(const char *path, size_t *len);
/* Writes a whole file; prints why and returns 1 on failure. */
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
/* Fuses a burst held in memory into a freshly allocated pw x ph probe (taps as ep_remap's, or -1:
 * frame by frame, 1 tap); verbose prints the flag counts. Prints why and returns 1 on failure. */
int fuse_frames(const ep_calib *cal, int format, uint8_t **frames, unsigned n, const double *times,
                unsigned pw, unsigned ph, int motion, int taps, int verbose, ep_image *probe);
/* Runs the chain burst, fuse, remap on directory dir (as `sim` writes it) into a freshly
 * allocated pw x ph probe. */
int burst_probe(const char *dir, unsigned pw, unsigned ph, ep_image *probe);
#endif
