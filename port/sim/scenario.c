/* SPDX-License-Identifier: MIT */
#include "scenario.h"

#include <math.h>
#include <string.h>

#define SCN_PI 3.14159265358979323846

static const char *const scn_name[SCN_COUNT] = {"flashlight", "swing", "onoff", "local", "flicker", "noise"};

int scn_find(const char *name)
{
    int i;
    for (i = 0; i < SCN_COUNT; i++) if (!strcmp(name, scn_name[i])) return i;
    return -1;
}

/* ∫ Y dω over the map's upper hemisphere. */
static double upper_power(const float *map, int mw, int mh)
{
    double p = 0;
    int u, v;
    for (v = 0; v < mh / 2; v++) {
        double dw = 2 * SCN_PI / mw * (cos(SCN_PI * v / mh) - cos(SCN_PI * (v + 1) / mh));
        for (u = 0; u < mw; u++) {
            const float *c = map + ((size_t)v * mw + u) * 3;
            p += dw * (0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]);
        }
    }
    return p;
}

/* The azimuth, in degrees, where the map is darkest at polar angle theta (the mean luminance of
 * a 10°-wide disc, every 5°): a source there is the light of its part of the sky, whatever the
 * map, rather than a change on top of one of the map's own lights. */
static double darkest_azimuth(const float *map, int mw, int mh, double theta)
{
    double best = -1, best_phi = 0, phi;
    for (phi = 0; phi < 360; phi += 5) {
        double ct = cos(theta * SCN_PI / 180), st = sin(theta * SCN_PI / 180), c[3] = {st * cos(phi * SCN_PI / 180), st * sin(phi * SCN_PI / 180), ct};
        double sum = 0, w = 0;
        int u, v;
        for (v = 0; v < mh / 2; v++) {
            double th = SCN_PI * (v + 0.5) / mh;
            for (u = 0; u < mw; u++) {
                double ph = 2 * SCN_PI * (u + 0.5) / mw, d = sin(th) * cos(ph) * c[0] + sin(th) * sin(ph) * c[1] + cos(th) * c[2];
                const float *p = map + ((size_t)v * mw + u) * 3;
                if (d < cos(5 * SCN_PI / 180)) continue;
                sum += sin(th) * (0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]);
                w += sin(th);
            }
        }
        if (w > 0 && (best < 0 || sum / w < best)) { best = sum / w; best_phi = phi; }
    }
    return best_phi;
}

/* A warm disc of the given radius whose power is `share` times the map's upper hemisphere. */
static void add_source(scn *s, double p_up, double theta, double phi, double radius, double share, int kind, double rate, double amp)
{
    sim_source *src = &s->cam.src[s->cam.nsrc++];
    static const double warm[3] = {1.0, 0.9, 0.75}; /* luminance 0.9032 */
    double L = share * p_up / (2 * SCN_PI * (1 - cos(radius * SCN_PI / 180))) / 0.9032;
    int c;
    memset(src, 0, sizeof *src);
    src->theta_deg = theta; src->phi_deg = phi; src->radius_deg = radius;
    for (c = 0; c < 3; c++) src->rgb[c] = L * warm[c];
    src->kind = kind; src->rate_hz = rate; src->amp = amp;
}

void scn_setup(scn *s, int id, const float *map, int mw, int mh)
{
    double p = upper_power(map, mw, mh), fps;
    memset(s, 0, sizeof *s);
    sim_default(&s->cam);
    s->cam.fps = fps = 15; /* a light probe's rate: the paper's device ran a few frames a second */
    s->id = id; s->name = scn_name[id]; s->frames = 60;
    s->tracked = s->region = -1;
    s->noise = 0; /* without the camera only (f) is noisy, so the others measure the method alone */
    switch (id) {
    case SCN_FLASHLIGHT: /* as the paper's Figure 5: a flashlight carried round the camera, 6° a frame */
        s->what = "a flashlight (3°, as bright as the sky) carried round the camera at 50° from the zenith, 6° a frame";
        add_source(s, p, 50, 0, 3, 1.0, SIM_MOVE, fps / 60.0, 0);
        s->tracked = 0;
        break;
    case SCN_SWING: /* a subtle movement: ±3° at 0.5 Hz, at most 0.63° a frame */
        s->what = "a bulb (1°, a twentieth of the sky's power) swinging ±3° at 0.5 Hz, 35° from the zenith, where the map is darkest";
        add_source(s, p, 35, darkest_azimuth(map, mw, mh, 35), 1, 0.05, SIM_SWING, 0.5, 3);
        s->tracked = 0;
        break;
    case SCN_ONOFF: /* the main light off at frame 20, on again at 40 */
        s->what = "the main light (2°, twice the sky's power) switched off at frame 20 and on at frame 40";
        add_source(s, p, 40, 200, 2, 2.0, SIM_SWITCH, fps / 40.0, 0);
        s->nsteps = 2; s->step[0] = 20; s->step[1] = 40;
        break;
    case SCN_LOCAL: /* a lamp switches on at frame 30 low on one side; the rest stays */
        s->what = "a small lamp (2°, a third of the sky's power) switched on at frame 30, 70° from the zenith";
        add_source(s, p, 70, 300, 2, 0.33, SIM_SWITCH, 0.01, 0);
        s->cam.src[0].t0 = 30 / fps; /* off before frame 30, on for 50 s after */
        s->region = 0; s->region_deg = 30;
        s->nsteps = 1; s->step[0] = 30;
        break;
    case SCN_FLICKER: /* a fluorescent panel at 100 Hz seen at 15 fps: it beats at 5 Hz */
        s->what = "a fluorescent panel (5°, as bright as the sky) flickering ±50% at 100 Hz, aliased by 15 fps to 5 Hz, where the map is darkest";
        add_source(s, p, 20, darkest_azimuth(map, mw, mh, 20), 5, 1.0, SIM_FLICKER, 100, 0.5);
        break;
    default: /* SCN_NOISE: after fusion each pixel has about the relative noise of its best exposure */
        s->what = "the map alone, still, with 1% noise in every pixel";
        s->noise = 0.01;
        break;
    }
}

double scn_time(const scn *s, unsigned f) { return (f + 0.5) / s->cam.fps; }

void scn_truth(const scn *s, const float *base, unsigned f, int pw, int ph, float *out)
{
    double t = scn_time(s, f);
    unsigned k;
    int u, v, j, c;
    memcpy(out, base, sizeof *out * (size_t)pw * ph * 3);
    for (k = 0; k < s->cam.nsrc; k++) {
        const sim_source *src = &s->cam.src[k];
        double sd[3], gain, near = cos((src->radius_deg + 2.0) * SCN_PI / 180), cr = cos(src->radius_deg * SCN_PI / 180);
        sim_source_at(src, t, sd, &gain);
        if (gain == 0) continue;
        for (v = 0; v < ph; v++)
            for (u = 0; u < pw; u++) {
                double th = (SCN_PI / 2) * (v + 0.5) / ph, phi = 2 * SCN_PI * (u + 0.5) / pw, acc = 0, wsum = 0;
                if (sin(th) * cos(phi) * sd[0] + sin(th) * sin(phi) * sd[1] + cos(th) * sd[2] < near) continue; /* far from it */
                for (j = 0; j < 64; j++) { /* 8 x 8 points, weighted by solid angle */
                    double a = (SCN_PI / 2) * (v + (j / 8 + 0.5) / 8) / ph, b = 2 * SCN_PI * (u + (j % 8 + 0.5) / 8) / pw, w = sin(a);
                    double dot = sin(a) * cos(b) * sd[0] + sin(a) * sin(b) * sd[1] + cos(a) * sd[2];
                    if (dot >= cr) acc += w;
                    wsum += w;
                }
                for (c = 0; c < 3; c++) out[((size_t)v * pw + u) * 3 + c] += (float)(gain * src->rgb[c] * acc / wsum);
            }
    }
}

/* A deterministic standard normal deviate (xorshift and Box-Muller). */
static double scn_normal(uint64_t *x)
{
    double u1, u2;
    *x ^= *x << 13; *x ^= *x >> 7; *x ^= *x << 17;
    u1 = ((*x >> 11) + 0.5) / 9007199254740992.0;
    *x ^= *x << 13; *x ^= *x >> 7; *x ^= *x << 17;
    u2 = ((*x >> 11) + 0.5) / 9007199254740992.0;
    return sqrt(-2 * log(u1)) * cos(2 * SCN_PI * u2);
}

void scn_noisy(const scn *s, const float *truth, unsigned f, int pw, int ph, float *out)
{
    uint64_t x = 0x9E3779B97F4A7C15ull ^ ((uint64_t)(f + 1) * 0xD1B54A32D192ED03ull);
    size_t i, n = (size_t)pw * ph * 3;
    for (i = 0; i < n; i++) {
        double g = 1 + s->noise * scn_normal(&x);
        out[i] = (float)(truth[i] * (g > 0 ? g : 0));
    }
}
