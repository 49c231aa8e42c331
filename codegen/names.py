"""The names that cross from Python into C and MicroPython, defined once.

The controller modes, the core's status bits, its diagnostics, the Coriolis factorisations and
the IK's status bits are written here and nowhere else: the generators emit them into the
templates' marked places (tvude.h, the portable tvude_controller.py, the MicroPython module
modtvude.c, the IK's header) and Python code uses the enums (`Status.SAFE`, never 0x02).

Rule for a new boundary (a DBC signal set, MAVLink messages, firmware constants): its names go
in a module like this one in codegen/, as enums or tuples with their docs, and every side
of the boundary is generated from it.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

from .spec import Check

MARK = "@TVUDE_NAMES@"  # the line of a template that the generator fills in


def enum_of(kind: type, name: str, table, doc: str):
    """The `kind` (IntEnum or IntFlag) `name` of a table of (name, value, meaning) rows, the
    form every boundary table here takes; `doc` says where its values go."""
    enum = kind(name, [(row[0], row[1]) for row in table])
    enum.__doc__ = doc
    return enum


# the controllers, in the order of their mode numbers
CONTROLLERS = ("tvude", "ude", "pd")
REPORT_ORDER = tuple(reversed(CONTROLLERS))  # tables and figures: the baseline first
Mode = IntEnum("Mode", [(c.upper(), i) for i, c in enumerate(CONTROLLERS)])
Mode.__doc__ = "tvude_set_mode's argument (enum tvude_mode in tvude.h)."

# the status word of tvude_step: name, bit, meaning
STATUS_BITS: tuple[tuple[str, int, str], ...] = (
    ("SATURATED", 0x01, "at least one joint hit tau_max this step"),
    ("SAFE", 0x02, "in the safe state (latched until tvude_reset)"),
    ("BAD_INPUT", 0x04, "a measurement or setpoint was NaN/Inf (latched)"),
    ("BAD_OUTPUT", 0x08, "the control law gave NaN/Inf (latched)"),
    ("BAD_PARAMS", 0x10, "tvude_set_params refused a parameter set (latched)"),
)
Status = enum_of(IntFlag, "Status", STATUS_BITS,
                 "The status word tvude_step returns (TVUDE_* in tvude.h).")

# the diagnostics of a step, n values each, in this order (TVUDE_DIAG_* in tvude_gen.h)
DIAG = ("e", "S", "d_hat", "kappa", "sat")

# the working precisions of the generated core (tvude_real)
PRECISIONS = ("double", "single")

# the factorisations of C(q, q̇) the torque law can use (`torque_law.CORIOLIS`)
CORIOLIS = ("slotine-li", "christoffel")

# the forms of the gain K of eq. (17): diag(κ), or M̂(q) diag(κ) (κ then in 1/s)
GAIN_FORMS = ("diagonal", "inertia")

# the status word of tvude_ik_step: name, bit, meaning
IK_STATUS_BITS: tuple[tuple[str, int, str], ...] = (
    ("POS_LIMIT", 0x01, "a joint's velocity is bounded by its position limit"),
    ("VEL_LIMIT", 0x02, "a joint runs at its velocity limit"),
    ("OUTSIDE", 0x04, "the joint position is outside its limits (moving back inside)"),
    ("TRACKING", 0x08, "the pose error is above tolerance (the path is not followed)"),
    ("SINGULAR", 0x10, "near a singularity (smallest singular value below threshold)"),
    ("MAXITER", 0x20, "the QP hit its iteration cap (best feasible point used)"),
    ("ACC_LIMIT", 0x100, "a joint's velocity change is bounded by its acceleration limit"),
    ("BAD_INPUT", 0x40, "NaN/Inf in the joint position or the reference: held still"),
    ("BAD_OUTPUT", 0x80, "the step failed numerically: held still"),
)
IKStatus = enum_of(IntFlag, "IKStatus", IK_STATUS_BITS,
                   "The status word tvude_ik_step returns (TVUDE_IK_* in tvude_ik_gen.h).")


def fill(template: str, lines: list[str]) -> str:
    """The template with its marked line replaced by `lines` (the mark must stand once)."""
    out = template.splitlines(keepends=True)
    marked = [i for i, line in enumerate(out) if MARK in line]
    if len(marked) != 1:
        raise ValueError(f"the template has {len(marked)} lines marked {MARK}, not one")
    i = marked[0]
    return "".join(out[:i]) + "".join(line + "\n" for line in lines) + "".join(out[i + 1:])


def c_core_names() -> list[str]:
    """tvude.h: the mode enum and the status bits."""
    modes = ", ".join(f"TVUDE_MODE_{m.name} = {m.value}" for m in Mode)
    return [f"enum tvude_mode {{ {modes} }};", "", "/* status word returned by tvude_step */",
            *(f"#define {'TVUDE_' + name:<17} 0x{bit:02x}u /* {doc} */"
              for name, bit, doc in STATUS_BITS)]


def python_core_names() -> list[str]:
    """tvude_controller.py (portable): modes, status bits and the parameter check codes."""
    return ([f"MODE_{m.name} = {m.value}" for m in Mode]
            + [f"{name} = 0x{bit:02x}" for name, bit, _ in STATUS_BITS]
            + [f"CHECK_{c.name} = {c.value}" for c in Check if c != Check.ANY])


def micropython_module_names() -> list[str]:
    """modtvude.c's module table: the same constants under the same names."""
    names = [f"MODE_{m.name}" for m in Mode] + [name for name, _, _ in STATUS_BITS]
    return [f"    {{ MP_ROM_QSTR(MP_QSTR_{name}), MP_ROM_INT(TVUDE_{name}) }}," for name in names]


def c_ik_status() -> list[str]:
    """tvude_ik_gen.h: the IK's status bits."""
    return [f"#define TVUDE_IK_{name} 0x{bit:02x}u /* {doc} */"
            for name, bit, doc in IK_STATUS_BITS]
