/* SPDX-License-Identifier: MIT */
/* The streamed capture test alone, for the Cortex-M3 (see capture_stream.h). */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "../envprobe.h"
#include "check.h"
#include "golden.h"

static uint32_t hash32(uint32_t h, const void *data, size_t n)
{
    const uint8_t *p = (const uint8_t *)data;
    while (n--) { h ^= *p++; h *= 16777619u; } /* FNV-1a, as tests/unit.c */
    return h;
}

#include "capture_stream.h"

int main(void)
{
    uint32_t hash = 0;
    test_capture_stream(&hash);
    return check_summary("capture-mcu");
}
