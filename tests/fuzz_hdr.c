/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the Radiance reader. Any input must either fail with a code or
 * decode; a decoded image must survive a write and a second read unchanged. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"

#define FUZZ_MAX_PX (1u << 18)
static uint32_t px[FUZZ_MAX_PX * 3], px2[FUZZ_MAX_PX * 3];
static uint8_t out[FUZZ_MAX_PX * 5 + 4096];

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ep_image im, im2;
    ep_hdr_info info;
    ep_buf sink;
    ep_err e;
    im.px = px; im.cap_px = FUZZ_MAX_PX;
    e = ep_hdr_read(data, len, &im, &info);
    if (e != EP_OK) {
        if (!info.why && e != EP_E_ARG) abort(); /* every failure says why */
        if (info.error_offset > len) abort();
        return 0;
    }
    sink.buf = out; sink.cap = sizeof out; sink.len = 0;
    if (ep_hdr_write(&im, ep_buf_write, &sink) != EP_OK) abort();
    im2.px = px2; im2.cap_px = FUZZ_MAX_PX;
    if (ep_hdr_read(out, sink.len, &im2, NULL) != EP_OK) abort();
    if (im2.w != im.w || im2.h != im.h || im2.layout != im.layout) abort();
    /* what was read without EXPOSURE is RGBE already (a mantissa of at most 8 bits), so the
       writer keeps it exactly; an EXPOSURE divides it into more bits, which RGBE rounds */
    if (info.exposure_q16 == 65536) {
        size_t i, n = (size_t)im.w * im.h * 3;
        int ds = im.scale_log2 - im2.scale_log2;
        for (i = 0; i < n; i++) {
            uint64_t a = px[i], b = px2[i];
            if (ds >= 0 ? (ds < 40 && (a << ds) != b) : (-ds < 40 && a != (b << -ds))) abort();
        }
    }
    return 0;
}
