/* tvude_ik.c: the IK step of eq. (2) around the generated terms (hand-written; see tvude_ik.h
 * and codegen/ik.py for the maths). Double precision, static memory, no malloc. */
#include "tvude_ik.h"

#include <math.h>
#include <string.h>

#include "boxqp.h"

#define FN(name) name
#define ZERO ((tvude_real)0)
#define ONE ((tvude_real)1)

/* branch-free (the inputs are checked every step): x - x is 0 for every finite x and NaN for
 * an infinite or NaN one, so a sum of them is 0 exactly when all are finite */
static int finite_all(const tvude_real *v, int m) {
    tvude_real s0 = ZERO, s1 = ZERO;
    int i;
    for (i = 0; i + 1 < m; i += 2) {
        s0 += v[i] - v[i];
        s1 += v[i + 1] - v[i + 1];
    }
    if (i < m) s0 += v[i] - v[i];
    return s0 + s1 == ZERO;
}

static int not_nan(const tvude_real *v, int m) {
    int i, nan = 0;
    for (i = 0; i < m; i++) nan |= v[i] != v[i];
    return !nan;
}

/* sqrt of the smallest Cholesky pivot of the Gram matrix of J (6 x N, column-major): an
 * upper bound of the smallest singular value, small exactly when J loses rank */
static tvude_real sigma_estimate(const tvude_real *J) {
    tvude_real A[TVUDE_IK_GRAM][TVUDE_IK_GRAM], best = 0;
    int a, b, k, m = TVUDE_IK_GRAM;
#pragma GCC unroll 12
    for (a = 0; a < m; a++) {
#pragma GCC unroll 12
        for (b = 0; b <= a; b++) {
            tvude_real s = 0;
#if TVUDE_IK_N >= 6
            for (k = 0; k < TVUDE_IK_N; k++) s += J[6 * k + a] * J[6 * k + b];
#else
            for (k = 0; k < 6; k++) s += J[6 * a + k] * J[6 * b + k];
#endif
            A[a][b] = s;
        }
    }
#pragma GCC unroll 12
    for (a = 0; a < m; a++) {
#pragma GCC unroll 12
        for (b = 0; b <= a; b++) {
            tvude_real s = A[a][b];
#pragma GCC unroll 12
            for (k = 0; k < b; k++) s -= A[a][k] * A[b][k];
            if (a == b) {
                if (!(s > 0)) return 0;
                if (a == 0 || s < best) best = s;
                A[a][a] = FN(sqrt)(s);
            } else {
                A[a][b] = s / A[b][b];
            }
        }
    }
    return FN(sqrt)(best);
}

/* The box QP when every bound is free at the warm start (most steps of a path): the
 * Cholesky factor of the whole H and the solve with it, the very operations of boxqp.c's
 * chol_free and chol_solve at F = 0..N-1, at a size known here (unrolled, no index lists). */
static int chol_all(const tvude_real *H, tvude_real L[TVUDE_IK_N][TVUDE_IK_N]) {
    int a, b, k;
#pragma GCC unroll 12 /* whole: the size is known here (GCC's pragma; C99 lets others ignore it) */
    for (a = 0; a < TVUDE_IK_N; a++) {
#pragma GCC unroll 12
        for (b = 0; b <= a; b++) {
            tvude_real s = H[a * TVUDE_IK_N + b];
#pragma GCC unroll 12
            for (k = 0; k < b; k++) s -= L[a][k] * L[b][k];
            if (a == b) {
                if (!(s > 0)) return -1;
                L[a][a] = FN(sqrt)(s);
            } else {
                L[a][b] = s / L[b][b];
            }
        }
    }
    return 0;
}

static void solve_all(tvude_real L[TVUDE_IK_N][TVUDE_IK_N], tvude_real *y) {
    int a, k;
    for (a = 0; a < TVUDE_IK_N; a++) {
        for (k = 0; k < a; k++) y[a] -= L[a][k] * y[k];
        y[a] /= L[a][a];
    }
    for (a = TVUDE_IK_N - 1; a >= 0; a--) {
        for (k = a + 1; k < TVUDE_IK_N; k++) y[a] -= L[k][a] * y[k];
        y[a] /= L[a][a];
    }
}

/* 1 and x = the unconstrained minimum -H^-1 f when the active set is empty, every box open
 * (lb < ub) and that minimum inside it: then it is the solution, found in boxqp_solve's first
 * iteration by the same operations (a full step, no bound to release), the same bits. 0
 * otherwise, x untouched: boxqp_solve_f takes over from the same warm start. */
static int solve_unconstrained(const tvude_real *H, const tvude_real *f, const tvude_real *lb,
                               const tvude_real *ub, const signed char *act, tvude_real *x,
                               tvude_real L[TVUDE_IK_N][TVUDE_IK_N]) {
    tvude_real z[TVUDE_IK_N];
    int i, open = 1;
    for (i = 0; i < TVUDE_IK_N; i++) open &= act[i] == BOXQP_FREE && lb[i] < ub[i];
#ifdef TVUDE_IK_NO_SHORTCUT /* the tests build without, to compare the two */
    open = 0;
#endif
    if (!open || chol_all(H, L) != 0) return 0;
    for (i = 0; i < TVUDE_IK_N; i++) z[i] = -f[i];
    solve_all(L, z);
    for (i = 0; i < TVUDE_IK_N; i++)
        if (z[i] < lb[i] || z[i] > ub[i]) return 0;
    memcpy(x, z, sizeof z);
    return 1;
}

void tvude_ik_init(tvude_ik_ctx *c, const tvude_real *q0) {
    int i;
    memset(c, 0, sizeof *c);
    memcpy(c->par, tvude_ik_default_par, sizeof c->par);
    memcpy(c->lim, tvude_ik_default_lim, sizeof c->lim);
    for (i = 0; i < TVUDE_IK_N; i++) c->q[i] = q0 ? q0[i] : ZERO;
}

static void hold(tvude_ik_ctx *c, const tvude_real *lb, const tvude_real *ub) {
    int i;
    for (i = 0; i < TVUDE_IK_N; i++) {
        tvude_real x = ZERO;
        if (lb && x < lb[i]) x = lb[i];
        if (ub && x > ub[i]) x = ub[i];
        c->qd_des[i] = (x == x) ? x : ZERO;
        c->qdd_des[i] = ZERO;
        c->act[i] = BOXQP_FREE;
    }
}

/* the parameters and limits are usable (a run checks them once: its steps do not change
 * them) */
static int settings_ok(const tvude_ik_ctx *c) {
    return finite_all(c->par, TVUDE_IK_NPAR) && not_nan(c->lim, 5 * TVUDE_IK_N) &&
           c->par[TVUDE_IK_P_DT] > 0;
}

/* tvude_ik_step, with `settings` = settings_ok(c) */
static uint32_t step(tvude_ik_ctx *c, const tvude_real *pose, const tvude_real *twist,
                     const tvude_real *accel, int settings) {
    enum { N = TVUDE_IK_N };
    const tvude_real *qmin = c->lim, *qmax = c->lim + N, *vmin = c->lim + 2 * N,
                     *vmax = c->lim + 3 * N;
    const tvude_real dt = c->par[TVUDE_IK_P_DT], *amax = c->lim + 4 * N;
    tvude_real H[N * N], f[N], lb[N], ub[N], J[6 * N], r[N], dlb[N], dub[N], x[N], y[N];
    tvude_real Js[6 * N], tool[12]; /* the kinematics at q, for the rate */
    tvude_real aux[TVUDE_IK_NAUX];  /* the rate's terms that do not depend on x */
    tvude_real pv_lo[N], pv_hi[N];    /* the position and velocity bounds alone */
    boxqp_factor fac;                 /* H_FF's factor, from the solve to the rate */
    tvude_real L[N][N];               /* H's factor when no bound is active */
    int open = 0;                     /* solved by solve_unconstrained */
    signed char lo_acc[N], hi_acc[N]; /* 1: bound from the acceleration limit, 2: the other */
    uint32_t status = 0;
    int i, inside = 1, it;
    memcpy(c->q_des, c->q, sizeof c->q);
    if (!settings || !finite_all(c->q, N) || !finite_all(pose, 16) || !finite_all(twist, 6) ||
        !finite_all(accel, 6)) {
        hold(c, 0, 0);
        for (i = 0; i < N; i++)
            if (!(c->q[i] - c->q[i] == 0)) c->q_des[i] = c->q[i] = ZERO;
        c->status = TVUDE_IK_BAD_INPUT;
        return c->status;
    }
    for (i = 0; i < N; i++)
        if (c->q[i] < qmin[i] || c->q[i] > qmax[i]) inside = 0;
    if (!inside) status |= TVUDE_IK_OUTSIDE;
    tvude_ik_gen_ik_step_kin(c->q, pose, twist, c->par, c->lim, H, f, lb, ub, c->err, J, Js,
                             tool, aux);
    memcpy(pv_lo, lb, sizeof lb);
    memcpy(pv_hi, ub, sizeof ub);
    if (c->par[TVUDE_IK_P_MODE] == ONE) { /* baseline: damped pseudo-inverse, then clamp */
        tvude_real inf_lo[N], inf_hi[N];
        for (i = 0; i < N; i++) {
            inf_lo[i] = -INFINITY;
            inf_hi[i] = INFINITY;
            x[i] = ZERO;
            c->act[i] = BOXQP_FREE;
        }
        it = boxqp_solve(N, H, f, inf_lo, inf_hi, 1, x, c->act);
        for (i = 0; i < N; i++) {
            tvude_real xi = x[i], qn;
            if (xi > vmax[i]) { xi = vmax[i]; status |= TVUDE_IK_VEL_LIMIT; }
            if (xi < vmin[i]) { xi = vmin[i]; status |= TVUDE_IK_VEL_LIMIT; }
            qn = c->q[i] + xi * dt; /* clipped to the range, or not further out of it */
            if (qn > qmax[i] && qn > c->q[i]) {
                qn = qmax[i] > c->q[i] ? qmax[i] : c->q[i];
                status |= TVUDE_IK_POS_LIMIT;
            }
            if (qn < qmin[i] && qn < c->q[i]) {
                qn = qmin[i] < c->q[i] ? qmin[i] : c->q[i];
                status |= TVUDE_IK_POS_LIMIT;
            }
            x[i] = (qn - c->q[i]) / dt;
            y[i] = c->steps ? (x[i] - c->qd_des[i]) / dt : ZERO; /* backward difference */
        }
    } else {
        /* the acceleration limit narrows [lb, ub] around the last velocity, with lower
         * priority: where the two do not meet, the position and velocity bounds win */
        for (i = 0; i < N; i++) {
            tvude_real a = amax[i] * dt, xl = c->qd_des[i] - a, xh = c->qd_des[i] + a;
            tvude_real l0 = lb[i], u0 = ub[i];
            lo_acc[i] = hi_acc[i] = 0;
            if (xl > l0) {
                lb[i] = xl < u0 ? xl : u0;
                lo_acc[i] = xl < u0 ? 1 : 2;
            }
            if (xh < u0) {
                ub[i] = xh > l0 ? xh : l0;
                hi_acc[i] = xh > l0 ? 1 : 2;
            }
        }
        memcpy(x, c->qd_des, sizeof x); /* warm start: the last solution and active set */
        open = solve_unconstrained(H, f, lb, ub, c->act, x, L);
        it = open ? 1 : boxqp_solve_f(N, H, f, lb, ub, (int)c->par[TVUDE_IK_P_MAX_ITER], x,
                                      c->act, &fac);
        if (it == BOXQP_MAXITER) status |= TVUDE_IK_MAXITER;
        tvude_ik_gen_ik_step_rate_aux(c->q, x, pose, twist, accel, c->par, c->lim, Js, tool,
                                      aux, r, dlb, dub);
        for (i = 0; i < N; i++) {
            tvude_real d_lo = dlb[i], d_hi = dub[i];
            if (lo_acc[i]) d_lo = lo_acc[i] == 1 ? -amax[i] : d_hi;
            if (hi_acc[i]) d_hi = hi_acc[i] == 1 ? amax[i] : d_lo;
            dlb[i] = d_lo;
            dub[i] = d_hi;
            if (c->act[i] == BOXQP_UPPER)
                status |= hi_acc[i] == 1 ? TVUDE_IK_ACC_LIMIT
                        : ub[i] < vmax[i] ? TVUDE_IK_POS_LIMIT : TVUDE_IK_VEL_LIMIT;
            else if (c->act[i] == BOXQP_LOWER)
                status |= lo_acc[i] == 1 ? TVUDE_IK_ACC_LIMIT
                        : lb[i] > vmin[i] ? TVUDE_IK_POS_LIMIT : TVUDE_IK_VEL_LIMIT;
        }
        if (open) { /* boxqp_rate_f's operations with every joint free */
            for (i = 0; i < N; i++) y[i] = -r[i];
            solve_all(L, y);
        } else if (boxqp_rate_f(N, H, c->act, r, dlb, dub, y, &fac) != 0) {
            status |= TVUDE_IK_BAD_OUTPUT;
        }
        for (i = 0; i < N; i++) { /* q̇ cannot change faster than the acceleration limit */
            if (y[i] > amax[i]) y[i] = amax[i];
            if (y[i] < -amax[i]) y[i] = -amax[i];
        }
    }
    if (it < 0 && it != BOXQP_MAXITER) status |= TVUDE_IK_BAD_OUTPUT;
    if (!finite_all(x, N) || !finite_all(y, N) || !finite_all(c->err, 6))
        status |= TVUDE_IK_BAD_OUTPUT;
    if (status & TVUDE_IK_BAD_OUTPUT) {
        hold(c, lb, ub);
    } else {
        memcpy(c->qd_des, x, sizeof x);
        memcpy(c->qdd_des, y, sizeof y);
    }
    c->sigma = sigma_estimate(J);
    if (c->sigma < c->par[TVUDE_IK_P_SINGULAR]) status |= TVUDE_IK_SINGULAR;
    if (FN(sqrt)(c->err[3] * c->err[3] + c->err[4] * c->err[4] + c->err[5] * c->err[5]) >
            c->par[TVUDE_IK_P_TOL_POS] ||
        FN(sqrt)(c->err[0] * c->err[0] + c->err[1] * c->err[1] + c->err[2] * c->err[2]) >
            c->par[TVUDE_IK_P_TOL_ROT])
        status |= TVUDE_IK_TRACKING;
    for (i = 0; i < N; i++) { /* q_des of the next step: Taylor to second order (QP) */
        tvude_real v = c->qd_des[i], qn;
        if (c->par[TVUDE_IK_P_MODE] != ONE) { /* the mean velocity over the step ... */
            v += c->qdd_des[i] * (dt / 2);
            if (v > pv_hi[i]) v = pv_hi[i]; /* ... within the position and velocity bounds */
            if (v < pv_lo[i]) v = pv_lo[i];
        }
        qn = c->q[i] + v * dt;
        if (inside && qn > qmax[i]) qn = qmax[i]; /* round-off only: the bounds ensure it */
        if (inside && qn < qmin[i]) qn = qmin[i];
        c->q[i] = qn;
    }
    c->iterations = it;
    c->steps++;
    c->status = status;
    return status;
}

uint32_t tvude_ik_step(tvude_ik_ctx *c, const tvude_real *pose, const tvude_real *twist,
                       const tvude_real *accel) {
    return step(c, pose, twist, accel, settings_ok(c));
}

static void store(const tvude_ik_ctx *c, int32_t k, tvude_real *q_des, tvude_real *qd_des,
                  tvude_real *qdd_des, tvude_real *err, tvude_real *sigma) {
    memcpy(q_des + TVUDE_IK_N * k, c->q_des, sizeof c->q_des);
    memcpy(qd_des + TVUDE_IK_N * k, c->qd_des, sizeof c->qd_des);
    memcpy(qdd_des + TVUDE_IK_N * k, c->qdd_des, sizeof c->qdd_des);
    memcpy(err + 6 * k, c->err, sizeof c->err);
    sigma[k] = c->sigma;
}

uint32_t tvude_ik_run(tvude_ik_ctx *c, int32_t steps, const tvude_real *pose,
                      const tvude_real *twist, const tvude_real *accel, tvude_real *q_des,
                      tvude_real *qd_des, tvude_real *qdd_des, tvude_real *err,
                      tvude_real *sigma, uint32_t *status) {
    const int settings = settings_ok(c);
    uint32_t all = 0;
    int32_t k;
    for (k = 0; k < steps; k++) {
        uint32_t s = step(c, pose + 16 * k, twist + 6 * k, accel + 6 * k, settings);
        store(c, k, q_des, qd_des, qdd_des, err, sigma);
        status[k] = s;
        all |= s;
    }
    return all;
}

int32_t tvude_ik_hold(tvude_ik_ctx *c, int32_t steps, const tvude_real *pose,
                      const tvude_real *twist, const tvude_real *accel, tvude_real *q_des,
                      tvude_real *qd_des, tvude_real *qdd_des, tvude_real *err,
                      tvude_real *sigma, uint32_t *status) {
    const int settings = settings_ok(c);
    int32_t k, j;
    for (k = 0; k < steps; k++) {
        tvude_real q[TVUDE_IK_N], qd[TVUDE_IK_N];
        signed char act[TVUDE_IK_N];
        const int started = c->steps > 0; /* the first step differs (mode 1's rate) */
        uint32_t s;
        memcpy(q, c->q, sizeof q);
        memcpy(qd, c->qd_des, sizeof qd);
        memcpy(act, c->act, sizeof act);
        s = step(c, pose, twist, accel, settings);
        store(c, k, q_des, qd_des, qdd_des, err, sigma);
        status[k] = s;
        if (started && !memcmp(q, c->q, sizeof q) && !memcmp(qd, c->qd_des, sizeof qd) &&
            !memcmp(act, c->act, sizeof act)) { /* a fixed point */
            for (j = k + 1; j < steps; j++) {
                store(c, j, q_des, qd_des, qdd_des, err, sigma);
                status[j] = s;
            }
            c->steps += (uint32_t)(steps - 1 - k);
            return k + 1;
        }
    }
    return k;
}

uint32_t tvude_ik_ctx_size(void) { return (uint32_t)sizeof(tvude_ik_ctx); }
