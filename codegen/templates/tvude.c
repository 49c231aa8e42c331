/* tvude.c: the stable C API around the generated core (hand-written; see tvude.h). */
#include "tvude.h"

#include <math.h>
#include <string.h>

#ifdef __FAST_MATH__
#error "the core's NaN/Inf guards need IEEE arithmetic: do not build it with -ffast-math"
#endif

/* the parameter struct is read as a flat vector by the generated functions */
typedef char tvude_params_are_flat[
    (sizeof(tvude_params) == TVUDE_NP * sizeof(tvude_real)) ? 1 : -1];

/* v - v is 0 for a finite v and NaN for NaN or ±Inf, and NaN survives a sum: one
 * subtraction and one addition per value instead of a classification each (two sums, so
 * that the additions do not wait on each other). */
static tvude_real nonfinite_sum(const tvude_real *v, int32_t n, tvude_real acc) {
    tvude_real acc2 = 0;
    int32_t i;
    for (i = 0; i + 1 < n; i += 2) {
        acc += v[i] - v[i];
        acc2 += v[i + 1] - v[i + 1];
    }
    if (i < n) acc += v[i] - v[i];
    return acc + acc2;
}

static int32_t all_finite(const tvude_real *v, int32_t n) {
    return nonfinite_sum(v, n, 0) == 0;
}

static tvude_real clip(tvude_real v, tvude_real lim) {
    return v > lim ? lim : (v < -lim ? -lim : v);
}

/* index of the first invalid value, or -1 */
static int32_t first_invalid(const tvude_params *p) {
    const tvude_real *v = (const tvude_real *)p;
    int32_t i;
    for (i = 0; i < TVUDE_NP; ++i) {
        const int32_t check = tvude_param_check[i];
        if (!isfinite(v[i])) return i;
        if (check == TVUDE_CHECK_POS && !(v[i] > 0)) return i;
        if (check == TVUDE_CHECK_NONNEG && v[i] < 0) return i;
        if (check == TVUDE_CHECK_FLAG && v[i] != 0 && v[i] != 1) return i;
    }
    for (i = 0; i < TVUDE_N; ++i) {
        if (p->kappa_max[i] < p->kappa[i]) return TVUDE_P_KAPPA_MAX + i;
    }
    return -1;
}

void tvude_reset(tvude_ctx *c) {
    memset(c->x, 0, sizeof c->x);
    c->cur = 0;
    memset(c->diag, 0, sizeof c->diag);
    c->status = 0;
    c->steps = 0;
    c->have_good = 0;
}

void tvude_init(tvude_ctx *c) {
    memset(c, 0, sizeof *c);
    c->params = tvude_default_params;
    tvude_gen_derive((const tvude_real *)&c->params, c->derived);
    c->mode = TVUDE_MODE_TVUDE;
    tvude_reset(c);
}

int32_t tvude_set_params(tvude_ctx *c, const tvude_params *p) {
    const int32_t bad = first_invalid(p);
    tvude_real derived[TVUDE_ND];
    int32_t i;
    if (bad >= 0) {
        c->status |= TVUDE_BAD_PARAMS;
        return -(1 + bad);
    }
    tvude_gen_derive((const tvude_real *)p, derived);
    if (!all_finite(derived, TVUDE_ND)) { /* e.g. T/k or lam*T overflowed */
        for (i = 0; i < TVUDE_ND && isfinite(derived[i]); ++i) {
        }
        c->status |= TVUDE_BAD_PARAMS;
        return -(1 + tvude_derived_from[i]);
    }
    if (p->T != c->params.T || memcmp(p->k, c->params.k, sizeof p->k) != 0) {
        c->x[c->cur][TVUDE_X_STARTED] = 0; /* new filter coefficients: restart the estimator */
    }
    c->params = *p;
    memcpy(c->derived, derived, sizeof derived);
    return 0;
}

int32_t tvude_set_mode(tvude_ctx *c, int32_t mode) {
    if (mode != TVUDE_MODE_TVUDE && mode != TVUDE_MODE_UDE && mode != TVUDE_MODE_PD) return -1;
    if (mode != c->mode) c->x[c->cur][TVUDE_X_STARTED] = 0;
    c->mode = mode;
    return 0;
}

static void safe_output(tvude_ctx *c, const tvude_real *q, const tvude_real *qd,
                        tvude_real *tau) {
    tvude_real g[TVUDE_N];
    tvude_real *const qs = c->scratch, *const qds = c->scratch + TVUDE_N;
    int32_t i;
    for (i = 0; i < TVUDE_N; ++i) {
        qs[i] = isfinite(q[i]) ? q[i] : c->q_good[i];
        qds[i] = isfinite(qd[i]) ? qd[i] : 0;
    }
    tvude_gen_gravity(qs, g);
    for (i = 0; i < TVUDE_N; ++i) {
        const tvude_real t = g[i] - c->params.kd[i] * qds[i];
        tau[i] = isfinite(t) ? clip(t, c->params.tau_max[i]) : 0;
    }
    memset(c->diag, 0, sizeof c->diag);
    c->status |= TVUDE_SAFE;
}

uint32_t tvude_step(tvude_ctx *c, const tvude_real *q, const tvude_real *qd,
                    const tvude_real *q_des, const tvude_real *qd_des,
                    const tvude_real *qdd_des, tvude_real *tau) {
    const tvude_real *p = (const tvude_real *)&c->params;
    const tvude_real *x = c->x[c->cur];
    tvude_real *x_next = c->x[1 - c->cur];
    tvude_real acc;
    uint32_t saturated = 0;
    int32_t i;
    c->steps++;
    /* one pass over the five inputs: independent sums, a fixed trip count; the even and
     * odd entries in sums of their own (two lanes where the target has them) */
    {
        tvude_real aq0 = 0, aq1 = 0, ar0 = 0, ar1 = 0;
        for (i = 0; i + 1 < TVUDE_N; i += 2) {
            aq0 += q[i] - q[i];
            aq1 += q[i + 1] - q[i + 1];
            ar0 += ((qd[i] - qd[i]) + (q_des[i] - q_des[i]))
                 + ((qd_des[i] - qd_des[i]) + (qdd_des[i] - qdd_des[i]));
            ar1 += ((qd[i + 1] - qd[i + 1]) + (q_des[i + 1] - q_des[i + 1]))
                 + ((qd_des[i + 1] - qd_des[i + 1]) + (qdd_des[i + 1] - qdd_des[i + 1]));
        }
        if (i < TVUDE_N) {
            aq0 += q[i] - q[i];
            ar0 += ((qd[i] - qd[i]) + (q_des[i] - q_des[i]))
                 + ((qd_des[i] - qd_des[i]) + (qdd_des[i] - qdd_des[i]));
        }
        aq0 += aq1;
        if (aq0 == 0) {
            memcpy(c->q_good, q, sizeof c->q_good);
            c->have_good = 1;
        }
        acc = aq0 + (ar0 + ar1);
    }
    if (acc != 0 || !c->have_good) c->status |= TVUDE_BAD_INPUT;
    if (c->status & (TVUDE_SAFE | TVUDE_BAD_INPUT)) {
        safe_output(c, q, qd, tau);
        return c->status;
    }
    {
        /* the steady loop's steps carry no start-up branch: the first sample after a
         * (re)start has its own */
        const int first = x[TVUDE_X_STARTED] == 0;
        void (*step)(const tvude_real *, const tvude_real *, const tvude_real *,
                     const tvude_real *, const tvude_real *, const tvude_real *,
                     const tvude_real *, const tvude_real *, tvude_real *, tvude_real *,
                     tvude_real *);
        switch (c->mode) {
        case TVUDE_MODE_UDE:
            step = first ? tvude_gen_ude_step_first : tvude_gen_ude_step;
            break;
        case TVUDE_MODE_PD:
            step = tvude_gen_pd_step;
            break;
        default:
            step = first ? tvude_gen_tvude_step_first : tvude_gen_tvude_step;
            break;
        }
        /* into the context first: tau may be the caller's input array as well */
        step(q, qd, q_des, qd_des, qdd_des, x, p, c->derived, c->scratch, x_next, c->diag);
    }
    /* the torque is checked; a non-finite state would show in the next step's torque */
    if (!all_finite(c->scratch, TVUDE_N)) {
        c->status |= TVUDE_BAD_OUTPUT;
        safe_output(c, q, qd, tau);
        return c->status;
    }
    memcpy(tau, c->scratch, TVUDE_N * sizeof *tau);
    c->cur = 1 - c->cur;
    {   /* the flags are 0 or 1: their sum is 0 only if none is set (no branch a joint) */
        tvude_real any = 0;
        for (i = 0; i < TVUDE_N; ++i) any += c->diag[TVUDE_DIAG_SAT + i];
        if (any != 0) saturated = TVUDE_SATURATED;
    }
    return c->status | saturated;
}

const tvude_real *tvude_diagnostics(const tvude_ctx *c) { return c->diag; }

uint32_t tvude_ctx_size(void) { return (uint32_t)sizeof(tvude_ctx); }
