/* SPDX-License-Identifier: MIT */
/* The microcontroller capture configuration as a test: 320x240 RGB565 lines streamed two at
 * a time into a 180x45 probe, in static buffers that a Cortex-M with 160 KiB could hold.
 * Included by tests/unit.c (host and armhf) and tests/mcu_capture.c (the Cortex-M3 under
 * QEMU, as its own program: the rest of the unit suite leaves no room beside it). Needs
 * check.h, hash32 and EP_GOLDEN_CAPTURE. */
static struct {
    uint32_t px[180 * 45 * 3];
    uint32_t table[180 * 45 + 241 + 45];
    uint8_t wsum[180 * 45 * 3];
    uint8_t line[2][320 * 2];
} cap_buf;

/* One sensor line of the synthetic capture scene: radiance 100 code values per second
 * (full scale 255), a spot of 10000 near the zenith, through a linear 8-bit response. */
static void capture_line(uint8_t *row, unsigned y, uint32_t t_us)
{
    unsigned x;
    for (x = 0; x < 320; x++) {
        int dx = (int)x - 160, dy = (int)y - 120;
        uint32_t l = dx * dx + dy * dy < 64 ? 10000u : 100u, z = (uint32_t)(((uint64_t)l * t_us + 500000) / 1000000);
        uint32_t r5, g6;
        if (z > 255) z = 255;
        r5 = (z * 31 + 127) / 255; g6 = (z * 63 + 127) / 255;
        row[2 * x] = (uint8_t)(g6 << 5 | r5); /* RGB565 little-endian, blue as red */
        row[2 * x + 1] = (uint8_t)(r5 << 3 | g6 >> 3);
    }
}

static void test_capture_stream(uint32_t *hash)
{
    TEST("capture: 320x240 RGB565 lines streamed into a 180x45 probe, in the microcontroller's RAM") {
        ep_calib cal;
        ep_remap map;
        ep_fuse fu;
        ep_image probe;
        uint32_t times[3] = {1000000, 125000, 15625}, p, bg = 0, spot = 0;
        uint32_t npx = 180 * 45;
        size_t ram = sizeof cap_buf + sizeof fu + sizeof map + sizeof cal;
        unsigned k, y, worst_ppm = 0;
        ep_calib_default(&cal);
        cal.lens.w = 320; cal.lens.h = 240;
        cal.lens.cx_q16 = 1595 << 16; cal.lens.cx_q16 /= 10;
        cal.lens.cy_q16 = 1195 << 16; cal.lens.cy_q16 /= 10;
        cal.lens.f_q16 = 4831535; /* 73.7 px/rad: 92.5° at radius 119 */
        CHECK_EQ(ep_image_init(&probe, cap_buf.px, npx, 180, 45, EP_HEMISPHERE), EP_OK);
        CHECK_EQ(ep_remap_build(&map, &cal.lens, 180, 45, 1, cap_buf.table, sizeof cap_buf.table / 4), EP_OK);
        CHECK_EQ(map.unseen, 0);
        CHECK_EQ(ep_fuse_begin(&fu, &map, &cal, EP_PIX_RGB565, times, 3, &probe, cap_buf.wsum, NULL, NULL), EP_OK);
        for (k = 0; k < 3; k++) { /* two lines held at a time, as a DMA port keeps them */
            capture_line(cap_buf.line[0], 0, times[k]);
            for (y = 1; y < 240; y++) {
                capture_line(cap_buf.line[y & 1], y, times[k]);
                CHECK_EQ(ep_fuse_rows(&fu, k, (uint16_t)(y - 1), cap_buf.line[(y - 1) & 1], cap_buf.line[y & 1]), EP_OK);
            }
        }
        CHECK_EQ(ep_fuse_end(&fu, NULL), EP_OK);
        CHECK_EQ(fu.saturated, 0);
        /* the background: 100/255 of full scale per second, to within 3% (RGB565 keeps 5 bits) */
        for (p = 8 * 180; p < npx; p++) {
            uint64_t want = (uint64_t)100 << 32; /* radiance · 255 · 2^32, from px · 2^scale_log2 */
            uint64_t got = probe.scale_log2 >= -32 ? ((uint64_t)probe.px[3 * p + 1] * 255) << (32 + probe.scale_log2) : ((uint64_t)probe.px[3 * p + 1] * 255) >> (-32 - probe.scale_log2);
            uint32_t ppm = (uint32_t)((got > want ? got - want : want - got) / (want / 1000000));
            if (ppm > worst_ppm) worst_ppm = ppm;
            bg++;
        }
        for (p = 0; p < 180; p++) spot += probe.px[3 * p + 1] > 50 * probe.px[3 * (20 * 180) + 1]; /* the zenith ring sees the spot */
        printf("  %u probe pixels, background worst %u ppm off, %u of 180 zenith pixels on the spot; RAM: buffers %u + state %u bytes\n",
               (unsigned)bg, worst_ppm, (unsigned)spot, (unsigned)sizeof cap_buf, (unsigned)(ram - sizeof cap_buf));
        CHECK_LE(worst_ppm, 30000);
        CHECK_EQ(spot, 180);
        CHECK_LE(ram, 160 * 1024);
        *hash = hash32(hash32(2166136261u, cap_buf.px, sizeof cap_buf.px), &probe.scale_log2, sizeof probe.scale_log2);
        if (EP_GOLDEN_CAPTURE) CHECK_EQ(*hash, EP_GOLDEN_CAPTURE);
    }
}
