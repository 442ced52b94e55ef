/*
 * myogen: DSM and LVQ3 prototype-reduction inner loops (the fast path).
 *
 * These functions do exactly what the Python reference loops in
 * myogen/reduction.py do, operation by operation, so the float64 prototypes
 * they produce are bit-identical. That needs IEEE double arithmetic without
 * re-association or fused multiply-add: myogen/kernels.py compiles this file
 * with -O2 -fno-fast-math -ffp-contract=off.
 *
 * Layout: prototypes W (M x D, row-major, updated in place), their class
 * indices wlab (M), samples X (N x D, row-major), their class indices y (N),
 * and the presentation order (n_order sample indices, generated in Python).
 * Squared Euclidean distance, accumulated over features 0..D-1 in order;
 * ties between prototypes go to the lowest index (strict '<').
 * Each function returns the number of presentations that moved a prototype.
 */
#include <math.h>
#include <stdint.h>

static double sqdist(const double *x, const double *w, int64_t D)
{
    double acc = 0.0;
    for (int64_t j = 0; j < D; ++j) {
        double t = x[j] - w[j];
        acc += t * t;
    }
    return acc;
}

/* w += rate * (x - w) */
static void move(double *w, const double *x, int64_t D, double rate)
{
    for (int64_t j = 0; j < D; ++j)
        w[j] = w[j] + rate * (x[j] - w[j]);
}

/* w -= rate * (x - w) */
static void push(double *w, const double *x, int64_t D, double rate)
{
    for (int64_t j = 0; j < D; ++j)
        w[j] = w[j] - rate * (x[j] - w[j]);
}

int64_t myogen_dsm(double *W, const int32_t *wlab, int64_t M, int64_t D,
                   const double *X, const int32_t *y, const int64_t *order,
                   int64_t n_order, double rate)
{
    int64_t moved = 0;
    for (int64_t t = 0; t < n_order; ++t) {
        const double *x = X + order[t] * D;
        const int32_t c = y[order[t]];
        int64_t best = 0, best_c = -1;
        double d_best = sqdist(x, W, D), d_best_c = 0.0;
        if (wlab[0] == c) {
            best_c = 0;
            d_best_c = d_best;
        }
        for (int64_t m = 1; m < M; ++m) {
            double d = sqdist(x, W + m * D, D);
            if (d < d_best) {
                d_best = d;
                best = m;
            }
            if (wlab[m] == c && (best_c < 0 || d < d_best_c)) {
                d_best_c = d;
                best_c = m;
            }
        }
        if (wlab[best] != c) {
            push(W + best * D, x, D, rate);
            if (best_c >= 0)
                move(W + best_c * D, x, D, rate);
            ++moved;
        }
    }
    return moved;
}

int64_t myogen_lvq3(double *W, const int32_t *wlab, int64_t M, int64_t D,
                    const double *X, const int32_t *y, const int64_t *order,
                    int64_t n_order, double rate, double s, double eps_rate)
{
    int64_t moved = 0;
    if (M < 2)
        return 0;
    for (int64_t t = 0; t < n_order; ++t) {
        const double *x = X + order[t] * D;
        const int32_t c = y[order[t]];
        int64_t i = 0, j = -1;
        double di = sqdist(x, W, D), dj = 0.0;
        for (int64_t m = 1; m < M; ++m) {
            double d = sqdist(x, W + m * D, D);
            if (d < di) {
                j = i;
                dj = di;
                i = m;
                di = d;
            } else if (j < 0 || d < dj) {
                j = m;
                dj = d;
            }
        }
        const int ci = wlab[i] == c, cj = wlab[j] == c;
        if (ci && cj) {
            move(W + i * D, x, D, eps_rate);
            move(W + j * D, x, D, eps_rate);
            ++moved;
        } else if (ci != cj) {
            /* window on (not squared) distances: min(di/dj, dj/di) = di/dj > s */
            double ri = sqrt(di), rj = sqrt(dj);
            if (rj > 0.0 && ri / rj > s) {
                if (ci) {
                    move(W + i * D, x, D, rate);
                    push(W + j * D, x, D, rate);
                } else {
                    move(W + j * D, x, D, rate);
                    push(W + i * D, x, D, rate);
                }
                ++moved;
            }
        }
    }
    return moved;
}
