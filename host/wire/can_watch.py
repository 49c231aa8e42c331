"""The host on the drives' CAN bus: each drive's fault byte from its FB and STATUS frames
(docs/bus.md), decoded with cantools from the arm's DBC, for the supervisor's drive watch.

    socketcan:can0        a real bench (python-can's socketcan interface; the kernel filters
                          the frames watched)
    tvude:127.0.0.1:PORT  the rig's bus (host/rig/can_plugin.py); `tvude run --sil --can rig`

What a Python host can read at 1 kHz is the limit: the bus carries a torque command and an FB
frame per joint every cycle (12 000 frames a second on the default arm) besides the STATUS
frames. Each poll stops after `budget` s, so that the setpoint stream is never starved: if the
frames come faster than that, the socket's buffer drops the excess, and a latched fault shows
in a later frame (the firmware itself acts on an FB frame's fault bits within a cycle).
"""

from __future__ import annotations

import select
import tempfile
import time
from pathlib import Path

from tvude.codegen.errors import LinkError, ModelError

KINDS = ("fb", "status")  # the frames watched
BUDGET = 3e-4             # s a poll may take (the run loop polls about every 1 ms)


def parse_spec(spec: str) -> tuple[str, str]:
    """(interface, channel) of INTERFACE:CHANNEL, else one line saying so."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ModelError(f"--can {spec!r}: expected INTERFACE:CHANNEL (socketcan:can0)")
    return interface, channel


def open_bus(spec: str, ids=()):
    """python-can's bus of INTERFACE:CHANNEL; `ids`: the only frames wanted (socketcan
    filters them in the kernel; other interfaces get them all, the watch skips the rest)."""
    import can

    interface, channel = parse_spec(spec)
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids] \
        if interface == "socketcan" and ids else None
    try:
        return can.Bus(interface=interface, channel=channel, can_filters=filters)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise LinkError(f"--can {spec}: cannot open the bus: {exc}") from None


def watched_ids(robot, rate: float, kinds=KINDS) -> list[int]:
    from tvude.codegen.bus import bus_definition

    return [f.can_id for f in bus_definition(robot, rate).frames if f.kind in kinds]


class DriveWatch:
    """Reads what is waiting on the bus (`poll`, never blocks) and returns each drive's fault
    byte from its frames of `kinds` ("status", "fb"): [(joint, faults)]."""

    def __init__(self, robot, rate: float, bus, kinds=KINDS, budget: float = BUDGET):
        import cantools
        from tvude.codegen.bus import bus_definition, write_bus

        defn = bus_definition(robot, rate)
        with tempfile.TemporaryDirectory(prefix="tvude-dbc-") as tmp:
            write_bus(defn, tmp)
            db = cantools.database.load_file(str(Path(tmp) / "bus" / "tvude_bus.dbc"))
        self.bus = bus
        self.budget = budget
        try:
            self._fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            self._fd = None      # an interface without a descriptor (virtual): recv(0) only
        self.frames = 0          # frames decoded
        self.read = 0            # frames read (the watched and the rest)
        self._by_id = {}
        for f in defn.frames:
            if f.kind in kinds:
                self._by_id[f.can_id] = (f.joint, db.get_message_by_frame_id(f.can_id))

    def _waiting(self) -> bool:
        """A frame waits on the bus's socket (select: python-can's recv(0) on the rig's
        interface would register with the hub again each time it finds nothing)."""
        if self._fd is None:
            return True
        return bool(select.select([self._fd], [], [], 0)[0])

    def poll(self, limit: int = 1000) -> list[tuple[int, int]]:
        out = []
        end = time.monotonic() + self.budget
        for _ in range(limit):
            if not self._waiting():
                break
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            self.read += 1
            entry = self._by_id.get(msg.arbitration_id)
            if entry is not None:
                joint, frame = entry
                try:
                    faults = int(frame.decode(bytes(msg.data),
                                              decode_choices=False)["Faults"])
                except Exception:  # noqa: BLE001 - a frame that does not decode: no fault
                    faults = None
                if faults is not None:
                    self.frames += 1
                    out.append((joint, faults))
            if time.monotonic() > end:
                break
        return out

    def close(self) -> None:
        self.bus.shutdown()
