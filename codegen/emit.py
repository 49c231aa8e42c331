"""Emitters: a CasADi SX function as straight-line C99 or (Micro)Python.

Both walk the same instruction list of the SX function (after common-subexpression
elimination and CasADi's register allocation), so the C core and the portable MicroPython
step are the same computation in the same order. No loops, no branches, no memory besides
the arguments and a fixed set of local scalars: the generated function uses static memory
only and its run time does not depend on the data.

Precision: ``double``, or ``single`` — float literals and the f-suffixed maths functions
(``sinf``, ``cosf``, …), so nothing is silently done in double.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

# operator → (C format, Python format); arguments are {0}, {1}
_BINARY = {
    ca.OP_ADD: ("{0} + {1}", "{0} + {1}"),
    ca.OP_SUB: ("{0} - {1}", "{0} - {1}"),
    ca.OP_MUL: ("{0} * {1}", "{0} * {1}"),
    ca.OP_DIV: ("{0} / {1}", "{0} / {1}"),
    ca.OP_LT: ("({0} < {1}) ? ONE : ZERO", "1.0 if {0} < {1} else 0.0"),
    ca.OP_LE: ("({0} <= {1}) ? ONE : ZERO", "1.0 if {0} <= {1} else 0.0"),
    ca.OP_EQ: ("({0} == {1}) ? ONE : ZERO", "1.0 if {0} == {1} else 0.0"),
    ca.OP_NE: ("({0} != {1}) ? ONE : ZERO", "1.0 if {0} != {1} else 0.0"),
    ca.OP_AND: ("({0} != ZERO && {1} != ZERO) ? ONE : ZERO", "1.0 if {0} and {1} else 0.0"),
    ca.OP_OR: ("({0} != ZERO || {1} != ZERO) ? ONE : ZERO", "1.0 if {0} or {1} else 0.0"),
    ca.OP_IF_ELSE_ZERO: ("({0} != ZERO) ? {1} : ZERO", "{1} if {0} else 0.0"),
    ca.OP_FMIN: ("tvude_min({0}, {1})", "_fmin({0}, {1})"),
    ca.OP_FMAX: ("tvude_max({0}, {1})", "_fmax({0}, {1})"),
    ca.OP_POW: ("FN(pow)({0}, {1})", "{0} ** {1}"),
    ca.OP_CONSTPOW: ("FN(pow)({0}, {1})", "{0} ** {1}"),
    ca.OP_ATAN2: ("FN(atan2)({0}, {1})", "atan2({0}, {1})"),
    ca.OP_COPYSIGN: ("FN(copysign)({0}, {1})", "_copysign({0}, {1})"),
}
_UNARY = {
    ca.OP_ASSIGN: ("{0}", "{0}"),
    ca.OP_NEG: ("-{0}", "-{0}"),
    ca.OP_SQ: ("{0} * {0}", "{0} * {0}"),
    ca.OP_TWICE: ("{0} + {0}", "{0} + {0}"),
    ca.OP_INV: ("ONE / {0}", "1.0 / {0}"),
    ca.OP_NOT: ("({0} == ZERO) ? ONE : ZERO", "0.0 if {0} else 1.0"),
    ca.OP_SIN: ("TVUDE_SIN({0})", "sin({0})"),
    ca.OP_COS: ("TVUDE_COS({0})", "cos({0})"),
    ca.OP_TAN: ("FN(tan)({0})", "tan({0})"),
    ca.OP_SQRT: ("FN(sqrt)({0})", "sqrt({0})"),
    ca.OP_EXP: ("FN(exp)({0})", "exp({0})"),
    ca.OP_EXPM1: ("FN(expm1)({0})", "expm1({0})"),
    ca.OP_LOG: ("FN(log)({0})", "log({0})"),
    ca.OP_FABS: ("FN(fabs)({0})", "abs({0})"),
    ca.OP_TANH: ("FN(tanh)({0})", "tanh({0})"),
    ca.OP_ATAN: ("FN(atan)({0})", "atan({0})"),
    ca.OP_SIGN: ("(({0} > ZERO) ? ONE : (({0} < ZERO) ? -ONE : {0}))",
                 "(1.0 if {0} > 0.0 else (-1.0 if {0} < 0.0 else {0}))"),
}
_FREE = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER}

# what emitted C needs besides FN, ZERO, ONE and the trigonometry: min and max inline, not the
# C library's fmin/fmax, because a call in straight-line code makes the compiler spill every
# live floating-point register around it (≈ 9 % of the control step). On finite operands
# they agree with fmin/fmax. With a NaN they return the first operand (NaN or not), where
# fmin/fmax would drop the NaN: the generated steps clamp the computed value as the first
# operand (CasADi keeps the operand order), so a NaN command reaches the callers' output
# checks instead of turning into a limit. The Python emitter's _fmin/_fmax do the same.
C_MIN_MAX = [
    "static inline tvude_real tvude_min(tvude_real a, tvude_real b) { return b < a ? b : a; }",
    "static inline tvude_real tvude_max(tvude_real a, tvude_real b) { return b > a ? b : a; }",
    "",
]


@dataclass(frozen=True)
class Step:
    op: int
    out: tuple[int, ...]
    args: tuple[int, ...]
    const: float = 0.0


@dataclass(frozen=True)
class Program:
    """The instruction list of an SX function, in evaluation order."""

    name: str
    in_names: tuple[str, ...]
    in_sizes: tuple[int, ...]
    out_names: tuple[str, ...]
    out_sizes: tuple[int, ...]
    n_work: int
    steps: tuple[Step, ...]

    @property
    def n_ops(self) -> int:
        return sum(s.op not in _FREE for s in self.steps)

    def trig_pairs(self) -> dict[int, int]:
        """Steps taking sin and cos of the same value, as {step index: pair number}: they
        share one argument reduction (`tvude_sincos`). Work registers are reused, so a value
        is identified by its register and how many times that register was written before."""
        version: dict[int, int] = {}
        seen: dict[tuple[int, int], dict[int, int]] = {}
        for k, st in enumerate(self.steps):
            if st.op in (ca.OP_SIN, ca.OP_COS):
                key = (st.args[0], version.get(st.args[0], 0))
                seen.setdefault(key, {}).setdefault(st.op, k)
            for w in (st.out[:1] if st.op != ca.OP_OUTPUT else ()):
                version[w] = version.get(w, 0) + 1
        pairs: dict[int, int] = {}
        for ops in seen.values():
            if len(ops) == 2:
                number = len(pairs) // 2
                pairs[ops[ca.OP_SIN]] = pairs[ops[ca.OP_COS]] = number
        return pairs


def program(f: ca.Function) -> Program:
    if not f.is_a("SXFunction"):
        raise TypeError(f"{f.name()}: only SX functions can be emitted")
    steps = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        const = float(f.instruction_constant(k)) if op == ca.OP_CONST else 0.0
        if op not in _FREE and op not in _BINARY and op not in _UNARY:
            raise NotImplementedError(f"{f.name()}: operator {op} has no emitter")
        steps.append(Step(op, tuple(f.instruction_output(k)), tuple(f.instruction_input(k)),
                          const))
    dense = [f.sparsity_in(i).is_dense() for i in range(f.n_in())]
    dense += [f.sparsity_out(i).is_dense() for i in range(f.n_out())]
    if not all(dense):
        raise ValueError(f"{f.name()}: inputs and outputs must be dense vectors")
    return Program(f.name(), tuple(f.name_in()), tuple(f.nnz_in(i) for i in range(f.n_in())),
                   tuple(f.name_out()), tuple(f.nnz_out(i) for i in range(f.n_out())),
                   f.sz_w(), tuple(steps))


def c_literal(value: float, single: bool) -> str:
    """The shortest literal that reads back as the same double (or float, with suffix f)."""
    if not np.isfinite(value):
        raise ValueError(f"non-finite constant {value} in generated code")
    text = str(np.float32(value)) if single else repr(float(value))
    if "." not in text and "e" not in text:
        text += ".0"
    return text + ("f" if single else "")


def emit_c_function(prog: Program, prefix: str, single: bool) -> tuple[str, str]:
    """(prototype, definition) of the C function for `prog`."""
    params = [f"const tvude_real *{n}" for n in prog.in_names]
    params += [f"tvude_real *{n}" for n in prog.out_names]
    proto = f"void {prefix}{prog.name}({', '.join(params)})"
    lines = [proto + " {"]
    pairs = prog.trig_pairs()
    names = [f"w{i}" for i in range(prog.n_work)]
    names += [f"{t}{i}" for i in sorted(set(pairs.values())) for t in ("s", "c")]
    for i in range(0, len(names), 12):
        lines.append("  tvude_real " + ", ".join(names[i:i + 12]) + ";")
    for n in prog.in_names:
        lines.append(f"  (void){n};")
    done: set[int] = set()
    for k, s in enumerate(prog.steps):
        if k in pairs:
            i = pairs[k]
            if i not in done:
                lines.append(f"  tvude_sincos(w{s.args[0]}, &s{i}, &c{i});")
                done.add(i)
            lines.append(f"  w{s.out[0]} = {'s' if s.op == ca.OP_SIN else 'c'}{i};")
        elif s.op == ca.OP_INPUT:
            lines.append(f"  w{s.out[0]} = {prog.in_names[s.args[0]]}[{s.args[1]}];")
        elif s.op == ca.OP_OUTPUT:
            lines.append(f"  {prog.out_names[s.out[0]]}[{s.out[1]}] = w{s.args[0]};")
        elif s.op == ca.OP_CONST:
            lines.append(f"  w{s.out[0]} = {c_literal(s.const, single)};")
        else:
            fmt = (_UNARY.get(s.op) or _BINARY[s.op])[0]
            lines.append(f"  w{s.out[0]} = {fmt.format(*(f'w{a}' for a in s.args))};")
    lines.append("}")
    return proto + ";", "\n".join(lines)


def emit_python_function(prog: Program) -> str:
    """A Python function ``name(in..., out...)`` writing into the given output sequences."""
    args = ", ".join(list(prog.in_names) + list(prog.out_names))
    lines = [f"def {prog.name}({args}):"]
    for s in prog.steps:
        if s.op == ca.OP_INPUT:
            lines.append(f"    w{s.out[0]} = {prog.in_names[s.args[0]]}[{s.args[1]}]")
        elif s.op == ca.OP_OUTPUT:
            lines.append(f"    {prog.out_names[s.out[0]]}[{s.out[1]}] = w{s.args[0]}")
        elif s.op == ca.OP_CONST:
            lines.append(f"    w{s.out[0]} = {float(s.const)!r}")
        else:
            fmt = (_UNARY.get(s.op) or _BINARY[s.op])[1]
            lines.append(f"    w{s.out[0]} = {fmt.format(*(f'w{a}' for a in s.args))}")
    if len(lines) == 1:
        lines.append("    pass")
    return "\n".join(lines)
