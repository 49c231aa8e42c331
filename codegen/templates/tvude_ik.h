/* tvude_ik.h: the C API of the IK step of eq. (2) (hand-written; the sizes, parameter indices,
 * status bits and generated terms are in tvude_ik_gen.h).
 *
 *   static tvude_ik_ctx ik;
 *   tvude_ik_init(&ik, q0);                     // default parameters and limits, q = q0
 *   every period:  status = tvude_ik_step(&ik, pose, twist, accel);  // -> ik.q_des, ...
 *
 * One context holds everything; the caller owns it. No malloc, no global state.
 */
#ifndef TVUDE_IK_H
#define TVUDE_IK_H

#include <stdint.h>

#include "tvude_ik_gen.h"

typedef struct {
    tvude_real par[TVUDE_IK_NPAR];        /* TVUDE_IK_P_* */
    tvude_real lim[5 * TVUDE_IK_N];       /* q_min, q_max, qd_min, qd_max, qdd_max */
    tvude_real q[TVUDE_IK_N];             /* joint position of the next step */
    tvude_real q_des[TVUDE_IK_N];         /* this step's setpoint ... */
    tvude_real qd_des[TVUDE_IK_N];
    tvude_real qdd_des[TVUDE_IK_N];
    tvude_real err[6];                    /* pose error (rot, pos) at q_des */
    tvude_real sigma;                     /* smallest singular value estimate */
    signed char act[TVUDE_IK_N];          /* the QP's active set */
    int32_t iterations;                   /* QP iterations, or < 0: failure */
    uint32_t steps;
    uint32_t status;                      /* TVUDE_IK_* of the last step */
} tvude_ik_ctx;

/* Defaults, robot limits, q = q0 (or 0). */
void tvude_ik_init(tvude_ik_ctx *c, const tvude_real *q0);
/* One step at c->q with the reference pose (4x4 row-major), its space twist and
 * twist rate: sets q_des (= c->q), qd_des, qdd_des, err, then c->q += qd_des dt. */
uint32_t tvude_ik_step(tvude_ik_ctx *c, const tvude_real *pose,
                       const tvude_real *twist, const tvude_real *accel);
/* `steps` steps over arrays of references; returns the OR of the statuses. */
uint32_t tvude_ik_run(tvude_ik_ctx *c, int32_t steps, const tvude_real *pose,
                      const tvude_real *twist, const tvude_real *accel,
                      tvude_real *q_des, tvude_real *qd_des, tvude_real *qdd_des,
                      tvude_real *err, tvude_real *sigma, uint32_t *status);
/* `steps` steps towards one reference held still (a hold), stopping at the first step that
 * leaves the state the next step depends on (q, qd_des, the active set) as it was: every
 * later step would repeat it exactly, so its outputs are copied into the remaining rows and
 * the steps counted. The same bits as tvude_ik_run over `steps` copies of the reference;
 * returns how many steps it computed. */
int32_t tvude_ik_hold(tvude_ik_ctx *c, int32_t steps, const tvude_real *pose,
                       const tvude_real *twist, const tvude_real *accel,
                       tvude_real *q_des, tvude_real *qd_des, tvude_real *qdd_des,
                       tvude_real *err, tvude_real *sigma, uint32_t *status);
/* sizeof(tvude_ik_ctx), for bindings that allocate the context themselves. */
uint32_t tvude_ik_ctx_size(void);

#endif /* TVUDE_IK_H */
