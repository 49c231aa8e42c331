"""The flags the host's IK library is built with (host/motion/ik_library.py, ik_flags():
-march where the CPU has it) and AVX alone give the bits of the portable x86-64 build: the
instruction set changes no operation (no fused multiply-add, no reassociation)."""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.ik import NPAR, SOURCES, render
from tvude.codegen.toolchain import HOST_FLAGS, build_shared
from tvude.host.motion.cartesian_ik import CartesianIK
from tvude.host.motion.ik_library import IKLibrary, ik_flags
from tvude.host.motion.trajectory import CartesianLine, Hold, Trajectory

Q0 = np.array([0.3, 0.6, 0.9, 0.2, 0.7, 0.1])  # default arm
QP0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8])  # panda
FIELDS = ("q_des", "qd_des", "qdd_des", "status", "err", "sigma")
PORTABLE = (*HOST_FLAGS, "-funroll-loops")  # no -march: plain x86-64 (SSE2)


def _plan(robot, lib: IKLibrary, q0, delta):
    ik = CartesianIK(robot, 1000.0)
    ctx = lib.context(np.zeros(robot.n))
    ctx.par[:], ctx.lim[:] = ik.ctx.par, ik.ctx.lim
    ik.lib, ik.ctx = lib, ctx
    T0 = np.asarray(robot.fk(q0), dtype=float)
    return ik.run(Trajectory([CartesianLine(T0, T0[:3, 3] + delta), Hold(0.2)]), q0)


@pytest.mark.parametrize("arm", ["default_arm", "panda"])
def test_host_instruction_sets_give_the_portable_bits(arm, request, tmp_path):
    robot = request.getfixturevalue(arm)
    q0 = QP0 if arm == "panda" else Q0
    files = render(robot)
    plans = []
    for flags in (PORTABLE, (*PORTABLE, "-mavx"), ik_flags()):
        path = build_shared(files, SOURCES, "ik", "the IK step", flags, folder=tmp_path)
        plans.append(_plan(robot, IKLibrary(path, robot.n, NPAR), q0,
                           np.array([-0.15, -0.05, -0.2])))
    ref = plans[0]
    assert np.unique(ref.sigma).size > 500  # σ changes along the move: every term exercised
    for other in plans[1:]:
        for name in FIELDS:
            assert getattr(other, name).tobytes() == getattr(ref, name).tobytes(), name
