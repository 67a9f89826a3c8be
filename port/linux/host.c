/* SPDX-License-Identifier: MIT */
/* What the host's code shares: see host.h. */
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include "host.h"

int fail(const char *fmt, ...)
{
    va_list ap;
    fprintf(stderr, "envprobe: ");
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
    return 1;
}

/* Reads a whole file; NULL with errno set on failure: a directory is EISDIR, more than
 * SLURP_MAX bytes (a device such as /dev/zero) EFBIG. A FIFO is opened without waiting for a
 * writer, then read as usual (one without a writer reads as empty). */
#define SLURP_MAX ((size_t)64 << 20) /* above the largest input: a 4096x2048 RGB16 frame, 50 MB */
uint8_t *slurp(const char *path, size_t *len)
{
    struct stat st;
    int fd = open(path, O_RDONLY | O_NONBLOCK), flags;
    FILE *f;
    uint8_t *buf = NULL;
    size_t cap = 0, n = 0;
    if (fd < 0) return NULL;
    if (fstat(fd, &st)) { int e = errno; close(fd); errno = e; return NULL; }
    if (S_ISDIR(st.st_mode)) { close(fd); errno = EISDIR; return NULL; }
    if ((flags = fcntl(fd, F_GETFL)) < 0 || fcntl(fd, F_SETFL, flags & ~O_NONBLOCK) || !(f = fdopen(fd, "rb"))) { int e = errno; close(fd); errno = e; return NULL; }
    for (;;) {
        size_t got;
        if (n > SLURP_MAX) { free(buf); fclose(f); errno = EFBIG; return NULL; }
        if (n == cap) {
            uint8_t *nb = realloc(buf, cap = cap ? cap * 2 : 1 << 16);
            if (!nb) { free(buf); fclose(f); errno = ENOMEM; return NULL; }
            buf = nb;
        }
        got = fread(buf + n, 1, cap - n, f);
        n += got;
        if (got == 0) break;
    }
    if (ferror(f)) { free(buf); fclose(f); errno = EIO; return NULL; }
    fclose(f);
    *len = n;
    return buf;
}

int parse_count(const char *s, long lo, long hi, long *out)
{
    char *end;
    long v;
    errno = 0;
    v = strtol(s, &end, 10);
    if (errno || end == s || *end || v < lo || v > hi) return 0;
    *out = v;
    return 1;
}

int parse_real(const char *s, double lo, double hi, double *out)
{
    char *end;
    double v;
    errno = 0;
    v = strtod(s, &end);
    if (end == s || *end || !(v >= lo && v <= hi)) return 0; /* NaN fails the comparison */
    *out = v;
    return 1;
}

int times_parse(const char *text, size_t len, double *t, unsigned *n, char *why, size_t cap)
{
    size_t i = 0;
    *n = 0;
    for (;;) {
        char num[64], *end;
        size_t a;
        double v;
        while (i < len && (text[i] == ' ' || text[i] == ',' || text[i] == '\n' || text[i] == '\t' || text[i] == '\r')) i++;
        if (i == len) break;
        for (a = i; i < len && !strchr(" ,\n\t\r", text[i]) && text[i]; i++) {} /* one token, copied: strtod needs a NUL */
        if (i < len && !text[i]) return snprintf(why, cap, "--times: a NUL byte in the times"), 1;
        if (i - a >= sizeof num) return snprintf(why, cap, "--times: a value over 63 bytes at '%.20s'", text + a), 1;
        memcpy(num, text + a, i - a);
        num[i - a] = 0;
        v = strtod(num, &end);
        if (end == num || *end || !(v > 0) || v > 4000) return snprintf(why, cap, "--times wants positive seconds up to 4000, comma-separated or in a file, not '%s'", num), 1;
        if (*n == EP_MAX_FRAMES) return snprintf(why, cap, "--times: at most %d exposures", EP_MAX_FRAMES), 1;
        t[(*n)++] = v;
    }
    if (!*n) return snprintf(why, cap, "--times holds no exposure times"), 1;
    return 0;
}

int parse_tolerance(const char *s, long *ppm)
{
    char *end;
    double t = strtod(s, &end);
    if (*end == '%') { t /= 100; end++; }
    if (end == s || *end || !(t > 0) || t >= 1) return 0;
    *ppm = (long)(t * 1e6 + 0.5);
    return 1;
}

int parse_size(const char *s, long wmax, long hmax, long *w, long *h)
{
    char buf[64];
    const char *x = strchr(s, 'x');
    size_t n = x ? (size_t)(x - s) : 0;
    if (!x || n >= sizeof buf) return 0;
    memcpy(buf, s, n);
    buf[n] = 0;
    return parse_count(buf, 1, wmax, w) && parse_count(x + 1, 1, hmax, h); /* each bounded before any product */
}

int write_file(const char *path, const void *data, size_t len)
{
    struct stat st;
    char tmp[4096];
    int exists = lstat(path, &st) == 0, direct = exists && !S_ISREG(st.st_mode), e, fd = -1, k; /* a device, pipe or link: written in place */
    mode_t mode = exists && !direct ? (mode_t)(st.st_mode & 07777) : 0666;
    FILE *f;
    if (direct) f = fopen(path, "wb");
    else {
        for (k = 0; k < 100 && fd < 0; k++) { /* a name of its own, created anew (no link followed): nothing else is overwritten */
            if (snprintf(tmp, sizeof tmp, "%s.tmp%ld.%d", path, (long)getpid(), k) >= (int)sizeof tmp) return fail("%s: the path is too long", path);
            if ((fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW, mode)) < 0 && errno != EEXIST) break;
        }
        if (fd < 0) return fail("%s: %s", path, strerror(errno));
        if (exists && fchmod(fd, mode)) {} /* past the umask: the file keeps the mode it had (best effort) */
        if (!(f = fdopen(fd, "wb"))) { e = errno; close(fd); remove(tmp); return fail("%s: %s", path, strerror(e)); }
    }
    if (!f) return fail("%s: %s", path, strerror(errno));
    errno = 0;
    if (fwrite(data, 1, len, f) != len || fflush(f) || ferror(f)) {
        e = errno ? errno : EIO;
        fclose(f);
        if (!direct) remove(tmp);
        return fail("%s: %s", path, strerror(e));
    }
    if (fclose(f)) { e = errno; if (!direct) remove(tmp); return fail("%s: %s", path, strerror(e)); }
    /* the file it replaces stays whole until the new one is: a full disk loses nothing */
    if (!direct && rename(tmp, path)) { e = errno; remove(tmp); return fail("%s: %s", path, strerror(e)); }
    return 0;
}

int write_hdr(const char *path, const ep_image *im)
{
    ep_buf sink;
    ep_err e;
    int r;
    sink.cap = (size_t)im->w * im->h * 4 + 4096 + (size_t)im->h * 8;
    sink.buf = malloc(sink.cap);
    sink.len = 0;
    if (!sink.buf) return fail("out of memory");
    e = ep_hdr_write(im, ep_buf_write, &sink);
    r = e != EP_OK ? fail("%s: writing: %s", path, ep_strerror(e)) : write_file(path, sink.buf, sink.len);
    free(sink.buf);
    return r;
}

/* Loads a Radiance file into a freshly allocated image; prints why on failure. */
int load_hdr(const char *path, ep_image *im)
{
    size_t len;
    uint8_t *buf = slurp(path, &len);
    ep_hdr_info info;
    ep_err e;
    if (!buf) return fail("%s: %s", path, strerror(errno));
    e = ep_hdr_peek(buf, len, &info);
    if (e == EP_OK) {
        im->cap_px = (size_t)info.w * info.h;
        im->px = malloc(im->cap_px * 3 * sizeof *im->px);
        if (!im->px) { free(buf); return fail("%s: %s", path, "out of memory"); }
        e = ep_hdr_read(buf, len, im, &info);
    }
    free(buf);
    if (e != EP_OK) {
        fprintf(stderr, "envprobe: %s: %s (%s, at byte %zu)\n", path, info.why ? info.why : ep_strerror(e), ep_strerror(e), info.error_offset);
        return 1;
    }
    return 0;
}

