/* SPDX-License-Identifier: MIT */
/* A procedural environment for demos and tests on machines without real maps
 * (a host tool; may use floats). */
#ifndef EP_SCENE_H
#define EP_SCENE_H
#include "../../envprobe.h"

/* Renders the built-in scene, a full-sphere map: a blue sky over a warm ground, a
 * sun 2^20 times brighter than the ground, a window and two lamps. variant (0..)
 * moves the sun and lamps so tests get more than one scene. im must be set up with
 * ep_image_init; its values are scaled so the brightest channel fills 32 bits. */
void scene_render(ep_image *im, unsigned variant);

/* Stores linear float radiance (w*h*3) into im, choosing scale_log2 for its peak. */
void scene_store(ep_image *im, const float *rgb);
/* The server's built-in room, a full-sphere w x h float RGB map (malloc'ed; NULL without memory):
 * walls, floor and ceiling, a window with sky, two ceiling lamps. Its moving flashlight is a
 * sim_source the server adds. */
float *scene_room(int w, int h);

/* A near light for scenes seen from several places: a sphere of radius_m at pos (metres) with
 * intensity rgb, so a surface at distance r facing it receives rgb / r². */
typedef struct {
    double pos[3], radius_m, rgb[3];
} scene_point;

/* What a camera at `at` sees: the distant map (w x h float RGB, full sphere) with the near
 * lights drawn over it, each as a disc of uniform radiance whose power there is rgb / r²
 * (pixels at its edge by their covered fraction). A new w x h float map (malloc'ed), or NULL. */
float *scene_near(const float *map, int w, int h, const scene_point *pt, unsigned np, const double at[3]);
#endif
