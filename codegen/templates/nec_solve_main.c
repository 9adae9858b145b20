/*
 * nec_solve: the example program of the generated solver.
 *
 * Reads on stdin (blank lines and lines starting with '#' are skipped):
 *   m n
 *   m lines of K (9 numbers, row-major)
 *   m-1 lines of the initial motion (9 numbers of R row-major, then 3 of p)
 *   n lines of 2m pixel coordinates u_1 v_1 ... u_m v_m
 * m and n are integers (decimal digits only, checked against their range before
 * use: m = NEC_M, 1 <= n <= NEC_MAX_POINTS); every other entry is a finite number
 * (strtod syntax, one token; NaN, inf and values that overflow are bad input).
 * A view that does not see a point (a missing observation) is written as the
 * token '-' for both its u and its v ("- -"); the point then uses (4.4) on the
 * views that see it.  '-' for only one of u, v is bad input.  Points seen in
 * fewer than 2 views are left out (not an error) unless no point is seen twice;
 * fewer constraints than the 6m-7 unknowns of the motion is bad input.
 * Prints "STATUS ITERATIONS F_N", then m-1 lines of R (9 numbers) and p (3);
 * when the input had missing observations, then a line
 * "# points used U, left out L, reduced R" (left out: seen fewer than twice, or
 * a singular Grammian).
 * Bad input gives one line on stderr and exit status 2; a solver that did not
 * converge still prints its result and exits 0 (the status says so).
 */
#include "nec_solver.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NEC_MAX_POINTS 100000000L

static long line_no = 0;
/* The buffers live here so that they stay reachable when die() exits (no leak reports). */
static char *line_buf = NULL;
static double *uv = NULL;
static int *visible = NULL;

static void die(const char *msg)
{
    fprintf(stderr, "nec_solve: error: line %ld: %s\n", line_no, msg);
    exit(2);
}

/* Next non-blank, non-comment line (in line_buf), or NULL at end of input. */
static char *next_line(void)
{
    static size_t cap = 0;
    for (;;) {
        size_t len = 0;
        int ch, any = 0;
        const char *q;
        if (!line_buf) {
            cap = 256;
            line_buf = (char *)malloc(cap);
            if (!line_buf) die("out of memory");
        }
        while ((ch = getchar()) != EOF) {
            if (!any) ++line_no;
            any = 1;
            if (ch == '\n') break;
            if (ch == '\0') die("NUL byte in the input");
            if (len + 1 >= cap) {
                char *nb = (char *)realloc(line_buf, cap * 2);
                if (!nb) die("out of memory");
                line_buf = nb;
                cap *= 2;
            }
            line_buf[len++] = (char)ch;
        }
        line_buf[len] = '\0';
        if (!any) return NULL;
        for (q = line_buf; *q == ' ' || *q == '\t' || *q == '\r'; ++q) {}
        if (*q == '\0' || *q == '#') continue;
        return line_buf;
    }
}

static int is_sep(char c)
{
    return c == '\0' || c == ' ' || c == '\t' || c == '\r' || c == ',';
}

static char *next_line_or_die(const char *what)
{
    char msg[200], *line = next_line();
    if (!line) {
        ++line_no;
        snprintf(msg, sizeof(msg), "unexpected end of input, expected %s", what);
        die(msg);
    }
    return line;
}

/* One integer token at *p (decimal digits with an optional sign), checked against
 * [lo, hi] before any conversion to int. */
static int parse_count(char **p, const char *name, long lo, long hi)
{
    char msg[200], *end;
    long v;
    while (**p == ' ' || **p == '\t' || **p == '\r' || **p == ',') ++*p;
    if (**p == '\0') {
        snprintf(msg, sizeof(msg), "header 'm n': %s is missing", name);
        die(msg);
    }
    errno = 0;
    v = strtol(*p, &end, 10);
    if (end == *p || !is_sep(*end)) {
        snprintf(msg, sizeof(msg), "header 'm n': %s must be an integer", name);
        die(msg);
    }
    if (errno == ERANGE || v < lo || v > hi) {
        snprintf(msg, sizeof(msg), "header 'm n': %s must be from %ld to %ld", name, lo, hi);
        die(msg);
    }
    *p = end;
    return (int)v;
}

/* Parse exactly `count` finite numbers from the next line into out; with missing != NULL
 * a token '-' is allowed and sets missing[k] = 1 (out[k] = 0) for that entry. */
static void read_entries(double *out, int *missing, int count, const char *what)
{
    char msg[200], *p = next_line_or_die(what), *end;
    long got = 0;
    for (;;) {
        double v;
        while (*p == ' ' || *p == '\t' || *p == '\r' || *p == ',') ++p;
        if (*p == '\0') break;
        if (missing && *p == '-' && is_sep(p[1])) {
            if (got < count) { out[got] = 0.0; missing[got] = 1; }
            ++got;
            ++p;
            continue;
        }
        errno = 0;
        v = strtod(p, &end);
        if (end == p || !is_sep(*end)) {
            snprintf(msg, sizeof(msg), "%s: entry %ld is not a number", what, got + 1);
            die(msg);
        }
        if (!isfinite(v) || (errno == ERANGE && fabs(v) > 1.0)) {
            snprintf(msg, sizeof(msg), "%s: entry %ld is NaN, infinite or out of range", what, got + 1);
            die(msg);
        }
        if (got < count) out[got] = v;
        ++got;
        p = end;
    }
    if (got != count) {
        snprintf(msg, sizeof(msg), "%s: expected %d numbers, got %ld", what, count, got);
        die(msg);
    }
}

static void read_numbers(double *out, int count, const char *what)
{
    read_entries(out, NULL, count, what);
}

/* uv and visible with room for `need` points (grown as the points are read, so a header
 * with a huge n allocates only what the input holds). */
static void reserve_points(long need, long *cap)
{
    double *nu;
    int *nv;
    long c = *cap;
    if (need <= c) return;
    while (c < need) c = c ? 2 * c : 1024;
    nu = (double *)realloc(uv, sizeof(double) * (size_t)2 * NEC_M * (size_t)c);
    if (!nu) die("out of memory");
    uv = nu;
    nv = (int *)realloc(visible, sizeof(int) * (size_t)NEC_M * (size_t)c);
    if (!nv) die("out of memory");
    visible = nv;
    *cap = c;
}

int main(void)
{
    double K[9 * NEC_M], R0[9 * (NEC_M - 1)], p0[3 * (NEC_M - 1)], row[12];
    char what[64], *p;
    nec_result *res;
    int m, n, i, j, rc, any_missing = 0, miss[2 * NEC_M];
    long cap = 0;

    p = next_line_or_die("header 'm n'");
    m = parse_count(&p, "m", 2, 1000000);
    n = parse_count(&p, "n", 1, NEC_MAX_POINTS);
    while (*p == ' ' || *p == '\t' || *p == '\r' || *p == ',') ++p;
    if (*p != '\0') die("header 'm n': more than two entries");
    if (m != NEC_M) {
        char msg[120];
        snprintf(msg, sizeof(msg), "this solver was generated for m = %d views, the input has m = %d",
                 NEC_M, m);
        die(msg);
    }
    for (j = 0; j < NEC_M; ++j) {
        snprintf(what, sizeof(what), "K of view %d", j + 1);
        read_numbers(K + 9 * j, 9, what);
    }
    for (i = 0; i < NEC_M - 1; ++i) {
        snprintf(what, sizeof(what), "initial motion %d (R then p)", i + 1);
        read_numbers(row, 12, what);
        memcpy(R0 + 9 * i, row, 9 * sizeof(double));
        memcpy(p0 + 3 * i, row + 9, 3 * sizeof(double));
    }
    for (i = 0; i < n; ++i) {
        reserve_points((long)i + 1, &cap);
        snprintf(what, sizeof(what), "point %d", i + 1);
        memset(miss, 0, sizeof(miss));
        read_entries(uv + (size_t)2 * NEC_M * i, miss, 2 * NEC_M, what);
        for (j = 0; j < NEC_M; ++j) {
            if (miss[2 * j] != miss[2 * j + 1]) {
                char msg[120];
                snprintf(msg, sizeof(msg), "point %d, view %d: '-' (missing) must be given for both u and v",
                         i + 1, j + 1);
                die(msg);
            }
            visible[(size_t)NEC_M * i + j] = !miss[2 * j];
            any_missing |= miss[2 * j];
        }
    }
    if (next_line()) die("more point lines than n");
    res = (nec_result *)malloc(sizeof(nec_result));
    if (!res) die("out of memory");
    rc = nec_solve(n, K, uv, any_missing ? visible : NULL, R0, p0, NULL, res);
    if (rc < 0) {
        fprintf(stderr, "nec_solve: error: %s\n", res->message[0] ? res->message : nec_status_name(rc));
        free(res);
        return 2;
    }
    printf("%s %d %.17g\n", nec_status_name(res->status), res->iterations, res->value);
    for (i = 0; i < NEC_M - 1; ++i) {
        for (j = 0; j < 9; ++j) printf("%.17g ", res->R[i][j]);
        printf("%.17g %.17g %.17g\n", res->p[i][0], res->p[i][1], res->p[i][2]);
    }
    if (any_missing)
        printf("# points used %d, left out %d, reduced %d\n", res->points_used, res->points_left_out,
               res->points_reduced);
    free(res);
    free(uv);
    free(visible);
    free(line_buf);
    return 0;
}
