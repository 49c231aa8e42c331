/* boxqp.c: a small exact box-constrained QP solver (hand-written; copied as is). See boxqp.h. */
#include "boxqp.h"

#include <math.h>

#ifndef BOXQP_SQRT
#define BOXQP_SQRT sqrt
#endif
#ifndef BOXQP_TOL
#define BOXQP_TOL 1e-11 /* multipliers above -TOL * scale count as non-negative */
#endif

typedef boxqp_real boxqp_mat[BOXQP_NMAX][BOXQP_NMAX];

/* H[i][j] from the lower triangle */
static boxqp_real hij(int n, const boxqp_real *H, int i, int j) {
    return i >= j ? H[i * n + j] : H[j * n + i];
}

/* Cholesky L L' of H restricted to the m indices in F (ascending). 0, or -1 if not SPD. */
static int chol_free(int n, const boxqp_real *H, const int *F, int m, boxqp_mat L) {
    int a, b, k;
    for (a = 0; a < m; a++) {
        for (b = 0; b <= a; b++) {
            boxqp_real s = H[F[a] * n + F[b]];
            for (k = 0; k < b; k++) s -= L[a][k] * L[b][k];
            if (a == b) {
                if (!(s > 0)) return -1; /* also catches NaN */
                L[a][a] = BOXQP_SQRT(s);
            } else {
                L[a][b] = s / L[b][b];
            }
        }
    }
    return 0;
}

/* y := (L L')^-1 y, in place */
static void chol_solve(int m, boxqp_mat L, boxqp_real *y) {
    int a, k;
    for (a = 0; a < m; a++) {
        for (k = 0; k < a; k++) y[a] -= L[a][k] * y[k];
        y[a] /= L[a][a];
    }
    for (a = m - 1; a >= 0; a--) {
        for (k = a + 1; k < m; k++) y[a] -= L[k][a] * y[k];
        y[a] /= L[a][a];
    }
}

static int free_set(int n, const signed char *act, int *F) {
    int i, m = 0;
    for (i = 0; i < n; i++)
        if (act[i] == BOXQP_FREE) F[m++] = i;
    return m;
}

int boxqp_solve(int n, const boxqp_real *H, const boxqp_real *f, const boxqp_real *lb,
                const boxqp_real *ub, int max_iter, boxqp_real *x, signed char *act) {
    return boxqp_solve_f(n, H, f, lb, ub, max_iter, x, act, 0);
}

int boxqp_solve_f(int n, const boxqp_real *H, const boxqp_real *f, const boxqp_real *lb,
                  const boxqp_real *ub, int max_iter, boxqp_real *x, signed char *act,
                  boxqp_factor *fac) {
    boxqp_mat own;
    boxqp_real(*L)[BOXQP_NMAX] = fac ? fac->L : own;
    boxqp_real hi[BOXQP_NMAX], z[BOXQP_NMAX], tol, scale = 1;
    int F[BOXQP_NMAX], it, i, j, a, m;
    if (fac) fac->m = -1;
    if (n < 1 || n > BOXQP_NMAX) return BOXQP_BAD_SIZE;
    for (i = 0; i < n; i++) {
        boxqp_real lo = lb[i], xi = x[i];
        hi[i] = ub[i] >= lo ? ub[i] : lo;
        if (hi[i] == lo) {
            act[i] = BOXQP_FIXED;
            x[i] = lo;
        } else if (act[i] == BOXQP_LOWER && lo - lo == 0) { /* a finite bound only */
            x[i] = lo;
        } else if (act[i] == BOXQP_UPPER && hi[i] - hi[i] == 0) {
            x[i] = hi[i];
        } else {
            act[i] = BOXQP_FREE;
            if (!(xi >= lo)) xi = lo; /* NaN too */
            if (xi > hi[i]) xi = hi[i];
            x[i] = xi;
        }
        if (fabs(f[i]) > scale) scale = fabs(f[i]);
    }
    tol = BOXQP_TOL * scale;
    for (it = 1; it <= max_iter; it++) {
        boxqp_real worst = tol;
        m = free_set(n, act, F);
        if (m > 0) {
            boxqp_real alpha = 1;
            int block = -1;
            signed char side = BOXQP_FREE;
            if (chol_free(n, H, F, m, L) != 0) return BOXQP_NOT_SPD;
            for (a = 0; a < m; a++) { /* z_F = -(H_FF)^-1 (f_F + H_FA x_A) */
                boxqp_real s = f[F[a]];
                for (j = 0; j < n; j++)
                    if (act[j] != BOXQP_FREE) s += hij(n, H, F[a], j) * x[j];
                z[a] = -s;
            }
            chol_solve(m, L, z);
            for (a = 0; a < m; a++) { /* the longest feasible step towards z */
                i = F[a];
                if (z[a] < lb[i] || z[a] > hi[i]) {
                    int low = z[a] < lb[i];
                    boxqp_real t = ((low ? lb[i] : hi[i]) - x[i]) / (z[a] - x[i]);
                    if (t < 0) t = 0;
                    if (t < alpha) {
                        alpha = t;
                        block = i;
                        side = low ? BOXQP_LOWER : BOXQP_UPPER;
                    }
                }
            }
            for (a = 0; a < m; a++) {
                i = F[a];
                x[i] = block < 0 ? z[a] : x[i] + alpha * (z[a] - x[i]);
                if (x[i] < lb[i]) x[i] = lb[i];
                if (x[i] > hi[i]) x[i] = hi[i];
            }
            if (block >= 0) {
                x[block] = side == BOXQP_LOWER ? lb[block] : hi[block];
                act[block] = side;
                continue;
            }
        }
        /* minimum on this face: release the bound whose multiplier is most negative */
        j = -1;
        for (i = 0; i < n; i++) {
            boxqp_real g, v;
            int k;
            if (act[i] != BOXQP_LOWER && act[i] != BOXQP_UPPER) continue;
            g = f[i];
            for (k = 0; k < n; k++) g += hij(n, H, i, k) * x[k];
            v = act[i] == BOXQP_LOWER ? -g : g;
            if (v > worst) {
                worst = v;
                j = i;
            }
        }
        if (j < 0) { /* L is the factor at this free set (none needed if m = 0) */
            if (fac) {
                for (a = 0; a < m; a++) fac->F[a] = F[a];
                fac->m = m;
            }
            return it;
        }
        act[j] = BOXQP_FREE;
    }
    return BOXQP_MAXITER;
}

int boxqp_rate(int n, const boxqp_real *H, const signed char *act, const boxqp_real *r,
               const boxqp_real *dlb, const boxqp_real *dub, boxqp_real *y) {
    return boxqp_rate_f(n, H, act, r, dlb, dub, y, 0);
}

static int same_free_set(const boxqp_factor *fac, const int *F, int m) {
    int a;
    if (!fac || fac->m != m) return 0;
    for (a = 0; a < m; a++)
        if (fac->F[a] != F[a]) return 0;
    return 1;
}

int boxqp_rate_f(int n, const boxqp_real *H, const signed char *act, const boxqp_real *r,
                 const boxqp_real *dlb, const boxqp_real *dub, boxqp_real *y,
                 const boxqp_factor *fac) {
    boxqp_mat own;
    boxqp_real(*L)[BOXQP_NMAX] = own;
    boxqp_real z[BOXQP_NMAX];
    int F[BOXQP_NMAX], i, j, a, m;
    if (n < 1 || n > BOXQP_NMAX) return BOXQP_BAD_SIZE;
    for (i = 0; i < n; i++)
        y[i] = act[i] == BOXQP_UPPER ? dub[i] : (act[i] == BOXQP_FREE ? 0 : dlb[i]);
    m = free_set(n, act, F);
    if (m == 0) return 0;
    if (same_free_set(fac, F, m))
        L = (boxqp_real(*)[BOXQP_NMAX])fac->L; /* factored by boxqp_solve_f: the same H_FF */
    else if (chol_free(n, H, F, m, L) != 0) {
        for (i = 0; i < n; i++) y[i] = 0;
        return BOXQP_NOT_SPD;
    }
    for (a = 0; a < m; a++) {
        boxqp_real s = r[F[a]];
        for (j = 0; j < n; j++)
            if (act[j] != BOXQP_FREE) s += hij(n, H, F[a], j) * y[j];
        z[a] = -s;
    }
    chol_solve(m, L, z);
    for (a = 0; a < m; a++) y[F[a]] = z[a];
    return 0;
}
