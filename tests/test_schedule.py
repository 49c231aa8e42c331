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


def _sum_of_products(count: int):
    """Σ x_i·y_i with every product formed first: `count` results live at once."""
    import casadi as ca

    x, y = ca.SX.sym("x", count), ca.SX.sym("y", count)
    return program(ca.Function("f", [x, y], [ca.sum1(x * y)]))


def test_spill_model_counts_stores_and_reloads():
    """No traffic when everything fits; a result evicted costs a store and a reload, an input
    evicted only its reload; and the first load of an input is not traffic."""
    from tvude.codegen.schedule import LOADS, operands, spill_traffic

    prog = _sum_of_products(6)
    args, lazy = operands(prog), [s.op in LOADS for s in prog.steps]
    order = list(range(len(prog.steps)))  # CasADi's order: the products one after another
    assert spill_traffic(args, lazy, order, registers=64) == 0
    # CasADi adds as it goes: the running sum and a product's two factors fit in three
    assert spill_traffic(args, lazy, order, registers=3) == 0
    # every product first, then the sum: six products do not fit in three registers
    products = [k for k, s in enumerate(prog.steps) if s.op == ca_op("MUL")]
    rest = [k for k in order if k not in products and not lazy[k]]
    loads = [k for k in order if lazy[k]]
    spread = loads + products + rest
    assert spill_traffic(args, lazy, spread, registers=3) > 0
    assert spill_traffic(args, lazy, spread, registers=8) == 0


def ca_op(name: str) -> int:
    import casadi as ca

    return getattr(ca, f"OP_{name}")


@pytest.mark.parametrize("controller", ["tvude", "ude", "pd"])
def test_the_order_kept_is_the_one_with_less_spill_traffic(robot, controller):
    from tvude.codegen.schedule import LOADS, _greedy, operands, spill_traffic

    prog = program(build_step(robot, controller, first=False))
    args, lazy = operands(prog), [s.op in LOADS for s in prog.steps]
    both = [spill_traffic(args, lazy, _greedy(prog, args, lazy, c)) for c in (True, False)]
    kept = schedule(prog)
    kept_args = operands(kept)
    kept_lazy = [s.op in LOADS for s in kept.steps]
    assert spill_traffic(kept_args, kept_lazy, list(range(len(kept.steps)))) == min(both)
    assert min(both) < spill_traffic(args, lazy, list(range(len(prog.steps))))  # CasADi's
