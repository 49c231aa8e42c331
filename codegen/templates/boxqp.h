/* boxqp.h: a small exact box-constrained QP solver (hand-written; copied as is).
 *
 *     minimise  1/2 x'H x + f'x   subject to  lb <= x <= ub,    H symmetric positive definite
 *
 * This is the QP of the paper's eq. (2) once both of its constraint sets are written as
 * bounds on the joint velocity (tvude's IK, codegen/ik.py). Primal active-set method: every
 * iterate is feasible, each iteration solves the equality-constrained problem on the free
 * variables by Cholesky and either stops at a blocking bound or releases the bound with the
 * most negative multiplier. For a strictly convex QP this terminates at the exact optimum in
 * a finite number of iterations (at most a few times n when warm-started from the previous
 * active set). Static memory only (arrays of BOXQP_NMAX on the stack), no malloc, no
 * recursion, C99. H is a full n x n row-major matrix (only its lower triangle is read).
 */
#ifndef BOXQP_H
#define BOXQP_H

#ifndef BOXQP_REAL
#define BOXQP_REAL double
#endif
#ifndef BOXQP_NMAX
#define BOXQP_NMAX 12
#endif

typedef BOXQP_REAL boxqp_real;

/* act[i]: where variable i is */
#define BOXQP_FREE 0
#define BOXQP_LOWER (-1)
#define BOXQP_UPPER 1
#define BOXQP_FIXED 2 /* lb == ub */

/* return codes (>= 0: iterations used, converged) */
#define BOXQP_MAXITER (-1)   /* iteration cap: x is feasible and the best point found */
#define BOXQP_NOT_SPD (-2)   /* a pivot of H was not positive: x = clip(warm start) */
#define BOXQP_BAD_SIZE (-3)  /* n < 1 or n > BOXQP_NMAX */

/* The Cholesky factor of H_FF at a free set F (m indices), kept by boxqp_solve_f for
 * boxqp_rate_f (m < 0: none). */
typedef struct {
    boxqp_real L[BOXQP_NMAX][BOXQP_NMAX];
    int F[BOXQP_NMAX];
    int m;
} boxqp_factor;

/* Solve. x: warm start in (clipped into the box), solution out. act: the previous active
 * set in (any values outside {-1, 0, 1, 2} count as free), the final one out. lb <= ub is
 * required (lb > ub is treated as lb == ub == lb). Returns the iteration count or a negative
 * code above. */
int boxqp_solve(int n, const boxqp_real *H, const boxqp_real *f, const boxqp_real *lb,
                const boxqp_real *ub, int max_iter, boxqp_real *x, signed char *act);

/* Rate of the solution when H, f and the bounds move, at a fixed active set (the solution's
 * one-sided derivative, exact away from active-set changes): with r = dH/dt x + df/dt,
 *     y_i = dlb_i or dub_i on bounded variables, H_FF y_F = -r_F - H_FA y_A on free ones.
 * Returns 0, or BOXQP_NOT_SPD / BOXQP_BAD_SIZE (y = 0 then). */
int boxqp_rate(int n, const boxqp_real *H, const signed char *act, const boxqp_real *r,
               const boxqp_real *dlb, const boxqp_real *dub, boxqp_real *y);

/* The same two, sharing the factorisation: boxqp_solve_f leaves in `fac` the factor of H_FF
 * at the final active set; boxqp_rate_f, with the same H, uses it when its free set is that
 * one (the same numbers as factoring again) and factors otherwise. fac may be NULL. */
int boxqp_solve_f(int n, const boxqp_real *H, const boxqp_real *f, const boxqp_real *lb,
                  const boxqp_real *ub, int max_iter, boxqp_real *x, signed char *act,
                  boxqp_factor *fac);
int boxqp_rate_f(int n, const boxqp_real *H, const signed char *act, const boxqp_real *r,
                 const boxqp_real *dlb, const boxqp_real *dub, boxqp_real *y,
                 const boxqp_factor *fac);

#endif /* BOXQP_H */
