"""The uncertainty-and-disturbance estimator, eqs. (9)–(11), as one discrete step.

Continuous time (eq. 9): k Ṗ_f + P_f = P, k Ḣ_f + H_f = H, k τ̇_f + τ_f = τ, and (eq. 11)
d̂ = (P − P_f)/k + H_f − τ_f, which is d low-passed by 1/(k s + 1) (Lemma 1).

Discretisation (sample time T, a = e^{−T/k}). Every filter is discretised exactly for the way
its input behaves between samples:
- τ is held by the drive over the period (zero-order hold), so
  τ_f[j] = a τ_f[j−1] + (1 − a) τ[j−1], with τ[j−1] the torque *applied* (after saturation) over
  the last period — the unsaturated command would let saturation leak into d̂;
- P and H are sampled signals; taking them as linear between samples (first-order hold),
  P_f[j] = a P_f[j−1] + b0 P[j] + b1 P[j−1], b0 = 1 − (k/T)(1 − a), b1 = (k/T)(1 − a) − a,
  and likewise H_f. Then (P − P_f)/k is *exactly* the filtered Ṗ of that interpolation, so the
  identity behind eq. (10) holds in discrete time as it does in continuous time: for a constant
  d acting on a rigid body d̂[j] = d (1 − a^j) to round-off (tests/test_controllers.py).
b0 + b1 = 1 − a: all three filters have the same pole and the same DC gain.

Start (step 0, filters at their initial values, no update): zero (the paper) or, with
warm start, P_f = P[0], H_f = τ_f = H[0], so that d̂[0] = 0.
"""

from __future__ import annotations

import casadi as ca


def filter_coefficients(T, k):
    """(a, b0, b1, 1 − a) of the exact discretisations above; computed once per parameter
    change."""
    x = T / k
    one_minus_a = -ca.expm1(-x)  # 1 − e^{−x} without cancellation
    a = 1 - one_minus_a
    b0 = 1 - one_minus_a / x
    b1 = one_minus_a / x - a
    return a, b0, b1, one_minus_a


def ude_step(P, H, P_prev, H_prev, tau_prev, Pf, Hf, tauf, first, warm, inv_k, a, b0, b1,
             one_minus_a):
    """One UDE step: returns (d̂, P_f, H_f, τ_f) at the current sample.

    `first` is 1 on the first step after a reset; `warm` selects the warm start; `inv_k` is
    1/k and `one_minus_a` 1 − a (derived parameters: the loop neither divides nor subtracts
    constants)."""
    Pf_run = a * Pf + b0 * P + b1 * P_prev
    Hf_run = a * Hf + b0 * H + b1 * H_prev
    tauf_run = a * tauf + one_minus_a * tau_prev
    Pf0 = warm * P  # initial values: zero, or the first sample (warm start)
    Hf0 = warm * H
    Pf_new = ca.if_else(first, Pf0, Pf_run)
    Hf_new = ca.if_else(first, Hf0, Hf_run)
    tauf_new = ca.if_else(first, Hf0, tauf_run)
    d_hat = (P - Pf_new) * inv_k + Hf_new - tauf_new  # eq. (11)
    return d_hat, Pf_new, Hf_new, tauf_new
