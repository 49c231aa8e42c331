"""The joint bus from one definition: the DBC (cantools' own objects) and the firmware's codec.

`bus_definition(robot, rate)` reads the robot config's ``[bus]`` table, checks it (IDs, joints
per bus, the bus load) and returns a `BusDefinition`; `write_bus(defn, out_dir)` writes

    bus/tvude_bus.dbc            the DBC, source of truth (cantools reloads it)
    micropython/tvude_bus.py     pack/unpack for the firmware, from the same data

```toml
[bus]
buses = 3                 # physical classic-CAN buses (default: the fewest of 3 that fit)
bitrate = 1000000         # bit/s, every bus
bus_of_joint = [0, 0, 1, 1, 2, 2]   # default: contiguous, ceil(n / buses) joints per bus
nodes = [1, 2, 3, 4, 5, 6]          # drive node ids (default 1..n): frame id = base + node
stop_id = 0               # the STOP frame: the lowest id, obeyed by every node
enable_base = 0x080       # ids by priority: STOP < ENABLE < CMD < FB < STATUS
cmd_base = 0x100
fb_base = 0x180
status_base = 0x280
status_every = 10         # cycles between a drive's STATUS frames (staggered over the joints)
max_utilisation = 0.7     # refuse a bus busier than this in its busiest cycle
tau_scale = 0.001         # N·m per bit of the int16 torque command
q_scale = 1e-6            # rad per bit of the int32 position
qd_scale = 5e-4           # rad/s per bit of the int16 velocity
current_scale = 0.01      # A per bit (int16)
temperature_scale = 0.1   # °C per bit (int16)
torque_limit = [...]      # N·m, the drives' own limit (default: the URDF's effort)
command_timeout = 0.01    # s without a command before a drive turns its torque off; at least
                          # the firmware's feedback bound + 2 cycles (codegen/watchdog.py)
```

The control rate is the controller's (``[controller] rate``, or ``tvude codegen --rate``).

Bus load. A classic CAN data frame with an 11-bit identifier and s data bytes takes, with
worst-case bit stuffing, C(s) = 8s + 47 + floor((34 + 8s − 1) / 4) bits: 34 header bits and
the 8s data bits can be stuffed (one stuff bit per 4 after the first), 13 trailer bits
(CRC delimiter, ACK, end of frame, interframe space) cannot (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised",
Real-Time Systems 35, 2007, eq. (1) with g = 34). C(8) = 135 bits. A bus's load is the bits of
its busiest cycle (every joint's CMD and FB, plus the STATUS frames due in that cycle) × rate /
bitrate. All of a cycle's frames must be on the wire within the cycle, so the busiest cycle
counts, not the average.

The default for the 6-joint arm at 1 kHz: three classic buses at 1 Mbit/s, two joints each
(the Teensy 4.1's FlexCAN1..3). Per joint and cycle a 3-byte CMD (85 bits) and an 8-byte FB
(135 bits); two joints and a 6-byte STATUS (115 bits) make 555 bits a cycle, 55.5 % of the
bus. Three joints a bus would be 775 bits (77.5 %), above the limit, and one bus for six
joints 1 435 bits (143.5 %). CAN FD on CAN3 alone would need FD drives and FD in MicroPython's
mimxrt machine.CAN, which is classic only; packing several joints into one frame breaks the one
drive, one node id model that off-the-shelf drives follow. Three buses also keep a fault on one
bus (a babbling node, a broken wire) from silencing the whole arm.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from string import Template
from typing import Any

from . import __version__
from .errors import ModelError
from .watchdog import Watchdog, watchdog

TEMPLATES = Path(__file__).parent / "templates"
MAX_ID = 0x7FF                     # 11-bit identifiers
MAX_BUSES_TEENSY = 3               # FlexCAN1..3: the default picks the fewest that fit
CLASSIC_MAX_LEN = 8
ALL_BUSES = 255                    # the TvudeBus attribute of frames sent on every bus

# the drive's fault byte (FB and STATUS): any bit set is a latched fault, torque off until the
# drive is enabled again, so that `faults != 0` means a fault on both sides
FAULTS = {
    "TIMEOUT": 0x01,      # no command within the command timeout
    "STOPPED": 0x02,      # a STOP frame was received
    "OVERTEMP": 0x04,     # winding temperature above the drive's limit
    "INTERNAL": 0x08,     # the drive's own fault (encoder, power stage)
}
FAULT_MASK = 0x0F
# the drive's state byte (STATUS): states, not faults
STATES = {
    "ENABLED": 0x01,      # enabled and without fault: it applies the commands
    "LIMITED": 0x02,      # the last command was clipped at the drive's torque limit
}

# frame layouts: (signal, start bit, length, signed, scale key or None, unit); little endian
LAYOUTS: dict[str, tuple[int, tuple[tuple[str, int, int, bool, str | None, str], ...]]] = {
    "stop": (0, ()),
    "enable": (1, (("Enable", 0, 8, False, None, ""),)),
    "cmd": (3, (("Torque", 0, 16, True, "tau_scale", "N.m"),
                ("Seq", 16, 8, False, None, ""))),
    "fb": (8, (("Position", 0, 32, True, "q_scale", "rad"),
               ("Velocity", 32, 16, True, "qd_scale", "rad/s"),
               ("Faults", 48, 8, False, None, ""),
               ("Seq", 56, 8, False, None, ""))),
    "status": (6, (("Current", 0, 16, True, "current_scale", "A"),
                   ("Temperature", 16, 16, True, "temperature_scale", "degC"),
                   ("Faults", 32, 8, False, None, ""),
                   ("State", 40, 8, False, None, ""))),
}
KINDS = ("stop", "cmd", "fb", "status", "enable")   # KIND_* codes in the codec: the index
SCALES = {"tau_scale": 0.001, "q_scale": 1e-6, "qd_scale": 5e-4, "current_scale": 0.01,
          "temperature_scale": 0.1}
BASES = {"enable": 0x080, "cmd": 0x100, "fb": 0x180, "status": 0x280}
KEYS = ("buses", "bitrate", "bus_of_joint", "nodes", "stop_id", "enable_base", "cmd_base",
        "fb_base", "status_base", "status_every", "max_utilisation", *SCALES, "torque_limit",
        "command_timeout")


def frame_bits(length: int) -> int:
    """Worst-case bits of a classic CAN data frame with an 11-bit id and `length` data bytes,
    stuffing and interframe space included (Davis et al. 2007, eq. 1, g = 34)."""
    return 8 * length + 47 + (34 + 8 * length - 1) // 4


@dataclass(frozen=True)
class Frame:
    name: str          # the DBC message name, e.g. CMD_J1
    kind: str          # stop, cmd, fb, status, enable
    joint: int         # 0-based; -1: every node (STOP)
    can_id: int
    bus: int           # bus index; ALL_BUSES: sent on every bus
    length: int
    sender: str
    cycle_ms: int      # DBC GenMsgCycleTime; 0: on event


@dataclass(frozen=True)
class BusLoad:
    bus: int
    joints: tuple[int, ...]
    bits_per_cycle: int
    utilisation: float


@dataclass(frozen=True)
class BusDefinition:
    robot: str                 # the URDF's file name
    config: str | None         # the TOML's file name
    joint_names: tuple[str, ...]
    rate: float                # Hz
    bitrate: int
    n_buses: int
    bus_of_joint: tuple[int, ...]
    nodes: tuple[int, ...]
    stop_id: int
    status_every: int
    max_utilisation: float
    scales: dict[str, float]
    torque_limit: tuple[float, ...]
    timeout_cycles: int
    watchdog: Watchdog             # the firmware's bounds (codegen/watchdog.py)
    frames: tuple[Frame, ...] = field(default=())

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def ids(self, kind: str) -> tuple[int, ...]:
        return tuple(f.can_id for f in self.frames if f.kind == kind)

    def loads(self) -> list[BusLoad]:
        return bus_loads(self.bus_of_joint, self.n_buses, self.status_every, self.rate,
                         self.bitrate)

    def summary(self) -> dict[str, Any]:
        return {"dbc": "bus/tvude_bus.dbc", "rate_hz": self.rate, "bitrate": self.bitrate,
                "buses": self.n_buses, "bus_of_joint": list(self.bus_of_joint),
                "max_utilisation": self.max_utilisation,
                "load": [{"bus": b.bus, "joints": list(b.joints), "bits_per_cycle":
                          b.bits_per_cycle, "utilisation": round(b.utilisation, 4)}
                         for b in self.loads()]}


def _status_per_cycle(joints: list[int], every: int) -> int:
    """STATUS frames in a bus's busiest cycle: joint j reports when cycle % every == j % every."""
    if not joints:
        return 0
    phases = [j % every for j in joints]
    return max(phases.count(p) for p in set(phases))


def bus_loads(bus_of_joint, n_buses: int, status_every: int, rate: float,
              bitrate: int) -> list[BusLoad]:
    per_joint = frame_bits(LAYOUTS["cmd"][0]) + frame_bits(LAYOUTS["fb"][0])
    status = frame_bits(LAYOUTS["status"][0])
    out = []
    for b in range(n_buses):
        joints = [j for j, bj in enumerate(bus_of_joint) if bj == b]
        bits = len(joints) * per_joint + _status_per_cycle(joints, status_every) * status
        out.append(BusLoad(b, tuple(joints), bits, bits * rate / bitrate))
    return out


def contiguous(n: int, buses: int) -> tuple[int, ...]:
    per = -(-n // buses)
    return tuple(j // per for j in range(n))


def _fits(n, buses, every, rate, bitrate, limit) -> bool:
    return all(b.utilisation <= limit
               for b in bus_loads(contiguous(n, buses), buses, every, rate, bitrate))


def _what_fits(n: int, loads: list[BusLoad], every: int, rate: float, bitrate: int,
               limit: float) -> str:
    worst = max(b.bits_per_cycle for b in loads)
    hints = [f"at most {math.floor(limit * bitrate / worst)} Hz on these buses"]
    for buses in range(len(loads) + 1, n + 1):
        if _fits(n, buses, every, rate, bitrate, limit):
            per = -(-n // buses)
            hints.append(f"or {buses} buses ({per} joint{'s' if per > 1 else ''} each) at "
                         f"{rate:g} Hz")
            break
    else:
        one = bus_loads((0,), 1, every, rate, bitrate)[0].bits_per_cycle
        hints.append(f"not even one joint a bus fits at {rate:g} Hz (at most "
                     f"{math.floor(limit * bitrate / one)} Hz)")
    return "; ".join(hints)


def check_load(n: int, bus_of_joint, n_buses: int, every: int, rate: float, bitrate: int,
               limit: float, where: str) -> None:
    loads = bus_loads(bus_of_joint, n_buses, every, rate, bitrate)
    for b in loads:
        if b.utilisation > limit:
            raise ModelError(
                f"{where}: bus {b.bus} carries {len(b.joints)} joints: {b.bits_per_cycle} bits "
                f"a cycle × {rate:g} Hz = {100 * b.utilisation:.1f} % of {bitrate / 1e3:g} "
                f"kbit/s, above {100 * limit:g} %; fits: "
                + _what_fits(n, loads, every, rate, bitrate, limit))


def _int(where, key, value, lo, hi) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ModelError(f"{where}: {key} = {value!r} must be an integer in {lo}..{hi}")
    return value


def _pos(where, key, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value > 0):
        raise ModelError(f"{where}: {key} = {value!r} must be a positive number")
    return float(value)


def _int_list(where, key, value, n, lo, hi) -> tuple[int, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise ModelError(f"{where}: {key} must be a list of {n} integers (one per joint)")
    return tuple(_int(where, f"{key}[{i}]", v, lo, hi) for i, v in enumerate(value))


def bus_definition(robot, rate: float) -> BusDefinition:
    """The bus of `robot` (its config's ``[bus]`` table) at the control rate `rate` (Hz),
    checked: ids unique and 11-bit, STOP lowest, every joint on a bus, the load below the
    limit. Errors are one line (ModelError)."""
    cfg = robot.config
    table, where = cfg.table("bus", KEYS)
    n = robot.n
    rate = _pos(where, "rate", rate)
    bitrate = _int(where, "bitrate", table.get("bitrate", 1_000_000), 10_000, 1_000_000)
    every = _int(where, "status_every", table.get("status_every", 10), 1, 10_000)
    limit = _pos(where, "max_utilisation", table.get("max_utilisation", 0.7))
    if limit > 1:
        raise ModelError(f"{where}: max_utilisation = {limit:g} must be at most 1")
    if "bus_of_joint" in table:
        bus_of_joint = _int_list(where, "bus_of_joint", table["bus_of_joint"], n, 0, 254)
        n_buses = _int(where, "buses", table.get("buses", max(bus_of_joint) + 1), 1, 255)
        if max(bus_of_joint) >= n_buses:
            raise ModelError(f"{where}: bus_of_joint names bus {max(bus_of_joint)} but there "
                             f"are {n_buses} buses (0..{n_buses - 1})")
    elif "buses" in table:
        n_buses = _int(where, "buses", table["buses"], 1, 255)
        bus_of_joint = contiguous(n, n_buses)
    else:  # the fewest of the Teensy's buses that carry the arm; else report for all three
        n_buses = next((b for b in range(1, MAX_BUSES_TEENSY + 1)
                        if _fits(n, b, every, rate, bitrate, limit)), MAX_BUSES_TEENSY)
        bus_of_joint = contiguous(n, n_buses)
    if n_buses > n and "buses" in table:
        raise ModelError(f"{where}: buses = {n_buses} is more than the {n} joints")
    nodes = _int_list(where, "nodes", table.get("nodes", list(range(1, n + 1))), n, 0, MAX_ID)
    stop_id = _int(where, "stop_id", table.get("stop_id", 0), 0, MAX_ID)
    scales = {k: _pos(where, k, table.get(k, v)) for k, v in SCALES.items()}
    limits = table.get("torque_limit", [float(t) for t in robot.tau_max])
    if isinstance(limits, int | float) and not isinstance(limits, bool):
        limits = [limits] * n
    if not isinstance(limits, list) or len(limits) != n:
        raise ModelError(f"{where}: torque_limit must be a number or a list of {n}")
    limits = tuple(_pos(where, f"torque_limit[{i}]", v) for i, v in enumerate(limits))
    full_scale = 32767 * scales["tau_scale"]
    for i, t in enumerate(limits):
        if t > full_scale:
            raise ModelError(f"{where}: torque_limit[{i}] = {t:g} N·m does not fit the int16 "
                             f"torque at tau_scale = {scales['tau_scale']:g} (at most "
                             f"{full_scale:g} N·m): raise tau_scale")
    timeout = _pos(where, "command_timeout", table.get("command_timeout", 0.01))
    dog = watchdog(cfg, rate)
    timeout_cycles = dog.command_timeout(timeout)

    frames = [Frame("STOP", "stop", -1, stop_id, ALL_BUSES, 0, "FW", 0)]
    for kind in ("enable", "cmd", "fb", "status"):
        base = _int(where, f"{kind}_base", table.get(f"{kind}_base", BASES[kind]), 0, MAX_ID)
        for j in range(n):
            can_id = base + nodes[j]
            if can_id > MAX_ID:
                raise ModelError(f"{where}: {kind.upper()} id of joint {j} ({robot.joint_names[j]})"
                                 f" = {kind}_base {base:#x} + node {nodes[j]} = {can_id:#x} is "
                                 f"outside 11 bits (max {MAX_ID:#x})")
            sender = "FW" if kind in ("enable", "cmd") else f"DRIVE_J{j + 1}"
            period = {"cmd": 1, "fb": 1, "status": every}.get(kind, 0)
            frames.append(Frame(f"{kind.upper()}_J{j + 1}", kind, j, can_id, bus_of_joint[j],
                                LAYOUTS[kind][0], sender,
                                max(1, round(1000 * period / rate)) if period else 0))
    seen: dict[int, str] = {}
    for f in frames:
        if f.can_id in seen:
            raise ModelError(f"{where}: duplicate CAN id {f.can_id:#x}: {seen[f.can_id]} and "
                             f"{f.name}")
        seen[f.can_id] = f.name
    lowest = min(f.can_id for f in frames[1:])
    if stop_id > lowest:
        raise ModelError(f"{where}: stop_id {stop_id:#x} must be the lowest id (it is above "
                         f"{seen[lowest]} = {lowest:#x})")
    check_load(n, bus_of_joint, n_buses, every, rate, bitrate, limit, where)
    return BusDefinition(
        robot=Path(robot.urdf_path).name, config=Path(cfg.path).name if cfg.path else None,
        joint_names=tuple(robot.joint_names), rate=rate, bitrate=bitrate, n_buses=n_buses,
        bus_of_joint=tuple(bus_of_joint), nodes=nodes, stop_id=stop_id, status_every=every,
        max_utilisation=limit, scales=scales, torque_limit=limits,
        timeout_cycles=timeout_cycles, watchdog=dog, frames=tuple(frames))


# -- the DBC ---------------------------------------------------------------------------------

def _source(defn: BusDefinition) -> str:
    cfg = f" and {defn.config}" if defn.config else ""
    return f"tvude {__version__} from {defn.robot}{cfg} at {defn.rate:g} Hz"


def build_database(defn: BusDefinition):
    """The bus as a cantools Database (messages, nodes, attributes)."""
    from collections import OrderedDict

    from cantools.database import Database, Message, Node, Signal
    from cantools.database.can.bus import Bus
    from cantools.database.can.formats.dbc import DbcSpecifics
    from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute
    from cantools.database.can.formats.dbc.dbc_attribute_definition import DbcAttributeDefinition
    from cantools.database.conversion import BaseConversion

    bus_def = DbcAttributeDefinition("TvudeBus", default_value=0, kind="BO_", type_name="INT",
                                     minimum=0, maximum=ALL_BUSES)
    rate_def = DbcAttributeDefinition("TvudeRateHz", default_value=0, type_name="FLOAT",
                                      minimum=0, maximum=1e6)
    buses_def = DbcAttributeDefinition("TvudeBuses", default_value=1, type_name="INT",
                                       minimum=1, maximum=ALL_BUSES)
    timeout_def = DbcAttributeDefinition("TvudeTimeoutCycles", default_value=1,
                                         type_name="INT", minimum=1, maximum=1_000_000)
    status_def = DbcAttributeDefinition("TvudeStatusEvery", default_value=1, type_name="INT",
                                        minimum=1, maximum=10_000)
    feedback_def = DbcAttributeDefinition("TvudeFeedbackCycles", default_value=1,
                                          type_name="INT", minimum=1, maximum=1_000_000)
    definitions = OrderedDict((d.name, d) for d in (bus_def, rate_def, buses_def, timeout_def,
                                                    status_def, feedback_def))
    messages = []
    for f in defn.frames:
        length, layout = LAYOUTS[f.kind]
        signals = []
        for name, start, bits, signed, scale_key, unit in layout:
            scale = defn.scales[scale_key] if scale_key else 1
            lo = -(1 << (bits - 1)) if signed else 0
            hi = (1 << (bits - 1)) - 1 if signed else (1 << bits) - 1
            choices = {0: "Disable", 1: "Enable"} if name == "Enable" else None
            receivers = [f"DRIVE_J{f.joint + 1}"] if f.sender == "FW" else ["FW", "HOST"]
            signals.append(Signal(
                name, start, bits, "little_endian", signed,
                conversion=BaseConversion.factory(scale=scale, offset=0, choices=choices,
                                                  is_float=False),
                minimum=lo * scale, maximum=hi * scale, unit=unit or None,
                receivers=receivers))
        attrs = OrderedDict(TvudeBus=DbcAttribute(f.bus, bus_def))
        comment = {"stop": "every node: torque off, latch STOPPED (sent on every bus)",
                   "enable": "1: clear latched faults and enable; 0: disable",
                   "cmd": "joint-side torque command, Seq: the cycle counter",
                   "fb": "every cycle: measured position, velocity, fault bits, last Seq",
                   "status": f"every {defn.status_every} cycles: current, winding temperature, "
                   "faults, state (ENABLED 1, LIMITED 2)"
                   }[f.kind]
        messages.append(Message(
            f.can_id, f.name, length, signals, comment=comment,
            senders=["FW", "HOST"] if f.kind == "stop" else [f.sender],
            cycle_time=f.cycle_ms or None, dbc_specifics=DbcSpecifics(attributes=attrs),
            bus_name="tvude", strict=True))
    nodes = [Node("FW", "the controller (Teensy 4.1)"), Node("HOST", "supervision")]
    nodes += [Node(f"DRIVE_J{j + 1}", f"drive of joint {name}")
              for j, name in enumerate(defn.joint_names)]
    db_attrs = OrderedDict(
        TvudeRateHz=DbcAttribute(defn.rate, rate_def),
        TvudeBuses=DbcAttribute(defn.n_buses, buses_def),
        TvudeTimeoutCycles=DbcAttribute(defn.timeout_cycles, timeout_def),
        TvudeStatusEvery=DbcAttribute(defn.status_every, status_def),
        TvudeFeedbackCycles=DbcAttribute(defn.watchdog.feedback, feedback_def))
    return Database(messages, nodes, [Bus("tvude", baudrate=defn.bitrate)],
                    version=f"Generated by {_source(defn)}. Do not edit: regenerate with "
                    "`tvude codegen`.",
                    dbc_specifics=DbcSpecifics(attributes=db_attrs,
                                               attribute_definitions=definitions))


# -- the codec -------------------------------------------------------------------------------

def render_codec(defn: BusDefinition, dbc_text: str) -> str:
    ids = {kind: defn.ids(kind) for kind in KINDS}
    joint_of_id = {f.can_id: f.joint for f in defn.frames if f.joint >= 0}
    kind_of_id = {f.can_id: KINDS.index(f.kind) for f in defn.frames}
    s = defn.scales
    values = {
        "header": f"Generated by {_source(defn)} (DBC sha256 "
                  f"{hashlib.sha256(dbc_text.encode()).hexdigest()[:16]}): the codec of "
                  "bus/tvude_bus.dbc. Do not edit: regenerate with `tvude codegen`.",
        "N_JOINTS": defn.n, "N_BUSES": defn.n_buses, "BUS_OF_JOINT": repr(defn.bus_of_joint),
        "STOP_ID": defn.stop_id, "CMD_ID": repr(ids["cmd"]), "FB_ID": repr(ids["fb"]),
        "STATUS_ID": repr(ids["status"]), "ENABLE_ID": repr(ids["enable"]),
        "STOP_LEN": LAYOUTS["stop"][0], "CMD_LEN": LAYOUTS["cmd"][0],
        "FB_LEN": LAYOUTS["fb"][0], "STATUS_LEN": LAYOUTS["status"][0],
        "ENABLE_LEN": LAYOUTS["enable"][0], "RATE_HZ": repr(defn.rate),
        "STATUS_EVERY": defn.status_every, "TIMEOUT_CYCLES": defn.timeout_cycles,
        **defn.watchdog.constants(),
        "TAU_SCALE": repr(s["tau_scale"]), "Q_SCALE": repr(s["q_scale"]),
        "QD_SCALE": repr(s["qd_scale"]), "CURRENT_SCALE": repr(s["current_scale"]),
        "TEMPERATURE_SCALE": repr(s["temperature_scale"]),
        "JOINT_OF_ID": repr(dict(sorted(joint_of_id.items()))),
        "KIND_OF_ID": repr(dict(sorted(kind_of_id.items()))),
        "FAULTS": "\n".join(f"FAULT_{k} = const({v:#04x})" for k, v in FAULTS.items()),
        "FAULT_MASK": f"{FAULT_MASK:#04x}",
        "STATES": "\n".join(f"STATE_{k} = const({v:#04x})" for k, v in STATES.items()),
    }
    return Template((TEMPLATES / "tvude_bus.py.in").read_text()).substitute(values)


def write_bus(defn: BusDefinition, out_dir: str | Path) -> None:
    """Write ``bus/tvude_bus.dbc`` and ``micropython/tvude_bus.py`` into `out_dir`."""
    out = Path(out_dir)
    dbc = build_database(defn).as_dbc_string()
    (out / "bus").mkdir(parents=True, exist_ok=True)
    (out / "bus" / "tvude_bus.dbc").write_text(dbc)
    (out / "micropython").mkdir(parents=True, exist_ok=True)
    (out / "micropython" / "tvude_bus.py").write_text(render_codec(defn, dbc))
