/* SPDX-License-Identifier: MIT */
/* Round trips against stb_image / stb_image_write from Debian's libstb-dev (host only). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <stb/stb_image.h>
#include <stb/stb_image_write.h>

#include "../envprobe.h"
#include "../port/sim/scene.h"
#include "check.h"

typedef struct { unsigned char *p; size_t n, cap; } mem;

static void mem_write(void *ctx, void *data, int size)
{
    mem *m = ctx;
    if (m->n + (size_t)size > m->cap) {
        m->cap = (m->n + (size_t)size) * 2;
        m->p = realloc(m->p, m->cap);
    }
    memcpy(m->p + m->n, data, (size_t)size);
    m->n += (size_t)size;
}

/* Compares an ep_image with stb floats, pixel by pixel, relative to each pixel's largest
 * channel (RGBE's error is a fraction of that). Only pixels within 2^23 of the map's peak
 * count: those have E ≥ Emax − 24, which the reader keeps bit for bit; dimmer ones keep
 * fewer bits by design. *dim receives how many pixels were dimmer. */
static double compare(const ep_image *im, const float *f, size_t *dim)
{
    size_t i, n = (size_t)im->w * im->h;
    double peak = 0, worst = 0;
    unsigned c;
    for (i = 0; i < n * 3; i++) if (f[i] > peak) peak = f[i];
    if (dim) *dim = 0;
    for (i = 0; i < n; i++) {
        double pm = 0;
        for (c = 0; c < 3; c++) if (f[i * 3 + c] > pm) pm = f[i * 3 + c];
        if (pm < peak * (1.0 / 8388608)) { if (dim && pm > 0) (*dim)++; continue; }
        for (c = 0; c < 3; c++) {
            double e = fabs(ldexp(im->px[i * 3 + c], im->scale_log2) - f[i * 3 + c]) / pm;
            if (e > worst) worst = e;
        }
    }
    return worst;
}

static ep_err read_mem(const unsigned char *p, size_t n, ep_image *im)
{
    ep_hdr_info info;
    ep_err e = ep_hdr_peek(p, n, &info);
    if (e != EP_OK) return e;
    im->cap_px = (size_t)info.w * info.h;
    im->px = malloc(im->cap_px * 3 * sizeof *im->px);
    return ep_hdr_read(p, n, im, &info);
}

static ep_err ep_to_mem(void *ctx, const uint8_t *data, size_t len)
{
    mem_write(ctx, (void *)data, (int)len);
    return EP_OK;
}

int main(int argc, char **argv)
{
    int k;
    /* 1. ours -> stb: the built-in scene written by ep_hdr_write, read by stbi_loadf */
    TEST("stb reads what ep_hdr_write writes: every value exact (both truncate mantissas)") {
        static const unsigned sizes[][2] = {{512, 256}, {7, 5}, {300, 2}, {33000, 1}};
        for (k = 0; k < 4; k++) {
            ep_image im;
            mem m = {0, 0, 0};
            int w, h, c;
            float *f;
            im.px = malloc(sizeof(uint32_t) * 3 * sizes[k][0] * sizes[k][1]);
            if (sizes[k][0] > EP_MAX_WIDTH) { /* beyond the compiled limit: refused, clearly */
                CHECK_EQ(ep_image_init(&im, im.px, 33000, 33000, 1, EP_SPHERE), EP_E_RANGE);
                free(im.px);
                continue;
            }
            ep_image_init(&im, im.px, sizes[k][0] * sizes[k][1], (uint16_t)sizes[k][0], (uint16_t)sizes[k][1], EP_SPHERE);
            scene_render(&im, (unsigned)k);
            CHECK_EQ(ep_hdr_write(&im, ep_to_mem, &m), EP_OK);
            f = stbi_loadf_from_memory(m.p, (int)m.n, &w, &h, &c, 3);
            CHECK(f != NULL);
            if (f) {
                ep_image back;
                double e;
                CHECK_EQ(w, im.w);
                CHECK_EQ(h, im.h);
                /* our values, truncated to RGBE, equal stb's decode; compare against a re-read */
                CHECK_EQ(read_mem(m.p, m.n, &back), EP_OK);
                e = compare(&back, f, NULL);
                printf("  %ux%u: stb vs envprobe decode of the same file: worst %.3g (bound 0)\n", im.w, im.h, e);
                CHECK(e == 0);
                /* and the original, within one unit of the 8-bit mantissa: 2^-7 of the pixel's largest channel */
                e = compare(&im, f, NULL);
                printf("  %ux%u: original vs stb decode: worst %.3g of the pixel's largest channel (bound 2^-7 = 0.0078)\n", im.w, im.h, e);
                CHECK(e <= 1.0 / 128);
                free(back.px);
                stbi_image_free(f);
            }
            free(m.p);
            free(im.px);
        }
    }
    /* 2. stb -> ours: floats written by stbi_write_hdr, read by ep_hdr_read */
    TEST("ep_hdr_read reads what stbi_write_hdr writes, equal to stb's own decode") {
        unsigned w = 97, h = 31, i;
        float *src = malloc(sizeof(float) * w * h * 3), *f;
        mem m = {0, 0, 0};
        ep_image im;
        int rw, rh, rc;
        uint32_t s = 12345;
        for (i = 0; i < w * h * 3; i++) { s = s * 1103515245u + 12345u; src[i] = ldexpf((float)(s >> 8 & 0xFFFF) / 65536.0f, (int)(s >> 26) - 20); }
        CHECK(stbi_write_hdr_to_func(mem_write, &m, (int)w, (int)h, 3, src) != 0);
        CHECK_EQ(read_mem(m.p, m.n, &im), EP_OK);
        f = stbi_loadf_from_memory(m.p, (int)m.n, &rw, &rh, &rc, 3);
        CHECK(f != NULL);
        if (f) {
            size_t dim;
            double e = compare(&im, f, &dim);
            printf("  97x31 random floats: worst difference %.3g (bound 0; %zu dimmer pixels not compared)\n", e, dim);
            CHECK(e == 0);
            stbi_image_free(f);
        }
        free(im.px); free(m.p); free(src);
    }
    /* 3. the real maps, if present: both decoders agree exactly within the 2^24 range */
    {
        const char *dir = argc > 1 ? argv[1] : "../shared/hdri";
        const char *names[] = {"apartment", "city", "forest", "studio", "sunset", "workshop"};
        int found = 0;
        for (k = 0; k < 6; k++) { /* a test only where there are maps to compare */
            char path[512];
            FILE *fp;
            snprintf(path, sizeof path, "%s/%s.hdr", dir, names[k]);
            if ((fp = fopen(path, "rb"))) { found++; fclose(fp); }
        }
        if (!found) printf("  no maps in %s: the real-map comparison did not run\n", dir);
        else TEST("the shared maps decode exactly as stb decodes them")
        for (k = 0; k < 6; k++) {
            char path[512];
            FILE *fp;
            unsigned char *buf;
            long n;
            ep_image im;
            float *f;
            int w, h, c;
            snprintf(path, sizeof path, "%s/%s.hdr", dir, names[k]);
            if (!(fp = fopen(path, "rb"))) continue;
            fseek(fp, 0, SEEK_END); n = ftell(fp); fseek(fp, 0, SEEK_SET);
            buf = malloc((size_t)n);
            if (fread(buf, 1, (size_t)n, fp) != (size_t)n) n = 0;
            fclose(fp);
            CHECK_EQ(read_mem(buf, (size_t)n, &im), EP_OK);
            f = stbi_loadf_from_memory(buf, (int)n, &w, &h, &c, 3);
            CHECK(f != NULL);
            if (f) {
                size_t dim;
                double e = compare(&im, f, &dim);
                printf("  %s: worst difference %.3g (bound 0; %zu pixels beyond 2^23:1 not compared)\n", names[k], e, dim);
                CHECK(e == 0);
                stbi_image_free(f);
            }
            free(im.px);
            free(buf);
        }
    }
    return check_summary("stb");
}
