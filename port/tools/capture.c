/* SPDX-License-Identifier: MIT */
/* The capture commands: sim, fuse, calibrate-response, and the burst chain behind
 * `lights --burst` (host tools: floats, malloc and stb are fine here). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include <stb/stb_image.h>
#include <stb/stb_image_write.h>

#include "../../envprobe.h"
#include "../sim/camera.h"
#include "../sim/scene.h"
#include "tools.h"

static const char *const fmt_names[] = {"rgb888", "yuyv", "uyvy", "rgb565", "rgb16"};

static int parse_format(const char *s)
{
    int i;
    for (i = 0; i < 5; i++) if (!strcmp(s, fmt_names[i])) return i;
    return -1;
}

/* stb's PNG into memory, then write_file: stb's own file writer does not report a failed write. */
static void png_sink(void *ctx, void *data, int size)
{
    ep_buf *b = ctx;
    if (b->len == SIZE_MAX) return; /* failed already */
    if (b->len + (size_t)size > b->cap) {
        size_t cap = 2 * (b->len + (size_t)size);
        uint8_t *nb = realloc(b->buf, cap);
        if (!nb) { b->len = SIZE_MAX; return; }
        b->buf = nb; b->cap = cap;
    }
    memcpy(b->buf + b->len, data, (size_t)size);
    b->len += (size_t)size;
}

int write_png(const char *path, int w, int h, const uint8_t *rgb, int stride)
{
    ep_buf b = {NULL, 0, 0};
    int r;
    if (!stbi_write_png_to_func(png_sink, &b, w, h, 3, rgb, stride) || b.len == SIZE_MAX) { free(b.buf); return fail("%s: cannot encode the PNG (out of memory?)", path); }
    r = write_file(path, b.buf, b.len);
    free(b.buf);
    return r;
}

/* Exposure times in seconds: "1,0.125,0.015625", or a file holding them. */
static int parse_times(const char *s, double *t, unsigned *n)
{
    size_t len;
    uint8_t *text = NULL;
    char *end, why[160];
    int r = 0;
    if (!strchr(s, ',') && (strtod(s, &end), end == s || *end)) { /* not one number: a file */
        if (!(text = slurp(s, &len))) return fail("--times: cannot open %s: %s", s, strerror(errno));
        r = times_parse((const char *)text, len, t, n, why, sizeof why);
        free(text);
    } else r = times_parse(s, strlen(s), t, n, why, sizeof why);
    return r ? fail("%s", why) : 0;
}

static int load_text_calib(const char *path, ep_calib *c, int keep)
{
    size_t len;
    unsigned line;
    const char *why;
    uint8_t *text = slurp(path, &len);
    ep_err e;
    if (!text) return fail("%s: %s", path, strerror(errno));
    e = ep_calib_parse(c, (const char *)text, len, keep, &line, &why);
    free(text);
    if (e != EP_OK) return fail("%s:%u: %s", path, line, why ? why : ep_strerror(e));
    return 0;
}

/* One frame: a PNG (RGB888), or raw bytes named .yuyv, .uyvy, .rgb565 or .rgb16 of the lens's size. */
static uint8_t *load_frame(const char *path, const ep_lens *l, int *format)
{
    const char *dot = strrchr(path, '.');
    int f = dot ? parse_format(dot + 1) : -1;
    size_t len, want;
    uint8_t *buf;
    if (dot && !strcmp(dot, ".png")) {
        int w, h, n;
        buf = stbi_load(path, &w, &h, &n, 3);
        if (!buf) { fail("%s: %s", path, stbi_failure_reason()); return NULL; }
        if (w != l->w || h != l->h) { fail("%s: %dx%d, but the lens says %ux%u", path, w, h, l->w, l->h); stbi_image_free(buf); return NULL; }
        if (*format >= 0 && *format != EP_PIX_RGB888) { fail("%s: the frames mix formats", path); stbi_image_free(buf); return NULL; }
        *format = EP_PIX_RGB888;
        return buf;
    }
    if (f < 0) { fail("%s: frames are .png or raw .yuyv, .uyvy, .rgb565, .rgb16", path); return NULL; }
    if (*format >= 0 && *format != f) { fail("%s: the frames mix formats", path); return NULL; }
    *format = f;
    buf = slurp(path, &len);
    if (!buf) { fail("%s: %s", path, strerror(errno)); return NULL; }
    want = (size_t)l->w * l->h * (f == EP_PIX_RGB888 ? 3 : f == EP_PIX_RGB16 ? 6 : 2);
    if (len != want) { fail("%s: %zu bytes, but %ux%u %s needs %zu", path, len, l->w, l->h, fmt_names[f], want); free(buf); return NULL; }
    return buf;
}

/* The fusion modes by name, for the messages. */
static const char *fuse_how(int taps)
{
    switch (taps) {
    case EP_TAPS_NEAREST: return "the whole burst, the nearest sensor pixel (the fast path)";
    case EP_TAPS_AREA: return "the whole burst, each sensor pixel shared among the probe pixels it overlaps";
    case 1: return "the whole burst, 1 tap";
    case 4: return "the whole burst, 4 taps a pixel";
    case 16: return "the whole burst, 16 taps a pixel";
    default: return "frame by frame, 1 tap";
    }
}

/* Fuses a burst frame by frame with one tap, as a microcontroller streams it. */
static int fuse_stream(pipeline *p, int format, uint8_t *const *frames, unsigned n, const double *times, size_t stride)
{
    uint32_t units[EP_MAX_FRAMES];
    unsigned k;
    int l;
    ep_err e;
    if (pipeline_times(times, n, units, &l)) return 1;
    e = ep_capture_begin(&p->cap, (uint8_t)format, units, l, n, 0);
    for (k = 0; k < n && e == EP_OK; k++) e = ep_fuse_frame(&p->cap.fuse, k, frames[k], stride);
    if (e == EP_OK) e = ep_capture_end(&p->cap);
    return e == EP_OK ? 0 : fail("fusion: %s", ep_strerror(e));
}

int fuse_frames(pipeline *p, const ep_calib *cal, const ep_capture_cfg *cfg, int format, uint8_t *const *frames, unsigned n,
                const double *times, int motion, int stream, int verbose)
{
    ep_capture_cfg c = *cfg;
    size_t stride = (size_t)cal->lens.w * (format == EP_PIX_RGB888 ? 3 : format == EP_PIX_RGB16 ? 6 : 2);
    int r;
    if (stream) c.taps = 1;
    if (pipeline_setup(p, cal, &c)) return 1;
    r = stream ? fuse_stream(p, format, frames, n, times, stride)
               : pipeline_burst(p, (const uint8_t *const *)frames, stride, format, times, n, motion, verbose, NULL, 0);
    if (!r && verbose)
        fprintf(stderr, "envprobe: fused %u frames into %ux%u (%s); %u probe pixels unseen; %s: %u saturated in every frame, %u dark in every frame, %u moved\n",
            n, c.pw, c.ph, fuse_how(stream ? -1 : c.taps), p->cap.remap.unseen, stream ? "probe channels" : "sensor samples",
            p->cap.fuse.saturated, p->cap.fuse.dark, p->cap.fuse.moved);
    return r;
}

/* The frames of a burst directory: frame0.png, frame1.png, ... (or the raw forms). */
static unsigned burst_frames(const char *dir, char paths[][512])
{
    unsigned k, n = 0;
    for (k = 0; k < EP_MAX_FRAMES; k++) {
        int f, found = 0;
        for (f = -1; f < 5 && !found; f++) { /* -1: the PNG */
            FILE *fp;
            snprintf(paths[k], 512, "%s/frame%u.%s", dir, k, f < 0 ? "png" : fmt_names[f]);
            if ((fp = fopen(paths[k], "rb")) != NULL) { fclose(fp); found = 1; }
        }
        if (!found) break;
        n++;
    }
    return n;
}

int burst_load(const char *dir, burst *b)
{
    char path[512], frames[EP_MAX_FRAMES][512];
    unsigned nt, k;
    memset(b, 0, sizeof *b);
    b->format = -1;
    snprintf(path, sizeof path, "%s/lens.txt", dir);
    if (load_text_calib(path, &b->cal, 0)) return 1;
    snprintf(path, sizeof path, "%s/response.txt", dir);
    if (load_text_calib(path, &b->cal, 1)) return 1;
    snprintf(path, sizeof path, "%s/times.txt", dir);
    if (parse_times(path, b->times, &nt)) return 1;
    b->n = burst_frames(dir, frames);
    if (b->n != nt) return fail("%s: %u frames but %u exposure times", dir, b->n, nt);
    for (k = 0; k < b->n; k++) if (!(b->frame[k] = load_frame(frames[k], &b->cal.lens, &b->format))) { burst_free(b); return 1; }
    b->stride = (size_t)b->cal.lens.w * (b->format == EP_PIX_RGB888 ? 3 : b->format == EP_PIX_RGB16 ? 6 : 2);
    return 0;
}

void burst_free(burst *b)
{
    unsigned k;
    for (k = 0; k < EP_MAX_FRAMES; k++) free(b->frame[k]);
    memset(b, 0, sizeof *b);
}

int burst_fuse(pipeline *p, const char *dir, const ep_capture_cfg *cfg)
{
    burst b;
    int r;
    if (burst_load(dir, &b)) return 1;
    r = fuse_frames(p, &b.cal, cfg, b.format, b.frame, b.n, b.times, 1, 0, 1);
    burst_free(&b);
    return r;
}

static int burst_device_burst(port_camera *c, double t_s, const double *times, unsigned n, port_burst *out, char *why, size_t cap)
{
    burst *b = &((burst_device *)c)->b;
    (void)t_s; (void)times; (void)n; (void)why; (void)cap; /* the exposures are the directory's */
    out->frames = (const uint8_t *const *)b->frame;
    out->stride = b->stride; out->format = b->format; out->times = b->times; out->n = b->n;
    return 0;
}

static void burst_device_close(port_camera *c) { burst_free(&((burst_device *)c)->b); }

int burst_device_open(burst_device *d, const char *dir)
{
    memset(d, 0, sizeof *d);
    if (burst_load(dir, &d->b)) return 1;
    d->base.kind = "burst";
    d->base.cal = d->b.cal;
    d->base.nexp = d->b.n;
    memcpy(d->base.times, d->b.times, sizeof d->base.times);
    d->base.burst = burst_device_burst;
    d->base.close = burst_device_close;
    return 0;
}

/* ---- sim */

/* A sim_camera from a calibration's lens (fixed point back to floating point). */
static void camera_from_lens(sim_camera *c, const ep_lens *l)
{
    int i;
    c->model = l->model;
    c->w = l->w; c->h = l->h;
    c->cx = l->cx_q16 / 65536.0; c->cy = l->cy_q16 / 65536.0;
    c->f = l->f_q16 / 65536.0;
    for (i = 0; i < 4; i++) c->k[i] = l->k_q24[i] / 16777216.0;
    for (i = 0; i < 5; i++) c->ocam[i] = l->ocam_q16[i] / 65536.0 / pow(256, i);
    c->fov_deg = l->fov / 4294967296.0 * 360;
    c->rot_deg = l->rot / 4294967296.0 * 360;
    c->vig[0] = l->vig_q24[0] / 16777216.0; c->vig[1] = l->vig_q24[1] / 16777216.0;
}

/* "theta,phi,radius,r,g,b[,kind,rate,amp]": degrees, radiance, and how it changes. */
static int parse_source(const char *s, sim_source *src)
{
    char kind[16] = "static";
    int n;
    memset(src, 0, sizeof *src);
    n = sscanf(s, "%lf,%lf,%lf,%lf,%lf,%lf,%15[a-z],%lf,%lf", &src->theta_deg, &src->phi_deg, &src->radius_deg,
               &src->rgb[0], &src->rgb[1], &src->rgb[2], kind, &src->rate_hz, &src->amp);
    if (n < 6 || !(src->radius_deg > 0 && src->radius_deg <= 90) || !(src->theta_deg >= -180 && src->theta_deg <= 180) ||
        !(src->phi_deg >= -3600 && src->phi_deg <= 3600)) return 0; /* NaN fails every test */
    for (n = 0; n < 3; n++) if (!(src->rgb[n] >= 0 && src->rgb[n] <= 1e12)) return 0;
    if (!(src->rate_hz >= 0 && src->rate_hz <= 1e3) || !(src->amp >= -1e6 && src->amp <= 1e6)) return 0;
    if (!strcmp(kind, "static")) src->kind = SIM_STATIC;
    else if (!strcmp(kind, "move")) src->kind = SIM_MOVE;
    else if (!strcmp(kind, "switch")) src->kind = SIM_SWITCH;
    else if (!strcmp(kind, "swing")) src->kind = SIM_SWING;
    else if (!strcmp(kind, "flicker")) src->kind = SIM_FLICKER;
    else return 0;
    return 1;
}

float *load_map(const char *path, int scene_w, int *w, int *h)
{
    ep_image im;
    float *m;
    size_t i;
    if (path) { if (load_hdr(path, &im)) return NULL; }
    else {
        size_t n = (size_t)scene_w * (scene_w / 2);
        im.px = malloc(n * 3 * sizeof *im.px);
        if (!im.px) { fail("out of memory"); return NULL; }
        ep_image_init(&im, im.px, n, (uint16_t)scene_w, (uint16_t)(scene_w / 2), EP_SPHERE);
        scene_render(&im, 0);
    }
    if (im.layout != EP_SPHERE) { free(im.px); fail("%s: the simulated camera needs a full-sphere map", path); return NULL; }
    m = malloc((size_t)im.w * im.h * 3 * sizeof *m);
    if (!m) { free(im.px); fail("out of memory"); return NULL; }
    for (i = 0; i < (size_t)im.w * im.h * 3; i++) m[i] = (float)ldexp(im.px[i], im.scale_log2);
    *w = im.w; *h = im.h;
    free(im.px);
    return m;
}

int cmd_sim(int argc, char **argv)
{
    const char *hdr = NULL, *lens = NULL, *out = NULL;
    sim_camera cam;
    long pw = 360, ph = 90;
    double tsec = 0;
    int i, mw, mh, auto_times = 1; /* without --times, the bracket the scene needs */
    unsigned k;
    float *map, *truth;
    uint8_t *frames[EP_MAX_FRAMES];
    char path[512], text[65536];
    size_t n;
    sim_default(&cam);
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--hdr") && i + 1 < argc) hdr = argv[++i];
        else if (!strcmp(argv[i], "--lens") && i + 1 < argc) lens = argv[++i];
        else if (!strcmp(argv[i], "--times") && i + 1 < argc) {
            if (!strcmp(argv[++i], "auto")) auto_times = 1;
            else if (parse_times(argv[i], cam.times, &cam.nexp)) return 1;
            else auto_times = 0;
        } else if (!strcmp(argv[i], "--seed") && i + 1 < argc) { long s; if (!parse_count(argv[++i], 0, 0x7FFFFFFF, &s)) return fail("--seed wants a whole number, not '%s'", argv[i]); cam.seed = (unsigned)s; }
        else if (!strcmp(argv[i], "--format") && i + 1 < argc) { if ((cam.format = parse_format(argv[++i])) < 0) return fail("--format is rgb888, yuyv, uyvy, rgb565 or rgb16, not '%s'", argv[i]); }
        else if (!strcmp(argv[i], "--bits") && i + 1 < argc) { long b; if (!parse_count(argv[++i], 8, 10, &b) || b == 9) return fail("--bits is 8 or 10, not '%s'", argv[i]); cam.bits = (int)b; }
        else if (!strcmp(argv[i], "--time") && i + 1 < argc) { if (!parse_real(argv[++i], 0, 1e6, &tsec)) return fail("--time wants seconds from 0 to 1e6, not '%s'", argv[i]); }
        else if (!strcmp(argv[i], "--no-noise")) cam.full_well = 0;
        else if (!strcmp(argv[i], "--curve") && i + 1 < argc) {
            char tail;
            if (sscanf(argv[++i], "%lf,%lf%c", &cam.resp_p, &cam.resp_c, &tail) != 2 || !(cam.resp_p > 0) || cam.resp_p > 4 || !(cam.resp_c > 0) || cam.resp_c > 100)
                return fail("--curve wants P,C for z = (1 + C) x^P / (x^P + C), P in (0, 4], C in (0, 100], not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--noise") && i + 1 < argc) {
            char tail;
            if (sscanf(argv[++i], "%lf,%lf%c", &cam.full_well, &cam.read_noise, &tail) != 2 || !(cam.full_well >= 10 && cam.full_well <= 1e9) ||
                !(cam.read_noise >= 0 && cam.read_noise <= 1e6))
                return fail("--noise wants FULL_WELL,READ_NOISE in electrons (default 20000,4), not '%s'", argv[i]);
        }
        else if (!strcmp(argv[i], "--source") && i + 1 < argc) {
            if (cam.nsrc == SIM_MAX_SOURCES) return fail("at most %d sources", SIM_MAX_SOURCES);
            if (!parse_source(argv[++i], &cam.src[cam.nsrc])) return fail("--source wants theta,phi,radius,r,g,b[,static|move|switch|swing|flicker,rate,amp], not '%s'", argv[i]);
            cam.nsrc++;
        } else if (!strcmp(argv[i], "--probe") && i + 1 < argc) {
            if (!parse_size(argv[++i], EP_MAX_PROBE_PX, EP_MAX_PROBE_PX, &pw, &ph) || pw * ph > EP_MAX_PROBE_PX) return fail("--probe wants WxH of at most %d pixels, not '%s'", EP_MAX_PROBE_PX, argv[i]);
        } else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else return fail("sim: unknown argument '%s' (see --help)", argv[i]);
    }
    if (!out) return fail("sim needs -o DIR");
    if (mkdir(out, 0777) && errno != EEXIST) return fail("%s: %s", out, strerror(errno));
    if (cam.bits == 10 && cam.format != EP_PIX_RGB16) return fail("--bits 10 needs --format rgb16");
    if (cam.format == EP_PIX_RGB16 && cam.bits != 10) cam.bits = 10;
    if (lens) {
        ep_calib c;
        if (load_text_calib(lens, &c, 0)) return 1;
        camera_from_lens(&cam, &c.lens);
    }
    if (!(map = load_map(hdr, 1024, &mw, &mh))) return 1;
    if (auto_times) sim_auto_bracket(&cam, map, mw, mh);
    else sim_auto_gain(&cam, map, mw, mh, 1);
    for (k = 0; k < cam.nexp; k++) if (!(frames[k] = malloc(sim_stride(&cam) * cam.h))) return fail("out of memory");
    truth = malloc((size_t)pw * ph * 3 * sizeof *truth);
    if (!truth) return fail("out of memory");
    fprintf(stderr, "envprobe sim: rendering %u exposures of %dx%d ...\n", cam.nexp, cam.w, cam.h);
    sim_burst(&cam, map, mw, mh, tsec, frames);
    sim_truth(&cam, map, mw, mh, tsec, (int)pw, (int)ph, truth);
    for (k = 0; k < cam.nexp; k++) {
        int r;
        if (cam.format == EP_PIX_RGB888) {
            snprintf(path, sizeof path, "%s/frame%u.png", out, k);
            r = write_png(path, cam.w, cam.h, frames[k], (int)sim_stride(&cam));
            if (r) return 1; /* write_png said why */
        } else {
            snprintf(path, sizeof path, "%s/frame%u.%s", out, k, fmt_names[cam.format]);
            if (write_file(path, frames[k], sim_stride(&cam) * cam.h)) return 1;
        }
        free(frames[k]);
    }
    n = 0;
    for (k = 0; k < cam.nexp; k++) n += (size_t)snprintf(text + n, sizeof text - n, "%s%.9g", k ? " " : "", cam.times[k]);
    text[n++] = '\n';
    snprintf(path, sizeof path, "%s/times.txt", out);
    if (write_file(path, text, n)) return 1;
    snprintf(path, sizeof path, "%s/lens.txt", out);
    if (!(n = sim_calib_text(&cam, text, sizeof text, 0)) || write_file(path, text, n)) return 1;
    {
        static char rt[65536];
        size_t m = sim_calib_text(&cam, rt, sizeof rt, 1), skip = (size_t)(strstr(rt, "bits") - rt);
        snprintf(path, sizeof path, "%s/response.txt", out);
        if (!m || write_file(path, rt + skip, m - skip)) return 1;
    }
    {
        ep_image im;
        int r;
        im.px = malloc((size_t)pw * ph * 3 * sizeof *im.px);
        if (!im.px) return fail("out of memory");
        ep_image_init(&im, im.px, (size_t)pw * ph, (uint16_t)pw, (uint16_t)ph, EP_HEMISPHERE);
        scene_store(&im, truth);
        snprintf(path, sizeof path, "%s/truth.hdr", out);
        r = write_hdr(path, &im);
        free(im.px);
        if (r) return 1;
    }
    fprintf(stderr, "envprobe sim: wrote %s/{frame*.%s, times.txt, lens.txt, response.txt, truth.hdr} (gain %.4g)\n", out,
            cam.format == EP_PIX_RGB888 ? "png" : fmt_names[cam.format], cam.gain);
    free(truth);
    free(map);
    return 0;
}

/* ---- fuse */

int cmd_fuse(int argc, char **argv)
{
    const char *lens = NULL, *resp = NULL, *out = NULL, *imgs[EP_MAX_FRAMES];
    double times[EP_MAX_FRAMES];
    unsigned nt = 0, n = 0, k;
    long pw = 360, ph = 90;
    int i, format = -1, r = 0, motion = 1, taps = EP_TAPS_AREA;
    ep_calib cal;
    ep_capture_cfg cfg;
    pipeline pl;
    uint8_t *buf[EP_MAX_FRAMES] = {0};
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--lens") && i + 1 < argc) lens = argv[++i];
        else if (!strcmp(argv[i], "--response") && i + 1 < argc) resp = argv[++i];
        else if (!strcmp(argv[i], "--times") && i + 1 < argc) { if (parse_times(argv[++i], times, &nt)) return 1; }
        else if (!strcmp(argv[i], "--probe") && i + 1 < argc) {
            if (!parse_size(argv[++i], EP_MAX_PROBE_PX, EP_MAX_PROBE_PX, &pw, &ph) || pw * ph > EP_MAX_PROBE_PX) return fail("--probe wants WxH of at most %d pixels, not '%s'", EP_MAX_PROBE_PX, argv[i]);
        } else if (!strcmp(argv[i], "--no-motion")) motion = 0;
        else if (!strcmp(argv[i], "--taps") && i + 1 < argc) {
            i++;
            if (!strcmp(argv[i], "1")) taps = 1; else if (!strcmp(argv[i], "4")) taps = 4; else if (!strcmp(argv[i], "16")) taps = 16;
            else if (!strcmp(argv[i], "nearest")) taps = EP_TAPS_NEAREST;
            else if (!strcmp(argv[i], "area")) taps = EP_TAPS_AREA;
            else return fail("--taps is 1, 4, 16, nearest or area, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--stream")) taps = -1;
        else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else if (argv[i][0] == '-') return fail("fuse: unknown option '%s' (see --help)", argv[i]);
        else if (n == EP_MAX_FRAMES) return fail("fuse: at most %d frames", EP_MAX_FRAMES);
        else imgs[n++] = argv[i];
    }
    if (!lens || !out || !nt || !n) return fail("fuse needs --lens FILE, --times ..., frames and -o probe.hdr (see --help)");
    if (n != nt) return fail("fuse: %u frames but %u exposure times", n, nt);
    if (load_text_calib(lens, &cal, 0)) return 1;
    if (resp && load_text_calib(resp, &cal, 1)) return 1;
    for (k = 0; k < n && !r; k++) if (!(buf[k] = load_frame(imgs[k], &cal.lens, &format))) r = 1;
    memset(&pl, 0, sizeof pl);
    memset(&cfg, 0, sizeof cfg);
    cfg.pw = (uint16_t)pw; cfg.ph = (uint16_t)ph; cfg.taps = (uint8_t)(taps < 0 ? 1 : taps); cfg.order = EP_CAPTURE_NO_MAP;
    if (!r) r = fuse_frames(&pl, &cal, &cfg, format, buf, n, times, motion, taps < 0, 1);
    for (k = 0; k < n; k++) free(buf[k]);
    if (!r) r = write_hdr(out, &pl.cap.probe);
    pipeline_free(&pl);
    return r;
}

/* ---- calibrate-response: Debevec and Malik (1997), least squares with a smoothness term */

/* Solves the symmetric positive definite n x n system a x = b in place (Cholesky). */
static int solve_spd(double *a, double *b, int n)
{
    int i, j, k;
    for (j = 0; j < n; j++) {
        double d = a[(size_t)j * n + j];
        for (k = 0; k < j; k++) d -= a[(size_t)j * n + k] * a[(size_t)j * n + k];
        if (d <= 0) return 0;
        d = sqrt(d);
        a[(size_t)j * n + j] = d;
        for (i = j + 1; i < n; i++) {
            double s = a[(size_t)i * n + j];
            for (k = 0; k < j; k++) s -= a[(size_t)i * n + k] * a[(size_t)j * n + k];
            a[(size_t)i * n + j] = s / d;
        }
    }
    for (i = 0; i < n; i++) { for (k = 0; k < i; k++) b[i] -= a[(size_t)i * n + k] * b[k]; b[i] /= a[(size_t)i * n + i]; }
    for (i = n - 1; i >= 0; i--) { for (k = i + 1; k < n; k++) b[i] -= a[(size_t)k * n + i] * b[k]; b[i] /= a[(size_t)i * n + i]; }
    return 1;
}

typedef struct { int x, y, c, z; } dm_sample;
static int cmp_sample(const void *a, const void *b) { return ((const dm_sample *)a)->z - ((const dm_sample *)b)->z; }

int calibrate_response(uint8_t *const *frames, int w, int h, const double *times, unsigned n, double lambda, double *g_out)
{
    enum { Z = 256, GRID = 48, PICK = 120 };
    static dm_sample cand[GRID * GRID * 3], pick[PICK];
    int nc = 0, np = 0, i, j, z, nu;
    double *a, *b, wz[Z];
    unsigned k, mid = n / 2;
    for (z = 0; z < Z; z++) wz[z] = z < 128 ? z + 1 : Z - z; /* Debevec's hat */
    /* candidates on a grid inside the image circle, where the middle exposure is flat
     * (a pixel beside an edge moves between frames with noise and blur) */
    for (i = 0; i < GRID; i++)
        for (j = 0; j < GRID; j++) {
            int x = w / 2 + (int)((j - GRID / 2 + 0.5) * (h * 0.62) / GRID), y = h / 2 + (int)((i - GRID / 2 + 0.5) * (h * 0.62) / GRID), ch;
            if ((x - w / 2) * (x - w / 2) + (y - h / 2) * (y - h / 2) > (int)(0.31 * h * 0.31 * h) || x < 1 || y < 1 || x >= w - 1 || y >= h - 1) continue;
            for (ch = 0; ch < 3; ch++) {
                const uint8_t *f = frames[mid];
                int zc = f[((size_t)y * w + x) * 3 + ch], dx = abs(zc - f[((size_t)y * w + x + 1) * 3 + ch]), dy = abs(zc - f[((size_t)(y + 1) * w + x) * 3 + ch]);
                if (zc < 3 || zc > 252 || dx > 4 || dy > 4) continue;
                cand[nc].x = x; cand[nc].y = y; cand[nc].c = ch; cand[nc].z = zc; nc++;
            }
        }
    if (nc < 8) return 0;
    /* evenly over the sorted codes, so the whole curve has data */
    qsort(cand, (size_t)nc, sizeof *cand, cmp_sample);
    for (i = 0; i < PICK && i < nc; i++) pick[np++] = cand[(size_t)i * (nc - 1) / (PICK - 1 < nc - 1 ? PICK - 1 : nc - 1)];
    nu = Z + np;
    a = calloc((size_t)nu * nu, sizeof *a);
    b = calloc((size_t)nu, sizeof *b);
    if (!a || !b || np < 8) { free(a); free(b); return 0; }
    /* data: w(z) (g(z) − ln E_i) = w(z) ln t_k, as normal equations */
    for (i = 0; i < np; i++)
        for (k = 0; k < n; k++) {
            int zz = frames[k][((size_t)pick[i].y * w + pick[i].x) * 3 + pick[i].c], e = Z + i;
            double ww = wz[zz] * wz[zz], lt = log(times[k]);
            a[(size_t)zz * nu + zz] += ww; a[(size_t)e * nu + e] += ww;
            a[(size_t)zz * nu + e] -= ww; a[(size_t)e * nu + zz] -= ww;
            b[zz] += ww * lt; b[e] -= ww * lt;
        }
    /* smoothness: λ w(z) (g(z−1) − 2 g(z) + g(z+1)) = 0 */
    for (z = 1; z < Z - 1; z++) {
        int idx[3] = {z - 1, z, z + 1};
        double cf[3] = {1, -2, 1}, ww = lambda * lambda * wz[z] * wz[z];
        int p, q;
        for (p = 0; p < 3; p++) for (q = 0; q < 3; q++) a[(size_t)idx[p] * nu + idx[q]] += ww * cf[p] * cf[q];
    }
    a[(size_t)128 * nu + 128] += 1e6; /* g(128) = 0 fixes the scale */
    if (!solve_spd(a, b, nu)) { free(a); free(b); return 0; }
    for (z = 0; z < Z; z++) g_out[z] = b[z];
    free(a); free(b);
    return np;
}

void response_linear(const double *g, double *lin)
{
    int z;
    for (z = 0; z < 256; z++) lin[z] = exp(g[z] - g[255]);
    lin[0] = 0;
    for (z = 1; z < 256; z++) { if (lin[z] > 1) lin[z] = 1; if (lin[z] < lin[z - 1]) lin[z] = lin[z - 1]; }
    lin[255] = 1;
}

int cmd_calibrate(int argc, char **argv)
{
    const char *out = NULL, *imgs[EP_MAX_FRAMES];
    double times[EP_MAX_FRAMES], g[256], lambda = 100, lin[256];
    unsigned nt = 0, n = 0, k;
    int i, w = 0, h = 0, z, np;
    uint8_t *frames[EP_MAX_FRAMES];
    char text[16384];
    size_t len = 0;
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--times") && i + 1 < argc) { if (parse_times(argv[++i], times, &nt)) return 1; }
        else if (!strcmp(argv[i], "--lambda") && i + 1 < argc) { if (!parse_real(argv[++i], 1e-6, 1e6, &lambda)) return fail("--lambda wants a number from 1e-6 to 1e6, not '%s'", argv[i]); }
        else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else if (argv[i][0] == '-') return fail("calibrate-response: unknown option '%s'", argv[i]);
        else if (n == EP_MAX_FRAMES) return fail("at most %d frames", EP_MAX_FRAMES);
        else imgs[n++] = argv[i];
    }
    if (n < 2 || n != nt) return fail("calibrate-response needs two or more 8-bit PNG frames and as many --times (got %u and %u)", n, nt);
    for (k = 1; k < n && times[k] == times[0]; k++) {}
    if (k == n) return fail("calibrate-response needs frames of different --times: one exposure gives no curve");
    for (k = 0; k < n; k++) {
        int fw, fh, c;
        if (!(frames[k] = stbi_load(imgs[k], &fw, &fh, &c, 3))) return fail("%s: %s", imgs[k], stbi_failure_reason());
        if (k && (fw != w || fh != h)) return fail("%s: the frames differ in size", imgs[k]);
        w = fw; h = fh;
    }
    np = calibrate_response(frames, w, h, times, n, lambda, g);
    for (k = 0; k < n; k++) stbi_image_free(frames[k]);
    if (!np) return fail("calibrate-response: too few usable samples (a flat or fully clipped scene?)");
    for (z = 0; z < 256; z++) if (!isfinite(g[z])) return fail("calibrate-response: the solve did not converge (lambda %g too large for these frames?)", lambda);
    response_linear(g, lin);
    len += (size_t)snprintf(text + len, sizeof text - len, "# Debevec-Malik response from %u frames, %d samples, lambda %g\nbits 8\nresponse", n, np, lambda);
    for (z = 0; z < 256; z++) len += (size_t)snprintf(text + len, sizeof text - len, "%s%.7f", z % 8 ? " " : "\n", lin[z]);
    text[len++] = '\n';
    if (out) return write_file(out, text, len);
    fwrite(text, 1, len, stdout);
    return 0;
}
