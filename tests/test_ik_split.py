"""The IK step's split rate (codegen/split.py: split_early; codegen/ik.py: build_ik_step_split)
against the unsplit functions it comes from, bit for bit, in CasADi and in the generated C."""

from __future__ import annotations

import ctypes

import casadi as ca
import numpy as np
import pytest
from test_ik_fast import _cases
from tvude.codegen.emit import program
from tvude.codegen.ik import build_ik_step_rate, build_ik_step_split, build_ik_step_terms
from tvude.codegen.split import split_early
from tvude.host.motion.ik_library import IKLibrary


def test_split_early_moves_only_the_early_work():
    """sin(a)·cos(a)·x + a²: the early part (sin, cos, their product, a²) goes to aux; the
    late function does one multiplication and one addition, and gives the same bits."""
    a, x = ca.SX.sym("a"), ca.SX.sym("x")
    f = ca.Function("f", [a, x], [ca.sin(a) * ca.cos(a) * x + a * a], ["a", "x"], ["y"])
    early, g = split_early(f, {"x"})
    assert early.name_in() == ["a"] and g.name_in() == ["a", "x", "aux"]
    assert program(g).n_ops == 2
    for av, xv in [(0.3, -1.7), (2.0, 5.0), (-1e-3, 1e3)]:
        assert float(g(av, xv, early(av))) == float(f(av, xv))


@pytest.mark.parametrize("arm", ["default_arm", "panda"])
def test_split_equals_the_step_terms_and_rate(arm, request):
    robot = request.getfixturevalue(arm)
    kin, rate_aux = build_ik_step_split(robot)
    terms, rate = build_ik_step_terms(robot), build_ik_step_rate(robot)
    assert program(rate_aux).n_ops < program(rate).n_ops
    for q, x, pose, tw, acc, par, lim in _cases(robot, 40, 11):
        got, ref = kin(q, pose, tw, par, lim), terms(q, pose, tw, par, lim)
        for a, b in zip(got[:8], ref, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
        ref_r = rate(q, x, pose, tw, acc, par, lim, ref[6], ref[7])
        got_r = rate_aux(q, x, pose, tw, acc, par, lim, got[6], got[7], got[8])
        for a, b in zip(got_r, ref_r, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_generated_split_equals_the_generated_unsplit(default_arm):
    """The C the step runs (ik_step_kin, ik_step_rate_aux) against the C of ik_step_terms and
    ik_step_rate, bit for bit."""
    n, lib = default_arm.n, IKLibrary.build(default_arm, oracles=True)
    naux = build_ik_step_split(default_arm)[0].nnz_out(8)
    fn = {k: getattr(lib.dll, f"tvude_ik_gen_{k}")
          for k in ("ik_step_terms", "ik_step_rate", "ik_step_kin", "ik_step_rate_aux")}

    def call(f, arrays):
        f(*[ctypes.c_void_p(a.ctypes.data) for a in arrays])

    moving = 0.0
    for q, x, pose, tw, acc, par, lim in _cases(default_arm, 100, 5):
        ins = [np.ascontiguousarray(a) for a in (q, pose, tw, par, lim)]
        sizes = (n * n, n, n, n, 6, 6 * n, 6 * n, 12)
        ref, got = [np.zeros(s) for s in sizes], [np.zeros(s) for s in sizes + (naux,)]
        call(fn["ik_step_terms"], ins + ref)
        call(fn["ik_step_kin"], ins + got)
        for a, b in zip(got[:8], ref, strict=True):
            assert a.tobytes() == b.tobytes()
        ins2 = [np.ascontiguousarray(a) for a in (q, x, pose, tw, acc, par, lim)] + ref[6:8]
        ref_r, got_r = [np.zeros(n) for _ in range(3)], [np.zeros(n) for _ in range(3)]
        call(fn["ik_step_rate"], ins2 + ref_r)
        call(fn["ik_step_rate_aux"], ins2 + [got[8]] + got_r)
        for a, b in zip(got_r, ref_r, strict=True):
            assert a.tobytes() == b.tobytes()
        moving = max(moving, float(np.abs(ref_r[0]).max()))
    assert moving > 1.0  # the check is not on zeros
