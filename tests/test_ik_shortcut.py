"""The IK step's shortcut for a QP with no active bound (templates/tvude_ik.c,
solve_unconstrained) against the same step built without it (-DTVUDE_IK_NO_SHORTCUT: every
QP through boxqp_solve_f / boxqp_rate_f), bit for bit, on moves where bounds bind and where
none does."""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.ik import BIT, NPAR, SOURCES, render
from tvude.codegen.toolchain import build_shared
from tvude.host.motion.cartesian_ik import CartesianIK
from tvude.host.motion.ik_library import IKLibrary, ik_flags
from tvude.host.motion.trajectory import CartesianLine, Hold, Trajectory

Q0 = np.array([0.3, 0.6, 0.9, 0.2, 0.7, 0.1])  # default arm
QP0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8])  # panda
FIELDS = ("q_des", "qd_des", "qdd_des", "status", "err", "sigma")


def _plan(robot, lib: IKLibrary, q0, delta, limits: dict, line: dict):
    ik = CartesianIK(robot, 1000.0, **limits)
    ctx = lib.context(np.zeros(robot.n))
    ctx.par[:], ctx.lim[:] = ik.ctx.par, ik.ctx.lim
    ik.lib, ik.ctx = lib, ctx
    T0 = np.asarray(robot.fk(q0), dtype=float)
    return ik.run(Trajectory([CartesianLine(T0, T0[:3, 3] + delta, **line), Hold(0.3)]), q0)


@pytest.mark.parametrize("case", ["free line", "elbow limit", "wrist singularity",
                                  "unreachable", "panda joint limit"])
def test_shortcut_gives_the_bits_of_the_box_qp(case, default_arm, panda, tmp_path):
    arm, q0 = (panda, QP0) if case.startswith("panda") else (default_arm, Q0)
    elbow, j1 = arm.q_max.copy(), arm.q_max.copy()
    elbow[min(2, arm.n - 1)], j1[0] = 1.6, 0.05
    delta, limits, line, bits = {
        "free line": ([0.10, -0.15, -0.10], {}, {}, 0),
        "elbow limit": ([-0.2, 0.05, -0.1], {"q_max": elbow}, {}, BIT["POS_LIMIT"]),
        "wrist singularity": ([-0.15, -0.05, -0.2], {}, {}, BIT["VEL_LIMIT"]),
        "unreachable": ([1.5, 0.0, 0.0], {}, {"duration": 1.0}, BIT["SINGULAR"]),
        "panda joint limit": ([0.0, 0.2, 0.0], {"q_max": j1}, {}, BIT["POS_LIMIT"]),
    }[case]
    files = render(arm)
    plans = []
    for extra in ((), ("-DTVUDE_IK_NO_SHORTCUT",)):
        path = build_shared(files, SOURCES, "ik", "the IK step", (*ik_flags(), *extra),
                            folder=tmp_path)
        plans.append(_plan(arm, IKLibrary(path, arm.n, NPAR), q0, np.array(delta), limits,
                           line))
    fast, full = plans
    seen = int(np.bitwise_or.reduce(full.status))
    assert seen & bits == bits  # the case binds what it is meant to (or, free: nothing)
    if not bits:
        assert seen & (BIT["POS_LIMIT"] | BIT["VEL_LIMIT"] | BIT["ACC_LIMIT"]) == 0
    for name in FIELDS:
        assert getattr(fast, name).tobytes() == getattr(full, name).tobytes(), name
