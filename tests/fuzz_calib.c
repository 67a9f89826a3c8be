/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the calibration text parser: any input is refused with EP_E_FORMAT
 * and a line, or parses into a calibration whose remap table builds and whose lens projects;
 * nothing is read past len. */
#include <stdint.h>
#include <stdlib.h>

#include "../envprobe.h"

static uint32_t work[4 * 64 * 16 + EP_MAX_HEIGHT + 1 + 16];

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ep_calib c;
    ep_remap r;
    unsigned line = 0, z;
    const char *why = NULL;
    int32_t x, y;
    ep_err e = ep_calib_parse(&c, (const char *)data, len, 0, &line, &why);
    if (e != EP_OK) {
        if (e != EP_E_FORMAT || !why || line == 0) abort();
        return 0;
    }
    if (c.bits != 8 && c.bits != 10) abort();
    for (z = 1; z < (1u << c.bits); z++) if (c.response[z] < c.response[z - 1]) abort();
    if (c.lens.w < 2 || c.lens.h < 2 || c.lens.w > EP_MAX_WIDTH || c.lens.h > EP_MAX_HEIGHT) abort();
    (void)ep_lens_project(&c.lens, 1u << 29, 12345u, &x, &y);
    if (ep_remap_build(&r, &c.lens, 64, 16, (uint8_t)(len & 1 ? 4 : 1), work, sizeof work / sizeof work[0]) != EP_OK) abort();
    if (r.count > (uint32_t)r.taps * 64 * 16 || r.unseen > 64 * 16) abort();
    return 0;
}
