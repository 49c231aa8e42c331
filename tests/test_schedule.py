"""The statement order of the generated steps (codegen/schedule.py): the same instructions
in another order, with the same results bit for bit as CasADi's own order. (What the order
buys, fewer Cortex-M7 instructions, is measured by tools/m7_count.py and bench_step.py.)"""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.controller import build_step
from tvude.codegen.emit import emit_python_function, program
from tvude.codegen.model import load_robot
from tvude.codegen.schedule import schedule


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _python(prog):
    env: dict = {}
    exec("from math import *\n_fmin = min\n_fmax = max\n" + emit_python_function(prog), env)
    return env[prog.name]


@pytest.mark.parametrize("controller, first", [("tvude", False), ("tvude", True),
                                               ("ude", False), ("pd", None)])
def test_reordered_step_gives_the_same_bits(robot, controller, first):
    f = build_step(robot, controller, first=first)
    original, ordered = program(f), schedule(program(f))
    assert sorted(s.op for s in original.steps) == sorted(s.op for s in ordered.steps)
    assert [s.op for s in original.steps] != [s.op for s in ordered.steps]
    run_a, run_b = _python(original), _python(ordered)
    rng = np.random.default_rng(7)
    for _ in range(20):
        ins = [list(rng.uniform(-2, 2, n)) for n in original.in_sizes]
        ins[original.in_names.index("p")] = list(rng.uniform(0.1, 3, original.in_sizes[
            original.in_names.index("p")]))
        outs_a = [[0.0] * n for n in original.out_sizes]
        outs_b = [[0.0] * n for n in original.out_sizes]
        run_a(*ins, *outs_a)
        run_b(*ins, *outs_b)
        assert np.array_equal(np.array(sum(outs_a, [])).view(np.int64),
                              np.array(sum(outs_b, [])).view(np.int64))


def test_the_c_core_uses_the_order(robot):
    from tvude.codegen.core import Core

    core = Core.build(robot)
    f = build_step(robot, "tvude", first=False)
    assert core.programs["tvude_step"].steps == schedule(program(f)).steps
