/* SPDX-License-Identifier: MIT */
/* A simulated fisheye camera at the centre of a full-sphere HDR map, looking up (+Z): the
 * test bench of the capture chain (a host tool; may use floats). Deterministic for a seed. */
#ifndef EP_CAMERA_H
#define EP_CAMERA_H
#include <stdint.h>
#include "../../envprobe.h"

/* A synthetic light on top of the map: a small bright disc that may change with time. */
enum { SIM_STATIC = 0, SIM_MOVE, SIM_SWITCH, SIM_SWING, SIM_FLICKER };
typedef struct {
    double theta_deg, phi_deg;  /* where it is at time 0 */
    double radius_deg;          /* angular radius */
    double rgb[3];              /* radiance, in the map's units */
    int kind;                   /* SIM_* */
    double rate_hz;             /* MOVE: turns per second in azimuth; SWITCH: on/off cycles; SWING, FLICKER: frequency */
    double amp;                 /* SWING: degrees of polar swing; FLICKER: relative energy swing */
    double t0;                  /* seconds: the source's clock starts here (a SWITCH is off just before t0) */
} sim_source;

#define SIM_MAX_SOURCES 8

typedef struct {
    /* lens (the same meaning as ep_lens, in floating point) */
    int model;                  /* EP_LENS_* */
    int w, h;                   /* sensor size */
    double cx, cy, f;           /* principal point and focal length, pixels */
    double k[4];                /* kannala-brandt */
    double ocam[5];             /* ocam a0..a4, OCamCalib's pixel units */
    double fov_deg, rot_deg;    /* field of view, azimuth of image +x */
    double vig[2];              /* vignetting: the sensor sees L (1 + v1 r² + v2 r⁴) */
    /* sensor */
    double resp_p, resp_c;      /* response z = (1 + c) x^p / (x^p + c), x the exposure (1 = full well) */
    int bits;                   /* 8 or 10 */
    int format;                 /* EP_PIX_* */
    double full_well, read_noise; /* electrons: Poisson-Gaussian noise; full_well 0 disables noise */
    unsigned nexp;
    double times[EP_MAX_FRAMES];/* seconds */
    double gain;                /* exposure x = L · t · gain; 0 picks it from the scene (see sim_auto_gain) */
    unsigned seed;
    /* scene */
    double fps;                 /* frames per second, for sources that change */
    unsigned nsrc;
    sim_source src[SIM_MAX_SOURCES];
} sim_camera;

/* The defaults: equidistant 185° on 640x480, response p = 0.6, c = 0.35, 8-bit RGB888,
 * full well 20000 e−, read noise 4 e−, exposures 1, 1/8, 1/64 s, seed 1, 30 fps. */
void sim_default(sim_camera *cam);

/* Sets cam->gain so the shortest exposure brings the given quantile of the sensor's values to
 * 0.9 of full well (the times are the caller's: the top 1/32 of codes, which fusion does not
 * weigh, begins at 0.84 under the default response). map: full sphere, float RGB, mw x mh. */
void sim_auto_gain(sim_camera *cam, const float *map, int mw, int mh, double quantile);

/* Where auto-bracketing puts the peak in the shortest exposure, as a share of full well: below
 * the codes fusion does not weigh (the top 1/32, from 0.84 under the default response). */
#define SIM_PEAK_WELL 0.5

/* Auto-bracketing: the shortest exposure (1/64 s) holds the peak at SIM_PEAK_WELL, and longer
 * ones, 8x apart, follow until the darkest 2% of the sensor reach 1/16 of full well, 3 to
 * EP_MAX_FRAMES exposures. Sets times (longest first), nexp and gain. */
void sim_auto_bracket(sim_camera *cam, const float *map, int mw, int mh);

/* Where source s is at time t (its centre, a unit vector) and its gain (0 when switched off). */
void sim_source_at(const sim_source *s, double t, double d[3], double *gain);

/* Radiance along unit direction d at time t (seconds): the map plus the sources. */
void sim_radiance(const sim_camera *cam, const float *map, int mw, int mh, const double d[3], double t, double rgb[3]);

/* Renders the burst at time t: frame k into frames[k] (w·h pixels in cam->format; bytes
 * per row from sim_stride). */
size_t sim_stride(const sim_camera *cam);
void sim_burst(const sim_camera *cam, const float *map, int mw, int mh, double t, uint8_t *const *frames);
/* The two halves of sim_burst: the radiance each sensor pixel sees at time t (w·h·3 floats,
 * malloc'ed; NULL without memory), and the burst's frames exposed from it (noise seeded by t).
 * A pixel's radiance is the mean over its area: the map's part from 4 x 4 points (16 x 16 at a
 * hard edge), and each source's disc added by the part of the pixel's square whose rays fall in
 * it (to ~1e-4 of a pixel, by subdividing the square where the disc's rim crosses it). */
float *sim_sensor_radiance(const sim_camera *cam, const float *map, int mw, int mh, double t);
void sim_expose(const sim_camera *cam, const float *radiance, double t, uint8_t *const *frames);
/* sim_expose by the plain arithmetic, value by value (several times slower): the reference
 * that sim_expose's frames equal byte for byte. */
void sim_expose_reference(const sim_camera *cam, const float *radiance, double t, uint8_t *const *frames);

/* A renderer for a live camera: the map's part of every sensor pixel's radiance is found once
 * for the lens and sensor, with the cone of directions each pixel's area looks along, and each
 * burst adds the sources' discs only to the pixels whose cone meets one before exposing. Its bursts
 * equal sim_burst's byte for byte. The map is kept by pointer and must not change; a camera
 * whose lens fields or w, h differ from the cache's makes a burst build the cache again; the
 * sensor fields, exposures and sources may change from burst to burst. */
typedef struct {
    sim_camera lens;            /* the camera the cache is for (its lens fields and w, h) */
    const float *map;
    int mw, mh;
    double rho90;               /* the image radius of 90°, for the vignetting */
    float *map_part;            /* w·h·3: the map's part of the sensor radiance (NULL: no cache) */
    float *radiance;            /* w·h·3: this burst's, the sources drawn over map_part */
    double *cone;               /* w·h·6: each pixel's axis, and the angle round it that holds its area's directions (with cos, sin) */
    unsigned builds;            /* caches built so far */
} sim_renderer;

/* Builds the cache for cam (some 100 ms on 320x240): 0, or nonzero without memory. */
int sim_renderer_init(sim_renderer *r, const sim_camera *cam, const float *map, int mw, int mh);
/* sim_burst(cam, map, mw, mh, t, frames) for the renderer's map; rebuilds the cache first when
 * cam's lens or size is not the cache's (and renders as sim_burst does if that runs out of memory). */
void sim_renderer_burst(sim_renderer *r, const sim_camera *cam, double t, uint8_t *const *frames);
void sim_renderer_free(sim_renderer *r);

/* The ground-truth polar probe (pw x ph, float RGB, the map's units): each pixel the mean
 * radiance over its area, at time t; the map's part by the core's exact area-weighted
 * resampler, the sources' by 8 x 8 points. */
void sim_truth(const sim_camera *cam, const float *map, int mw, int mh, double t, int pw, int ph, float *out);

/* The probe as the sensor resolves it: the same 4 x 4 area mean, of the noise-free sensor
 * radiance (no vignetting) interpolated at each point, so detail finer than a sensor pixel
 * (near the zenith, 1° probe columns are 0.09° wide) is not asked of the camera. */
void sim_truth_sensor(const sim_camera *cam, const float *map, int mw, int mh, double t, int pw, int ph, float *out);

/* The camera's calibration as the text ep_calib_parse reads (lens, scale = 1 / gain, and the
 * true response), into buf; returns the length (0 if cap is too small). */
size_t sim_calib_text(const sim_camera *cam, char *buf, size_t cap, int with_response);

/* The response curve: exposure x in [0, 1] to a code fraction in [0, 1]. */
double sim_response(const sim_camera *cam, double x);
#endif
