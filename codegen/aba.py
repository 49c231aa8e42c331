"""Articulated-body algorithm: forward dynamics q̈ = M⁻¹(τ − C q̇ − g) in O(n) (Featherstone).

In the twist convention V = (ω, v), with X_i = Ad_{T_{i,i-1}} (6x6) and A_i = (a_i, 0):
  forward:  V_i = X_i V_{i-1} + A_i q̇_i,  c_i = ad_{V_i} A_i q̇_i,  p_i = −ad_{V_i}ᵀ G_i V_i
  backward: U_i = I^A_i A_i,  D_i = A_iᵀ U_i + armature_i,  u_i = τ_i − A_iᵀ p^A_i
            I^A_{i-1} += X_iᵀ (I^A_i − U_i U_iᵀ / D_i) X_i
            p^A_{i-1} += X_iᵀ (p^A_i + (I^A_i − U_i U_iᵀ/D_i) c_i + U_i u_i / D_i)
  forward:  a'_i = X_i a_{i-1} + c_i,  q̈_i = (u_i − U_iᵀ a'_i) / D_i,  a_i = a'_i + A_i q̈_i
with a_0 = (0, −g).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from .chain import Chain
from .kinematics import joint_transforms
from .rnea import GRAVITY
from .spatial import Inertia, Transform, ad, ad_star


def _X(T: Transform) -> ca.SX:
    """Ad_{T⁻¹} as a 6x6 matrix: parent twist coordinates → child coordinates."""
    Rt = T.R.T
    X = ca.SX.zeros(6, 6)
    X[:3, :3] = Rt
    X[3:, 3:] = Rt
    X[3:, :3] = -ca.mtimes(Rt, ca.skew(ca.SX(T.p)))
    return X


def aba(chain: Chain, q, qd, tau, *, bodies: Sequence[Inertia] | None = None,
        armature=None, gravity=GRAVITY) -> ca.SX:
    bodies = chain.bodies if bodies is None else bodies
    armature = chain.armature if armature is None else armature
    n = chain.n
    Ts = joint_transforms(chain, q)
    Xs = [_X(T) for T in Ts]
    zero = ca.SX.zeros(3, 1)
    w, v = zero, zero
    IA, pA, c, S = [], [], [], []
    for i in range(n):
        A = ca.DM(chain.axes[i])
        w, v = Ts[i].twist_to_child(w, v)
        cw, cv = ad(w, v, A * qd[i], zero)
        w = w + A * qd[i]
        hm, hf = bodies[i].momentum(w, v)
        bm, bf = ad_star(w, v, hm, hf)
        IA.append(bodies[i].matrix())
        pA.append(ca.vertcat(bm, bf))
        c.append(ca.vertcat(cw, cv))
        S.append(ca.vertcat(A, zero))
    U, D, u = [None] * n, [None] * n, [None] * n
    for i in reversed(range(n)):
        U[i] = ca.mtimes(IA[i], S[i])
        D[i] = ca.dot(S[i], U[i]) + armature[i]
        u[i] = tau[i] - ca.dot(S[i], pA[i])
        if i > 0:
            Ia = IA[i] - ca.mtimes(U[i], U[i].T) / D[i]
            pa = pA[i] + ca.mtimes(Ia, c[i]) + U[i] * (u[i] / D[i])
            IA[i - 1] = IA[i - 1] + ca.mtimes([Xs[i].T, Ia, Xs[i]])
            pA[i - 1] = pA[i - 1] + ca.mtimes(Xs[i].T, pa)
    a = ca.vertcat(zero, ca.SX(-gravity)) if gravity is not None else ca.SX.zeros(6, 1)
    qdd = []
    for i in range(n):
        a = ca.mtimes(Xs[i], a) + c[i]
        qdd_i = (u[i] - ca.dot(U[i], a)) / D[i]
        a = a + S[i] * qdd_i
        qdd.append(qdd_i)
    return ca.vertcat(*qdd)
