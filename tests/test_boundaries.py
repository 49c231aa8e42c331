"""Every name that crosses a boundary, read back on every side of it (codegen/names.py's rule:
each is defined once in codegen/ and every side generated from it; here each side, generated
or hand-written, is read as it stands and compared with the definition).

A table (Boundary) has its definition and its sides, each a function that returns the
table's {name: value} as that side has it, under the definition's names (a side with names
of its own maps them back: tvude_states.py's R_STOP is ARM_REASON's STOP). Every side must
have every name of the definition, with its value, and no other: a name renamed or
renumbered on one side fails here, with the table, the side and the names.

The firmware's code is a side too, by what it imports: each name it takes from a generated
module must be in that module (test_the_firmware_imports_only_what_the_generated_modules_have),
so a name renamed at its definition fails here and not only when an image is built.

The host is a side of the dialect's tables twice: pymavlink's module of the dialect (what the
link decodes with) and the supervisor's tables; the link's controller names too.

To add a table, or a side of one: a function returning {name: value} and an entry in
BOUNDARIES.
"""

from __future__ import annotations

import ast
import functools
import re
import struct
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from fw_fixtures import TESTS, firmware, skip_unless
from tvude.codegen import names, rig_protocol
from tvude.codegen.core import TEMPLATES
from tvude.codegen.mavlink import (
    CYCLE_REASONS,
    DIALECT,
    FIRMWARE_NAMES,
    check_dialect,
    default_dialect,
    render_firmware_codec,
    render_firmware_states,
)
from tvude.codegen.params import PARAMS
from tvude.codegen.rig_protocol import render_firmware_module
from tvude.codegen.spec import Check

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "firmware" / "app"
Table = dict[str, object]


# -- reading a side -----------------------------------------------------------------------------

def micropython_module(text: str, constants: bool = True) -> Table:
    """The upper-case names (constants=False: every public name) a generated MicroPython
    module defines, run here with const() as the identity."""
    code = text.replace("from micropython import const\n", "const = lambda x: x\n")
    space: dict = {}
    exec(compile(code, "<generated>", "exec"), space)
    return {k: v for k, v in space.items() if not k.startswith("_") and k != "const"
            and (k.isupper() or not constants)}


def xml_enum(enum: str) -> Table:
    """An enum of the dialect as the XML writes it (ElementTree: not mavparse, which the
    generators read it with), its entries' common prefix <ENUM>_ left off."""
    root = ET.parse(DIALECT).getroot()
    found = [e for e in root.iter("enum") if e.get("name") == enum]
    assert len(found) == 1, f"{DIALECT.name}: {len(found)} enums named {enum}"
    out = {}
    for entry in found[0].iter("entry"):
        name = entry.get("name")
        assert name.startswith(enum + "_"), name
        out[name[len(enum) + 1:]] = int(entry.get("value"), 0)
    return out


def firmware_states(enum: str) -> Table:
    """tvude_states.py's constants of `enum` (FIRMWARE_NAMES: ARM_REASON's are R_*, ARM_STATE's
    every other), under the dialect's names."""
    module = micropython_module(render_firmware_states())
    reason = FIRMWARE_NAMES["ARM_REASON"][1]
    if enum == "ARM_REASON":
        return {k.removeprefix(reason): v for k, v in module.items() if k.startswith(reason)}
    return {k: v for k, v in module.items() if not k.startswith(reason)}


def c_header_tvude_h() -> str:
    """tvude.h as generate_core writes it (its template filled from names.py)."""
    return names.fill((TEMPLATES / "tvude.h").read_text(), names.c_core_names())


def c_defines(text: str, prefix: str) -> Table:
    return {m[1]: int(m[2], 0) for m in
            re.finditer(rf"^#define\s+{prefix}(\w+)\s+(0x[0-9a-fA-F]+|\d+)u?\b", text, re.M)}


def c_modes() -> Table:
    body = re.search(r"enum tvude_mode \{([^}]*)\}", c_header_tvude_h())
    assert body, "tvude.h: no enum tvude_mode"
    return {m[1]: int(m[2]) for m in re.finditer(r"TVUDE_MODE_(\w+)\s*=\s*(\d+)", body[1])}


def portable_core() -> Table:
    """tvude_controller.py's constants (the portable core, its template filled in)."""
    text = names.fill((TEMPLATES / "tvude_controller.py").read_text(),
                      names.python_core_names())
    return {m[1]: int(m[2], 0) for m in
            re.finditer(r"^([A-Z][A-Z0-9_]*) = (0x[0-9a-f]+|\d+)$", text, re.M)}


def usermod_table(tmp: Path) -> Table:
    """The C module's table of constants (firmware/usermod.py fills it in): its Python name
    -> the value of the macro it exports, from tvude.h; a macro tvude.h lacks is None."""
    from tvude.firmware.usermod import install_usermod

    install_usermod(tmp)
    header = c_header_tvude_h()
    values = {**{f"TVUDE_MODE_{k}": v for k, v in c_modes().items()},
              **{f"TVUDE_{k}": v for k, v in c_defines(header, "TVUDE_").items()}}
    out = {}
    for src in sorted((tmp / "usermod" / "tvude").glob("*.c")):
        for m in re.finditer(r"MP_ROM_QSTR\(MP_QSTR_(\w+)\),\s*MP_ROM_INT\((TVUDE_\w+)\)",
                             src.read_text()):
            out[m[1]] = values.get(m[2])
    return out


def host_dialect(prefix: str) -> Table:
    """pymavlink's module of the dialect, as the host uses it (host/wire/mavlink_dialect.py):
    its constants `prefix`*, under the dialect's names less the prefix."""
    from tvude.host.wire.mavlink_dialect import dialect

    mav = dialect()
    return {k.removeprefix(prefix): getattr(mav, k) for k in dir(mav)
            if k.startswith(prefix) and not k.endswith("ENUM_END")}


def host_supervisor(what: str) -> Table:
    """host/run/supervisor.py's states, reasons, and the reasons it takes for one cycle's
    (not in LATCHED_REASONS)."""
    from tvude.host.run import supervisor as sv

    if what == "states":
        return dict(sv.FW_STATE)
    if what == "reasons":
        return {name: bit for bit, name in sv.REASON_NAMES.items()}
    return {name: bit for bit, name in sv.REASON_NAMES.items() if not bit & sv.LATCHED_REASONS}


def host_link_controllers() -> Table:
    """host/wire/link.py's controller names (ArmLink.command's argument), upper-cased."""
    from tvude.host.wire.link import CONTROLLERS

    return {k.upper(): v for k, v in CONTROLLERS.items()}


def fw_app_cycle_events() -> Table:
    """The reasons firmware/app/fw_app.py ORs into `self.events` (reported for the cycle, not
    latched), by their R_* names, with their values."""
    tree = ast.parse((APP / "fw_app.py").read_text())
    names_ = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.AugAssign) and isinstance(node.op, ast.BitOr) and \
                getattr(node.target, "attr", None) == "events":
            names_ |= {n.id for n in ast.walk(node.value) if isinstance(n, ast.Name)}
    reasons = firmware_states("ARM_REASON")
    return {n.removeprefix("R_"): reasons[n.removeprefix("R_")] for n in names_}


def fw_control_modes() -> Table:
    """fw_control.MODES, the core's modes in ARM_CONTROLLER's order (a SET_CONTROLLER's
    argument indexes it): {mode: its index}."""
    tree = ast.parse((APP / "fw_control.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] \
                == ["MODES"]:
            return {e.attr.removeprefix("MODE_"): i for i, e in enumerate(node.value.elts)}
    raise AssertionError("fw_control.py: no MODES")


def rig_definition() -> Table:
    """codegen/rig_protocol.py's tables, the header's offsets from its struct format."""
    out: Table = {"MAGIC": rig_protocol.MAGIC, "VERSION": rig_protocol.VERSION,
                  "MAX_DATA": rig_protocol.MAX_DATA, "FORMAT": rig_protocol.HEADER.format,
                  "HEADER_LEN": rig_protocol.HEADER.size,
                  "CLIENT_HELLO": rig_protocol.CLIENT_HELLO}
    codes = ""
    for name, code, _ in rig_protocol.FIELDS:
        out[f"AT_{name.upper()}"] = struct.calcsize("<" + codes)
        codes += code
    out.update({f"FLAG_{f.name}": f.value for f in rig_protocol.Flag})
    out.update({c.name: c.value for c in rig_protocol.Control})
    return out


def rig_python_api() -> Table:
    """What pack_datagram writes where: each field found at its offset in a packed datagram
    (distinct values), the codes and flags as the module's names give them."""
    p = rig_protocol
    raw = p.pack_datagram(0x5A, 0x1234567, b"\xaa" * 3, cycle=0x89ABCDEF, flags=p.FLAG_FD)
    d = p.unpack_datagram(raw)
    assert d == p.Datagram(p.FLAG_FD, 0x5A, 0x1234567, 0x89ABCDEF, b"\xaa" * 3)
    at = {name: raw.find(value) for name, value in (
        ("MAGIC", p.MAGIC), ("VERSION", bytes([p.VERSION])), ("FLAGS", bytes([p.FLAG_FD])),
        ("BUS", b"\x5a"), ("LENGTH", b"\x03"), ("ID", (0x1234567).to_bytes(4, "little")),
        ("CYCLE", (0x89ABCDEF).to_bytes(4, "little")))}
    out: Table = {"MAGIC": p.MAGIC, "VERSION": p.VERSION, "MAX_DATA": p.MAX_DATA,
                  "FORMAT": p.FORMAT, "HEADER_LEN": len(raw) - 3,
                  "CLIENT_HELLO": p.CLIENT_HELLO}
    out.update({f"AT_{k}": v for k, v in at.items()})
    out.update({k: int(getattr(p, k)) for k in ("FLAG_EXTENDED", "FLAG_FD", "FLAG_REMOTE",
                                                "FLAG_CONTROL", "SYNC", "DONE", "HELLO",
                                                "BYE")})
    return out


# -- the tables ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Boundary:
    name: str
    definition: tuple[str, Callable[[], Table]]      # (where, its table)
    sides: dict[str, Callable[[], Table]]            # where -> its table


def dialect_enum(enum: str, host: Callable[[], Table]) -> Boundary:
    """One of the dialect's enums that the firmware and the host's supervisor name: the XML
    against mavparse's reading (the generators'), the firmware's tvude_states.py, pymavlink's
    module on the host and the supervisor's table `host`."""
    prefix = enum + "_"
    return Boundary(enum, ("codegen/dialect/tvude_arm.xml", lambda: xml_enum(enum)), {
        "mavparse (the generators' reading)":
            lambda: {k.removeprefix(prefix): v for k, v in
                     default_dialect().enums[enum].items() if "ENUM_END" not in k},
        "firmware tvude_states.py": lambda: firmware_states(enum),
        f"host pymavlink module {prefix}*": lambda: host_dialect(prefix),
        "host/run/supervisor.py": host,
    })


BOUNDARIES: tuple[Boundary, ...] = (
    dialect_enum("ARM_STATE", host=lambda: host_supervisor("states")),
    dialect_enum("ARM_REASON", host=lambda: host_supervisor("reasons")),
    Boundary("reasons of one cycle, not latched", (
        "codegen/mavlink.py CYCLE_REASONS",
        lambda: {n: xml_enum("ARM_REASON")[n] for n in CYCLE_REASONS}), {
        "firmware fw_app.py App.events": fw_app_cycle_events,
        "host/run/supervisor.py (not in LATCHED_REASONS)": lambda: host_supervisor("events"),
    }),
    Boundary("controller modes", ("codegen/names.py Mode",
                                  lambda: {m.name: m.value for m in names.Mode}), {
        "codegen/dialect/tvude_arm.xml ARM_CONTROLLER": lambda: xml_enum("ARM_CONTROLLER"),
        "tvude.h enum tvude_mode": c_modes,
        "tvude_controller.py MODE_*": lambda: {k.removeprefix("MODE_"): v for k, v in
                                               portable_core().items()
                                               if k.startswith("MODE_")},
        "firmware fw_control.MODES (by index)": fw_control_modes,
        "host pymavlink module ARM_CONTROLLER_*": lambda: host_dialect("ARM_CONTROLLER_"),
        "host/wire/link.py CONTROLLERS": host_link_controllers,
    }),
    Boundary("core status bits", ("codegen/names.py STATUS_BITS",
                                  lambda: {n: b for n, b, _ in names.STATUS_BITS}), {
        "tvude.h TVUDE_*": lambda: c_defines(c_header_tvude_h(), "TVUDE_"),
        "tvude_controller.py": lambda: {k: v for k, v in portable_core().items()
                                        if not k.startswith(("MODE_", "CHECK_"))},
    }),
    Boundary("parameter check codes", ("codegen/spec.py Check",
                                       lambda: {c.name: c.value for c in Check
                                                if c != Check.ANY}), {
        "tvude_gen.h TVUDE_CHECK_*": lambda: c_defines(
            "\n".join(PARAMS.c_check_macros("TVUDE_CHECK")), "TVUDE_CHECK_"),
        "tvude_controller.py CHECK_*": lambda: {k.removeprefix("CHECK_"): v for k, v in
                                                portable_core().items()
                                                if k.startswith("CHECK_")},
    }),
    Boundary("IK status bits", ("codegen/names.py IK_STATUS_BITS",
                                lambda: {n: b for n, b, _ in names.IK_STATUS_BITS}), {
        "tvude_ik_gen.h TVUDE_IK_*": lambda: c_defines("\n".join(names.c_ik_status()),
                                                       "TVUDE_IK_"),
    }),
    Boundary("rig datagrams", ("codegen/rig_protocol.py", rig_definition), {
        "firmware tvude_rig.py": lambda: micropython_module(render_firmware_module()),
        "rig_protocol's pack_datagram (the host's, the tests')": rig_python_api,
    }),
)
CASES = [(b, side) for b in BOUNDARIES for side in b.sides]


def differences(want: Table, have: Table) -> list[str]:
    out = [f"{k}: missing" for k in want if k not in have]
    out += [f"{k}: {have[k]!r}, not {want[k]!r}" for k in want if k in have
            and have[k] != want[k]]
    out += [f"{k}: not in the definition" for k in have if k not in want]
    return out


@pytest.mark.parametrize("boundary,side", CASES, ids=[f"{b.name}-{s}" for b, s in CASES])
def test_every_side_has_every_name_with_its_value(boundary, side):
    where, definition = boundary.definition
    want = definition()
    assert want, f"{boundary.name}: the definition ({where}) is empty"
    wrong = differences(want, boundary.sides[side]())
    assert not wrong, f"{boundary.name}: {side} against {where}: " + "; ".join(wrong)


def test_the_c_modules_table_exports_the_names_with_their_values(tmp_path):
    """modtvude.c's table: a constant per mode (MODE_*) and status bit, each the tvude.h macro
    of its own name."""
    want = {f"MODE_{m.name}": m.value for m in names.Mode}
    want.update({n: b for n, b, _ in names.STATUS_BITS})
    have = usermod_table(tmp_path)
    assert not differences(want, {k: v for k, v in have.items() if k in want
                                  or k.startswith("MODE_")}), have


def test_the_generators_refuse_a_controller_table_that_is_not_names_mode():
    """check_dialect: ARM_CONTROLLER renumbered against Mode is a ModelError, before any
    module is written."""
    from dataclasses import replace

    from tvude.codegen.errors import ModelError

    d = default_dialect()
    check_dialect(d)
    enums = dict(d.enums)
    enums["ARM_CONTROLLER"] = {**enums["ARM_CONTROLLER"], "ARM_CONTROLLER_PD": 7}
    with pytest.raises(ModelError, match="ARM_CONTROLLER"):
        render_firmware_states(replace(d, enums=enums))


# -- the firmware's code as a side: what it imports ----------------------------------------------

GENERATED = {"tvude_states": lambda: micropython_module(render_firmware_states(), False),
             "tvude_rig": lambda: micropython_module(render_firmware_module(), False),
             "tvude_mav": lambda: micropython_module(render_firmware_codec(), False)}
GENERATED = {k: functools.cache(f) for k, f in GENERATED.items()}   # rendered once a run
CONSUMERS = sorted(APP.glob("*.py")) + [TESTS / "rig_fake_firmware.py"]


def imported_names(path: Path) -> dict[str, set[str]]:
    """{generated module: the names `path` takes from it}: `from M import X`, and `A.X` of an
    `import M as A`."""
    tree = ast.parse(path.read_text())
    out: dict[str, set[str]] = {}
    alias = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in GENERATED:
            out.setdefault(node.module, set()).update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in GENERATED:
                    alias[a.asname or a.name] = a.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in alias and node.attr[:1].isupper():
            out.setdefault(alias[node.value.id], set()).add(node.attr)
    return out


@pytest.mark.parametrize("path", CONSUMERS, ids=[p.name for p in CONSUMERS])
def test_the_firmware_imports_only_what_the_generated_modules_have(path):
    for module, wanted in imported_names(path).items():
        have = GENERATED[module]()
        missing = sorted(wanted - set(have))
        assert not missing, f"{path.name} imports {missing} from {module}, which has none"


def test_the_firmware_uses_the_generated_states_and_rig_modules():
    """The consumers' check above has something to check: fw_app's states and reasons and
    hw_rig's datagrams are the generated modules' (no copy of their own)."""
    assert {"HOLD", "R_STOP", "R_OVERRUN"} <= imported_names(APP / "fw_app.py")["tvude_states"]
    assert {"SYNC", "FLAG_CONTROL", "AT_ID"} <= imported_names(APP / "hw_rig.py")["tvude_rig"]
    assert not (APP / "fw_states.py").exists()


# -- the twins (tests/) against the C modules they stand in for ---------------------------------

def test_the_twins_have_the_c_modules_constants():
    """In the unix firmware: every constant of tvmav is fw_tvmav's, with its value; the
    window fw_stats gives tvude.Stats is the stats twin's; and the modules frozen into the
    image are the generated ones."""
    import subprocess

    skip_unless("unix")
    script = f"""
import sys
sys.path.append({str(TESTS)!r})
import tvmav, fw_tvmav, fw_stats, fw_stats_twin, tvude_states, tvude_rig
def ints(m):
    return {{k: getattr(m, k) for k in dir(m) if k.isupper() and type(getattr(m, k)) is int}}
print(repr(ints(tvmav)))
print(repr(ints(fw_tvmav)))
print(fw_stats.WINDOW, fw_stats_twin.WINDOW)
print(repr(ints(tvude_states)))
print(repr(ints(tvude_rig)))
"""
    out = subprocess.run([str(firmware("unix") / "micropython"), "-c", script],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    c, twin, window, states, rig = out.stdout.splitlines()
    c, twin = ast.literal_eval(c), ast.literal_eval(twin)
    wrong = differences(c, {k: v for k, v in twin.items() if k in c})
    assert c and not wrong, "tvmav's constants in tests/fw_tvmav.py: " + "; ".join(wrong)
    a, b = window.split()
    assert a == b, f"fw_stats.WINDOW {a}, the twin's {b}"
    want = {k: v for k, v in micropython_module(render_firmware_states()).items()}
    assert ast.literal_eval(states) == want
    rig_ints = {k: v for k, v in micropython_module(render_firmware_module()).items()
                if isinstance(v, int)}
    assert ast.literal_eval(rig) == rig_ints


def test_the_generated_modules_are_the_same_bytes_each_time_and_name_their_source(tmp_path):
    from tvude.codegen import __version__
    from tvude.codegen.firmware_modules import write_protocol_modules

    first = {p.name: p.read_bytes() for p in write_protocol_modules(tmp_path / "a")}
    again = {p.name: p.read_bytes() for p in write_protocol_modules(tmp_path / "b")}
    assert set(first) == {"tvude_mav.py", "tvude_states.py", "tvude_rig.py"}
    assert first == again
    for name, text in first.items():
        head = text.decode().splitlines()[0]
        assert head.startswith(f"# {name}: generated by tvude {__version__} (tvude.codegen."), head
        assert ("tvude_arm.xml sha256 " if name != "tvude_rig.py" else
                "rig_protocol.py sha256 ") in head, head
