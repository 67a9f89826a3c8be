/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the light-set reader (/lights.bin, EPL1) and the PDF merge of what it
 * reads: any input is refused with a code, or parses into lights of unit-bounded directions
 * that merge with themselves; nothing is read past len. */
#include <stdint.h>
#include <stdlib.h>

#include "../envprobe.h"

#define CAP 4096
static ep_light lights[CAP], merged[CAP];

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ep_lightset ls, out;
    const ep_lightset *in[2];
    uint32_t i, w[2] = {3, 1};
    unsigned c;
    ls.light = lights; ls.cap = CAP;
    if (ep_lights_bin_parse(data, len, &ls) != EP_OK) return 0;
    if (ls.count > CAP || len != 24 + (size_t)ls.count * 24) abort();
    for (i = 0; i < ls.count; i++)
        for (c = 0; c < 3; c++) if (ls.light[i].dir_q30[c] > (1 << 30) || ls.light[i].dir_q30[c] < -(1 << 30)) abort();
    in[0] = &ls; in[1] = &ls;
    out.light = merged; out.cap = CAP;
    if (ep_lights_merge(in, w, 2, &out) != EP_OK || out.count != ls.count) abort();
    return 0;
}
