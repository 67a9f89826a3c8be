/* SPDX-License-Identifier: MIT */
/* The area table's words for tests/size_ctx.c's N900 configuration (the default lens on a 640x480
 * sensor into a 360x90 probe): an area table's size follows the lens, so it has no macro, and
 * `make size` asks the core at build time and passes it as -DTABLE_WORDS. */
#include <stdio.h>
#include "../envprobe.h"

int main(void)
{
    ep_calib cal;
    ep_calib_default(&cal);
    cal.lens.w = 640; cal.lens.h = 480;
    printf("%zu\n", ep_remap_words(&cal.lens, 360, 90, EP_TAPS_AREA));
    return 0;
}
