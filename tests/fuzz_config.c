/* SPDX-License-Identifier: MIT */
/* libFuzzer target for the device's /config parser (a POST's form): any form is refused with a
 * reason and changes nothing, or is taken whole into a configuration that can run (its values
 * in their documented ranges, its JSON written); nothing is read past len. */
#include <stdlib.h>
#include <string.h>

#include "../port/linux/config.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t len)
{
    srv_cfg c, before;
    char why[320], json[4096];
    const char *bad;
    uint8_t *copy = malloc(len ? len : 1); /* exactly len bytes: ASan sees a read past them */
    if (!copy) return 0;
    memcpy(copy, data, len);
    cfg_defaults(&c);
    before = c;
    why[0] = 0;
    bad = cfg_form(&c, copy, len, why, sizeof why);
    if (bad) {
        if (bad != why || !why[0] || !memchr(why, 0, sizeof why)) abort(); /* a reason, NUL-terminated */
        if (memcmp(&c, &before, sizeof c)) abort(); /* all or nothing */
    } else {
        unsigned k;
        if (cfg_check(&c, why, sizeof why)) abort(); /* a configuration taken must run */
        if (c.method < 0 || c.method >= TRK_COUNT || c.n > 1024 || c.max < 12 || c.max > 1024) abort();
        if (!(c.fps >= 0.1 && c.fps <= 60) || !(c.keep >= 0 && c.keep <= 0.999) || !(c.decay >= 0 && c.decay <= 1)) abort();
        if (c.history < 1 || c.history > EP_FILTER_MAX_HISTORY || c.nexp > EP_MAX_FRAMES || !c.tolerance_ppm || c.tolerance_ppm >= 1000000) abort();
        for (k = 0; k < c.nexp; k++) if (!(c.times[k] >= 1e-6 && c.times[k] <= 10) || (k && c.times[k] >= c.times[k - 1])) abort();
        if (cfg_json(&c, json, sizeof json) >= sizeof json || !strchr(json, '}')) abort();
    }
    free(copy);
    return 0;
}
