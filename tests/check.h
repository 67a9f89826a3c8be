/* SPDX-License-Identifier: MIT */
/* A minimal test harness that runs the same on the host, under qemu-arm and bare-metal
 * under qemu-system-arm: it needs only printf for integers and strings. */
#ifndef EP_CHECK_H
#define EP_CHECK_H
#include <stdio.h>

static int check_passed, check_failed;
static const char *check_name = "";

/* One named test: CHECK lines inside it count towards one verdict; the first five
 * failures of a test are printed. */
#define TEST(name) for (int check_once_ = (check_begin(name), 1); check_once_; check_once_ = 0, check_end())
static int check_errors;
static void check_begin(const char *name) { check_name = name; check_errors = 0; }
static void check_end(void)
{
    if (check_errors) { check_failed++; printf("FAIL %s\n", check_name); }
    else { check_passed++; printf("ok   %s\n", check_name); }
}

/* long long as text: newlib-nano's printf has no %lld */
static const char *check_ll(long long v, char *buf)
{
    char t[24]; int n = 0, i = 0;
    unsigned long long m = v < 0 ? 0ull - (unsigned long long)v : (unsigned long long)v;
    do { t[n++] = (char)('0' + m % 10); m /= 10; } while (m);
    if (v < 0) buf[i++] = '-';
    while (n) buf[i++] = t[--n];
    buf[i] = 0;
    return buf;
}
static void check_cmp_fail(const char *file, int line, const char *expr, const char *op, long long a, long long b)
{
    char x[24], y[24];
    if (check_errors++ < 5) printf("  %s:%d: %s: %s %s %s\n", file, line, expr, check_ll(a, x), op, check_ll(b, y));
}

#define CHECK(cond) do { if (!(cond)) { if (check_errors++ < 5) printf("  %s:%d: %s\n", __FILE__, __LINE__, #cond); } } while (0)
/* Integer comparisons that print both sides when they fail. */
#define CHECK_EQ(a, b) do { long long a_ = (long long)(a), b_ = (long long)(b); \
    if (a_ != b_) check_cmp_fail(__FILE__, __LINE__, #a " == " #b, "!=", a_, b_); } while (0)
#define CHECK_LE(a, b) do { long long a_ = (long long)(a), b_ = (long long)(b); \
    if (!(a_ <= b_)) check_cmp_fail(__FILE__, __LINE__, #a " <= " #b, ">", a_, b_); } while (0)

/* The closing line that make check sums up; EP_SUITE names the build (unit-host, unit-arm...). */
#ifndef EP_SUITE
#define EP_SUITE NULL
#endif
static int check_summary(const char *suite)
{
    if (EP_SUITE) suite = EP_SUITE;
    printf("%s: %d passed, %d failed\n", suite, check_passed, check_failed);
    return check_failed ? 1 : 0;
}
#endif
