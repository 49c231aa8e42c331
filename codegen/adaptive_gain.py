"""The time-varying control gain, eq. (19), with σ-modification and projection.

κ̇_i = λ_i (φ(s_i) − σ_i κ_i), kept in [κ_min,i, κ_max,i] by projection: the update is stopped
only in the direction that would leave the interval. (Eq. 19 literally sets κ̇ = 0 whenever
κ < κ_min, which would freeze the gain for ever once round-off or σ took it below the bound.)

φ(s) = |s| (selected by phi_abs = 1) makes the gain rise when a disturbance hits, whatever its
sign, as the paper's text says it does; φ(s) = s is eq. (19) as printed.

Discretisation: explicit Euler over the sample time T followed by the projection, which is
the exact projection of the Euler step onto the interval; λσT ≪ 1 in any sane tuning.
"""

from __future__ import annotations

import casadi as ca


def gain_step(kappa, s, lam_T, sigma, kappa_min, kappa_max, phi_abs):
    """One step of eq. (19); `lam_T` = λ T, a derived parameter (one product less a step)."""
    phi = ca.if_else(phi_abs, ca.fabs(s), s)
    kappa_next = kappa + lam_T * (phi - sigma * kappa)
    return ca.fmin(ca.fmax(kappa_next, kappa_min), kappa_max)
