"""The arm's MAVLink 2 dialect (codegen/dialect/tvude_arm.xml) for the firmware: the message
layouts read with pymavlink's own parser (`pymavlink.generator.mavparse`, the one mavgen
uses, so ids, field order, offsets and CRC extras are mavgen's), emitted as a MicroPython
module of constants, `tvude_mav.py`; the dialect's states and reason bits under the names the
firmware's code uses, `tvude_states.py` (FIRMWARE_NAMES). The PARAM table the firmware
serves is codegen/param_service.py's; codegen/firmware_modules.py writes them all.

ARM_CONTROLLER is the one enum of the dialect with a definition elsewhere, codegen/names.py's
`Mode` (the core's mode numbers): the XML stays the hand-written file pymavlink's mavgen reads
on the host and ground stations read as it is, so its entries are checked against `Mode`
(check_dialect: every generator here refuses a dialect that differs) instead of generated.

The framing (CRC, signing) is C in the firmware's `tvmav` module, which knows no message.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .errors import ModelError, ToolchainError

DIALECT = Path(__file__).parent / "dialect" / "tvude_arm.xml"
INCLUDES = ("common.xml", "standard.xml", "minimal.xml")
FIRMWARE_SYSID, FIRMWARE_COMPID = 1, 1      # MAV_COMP_ID_AUTOPILOT1
HOST_SYSID, HOST_COMPID = 255, 190          # a ground station's (MAV_COMP_ID_MISSIONPLANNER)
# the messages the firmware sends or reads
FIRMWARE_MESSAGES = ("HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "PARAM_REQUEST_LIST",
                     "PARAM_REQUEST_READ", "PARAM_SET", "PARAM_VALUE", "STATUSTEXT",
                     "ARM_SETPOINT", "ARM_JOINT_STATE", "ARM_ESTIMATE", "ARM_STATUS")
# the ones it sends whole with tvmav.frame (an OUT_<MSG> layout each)
FIRMWARE_SENDS = ("HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "ARM_JOINT_STATE", "ARM_ESTIMATE",
                  "ARM_STATUS")
FIRMWARE_ENUMS = ("MAV_RESULT", "MAV_SEVERITY")   # in tvude_mav.py under the dialect's names
# the dialect's enums tvude_states.py gives the firmware, under shorter names:
# enum -> (the entries' prefix in the dialect, the firmware's); ARM_STATE_HOLD is HOLD there,
# ARM_REASON_STOP is R_STOP (latched or of the cycle alike: which is fw_app's business)
FIRMWARE_NAMES = {"ARM_STATE": ("ARM_STATE_", ""), "ARM_REASON": ("ARM_REASON_", "R_")}
# the ARM_REASON bits the firmware reports for the cycle they happened in, not latched (its
# App.events; every other reason latches until RESET or re-ARM: App.reason)
CYCLE_REASONS = ("BAD_FRAME", "UNKNOWN_FRAME", "BAD_LINK", "OVERRUN")
FIRMWARE_ENTRIES = ("MAV_CMD_COMPONENT_ARM_DISARM", "ARM_CMD_SET_CONTROLLER", "ARM_CMD_RESET",
                    "ARM_CMD_HOLD", "ARM_CMD_COMPLIANT", "MAV_TYPE_GENERIC",
                    "MAV_AUTOPILOT_GENERIC", "MAV_MODE_FLAG_SAFETY_ARMED",
                    "MAV_PARAM_TYPE_REAL32", "MAV_STATE_ACTIVE", "MAV_STATE_STANDBY",
                    "MAV_STATE_CRITICAL")
TYPE_CODES = {"uint8_t": "B", "int8_t": "b", "char": "B", "uint16_t": "H", "int16_t": "h",
              "uint32_t": "I", "int32_t": "i", "uint64_t": "Q", "int64_t": "q", "float": "f",
              "double": "d", "uint8_t_mavlink_version": "B"}


def pymavlink_dialects() -> Path:
    try:
        import pymavlink
    except ImportError:
        raise ToolchainError("pymavlink is not installed (pip install pymavlink)") from None
    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def pymavlink_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymavlink")
    except PackageNotFoundError:
        return "unknown"


def dialect_folder(work: Path, xml: Path = DIALECT) -> Path:
    """The dialect and the pymavlink XML it includes, copied side by side into `work` (mavgen
    and mavparse resolve includes beside the file). Returns the dialect's path there."""
    src = pymavlink_dialects()
    for name in INCLUDES:
        if not (src / name).is_file():
            raise ToolchainError(f"pymavlink ships no {name} in {src}")
        shutil.copyfile(src / name, work / name)
    dest = work / xml.name
    shutil.copyfile(xml, dest)
    return dest


def dialect_sha256(xml: Path = DIALECT) -> str:
    return hashlib.sha256(Path(xml).read_bytes()).hexdigest()


@dataclass(frozen=True)
class Dialect:
    messages: dict      # name -> mavparse MAVType
    enums: dict         # enum name -> {entry name: value}
    sha256: str
    docs: dict          # enum name -> {entry name: its description, one line}
    bitmasks: frozenset   # the enums that are bit masks (bitmask="true")


def load_dialect(xml: Path = DIALECT) -> Dialect:
    """The dialect with its includes, parsed by pymavlink's mavparse."""
    from pymavlink.generator import mavparse

    with tempfile.TemporaryDirectory() as tmp:
        path = dialect_folder(Path(tmp), xml)
        messages, enums, docs, bitmasks = {}, {}, {}, set()
        for f in [path, *(Path(tmp) / n for n in INCLUDES)]:
            try:
                with contextlib.redirect_stdout(io.StringIO()):   # its warnings on common.xml
                    x = mavparse.MAVXML(str(f), "2.0")
            except Exception as exc:   # mavparse raises its own error types
                raise ModelError(f"{f.name}: {exc}") from None
            for m in x.message:
                messages[m.name] = m
            for e in x.enum:
                enums.setdefault(e.name, {}).update({en.name: en.value for en in e.entry})
                docs.setdefault(e.name, {}).update({en.name: " ".join(en.description.split())
                                                    for en in e.entry})
                if e.bitmask:
                    bitmasks.add(e.name)
    return Dialect(messages, enums, dialect_sha256(xml), docs, frozenset(bitmasks))


def enum_entries(d: Dialect, enum: str) -> dict[str, int]:
    """{entry name: value} of one of the dialect's enums (mavparse's closing *_ENUM_END left
    out)."""
    if enum not in d.enums:
        raise ModelError(f"{DIALECT.name}: no enum {enum}")
    return {name: value for name, value in d.enums[enum].items()
            if not name.endswith("_ENUM_END")}


def check_dialect(d: Dialect) -> None:
    """ARM_CONTROLLER's entries must be codegen/names.py's Mode, name for name and number for
    number (the core's mode numbers: a SET_CONTROLLER's argument is one)."""
    from .names import Mode

    want = {f"ARM_CONTROLLER_{m.name}": m.value for m in Mode}
    have = enum_entries(d, "ARM_CONTROLLER")
    if have != want:
        raise ModelError(f"{DIALECT.name}: ARM_CONTROLLER is {have}, but codegen/names.py's "
                         f"Mode gives {want}")


@functools.cache
def _dialect_of(sha256: str) -> Dialect:
    return load_dialect()


def default_dialect() -> Dialect:
    """load_dialect() of DIALECT, parsed once a process while the file stays the same."""
    return _dialect_of(dialect_sha256())


def firmware_names(d: Dialect | None = None) -> dict[str, dict[str, int]]:
    """{enum: {firmware name: value}} of FIRMWARE_NAMES: tvude_states.py's constants
    (tests/fw_names.py makes the tests' State and Reason of them)."""
    d = d or default_dialect()
    out = {}
    for enum, (prefix, short) in FIRMWARE_NAMES.items():
        entries = enum_entries(d, enum)
        wrong = [name for name in entries if not name.startswith(prefix)]
        if wrong:
            raise ModelError(f"{DIALECT.name}: {enum} entries {wrong} lack the prefix {prefix}")
        out[enum] = {short + name[len(prefix):]: value for name, value in entries.items()}
    return out


def _header(module: str, d: Dialect) -> str:
    return (f"# {module}: generated by tvude {__version__} (tvude.codegen.mavlink) from "
            f"{DIALECT.name} sha256 {d.sha256[:16]} with pymavlink {pymavlink_version()}'s "
            "mavparse")


def render_firmware_states(d: Dialect | None = None) -> str:
    """tvude_states.py: the firmware's states (ARM_STATE_<X> as <X>) and reason bits
    (ARM_REASON_<X> as R_<X>), as const(), each with its description in the dialect."""
    d = d or load_dialect()
    check_dialect(d)
    lines = [_header("tvude_states.py", d),
             '"""The firmware\'s states and reason bits: the dialect\'s ARM_STATE and ARM_REASON '
             'under shorter names."""',
             "from micropython import const"]
    names = firmware_names(d)
    for enum, (prefix, short) in FIRMWARE_NAMES.items():
        docs = d.docs.get(enum, {})
        lines += ["", f"# {enum} ({prefix}<X> as {short}<X>)"]
        for (name, value), entry in zip(names[enum].items(), enum_entries(d, enum),
                                        strict=True):
            text = f"{name} = const({value:#06x})" if enum in d.bitmasks else \
                f"{name} = const({value})"
            lines.append(text + (f"  # {docs[entry]}" if docs.get(entry) else ""))
    return "\n".join(lines) + "\n"


def _const(name: str, value: int, note: str = "") -> str:
    return f"{name} = const({value})" + (f"  # {note}" if note else "")


def frame_layout(m, sysid: int = FIRMWARE_SYSID, compid: int = FIRMWARE_COMPID) -> bytes:
    """The layout `tvmav.frame` packs message `m` (a mavparse MAVType) from: msgid (u24 LE),
    CRC extra, payload length, sysid, compid, then per field in the declared order (pymavlink's
    argument order, extensions last) its wire offset, type code and count."""
    out = bytearray(m.id.to_bytes(3, "little") + bytes((m.crc_extra, m.wire_length, sysid,
                                                        compid)))
    for f in m.fields:
        out += bytes((f.wire_offset, ord(TYPE_CODES[f.type]), f.array_length or 1))
    return bytes(out)


def render_firmware_codec(d: Dialect | None = None) -> str:
    """tvude_mav.py: per message `ID_<MSG>`, `CRC_<MSG>` (CRC extra), `LEN_<MSG>` (the whole
    payload, extensions included); per field `<MSG>_<FIELD>` (its offset in the payload) and
    `<MSG>_<FIELD>_T` (the type code); `OUT_<MSG>` (frame_layout) of the messages the firmware
    sends whole; the enums the firmware uses; `crc_extra(msgid)`."""
    d = d or load_dialect()
    check_dialect(d)
    lines = [_header("tvude_mav.py", d),
             '"""The MAVLink 2 message layouts of the arm\'s link (constants only)."""',
             "from micropython import const", "",
             _const("FW_SYSID", FIRMWARE_SYSID), _const("FW_COMPID", FIRMWARE_COMPID), ""]
    for name in FIRMWARE_MESSAGES:
        m = d.messages[name]
        lines.append(f"# {name}")
        lines.append(_const(f"ID_{name}", m.id))
        lines.append(_const(f"CRC_{name}", m.crc_extra))
        lines.append(_const(f"LEN_{name}", m.wire_length))
        for f in m.ordered_fields:
            code = TYPE_CODES[f.type]
            lines.append(_const(f"{name}_{f.name.upper()}", f.wire_offset,
                                f"{f.type}" + (f"[{f.array_length}]" if f.array_length else "")))
            lines.append(_const(f"{name}_{f.name.upper()}_T", ord(code)))
        if name in FIRMWARE_SENDS:
            lines.append(f"OUT_{name} = {frame_layout(m)!r}")
        lines.append("")
    lines.append("# enums")
    for enum in FIRMWARE_ENUMS:
        for entry, value in enum_entries(d, enum).items():
            lines.append(_const(entry, value))
    for entry in FIRMWARE_ENTRIES:
        value = next(v[entry] for v in d.enums.values() if entry in v)
        lines.append(_const(entry, value))
    lines += ["", "", "def crc_extra(msgid):",
              '    """The CRC extra of a message the firmware reads or sends, else -1."""']
    for name in FIRMWARE_MESSAGES:
        lines.append(f"    if msgid == ID_{name}:")
        lines.append(f"        return CRC_{name}")
    lines.append("    return -1")
    return "\n".join(lines) + "\n"
