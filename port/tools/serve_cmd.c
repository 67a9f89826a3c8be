/* SPDX-License-Identifier: MIT */
/* `envprobe serve`: its command line, and the camera it names (a simulated one, a burst
 * directory, a V4L2 device or the emulated one), handed to the device server. */
#include "tools.h"
#include "v4l2_emu.h"
#include "../linux/serve.h"
#include "../linux/v4l2.h"
#include "../sim/device.h"
#include "../sim/scene.h"

#include <errno.h>
#include <linux/videodev2.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char serve_usage[] =
    "serve [--camera sim[:FILE.hdr[:SCENARIO]]|burst:DIR|v4l2:/dev/videoN|v4l2-emu[:FORMAT]] [--calib FILE] [--fusion area|fast] [--listen ADDR:PORT]\n"
    "      [--token T] [--insecure] [--allow-origin URL] [--allow-host NAME] [--method M] [-n N|auto] [--fps F] [--tolerance T] [--max N] [--probe WxH] [--sensor WxH]";

/* The cameras a command line can name: one of them is used. */
typedef struct {
    sim_device sim;
    burst_device dir;
    v4l2_device v4l2;
    float *map;
    int mw, mh;
} cameras;

/* The scene of a simulated camera: the map in file, or the built-in room. 0, or 1 after saying why. */
static int scene(cameras *k, const char *file)
{
    if (*file) return !(k->map = load_map(file, 0, &k->mw, &k->mh));
    k->mw = 512; k->mh = 256;
    return (k->map = scene_room(k->mw, k->mh)) ? 0 : fail("out of memory");
}

/* --camera v4l2-emu[:OPTION...]: the emulated device's options into ec. 0, or 1 after saying why. */
static int emu_options(const char *camera, v4l2_emu_cfg *ec)
{
    const char *p = camera + 8;
    memset(ec, 0, sizeof *ec);
    ec->fourcc = V4L2_PIX_FMT_YUYV; ec->latency = 2; ec->eagain_every = 7;
    while (*p == ':') {
        p++;
        if (!strncmp(p, "yuyv", 4)) { ec->fourcc = V4L2_PIX_FMT_YUYV; p += 4; }
        else if (!strncmp(p, "uyvy", 4)) { ec->fourcc = V4L2_PIX_FMT_UYVY; p += 4; }
        else if (!strncmp(p, "rgb24", 5)) { ec->fourcc = V4L2_PIX_FMT_RGB24; p += 5; }
        else if (!strncmp(p, "mjpeg", 5)) { ec->fourcc = V4L2_PIX_FMT_MJPEG; p += 5; }
        else if (!strncmp(p, "noexposure", 10)) { ec->no_exposure = 1; p += 10; }
        else if (!strncmp(p, "unplug=", 7)) { ec->unplug_after = (unsigned)strtoul(p + 7, (char **)&p, 10); ec->unplug_opens = 3; }
        else return fail("--camera v4l2-emu[:yuyv|uyvy|rgb24|mjpeg][:noexposure][:unplug=FRAMES], not '%s'", camera);
    }
    if (*p) return fail("--camera v4l2-emu[:yuyv|uyvy|rgb24|mjpeg][:noexposure][:unplug=FRAMES], not '%s'", camera);
    return 0;
}

/* The camera named by --camera (with --calib for a V4L2 device, --sensor for a simulated one):
 * *cam, and a line about it in what. 0, or 1 after saying why. */
static int open_camera(cameras *k, const char *camera, const char *calib, unsigned sensor_w, unsigned sensor_h, port_camera **cam,
                       char *what, size_t cap)
{
    char why[400];
    if (!strncmp(camera, "burst:", 6)) {
        if (burst_device_open(&k->dir, camera + 6)) return 1;
        snprintf(what, cap, "the burst in %s, loaded once and fused again each frame", camera + 6);
        *cam = &k->dir.base;
        return 0;
    }
    if (!strncmp(camera, "sim", 3) && (!camera[3] || camera[3] == ':')) {
        char file[512] = "";
        const char *scen = NULL, *spec = strchr(camera, ':');
        sim_camera sc;
        if (spec) {
            const char *c2 = strchr(++spec, ':');
            size_t fl = c2 ? (size_t)(c2 - spec) : strlen(spec);
            if (fl >= sizeof file) return fail("--camera: the file name is too long");
            memcpy(file, spec, fl); file[fl] = 0;
            scen = c2 ? c2 + 1 : NULL;
        }
        if (scene(k, file)) return 1;
        if (sim_device_camera(&sc, k->map, k->mw, k->mh, *file ? file : NULL, scen, sensor_w, sensor_h, what, cap, why, sizeof why) ||
            sim_device_open(&k->sim, &sc, k->map, k->mw, k->mh, why, sizeof why))
            return fail("%s", why);
        *cam = &k->sim.base;
        return 0;
    }
    if (!strncmp(camera, "v4l2-emu", 8)) { /* the emulated device: the simulated camera behind the V4L2 protocol */
        v4l2_emu_cfg ec;
        sim_camera sc;
        ep_calib cal;
        char text[16384];
        unsigned line, j;
        const char *err;
        double t;
        if (emu_options(camera, &ec) || scene(k, "")) return 1;
        if (sim_device_camera(&sc, k->map, k->mw, k->mh, NULL, NULL, sensor_w, sensor_h, what, cap, why, sizeof why)) return fail("%s", why);
        t = 0.5 / sc.times[0]; /* the bracket in the device's range (100 µs steps, at most 1 s): the longest 0.5 s, the gain to match */
        for (j = 0; j < sc.nexp; j++) sc.times[j] *= t;
        sc.gain /= t;
        ec.cam = sc; ec.map = k->map; ec.mw = k->mw; ec.mh = k->mh;
        v4l2_emu_setup(&ec);
        if (!sim_calib_text(&sc, text, sizeof text, 1) || ep_calib_parse(&cal, text, strlen(text), 0, &line, &err) != EP_OK)
            return fail("the emulated camera's calibration does not parse");
        if (v4l2_device_open(&k->v4l2, &v4l2_emu_sys, V4L2_EMU_PATH, &cal, sc.times, sc.nexp, why, sizeof why)) return fail("%s", why);
        snprintf(what, cap, "an emulated V4L2 device (%s) rendering the built-in room with its flashlight", camera[8] ? camera + 9 : "yuyv");
        *cam = &k->v4l2.base;
        return 0;
    }
    if (!strncmp(camera, "v4l2:", 5)) {
        static const double bracket[3] = {1 / 30.0, 1 / 240.0, 1 / 1920.0}; /* until configured: 8x apart, 11 stops with an 8-bit sensor's 8 */
        ep_calib cal;
        size_t len;
        uint8_t *text;
        unsigned line;
        const char *err;
        if (!calib) return fail("--camera v4l2: needs --calib FILE, the lens and response of the camera (see envprobe fuse and calibrate-response)");
        if (!(text = slurp(calib, &len))) return fail("%s: %s", calib, strerror(errno));
        if (ep_calib_parse(&cal, (const char *)text, len, 0, &line, &err) != EP_OK) { free(text); return fail("%s:%u: %s", calib, line, err); }
        free(text);
        if (v4l2_device_open(&k->v4l2, &v4l2_kernel, camera + 5, &cal, bracket, 3, why, sizeof why)) return fail("%s", why);
        snprintf(what, cap, "the V4L2 camera %s", camera + 5);
        *cam = &k->v4l2.base;
        return 0;
    }
    return fail("--camera is sim[:FILE.hdr[:SCENARIO]], burst:DIR, v4l2:/dev/videoN (with --calib FILE) or v4l2-emu[:FORMAT], not '%s'", camera);
}

int cmd_serve(int argc, char **argv)
{
    static cameras k;
    serve_opts o;
    port_camera *cam = NULL;
    const char *camera = "sim", *calib = NULL;
    unsigned sensor_w = 320, sensor_h = 240;
    int i, r;
    char what[600];
    memset(&o, 0, sizeof o);
    memset(&k, 0, sizeof k);
    cfg_defaults(&o.cfg);
    o.listen_at = "127.0.0.1:8080";
    o.pw = 360; o.ph = 90;
    for (i = 0; i < argc; i++) {
        char why[320];
        const char *bad = NULL;
        if (!strcmp(argv[i], "--camera") && i + 1 < argc) camera = argv[++i];
        else if (!strcmp(argv[i], "--listen") && i + 1 < argc) o.listen_at = argv[++i];
        else if (!strcmp(argv[i], "--calib") && i + 1 < argc) calib = argv[++i];
        else if (!strcmp(argv[i], "--token") && i + 1 < argc) { o.token = argv[++i]; if (!*o.token) return fail("--token is empty"); }
        else if (!strcmp(argv[i], "--insecure")) o.insecure = 1;
        else if (!strcmp(argv[i], "--fusion") && i + 1 < argc) {
            i++;
            if (!strcmp(argv[i], "area")) o.fast = 0; else if (!strcmp(argv[i], "fast")) o.fast = 1;
            else return fail("--fusion is area (the default: each sensor pixel shared by overlap) or fast (the nearest sensor pixel), not '%s'", argv[i]);
        }
        else if (!strcmp(argv[i], "--allow-origin") && i + 1 < argc) {
            const char *or = argv[++i], *rest = !strncmp(or, "http://", 7) ? or + 7 : !strncmp(or, "https://", 8) ? or + 8 : NULL;
            if (!rest || !*rest || strpbrk(rest, "/?# ") || strlen(or) > 200)
                return fail("--allow-origin is a page's origin, scheme and host with any port and no path, such as http://studio.example:3000, not '%s'", or);
            if (o.n_origins == SERVE_MAX_ALLOW) return fail("--allow-origin: at most %d", SERVE_MAX_ALLOW);
            o.allow_origin[o.n_origins++] = or;
        } else if (!strcmp(argv[i], "--allow-host") && i + 1 < argc) {
            const char *h = argv[++i];
            if (!*h || strpbrk(h, ":/?# ") || strlen(h) > 200) return fail("--allow-host is a name the device is reached by, without a port, such as probe.local, not '%s'", h);
            if (o.n_hosts == SERVE_MAX_ALLOW) return fail("--allow-host: at most %d", SERVE_MAX_ALLOW);
            o.allow_host[o.n_hosts++] = h;
        }
        else if (!strcmp(argv[i], "--method") && i + 1 < argc) bad = cfg_set(&o.cfg, "method", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "-n") && i + 1 < argc) bad = cfg_set(&o.cfg, "n", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--fps") && i + 1 < argc) bad = cfg_set(&o.cfg, "fps", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--tolerance") && i + 1 < argc) bad = cfg_set(&o.cfg, "tolerance", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--max") && i + 1 < argc) bad = cfg_set(&o.cfg, "max", argv[++i], why, sizeof why);
        else if (!strcmp(argv[i], "--probe") && i + 1 < argc) {
            unsigned w, h;
            char extra;
            if (sscanf(argv[++i], "%ux%u%c", &w, &h, &extra) != 2 || w < 8 || h < 2 || w > 720 || (size_t)w * h > EP_MAX_PROBE_PX)
                return fail("--probe wants WxH, 8 to 720 wide and at most %d pixels, not '%s'", EP_MAX_PROBE_PX, argv[i]);
            o.pw = w; o.ph = h;
        } else if (!strcmp(argv[i], "--sensor") && i + 1 < argc) {
            unsigned w, h;
            char extra;
            if (sscanf(argv[++i], "%ux%u%c", &w, &h, &extra) != 2 || w < 32 || w > 1280 || h * 4 != w * 3)
                return fail("--sensor wants the simulated sensor as WxH, 4:3, 32 to 1280 wide (320x240), not '%s'", argv[i]);
            sensor_w = w; sensor_h = h;
        } else return fail("serve: unknown option '%s'\nusage: envprobe %s", argv[i], serve_usage);
        if (bad) return fail("%s", bad);
    }
    if (serve_check(&o)) return 1; /* before the camera: a mistake is told at once */
    r = open_camera(&k, camera, calib, sensor_w, sensor_h, &cam, what, sizeof what);
    if (!r) {
        o.what = what;
        r = serve_run(&o, cam);
    }
    if (cam) cam->close(cam);
    free(k.map);
    return r;
}
