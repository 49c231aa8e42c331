/* tvude_cosim.c: the co-simulation's closed loop in C (hand-written; host/sim/cosim_loop.py builds
 * and calls it). The same calls in the same order as the Python loop of host/sim/cosim.py, so the
 * two give the same bits: at each control step k
 *
 *   the plant events due at step k (fmi2SetReal/Integer/Boolean on the plant's inputs);
 *   fmi2GetReal of every logged plant signal into the log's row k;
 *   tvude_step(ctx, q_meas, qd_meas, setpoints k) -> tau row k, its status word, its
 *   diagnostics copied into the controller log's row k;
 *   fmi2SetReal(tau), fmi2DoStep(t, T); t += T.
 *
 * The plant is the FMU instance the caller instantiated (its fmi2 functions by pointer, from
 * the FMU's own shared library); the controller is the generated core's tvude_step, by
 * pointer. No allocation: every array is the caller's, the loop's state is on the stack. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "fmi2Functions.h"

typedef uint32_t (*tvude_step_fn)(void *ctx, const double *q, const double *qd,
                                  const double *q_des, const double *qd_des,
                                  const double *qdd_des, double *tau);

enum { EV_REAL = 0, EV_INTEGER = 1, EV_BOOLEAN = 2 };

/* what went wrong, for the caller's message (0: nothing) */
enum { FAIL_NONE = 0, FAIL_GET = 1, FAIL_STEP = 2, FAIL_EVENT = 3 };

typedef struct {
    /* the plant: an instantiated, initialised FMU */
    fmi2Component comp;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2DoStepTYPE *do_step;
    const fmi2ValueReference *vr_log; /* the plant signals logged each step */
    const fmi2ValueReference *vr_tau; /* its torque inputs, n of them */
    int32_t n_log;
    /* the controller */
    int32_t n;
    tvude_step_fn step;
    void *ctx;
    const double *diag;
    int32_t n_diag;
    /* where q_meas and qd_meas sit in a plant log row */
    int32_t off_q, off_qd;
    double period;
    /* setpoints, K x n, row-major */
    const double *sp_q, *sp_qd, *sp_qdd;
    /* the logs: K x n_log, K x n_diag, K x n, K */
    double *plant_log, *ctl_log, *tau_log;
    uint32_t *status;
    /* events, by step (non-decreasing): event e sets ev_count[e] values of kind ev_kind[e]
     * from ev_first[e] on in ev_vr and ev_value (integers and booleans given as doubles) */
    int32_t n_events;
    const int32_t *ev_step, *ev_kind, *ev_first, *ev_count;
    const fmi2ValueReference *ev_vr;
    const double *ev_value;
} tvude_cosim;

/* the layout check of the ctypes twin */
uint32_t tvude_cosim_size(void) { return (uint32_t)sizeof(tvude_cosim); }

#define EV_MAX_VALUES 64

static fmi2Status apply_event(const tvude_cosim *s, int32_t e) {
    const int32_t first = s->ev_first[e], count = s->ev_count[e];
    fmi2Integer ints[EV_MAX_VALUES];
    int32_t i;
    if (s->ev_kind[e] == EV_REAL)
        return s->set_real(s->comp, s->ev_vr + first, (size_t)count, s->ev_value + first);
    if (count > EV_MAX_VALUES) return fmi2Error;
    for (i = 0; i < count; ++i) {
        const double v = s->ev_value[first + i];
        ints[i] = s->ev_kind[e] == EV_BOOLEAN ? (v != 0 ? fmi2True : fmi2False)
                                              : (fmi2Integer)v;
    }
    if (s->ev_kind[e] == EV_INTEGER)
        return s->set_integer(s->comp, s->ev_vr + first, (size_t)count, ints);
    return s->set_boolean(s->comp, s->ev_vr + first, (size_t)count, ints);
}

/* Steps k0 .. k1-1. `time` is the plant's time at k0 and comes back advanced; `next_event`
 * the first event not yet applied, likewise. Returns FAIL_NONE, or what failed at step
 * *where (the plant's time then is in *time). */
int32_t tvude_cosim_run(const tvude_cosim *s, int32_t k0, int32_t k1, double *time,
                        int32_t *next_event, int32_t *where) {
    const size_t n = (size_t)s->n, nl = (size_t)s->n_log, nd = (size_t)s->n_diag;
    double t = *time;
    int32_t e = *next_event, k;
    int32_t fail = FAIL_NONE;
    for (k = k0; k < k1; ++k) {
        double *row = s->plant_log + (size_t)k * nl;
        double *tau = s->tau_log + (size_t)k * n;
        const size_t sp = (size_t)k * n;
        for (; e < s->n_events && s->ev_step[e] <= k; ++e) {
            if (apply_event(s, e) != fmi2OK) {
                fail = FAIL_EVENT;
                break;
            }
        }
        if (fail) break;
        if (s->get_real(s->comp, s->vr_log, nl, row) != fmi2OK) {
            fail = FAIL_GET;
            break;
        }
        s->status[k] = s->step(s->ctx, row + s->off_q, row + s->off_qd, s->sp_q + sp,
                               s->sp_qd + sp, s->sp_qdd + sp, tau);
        memcpy(s->ctl_log + (size_t)k * nd, s->diag, nd * sizeof(double));
        if (s->set_real(s->comp, s->vr_tau, n, tau) != fmi2OK ||
            s->do_step(s->comp, t, s->period, fmi2True) != fmi2OK) {
            fail = FAIL_STEP;
            break;
        }
        t += s->period;
    }
    *time = t;
    *next_event = e;
    *where = k;
    return fail;
}

/* For tools/bench_cosim.py, to split the loop's time: `count` plant steps alone (what 0;
 * with `set_real` given, each step first sets row k of tau_log on the torque inputs, as the
 * loop does: a recorded run replayed; else the torque input as it stands) or controller steps
 * alone (what 1, measured = desired at the first setpoint, the torque into tau_log). */
void tvude_cosim_repeat(const tvude_cosim *s, int32_t what, int32_t count) {
    double t = 0;
    int32_t k;
    for (k = 0; k < count; ++k) {
        if (what == 0) {
            if (s->set_real)
                (void)s->set_real(s->comp, s->vr_tau, (size_t)s->n, s->tau_log + (size_t)k * s->n);
            (void)s->do_step(s->comp, t, s->period, fmi2True);
            t += s->period;
        } else {
            (void)s->step(s->ctx, s->sp_q, s->sp_qd, s->sp_q, s->sp_qd, s->sp_qdd, s->tau_log);
        }
    }
}
