"""Forward kinematics by the product of exponentials (eq. 1) and the Jacobians.

Eq. (1), T = e^[S1]q1 … e^[Sn]qn N, is evaluated in its local form
T = X1 e^[A1]q1 X2 e^[A2]q2 … Xn e^[An]qn X_tip, where A_i = (a_i, 0) is joint i's screw in its
own frame and X_i the constant offsets: the same product (e^[S_i]q = M_i e^[A_i]q M_i⁻¹ with
M_i = X1…Xi), with each exponential a plain rotation about a (usually coordinate) axis, which
keeps the generated code short. `Chain.S` and `Chain.N` give the space form; the tests check
that both agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .chain import Chain
from .spatial import Transform, cross, rotation_about, rotation_cos_sin


@dataclass(frozen=True)
class JointAngles:
    """The joint angles given by their cosines and sines: every function of q here accepts it
    in place of q, so that several generated functions of one state share one evaluation of
    the trigonometry (the plant FMU's terms and d, docs/plant.md)."""

    c: ca.SX
    s: ca.SX


def joint_transforms(chain: Chain, q: ca.SX | JointAngles) -> list[Transform]:
    """T_{i-1,i}(q) = X_i e^{[A_i] q_i}: pose of joint frame i in joint frame i-1."""
    def rotation(i, a):
        if isinstance(q, JointAngles):
            return rotation_cos_sin(a, q.c[i], q.s[i])
        return rotation_about(a, q[i])
    return [Transform(ca.mtimes(ca.DM(X[:3, :3]), rotation(i, a)), ca.DM(X[:3, 3]))
            for i, (X, a) in enumerate(zip(chain.X, chain.axes, strict=True))]


def frames_in_base(chain: Chain, q: ca.SX) -> list[Transform]:
    """T_{0,i}(q) for every joint frame i."""
    out: list[Transform] = []
    for T in joint_transforms(chain, q):
        out.append(out[-1] @ T if out else T)
    return out


def tip_transform(chain: Chain) -> Transform:
    return Transform(ca.DM(chain.X_tip[:3, :3]), ca.DM(chain.X_tip[:3, 3]))


def fk(chain: Chain, q: ca.SX) -> ca.SX:
    """Eq. (1): the 4x4 pose of the tip link in the base frame."""
    return (frames_in_base(chain, q)[-1] @ tip_transform(chain)).matrix()


def jacobian_space(chain: Chain, q: ca.SX) -> ca.SX:
    """Space Jacobian, 6xn, rows (ω, v): column i is joint i's screw axis at the current q,
    S_i(q) = Ad_{e^[S1]q1…e^[S_{i-1}]q_{i-1}} S_i, and V_s = J_s q̇ with [V_s] = Ṫ T⁻¹."""
    cols = []
    for T, a in zip(frames_in_base(chain, q), chain.axes, strict=True):
        w = ca.mtimes(T.R, ca.DM(a))
        cols.append(ca.vertcat(w, cross(T.p, w)))
    return ca.horzcat(*cols)


def jacobian_body(chain: Chain, q: ca.SX) -> ca.SX:
    """Body Jacobian of the tip, 6xn, rows (ω, v) in the tip frame: J_b = Ad_{T⁻¹} J_s."""
    T = frames_in_base(chain, q)[-1] @ tip_transform(chain)
    Js = jacobian_space(chain, q)
    cols = []
    for i in range(chain.n):
        w, v = T.twist_to_child(Js[:3, i], Js[3:, i])
        cols.append(ca.vertcat(w, v))
    return ca.horzcat(*cols)
