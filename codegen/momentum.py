"""The UDE's auxiliary terms: P = M q̇ (eq. 6) and H = −Cᵀ q̇ + g (eq. 7), in one O(n) pass.

With h_i the spatial momentum of the subtree after joint i (in joint frame i),
  P_i = A_iᵀ h_i + armature_i q̇_i,
and since Cᵀ q̇ = ∇_q T (T the kinetic energy; Ṁ = C + Cᵀ) and ∂V_k/∂q_i = Ad ad_{V_i} A_i,
  (Cᵀ q̇)_i = (ad_{V_i} A_i)ᵀ h_i = A_iᵀ (h^ω_i × ω_i + h^v_i × v_i),
so H_i = g_i − A_iᵀ (h^ω_i × ω_i + h^v_i × v_i), with g from the same pass's static wrench.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from .chain import Chain
from .kinematics import joint_transforms
from .rnea import GRAVITY
from .spatial import Inertia, cross


def momentum_terms(chain: Chain, q, qd, *, bodies: Sequence[Inertia] | None = None,
                   armature=None, gravity=GRAVITY) -> tuple[ca.SX, ca.SX]:
    """(P, H) of eqs. (6) and (7)."""
    bodies = chain.bodies if bodies is None else bodies
    armature = chain.armature if armature is None else armature
    zero = ca.SX.zeros(3, 1)
    w, v, ag = zero, zero, ca.SX(-gravity)
    Ts = joint_transforms(chain, q)
    fwd = []
    for i, (T, a) in enumerate(zip(Ts, chain.axes, strict=True)):
        w, v = T.twist_to_child(w, v)
        ag = ca.mtimes(T.R.T, ag)  # the base's upward acceleration, in frame i (no rotation)
        w = w + ca.DM(a) * qd[i]
        fwd.append((w, v, ag))
    P, H = [None] * chain.n, [None] * chain.n
    hm, hf, gm, gf = zero, zero, zero, zero
    for i in reversed(range(chain.n)):
        w, v, ag = fwd[i]
        A = ca.DM(chain.axes[i])
        m, f = bodies[i].momentum(w, v)
        sm, sf = bodies[i].momentum(zero, ag)
        hm, hf = hm + m, hf + f
        gm, gf = gm + sm, gf + sf
        P[i] = ca.dot(A, hm) + armature[i] * qd[i]
        H[i] = ca.dot(A, gm) - ca.dot(A, cross(hm, w) + cross(hf, v))
        if i > 0:
            hm, hf = Ts[i].wrench_to_parent(hm, hf)
            gm, gf = Ts[i].wrench_to_parent(gm, gf)
    return ca.vertcat(*P), ca.vertcat(*H)
