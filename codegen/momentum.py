"""The UDE's auxiliary terms: P = M q̇ (eq. 6) and H = −Cᵀ q̇ + g (eq. 7), in one O(n) pass.

With h_i the spatial momentum of the subtree after joint i (in joint frame i),
  P_i = A_iᵀ h_i + armature_i q̇_i,
and since Cᵀ q̇ = ∇_q T (T the kinetic energy; Ṁ = C + Cᵀ) and ∂V_k/∂q_i = Ad ad_{V_i} A_i,
  (Cᵀ q̇)_i = (ad_{V_i} A_i)ᵀ h_i = A_iᵀ (h^ω_i × ω_i + h^v_i × v_i),
so H_i = g_i − A_iᵀ (h^ω_i × ω_i + h^v_i × v_i).

Gravity is a force along one direction on every body, so the subtree's static wrench about
joint i's origin is c_i × (its weight): g_i = a_iᵀ (hc_i × ag_i), with hc_i the subtree's first
moment (Σ m c, in frame i) and ag_i the base's upward acceleration −g in frame i. The first
moment is carried down the chain as one 3-vector, hc_i = h_i + m_{i+1…} p_{i+1} + R_{i+1} hc_{i+1}
(the constants folded at generation time), where carrying the whole static wrench would cost
two rotations and a cross product a joint: ≈ 85 operations fewer on the default arm.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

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
    hm, hf = zero, zero
    hc, m_after = None, 0.0  # the first moment of the bodies after joint i, and their mass
    for i in reversed(range(chain.n)):
        w, v, ag = fwd[i]
        A = ca.DM(chain.axes[i])
        m, f = bodies[i].momentum(w, v)
        hm, hf = hm + m, hf + f
        if hc is None:
            hc = ca.SX(bodies[i].h)
        else:  # h_i + m p: numbers unless the bodies are symbolic
            offset = _first_moment_offset(bodies[i].h, m_after, Ts[i + 1].p)
            hc = ca.mtimes(Ts[i + 1].R, hc) + offset
        m_after = m_after + bodies[i].m
        P[i] = ca.dot(A, hm) + armature[i] * qd[i]
        H[i] = ca.dot(A, cross(hc, ag)) - ca.dot(A, cross(hm, w) + cross(hf, v))
        if i > 0:
            hm, hf = Ts[i].wrench_to_parent(hm, hf)
    return ca.vertcat(*P), ca.vertcat(*H)


def _first_moment_offset(h, mass, p):
    """h + mass·p, folded to numbers when all three are numbers (p is a constant DM)."""
    if isinstance(h, ca.SX) or isinstance(mass, ca.SX):
        return ca.SX(h) + mass * ca.SX(p)
    return ca.SX(np.asarray(h, dtype=float).ravel() + float(mass) * np.asarray(p).ravel())
