"""The rig's datagram protocol (docs/bus.md, "The rig"), defined once: a CAN frame, or a control
message of the lockstep, as one UDP datagram between the rig's hub (host/rig/firmware_rig.py),
the firmware's rig layer (firmware/app/hw_rig.py), the tools on the bus (host/rig/can_plugin.py) and
the tests' stand-ins (tests/fw_rig_driver.py, tests/rig_fake_firmware.py).

A datagram is a 14-byte header, little endian, then the frame's data (0 to MAX_DATA bytes):

    magic    2s   MAGIC, b"TC"
    version  B    VERSION
    flags    B    FLAG_* bits
    bus      B    the bus's index (a control datagram: 0)
    length   B    the data's length: the datagram is exactly HEADER.size + length bytes
    id       I    the CAN id; a control datagram: its code (SYNC, DONE, HELLO, BYE)
    cycle    I    the lockstep cycle it belongs to (mod 2**32)

Python code (the host, the tests) uses this module: the tables, `HEADER` (the struct),
`pack_datagram`, `unpack_datagram`, `control`, `parse_address`. The firmware gets the same
constants under the same names from `tvude_rig.py` (render_firmware_module), a generated
MicroPython module frozen into every image like tvude_mav.py; the header's field offsets
there are `AT_<FIELD>`.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from pathlib import Path

from . import __version__
from .errors import ModelError
from .names import enum_of

MAGIC = b"TC"
VERSION = 1
MAX_DATA = 64          # a CAN FD frame's longest data
# the header: field, struct code, meaning (the order is the wire's)
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("magic", "2s", "MAGIC"),
    ("version", "B", "VERSION"),
    ("flags", "B", "FLAG_* bits"),
    ("bus", "B", "the bus's index (a control datagram: 0)"),
    ("length", "B", "the data's length"),
    ("id", "I", "the CAN id, or a control datagram's code"),
    ("cycle", "I", "the lockstep cycle (mod 2**32)"),
)
FORMAT = "<" + "".join(code for _, code, _ in FIELDS)
HEADER = struct.Struct(FORMAT)
OFFSETS = {name: struct.calcsize("<" + "".join(c for _, c, _ in FIELDS[:i]))
           for i, (name, _, _) in enumerate(FIELDS)}

# the flags byte: name, bit, meaning
FLAG_BITS: tuple[tuple[str, int, str], ...] = (
    ("EXTENDED", 0x01, "a 29-bit (extended) CAN id"),
    ("FD", 0x02, "a CAN FD frame (data beyond 8 bytes)"),
    ("REMOTE", 0x04, "a remote (RTR) frame"),
    ("CONTROL", 0x10, "not a CAN frame: a control datagram, its code in the id field"),
)
Flag = enum_of(IntFlag, "Flag", FLAG_BITS, "The header's flags byte (FLAG_* in tvude_rig.py).")

# the control datagrams: name, code, meaning
CONTROL_CODES: tuple[tuple[str, int, str], ...] = (
    ("SYNC", 1, "the rig to every participant: cycle `cycle` begins (data: its time, <d)"),
    ("DONE", 2, "the firmware to the rig: its commands of cycle `cycle` are sent"),
    ("HELLO", 3, "a participant to the hub: register me (data: CLIENT_HELLO for a tool)"),
    ("BYE", 4, "leave the bus; the rig to the firmware: stop (it prints its summary)"),
)
Control = enum_of(IntEnum, "Control", CONTROL_CODES,
                  "The control datagrams' codes (in the id field of a FLAG_CONTROL datagram).")

CLIENT_HELLO = b"client"   # a tool's HELLO data (python-can's plugin); the firmware's: empty

# the names Python code imports
FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FLAG_CONTROL = (
    Flag.EXTENDED, Flag.FD, Flag.REMOTE, Flag.CONTROL)
SYNC, DONE, HELLO, BYE = Control.SYNC, Control.DONE, Control.HELLO, Control.BYE


@dataclass(frozen=True)
class Datagram:
    flags: int
    bus: int
    can_id: int
    cycle: int
    data: bytes

    @property
    def control(self) -> bool:
        return bool(self.flags & FLAG_CONTROL)


def pack_datagram(bus: int, can_id: int, data: bytes, cycle: int = 0, flags: int = 0) -> bytes:
    """One datagram: the header, then `data` (MAX_DATA bytes at most, or it is malformed:
    the tests send such ones on purpose)."""
    return HEADER.pack(MAGIC, VERSION, flags, bus, len(data), can_id,
                       cycle & 0xFFFFFFFF) + bytes(data)


def unpack_datagram(raw: bytes) -> Datagram | None:
    """A datagram of the rig's bus, or None if it is malformed (short, another magic or
    version, more than MAX_DATA bytes of data, or a length that is not the datagram's)."""
    if len(raw) < HEADER.size:
        return None
    magic, version, flags, bus, length, can_id, cycle = HEADER.unpack_from(raw)
    if magic != MAGIC or version != VERSION or length > MAX_DATA \
            or len(raw) != HEADER.size + length:
        return None
    return Datagram(flags, bus, can_id, cycle, bytes(raw[HEADER.size:]))


def control(code: int, cycle: int, data: bytes = b"") -> bytes:
    """A control datagram (SYNC, DONE, HELLO, BYE) of cycle `cycle`."""
    return pack_datagram(0, code, data, cycle, FLAG_CONTROL)


def parse_address(channel: str) -> tuple[str, int]:
    """("HOST", PORT) of a "HOST:PORT" (HOST may be left out: ":PORT" is 127.0.0.1's)."""
    host, _, port = channel.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise ModelError(f"rig address '{channel}': expected HOST:PORT") from None


# -- the firmware's module ---------------------------------------------------------------------

SOURCE = Path(__file__)


def firmware_names() -> dict[str, int | bytes | str]:
    """{name: value} of tvude_rig.py, in its order: the same names as here."""
    out: dict[str, int | bytes | str] = {"MAGIC": MAGIC, "VERSION": VERSION,
                                         "MAX_DATA": MAX_DATA, "FORMAT": FORMAT,
                                         "HEADER_LEN": HEADER.size}
    out.update({f"AT_{name.upper()}": at for name, at in OFFSETS.items()})
    out.update({f"FLAG_{name}": bit for name, bit, _ in FLAG_BITS})
    out.update({name: code for name, code, _ in CONTROL_CODES})
    out["CLIENT_HELLO"] = CLIENT_HELLO
    return out


def render_firmware_module() -> str:
    """tvude_rig.py: the protocol's constants for the firmware (firmware_names), ints as
    const(); the same input gives the same bytes."""
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()
    notes = {f"FLAG_{name}": doc for name, _, doc in FLAG_BITS}
    notes.update({name: doc for name, _, doc in CONTROL_CODES})
    notes.update({f"AT_{name.upper()}": f"{code}: {doc}" for name, code, doc in FIELDS})
    lines = [f"# tvude_rig.py: generated by tvude {__version__} (tvude.codegen.rig_protocol) "
             f"from {SOURCE.name} sha256 {digest[:16]}",
             f'"""The rig\'s datagram protocol (constants only): a {HEADER.size}-byte header, '
             'then the data."""',
             "from micropython import const", ""]
    for name, value in firmware_names().items():
        if isinstance(value, int):
            text = f"{name} = const({value:#04x})" if name.startswith("FLAG_") else \
                f"{name} = const({value})"
        else:
            text = f"{name} = {value!r}"
        note = notes.get(name)
        lines.append(text + (f"  # {note}" if note else ""))
    return "\n".join(lines) + "\n"
