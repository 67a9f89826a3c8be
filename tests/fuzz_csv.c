/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the command line's light CSV reader (eval, render): any input is
 * refused with a message, or gives at least one light, each a unit direction (to 1e-3) with a
 * power in [0, 1e30]; nothing is read past len. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#include "../port/tools/eval.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    ev_light *l = NULL;
    char err[200];
    long n, i;
    int c;
    err[0] = 0;
    n = ev_parse_csv((const char *)data, len, &l, err, sizeof err);
    if (n < 0) { if (!err[0] || l) abort(); return 0; }
    if (n < 1 || !l) abort();
    for (i = 0; i < n; i++) {
        double norm = sqrt(l[i].dir[0] * l[i].dir[0] + l[i].dir[1] * l[i].dir[1] + l[i].dir[2] * l[i].dir[2]);
        if (!(fabs(norm - 1) <= 1e-3)) abort();
        for (c = 0; c < 3; c++) if (!(l[i].rgb[c] >= 0 && l[i].rgb[c] <= 1e30)) abort();
    }
    free(l);
    return 0;
}
