/* plant_model.c: the true arm as a co-simulation model (the model file; see model.h).
 *
 * Rigid-body dynamics with stiction. Each joint is either sliding — friction
 * -dir (f_c + f_s e^{-(v/v_s)^2}) - f_v v, with dir its sense of motion over the step — or
 * stuck: held at zero velocity by whatever friction torque that takes, as long as it stays
 * within the breakaway torque f_c + f_s (Karnopp's stick-slip model, exact: a torque below
 * breakaway moves nothing). The rigid-body equations are solved with the stuck joints locked,
 * which gives their holding torques too.
 *
 * The generated terms (M, C qd + g, the wrench's joint torques) depend on the state only, not
 * on the torque or the stuck set: one evaluation per state serves every solve there. The
 * state at a communication point is evaluated once, for the outputs (with the torque of the
 * step done) and for the next step's breakaway checks and first RK4 stage (with the new one).
 *
 * Each internal step (a parameter; the communication step must be a whole multiple of it):
 *   1. stuck joints whose holding torque exceeds breakaway break loose, the worst first;
 *   2. one classical RK4 step with the senses of motion and the stuck set fixed;
 *   3. a sliding joint whose velocity crossed zero stops there and is stuck (step 1 of the
 *      next step frees it again if the torque on it is above breakaway).
 * The applied torque is the input clipped to +-tau_max, held over the communication step.
 * Sensors, at every communication point: position plus seeded Gaussian noise, quantised to
 * the encoder's resolution; velocity the drive's way, the difference of two quantised
 * positions plus noise, low-passed; both delayed by a whole number of communication steps.
 */
#include <math.h>
#include <string.h>

#include "model.h"
#include "plant_gen.h"

#define N PLANT_N
#define ZIG_C 256 /* the noise's ziggurat: layers, tail start, layer area (gauss) */
#define ZIG_R 3.6541528853610092
#define ZIG_V 4.928673233974648e-3

/* the rigid-body terms at one state, and the friction's state-dependent parts there */
typedef struct {
    double M[N * N], bias[N], tau_ext[N];
    double c[N], s[N]; /* cos and sin of the joint angles (plant_gen_angles) */
    double slide[N], viscous[N]; /* f_c + f_s e^{-(v/v_s)^2} and f_v v */
    int wrench_on;
    /* the LDL^T factors of the free joints' block of M, for the stuck set `lock`: that block
     * in the leading rows, padded with the identity (plant_gen_ldl) */
    double L[N * (N - 1) / 2 + 1], D[N], lock[N];
    int idx[N], nf, factored;
} Terms;

struct ModelData {
    double r[MODEL_NR];
    int32_t i[MODEL_NI];
    int32_t b[MODEL_NB];
    double B[10 * N], Bp[10], arm[N], fric[4 * N];
    double Bt[10 * N]; /* B with the payload added to the last body while attached */
    double q[N], qd[N], dir[N], lock[N], qdd[N], tau[N], wrench[6], att;
    Terms here; /* the terms at (q, qd) and the inputs they depend on, while `here_valid`
                 * (a new state or a change of the wrench, payload or friction clears it) */
    int here_valid;
    int readouts_valid; /* the energies and the tip pose are those of (q, qd, att) */
    int32_t real_inputs[MODEL_NR], n_real_inputs;
    uint64_t rng;
    double zig_x[ZIG_C + 1], zig_ratio[ZIG_C]; /* the ziggurat's layers */
    double q_hist[MODEL_MAX_DELAY + 1][N], qd_hist[MODEL_MAX_DELAY + 1][N];
    int32_t head, filled;
    double q_raw_prev[N], v_filt[N];
    double h;
    int32_t steps_done;
};

size_t model_size(void) { return sizeof(ModelData); }
double *model_reals(ModelData *m) { return m->r; }
int32_t *model_integers(ModelData *m) { return m->i; }
int32_t *model_booleans(ModelData *m) { return m->b; }

void model_set_defaults(ModelData *m) {
    memset(m, 0, sizeof *m);
    memcpy(m->r, model_real_start, sizeof m->r);
    memcpy(m->i, model_integer_start, sizeof m->i);
    memcpy(m->b, model_boolean_start, sizeof m->b);
}

/* -- seeded noise: splitmix64 and Doornik's ziggurat ------------------------------------
 * Normal variates by the ziggurat (Marsaglia & Tsang 2000, in Doornik's form, 2005: the
 * layer and the uniform from separate bits, the wedges tested with the density itself):
 * exact, like Box-Muller, and ~36 instructions a variate instead of ~200 (a log, a cos and a
 * sqrt). 256 layers of equal area V; R is where the base layer's tail starts (both found so
 * that the top layer closes; tests/test_plant_model_c.py checks them and the distribution).
 * A seed's sequence is not Box-Muller's: a claim that rests on the noise is checked over
 * seeds (tests/test_experiments.py), not on one realisation. */

static uint64_t next64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double uniform01(uint64_t *s) {
    /* (an int64 below 2^53 converts in one instruction, an unsigned one does not) */
    return ((double)(int64_t)(next64(s) >> 11) + 0.5) * (1.0 / 9007199254740992.0); /* (0, 1) */
}

/* x[i]: the right edge of layer i (x[0] the base layer's as a box of area V, x[1] = R, x[C]
 * = 0); ratio[i] = x[i+1] / x[i], below which a point of layer i is under the curve */
static void ziggurat_tables(double *x, double *ratio) {
    double f = exp(-0.5 * ZIG_R * ZIG_R);
    int i;
    x[0] = ZIG_V / f;
    x[1] = ZIG_R;
    for (i = 2; i < ZIG_C; ++i) {
        x[i] = sqrt(-2.0 * log(ZIG_V / x[i - 1] + f));
        f = exp(-0.5 * x[i] * x[i]);
    }
    x[ZIG_C] = 0;
    for (i = 0; i < ZIG_C; ++i) ratio[i] = x[i + 1] / x[i];
}

/* beyond R (Marsaglia 1964) */
static double normal_tail(uint64_t *s, int negative) {
    double x, y;
    do {
        x = log(uniform01(s)) / ZIG_R;
        y = log(uniform01(s));
    } while (-2.0 * y < x * x);
    return negative ? x - ZIG_R : ZIG_R - x;
}

/* a point outside the box of layer i: in the wedge or, in the base layer, the tail (rare: out
 * of line, so that the common case needs no registers saved; static, so that the FMU's
 * library exports nothing more) */
static double gauss_edge(uint64_t *s, const double *x, const double *ratio, int i, double u)
    __attribute__((noinline));

static double gauss(uint64_t *s, const double *x, const double *ratio) {
    const uint64_t z = next64(s);
    const int i = (int)(z & (ZIG_C - 1));                                   /* bits 0-7 */
    const double u = ((double)(int64_t)(z >> 11) + 0.5) * 0x1p-52 - 1.0; /* 11-63: (-1, 1) */
    if (fabs(u) < ratio[i]) return u * x[i]; /* inside the layer's box under the curve */
    return gauss_edge(s, x, ratio, i, u);
}

static double gauss_edge(uint64_t *s, const double *x, const double *ratio, int i, double u) {
    double xu, f0, f1;
    if (i == 0) return normal_tail(s, u < 0);
    xu = u * x[i]; /* under the density? f0 = f(x_i) / f(xu), f1 = f(x_{i+1}) / f(xu) */
    f0 = exp(-0.5 * (x[i] * x[i] - xu * xu));
    f1 = exp(-0.5 * (x[i + 1] * x[i + 1] - xu * xu));
    if (f1 + uniform01(s) * (f0 - f1) < 1.0) return xu;
    return gauss(s, x, ratio); /* rejected (about 1 in 200): a new point */
}

/* -- checks ------------------------------------------------------------------------------- */
static int check_parameters(const ModelData *m, const ModelLog *log) {
    int k;
    for (k = 0; k < MODEL_NR; ++k) {
        const double v = m->r[k];
        const int check = model_real_check[k];
        if (model_real_causality[k] == CAUS_OUTPUT) continue;
        if (!isfinite(v)) {
            log->log(log->env, "logError", "%s = %g is not finite", model_real_names[k], v);
            return -1;
        }
        if (check == CHECK_POS && !(v > 0)) {
            log->log(log->env, "logError", "%s = %g must be positive", model_real_names[k], v);
            return -1;
        }
        if (check == CHECK_NONNEG && v < 0) {
            log->log(log->env, "logError", "%s = %g must not be negative",
                     model_real_names[k], v);
            return -1;
        }
    }
    if (m->i[I_SEED] < 0 || m->i[I_DELAY_STEPS] < 0 || m->i[I_DELAY_STEPS] > MODEL_MAX_DELAY) {
        log->log(log->env, "logError", "seed must be >= 0 and delay_steps in 0..%d",
                 MODEL_MAX_DELAY);
        return -1;
    }
    return 0;
}

static void list_real_inputs(ModelData *m) {
    int k;
    m->n_real_inputs = 0;
    for (k = 0; k < MODEL_NR; ++k) {
        if (model_real_causality[k] == CAUS_INPUT) m->real_inputs[m->n_real_inputs++] = k;
    }
}

static int inputs_finite(const ModelData *m, const ModelLog *log) {
    int j;
    for (j = 0; j < m->n_real_inputs; ++j) {
        const int k = m->real_inputs[j];
        if (!isfinite(m->r[k])) {
            log->log(log->env, "logError", "input %s = %g is not finite", model_real_names[k],
                     m->r[k]);
            return 0;
        }
    }
    return 1;
}

/* -- dynamics ----------------------------------------------------------------------------- */
/* cos and sin of q from those of a nearby q0 (an RK4 stage from its step's start), by the
 * angle sum with Taylor polynomials for the small difference d: the truncation is below
 * 2.6e-22 relative for |d| <= 1/32, the result within a few ulp of tvude_sincos's (absolute:
 * about 1e-16), at a third of its cost. 0 if some difference is larger. */
static int angles_near(const double *q0, const double *c0, const double *s0, const double *q,
                       double *c, double *s) {
    int k;
    for (k = 0; k < N; ++k) {
        const double d = q[k] - q0[k], z = d * d;
        double sd, cd;
        if (!(fabs(d) <= 0.03125)) return 0;
        sd = d + d * z * (-1.0 / 6 + z * (1.0 / 120 + z * (-1.0 / 5040)));
        cd = 1.0 + z * (-0.5 + z * (1.0 / 24 + z * (-1.0 / 720 + z * (1.0 / 40320))));
        c[k] = c0[k] * cd - s0[k] * sd;
        s[k] = s0[k] * cd + c0[k] * sd;
    }
    return 1;
}

/* the terms at (q, qd); `near` (if not NULL) the terms at q0, whose angles give these */
static void evaluate_terms(const ModelData *m, const double *q, const double *qd, Terms *t,
                           const Terms *near, const double *q0) {
    int k;
    t->wrench_on = 0;
    for (k = 0; k < 6; ++k) {
        if (m->wrench[k] != 0) t->wrench_on = 1;
    }
    t->factored = 0;
    if (near == NULL || !angles_near(q0, near->c, near->s, q, t->c, t->s))
        plant_gen_angles(q, t->c, t->s);
    if (t->wrench_on) {
        plant_gen_terms(q, qd, m->wrench, m->Bt, m->arm, t->M, t->bias, t->tau_ext);
    } else { /* J_s^T 0 = 0 exactly: the cheaper functions */
        plant_gen_mass(t->c, t->s, m->Bt, m->arm, t->M);
        plant_gen_bias(t->c, t->s, qd, m->Bt, m->arm, t->bias);
        memset(t->tau_ext, 0, sizeof t->tau_ext);
    }
    for (k = 0; k < N; ++k) {
        const double x = qd[k] / m->fric[2 * N + k];
        /* e^{-0} = 1 exactly: a joint at rest (every stuck one) needs no exp */
        t->slide[k] = m->fric[k] + (x == 0 ? m->fric[N + k] : m->fric[N + k] * exp(-(x * x)));
        t->viscous[k] = m->fric[3 * N + k] * qd[k];
    }
}

/* the terms at the current state: those evaluated there, if still valid */
static Terms *terms_here(ModelData *m) {
    if (!m->here_valid) {
        evaluate_terms(m, m->q, m->qd, &m->here, NULL, NULL);
        m->here_valid = 1;
    }
    return &m->here;
}

/* the free joints' block of M factorised as L D L^T (symmetric positive definite: no
 * pivoting), once per state and set of stuck joints. The generated factorisation is for the
 * full N x N: with joints stuck, the free block goes into the leading rows, the rest is the
 * identity, which changes no operation on the block (the padding's factors are exact zeros
 * and ones). */
static void factorise(const ModelData *m, Terms *t) {
    double block[N * N];
    int a, b;
    if (t->factored) {
        for (a = 0; a < N && t->lock[a] == m->lock[a]; ++a) continue;
        if (a == N) return;
    }
    t->nf = 0;
    for (a = 0; a < N; ++a) {
        t->lock[a] = m->lock[a];
        t->idx[t->nf] = a;
        t->nf += m->lock[a] == 0;
    }
    t->factored = 1;
    if (t->nf == N) {
        plant_gen_ldl(t->M, t->L, t->D);
        return;
    }
    if (t->nf == 0) return;
    for (a = 0; a < N; ++a) {
        for (b = 0; b <= a; ++b) { /* the lower triangle is all ldl reads */
            block[a * N + b] = a < t->nf ? t->M[t->idx[a] * N + t->idx[b]] : (a == b);
        }
    }
    plant_gen_ldl(block, t->L, t->D);
}

/* q'' of M q'' = tau + J_s^T F + f - C q' - g with the joints in `lock` held (q''_i = 0), and
 * `hold` (if not NULL) the torque holding them takes. f_i = -dir_i slide_i - viscous_i on the
 * free joints. */
static void solve(const ModelData *m, Terms *t, double *qdd, double *hold) {
    double rhs[N], x[N];
    int a, c;
    factorise(m, t);
    if (t->nf == N) { /* none stuck: no tests */
        for (a = 0; a < N; ++a) {
            rhs[a] = m->tau[a] + t->tau_ext[a] - t->bias[a];
            rhs[a] += -m->dir[a] * t->slide[a] - t->viscous[a];
        }
        plant_gen_ldl_solve(t->L, t->D, rhs, qdd);
        if (hold != NULL) memset(hold, 0, N * sizeof *hold); /* nothing held */
        return;
    }
    for (a = 0; a < N; ++a) { /* the free block's right-hand side, padded with zeros */
        if (a < t->nf) {
            const int j = t->idx[a];
            rhs[a] = m->tau[j] + t->tau_ext[j] - t->bias[j];
            rhs[a] += -m->dir[j] * t->slide[j] - t->viscous[j];
        } else {
            rhs[a] = 0;
        }
        qdd[a] = 0;
    }
    if (t->nf > 0) plant_gen_ldl_solve(t->L, t->D, rhs, x);
    for (a = 0; a < t->nf; ++a) qdd[t->idx[a]] = x[a];
    if (hold == NULL) return;
    for (a = 0; a < N; ++a) {
        double s;
        if (m->lock[a] == 0) {
            hold[a] = 0;
            continue;
        }
        s = -(m->tau[a] + t->tau_ext[a] - t->bias[a]);
        for (c = 0; c < N; ++c) s += t->M[a * N + c] * qdd[c];
        hold[a] = s;
    }
}

static double sgn(double x) { return (double)((x > 0) - (x < 0)); }

/* step 1: free the stuck joints pushed beyond breakaway, the worst first */
static void break_loose(ModelData *m) {
    double qdd[N], hold[N];
    int round;
    for (round = 0; round < N; ++round) {
        int k, worst = -1;
        double excess = 0;
        for (k = 0; k < N; ++k) {
            if (m->lock[k] != 0) break;
        }
        if (k == N) return;
        solve(m, terms_here(m), qdd, hold);
        for (k = 0; k < N; ++k) {
            const double e = fabs(hold[k]) - (m->fric[k] + m->fric[N + k]);
            if (m->lock[k] != 0 && e > excess) {
                excess = e;
                worst = k;
            }
        }
        if (worst < 0) return;
        m->lock[worst] = 0;
        m->dir[worst] = -sgn(hold[worst]); /* it moves against the friction that held it */
    }
}

static int same_state(const double *q, const double *qd, const double *q2, const double *qd2) {
    return memcmp(q, q2, N * sizeof *q) == 0 && memcmp(qd, qd2, N * sizeof *qd) == 0;
}

/* one RK4 stage's q'' at (q, qd): the terms of the state before it if it is the same (all
 * joints stuck: every stage is at the step's start), else evaluated into `t`, with the
 * angles from those at the step's start (`start`, at m->q) */
static void stage(ModelData *m, const double *q, const double *qd, Terms **prev, Terms *t,
                  const double *q_prev, const double *qd_prev, const Terms *start,
                  double *qdd) {
    if (!same_state(q, qd, q_prev, qd_prev)) {
        evaluate_terms(m, q, qd, t, start, m->q);
        *prev = t;
    }
    solve(m, *prev, qdd, NULL);
}

static void rk4(ModelData *m, double h) {
    double k1[N], k2[N], k3[N], k4[N], q2[N], v2[N], q3[N], v3[N], q4[N], v4[N];
    Terms t2, t3, t4, *t = terms_here(m);
    const Terms *start = t;
    int k;
    solve(m, t, k1, NULL);
    for (k = 0; k < N; ++k) {
        q2[k] = m->q[k] + 0.5 * h * m->qd[k];
        v2[k] = m->qd[k] + 0.5 * h * k1[k];
    }
    stage(m, q2, v2, &t, &t2, m->q, m->qd, start, k2);
    for (k = 0; k < N; ++k) {
        q3[k] = m->q[k] + 0.5 * h * v2[k];
        v3[k] = m->qd[k] + 0.5 * h * k2[k];
    }
    stage(m, q3, v3, &t, &t3, q2, v2, start, k3);
    for (k = 0; k < N; ++k) {
        q4[k] = m->q[k] + h * v3[k];
        v4[k] = m->qd[k] + h * k3[k];
    }
    stage(m, q4, v4, &t, &t4, q3, v3, start, k4);
    for (k = 0; k < N; ++k) {
        m->q[k] += h / 6.0 * (m->qd[k] + 2.0 * v2[k] + 2.0 * v3[k] + v4[k]);
        m->qd[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
    }
}

/* step 3: a sliding joint whose velocity crossed zero stops there and is stuck */
static void stick(ModelData *m) {
    int k;
    for (k = 0; k < N; ++k) {
        if (m->lock[k] != 0) {
            m->qd[k] = 0; /* held exactly */
        } else if (m->dir[k] != 0 && m->qd[k] * m->dir[k] <= 0) {
            m->qd[k] = 0; /* the velocity crossed zero: stuck, until torque frees it */
            m->lock[k] = 1;
            m->dir[k] = 0;
        }
    }
}

static void internal_step(ModelData *m, int friction) {
    double q0[N], qd0[N];
    int k;
    memcpy(q0, m->q, sizeof q0);
    memcpy(qd0, m->qd, sizeof qd0);
    if (friction) {
        break_loose(m);
        for (k = 0; k < N; ++k) {
            if (m->lock[k] == 0 && m->qd[k] != 0) m->dir[k] = sgn(m->qd[k]);
        }
    }
    rk4(m, m->h);
    if (friction) stick(m);
    if (!same_state(q0, qd0, m->q, m->qd)) m->here_valid = 0; /* a new state */
}

/* -- sensors and outputs ------------------------------------------------------------------ */
/* floor(y), inline: truncation is exact below 2^52, and every double above is an integer */
static double floor_exact(double y) {
    double t;
    if (!(fabs(y) < 4503599627370496.0)) return y;
    t = (double)(int64_t)y;
    return t > y ? t - 1.0 : t;
}

static double quantise(double x, double res) {
    return res > 0 ? res * floor_exact(x / res + 0.5) : x;
}

static void sense(ModelData *m, double dt, int first) {
    const int delay = m->i[I_DELAY_STEPS];
    const double tf = m->r[R_VELOCITY_FILTER], gain = dt / (tf + dt);
    int k, slot, out;
    m->head = first ? 0 : (m->head + 1) % (MODEL_MAX_DELAY + 1);
    for (k = 0; k < N; ++k) {
        const double noise_q = gauss(&m->rng, m->zig_x, m->zig_ratio);
        const double qm = quantise(m->q[k] + m->r[R_NOISE_Q + k] * noise_q,
                                   m->r[R_ENCODER_RESOLUTION + k]);
        double v = first ? m->qd[k] : (qm - m->q_raw_prev[k]) / dt;
        v += m->r[R_NOISE_QD + k] * gauss(&m->rng, m->zig_x, m->zig_ratio);
        m->v_filt[k] = (first || tf <= 0) ? v : m->v_filt[k] + gain * (v - m->v_filt[k]);
        m->q_raw_prev[k] = qm;
        m->q_hist[m->head][k] = qm;
        m->qd_hist[m->head][k] = m->v_filt[k];
    }
    m->filled = first ? 1 : (m->filled < MODEL_MAX_DELAY + 1 ? m->filled + 1 : m->filled);
    slot = delay < m->filled ? delay : m->filled - 1; /* before enough history: the oldest */
    out = (m->head - slot + MODEL_MAX_DELAY + 1) % (MODEL_MAX_DELAY + 1);
    for (k = 0; k < N; ++k) {
        m->r[R_Q_MEAS + k] = m->q_hist[out][k];
        m->r[R_QD_MEAS + k] = m->qd_hist[out][k];
    }
}

/* the energies and the tip pose: only when read (model_prepare_reals); q, qd and att change
 * only in a step, which marks them out of date */
static void readouts(ModelData *m) {
    double T, U, pose[12];
    int k;
    plant_gen_readouts(m->q, m->qd, &m->att, m->B, m->Bp, m->arm, &T, &U, pose);
    for (k = 0; k < 12; ++k) m->r[R_TIP + k] = pose[k];
    m->r[R_KINETIC_ENERGY] = T;
    m->r[R_POTENTIAL_ENERGY] = U;
    m->readouts_valid = 1;
}

void model_prepare_reals(ModelData *m, const uint32_t *vr, size_t n) {
    size_t k;
    if (m->readouts_valid) return;
    for (k = 0; k < n; ++k) {
        const uint32_t v = vr[k];
        if ((v >= (uint32_t)R_TIP && v < (uint32_t)R_TIP + 12u) ||
            v == (uint32_t)R_KINETIC_ENERGY || v == (uint32_t)R_POTENTIAL_ENERGY) {
            readouts(m);
            return;
        }
    }
}

static void outputs(ModelData *m) {
    double d[N];
    int k;
    Terms *t = terms_here(m);
    solve(m, t, m->qdd, NULL);
    plant_gen_disturbance(t->c, t->s, m->qd, m->qdd, m->tau, d);
    m->readouts_valid = 0;
    for (k = 0; k < N; ++k) {
        m->r[R_Q + k] = m->q[k];
        m->r[R_QD + k] = m->qd[k];
        m->r[R_TAU_APPLIED + k] = m->tau[k];
        m->r[R_D + k] = d[k];
        m->b[B_STUCK + k] = m->lock[k] != 0;
    }
}

/* the bodies as the terms see them: the payload's parameters added to the last body's
 * while attached (the operations the generated terms did themselves before) */
static void carry_payload(ModelData *m, double att) {
    int k;
    m->att = att;
    memcpy(m->Bt, m->B, sizeof m->Bt);
    for (k = 0; k < 10; ++k) m->Bt[10 * (N - 1) + k] = m->B[10 * (N - 1) + k] + att * m->Bp[k];
}

/* the inputs of a step; the terms at the state are out of date if the wrench, the payload
 * or the friction (a brake) changed (bit for bit: what the terms were evaluated with) */
static void read_inputs(ModelData *m) {
    double wrench[6], att, coulomb[N];
    int k;
    for (k = 0; k < N; ++k) {
        const double lim = m->r[R_TAU_MAX + k], t = m->r[R_TAU + k];
        m->tau[k] = t > lim ? lim : (t < -lim ? -lim : t);
    }
    for (k = 0; k < 6; ++k) wrench[k] = m->r[R_WRENCH + k];
    att = m->b[B_PAYLOAD_ATTACHED] ? 1.0 : 0.0;
    for (k = 0; k < N; ++k) { /* a brake is Coulomb friction: it slips, then holds */
        const double joint = m->b[B_FRICTION] ? m->r[R_COULOMB + k] : 0;
        coulomb[k] = joint + (m->b[B_BRAKE + k] ? m->r[R_BRAKE_TORQUE + k] : 0);
        if (m->b[B_BRAKE + k] && m->qd[k] == 0) m->lock[k] = 1; /* at rest: held at once */
    }
    if (memcmp(wrench, m->wrench, sizeof wrench) || memcmp(&att, &m->att, sizeof att) ||
        memcmp(coulomb, m->fric, sizeof coulomb))
        m->here_valid = 0;
    memcpy(m->wrench, wrench, sizeof wrench);
    if (att != m->att) carry_payload(m, att);
    memcpy(m->fric, coulomb, sizeof coulomb);
}

/* stick-slip logic runs with friction on, or any brake engaged */
static int sticking(const ModelData *m) {
    int k;
    if (m->b[B_FRICTION]) return 1;
    for (k = 0; k < N; ++k) {
        if (m->b[B_BRAKE + k]) return 1;
    }
    return 0;
}

int model_initialize(ModelData *m, double start_time, const ModelLog *log) {
    double pert[6 * N], payload[10];
    int k;
    (void)start_time;
    if (check_parameters(m, log) != 0) return -1;
    list_real_inputs(m);
    m->here_valid = 0;
    for (k = 0; k < N; ++k) {
        pert[k] = m->r[R_MASS_SCALE + k];
        pert[N + k] = m->r[R_INERTIA_SCALE + k];
        pert[2 * N + 3 * k] = m->r[R_COM_SHIFT_X + k];
        pert[2 * N + 3 * k + 1] = m->r[R_COM_SHIFT_Y + k];
        pert[2 * N + 3 * k + 2] = m->r[R_COM_SHIFT_Z + k];
        pert[5 * N + k] = m->r[R_ARMATURE + k];
    }
    for (k = 0; k < 10; ++k) payload[k] = m->r[R_PAYLOAD_MASS + k];
    plant_gen_bodies(pert, payload, m->B, m->Bp, m->arm);
    carry_payload(m, m->b[B_PAYLOAD_ATTACHED] ? 1.0 : 0.0);
    for (k = 0; k < N; ++k) {
        const int on = m->b[B_FRICTION] != 0;
        m->fric[k] = on ? m->r[R_COULOMB + k] : 0;
        m->fric[N + k] = on ? m->r[R_STRIBECK + k] : 0;
        m->fric[2 * N + k] = m->r[R_STRIBECK_VELOCITY + k];
        m->fric[3 * N + k] = on ? m->r[R_VISCOUS + k] : 0;
        m->q[k] = m->r[R_Q0 + k];
        m->qd[k] = m->r[R_QD0 + k];
        m->lock[k] = (on && m->qd[k] == 0) ? 1 : 0; /* at rest with friction: stuck */
        m->dir[k] = sgn(m->qd[k]);
    }
    m->h = m->r[R_INTERNAL_STEP];
    m->rng = (uint64_t)m->i[I_SEED] * 0x2545F4914F6CDD1Dull + 1u;
    ziggurat_tables(m->zig_x, m->zig_ratio);
    if (!inputs_finite(m, log)) return -1;
    read_inputs(m);
    if (m->b[B_FRICTION]) break_loose(m);
    sense(m, m->h, 1);
    outputs(m);
    m->steps_done = 0;
    return 0;
}

int model_do_step(ModelData *m, double time, double h, const ModelLog *log) {
    double q0[N], qd0[N], lock0[N], dir0[N];
    double ratio;
    long steps, s;
    int k;
    (void)time;
    if (!(h > 0) || !isfinite(h)) {
        log->log(log->env, "logError", "communication step %g s must be positive", h);
        return -1;
    }
    ratio = h / m->h;
    steps = (long)floor(ratio + 0.5);
    if (steps < 1 || fabs(ratio - (double)steps) > 1e-9 * ratio) {
        log->log(log->env, "logError",
                 "communication step %g s is not a whole multiple of internal_step %g s", h,
                 m->h);
        return -1;
    }
    if (!inputs_finite(m, log)) return -1;
    read_inputs(m);
    memcpy(q0, m->q, sizeof q0);
    memcpy(qd0, m->qd, sizeof qd0);
    memcpy(lock0, m->lock, sizeof lock0);
    memcpy(dir0, m->dir, sizeof dir0);
    for (s = 0; s < steps; ++s) internal_step(m, sticking(m));
    for (k = 0; k < N; ++k) {
        if (!isfinite(m->q[k]) || !isfinite(m->qd[k])) {
            memcpy(m->q, q0, sizeof q0);
            memcpy(m->qd, qd0, sizeof qd0);
            memcpy(m->lock, lock0, sizeof lock0);
            memcpy(m->dir, dir0, sizeof dir0);
            m->here_valid = 0;
            log->log(log->env, "logError", "the state became non-finite at t = %g s "
                     "(internal step too long for these parameters?); state kept", time);
            return -1;
        }
    }
    sense(m, h, 0);
    outputs(m);
    m->steps_done++;
    return 0;
}
