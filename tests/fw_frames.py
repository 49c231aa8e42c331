"""The host side of the firmware tests' CAN frames: the default arm's generated DBC (the one
`tvude firmware build` freezes the codec of), encoded and decoded with cantools, so that the
tests' oracle is independent of the firmware's codec."""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path


@functools.cache
def bus():
    """(BusDefinition, cantools Database) of the default arm at its configured rate."""
    from helpers import written_bus
    from tvude.codegen.gains import stability_settings
    from tvude.codegen.model import load_robot

    robot = load_robot()
    return written_bus(robot, stability_settings(robot).rate,
                       Path(tempfile.mkdtemp(prefix="tvude-fw-dbc-")))


def ids(kind: str) -> tuple[int, ...]:
    """The per-joint frame ids of `kind` (cmd, fb, status, enable)."""
    return bus()[0].ids(kind)


def fb_frame(j: int, q: float, qd: float, faults: int = 0, seq: int = 0) -> bytes:
    """Joint j's feedback frame as its drive sends it (cantools, from the DBC)."""
    m = bus()[1].get_message_by_name(f"FB_J{j + 1}")
    return m.encode({"Position": q, "Velocity": qd, "Faults": faults, "Seq": seq})


def fb_values(j: int, q: float, qd: float) -> tuple[float, float]:
    """(q, qd) as the firmware reads them back: quantised by the DBC."""
    d = bus()[1].get_message_by_name(f"FB_J{j + 1}").decode(fb_frame(j, q, qd))
    return d["Position"], d["Velocity"]


def decode_cmd(can_id: int, data: bytes) -> tuple[int, float] | None:
    """(joint, torque N·m) of a CMD frame, decoded by cantools; None for another id."""
    cmd = ids("cmd")
    if can_id not in cmd:
        return None
    m = bus()[1].get_message_by_frame_id(can_id)
    return cmd.index(can_id), m.decode(bytes(data))["Torque"]
