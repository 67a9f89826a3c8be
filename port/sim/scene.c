/* SPDX-License-Identifier: MIT */
#include "scene.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define SC_PI 3.14159265358979323846

void scene_store(ep_image *im, const float *rgb)
{
    size_t n = (size_t)im->w * im->h * 3, i;
    float peak = 0;
    int e;
    for (i = 0; i < n; i++) if (rgb[i] > peak) peak = rgb[i];
    frexpf(peak > 0 ? peak : 1, &e); /* peak < 2^e */
    im->scale_log2 = (int16_t)(e - 32);
    for (i = 0; i < n; i++) {
        double q = ldexp(rgb[i] > 0 ? rgb[i] : 0, 32 - e);
        im->px[i] = q >= 4294967295.0 ? 0xFFFFFFFFu : (uint32_t)(q + 0.5);
    }
}

/* Angular distance between the pixel direction and (theta, phi), in radians. */
static double angle_to(double st, double ct, double phi, double t2, double p2)
{
    double d = st * sin(t2) * cos(phi - p2) + ct * cos(t2);
    return acos(d > 1 ? 1 : d < -1 ? -1 : d);
}

void scene_render(ep_image *im, unsigned variant)
{
    unsigned w = im->w, h = im->h, u, v;
    float *rgb = malloc(sizeof(float) * w * h * 3);
    double tm = im->layout == EP_HEMISPHERE ? SC_PI / 2 : SC_PI;
    double sun_t = 0.35 + 0.3 * (variant % 3), sun_p = 1.0 + 1.7 * variant;
    double lamp_p = 4.0 + 0.9 * variant;
    if (!rgb) return;
    for (v = 0; v < h; v++) {
        double th = tm * (v + 0.5) / h, st = sin(th), ct = cos(th);
        for (u = 0; u < w; u++) {
            double ph = 2 * SC_PI * (u + 0.5) / w, r, g, b;
            float *p = rgb + ((size_t)v * w + u) * 3;
            if (ct > 0) { /* sky: deep blue at the zenith, pale at the horizon */
                double k = pow(ct, 0.6);
                r = 0.9 - 0.6 * k; g = 1.1 - 0.5 * k; b = 1.6 - 0.2 * k;
            } else { /* ground: warm grey with a soft bright patch */
                r = 0.30; g = 0.24; b = 0.18;
                if (angle_to(st, ct, ph, 2.4, sun_p + SC_PI) < 0.5) { r *= 3; g *= 3; b *= 3; }
            }
            if (angle_to(st, ct, ph, sun_t, sun_p) < 0.02) { r = 2.0e5; g = 1.9e5; b = 1.6e5; }
            /* a window: a bright rectangle near the horizon */
            if (th > 1.1 && th < 1.45 && fabs(fmod(ph - lamp_p + 3 * SC_PI, 2 * SC_PI) - SC_PI) < 0.3) { r += 12; g += 13; b += 15; }
            /* two lamps, warm and small */
            if (angle_to(st, ct, ph, 0.9, lamp_p) < 0.06) { r += 900; g += 700; b += 400; }
            if (angle_to(st, ct, ph, 1.9, lamp_p + 2.2) < 0.08) { r += 300; g += 250; b += 200; }
            p[0] = (float)r; p[1] = (float)g; p[2] = (float)b;
        }
    }
    scene_store(im, rgb);
    free(rgb);
}

/* The room the server's simulated camera sees: painted walls, a floor and a white ceiling
 * lit from a window with sky and sun-lit buildings in it, and two ceiling lamps. */
float *scene_room(int w, int h)
{
    float *rgb = malloc(sizeof(float) * (size_t)w * h * 3);
    int u, v;
    if (!rgb) return NULL;
    for (v = 0; v < h; v++) {
        double th = SC_PI * (v + 0.5) / h, st = sin(th), ct = cos(th);
        for (u = 0; u < w; u++) {
            double ph = 2 * SC_PI * (u + 0.5) / w, r, g, b, dw = fabs(fmod(ph + 3 * SC_PI - 1.2, 2 * SC_PI) - SC_PI);
            float *p = rgb + ((size_t)v * w + u) * 3;
            if (ct > 0.75) { r = 0.55; g = 0.55; b = 0.52; }      /* ceiling */
            else if (ct > -0.35) { r = 0.35; g = 0.30; b = 0.24; } /* walls */
            else { r = 0.18; g = 0.12; b = 0.08; }                /* wooden floor */
            if (dw < 0.45 && th > 1.05 && th < 1.5) {              /* the window: sky above, buildings below */
                if (th < 1.35) { r = 40 + 20 * (th - 1.05); g = 55 + 15 * (th - 1.05); b = 80; }
                else { r = 25; g = 22; b = 18; }
            }
            if (angle_to(st, ct, ph, 0.35, 0.4) < 0.04 || angle_to(st, ct, ph, 0.35, 0.4 + SC_PI) < 0.04) {
                r = 3000; g = 2600; b = 1900; /* the ceiling lamps, warm */
            }
            p[0] = (float)r; p[1] = (float)g; p[2] = (float)b;
        }
    }
    return rgb;
}

/* ---- Near lights seen from a place */

float *scene_near(const float *map, int w, int h, const scene_point *pt, unsigned np, const double at[3])
{
    float *out = malloc(sizeof *out * (size_t)w * h * 3);
    unsigned i;
    int u, v;
    if (!out) return NULL;
    memcpy(out, map, sizeof *out * (size_t)w * h * 3);
    for (i = 0; i < np; i++) {
        double c[3], d, ca, omega, L[3], pix = 3.14159265358979 / h;
        unsigned k;
        for (k = 0; k < 3; k++) c[k] = pt[i].pos[k] - at[k];
        d = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        for (k = 0; k < 3; k++) c[k] /= d;
        ca = sqrt(1 - (pt[i].radius_m / d) * (pt[i].radius_m / d)); /* cos of the disc's angular radius */
        omega = 2 * 3.14159265358979 * (1 - ca);
        for (k = 0; k < 3; k++) L[k] = pt[i].rgb[k] / (d * d) / omega;
        for (v = 0; v < h; v++)
            for (u = 0; u < w; u++) {
                double th = 3.14159265358979 * (v + 0.5) / h, ph = 2 * 3.14159265358979 * (u + 0.5) / w, cov = 0;
                double dir[3] = {sin(th) * cos(ph), sin(th) * sin(ph), cos(th)};
                int a, b;
                /* pixels within a pixel's diagonal of the disc: 8 x 8 points for the covered fraction */
                if (dir[0] * c[0] + dir[1] * c[1] + dir[2] * c[2] < cos(acos(ca) + 1.5 * pix * (sin(th) > 0.05 ? 2 / sin(th) : 40))) continue;
                for (a = 0; a < 8; a++)
                    for (b = 0; b < 8; b++) {
                        double t2 = 3.14159265358979 * (v + (a + 0.5) / 8) / h, p2 = 2 * 3.14159265358979 * (u + (b + 0.5) / 8) / w;
                        double e[3] = {sin(t2) * cos(p2), sin(t2) * sin(p2), cos(t2)};
                        cov += e[0] * c[0] + e[1] * c[1] + e[2] * c[2] >= ca;
                    }
                for (k = 0; k < 3; k++) out[3 * ((size_t)v * w + u) + k] += (float)(L[k] * cov / 64);
            }
    }
    return out;
}
