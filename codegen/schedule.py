"""The order of a generated function's statements, chosen for fewer register spills.

The emitted C is straight-line code, and the C compiler keeps its statement order closely
when it allocates registers; with more live values than floating-point registers (16 on the
Cortex-M7's FPv5-D16, 16 on x86-64's SSE2) the rest go to the stack and back, one load or
store each. CasADi's depth-first order computes many values long before their use. `schedule`
reorders the instruction list with a greedy list scheduler: of the instructions whose
operands are ready, it takes the one that frees the most values (operands at their last use)
less the ones it makes live (its result, and an input or constant loaded for it just before),
the earliest in CasADi's order on a tie; a store to an output goes out as soon as its value is
ready. It runs twice, counting the inputs and constants it loads as values made live and not
counting them (they sit in memory already: neither target stores them to free a register),
and keeps the order with the less spill traffic in a model of the register allocator
(`spill_traffic`: 16 registers, Belady's eviction). Neither order is the better one
everywhere: on the default arm not counting the loads takes 51 Cortex-M7 instructions and 59
x86-64 ones off the TvUDE step, and counting them 164 and 106 off the PD step; the model picks
the better of the two in both cases (tools/m7_count.py; callgrind). The work registers are
then reassigned, each free again after its value's last use.

Only the order changes: every instruction is the same IEEE operation on the same operands,
so the results are bit for bit those of CasADi's order (tests/test_schedule.py).
"""

from __future__ import annotations

import heapq
from dataclasses import replace

import casadi as ca

from .emit import Program, Step

LOADS = (ca.OP_INPUT, ca.OP_CONST, ca.OP_PARAMETER)


def operands(prog: Program) -> list[tuple[int, ...]]:
    """For each instruction, the instructions whose results it reads (a work register means
    the value last written to it)."""
    last_write: dict[int, int] = {}
    out = []
    for k, s in enumerate(prog.steps):
        if s.op == ca.OP_OUTPUT:
            out.append((last_write[s.args[0]],))
            continue
        out.append(() if s.op in LOADS else tuple(last_write[a] for a in s.args))
        last_write[s.out[0]] = k
    return out


REGISTERS = 16  # floating-point registers: the Cortex-M7's FPv5-D16 and x86-64's SSE2 alike


def schedule(prog: Program) -> Program:
    """`prog` with its instructions reordered for fewer spills (module docstring): of the
    two greedy orders, the one with the less spill traffic by `spill_traffic`."""
    args = operands(prog)
    lazy = [s.op in LOADS for s in prog.steps]
    orders = [_greedy(prog, args, lazy, count_loads) for count_loads in (True, False)]
    best = min(orders, key=lambda order: spill_traffic(args, lazy, order))  # first on a tie
    return _with_registers(prog, args, best)


def _greedy(prog: Program, args: list[tuple[int, ...]], lazy: list[bool],
            count_loads: bool) -> list[int]:
    """The list scheduler's order; `count_loads`: an input or constant loaded for an
    instruction counts as a value it makes live."""
    n = len(args)
    users: list[set[int]] = [set() for _ in range(n)]
    for k, a in enumerate(args):
        for v in a:
            users[v].add(k)
    waiting = [len({v for v in a if not lazy[v]}) for a in args]
    uses_left = [len(u) for u in users]
    placed = [False] * n
    order: list[int] = []
    ready = [k for k in range(n) if not lazy[k] and waiting[k] == 0]

    def gain(k: int) -> tuple[int, int]:
        a = set(args[k])
        freed = sum(1 for v in a if not lazy[v] and uses_left[v] == 1)
        loaded = sum(1 for v in a if lazy[v] and not placed[v]) if count_loads else 0
        result = 0 if prog.steps[k].op == ca.OP_OUTPUT else 1
        return freed - loaded - result, -k

    while ready:
        k = max(ready, key=gain)
        ready.remove(k)
        for v in args[k]:
            if lazy[v] and not placed[v]:
                placed[v] = True
                order.append(v)
        placed[k] = True
        order.append(k)
        for v in set(args[k]):
            uses_left[v] -= 1
        for u in sorted(users[k]):
            waiting[u] -= 1
            if waiting[u] == 0:
                ready.append(u)
    if not all(placed[k] for k in range(n) if not lazy[k]):  # an acyclic list has none left
        raise AssertionError(f"{prog.name}: instructions left unscheduled")
    return order


def spill_traffic(args: list[tuple[int, ...]], lazy: list[bool], order: list[int],
                  registers: int = REGISTERS) -> int:
    """The loads and stores a register allocator needs beyond the first load of each input,
    with `registers` registers and Belady's rule (evict the value used again the latest): an
    evicted result costs a store and a reload, an evicted input or constant a reload only."""
    position = {k: i for i, k in enumerate(order)}
    uses: dict[int, list[int]] = {}
    for k in order:
        for v in dict.fromkeys(args[k]):
            uses.setdefault(v, []).append(position[k])
    cursor = dict.fromkeys(uses, 0)
    never = len(order)

    def next_use(v: int, after: int) -> int:
        u, i = uses.get(v, ()), cursor.get(v, 0)
        while i < len(u) and u[i] < after:
            i += 1
        if v in cursor:
            cursor[v] = i
        return u[i] if i < len(u) else never

    live: set[int] = set()
    stored: set[int] = set()
    loaded: set[int] = set()
    traffic = 0
    for i, k in enumerate(order):
        if lazy[k]:
            continue
        for v in dict.fromkeys(args[k]):
            if v not in live:
                traffic += 0 if lazy[v] and v not in loaded else 1
                loaded.add(v)
                live.add(v)
        live -= {v for v in args[k] if next_use(v, i + 1) == never}
        if k in uses:
            live.add(k)
        while len(live) > registers:
            far = max(live, key=lambda v: (next_use(v, i + 1), v))
            live.discard(far)
            if not lazy[far] and far not in stored:
                traffic += 1
                stored.add(far)
    return traffic


def _with_registers(prog: Program, args: list[tuple[int, ...]], order: list[int]) -> Program:
    """The instructions in `order` with the work registers reassigned: a register is free
    again after its value's last use (the lowest free one is taken)."""
    position = {k: i for i, k in enumerate(order)}
    last_use: dict[int, int] = {}
    for k in order:
        for a in args[k]:
            last_use[a] = max(last_use.get(a, -1), position[k])
    free: list[int] = []
    register: dict[int, int] = {}
    count = 0
    steps = []
    for i, k in enumerate(order):
        s = prog.steps[k]
        regs = tuple(register[a] for a in args[k])
        for a in set(args[k]):
            if last_use[a] == i:
                heapq.heappush(free, register[a])
        if s.op == ca.OP_OUTPUT:
            steps.append(Step(s.op, s.out, regs))
            continue
        if free:
            r = heapq.heappop(free)
        else:
            r, count = count, count + 1
        register[k] = r
        if k not in last_use:  # a result nothing reads
            heapq.heappush(free, r)
        steps.append(Step(s.op, (r, *s.out[1:]), s.args if s.op in LOADS else regs, s.const))
    return replace(prog, steps=tuple(steps), n_work=max(count, 1))
