"""Split an SX function at the values that do not depend on some of its inputs.

`build_ik_step_rate` differentiates the QP's expressions, and forward-mode AD needs their
values too (J, V, so3_log's terms, …): the same values the IK step's terms function has just
computed. `split_early` takes them out: the instructions that depend only on the "early"
inputs and feed one that depends on a "late" input (or an output) become an `aux` vector, to
be computed where the early inputs are known; the function keeps only the late work, on
`aux` instead. Same instructions, in the same order, on the same values: the same bits.
"""

from __future__ import annotations

import casadi as ca

_FREE = (ca.OP_INPUT, ca.OP_CONST, ca.OP_PARAMETER)


def split_early(f: ca.Function, late: set[str]) -> tuple[ca.Function, ca.Function]:
    """(early, g): early, f's inputs not named in `late` → aux, the values g needs; g, f's
    inputs and "aux" (last) → f's outputs."""
    names = f.name_in()
    ins = [ca.SX.sym(n, f.nnz_in(i)) for i, n in enumerate(names)]
    late_in = {i for i, n in enumerate(names) if n in late}
    val: dict[int, ca.SX] = {}  # work register → its expression in `ins`
    is_late: dict[int, bool] = {}
    aux_keys: dict[int, int] = {}  # id of an early expression's node → its aux index
    aux: list[ca.SX] = []
    sym_of: list[ca.SX] = []
    outs = [[ca.SX(0)] * f.nnz_out(i) for i in range(f.n_out())]
    new: dict[int, ca.SX] = {}  # work register → its expression in g (ins + aux)

    def take(w: int) -> ca.SX:
        """The value of register w as g sees it: its late expression, or an early value."""
        if is_late[w]:
            return new[w]
        e = val[w]
        if e.is_symbolic() or e.is_constant():
            return e
        key = e.element_hash()
        if key not in aux_keys:
            aux_keys[key] = len(aux)
            aux.append(e)
            sym_of.append(ca.SX.sym(f"aux_{len(aux) - 1}"))
        return sym_of[aux_keys[key]]

    for k in range(f.n_instructions()):
        op, o, a = f.instruction_id(k), f.instruction_output(k), f.instruction_input(k)
        if op == ca.OP_INPUT:
            val[o[0]], is_late[o[0]] = ins[a[0]][a[1]], a[0] in late_in
            new[o[0]] = val[o[0]]
        elif op == ca.OP_CONST:
            val[o[0]], is_late[o[0]] = ca.SX(f.instruction_constant(k)), False
        elif op == ca.OP_OUTPUT:
            outs[o[0]][o[1]] = take(a[0])
        else:
            args = [val[w] for w in a]
            lt = any(is_late[w] for w in a)
            unary = len(a) == 1
            e = ca.SX.unary(op, args[0]) if unary else ca.SX.binary(op, *args)
            if lt:
                got = [take(w) for w in a]
                new[o[0]] = ca.SX.unary(op, got[0]) if unary else ca.SX.binary(op, *got)
            val[o[0]], is_late[o[0]] = e, lt
    aux_sym = ca.vertcat(*sym_of) if sym_of else ca.SX(0, 1)
    g = ca.Function(f.name(), ins + [aux_sym], [ca.vertcat(*v) for v in outs],
                    list(names) + ["aux"], list(f.name_out()), {"cse": True})
    early = ca.Function(f.name() + "_aux", [ins[i] for i in range(len(ins)) if i not in late_in],
                        [ca.vertcat(*aux) if aux else ca.SX(0, 1)],
                        [n for i, n in enumerate(names) if i not in late_in], ["aux"])
    return early, g
