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
#endif
