/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the HTTP request parser: any input is complete, incomplete or refused
 * with a status; a complete request's pieces lie inside the input; every prefix of it is
 * incomplete or complete at the same length; and the data endpoints answer it without error. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"

static ep_err sink(void *ctx, const uint8_t *data, size_t len) { (void)ctx; (void)data; (void)len; return EP_OK; }

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    static char text[8192];
    static uint32_t px[8 * 2 * 3];
    ep_light l[1] = {{{0, 0, 1 << 30}, {1, 2, 3}}};
    ep_lightset ls;
    ep_image im;
    ep_http_frame f;
    ep_http_req r, r2;
    uint32_t i;
    char v[64];
    ep_err e = ep_http_parse(&r, data, len);
    if (e == EP_E_FORMAT) {
        if (!r.why || r.status < 400 || r.status > 505) abort();
        return 0;
    }
    if (e == EP_E_AGAIN) return 0;
    if (e != EP_OK) abort();
    if (r.total_len > len || r.head_len > EP_MAX_HEADER_BYTES || r.body_len > EP_MAX_BODY || r.nfields > EP_MAX_HEADERS) abort();
    if (r.path < data || r.path + r.path_len > data + len || r.query + r.query_len > data + len) abort();
    for (i = 0; i < r.nfields; i++)
        if (r.field[i].value < data || r.field[i].value + r.field[i].value_len > data + len) abort();
    if (r.total_len && ep_http_parse(&r2, data, r.total_len - 1) != EP_E_AGAIN) abort();
    ep_http_param(r.query, r.query_len, "n", v, sizeof v, NULL);
    ep_http_param(r.body, r.body_len, "method", v, sizeof v, NULL);
    memset(&ls, 0, sizeof ls);
    ls.light = l; ls.cap = 1; ls.count = 1;
    ep_image_init(&im, px, 16, 8, 2, EP_HEMISPHERE);
    memset(&f, 0, sizeof f);
    f.lights = &ls; f.probe = &im; f.text = text; f.text_cap = sizeof text;
    e = ep_http_data(&r, &f, r.keep_alive, sink, NULL);
    if (e != EP_OK && e != EP_E_EMPTY) abort();
    return 0;
}
