"""The Christoffel-consistent Coriolis matrix C(q, q̇) of eq. (3).

C z comes from the bilinear RNEA (`rnea.rnea_bilinear` at ż = 0, no gravity), which is linear in
z; C is its Jacobian in z, exact because the map is linear. It satisfies Ṁ = C + Cᵀ (the
property behind eq. 8 and the proof of Theorem 2) and
C_ij = Σ_k Γ_ijk q̇_k, Γ_ijk = ½(∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i).
"""

from __future__ import annotations

import casadi as ca

from .chain import Chain
from .rnea import rnea_bilinear


def coriolis_matrix(chain: Chain, q, qd, **kw) -> ca.SX:
    z = ca.SX.sym("z", chain.n)
    zero = ca.SX.zeros(chain.n, 1)
    Cz = rnea_bilinear(chain, q, qd, z, zero, gravity=None, **kw)
    return ca.jacobian(Cz, z)
