/* SPDX-License-Identifier: MIT */
/* The whole pipeline as a microcontroller runs it: a 320x240 RGB565 burst from the simulated
 * camera (embedded in flash), handed over in DMA half-buffers of 8 lines through the
 * microcontroller camera layer (port/mcu/camera.c) with a sensor that shows a new exposure a
 * frame late, fused and remapped into a 160x40 probe, put on the HEALPix grid (nside 8) in
 * the memory fusion no longer needs, a 24-light Q2-Tree, and the HTTP responder answering a
 * canned GET /lights.json. Built for the host and for the Cortex-M3: make check-mcu compares
 * the two outputs byte for byte, and holds the RAM to 160 KiB. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "../envprobe.h"
#include "../port/mcu/camera.h"
#include "check.h"
#include "mcu_burst.h" /* mcu_frames[6], mcu_lens, mcu_response, mcu_times_us: written by make */

#define NEXP 6

#define PW 160
#define PH 40
#define NPX (PW * PH)
#define LIGHTS 24
#define HALF 8 /* lines a DMA half-buffer holds */

static uint32_t probe_px[NPX * 3];
static union { /* fusion's table and weights, then the HEALPix map in the same memory */
    struct { uint32_t table[NPX + 240 + 1 + PH]; uint8_t wsum[NPX * 3]; } fuse;
    uint64_t hpx[7 * (12 * 64 + 1) + PW * 12];
} work;
static uint8_t dma[2][HALF * 320 * 2];    /* the two halves the DMA engine fills in turn */
static mcu_cam cam;
static ep_calib cal;
static ep_q2node nodes[4 * LIGHTS + 12];
static ep_light lights[LIGHTS + 3];
static char text[LIGHTS * 120 + 256];  /* the JSON form */
static uint8_t response[LIGHTS * 120 + 1024];

/* The sensor: it records the exposure asked for, which shows one frame later. */
static uint32_t asked_us, showing_us;
static void set_exposure(void *sensor, uint32_t us, uint16_t gain_q8) { (void)sensor; (void)gain_q8; asked_us = us; }

static const uint8_t *frame_at(const unsigned char *const *set, uint32_t us)
{
    unsigned k;
    for (k = 0; k < NEXP; k++) if (mcu_times_us[k] == us) return set[k];
    return NULL;
}

/* The lights' total luminance power, in units of 2^rgb_log2. */
static uint64_t total_power(const ep_lightset *ls)
{
    uint64_t y = 0;
    uint32_t i;
    for (i = 0; i < ls->count; i++) y += ep_luminance(ls->light[i].rgb);
    return y;
}

int main(void)
{
    ep_remap map;
    ep_image probe;
    ep_hpx_map m;
    ep_q2tree t;
    ep_lightset ls;
    ep_http_req req;
    ep_http_frame f;
    ep_buf out;
    mcu_sensor s = {set_exposure, NULL, 0, 1};
    unsigned line, frames = 0;
    const char *why;
    static const char get[] = "GET /lights.json HTTP/1.1\r\nHost: envprobe\r\n\r\n";
    size_t ram = sizeof probe_px + sizeof work + sizeof dma + sizeof cam + sizeof cal + sizeof nodes + sizeof lights + sizeof text + sizeof response;
    static const struct { uint8_t format; const char *name; const unsigned char *const *frames; } run[2] = {
        {EP_PIX_RGB565, "RGB565", mcu_frames}, {EP_PIX_YUYV, "YUYV", mcu_yuyv}};
    uint64_t power[2] = {0, 0};
    int16_t power_log2[2] = {0, 0};
    unsigned r;
    CHECK_EQ(ep_calib_parse(&cal, (const char *)mcu_lens, sizeof mcu_lens, 0, &line, &why), EP_OK);
    CHECK_EQ(ep_calib_parse(&cal, (const char *)mcu_response, sizeof mcu_response, 1, &line, &why), EP_OK);
    for (r = 0; r < 2; r++) {
        char name[120];
        ep_err e = EP_E_AGAIN;
        frames = 0;
        snprintf(name, sizeof name, "%s: the burst through the camera layer in DMA halves, fused into the probe", run[r].name);
        TEST(name) {
            CHECK_EQ(ep_image_init(&probe, probe_px, NPX, PW, PH, EP_HEMISPHERE), EP_OK);
            CHECK_LE(ep_remap_words(&cal.lens, PW, PH, 1), sizeof work.fuse.table / 4);
            CHECK_EQ(ep_remap_build(&map, &cal.lens, PW, PH, 1, work.fuse.table, sizeof work.fuse.table / 4), EP_OK);
            CHECK_EQ(mcu_cam_begin(&cam, &s, &map, &cal, run[r].format, mcu_times_us, NEXP, &probe, work.fuse.wsum), EP_OK);
            showing_us = 0;
            while (e == EP_E_AGAIN && frames < 4 * NEXP) { /* one frame a pass: the sensor shows what was asked a frame ago */
                const uint8_t *fr = frame_at(run[r].frames, showing_us ? showing_us : asked_us);
                uint16_t y;
                if (!fr) break;
                showing_us = asked_us;
                for (y = 0; y < 240 && e == EP_E_AGAIN; y += HALF) {
                    memcpy(dma[(y / HALF) & 1], fr + (size_t)y * 640, sizeof dma[0]); /* the DMA fills a half; the interrupt hands it on */
                    e = mcu_cam_lines(&cam, y, dma[(y / HALF) & 1], HALF, 640);
                }
                frames++;
            }
            CHECK_EQ(e, EP_OK);
            CHECK_EQ(frames, 2 * NEXP); /* each exposure after one frame that still showed the last */
            printf("  %u frames for %u exposures; probe scale 2^%d; %u saturated, %u dark pixel-channels\n", frames, NEXP, probe.scale_log2,
                   (unsigned)cam.fuse.saturated, (unsigned)cam.fuse.dark);
        }
        snprintf(name, sizeof name, "%s: the HEALPix map in fusion's memory, a 24-light Q2-Tree, and its lights", run[r].name);
        TEST(name) {
            size_t n;
            memset(&t, 0, sizeof t);
            CHECK_LE(ep_hpx_map_words(3, PW), sizeof work.hpx / 8);
            CHECK_EQ(ep_hpx_map_build(&m, &probe, 3, work.hpx, sizeof work.hpx / 8), EP_OK);
            CHECK_EQ(ep_q2_build(&t, &m, LIGHTS, nodes, sizeof nodes / sizeof nodes[0]), EP_OK);
            memset(&ls, 0, sizeof ls);
            ls.light = lights; ls.cap = sizeof lights / sizeof lights[0];
            CHECK_EQ(ep_q2_lights(&t, EP_PLACE_CENTROID, &ls), EP_OK);
            CHECK(ls.count >= LIGHTS - 2 && ls.count <= LIGHTS); /* n is a cap; a split among dark quads gains one or two less */
            CHECK_EQ(ep_lights_csv(&ls, text, sizeof text, &n), EP_OK);
            printf("%s", text);
            power[r] = total_power(&ls); power_log2[r] = ls.rgb_log2;
        }
    }
    TEST("RGB565 and YUYV bursts of one scene give the same power, to 3%") {
        /* RGB565 keeps 5 or 6 bits a channel, YUYV 8 of luma: their fused probes differ in rounding only */
        uint64_t a = power[0], b = power[1];
        int d = power_log2[0] - power_log2[1];
        if (d > 0) a <<= d; else b <<= -d;
        CHECK(a > 0 && b > 0);
        printf("  power: YUYV / RGB565 = %u ppm of 1\n", (unsigned)(a ? (b * 1000000u) / a : 0));
        CHECK_LE((a > b ? a - b : b - a) * 100, 3 * (a > b ? a : b));
    }
    /* the lights of the last run (YUYV) are the ones served */
    TEST("the HTTP responder answers GET /lights.json") {
        CHECK_EQ(ep_http_parse(&req, (const uint8_t *)get, sizeof get - 1), EP_OK);
        memset(&f, 0, sizeof f);
        f.lights = &ls; f.probe = &probe; f.tree = &t; f.frame = 1; f.time_us = 1000000;
        f.text = text; f.text_cap = sizeof text;
        out.buf = response; out.cap = sizeof response - 1; out.len = 0;
        CHECK_EQ(ep_http_data(&req, &f, req.keep_alive, ep_buf_write, &out), EP_OK);
        response[out.len] = 0;
        CHECK(strncmp((char *)response, "HTTP/1.1 200 OK\r\n", 17) == 0);
        CHECK(strstr((char *)response, "\"method\":\"q2tree\",\"count\":2") != NULL && strstr((char *)response, "X-Frame-Id: 1\r\n") != NULL);
        printf("%s\n", (char *)response);
    }
    TEST("it all fits 160 KiB of RAM") {
        printf("  RAM: %u bytes of buffers and state (probe %u, fusion then HEALPix %u, DMA halves %u, camera layer %u)\n", (unsigned)ram,
               (unsigned)sizeof probe_px, (unsigned)sizeof work, (unsigned)sizeof dma, (unsigned)sizeof cam);
        CHECK_LE(ram, 160 * 1024);
    }
    return check_summary("mcu-pipeline");
}
