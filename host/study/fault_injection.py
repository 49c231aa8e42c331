"""A fault injected at the rig's seams: the setpoints, feedback and command frames it changes,
and what the firmware and the supervisor did after each cycle (the reaction)."""

from __future__ import annotations

import numpy as np
from tvude.host.run.supervisor import FW_TRACKING, RUNNING, stop_ramp

from .fault_catalogue import Fault


class Injector:
    """A fault at the rig's seams (host/rig/firmware_rig.py `Rig.inject`): which setpoints are
    sent and with what values, which feedback frames reach the firmware, which command frames
    reach the drives, and after each cycle (forged messages, the drives' limit, the host
    supervisor and its reaction). `k_fault`: the cycle the fault starts at."""

    def __init__(self, fault: Fault, k_fault: int, rate: float, defn, db, supervisor,
                 seed: int = 0, clip=None, k_watch: int = 0):
        self.f, self.k0, self.rate, self.defn = fault, k_fault, rate, defn
        self.rng = np.random.default_rng(seed)
        self.sup = supervisor
        self.fb_ids = defn.ids("fb")
        self.joint_of = {f.can_id: f.joint for f in defn.frames if f.joint >= 0}
        self.fb_msg = [db.get_message_by_name(f"FB_J{j + 1}") for j in range(defn.n)]
        self.held: list = []          # feedback frames held back a cycle (jitter)
        self.stuck_at: float | None = None
        self.stuck_k: int | None = None   # the cycle the encoder stuck in
        self.clip = clip                  # the drives' torque limit from the fault on
        self.k_watch = k_watch            # the supervisor watches from here (the settle's end)
        self.ramp = None              # the supervisor's stop: (q, qd, qdd) rows from its cycle
        self.ramp_k = 0
        self.fw_states: list[int] = []
        self.reasons: list[int] = []
        self.reaction_k: int | None = None
        self.trip = None
        self.pre_trip = None          # the supervisor tripped before the fault
        self.dropped = 0
        self.forged_sent = 0
        self.rejected_before: dict | None = None
        self.rejected_after: dict | None = None
        self.burst = (k_fault, k_fault + int(fault.bus.get("burst_cycles", 0)))

    def _active(self, k: int) -> bool:
        return k >= self.k0

    # -- the seams ----------------------------------------------------------------------------
    def setpoint(self, k: int) -> bool:
        return not (self.f.link.get("stop_stream") and self._active(k))

    def setpoint_values(self, k: int, q, qd, qdd):
        if self.ramp is not None:
            i = min(k - self.ramp_k, len(self.ramp[0]) - 1)
            return self.ramp[0][i], self.ramp[1][i], self.ramp[2][i]
        j = self.f.link.get("nan_joint")
        if j is not None and k == self.k0:
            q = np.array(q, dtype=float)
            q[j] = np.nan
        if self.sup is not None:
            self.sup.setpoint_sent(q, qd)
        return q, qd, qdd

    def _lost(self, k: int) -> bool:
        if not self._active(k):
            return False
        if self.burst[0] <= k < self.burst[1]:
            return True
        p = self.f.bus.get("loss", 0.0)
        return p > 0 and self.rng.random() < p

    def feedback(self, k: int, frames: list) -> list:
        bus = self.f.bus
        out = []
        late, self.held = self.held, []
        for bus_i, can_id, data in frames:
            j = self.joint_of.get(can_id)
            if self._active(k) and j is not None and j == bus.get("silent_joint"):
                continue
            if can_id in self.fb_ids and self._active(k):
                data = self._encoder(k, j, data)
            if self._lost(k):
                self.dropped += 1
                continue
            if bus.get("jitter") and self._active(k) and self.rng.random() < bus["jitter"]:
                self.held.append((bus_i, can_id, data))
                continue
            out.append((bus_i, can_id, data))
        return late + out   # a late frame arrives before the cycle's own: the newer wins

    def _encoder(self, k: int, j: int, data: bytes) -> bytes:
        bus = self.f.bus
        glitch = j == bus.get("glitch_joint") and k < self.k0 + bus.get("glitch_cycles", 1)
        stuck = j == bus.get("stuck_joint")
        if not (glitch or stuck):
            return data
        msg = self.fb_msg[j]
        values = msg.decode(data, decode_choices=False, scaling=True)
        if stuck:
            if self.stuck_at is None:
                if abs(values["Velocity"]) < bus.get("stuck_speed", 0.0):
                    return data   # not yet as fast as the fault asks
                self.stuck_at, self.stuck_k = values["Position"], k
            values["Position"] = self.stuck_at
            values["Velocity"] = 0.0
        else:
            values["Position"] += bus["glitch"]
        return msg.encode(values)

    def command(self, k: int, bus_i: int, can_id: int) -> bool:
        j = self.joint_of.get(can_id)
        if self._active(k) and j is not None and j == self.f.bus.get("silent_joint"):
            return False
        if self._lost(k):
            self.dropped += 1
            return False
        return True

    def after(self, rig, k: int, state) -> None:
        self.fw_states.append(int(state.state))
        self.reasons.append(int(state.reason))
        if k == self.k0:
            if self.clip is not None:
                rig.drives.limit = np.minimum(rig.drives.limit, self.clip)
            if self.f.link.get("forge"):
                self.rejected_before = dict(rig.link.rejected)
                self._forge(rig)
        if k == self.k0 + 2 and self.f.link.get("forge"):
            self.rejected_after = dict(rig.link.rejected)
        sup = self.sup
        if sup is None:
            return
        now = k / self.rate
        if sup.state != RUNNING and state.state == FW_TRACKING and sup.trip is None \
                and k >= self.k_watch:
            sup.go(RUNNING, "firmware TRACKING", now, k)
        trip = sup.observe(state, now)
        # a fault in the plant's parameters (coarser encoders, other masses, more delay) acts
        # from the start: what the supervisor sees before FAULT_AT is its reaction too
        watched = self._active(k) or bool(self.f.plant)
        if trip is not None and not watched and self.pre_trip is None:
            self.pre_trip = trip   # the fault-free part already past a bound: no reference
        if trip is None or not watched:
            return
        self.trip, self.reaction_k = trip, k
        if trip.reaction == "stop":
            self.ramp = stop_ramp(state.q, state.qd, sup.decel, self.rate,
                                  hold_cycles=int(2 * self.rate))
            self.ramp_k = k + 1
        elif trip.reaction == "hold":
            rig.command("hold")
        else:
            rig.command("compliant", 1)

    def _forge(self, rig) -> None:
        """DISARM three ways the firmware must refuse: unsigned, signed with another key, and
        signed with the right key but an old timestamp (a replay); and a forged PARAM_SET."""
        from tvude.codegen.mavlink import FIRMWARE_COMPID, FIRMWARE_SYSID
        from tvude.host.wire.link import COMMANDS
        from tvude.host.wire.mavlink_dialect import encoder

        mav = rig.link.mav
        cmd = getattr(mav, COMMANDS["disarm"][0])
        wrong = bytes(reversed(rig.key))
        for enc in (encoder(None), encoder(wrong), encoder(rig.key, timestamp=1)):
            msgs = (mav.MAVLink_command_long_message(FIRMWARE_SYSID, FIRMWARE_COMPID, cmd, 0,
                                                     0.0, 0, 0, 0, 0, 0, 0),
                    mav.MAVLink_command_long_message(FIRMWARE_SYSID, FIRMWARE_COMPID,
                                                     mav.ARM_CMD_SET_CONTROLLER, 0, 2.0, 0, 0,
                                                     0, 0, 0, 0))
            for m in msgs:
                rig.link.conn.write(m.pack(enc))
                self.forged_sent += 1

    # -- what happened --------------------------------------------------------------------------
    def reaction(self) -> str:
        if self.pre_trip is not None:
            return "held before"   # the supervisor tripped before the fault: nothing to judge
        after = self.fw_states[0 if self.f.plant else self.k0:]
        if 5 in after:
            return "fault"
        if self.trip is not None:
            return {"stop": "stop", "hold": "hold", "compliant": "compliant"}[self.trip.reaction]
        if 4 in after:
            return "hold"
        return "track"
