"""The IK's position limit on the QP's own solution, with no clip behind it.

Eq. (2)'s bound q_min ≤ q + q̇Δt ≤ q_max, as the velocity damper (codegen/ik.py): the QP's q̇
must satisfy lb ≤ q̇ ≤ ub with
    ub = clip((q_max − m − q)/τ, q̇_min, q̇_max),   lb = clip((q_min + m − q)/τ, q̇_min, q̇_max).
Here the bounds are computed in numpy from the limits and the step's q, and the generated C
step's q̇_des is compared with them and with an independent QP solver (quadprog, on the same
cost H, f and the numpy bounds). The C step later clips q to [q_min, q_max]; q̇_des is what it
returns before that, so a loosened bound cannot hide behind the clip here.
"""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.ik import build_ik_terms
from tvude.host.motion.cartesian_ik import CartesianIK

RATE = 1000.0
Q0 = np.array([0.3, 0.6, 0.9, 0.2, 0.7, 0.1])
PUSH = 0.3  # rad: how far past the limit the reference pose lies


@pytest.fixture(scope="module")
def ik(default_arm):
    return CartesianIK(default_arm, RATE, qdd_max=np.inf)  # eq. (2) alone


def numpy_bounds(ik, q):
    o = ik.options
    hi = (ik.q_max - o.limit_margin - q) / o.limit_tau
    lo = (ik.q_min + o.limit_margin - q) / o.limit_tau
    return (np.clip(lo, ik.qd_min, ik.qd_max), np.clip(hi, ik.qd_min, ik.qd_max))


def qp_oracle(H, f, lb, ub):
    import quadprog

    n = f.size
    C = np.hstack([np.eye(n), -np.eye(n)])
    return quadprog.solve_qp(H, -f, C, np.concatenate([lb, -ub]))[0]


@pytest.mark.parametrize("joint, side", [(2, "upper"), (1, "lower"), (4, "upper")])
def test_qp_velocity_respects_the_position_damper(default_arm, ik, joint, side):
    q0 = Q0.copy()
    o = ik.options
    if side == "upper":
        q0[joint] = ik.q_max[joint] - o.limit_margin - 0.004
    else:
        q0[joint] = ik.q_min[joint] + o.limit_margin + 0.004
    target = q0.copy()
    target[joint] += PUSH if side == "upper" else -PUSH
    pose = np.asarray(default_arm.fk(target), dtype=float)
    terms = build_ik_terms(default_arm)
    par, lim = ik.ctx.par.copy(), ik.ctx.lim.copy()
    ik.reset(q0)
    worst_bound, worst_qp, active = 0.0, 0.0, 0
    for _ in range(40):
        q_des, qd_des, _, _ = (np.array(a) for a in ik.step(pose))
        lb, ub = numpy_bounds(ik, q_des)
        worst_bound = max(worst_bound, (qd_des - ub).max(), (lb - qd_des).max())
        H, f = (np.asarray(a).ravel() for a in terms(q_des, pose.ravel(), np.zeros(6), par,
                                                      lim)[:2])
        x = qp_oracle(H.reshape(6, 6), f, lb, ub)
        worst_qp = max(worst_qp, np.abs(x - qd_des).max())
        bound = ub[joint] if side == "upper" else lb[joint]
        active += int(abs(qd_des[joint] - bound) < 1e-12)
    assert worst_bound < 1e-12
    assert worst_qp < 1e-8
    assert active == 40  # the limit held the joint on every step
    # the joint closes in on the damped limit (exponentially, time constant τ), never past it
    gap = (ik.q_max[joint] - o.limit_margin - ik.q[joint] if side == "upper"
           else ik.q[joint] - ik.q_min[joint] - o.limit_margin)
    assert 0 < gap < 0.004 * np.exp(-0.04 / o.limit_tau) * 1.05
