/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the exposure-times reader (`--times` and a burst's times.txt): any text
 * is refused with a reason, or gives 1 to EP_MAX_FRAMES times, each above 0 and up to 4000 s;
 * nothing is read past len. */
#include <stdlib.h>
#include <string.h>

#include "../port/linux/host.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    double t[EP_MAX_FRAMES];
    unsigned n = 0, k;
    char why[160];
    char *copy = malloc(len ? len : 1); /* exactly len bytes, no NUL after them */
    if (!copy) return 0;
    memcpy(copy, data, len);
    why[0] = 0;
    if (times_parse(copy, len, t, &n, why, sizeof why)) {
        if (!why[0] || !memchr(why, 0, sizeof why)) abort();
    } else {
        if (n < 1 || n > EP_MAX_FRAMES) abort();
        for (k = 0; k < n; k++) if (!(t[k] > 0 && t[k] <= 4000)) abort();
    }
    free(copy);
    return 0;
}
