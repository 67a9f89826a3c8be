/* The accuracy targets on real maps (host only): Pharr against the float
 * reference results of DESIGN.md, at 64 and 256 lights. */
#include <stdlib.h>
#include <string.h>
#include <dirent.h>

#include "../envprobe.h"
#include "../port/linux/eval.h"
#include "check.h"

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

int main(int argc, char **argv)
{
    const char *dir = argc > 1 ? argv[1] : "../shared/hdri";
    /* DESIGN.md's float Pharr medians; the target is 1.2 times each */
    static const unsigned counts[2] = {64, 256};
    static const double ref_diffuse[2] = {0.0528, 0.0116};
    double diff[2][64], occ[2][64];
    int nmaps = 0, c;
    DIR *d = opendir(dir);
    struct dirent *de;
    if (!d) {
        printf("  no map directory %s (pass one as the first argument): nothing to measure\n", dir);
        return check_summary("maps");
    }
    printf("  %-16s %8s %10s %10s %10s\n", "map", "lights", "diffuse", "occluded", "power");
    while ((de = readdir(d)) && nmaps < 64) {
        size_t len = strlen(de->d_name);
        char path[1024];
        FILE *f;
        uint8_t *buf;
        long n;
        ep_image im;
        ep_hdr_info info;
        if (len < 5 || strcmp(de->d_name + len - 4, ".hdr")) continue;
        snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
        if (!(f = fopen(path, "rb"))) continue;
        fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
        buf = malloc((size_t)n);
        if (fread(buf, 1, (size_t)n, f) != (size_t)n) n = 0;
        fclose(f);
        if (ep_hdr_peek(buf, (size_t)n, &info) != EP_OK) { free(buf); continue; }
        im.cap_px = (size_t)info.w * info.h;
        im.px = malloc(im.cap_px * 3 * sizeof *im.px);
        TEST(de->d_name) {
            CHECK_EQ(ep_hdr_read(buf, (size_t)n, &im, &info), EP_OK);
            for (c = 0; c < 2; c++) {
                ep_pharr ph;
                ep_lightset ls;
                ev_light *el = malloc(sizeof *el * counts[c]);
                ev_result r;
                size_t words = ep_pharr_work_words(im.w, im.h);
                uint32_t *work = malloc(words * sizeof *work);
                ls.light = malloc(sizeof *ls.light * counts[c]);
                ls.cap = counts[c];
                CHECK_EQ(ep_pharr_build(&ph, &im, work, words), EP_OK);
                CHECK_EQ(ep_pharr_sample(&ph, counts[c], &ls), EP_OK);
                CHECK_EQ(ev_evaluate(&im, el, ev_from_lightset(&ls, el), &r), 0);
                printf("  %-16s %8u %9.3f%% %9.3f%% %+9.4f%%\n", de->d_name, counts[c], 100 * r.diffuse, 100 * r.occluded, 100 * r.power);
                /* equal-power lights carry the luminance power exactly; bound 0.5% */
                CHECK(r.power < 0.005 && r.power > -0.005);
                diff[c][nmaps] = r.diffuse;
                occ[c][nmaps] = r.occluded;
                free(el); free(work); free(ls.light);
            }
        }
        nmaps++;
        free(im.px);
        free(buf);
    }
    closedir(d);
    if (nmaps) {
        for (c = 0; c < 2; c++) {
            char name[96];
            double md = median(diff[c], nmaps), mo = median(occ[c], nmaps);
            snprintf(name, sizeof name, "Pharr %u lights: median diffuse within 1.2x of the float reference", counts[c]);
            TEST(name) {
                printf("  %u maps: median diffuse %.3f%% (reference %.2f%%, bound %.3f%%), median occluded %.3f%%\n",
                       nmaps, 100 * md, 100 * ref_diffuse[c], 120 * ref_diffuse[c], 100 * mo);
                CHECK(md <= 1.2 * ref_diffuse[c]);
            }
        }
    } else {
        printf("  no .hdr maps in %s: nothing to measure\n", dir);
    }
    return check_summary("maps");
}
