/* SPDX-License-Identifier: MIT */
/* The microcontroller camera layer: a burst of exposures from an OV2640/OV7670-class sensor on
 * a DCMI or parallel bus (or an ESP32's esp32-camera frame buffers), consumed as lines arrive,
 * fused straight into the polar probe. No frame is ever whole in RAM: the DMA half-buffer (or
 * line) interrupt hands over lines, and one earlier line is kept to pair with the next.
 *
 * The board port supplies (see port/mcu/template/board.c):
 *   set_exposure  a hook that writes the sensor's AEC registers (exposure lines, gain) for a
 *                 time in µs, a multiple of line_us (manual exposure; AEC and AGC off);
 *   line_us       the sensor's exposure step, its line period (0: any time is exact): the times
 *                 asked for are rounded to it, and fusion uses the rounded ones;
 *   settle_frames how many frames the sensor delivers before a new exposure shows (OV2640: 1-2,
 *                 OV7670: 2; measure it on the board), which this layer drops.
 * Pixel formats: RGB565 and YUV422 (YUYV or UYVY), as those sensors give them. */
#ifndef EP_MCU_CAMERA_H
#define EP_MCU_CAMERA_H
#include "../../envprobe.h"

#ifndef MCU_MAX_LINE
#define MCU_MAX_LINE 1280 /* bytes of one sensor line: 640 pixels of RGB565 or YUV422 */
#endif

typedef struct {
    void (*set_exposure)(void *sensor, uint32_t exposure_us, uint16_t gain_q8);
    void *sensor;
    uint32_t line_us;
    unsigned settle_frames;
} mcu_sensor;

typedef struct {
    mcu_sensor s;
    ep_fuse fuse;
    uint32_t times_us[EP_MAX_FRAMES];  /* the exposures, rounded to the sensor's step */
    unsigned nexp, k;                  /* the burst's size, and the frame being fused */
    unsigned skip;                     /* frames still to drop while the exposure settles */
    uint16_t w, h, next_y;             /* the sensor size; the line expected next */
    size_t line_bytes;
    uint8_t prev[MCU_MAX_LINE];        /* the line before next_y, to pair with it */
    int done;
} mcu_cam;

/* Prepares a burst: the remap table map (ep_remap_build, one tap, on the calibration's lens),
 * the calibration, the format (EP_PIX_RGB565, _YUYV or _UYVY), n exposure times in µs
 * (longest first), the probe (ep_image_init, hemisphere, the table's size) and wsum (3 bytes
 * a probe pixel). Sets the first exposure through the hook. */
ep_err mcu_cam_begin(mcu_cam *c, const mcu_sensor *s, const ep_remap *map, const ep_calib *cal, uint8_t format,
                     const uint32_t *times_us, unsigned n, ep_image *probe, uint8_t *wsum);
/* Lines y .. y + count - 1 of the current frame, stride bytes apart (from a DMA half-buffer or a
 * line interrupt; they must come in order, from 0 to h - 1, each frame). EP_E_AGAIN while the
 * burst goes on, EP_OK once its last line is in and the probe is fused; EP_E_ARG for lines out
 * of order (the frame is dropped, and the burst goes on with the next). */
ep_err mcu_cam_lines(mcu_cam *c, uint16_t y, const uint8_t *lines, uint16_t count, size_t stride);
#endif
