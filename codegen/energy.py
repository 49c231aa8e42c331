"""Kinetic and potential energy: T = ½ q̇ᵀ M q̇ = ½ q̇ᵀ P, U = −Σ_i m_i gᵀ c_i (base frame)."""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from .chain import Chain
from .kinematics import frames_in_base
from .momentum import momentum_terms
from .rnea import GRAVITY
from .spatial import Inertia


def kinetic_energy(chain: Chain, q, qd, **kw) -> ca.SX:
    P, _ = momentum_terms(chain, q, qd, **kw)
    return 0.5 * ca.dot(qd, P)


def potential_energy(chain: Chain, q, *, bodies: Sequence[Inertia] | None = None,
                     gravity=GRAVITY) -> ca.SX:
    bodies = chain.bodies if bodies is None else bodies
    U = 0
    for T, body in zip(frames_in_base(chain, q), bodies, strict=True):
        first_moment = ca.mtimes(T.R, ca.SX(body.h)) + body.m * T.p  # m c in the base frame
        U = U - ca.dot(ca.DM(gravity), first_moment)
    return U
