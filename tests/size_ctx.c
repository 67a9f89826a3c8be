/* The RAM of the default static context: the paper's 360x90 polar probe, its Pharr CDFs
 * and 256 lights, as a firmware would declare them. `make size` links this for each CPU. */
#include "../envprobe.h"

#define PROBE_W 360
#define PROBE_H 90
#define LIGHTS 256

static uint32_t probe_px[PROBE_W * PROBE_H * 3];
static uint32_t pharr_work[PROBE_W * PROBE_H + 2 * PROBE_H];
static ep_light light_buf[LIGHTS];
static ep_image probe;
static ep_pharr pharr;
static ep_lightset lights;

int ep_default_context(void);
int ep_default_context(void)
{
    lights.light = light_buf;
    lights.cap = LIGHTS;
    if (ep_image_init(&probe, probe_px, PROBE_W * PROBE_H, PROBE_W, PROBE_H, EP_HEMISPHERE) != EP_OK) return 1;
    if (ep_pharr_build(&pharr, &probe, pharr_work, sizeof pharr_work / sizeof pharr_work[0]) != EP_OK) return 2;
    return ep_pharr_sample(&pharr, LIGHTS, &lights) != EP_OK;
}
