"""The joint drives, emulated: they answer on the bus as the real drives would.

Each drive listens to its ENABLE and CMD frames and to STOP on its bus, applies the commanded
torque to the plant FMU (held until the next command, clipped at the drive's own limit) and
reports the FMU's measured state in its FB frame every cycle and its current and winding
temperature in a STATUS frame every `status_every` cycles, quantised by the DBC's scaling
(frames are encoded and decoded with cantools from the generated DBC).

Faults latch (torque off, the bit set) until the drive is enabled again:
  TIMEOUT   enabled, and no command for `timeout_cycles` cycles
  STOPPED   a STOP frame on the drive's bus (it also disables the drive)
  OVERTEMP  the winding temperature (a first-order thermal model of I²R heating) above limit
  INTERNAL  injected by a test (`inject_fault`): the drive's own fault
A drive starts disabled (torque off, its holding brake engaged; STATUS's state byte without
ENABLED), as a real drive does at power-up; whenever it is not running (disabled or faulted)
its brake holds the joint (`brakes`, the plant FMU's `brake` input); LIMITED in the state
byte says its last command was clipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tvude.codegen.bus import FAULT_MASK, FAULTS, STATES, BusDefinition

TIMEOUT, STOPPED, OVERTEMP = FAULTS["TIMEOUT"], FAULTS["STOPPED"], FAULTS["OVERTEMP"]
INTERNAL = FAULTS["INTERNAL"]
ENABLED, LIMITED = STATES["ENABLED"], STATES["LIMITED"]


@dataclass(frozen=True)
class DriveModel:
    """Electrical and thermal constants of every drive (joint side)."""

    rated_current: float = 10.0     # A at the torque limit: torque constant = limit / this
    resistance: float = 0.5         # Ω, winding
    thermal_resistance: float = 2.0  # K/W, winding to ambient
    thermal_capacity: float = 50.0  # J/K
    ambient: float = 25.0           # °C
    temperature_limit: float = 90.0  # °C: OVERTEMP above
    brake: bool = True              # a holding brake, engaged while the drive is not running


class DriveEmulator:
    """The drives of one arm. `receive` each frame of a cycle, then `apply` the torques to the
    plant, step it, and send `feedback` of the next cycle."""

    def __init__(self, defn: BusDefinition, db, model: DriveModel = DriveModel()):
        n = defn.n
        self.defn, self.db, self.model = defn, db, model
        self.limit = np.asarray(defn.torque_limit, dtype=float)
        self.enabled = np.zeros(n, dtype=bool)
        self.faults = np.zeros(n, dtype=np.uint8)   # latched bits
        self.limited = np.zeros(n, dtype=bool)
        self.command = np.zeros(n)                  # the last torque received, N·m
        self.seq = np.zeros(n, dtype=np.uint8)
        self.fresh = np.zeros(n, dtype=bool)        # a command arrived this cycle
        self.missed = np.zeros(n, dtype=int)
        self.tau = np.zeros(n)                      # applied this cycle
        self.temperature = np.full(n, model.ambient)
        self.counts = {"cmd": 0, "enable": 0, "stop": 0, "unknown": 0, "malformed": 0}
        self._kind = {f.can_id: (f.kind, f.joint) for f in defn.frames}
        self._msg = {f.can_id: db.get_message_by_frame_id(f.can_id) for f in defn.frames}
        self._fb = [db.get_message_by_name(f"FB_J{j + 1}") for j in range(n)]
        self._status = [db.get_message_by_name(f"STATUS_J{j + 1}") for j in range(n)]
        self._fb_id = defn.ids("fb")
        self._status_id = defn.ids("status")
        vel = self._fb[0].get_signal_by_name("Velocity")
        self._qd_range = (vel.minimum, vel.maximum)

    # -- the bus side ------------------------------------------------------------------------
    def receive(self, bus: int, can_id: int, data: bytes) -> None:
        """A frame seen on `bus`. Frames of other nodes (FB, STATUS) and unknown ids are
        ignored; a frame of the wrong length is counted as malformed and ignored."""
        kind, j = self._kind.get(can_id, (None, -1))
        if kind in (None, "fb", "status"):
            self.counts["unknown"] += kind is None
            return
        msg = self._msg[can_id]
        if len(data) != msg.length:
            self.counts["malformed"] += 1
            return
        if kind == "stop":
            self.counts["stop"] += 1
            on_bus = np.asarray(self.defn.bus_of_joint) == bus
            self.faults[on_bus] |= STOPPED
            self.enabled[on_bus] = False
            self.tau[on_bus] = 0.0
            return
        if self.defn.bus_of_joint[j] != bus:
            return  # the drive is on another bus: it never sees this frame
        values = msg.decode(data, decode_choices=False)
        if kind == "enable":
            self.counts["enable"] += 1
            if values["Enable"]:
                self.faults[j] = 0
                self.enabled[j] = True
                self.missed[j] = 0
            else:
                self.enabled[j] = False
            self.tau[j] = 0.0
        elif kind == "cmd":
            self.counts["cmd"] += 1
            self.command[j] = values["Torque"]
            self.seq[j] = values["Seq"]
            self.fresh[j] = True

    def inject_fault(self, j: int, bits: int = INTERNAL) -> None:
        self.faults[j] |= bits

    def running(self) -> np.ndarray:
        return self.enabled & (self.faults & FAULT_MASK == 0)

    def brakes(self) -> np.ndarray:
        """The holding brakes (the plant's `brake` input): engaged while a drive is disabled
        or faulted, as a real joint's spring-applied brake is when its drive drops torque."""
        return ~self.running() if self.model.brake else np.zeros(self.defn.n, dtype=bool)

    def apply(self, dt: float) -> np.ndarray:
        """End of a cycle: the torques the drives apply over the next `dt` (returned)."""
        m = self.model
        self.missed = np.where(self.fresh, 0, self.missed + 1)
        self.faults[self.enabled & (self.missed >= self.defn.timeout_cycles)] |= TIMEOUT
        self.faults[self.temperature > m.temperature_limit] |= OVERTEMP
        run = self.running()
        clipped = np.clip(self.command, -self.limit, self.limit)
        self.limited = run & (clipped != self.command)
        self.tau = np.where(run, clipped, 0.0)
        self.fresh[:] = False
        current = self.current()
        # first order, exact for the power held over dt: C dT/dt = R I² − (T − T_amb) / R_th
        steady = m.ambient + m.resistance * current**2 * m.thermal_resistance
        decay = np.exp(-dt / (m.thermal_resistance * m.thermal_capacity))
        self.temperature = steady + (self.temperature - steady) * decay
        return self.tau

    def current(self) -> np.ndarray:
        return self.tau * self.model.rated_current / self.limit

    def fault_byte(self, j: int) -> int:
        return int(self.faults[j])

    def state_byte(self, j: int) -> int:
        return (ENABLED if self.running()[j] else 0) | (LIMITED if self.limited[j] else 0)

    def feedback(self, k: int, q: np.ndarray, qd: np.ndarray) -> list[tuple[int, int, bytes]]:
        """The frames (bus, id, data) the drives send at the start of cycle k, from the
        plant's measured q, qd: every FB, and the STATUS frames due (joint j when
        k % status_every == j % status_every)."""
        out = []
        lo, hi = self._qd_range
        every = self.defn.status_every
        for j in range(self.defn.n):
            bus = self.defn.bus_of_joint[j]
            out.append((bus, self._fb_id[j], self._fb[j].encode(
                {"Position": float(q[j]), "Velocity": min(hi, max(lo, float(qd[j]))),
                 "Faults": self.fault_byte(j), "Seq": int(self.seq[j])})))
        for j in range(self.defn.n):
            if k % every == j % every:
                out.append((self.defn.bus_of_joint[j], self._status_id[j],
                            self._status[j].encode(
                                {"Current": float(self.current()[j]),
                                 "Temperature": float(self.temperature[j]),
                                 "Faults": self.fault_byte(j),
                                 "State": self.state_byte(j)})))
        return out
