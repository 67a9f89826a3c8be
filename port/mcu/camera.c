/* SPDX-License-Identifier: MIT */
/* The microcontroller camera layer: see camera.h. */
#include "camera.h"

#include <string.h>

static void expose(mcu_cam *c)
{
    if (c->s.set_exposure) c->s.set_exposure(c->s.sensor, c->times_us[c->k], 256); /* gain 1: the burst varies time alone */
    c->skip = c->s.settle_frames;
    c->next_y = 0;
}

ep_err mcu_cam_begin(mcu_cam *c, const mcu_sensor *s, const ep_remap *map, const ep_calib *cal, uint8_t format,
                     const uint32_t *times_us, unsigned n, ep_image *probe, uint8_t *wsum)
{
    size_t bpp = format == EP_PIX_RGB565 || format == EP_PIX_YUYV || format == EP_PIX_UYVY ? 2 : 0;
    unsigned k;
    ep_err e;
    if (!c || !s || !map || !cal || !times_us || !n || n > EP_MAX_FRAMES || !bpp) return EP_E_ARG;
    if ((size_t)cal->lens.w * bpp > MCU_MAX_LINE) return EP_E_RANGE;
    memset(c, 0, sizeof *c);
    c->s = *s;
    c->nexp = n;
    c->w = cal->lens.w; c->h = cal->lens.h;
    c->line_bytes = (size_t)c->w * bpp;
    for (k = 0; k < n; k++) { /* the times the sensor can take: whole lines, one at least */
        uint32_t t = times_us[k];
        if (s->line_us) { t = (t + s->line_us / 2) / s->line_us * s->line_us; if (!t) t = s->line_us; }
        c->times_us[k] = t;
    }
    if ((e = ep_fuse_begin(&c->fuse, map, cal, format, c->times_us, n, probe, wsum, NULL, NULL)) != EP_OK) return e;
    expose(c);
    return EP_OK;
}

ep_err mcu_cam_lines(mcu_cam *c, uint16_t y, const uint8_t *lines, uint16_t count, size_t stride)
{
    uint16_t i;
    if (!c || !lines || c->done) return EP_E_ARG;
    if (y != c->next_y || (size_t)y + count > c->h) { c->next_y = 0; return EP_E_ARG; } /* out of order: wait for the next frame */
    for (i = 0; i < count; i++) {
        const uint8_t *row = lines + (size_t)i * stride;
        uint16_t yy = (uint16_t)(y + i);
        if (!c->skip && yy > 0) {
            ep_err e = ep_fuse_rows(&c->fuse, c->k, (uint16_t)(yy - 1), c->prev, row);
            if (e != EP_OK) return e;
        }
        memcpy(c->prev, row, c->line_bytes);
    }
    c->next_y = (uint16_t)(y + count);
    if (c->next_y < c->h) return EP_E_AGAIN;
    /* the frame is complete */
    c->next_y = 0;
    if (c->skip) { c->skip--; return EP_E_AGAIN; } /* a frame taken before the exposure showed */
    if (++c->k < c->nexp) { expose(c); return EP_E_AGAIN; }
    c->done = 1;
    return ep_fuse_end(&c->fuse, NULL);
}
