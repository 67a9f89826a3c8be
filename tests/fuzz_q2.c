/* libFuzzer target for the compact-tree parser: any input is refused with a code or parses
 * into a tree whose lights can be made; nothing is read past len. */
#include <stdint.h>
#include <stdlib.h>

#include "../envprobe.h"

static ep_q2leaf leaves[4096];
static ep_light lights[4096];

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ep_q2compact c;
    ep_lightset ls;
    uint32_t i;
    c.leaf = leaves; c.cap = 4096;
    if (ep_q2_parse(data, len, &c) != EP_OK) return 0;
    if (c.count < 12 || c.count > c.cap || c.order > EP_HPX_MAX_ORDER) abort();
    for (i = 0; i < c.count; i++)
        if (c.leaf[i].level > c.order || c.leaf[i].idx >= (12u << 2 * c.leaf[i].level)) abort();
    ls.light = lights; ls.cap = 4096;
    if (ep_q2c_lights(&c, EP_PLACE_CENTROID, &ls) != EP_OK) abort();
    if (ep_q2c_lights(&c, EP_PLACE_CENTRE, &ls) != EP_OK) abort();
    return 0;
}
