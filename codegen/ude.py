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

One state for the three filters. Eq. (11) reads d̂ = P/k + D_f with D_f = H_f − P_f/k − τ_f,
and the filters are linear with one pole, so D_f is itself one filter, of Y = H − P/k and τ:
  D_f[j] = a D_f[j−1] + b0 Y[j] + b1 Y[j−1] − (1 − a) τ[j−1].
It runs in transposed direct form: the state `carry` is the part of D_f[j+1] known at sample j,
  carry[j] = a D_f[j] + b1 Y[j] − (1 − a) τ[j],   D_f[j+1] = carry[j] + b0 Y[j+1],
so n numbers are stored instead of six filters' 6n, and a step costs 10 operations a joint
instead of 17. The same filters in exact arithmetic; in floating point they differ by round-off.

Start (step 0, filters at their initial values, no update): zero (the paper) or, with
warm start, P_f = P[0], H_f = τ_f = H[0], so that D_f[0] = −P[0]/k and d̂[0] = 0.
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


def ude_estimate(P, H, carry, first, warm, inv_k, b0):
    """d̂ at the current sample, eq. (11): returns (d̂, D_f, Y) — D_f and Y for `ude_carry`.

    `first` is 1 on the first step after a reset; `warm` selects the warm start; `inv_k` is
    1/k (a derived parameter: the loop does not divide)."""
    P_k = P * inv_k
    Y = H - P_k
    D_f = ca.if_else(first, -(warm * P_k), carry + b0 * Y)
    return P_k + D_f, D_f, Y  # eq. (11): (P − P_f)/k + H_f − τ_f = P/k + D_f


def ude_carry(D_f, Y, tau, a, b1, one_minus_a):
    """The state for the next sample, once the torque `tau` applied over the coming period is
    known (`one_minus_a`: 1 − a, a derived parameter)."""
    return a * D_f + b1 * Y - one_minus_a * tau
