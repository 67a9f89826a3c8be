/* SPDX-License-Identifier: MIT */
/* envprobe — the command line (a host tool: libc, floats and malloc are fine here). */
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

#include "../../envprobe.h"
#include "../sim/scene.h"
#include "eval.h"
#include "tools.h"
#include "merge.h"

#define EP_STR2(x) #x
#define EP_STR(x) EP_STR2(x)
#define EP_HPX_MAX_ORDER_NSIDE 128

static const char usage[] =
    "usage: envprobe COMMAND [options]    (envprobe --version: the core's version)\n"
    "\n"
    "commands:\n"
    "  info FILE.hdr                 size, layout, min/max/mean luminance, dynamic range\n"
    "  lights [options] FILE.hdr     directional lights to stdout\n"
    "      --method pharr|hemigon|q2tree  the sampler (default pharr)\n"
    "      -n N|auto                 number of lights, 1..65536 (default 64), never more; auto (q2tree,\n"
    "                                at most --max, 4095 by default):\n"
    "                                the fewest whose estimated diffuse error is within\n"
    "      --tolerance T             T, a fraction or a percentage (default 0.5%)\n"
    "      --format csv|json         output form (default csv)\n"
    "      --placement centroid|centre  q2tree: a light at each quad's energy centroid\n"
    "                                (default) or at its jittered centre, as in the paper\n"
    "      --nside K                 q2tree: HEALPix resolution, a power of two to 128 (default 64)\n"
    "      --importance A,B          q2tree: split by L^A · dω^B (default 1,0.25, as in the paper)\n"
    "      --side S                  hemigon: cells a side of its square, 2..256 (default 64)\n"
    "      --hemisphere              sample the upper hemisphere only, as the paper's\n"
    "                                360x90 polar probe (--probe WxH to change its size)\n"
    "  eval [--hemisphere] FILE.hdr LIGHTS.csv\n"
    "                                diffuse, occluded and power errors (DESIGN.md)\n"
    "  tree --method q2tree [-n N] [--nside K] [--importance A,B] FILE.hdr -o TREE.bin\n"
    "                                the compact Q2-Tree (versioned binary, see envprobe.h)\n"
    "      --burst DIR               sample a captured burst: fuse DIR's frames (as sim\n"
    "                                writes them) into the polar probe first\n"
    "  serve [--camera sim[:FILE.hdr[:SCENARIO]]|burst:DIR|v4l2:/dev/videoN|v4l2-emu[:FORMAT]] [--calib FILE]\n"
    "        [--fusion area|fast] [--listen ADDR:PORT] [--token T] [--insecure] [--allow-origin URL] [--allow-host NAME]\n"
    "        [--method M] [-n N|auto] [--tolerance T] [--max M] [--fps F] [--probe WxH] [--sensor WxH]\n"
    "                                the device: a camera loop (default: the simulated camera in a\n"
    "                                built-in room with a moving flashlight) and an HTTP server on\n"
    "                                127.0.0.1:8080 (port 0: any free one): / (live page),\n"
    "                                /lights.json .csv .bin, /probe.hdr, /q2tree.bin, /status.json,\n"
    "                                /config (GET reads; a POST sets method, n, tolerance, max,\n"
    "                                exposures, keep, decay, history, fps; with --token they need\n"
    "                                Authorization: Bearer T; a --listen beyond loopback needs\n"
    "                                --token, or --insecure). --allow-origin URL: a page elsewhere\n"
    "                                that may read /probe.hdr and change it; --allow-host NAME: a\n"
    "                                name the device is reached by. Method live by default, 64 lights.\n"
    "                                Cameras: v4l2:/dev/videoN (needs --calib, the lens and response\n"
    "                                text), v4l2-emu[:yuyv|uyvy|rgb24|mjpeg][:noexposure][:unplug=N]\n"
    "                                (an emulated V4L2 device); --sensor sizes the simulated sensor.\n"
    "                                --fusion fast: one sensor pixel a HEALPix cell, fused straight\n"
    "                                into the map, under a quarter of the area default's instructions\n"
    "  merge [--method q2tree|pdf] [-n N] [--weights W,...|--at X,Y] [--positions X,Y,Z;...] [--near]\n"
    "        [--format json|csv] [--truth FILE.hdr] [--watch [--serve ADDR:PORT] [--interval-ms I]\n"
    "        [--stale-ms S] [--timeout-ms T] [--frames F]] SOURCE...\n"
    "                                several cameras merged: Algorithm 2 on their Q2-Trees (q2tree)\n"
    "                                or their Pharr/Hemigon samples (pdf). SOURCE is a device\n"
    "                                (http://HOST:PORT) or a file: a compact tree, a light set\n"
    "                                (EPL1) or an .hdr probe. --near triangulates near lights (JSON\n"
    "                                \"points\"); --watch polls the devices, drops those that stop and\n"
    "                                takes them back, and --serve serves the merged lights\n"
    "  multicam [--hdr FILE] [-n N] [--distances D,...] [--write DIR [--distance D]]\n"
    "                                four cameras at the corners of a 1 m square and a reference at\n"
    "                                its centre, near lights at each distance: every merge's error\n"
    "  render --lights L.csv [--hdr FILE] [--size WxH] [--samples N] [--reference-cache F] -o out.png\n"
    "                                a preview: a sphere and a torus on a ground plane lit by the\n"
    "                                lights with hard shadows, beside a Monte Carlo reference from\n"
    "                                FILE's full map (the error between them printed; the cache F\n"
    "                                keeps the reference for the next call on the same map)\n"
    "  track [--method M] [-n N|auto] [--max M] [--tolerance T] FILE.hdr...   (or --burst DIR...)\n"
    "                                lights frame after frame, keeping the method's temporal state:\n"
    "                                one JSON light set a line, with its frame number. Methods:\n"
    "                                live (the default: a Q2-Tree updated in place with hysteresis,\n"
    "                                energy centroids, smoothing that resets on large changes),\n"
    "                                pharr, hemigon (with its two low-pass filters), q2tree-centre\n"
    "                                (the paper's), q2tree-centroid (or q2tree); -n up to 1024, a cap\n"
    "                                on every frame; -n auto (live, q2tree): the count for the\n"
    "                                tolerance (0.5%), at most --max (255), re-estimated once every\n"
    "                                15 frames and changed only when it needs more or 20% fewer do\n"
    "  stability [--method M]... [--scenario S]... [--hdr FILE] [--no-camera] [--frames N] [-n N] [-o DIR]\n"
    "                                the temporal scenarios (flashlight, swing, onoff, local, flicker,\n"
    "                                noise), each method's error, flicker, lag, movement and tracking,\n"
    "                                and a chart per scenario in DIR (default build/stability)\n"
    "      the methods' constants, for track and stability:\n"
    "      --history K --decay D     hemigon: frames its filters span (4) and each older frame's\n"
    "                                weight against the next (0.75; 0 turns both filters off)\n"
    "      --horizon DEG --cluster DEG  hemigon: drop lights below this elevation (-90: none),\n"
    "                                merge lights closer than this (1; 0: none); --side S its cells\n"
    "      --hysteresis H --slack S  live: split/merge hysteresis in log2 of importance (1) and\n"
    "                                the share of its tree's lights kept free for local changes (0)\n"
    "      --keep K --noise N        live: weight of the last output for a calm light (0.9375; 0:\n"
    "                                no smoothing) and a pixel's relative noise (0.01)\n"
    "      --source K --rim R        live: compact sources, lights of their own within -n, at pixels\n"
    "                                above K times the mean (64; 0: none) and take in their\n"
    "                                pixels above 1 + R times what was there before (3)\n"
    "  sim [--hdr FILE] [--lens L] [--times T1,T2,..|auto] [--seed S] [--format F] [--bits 8|10]\n"
    "      [--time SEC] [--source th,ph,rad,r,g,b[,kind,rate,amp]] [--curve P,C] [--noise FW,READ]\n"
    "      [--no-noise] [--probe WxH] -o DIR\n"
    "                                the simulated fisheye camera: DIR/frame*.png (or raw\n"
    "                                .yuyv .uyvy .rgb565 .rgb16), times.txt, lens.txt,\n"
    "                                response.txt and truth.hdr (without --hdr: the built-in scene;\n"
    "                                without --times: auto, 8x steps until the scene is exposed)\n"
    "  fuse --lens L [--response R] --times T1,T2,.. [--probe WxH] [--no-motion] [--taps area|4|16|1|nearest] [--stream]\n"
    "      FRAME... -o PROBE.hdr       HDR fusion at remap, in the integer core: the whole burst, each\n"
    "                                sensor pixel fused on its own and shared among the probe pixels\n"
    "                                it overlaps (area, the default); 4, 16, 1: bilinear taps a probe\n"
    "                                pixel; nearest: one sensor pixel a probe pixel, the fast path (less\n"
    "                                accurate); --stream feeds it frame by frame with 1 tap, as a\n"
    "                                microcontroller does\n"
    "  calibrate-response FRAME.png... --times T1,T2,.. [--lambda L (100)] [-o R.txt]\n"
    "                                the response curve by Debevec-Malik least squares\n"
    "  scene [-w W] [-h H] [--variant K] -o FILE.hdr\n"
    "                                write the built-in procedural scene (default 512x256)\n"
    "  demo [-n N]                   lights and errors of the built-in scene\n"
    "\n"
    "Errors go to stderr with a nonzero exit status. Limits: maps up to "
    EP_STR(EP_MAX_WIDTH) " x " EP_STR(EP_MAX_HEIGHT) " pixels, " EP_STR(EP_MAX_LIGHTS) " lights.\n";

/* An error in words on stderr, prefixed "envprobe: "; returns the exit status 1. */
/* The paper's polar probe from a full-sphere map (or the map itself if it already is one). */
static int to_probe(ep_image *im, unsigned pw, unsigned ph)
{
    ep_image probe;
    uint32_t *px;
    ep_err e;
    if (im->layout == EP_HEMISPHERE) return 0;
    px = malloc((size_t)pw * ph * 3 * sizeof *px);
    if (!px) return fail("out of memory");
    if ((e = ep_image_init(&probe, px, (size_t)pw * ph, (uint16_t)pw, (uint16_t)ph, EP_HEMISPHERE)) != EP_OK ||
        (e = ep_resample(im, &probe)) != EP_OK) {
        free(px);
        return fail("resampling to the polar probe: %s", ep_strerror(e));
    }
    free(im->px);
    *im = probe;
    return 0;
}

/* Sampler options the command line can set. */
typedef struct {
    const char *method;  /* pharr or q2tree */
    int placement;       /* EP_PLACE_* */
    unsigned order;      /* HEALPix order: nside = 2^order */
    long tolerance_ppm;  /* for -n auto: the diffuse error to meet; < 0 for a fixed count */
    int32_t a_q16, b_q16;/* q2tree importance L^a · dω^b; 0, 0 for the defaults (1, 1/4) */
    uint16_t side;       /* hemigon: cells a side of the square */
} sample_opts;

/* "--importance A,B": the exponents of L^a · dω^b, each 0..4. */
static int parse_importance(const char *s, sample_opts *o)
{
    double a, b;
    char tail;
    if (sscanf(s, "%lf,%lf%c", &a, &b, &tail) != 2 || !(a >= 0 && a <= 4) || !(b >= 0 && b <= 4) || (a == 0 && b == 0)) return 0; /* NaN fails */
    o->a_q16 = (int32_t)(a * 65536 + 0.5);
    o->b_q16 = (int32_t)(b * 65536 + 0.5);
    return 1;
}

/* One map through the method layer (track.c), the code a device runs frame after frame: n
 * lights into t->ls, or with a tolerance the automatic count up to n. map: im's HEALPix map at
 * o->order when the caller has it (a fused burst), or NULL. */
static int sample(const ep_image *im, const ep_hpx_map *map, const sample_opts *o, long n, trk *t)
{
    trk_opts to;
    int method;
    trk_defaults(&to);
    to.order = o->order; to.side = o->side; to.a_q16 = o->a_q16; to.b_q16 = o->b_q16;
    to.unfiltered = 1; /* one map: Hemigon's filters are for sequences */
    if (!strcmp(o->method, "pharr")) method = TRK_PHARR;
    else if (!strcmp(o->method, "hemigon")) method = TRK_HEMIGON;
    else if (!strcmp(o->method, "q2tree")) method = o->placement == EP_PLACE_CENTRE ? TRK_Q2CENTRE : TRK_Q2CENTROID;
    else return fail("unknown method '%s' (available: pharr, hemigon, q2tree)", o->method);
    if (o->tolerance_ppm >= 0) { to.tolerance_ppm = (uint32_t)o->tolerance_ppm; to.auto_max = (uint32_t)n; }
    if (trk_init(t, method, o->tolerance_ppm >= 0 ? 0 : (uint32_t)n, &to) || trk_frame_map(t, im, map)) return 1;
    if (!t->ls.count) fprintf(stderr, "envprobe: the map holds no light: no lights\n");
    if (t->autow)
        fprintf(stderr, "envprobe: auto: %u lights, estimated diffuse error %.4f%% (tolerance %.4f%%)%s\n", t->ls.count,
                t->autow->error_ppm / 1e4, o->tolerance_ppm / 1e4, t->autow->met ? "" : ", NOT met: the limit came first (raise --max or --nside)");
    t->ls.frame = 0;
    return 0;
}

/* The compact tree of a map, written to a file. */
static int cmd_tree(int argc, char **argv)
{
    const char *path = NULL, *out = NULL;
    long n = 255, ns = 64;
    unsigned order = 6;
    int i;
    ep_image im;
    ep_hpx_map map;
    ep_q2tree t = {0};
    sample_opts imp = {"q2tree", EP_PLACE_CENTROID, 6, -1, 0, 0, 64};
    ep_buf sink;
    ep_err e;
    uint64_t *work;
    ep_q2node *nodes;
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--method") && i + 1 < argc) { if (strcmp(argv[++i], "q2tree")) return fail("tree: only --method q2tree has a tree, not '%s'", argv[i]); }
        else if (!strcmp(argv[i], "-n") && i + 1 < argc) { if (!parse_count(argv[++i], 1, EP_MAX_LIGHTS, &n)) return fail("-n wants 1 to 65536, not '%s'", argv[i]); }
        else if (!strcmp(argv[i], "--nside") && i + 1 < argc) {
            if (!parse_count(argv[++i], 1, 1L << EP_HPX_MAX_ORDER, &ns) || (ns & (ns - 1))) return fail("--nside is a power of two up to 128, not '%s'", argv[i]);
            for (order = 0; (1L << order) < ns; order++) {}
        } else if (!strcmp(argv[i], "--importance") && i + 1 < argc) {
            if (!parse_importance(argv[++i], &imp)) return fail("--importance wants A,B, each 0 to 4 and not both 0, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else if (argv[i][0] == '-' && argv[i][1]) return fail("tree: unknown option '%s' (see --help)", argv[i]);
        else path = argv[i];
    }
    if (!path || !out) return fail("tree needs FILE.hdr and -o TREE.bin (see --help)");
    if (load_hdr(path, &im)) return 1;
    work = malloc(ep_hpx_map_words(order, im.w) * sizeof *work);
    nodes = malloc((size_t)ep_q2_nodes((uint32_t)n) * sizeof *nodes);
    sink.cap = (size_t)ep_q2_nodes((uint32_t)n) * 80 + 1024;
    sink.buf = malloc(sink.cap);
    sink.len = 0;
    if (!work || !nodes || !sink.buf) { free(work); free(nodes); free(sink.buf); free(im.px); return fail("out of memory"); }
    t.a_q16 = imp.a_q16; t.b_q16 = imp.b_q16;
    e = ep_hpx_map_build(&map, &im, order, work, ep_hpx_map_words(order, im.w));
    if (e == EP_OK) e = ep_q2_build(&t, &map, (uint32_t)n, nodes, ep_q2_nodes((uint32_t)n));
    if (e == EP_OK) e = ep_q2_write(&t, ep_buf_write, &sink);
    free(work); free(nodes); free(im.px);
    if (e != EP_OK) { free(sink.buf); return fail("tree: %s", ep_strerror(e)); }
    if (write_file(out, sink.buf, sink.len)) { free(sink.buf); return 1; }
    fprintf(stderr, "envprobe tree: %u leaves, %zu bytes, nside %ld\n", t.count, sink.len, ns);
    free(sink.buf);
    return 0;
}

static int print_lights(const ep_lightset *ls, int json)
{
    size_t cap = 64 + (size_t)ls->count * 120, len;
    char *text = malloc(cap);
    ep_err e;
    if (!text) return fail("out of memory");
    e = json ? ep_lights_json(ls, text, cap, &len) : ep_lights_csv(ls, text, cap, &len);
    if (e != EP_OK) { free(text); return fail("formatting lights: %s", ep_strerror(e)); }
    fwrite(text, 1, len, stdout);
    if (json) fputc('\n', stdout);
    free(text);
    return 0;
}

static int cmd_info(int argc, char **argv)
{
    ep_image im;
    double ymin = INFINITY, ymax = 0, ysum = 0;
    size_t i, n, zeros = 0;
    if (argc != 1) return fail("info takes one FILE.hdr (see --help)");
    if (load_hdr(argv[0], &im)) return 1;
    n = (size_t)im.w * im.h;
    for (i = 0; i < n; i++) {
        double y = 0.2126 * ev_px(&im, i, 0) + 0.7152 * ev_px(&im, i, 1) + 0.0722 * ev_px(&im, i, 2);
        ysum += y;
        if (y > ymax) ymax = y;
        if (y > 0 && y < ymin) ymin = y;
        if (y == 0) zeros++;
    }
    printf("file        %s\n", argv[0]);
    printf("size        %u x %u (%s)\n", im.w, im.h, im.layout == EP_HEMISPHERE ? "polar hemisphere probe" : "full-sphere equirectangular");
    printf("luminance   min %.6g (nonzero)  max %.6g  mean %.6g (per pixel)\n", zeros == n ? 0 : ymin, ymax, ysum / n);
    printf("range       %.6g : 1 (%.1f stops)  zero pixels %zu\n", zeros == n ? 0 : ymax / ymin, zeros == n ? 0 : log2(ymax / ymin), zeros);
    printf("fixed point value = q * 2^%d\n", im.scale_log2);
    free(im.px);
    return 0;
}

static int cmd_lights(int argc, char **argv)
{
    const char *path = NULL, *burst = NULL;
    sample_opts o = {"pharr", EP_PLACE_CENTROID, 6, -1, 0, 0, 64};
    long n = 64, pw = 360, ph = 90;
    int n_auto = 0;
    long max = 4095; /* the most lights -n auto may choose: 12 + 3k */
    int json = 0, hemi = 0, i, r;
    ep_image im = {0};
    trk t;
    pipeline pl;
    ep_capture_cfg cfg;
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "--method") && i + 1 < argc) o.method = argv[++i];
        else if (!strcmp(argv[i], "--importance") && i + 1 < argc) {
            if (!parse_importance(argv[++i], &o)) return fail("--importance wants A,B, each 0 to 4 and not both 0 (default 1,0.25), not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--placement") && i + 1 < argc) {
            i++;
            if (!strcmp(argv[i], "centroid")) o.placement = EP_PLACE_CENTROID;
            else if (!strcmp(argv[i], "centre") || !strcmp(argv[i], "center")) o.placement = EP_PLACE_CENTRE;
            else return fail("--placement is centroid or centre, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--nside") && i + 1 < argc) {
            long ns;
            i++;
            if (!parse_count(argv[i], 1, 1L << EP_HPX_MAX_ORDER, &ns) || (ns & (ns - 1)))
                return fail("--nside is a power of two from 1 to " EP_STR(EP_HPX_MAX_ORDER_NSIDE) ", not '%s'", argv[i]);
            for (o.order = 0; (1L << o.order) < ns; o.order++) {}
        }
        else if (!strcmp(argv[i], "--side") && i + 1 < argc) {
            long s;
            if (!parse_count(argv[++i], 2, EP_HEMIGON_MAX_SIDE, &s)) return fail("--side wants a whole number from 2 to %d, not '%s'", EP_HEMIGON_MAX_SIDE, argv[i]);
            o.side = (uint16_t)s;
        } else if (!strcmp(argv[i], "-n") && i + 1 < argc) {
            if (!strcmp(argv[++i], "auto")) n_auto = 1;
            else if (!parse_count(argv[i], 1, EP_MAX_LIGHTS, &n)) return fail("-n wants a whole number from 1 to 65536 or auto, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--max") && i + 1 < argc) {
            if (!parse_count(argv[++i], 12, EP_MAX_LIGHTS, &max)) return fail("--max wants a whole number from 12 (the tree's base quads) to 65536, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--tolerance") && i + 1 < argc) {
            if (!parse_tolerance(argv[++i], &o.tolerance_ppm)) return fail("--tolerance wants a fraction (0.005) or a percentage (0.5%%), not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--format") && i + 1 < argc) {
            i++;
            if (!strcmp(argv[i], "json")) json = 1;
            else if (strcmp(argv[i], "csv")) return fail("--format is csv or json, not '%s'", argv[i]);
        } else if (!strcmp(argv[i], "--hemisphere")) hemi = 1;
        else if (!strcmp(argv[i], "--probe") && i + 1 < argc) {
            if (sscanf(argv[++i], "%ldx%ld", &pw, &ph) != 2 || pw < 1 || ph < 1 || pw > EP_MAX_WIDTH || ph > EP_MAX_HEIGHT)
                return fail("--probe wants WxH within the limits, not '%s'", argv[i]);
            hemi = 1;
        } else if (!strcmp(argv[i], "--burst") && i + 1 < argc) burst = argv[++i];
        else if (argv[i][0] == '-' && argv[i][1]) return fail("lights: unknown option '%s' (see --help)", argv[i]);
        else if (!path) path = argv[i];
        else return fail("lights takes one FILE.hdr, got '%s' too", argv[i]);
    }
    if (!path == !burst) return fail("lights needs a FILE.hdr or --burst DIR (see --help)");
    if (n_auto) {
        if (strcmp(o.method, "q2tree")) return fail("-n auto needs --method q2tree");
        if (o.tolerance_ppm < 0) o.tolerance_ppm = 5000; /* 0.5% by default */
        n = max;
    } else if (o.tolerance_ppm >= 0) return fail("--tolerance goes with -n auto");
    memset(&pl, 0, sizeof pl);
    memset(&t, 0, sizeof t);
    pipeline_cfg_default(&cfg);
    cfg.pw = (uint16_t)pw; cfg.ph = (uint16_t)ph; cfg.order = strcmp(o.method, "q2tree") ? EP_CAPTURE_NO_MAP : (uint8_t)o.order;
    if (burst) r = burst_fuse(&pl, burst, &cfg);
    else if (!(r = load_hdr(path, &im)) && hemi) r = to_probe(&im, (unsigned)pw, (unsigned)ph);
    if (!r) r = burst ? sample(&pl.cap.probe, &pl.cap.map, &o, n, &t) : sample(&im, NULL, &o, n, &t);
    if (!r) r = print_lights(&t.ls, json);
    trk_free(&t);
    pipeline_free(&pl);
    free(im.px);
    return r;
}

/* Zeroes what lies below the horizon, so a hemisphere light set is judged against its half. */
static void keep_upper(ep_image *im)
{
    size_t v, u;
    for (v = 0; v < im->h; v++) {
        double keep = 2 * v + 1 < im->h ? 1 : 2 * v + 1 == im->h ? 0.5 : 0;
        for (u = 0; u < (size_t)im->w * 3; u++) {
            uint32_t *p = im->px + v * im->w * 3 + u;
            *p = keep == 1 ? *p : keep == 0 ? 0 : *p / 2;
        }
    }
}

static void print_result(const char *name, const ev_result *r)
{
    printf("%-12s diffuse %.4f%%  occluded %.4f%%  power %+.4f%% (r %+.4f%% g %+.4f%% b %+.4f%%)\n", name, 100 * r->diffuse,
           100 * r->occluded, 100 * r->power, 100 * r->power_rgb[0], 100 * r->power_rgb[1], 100 * r->power_rgb[2]);
}

static int cmd_eval(int argc, char **argv)
{
    ep_image im;
    ev_light *lights;
    ev_result res;
    char err[160];
    size_t len;
    uint8_t *text;
    long n;
    int hemi = 0;
    if (argc && !strcmp(argv[0], "--hemisphere")) { hemi = 1; argc--; argv++; }
    if (argc != 2) return fail("eval takes FILE.hdr LIGHTS.csv (see --help)");
    if (load_hdr(argv[0], &im)) return 1;
    if (hemi && im.layout == EP_SPHERE) keep_upper(&im);
    text = slurp(argv[1], &len);
    if (!text) { free(im.px); return fail("%s: %s", argv[1], strerror(errno)); }
    n = ev_parse_csv((const char *)text, len, &lights, err, sizeof err);
    free(text);
    if (n < 0) { free(im.px); return fail("%s: %s", argv[1], err); }
    if (ev_evaluate(&im, lights, (size_t)n, &res)) { free(im.px); free(lights); return fail("out of memory"); }
    printf("lights %ld\n", n);
    print_result("errors", &res);
    free(lights);
    free(im.px);
    return 0;
}

static int cmd_scene(int argc, char **argv)
{
    long w = 512, h = 256, variant = 0;
    const char *out = NULL;
    ep_image im;
    ep_buf sink;
    int i;
    ep_err e;
    for (i = 0; i < argc; i++) {
        if (!strcmp(argv[i], "-w") && i + 1 < argc) { if (!parse_count(argv[++i], 1, EP_MAX_WIDTH, &w)) return fail("-w: bad width '%s'", argv[i]); }
        else if (!strcmp(argv[i], "-h") && i + 1 < argc) { if (!parse_count(argv[++i], 1, EP_MAX_HEIGHT, &h)) return fail("-h: bad height '%s'", argv[i]); }
        else if (!strcmp(argv[i], "--variant") && i + 1 < argc) { if (!parse_count(argv[++i], 0, 1000, &variant)) return fail("--variant: bad number '%s'", argv[i]); }
        else if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else return fail("scene: unknown argument '%s' (see --help)", argv[i]);
    }
    if (!out) return fail("scene needs -o FILE.hdr");
    im.px = malloc((size_t)w * h * 3 * sizeof *im.px);
    if (!im.px) return fail("out of memory");
    ep_image_init(&im, im.px, (size_t)w * h, (uint16_t)w, (uint16_t)h, EP_SPHERE);
    scene_render(&im, (unsigned)variant);
    sink.cap = (size_t)w * h * 4 + 4096 + (size_t)h * 8;
    sink.buf = malloc(sink.cap);
    sink.len = 0;
    if (!sink.buf) { free(im.px); return fail("out of memory"); }
    e = ep_hdr_write(&im, ep_buf_write, &sink);
    free(im.px);
    if (e != EP_OK) { free(sink.buf); return fail("writing: %s", ep_strerror(e)); }
    if (write_file(out, sink.buf, sink.len)) { free(sink.buf); return 1; }
    free(sink.buf);
    return 0;
}

static int cmd_demo(int argc, char **argv)
{
    long n = 64;
    ep_image im;
    trk t;
    ev_light *el;
    ev_result res;
    if (argc == 2 && !strcmp(argv[0], "-n")) { if (!parse_count(argv[1], 1, EP_MAX_LIGHTS, &n)) return fail("-n: bad count '%s'", argv[1]); }
    else if (argc) return fail("demo takes only -n N");
    im.px = malloc((size_t)256 * 128 * 3 * sizeof *im.px);
    if (!im.px) return fail("out of memory");
    ep_image_init(&im, im.px, 256 * 128, 256, 128, EP_SPHERE);
    scene_render(&im, 0);
    {
        sample_opts o = {"pharr", EP_PLACE_CENTROID, 6, -1, 0, 0, 64};
        if (sample(&im, NULL, &o, n, &t)) { trk_free(&t); free(im.px); return 1; }
    }
    fprintf(stderr, "envprobe demo: the built-in 256x128 scene, Pharr, %ld lights (CSV on stdout)\n", n);
    print_lights(&t.ls, 0);
    el = malloc(sizeof *el * t.ls.count);
    if (el && !ev_evaluate(&im, el, ev_from_lightset(&t.ls, el), &res)) {
        fprintf(stderr, "envprobe demo: diffuse %.3f%%, occluded %.3f%%, power %+.4f%%\n", 100 * res.diffuse, 100 * res.occluded, 100 * res.power);
    }
    free(el);
    trk_free(&t);
    free(im.px);
    return 0;
}

int main(int argc, char **argv)
{
    static const struct { const char *name; int (*run)(int, char **); } cmds[] = {
        {"info", cmd_info}, {"lights", cmd_lights}, {"eval", cmd_eval}, {"scene", cmd_scene}, {"tree", cmd_tree},
        {"demo", cmd_demo}, {"track", cmd_track}, {"serve", cmd_serve}, {"merge", cmd_merge}, {"multicam", cmd_multicam},
        {"render", cmd_render}, {"stability", cmd_stability}, {"sim", cmd_sim}, {"fuse", cmd_fuse}, {"calibrate-response", cmd_calibrate}};
    const char *cmd = argc > 1 ? argv[1] : "";
    int i;
    size_t k;
    if (EP_CHECK_CONFIG() != EP_OK) return fail("%s", ep_strerror(EP_E_CONFIG)); /* a core linked from another build */
    for (i = 1; i < argc; i++)
        if (!strcmp(argv[i], "--help") || (!strcmp(argv[i], "-h") && i == 1)) { fputs(usage, stdout); return 0; }
    if (argc == 2 && !strcmp(cmd, "--version")) {
        uint32_t v = ep_version();
        printf("envprobe %u.%u.%u\n", (unsigned)(v >> 16), (unsigned)(v >> 8 & 0xFF), (unsigned)(v & 0xFF));
        return 0;
    }
    for (k = 0; k < sizeof cmds / sizeof cmds[0]; k++)
        if (!strcmp(cmd, cmds[k].name)) {
            int r = cmds[k].run(argc - 2, argv + 2);
            errno = 0;
            /* what went to stdout must have arrived: a full disk or a closed pipe is a failure */
            if ((fflush(stdout) || ferror(stdout)) && !r) r = fail("stdout: %s", strerror(errno ? errno : EIO));
            return r;
        }
    fputs(usage, stderr);
    if (argc > 1) fprintf(stderr, "\nenvprobe: unknown command '%s'\n", cmd);
    return 2;
}
