/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the HTTP response parser (the merging client's): any input is
 * incomplete, refused with a reason, or parses into a body inside the input. */
#include <stdint.h>
#include <stdlib.h>

#include "../envprobe.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ep_http_resp_in r;
    ep_err e = ep_http_parse_response(&r, data, len, 1 << 20);
    if (e == EP_E_FORMAT && !r.head.why) abort();
    if (e != EP_OK) return 0;
    if (r.status < 100 || r.status > 599 || r.head.total_len > len || r.head.body + r.head.body_len != data + r.head.total_len) abort();
    return 0;
}
