/* SPDX-License-Identifier: MIT */
/* The simulated camera's renderer against sim_burst (host): on the server's default camera (the
 * built-in room, its flashlight, a 320x240 sensor, auto-bracketed) the renderer's bursts are
 * byte for byte sim_burst's at five times; exposures, gain, format and sources change between
 * bursts without a rebuild, a changed lens or sensor size rebuilds (never stale frames), other
 * lenses and many sources keep the bursts equal, and sim_expose equals its plain reference in
 * every format; and a small sun's energy on the sensor (its light by area, not by points) is the
 * disc's L·Ω to 0.2% wherever it falls. The times printed are for information, never checked. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "../port/sim/camera.h"
#include "../port/sim/scene.h"
#include "check.h"

#define MW 512
#define MH 256

static double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

/* serve's sim_scene with no --camera: the room's flashlight, 60° from the zenith, a turn in
 * 12 s, and the 640x480 simulator scaled to the 320x240 sensor, auto-bracketed. */
static void serve_camera(sim_camera *c, const float *map)
{
    double k;
    sim_default(c);
    c->fps = 10;
    c->nsrc = 1;
    memset(&c->src[0], 0, sizeof c->src[0]);
    c->src[0].theta_deg = 60; c->src[0].radius_deg = 4;
    c->src[0].rgb[0] = 900; c->src[0].rgb[1] = 850; c->src[0].rgb[2] = 700;
    c->src[0].kind = SIM_MOVE; c->src[0].rate_hz = 1 / 12.0;
    k = 320.0 / c->w;
    c->w = 320; c->h = 240;
    c->cx = (c->cx + 0.5) * k - 0.5; c->cy = (c->cy + 0.5) * k - 0.5; c->f *= k;
    sim_auto_bracket(c, map, MW, MH);
}

/* A burst's frames: EP_MAX_FRAMES buffers of the largest stride (RGB16) for w x h. */
typedef struct {
    uint8_t *f[EP_MAX_FRAMES];
    size_t bytes;
} burst;

static int burst_alloc(burst *b, int w, int h)
{
    unsigned k;
    b->bytes = (size_t)w * 6 * h;
    for (k = 0; k < EP_MAX_FRAMES; k++)
        if (!(b->f[k] = calloc(b->bytes, 1))) return 1;
    return 0;
}

static void burst_free(burst *b)
{
    unsigned k;
    for (k = 0; k < EP_MAX_FRAMES; k++) free(b->f[k]);
}

/* How many of the burst's frames differ between a and b (each frame sim_stride · h bytes). */
static int frames_differ(const sim_camera *c, const burst *a, const burst *b)
{
    unsigned k;
    int n = 0;
    for (k = 0; k < c->nexp; k++) n += memcmp(a->f[k], b->f[k], sim_stride(c) * c->h) != 0;
    return n;
}

/* The renderer's burst and sim_burst's at time t; the number of frames that differ. */
static int compare_at(sim_renderer *r, const sim_camera *c, const float *map, double t, burst *a, burst *b)
{
    sim_burst(c, map, MW, MH, t, a->f);
    sim_renderer_burst(r, c, t, b->f);
    return frames_differ(c, a, b);
}

/* ---- The small sun's energy: the sensor's Σ (radiance with the disc − without) · Ω_pixel
 * against the disc's own L·Ω, on sim_default's equidistant lens. */

#define SUN_RADIUS_DEG 0.25
#define SUN_L 2000.0
#define BG_L 0.05f

/* Each pixel's solid angle (w·h floats, malloc'ed), in float: ∫ sinθ / (ρ dρ/dθ) over the pixel
 * by 8 x 8 points, for the equidistant ρ = f θ (dρ/dθ = f); 0 outside the field of view. */
static float *pixel_solid_angles(const sim_camera *c)
{
    float *om = malloc(sizeof *om * (size_t)c->w * c->h);
    float f = (float)c->f, half_fov = (float)(c->fov_deg * 3.14159265358979323846 / 360);
    int x, y, i;
    if (!om) return NULL;
    for (y = 0; y < c->h; y++)
        for (x = 0; x < c->w; x++) {
            float acc = 0;
            for (i = 0; i < 64; i++) {
                float dx = x - 0.5f + (i % 8 + 0.5f) / 8 - (float)c->cx, dy = y - 0.5f + (i / 8 + 0.5f) / 8 - (float)c->cy;
                float rho = sqrtf(dx * dx + dy * dy), th = rho / f;
                if (th <= half_fov) acc += rho > 0 ? sinf(th) / (rho * f) : 1 / (f * f);
            }
            om[(size_t)y * c->w + x] = acc / 64;
        }
    return om;
}

/* The sensor's energy of source 0 at (theta, phi): Σ over pixels and channels of (with − without)
 * · Ω / unit, over 3 channels; NAN without memory. */
static double sun_energy(sim_camera *c, const float *map, int mw, int mh, const float *without, const float *om, double unit,
                         double theta_deg, double phi_deg)
{
    float *with;
    double sum = 0;
    size_t p, n = (size_t)c->w * c->h;
    c->src[0].theta_deg = theta_deg; c->src[0].phi_deg = phi_deg;
    if (!(with = sim_sensor_radiance(c, map, mw, mh, 0))) return NAN;
    for (p = 0; p < 3 * n; p++) sum += (double)(with[p] - without[p]) * om[p / 3];
    free(with);
    return sum / unit / 3;
}

int main(void)
{
    static const double times[5] = {0, 1.7, 3.3, 6.1, 11.9}; /* the flashlight a turn round the camera */
    float *map = scene_room(MW, MH);
    sim_camera cam;
    sim_renderer r;
    burst a, b;
    int i;
    if (!map || burst_alloc(&a, 640, 480) || burst_alloc(&b, 640, 480)) { printf("sim-render: out of memory\n"); return 1; }
    serve_camera(&cam, map);
    printf("sim-render: serve's default camera, %dx%d, %u exposures (%.4g s longest, %.4g s shortest)\n", cam.w, cam.h, cam.nexp,
           cam.times[0], cam.times[cam.nexp - 1]);
    TEST("the renderer builds its cache once for the server's camera") {
        CHECK_EQ(sim_renderer_init(&r, &cam, map, MW, MH), 0);
        CHECK_EQ(r.builds, 1);
    }
    TEST("the renderer's bursts equal sim_burst's byte for byte at five times") {
        double ms_burst = 0, ms_render = 0;
        for (i = 0; i < 5; i++) {
            double t0 = now_ms(), t1;
            sim_burst(&cam, map, MW, MH, times[i], a.f);
            t1 = now_ms();
            sim_renderer_burst(&r, &cam, times[i], b.f);
            ms_render += now_ms() - t1;
            ms_burst += t1 - t0;
            CHECK_EQ(frames_differ(&cam, &a, &b), 0);
        }
        CHECK_EQ(r.builds, 1);
        printf("  a burst: sim_burst %.1f ms, the renderer %.1f ms (this build; not checked)\n", ms_burst / 5, ms_render / 5);
    }
    TEST("the flashlight shows in the frames: turned 90°, it changes the burst at the same time") {
        sim_camera c = cam;
        c.src[0].phi_deg += 90;
        sim_burst(&cam, map, MW, MH, times[1], a.f);
        sim_burst(&c, map, MW, MH, times[1], b.f);
        CHECK_EQ(frames_differ(&cam, &a, &b), (int)cam.nexp);
    }
    TEST("exposures, gain, format, noise and sources change between bursts without a rebuild") {
        sim_camera c = cam;
        c.nexp = 3; c.times[0] = 0.5; c.times[1] = 1.0 / 16; c.times[2] = 1.0 / 128; c.gain *= 1.5;
        CHECK_EQ(compare_at(&r, &c, map, 2.5, &a, &b), 0);
        c.format = EP_PIX_YUYV; c.seed = 9;
        CHECK_EQ(compare_at(&r, &c, map, 2.6, &a, &b), 0);
        c.format = EP_PIX_RGB16; c.bits = 10; c.read_noise = 0;
        CHECK_EQ(compare_at(&r, &c, map, 2.7, &a, &b), 0);
        c.full_well = 0; c.resp_p = 0.45; c.resp_c = 0.8;
        CHECK_EQ(compare_at(&r, &c, map, 2.8, &a, &b), 0);
        c = cam;
        c.nsrc = 4; /* a swinging bulb over the zenith, one switching, a wide disc, a static one */
        c.src[1] = c.src[0]; c.src[1].kind = SIM_SWING; c.src[1].theta_deg = 3; c.src[1].amp = 25; c.src[1].rate_hz = 0.4; c.src[1].radius_deg = 2;
        c.src[2] = c.src[0]; c.src[2].kind = SIM_SWITCH; c.src[2].theta_deg = 88; c.src[2].phi_deg = 40; c.src[2].rate_hz = 1; c.src[2].radius_deg = 12;
        c.src[3] = c.src[0]; c.src[3].kind = SIM_STATIC; c.src[3].theta_deg = 30; c.src[3].phi_deg = 250; c.src[3].radius_deg = 0.3;
        for (i = 0; i < 3; i++) CHECK_EQ(compare_at(&r, &c, map, 0.3 + 0.55 * i, &a, &b), 0);
        c.nsrc = 0;
        CHECK_EQ(compare_at(&r, &c, map, 4, &a, &b), 0);
        CHECK_EQ(r.builds, 1);
    }
    TEST("a changed lens or sensor size rebuilds the cache, never giving the old lens's frames") {
        sim_camera c = cam;
        unsigned before = r.builds;
        sim_burst(&cam, map, MW, MH, 1, a.f); /* the old lens's burst ... */
        c.f *= 1.1;
        sim_renderer_burst(&r, &c, 1, b.f);
        CHECK(frames_differ(&c, &a, &b) > 0); /* ... is not what the new lens gives */
        CHECK_EQ(r.builds, before + 1);
        sim_burst(&c, map, MW, MH, 1, a.f);
        CHECK_EQ(frames_differ(&c, &a, &b), 0);
        c.rot_deg = 30; c.vig[0] = -0.2;
        CHECK_EQ(compare_at(&r, &c, map, 1.5, &a, &b), 0);
        CHECK_EQ(r.builds, before + 2);
        c.w = 160; c.h = 120; c.cx = 79.5; c.cy = 59.5; c.f /= 2;
        CHECK_EQ(compare_at(&r, &c, map, 2, &a, &b), 0);
        CHECK_EQ(r.builds, before + 3);
        CHECK_EQ(compare_at(&r, &c, map, 2.2, &a, &b), 0); /* the same lens again: no rebuild */
        CHECK_EQ(r.builds, before + 3);
    }
    sim_renderer_free(&r);
    TEST("the other lens models, with rotation and vignetting, keep the bursts equal (160x120)") {
        static const int models[3] = {EP_LENS_EQUISOLID, EP_LENS_KB, EP_LENS_OCAM};
        for (i = 0; i < 3; i++) {
            sim_camera c = cam;
            c.w = 160; c.h = 120; c.cx = 81.2; c.cy = 58.7; c.f = cam.f / 2;
            c.model = models[i]; c.rot_deg = 70 * i - 40; c.vig[0] = -0.15; c.vig[1] = 0.02;
            if (c.model == EP_LENS_EQUISOLID) c.f *= 0.75;
            if (c.model == EP_LENS_KB) { c.k[0] = -0.02; c.k[1] = -0.004; c.fov_deg = 200; } /* past its maximum: Newton wanders */
            if (c.model == EP_LENS_OCAM) { c.ocam[0] = -c.f; c.ocam[2] = 0.3 / c.f; c.fov_deg = 195; }
            c.nsrc = 2;
            c.src[1] = c.src[0]; c.src[1].kind = SIM_SWING; c.src[1].theta_deg = 95; c.src[1].amp = 10; c.src[1].rate_hz = 0.7; c.src[1].radius_deg = 6;
            if (sim_renderer_init(&r, &c, map, MW, MH)) { CHECK(0); continue; }
            CHECK_EQ(compare_at(&r, &c, map, 0.9 * i, &a, &b), 0);
            CHECK_EQ(compare_at(&r, &c, map, 0.9 * i + 5, &a, &b), 0);
            sim_renderer_free(&r);
        }
    }
    TEST("sim_expose equals its plain reference in every format, with and without noise") {
        static const int formats[5] = {EP_PIX_RGB888, EP_PIX_RGB16, EP_PIX_RGB565, EP_PIX_YUYV, EP_PIX_UYVY};
        float *e = sim_sensor_radiance(&cam, map, MW, MH, 0.5);
        CHECK(e != NULL);
        for (i = 0; e && i < 10; i++) {
            sim_camera c = cam;
            c.format = formats[i % 5];
            c.bits = c.format == EP_PIX_RGB16 ? 10 : 8;
            if (i >= 5) { c.full_well = i == 5 ? 0 : 5000; c.read_noise = i == 6 ? 0 : 12; c.seed = 3; }
            sim_expose(&c, e, 0.5, a.f);
            sim_expose_reference(&c, e, 0.5, b.f);
            CHECK_EQ(frames_differ(&c, &a, &b), 0);
        }
        free(e);
    }
    TEST("a small sun's energy on the sensor is its L·Ω to 0.2% wherever it falls (noise off)") {
        static const double zen[12] = {0, 0.5, 1, 2, 3, 6, 9, 20, 45, 70, 85, 89}, azi[4] = {0, 17, 45, 100};
        static float bg[64 * 32 * 3];
        sim_camera c;
        float *without, *om;
        double unit = 1, truth, worst = 0;
        int z, k, bad = 0;
        for (i = 0; i < 64 * 32 * 3; i++) bg[i] = BG_L;
        sim_default(&c);
        c.full_well = 0;
        without = sim_sensor_radiance(&c, bg, 64, 32, 0);
        om = pixel_solid_angles(&c);
        CHECK(without && om);
        if (without) unit = without[((size_t)240 * c.w + 320) * 3] / BG_L; /* the sensor's value of radiance 1 */
        c.nsrc = 1;
        memset(&c.src[0], 0, sizeof c.src[0]);
        c.src[0].radius_deg = SUN_RADIUS_DEG;
        c.src[0].rgb[0] = c.src[0].rgb[1] = c.src[0].rgb[2] = SUN_L;
        /* a disc's radiance adds to the map's (sim_radiance), so the excess over the background is SUN_L */
        truth = SUN_L * 2 * 3.14159265358979323846 * (1 - cos(SUN_RADIUS_DEG * 3.14159265358979323846 / 180));
        printf("  sensor energy / L·Ω of a %.2f° disc (unit %.6f):\n  zenith°  az 0°     az 17°    az 45°    az 100°\n", SUN_RADIUS_DEG, unit);
        for (z = 0; without && om && z < 12; z++) {
            printf("  %5.1f ", zen[z]);
            for (k = 0; k < 4; k++) {
                double r = sun_energy(&c, bg, 64, 32, without, om, unit, zen[z], azi[k]) / truth;
                printf("  %.5f", r);
                if (r != r) bad = 1;
                else if (fabs(r - 1) > worst) worst = fabs(r - 1);
            }
            printf("\n");
        }
        printf("  worst |ratio - 1| %.2e\n", worst);
        CHECK(!bad && worst <= 0.002);
        free(without); free(om);
    }
    burst_free(&a);
    burst_free(&b);
    free(map);
    return check_summary("sim-render");
}
