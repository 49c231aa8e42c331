"""Recursive Newton–Euler algorithm on twists and wrenches (eq. 3), its bilinear form (the
Christoffel C) and its Slotine–Li form (the cheaper C of the torque law).

``rnea_bilinear(q, q̇, z, ż) = M(q) ż + C(q, q̇) z + g(q)`` with the Christoffel-consistent C.
It is the RNEA whose velocity-quadratic terms are polarised: wherever RNEA has a term B(V, V)
quadratic in the link twists, this pass has ½(B(V, W) + B(W, V)), with V from q̇ and W from z.
The result is bilinear and symmetric in (q̇, z) and equals C(q, q̇) q̇ at z = q̇ — the
Christoffel matrix is the only C with C(q, q̇) z = C(q, z) q̇, so this is it (cf. Niemeyer &
Slotine 1991; Echeandia & Wensing 2021). One O(n) pass gives M ż + C z + g at the cost of
about one and a half RNEAs; the torque law uses it with ``coriolis="christoffel"``.

Per body i, in its joint frame (Lynch & Park §8.3, frames at the joints):
  V_i = Ad_{T_{i,i-1}} V_{i-1} + A_i q̇_i,           W_i likewise with z
  V̇_i = Ad_{T_{i,i-1}} V̇_{i-1} + A_i ż_i + ½(ad_{V_i} A_i z_i + ad_{W_i} A_i q̇_i)
  F_i = G_i V̇_i − ½(ad_{V_i}ᵀ G_i W_i + ad_{W_i}ᵀ G_i V_i) + Ad_{T_{i+1,i}}ᵀ F_{i+1}
  τ_i = A_iᵀ F_i + armature_i ż_i
with V̇_0 = (0, −g): gravity enters as an upward acceleration of the base.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from .chain import Chain
from .kinematics import joint_transforms
from .spatial import Inertia, ad_star, cross

GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s², along −z of the base (the paper's convention)


def rnea_bilinear(chain: Chain, q, qd, z, zd, *, bodies: Sequence[Inertia] | None = None,
                  armature=None, gravity=GRAVITY) -> ca.SX:
    """M(q) ż + C(q, q̇) z + g(q); `bodies`, `armature` override the chain's (the plant's
    perturbed or symbolic ones); `gravity=None` leaves g out."""
    # The ½ of the polarised terms is folded into W: W is built from z/2 (it appears nowhere
    # else), which saves the halving of every bias term (≈ 70 operations on six joints).
    return _two_twist_pass(chain, q, qd, 0.5 * z, zd, bodies, armature, gravity, True)


def rnea_slotine_li(chain: Chain, q, qd, z, zd, *, bodies: Sequence[Inertia] | None = None,
                    armature=None, gravity=GRAVITY) -> ca.SX:
    """M(q) ż + C_SL(q, q̇) z + g(q) with the Slotine–Li factorisation of the Coriolis terms
    (the recursive form of Niemeyer & Slotine 1991):
      V_i = Ad V_{i-1} + A_i q̇_i,  W_i = Ad W_{i-1} + A_i z_i,
      Ȧ_i = Ad Ȧ_{i-1} + A_i ż_i + ad_{V_i} A_i z_i,
      F_i = G_i Ȧ_i − ad_{V_i}ᵀ G_i W_i + Ad_{T_{i+1,i}}ᵀ F_{i+1},  τ_i = A_iᵀ F_i + arm_i ż_i.
    Per body this is C z = Jᵀ(G J̇ z + B(V) J z) with B(V) = G ad_V − ad_Vᵀ G, which is skew,
    so C_SL + C_SLᵀ = Ṁ and C_SL q̇ is the Coriolis vector: the two properties the torque law
    of eq. (17) and its proof (eq. 18, Theorem 1) use. It is not the Christoffel C
    (`rnea_bilinear`: C z = C(q, z) q̇ as well), which is ≈ 200 operations dearer on six joints."""
    return _two_twist_pass(chain, q, qd, z, zd, bodies, armature, gravity, False)


def _two_twist_pass(chain: Chain, q, qd, z, zd, bodies, armature, gravity,
                    polarised: bool) -> ca.SX:
    """The RNEA with two twists, V from q̇ and W from z: polarised (the Christoffel C, W given
    from z/2) or Slotine–Li."""
    bodies = chain.bodies if bodies is None else bodies
    armature = chain.armature if armature is None else armature
    zero = ca.SX.zeros(3, 1)
    wV, vV, wW, vW, aw = zero, zero, zero, zero, zero
    av = ca.SX(-gravity) if gravity is not None else zero
    Ts = joint_transforms(chain, q)
    fwd = []
    for i, (T, a) in enumerate(zip(Ts, chain.axes, strict=True)):
        A = ca.DM(a)
        wV, vV = T.twist_to_child(wV, vV)
        wW, vW = T.twist_to_child(wW, vW)
        aw, av = T.twist_to_child(aw, av)
        if polarised:  # ½(ad_V A z + ad_W A q̇) = (ω_V z' + ω_W' q̇) × a, … (z' = z/2, W' = W/2)
            bw = cross(wV * z[i] + wW * qd[i], A)
            bv = cross(vV * z[i] + vW * qd[i], A)
        else:  # ad_V A z (A q̇_i × A z_i = 0)
            bw, bv = cross(wV * z[i], A), cross(vV * z[i], A)
        wV = wV + A * qd[i]
        wW = wW + A * z[i]
        aw, av = aw + A * zd[i] + bw, av + bv
        fwd.append((wV, vV, wW, vW, aw, av))
    tau = [None] * chain.n
    m_child, f_child = zero, zero
    for i in reversed(range(chain.n)):
        wV, vV, wW, vW, aw, av = fwd[i]
        G = bodies[i]
        m, f = G.momentum(aw, av)
        cm, cf = ad_star(wV, vV, *G.momentum(wW, vW))
        if polarised:
            c2m, c2f = ad_star(wW, vW, *G.momentum(wV, vV))
            cm, cf = cm + c2m, cf + c2f
        m, f = m + cm + m_child, f + cf + f_child
        tau[i] = ca.dot(ca.DM(chain.axes[i]), m) + armature[i] * zd[i]
        if i > 0:
            m_child, f_child = Ts[i].wrench_to_parent(m, f)
    return ca.vertcat(*tau)


def rnea(chain: Chain, q, qd, qdd, *, bodies: Sequence[Inertia] | None = None,
         armature=None, gravity=GRAVITY) -> ca.SX:
    """Inverse dynamics, eq. (3): τ = M(q) q̈ + C(q, q̇) q̇ + g(q) — the classical pass, which
    is `rnea_slotine_li` at z = q̇ (any valid C gives the same C q̇):
      V_i = Ad V_{i-1} + A_i q̇_i,  V̇_i = Ad V̇_{i-1} + ad_{V_i} A_i q̇_i + A_i q̈_i,
      F_i = G_i V̇_i − ad_{V_i}ᵀ G_i V_i + Ad_{T_{i+1,i}}ᵀ F_{i+1},  τ_i = A_iᵀ F_i + arm_i q̈_i."""
    # W is then V (CasADi's CSE merges the identical expressions: the same 592 operations on
    # the default arm as a pass of its own), ad_V A z the classical bias, −ad_Vᵀ G W −ad_Vᵀ G V
    return _two_twist_pass(chain, q, qd, qd, qdd, bodies, armature, gravity, False)


def gravity_torque(chain: Chain, q, **kw) -> ca.SX:
    """g(q) of eq. (3)."""
    zero = ca.SX.zeros(chain.n, 1)
    return rnea(chain, q, zero, zero, **kw)
