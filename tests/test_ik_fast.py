"""The IK step's fast terms (codegen/ik.py: build_ik_step_terms / build_ik_step_rate, the rate
from the kinematics at q by the product of exponentials' derivative) against the AD of the FK
(build_ik_terms / build_ik_rate: the oracle), in CasADi and in the generated C."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tvude.codegen.ik import (
    build_ik_rate,
    build_ik_step_rate,
    build_ik_step_terms,
    build_ik_terms,
    default_par,
)
from tvude.host.motion.ik_library import IKLibrary


def _cases(robot, count: int, seed: int):
    rng = np.random.default_rng(seed)
    lim = np.concatenate([robot.q_min, robot.q_max, -robot.qd_max, robot.qd_max,
                          10 * robot.qd_max])
    par = default_par(1e-3)
    for _ in range(count):
        q, x = rng.uniform(-2, 2, robot.n), rng.uniform(-1, 1, robot.n)
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
        yield q, x, T.ravel(), rng.normal(size=6), rng.normal(size=6), par, lim


def _rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("arm", ["default_arm", "panda"])
def test_step_rate_equals_the_ad_of_the_fk(arm, request):
    """r, dlb, dub from (Js, R, p) equal forward-mode AD through the FK, to round-off; the
    step terms' QP outputs are the AD terms' exactly (the same expressions)."""
    robot = request.getfixturevalue(arm)
    terms, rate = build_ik_terms(robot), build_ik_rate(robot)
    fast_terms, fast_rate = build_ik_step_terms(robot), build_ik_step_rate(robot)
    worst_rate, moving = 0.0, 0.0
    for q, x, pose, tw, acc, par, lim in _cases(robot, 60, 3):
        ref, got = terms(q, pose, tw, par, lim), fast_terms(q, pose, tw, par, lim)
        for a, b in zip(got[:6], ref, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
        ref_r = rate(q, x, pose, tw, acc, par, lim)
        got_r = fast_rate(q, x, pose, tw, acc, par, lim, got[6], got[7])
        worst_rate = max(worst_rate, *(_rel(a, b) for a, b in zip(got_r, ref_r, strict=True)))
        moving = max(moving, float(np.abs(np.asarray(ref_r[0])).max()))
    assert moving > 1.0  # the check is not on zeros
    assert worst_rate < 1e-12


def test_generated_step_functions_equal_casadi(default_arm):
    """tvude_ik_gen_ik_step_terms / _ik_step_rate (our emitter's C) against CasADi."""
    n, lib = default_arm.n, IKLibrary.build(default_arm, oracles=True)
    terms, rate = build_ik_step_terms(default_arm), build_ik_step_rate(default_arm)
    cf = [getattr(lib.dll, f"tvude_ik_gen_{k}") for k in ("ik_step_terms", "ik_step_rate")]

    def ptrs(arrays):
        return [ctypes.c_void_p(a.ctypes.data) for a in arrays]

    worst = 0.0
    for q, x, pose, tw, acc, par, lim in _cases(default_arm, 100, 7):
        ins = [np.ascontiguousarray(a) for a in (q, pose, tw, par, lim)]
        outs = [np.zeros(s) for s in (n * n, n, n, n, 6, 6 * n, 6 * n, 12)]
        cf[0](*ptrs(ins + outs))
        worst = max(worst, *(_rel(a, b) for a, b in zip(outs, terms(*ins), strict=True)))
        ins2 = [np.ascontiguousarray(a) for a in (q, x, pose, tw, acc, par, lim, outs[6],
                                                   outs[7])]
        outs2 = [np.zeros(n) for _ in range(3)]
        cf[1](*ptrs(ins2 + outs2))
        worst = max(worst, *(_rel(a, b) for a, b in zip(outs2, rate(*ins2), strict=True)))
    assert worst < 1e-12
