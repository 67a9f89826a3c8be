/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the compact-tree parser and what takes its output: any input is
 * refused with a code, or parses into a tree whose lights can be made, which merges with
 * itself and with a plain 12-quad tree (Algorithm 2) into a tree of the asked count, and
 * writes back into bytes that parse again; nothing is read past len. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "../envprobe.h"

#define CAP 4096
static ep_q2leaf leaves[CAP], base_leaves[12], merged_leaves[CAP], again_leaves[CAP];
static ep_light lights[CAP];
static ep_q2mnode mnodes[2 * CAP];
static ep_q2hent heap[2 * CAP];
static uint8_t bytes[1 << 20];

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ep_q2compact c, base, merged, again;
    const ep_q2compact *in[3];
    ep_q2merge_info info;
    ep_lightset ls;
    ep_buf b;
    uint32_t i, w[3] = {1, 2, 3}, lit = 0;
    ep_err e;
    c.leaf = leaves; c.cap = CAP;
    if (ep_q2_parse(data, len, &c) != EP_OK) return 0;
    if (c.count < 12 || c.count > c.cap || c.order > EP_HPX_MAX_ORDER) abort();
    for (i = 0; i < c.count; i++)
        if (c.leaf[i].level > c.order || c.leaf[i].idx >= (12u << 2 * c.leaf[i].level)) abort();
    ls.light = lights; ls.cap = CAP;
    if (ep_q2c_lights(&c, EP_PLACE_CENTROID, &ls) != EP_OK) abort();
    if (ep_q2c_lights(&c, EP_PLACE_CENTRE, &ls) != EP_OK) abort();
    /* the merge: with itself, and with 12 equal base quads */
    memset(&base, 0, sizeof base);
    base.leaf = base_leaves; base.cap = base.count = 12; base.unit_mant = 1u << 31; base.unit_log2 = -40;
    for (i = 0; i < 12; i++) {
        memset(&base_leaves[i], 0, sizeof base_leaves[i]);
        base_leaves[i].idx = i;
        base_leaves[i].sum[0] = base_leaves[i].sum[1] = base_leaves[i].sum[2] = base_leaves[i].sum[3] = 1000;
    }
    in[0] = &c; in[1] = &c; in[2] = &base;
    merged.leaf = merged_leaves; merged.cap = CAP;
    e = ep_q2_merge(in, w, 3, 200, mnodes, heap, 2 * CAP, &merged, &info);
    if (e != EP_OK) {
        if (e != EP_E_SPACE) abort(); /* a parsed tree always tiles the sphere */
        return 0;
    }
    for (i = 0; i < merged.count; i++) lit += merged.leaf[i].sum[3] != 0;
    if (lit > ep_q2_count(200) + 2) abort(); /* never more lights than a build of 200 gives */
    if (ep_q2c_lights(&merged, EP_PLACE_CENTROID, &ls) != EP_OK || ls.count != lit) abort();
    b.buf = bytes; b.cap = sizeof bytes; b.len = 0;
    if (ep_q2c_write_frame(&merged, 1, 2, ep_buf_write, &b) != EP_OK) abort();
    again.leaf = again_leaves; again.cap = CAP;
    if (ep_q2_parse(bytes, b.len, &again) != EP_OK || again.count != merged.count) abort();
    return 0;
}
