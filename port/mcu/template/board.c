/* SPDX-License-Identifier: MIT */
/* A template board port: copy this folder for a new board, fill in the four marked places,
 * and keep the rest. It wires an OV2640/OV7670-class sensor on a DCMI (STM32) or parallel bus,
 * or an ESP32's esp32-camera driver, to the camera layer (port/mcu/camera.h), then the
 * Q2-Tree and the HTTP responder. Nothing here has run on hardware: the register values come
 * from the sensors' datasheets, and the pipeline itself is what tests/mcu_pipeline.c runs
 * bit-exact under QEMU.
 *
 * RAM for a 320x240 sensor and a 160x40 probe (tests/mcu_pipeline.c): 159,480 bytes.
 *   probe 76,800; the remap table and fusion weights 45,924, reused afterwards for the HEALPix
 *   map (nside 8) 58,424; two DMA half-buffers of 8 lines 10,240; the camera layer 2,468; 24
 *   lights, their tree and the text forms the rest.
 * STM32F4 (192 KB: 128 KB of SRAM1/2 and 64 KB of core-coupled RAM): the DMA cannot reach the
 *   CCM, so the DMA halves go in SRAM. The work union (the remap table and weights, then the
 *   HEALPix map: only the CPU touches it, from the interrupt) fits the CCM (58.4 of 64 KB); the
 *   probe, the DMA halves, the camera layer and the stack go in SRAM (about 90 KB). Put the union
 *   in CCM with __attribute__((section(".ccmram"))) and a .ccmram output section in the linker
 *   script.
 * ESP32 with PSRAM: esp32-camera hands over whole frame buffers (fb->buf, fb->len) in PSRAM;
 *   pass them to mcu_cam_lines as one call of h lines (or in strips), and keep the probe and
 *   the map in internal RAM for speed (PSRAM is several times slower). Without PSRAM, use
 *   fb_count = 1 and a 320x240 RGB565 frame (153.6 KB) leaves no room: take QQVGA or strips. */
#include "../camera.h"

/* ---- 1. The sensor's registers (your I2C/SCCB driver). */
extern int board_sccb_write(uint8_t reg, uint8_t value);

/* OV2640 (sensor bank, 0xFF = 1): AEC[15:10] in REG45[5:0], AEC[9:2] in AEC (0x10), AEC[1:0]
 * in REG04[1:0]; COM8 (0x13) bit 0 off for manual exposure, bit 2 off for manual gain. One AEC
 * unit is one line period. */
static void ov2640_set_exposure(void *sensor, uint32_t exposure_us, uint16_t gain_q8)
{
    const uint32_t line_us = *(const uint32_t *)sensor;
    uint32_t lines = line_us ? exposure_us / line_us : exposure_us;
    (void)gain_q8; /* gain stays at 1x: the burst varies the time alone */
    if (lines > 0xFFFF) lines = 0xFFFF;
    board_sccb_write(0xFF, 0x01);
    board_sccb_write(0x13, 0xE0);                   /* COM8: AEC and AGC off */
    board_sccb_write(0x45, (uint8_t)(lines >> 10) & 0x3F);
    board_sccb_write(0x10, (uint8_t)(lines >> 2));
    board_sccb_write(0x04, (uint8_t)(lines & 3));
}

/* OV7670: AECHH (0x07) bits 5:0 = AEC[15:10], AECH (0x10) = AEC[9:2], COM1 (0x04) bits 1:0 =
 * AEC[1:0]; COM8 (0x13) bit 0 off for manual exposure. */
static void ov7670_set_exposure(void *sensor, uint32_t exposure_us, uint16_t gain_q8)
{
    const uint32_t line_us = *(const uint32_t *)sensor;
    uint32_t lines = line_us ? exposure_us / line_us : exposure_us;
    (void)gain_q8;
    if (lines > 0xFFFF) lines = 0xFFFF;
    board_sccb_write(0x13, 0xE0);
    board_sccb_write(0x07, (uint8_t)(lines >> 10) & 0x3F);
    board_sccb_write(0x10, (uint8_t)(lines >> 2));
    board_sccb_write(0x04, (uint8_t)(lines & 3));
}

/* ---- 2. Memory: the same layout as tests/mcu_pipeline.c. */
#define PW 160
#define PH 40
static uint32_t probe_px[PW * PH * 3];
static union {
    struct { uint32_t table[EP_REMAP_WORDS(PW, PH, 240, 1)]; uint8_t wsum[PW * PH * 3]; } fuse; /* a 320x240 sensor, one tap */
    uint64_t hpx[EP_HPX_MAP_WORDS(3, PW)]; /* nside 8 */
} work;
static uint8_t dma_buf[2][8 * 320 * 2]; /* in DMA-reachable SRAM (not the STM32F4's CCM) */
static mcu_cam cam;
static ep_calib cal;
static ep_image probe;
static ep_remap remap;
static uint32_t line_us = 64; /* ---- 3. Your sensor's line period at its clock, µs. */
static volatile int burst_done;

/* ---- 4. The DMA interrupts: half-transfer and transfer-complete each hand over 8 lines.
 * Call these from HAL_DCMI_... / DMA2_Stream1_IRQHandler (STM32), or, with esp32-camera, call
 * mcu_cam_lines(&cam, 0, fb->buf, 240, 640) for each frame buffer from esp_camera_fb_get(). */
void board_dma_half(uint16_t first_line) { if (mcu_cam_lines(&cam, first_line, dma_buf[0], 8, 640) == EP_OK) burst_done = 1; }
void board_dma_full(uint16_t first_line) { if (mcu_cam_lines(&cam, first_line, dma_buf[1], 8, 640) == EP_OK) burst_done = 1; }

/* Starts a burst: calibration text from flash (envprobe sim or calibrate-response writes it). */
int board_start_burst(const char *calib, size_t len, int ov7670)
{
    static const uint32_t times_us[4] = {32768, 4096, 512, 64};
    mcu_sensor s;
    unsigned line;
    const char *why;
    s.set_exposure = ov7670 ? ov7670_set_exposure : ov2640_set_exposure;
    s.sensor = &line_us;
    s.line_us = line_us;
    s.settle_frames = ov7670 ? 2 : 1;
    if (EP_CHECK_CONFIG() != EP_OK) return -1; /* the core built with other EP_* options than this file */
    if (ep_calib_parse(&cal, calib, len, 0, &line, &why) != EP_OK) return -1;
    if (ep_image_init(&probe, probe_px, PW * PH, PW, PH, EP_HEMISPHERE) != EP_OK) return -1;
    if (ep_remap_build(&remap, &cal.lens, PW, PH, 1, work.fuse.table, sizeof work.fuse.table / 4) != EP_OK) return -1;
    burst_done = 0;
    return mcu_cam_begin(&cam, &s, &remap, &cal, EP_PIX_RGB565, times_us, 4, &probe, work.fuse.wsum) == EP_OK ? 0 : -1;
}

/* After burst_done: the lights, and an answer to a request that the network stack received
 * (lwIP or ESP-IDF sockets: see docs/device.md, "On a microcontroller"). */
int board_answer(const uint8_t *request, size_t len, ep_write_fn send_fn, void *conn)
{
    static ep_q2node nodes[EP_Q2_NODES(24)];
    static ep_light lights[27];
    static char text[EP_LIGHTS_JSON_BYTES(27)]; /* the larger of the two text forms */
    ep_hpx_map m;
    ep_q2tree t = {0};
    ep_lightset ls = {0};
    ep_http_req req;
    ep_http_frame f = {0};
    ep_err e;
    if (!burst_done) return -1;
    if (ep_hpx_map_build(&m, &probe, 3, work.hpx, sizeof work.hpx / 8) != EP_OK) return -1;
    if (ep_q2_build(&t, &m, 24, nodes, sizeof nodes / sizeof nodes[0]) != EP_OK) return -1;
    ls.light = lights; ls.cap = 27;
    if (ep_q2_lights(&t, EP_PLACE_CENTROID, &ls) != EP_OK) return -1;
    e = ep_http_parse(&req, request, len);
    if (e == EP_E_AGAIN) return 0; /* wait for more bytes */
    if (e != EP_OK) return ep_http_error(req.status, req.why, 0, send_fn, conn) == EP_OK ? 1 : -1;
    f.lights = &ls; f.probe = &probe; f.tree = &t; f.text = text; f.text_cap = sizeof text;
    e = ep_http_data(&req, &f, req.keep_alive, send_fn, conn);
    if (e == EP_E_EMPTY) e = ep_http_error(404, "no such resource", req.keep_alive, send_fn, conn);
    return e == EP_OK ? 1 : -1;
}
