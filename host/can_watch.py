"""The host on the drives' CAN bus: the fault byte of every FB and STATUS frame (docs/bus.md),
decoded with cantools from the arm's DBC, for the supervisor's drive watch.

    socketcan:can0        a real bench (python-can's socketcan interface)
    tvude:127.0.0.1:PORT  the rig's bus (host/can_plugin.py)
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from tvude.codegen.errors import ModelError


def open_bus(spec: str):
    import can

    interface, sep, channel = spec.partition(":")
    if not sep or not channel:
        raise ModelError(f"--can {spec!r}: expected INTERFACE:CHANNEL (socketcan:can0)")
    try:
        return can.Bus(interface=interface, channel=channel)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise ModelError(f"--can {spec}: cannot open the bus: {exc}") from None


class DriveWatch:
    """Reads what is waiting on the bus (`poll`, never blocks) and returns each drive's fault
    byte from its FB and STATUS frames: [(joint, faults)]."""

    def __init__(self, robot, rate: float, bus):
        import cantools
        from tvude.codegen.bus import bus_definition, write_bus

        defn = bus_definition(robot, rate)
        with tempfile.TemporaryDirectory(prefix="tvude-dbc-") as tmp:
            write_bus(defn, tmp)
            db = cantools.database.load_file(str(Path(tmp) / "bus" / "tvude_bus.dbc"))
        self.bus = bus
        try:
            self._fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            self._fd = None      # an interface without a descriptor (virtual): recv(0) only
        self.frames = 0
        self._by_id = {}
        for f in defn.frames:
            if f.kind in ("fb", "status"):
                self._by_id[f.can_id] = (f.joint, db.get_message_by_frame_id(f.can_id))

    def _waiting(self) -> bool:
        """A frame waits on the bus's socket (select: python-can's recv(0) on the rig's
        interface would register with the hub again each time it finds nothing)."""
        import select

        if self._fd is None:
            return True
        return bool(select.select([self._fd], [], [], 0)[0])

    def poll(self, limit: int = 1000) -> list[tuple[int, int]]:
        out = []
        for _ in range(limit):
            if not self._waiting():
                break
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            entry = self._by_id.get(msg.arbitration_id)
            if entry is None:
                continue
            joint, frame = entry
            try:
                faults = int(frame.decode(bytes(msg.data), decode_choices=False)["Faults"])
            except Exception:  # noqa: BLE001 - a frame that does not decode is not a fault
                continue
            self.frames += 1
            out.append((joint, faults))
        return out

    def close(self) -> None:
        self.bus.shutdown()
