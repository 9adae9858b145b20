/*
 * nec_solve: the example program of the generated solver.
 *
 * Reads on stdin (blank lines and lines starting with '#' are skipped):
 *   m n
 *   m lines of K (9 numbers, row-major)
 *   m-1 lines of the initial motion (9 numbers of R row-major, then 3 of p)
 *   n lines of 2m pixel coordinates u_1 v_1 ... u_m v_m
 * A view that does not see a point (a missing observation) is written as the
 * token '-' for both its u and its v ("- -"); the point then uses (4.4) on the
 * views that see it (nec_solve_partial).  NaN or inf is bad input, and so is '-'
 * for only one of u, v.  Points seen in fewer than 2 views are left out (not an
 * error) unless no point is seen twice.
 * Prints "STATUS ITERATIONS F_N", then m-1 lines of R (9 numbers) and p (3);
 * when the input had missing observations, then a line
 * "# points used U, left out L, reduced R" (left out: seen fewer than twice, or
 * a singular Grammian).
 * Bad input gives one line on stderr and exit status 2; a solver that did not
 * converge still prints its result and exits 0 (the status says so).
 */
#include "nec_solver.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static long line_no = 0;

static void die(const char *msg)
{
    fprintf(stderr, "nec_solve: error: line %ld: %s\n", line_no, msg);
    exit(2);
}

/* Next non-blank, non-comment line (malloc'd), or NULL at end of input. */
static char *next_line(void)
{
    for (;;) {
        size_t cap = 256, len = 0;
        char *buf = (char *)malloc(cap);
        int ch, any = 0;
        const char *q;
        if (!buf) die("out of memory");
        while ((ch = getchar()) != EOF) {
            any = 1;
            if (ch == '\n') break;
            if (len + 1 >= cap) {
                char *nb;
                cap *= 2;
                nb = (char *)realloc(buf, cap);
                if (!nb) { free(buf); die("out of memory"); }
                buf = nb;
            }
            buf[len++] = (char)ch;
        }
        buf[len] = '\0';
        if (!any) { free(buf); return NULL; }
        ++line_no;
        for (q = buf; *q == ' ' || *q == '\t' || *q == '\r'; ++q) {}
        if (*q == '\0' || *q == '#') { free(buf); continue; }
        return buf;
    }
}

/* Parse exactly `count` finite numbers from the next line into out; with missing != NULL
 * a token '-' is allowed and sets missing[k] = 1 (out[k] = 0) for that entry. */
static void read_entries(double *out, int *missing, int count, const char *what)
{
    char msg[200], *line = next_line(), *p, *end;
    int got = 0;
    if (!line) {
        snprintf(msg, sizeof(msg), "unexpected end of input, expected %s", what);
        line_no++;
        die(msg);
    }
    p = line;
    for (;;) {
        double v;
        while (*p == ' ' || *p == '\t' || *p == '\r' || *p == ',') ++p;
        if (*p == '\0') break;
        if (missing && *p == '-' && (p[1] == '\0' || p[1] == ' ' || p[1] == '\t' || p[1] == '\r' || p[1] == ',')) {
            if (got < count) { out[got] = 0.0; missing[got] = 1; }
            ++got;
            ++p;
            continue;
        }
        errno = 0;
        v = strtod(p, &end);
        if (end == p) {
            free(line);
            snprintf(msg, sizeof(msg), "%s: not a number", what);
            die(msg);
        }
        if (!isfinite(v)) {
            free(line);
            snprintf(msg, sizeof(msg), "%s: NaN or infinite value", what);
            die(msg);
        }
        if (got < count) out[got] = v;
        ++got;
        p = end;
    }
    free(line);
    if (got != count) {
        snprintf(msg, sizeof(msg), "%s: expected %d numbers, got %d", what, count, got);
        die(msg);
    }
}

static void read_numbers(double *out, int count, const char *what)
{
    read_entries(out, NULL, count, what);
}

int main(void)
{
    double head[2], K[9 * NEC_M], R0[9 * (NEC_M - 1)], p0[3 * (NEC_M - 1)], *uv, row[12];
    char what[64];
    nec_result *res;
    int m, n, i, j, rc, *visible, any_missing = 0, miss[2 * NEC_M];
    char *tail;

    read_numbers(head, 2, "header 'm n'");
    if (head[0] != floor(head[0]) || head[1] != floor(head[1]) || head[1] < 1 || head[1] > 1e8)
        die("header 'm n': m and n must be positive integers");
    m = (int)head[0];
    n = (int)head[1];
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
    uv = (double *)malloc(sizeof(double) * (size_t)2 * NEC_M * (size_t)n);
    visible = (int *)malloc(sizeof(int) * (size_t)NEC_M * (size_t)n);
    res = (nec_result *)malloc(sizeof(nec_result));
    if (!uv || !visible || !res) die("out of memory");
    for (i = 0; i < n; ++i) {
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
    tail = next_line();
    if (tail) {
        free(tail);
        die("more point lines than n");
    }
    if (any_missing) rc = nec_solve_partial(n, K, uv, visible, R0, p0, NULL, res);
    else rc = nec_solve(n, K, uv, R0, p0, NULL, res);
    if (rc < 0) {
        fprintf(stderr, "nec_solve: error: %s\n", res->message[0] ? res->message : nec_status_name(rc));
        free(uv);
        free(visible);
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
    free(uv);
    free(visible);
    free(res);
    return 0;
}
