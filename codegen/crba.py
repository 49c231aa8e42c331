"""Composite-rigid-body algorithm: the joint-space mass matrix M(q) of eq. (3).

Backward over the bodies, the composite inertia of the subtree at joint i,
  Ic_i = G_i + Ad_{T_{i+1,i}}ᵀ Ic_{i+1} Ad_{T_{i+1,i}},
gives M_ii = A_iᵀ Ic_i A_i + armature_i and, carrying F = Ic_i A_i down the chain as a wrench,
M_ji = A_jᵀ F for j < i. The inertias stay in their 10 linear parameters (`Inertia.in_parent`).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from .chain import Chain
from .kinematics import joint_transforms
from .spatial import Inertia


def crba(chain: Chain, q, *, bodies: Sequence[Inertia] | None = None, armature=None) -> ca.SX:
    bodies = chain.bodies if bodies is None else bodies
    armature = chain.armature if armature is None else armature
    n = chain.n
    Ts = joint_transforms(chain, q)
    M = ca.SX.zeros(n, n)
    Ic = None
    for i in reversed(range(n)):
        Ic = bodies[i] if Ic is None else bodies[i] + Ic.in_parent(Ts[i + 1])
        A = ca.DM(chain.axes[i])
        m, f = Ic.momentum(A, ca.SX.zeros(3, 1))
        M[i, i] = ca.dot(A, m) + armature[i]
        for j in reversed(range(i)):
            m, f = Ts[j + 1].wrench_to_parent(m, f)
            M[j, i] = M[i, j] = ca.dot(ca.DM(chain.axes[j]), m)
    return M
