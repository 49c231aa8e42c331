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

import math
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
        else:
            lines.append(f"  {_statement(prog, s, 0, lambda v: c_literal(v, single))};")
    lines.append("}")
    return proto + ";", "\n".join(lines)


def _statement(prog: Program, s, lang: int, literal) -> str:
    """One instruction as a statement (no end): `lang` 0 is C, 1 Python (the column of
    _UNARY/_BINARY); `literal` writes a constant."""
    if s.op == ca.OP_INPUT:
        return f"w{s.out[0]} = {prog.in_names[s.args[0]]}[{s.args[1]}]"
    if s.op == ca.OP_OUTPUT:
        return f"{prog.out_names[s.out[0]]}[{s.out[1]}] = w{s.args[0]}"
    if s.op == ca.OP_CONST:
        return f"w{s.out[0]} = {literal(s.const)}"
    fmt = (_UNARY.get(s.op) or _BINARY[s.op])[lang]
    return f"w{s.out[0]} = {fmt.format(*(f'w{a}' for a in s.args))}"


def emit_python_function(prog: Program) -> str:
    """A Python function ``name(in..., out...)`` writing into the given output sequences."""
    args = ", ".join(list(prog.in_names) + list(prog.out_names))
    lines = [f"def {prog.name}({args}):"]
    for s in prog.steps:
        lines.append(f"    {_statement(prog, s, 1, lambda v: repr(float(v)))}")
    if len(lines) == 1:
        lines.append("    pass")
    return "\n".join(lines)


# -- the C preamble every generated file shares: precision macros and trigonometry ----------

# fdlibm's minimax kernels on [−π/4, π/4] (s_sin.c's k_sin.c S1–S6, k_cos.c C1–C6):
# sin r = r + r³ Σ S_i r^{2(i−1)}, cos r = 1 − r²/2 + r⁴ Σ C_i r^{2(i−1)}
FDLIBM_SIN = (-1.66666666666666324348e-01, 8.33333333332248946124e-03,
              -1.98412698298579493134e-04, 2.75573137070700676789e-06,
              -2.50507602534068634195e-08, 1.58969099521155010221e-10)
FDLIBM_COS = (4.16666666666666019037e-02, -1.38888888888741095749e-03,
              2.48015872894767294178e-05, -2.75573143513906633035e-07,
              2.08757232129817482790e-09, -1.13596475577881948265e-11)


def _trig(single: bool, pairs: bool, lone_sin: bool, lone_cos: bool) -> list[str]:
    """sin and cos from + − × only: the same bits on every IEEE-754 machine (the host, the
    Cortex-M7), independent of the C library, and faster than it. Reduction by a three-part
    π/2 (Cody–Waite; the products are exact for |x| < 1e6 rad, 1e3 in single precision),
    rounding by the 1.5·2^52 shifter, then kernels on [−π/4, π/4]: in double, fdlibm's minimax
    polynomials (k_sin.c, k_cos.c: degree 13 and 14, truncation below 2^−58, two terms fewer
    than Taylor series of the same accuracy); in single, Taylor series."""
    def lit(v):
        return c_literal(v, single)

    def taylor(powers):  # the coefficients of Σ (−1)^(i+1) r^k / k!
        return [(-1) ** (i + 1) / math.factorial(k) for i, k in enumerate(powers)]

    if single:
        p = ("1.5708008f", "-4.4535846e-06f", "-8.705516e-10f")
        sin_c, cos_c = taylor((3, 5, 7, 9)), taylor((2, 4, 6, 8, 10))
        limit, shifter, uint = "1e3f", "12582912.0f", "uint32_t"
    else:
        p = ("1.5707963267341256", "6.077100506303966e-11", "2.0222662487959506e-21")
        sin_c, cos_c = FDLIBM_SIN, (-0.5, *FDLIBM_COS)
        limit, shifter, uint = "1e6", "6755399441055744.0", "uint64_t"

    def horner(coefficients):  # c0 + x2 (c1 + x2 (…)), in x2 = r²
        expr = lit(coefficients[-1])
        for c in reversed(coefficients[:-1]):
            expr = f"{lit(c)} + x2 * ({expr})"
        return expr

    sincos = [
        "/* sin and cos of one argument from + - * only: identical bits on every IEEE-754",
        " * target (host, Cortex-M7) and no C library; error about an ulp. Meant for finite",
        f" * arguments below {limit} rad (the core's input guard sees to finiteness). */",
        "static inline void tvude_sincos(tvude_real x, tvude_real *s, tvude_real *c) {",
        f"    const tvude_real shifter = {shifter}; /* adding it rounds to an integer */",
        f"    tvude_real t = x * {lit(2 / math.pi)};",
        "    tvude_real big, k, r, x2, ks, kc;",
        f"    {uint} bits;",
        "    unsigned q;",
        f"    if (!(t > -{limit} && t < {limit})) t = ZERO; /* NaN or huge: stay defined */",
        "    big = t + shifter;",
        "    memcpy(&bits, &big, sizeof bits);",
        "    q = (unsigned)(bits & 3u); /* the quadrant: the integer's low bits */",
        "    k = big - shifter;",
        f"    r = ((x - k * {p[0]}) - k * {p[1]}) - k * {p[2]};",
        "    x2 = r * r;",
        f"    ks = r + r * x2 * ({horner(sin_c)});",
        f"    kc = ONE + x2 * ({horner(cos_c)});",
        "    /* two tests rather than a four-way switch: fewer branches and less code */",
        "    if (q & 1u) { /* quadrants 1 and 3: (sin, cos) = (cos r, -sin r) */",
        "        x2 = ks;",
        "        ks = kc;",
        "        kc = -x2;",
        "    }",
        "    if (q & 2u) { /* quadrants 2 and 3: both negated */",
        "        ks = -ks;",
        "        kc = -kc;",
        "    }",
        "    *s = ks;",
        "    *c = kc;",
        "}",
        "",
    ]
    def single_fn(name, part):
        return [f"static tvude_real tvude_{name}(tvude_real x) {{", "    tvude_real s, c;",
                "    tvude_sincos(x, &s, &c);", f"    return {part};", "}", ""]
    out = ["/* -DTVUDE_LIBM_TRIG builds the core on the C library's sin and cos instead */",
           "#ifdef TVUDE_LIBM_TRIG",
           "#define TVUDE_SIN(x) FN(sin)(x)", "#define TVUDE_COS(x) FN(cos)(x)",
           "#define tvude_sincos(x, s, c) (*(s) = FN(sin)(x), *(c) = FN(cos)(x))",
           "#else"]
    out += sincos if (pairs or lone_sin or lone_cos) else []
    out += single_fn("sin", "s") if lone_sin else []
    out += single_fn("cos", "c") if lone_cos else []
    out += ["#define TVUDE_SIN(x) tvude_sin(x)", "#define TVUDE_COS(x) tvude_cos(x)",
            "#endif", ""]
    return out


def c_preamble(programs: list[Program], single: bool) -> list[str]:
    """Includes, the precision's maths macros and the trigonometry the emitted functions use
    (shared by every generated C file: the control core and the plant)."""
    fn = "#define FN(name) name##f" if single else "#define FN(name) name"
    out = ['#include <math.h>', "#include <stdint.h>", "#include <string.h>", "",
           "/* maths functions of the working precision */", fn,
           "#define ZERO ((tvude_real)0)", "#define ONE ((tvude_real)1)", "", *C_MIN_MAX]
    trig = [(k in prog.trig_pairs(), st.op) for prog in programs
            for k, st in enumerate(prog.steps) if st.op in (ca.OP_SIN, ca.OP_COS)]
    out += _trig(single, pairs=any(p for p, _ in trig),
                 lone_sin=any(not p and op == ca.OP_SIN for p, op in trig),
                 lone_cos=any(not p and op == ca.OP_COS for p, op in trig))
    return out
