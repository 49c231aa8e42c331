"""The fault matrix (docs/faults.md): named, parameterised faults × controllers, each with the
reaction it must provoke, run through the rig (the real firmware, its bus and the plant FMU).

A fault acts on one layer:
  plant  the FMU's parameters or inputs (model mismatch, coarse quantisation, the payload
         dropped, a tip wrench impulse, more delay)
  bus    the CAN frames between the drives and the firmware (loss, jitter, an encoder glitch
         or a stuck encoder in the feedback frame, a drive that stops answering, a lower
         torque limit in the drives)
  link   the host's side of the link (the setpoint stream stopped, a NaN setpoint, forged and
         replayed commands)

Expected reactions:
  track      tracking goes on: the firmware stays TRACKING, the supervisor does not trip, and
             the fault adds at most TRACK_FRACTION of the supervisor's tracking bound e_max to
             the fault-free run's peak error (the table gives the ratio of the two peaks)
  hold       the firmware goes to HOLD (its watchdog, or the host supervisor's hold)
  compliant  the supervisor's collision watch pins κ to κ_min and holds
  fault      the firmware latches FAULT (safe torques; a stuck encoder: the drives off, braked)
Each cell also reports whether a limit was crossed (position, velocity, torque), whether a NaN
reached the log, and how many cycles the log is missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tvude.codegen.errors import ModelError

EXPECTATIONS = ("track", "hold", "compliant", "fault")
TRACK_FRACTION = 0.5  # of the supervisor's e_max: "keep tracking with a stated degradation"
FAULT_AT = 0.4        # s into the motion, every fault starts here
AFTER = 0.8           # s of the run after the fault starts
SCENARIO = "static"   # moving, with the payload on (the payload can be dropped)


@dataclass(frozen=True)
class Fault:
    """One scenario. `expected` is one of EXPECTATIONS, or {controller: expectation} where a
    controller differs (PD+FF has no d̂, so no collision watch); `why` the one-line reason
    for it. Three expectations are derived from the fault-free run (`expectation`):
    `adds_error` (rad), what the fault adds to the measured error of joint
    `bus["glitch_joint"]`: where the fault-free error there plus that exceeds the
    supervisor's e_max, its tracking watch holds (one sample cannot tell a glitch from an
    error); `bus["stuck_speed"]`: the encoder sticks only once the joint moves that fast —
    if the fault-free run never does, nothing sticks; `bus["saturate"]`: where the
    fault-free run needs more torque than the clip, the joint falls behind: hold."""

    name: str
    layer: str
    doc: str
    expected: str | dict
    why: str = ""
    plant: dict = field(default_factory=dict)        # per-run FMU parameters
    events: tuple = ()                               # (seconds after FAULT_AT, input, value)
    bus: dict = field(default_factory=dict)          # BusInjector settings
    link: dict = field(default_factory=dict)         # LinkInjector settings
    adds_error: float = 0.0

    def expectation(self, controller: str, base=None, k0: int = 0,
                    e_max: float | None = None, clip=None) -> str:
        """The expected reaction; `base` the fault-free run's signals (e, qd, tau), `k0` the
        fault's cycle, `e_max` the tracking watch's bound (for `adds_error`), `clip` the
        drives' torque limit of `saturate`."""
        out = self.expected.get(controller, self.expected.get("*", "track")) \
            if isinstance(self.expected, dict) else self.expected
        if base is None:
            return out
        if out == "track" and self.adds_error and e_max is not None:
            j = self.bus["glitch_joint"]
            cycles = self.bus.get("glitch_cycles", 1)
            seen = np.abs(np.asarray(base["e"])[k0:k0 + cycles, j] + self.adds_error)
            if seen.size and seen.max() > e_max:
                out = "hold"
        if "stuck_speed" in self.bus:
            j = self.bus["stuck_joint"]
            if not (np.abs(np.asarray(base["qd"])[k0:, j]) >= self.bus["stuck_speed"]).any():
                out = "track"      # it never moves fast enough: the encoder never sticks
        if self.bus.get("saturate") and clip is not None:
            short = np.abs(np.asarray(base["tau"])[k0:]) - np.asarray(clip)
            out = "hold" if (short > SATURATION_SHORT * np.asarray(clip)).any() else "track"
        return out


STUCK_MARGIN = 1.1       # × the stuck-encoder test's detectable speed: the encoder sticks there
SATURATION_HOLD = 1.1    # the clip: × the largest gravity torque along the path, ...
SATURATION_OTHER = 0.1   # ... + this × τ_max (the stuck-encoder test's unknown-torque budget)
SATURATION_SHORT = 0.05  # a demand this far (× the clip) above it: the joint falls behind
LOSS_RATE = 0.01         # random frame loss, at most ...
LOSS_HOLD_CHANCE = 0.01  # ... and such that a feedback bound's run of losses is this unlikely


def loss_rate(n: int, cycles: int, bound: int) -> float:
    """The random loss rate: LOSS_RATE, or less where `bound` losses running on one of `n`
    drives' feedback somewhere in `cycles` (≈ n · cycles · p^bound) would be likelier than
    LOSS_HOLD_CHANCE — that is a HOLD, not random loss."""
    return min(LOSS_RATE, (LOSS_HOLD_CHANCE / (n * cycles)) ** (1.0 / bound))


def stuck_speeds(robot, defn) -> np.ndarray:
    """Per joint, the speed (rad/s) the matrix's encoder sticks at: STUCK_MARGIN × what the
    firmware's test catches at this rate with the plant's encoders (codegen/stuck_encoder)."""
    from tvude.codegen.stuck_encoder import speed_detected
    from tvude.fmu.plant import plant_values

    res = np.broadcast_to(np.asarray(plant_values(robot)["encoder_resolution"], float), robot.n)
    q_scale = defn.scales["q_scale"]
    return STUCK_MARGIN * np.array([speed_detected(robot, defn.rate, q_scale, max(r, q_scale),
                                                   defn.scales["tau_scale"])[j]
                                    for j, r in enumerate(res)])


def stuck_fault(fault: Fault, speeds, base_qd) -> Fault:
    """`fault` with its joint and speed: of the joints, the one whose fault-free speed after
    the fault reaches furthest past the speed it must stick at (`speeds`)."""
    from dataclasses import replace

    reach = np.abs(np.asarray(base_qd)).max(axis=0) / np.asarray(speeds)
    j = int(np.argmax(reach))
    return replace(fault, bus=dict(fault.bus, stuck_joint=j, stuck_speed=float(speeds[j])))


def saturation_clip(robot, plant_params: dict, q_path) -> np.ndarray:
    """The drives' torque limit of `torque_saturation`: enough to hold the arm (payload on) at
    any pose of `q_path` — SATURATION_HOLD × the largest gravity torque, plus
    SATURATION_OTHER × τ_max for what else acts — and not more than τ_max."""
    from tvude.fmu.plant import plant_values, true_robot

    table = dict(robot.config.sections.get("plant", {}))
    values = plant_values(robot, table)
    values["payload_mass"] = float(plant_params.get("payload_mass", values["payload_mass"]))
    true = true_robot(robot, values, payload=True)
    q_path = np.asarray(q_path, float)
    step = max(1, len(q_path) // 200)
    g = np.max([np.abs(np.asarray(true.g(q), float).ravel()) for q in q_path[::step]], axis=0)
    tau_max = np.asarray(robot.tau_max, float)
    return np.minimum(tau_max, SATURATION_HOLD * g + SATURATION_OTHER * tau_max)


def catalogue(robot, defn) -> tuple[Fault, ...]:
    """The matrix's faults for `robot` on the bus `defn` (its rate, the drives' command
    timeout, the firmware's watchdog bounds): sized from them, in cycles."""
    n = robot.n
    j = min(2, n - 1)  # the elbow on the default arm: the joint the paper shows most
    rate = defn.rate
    dog = defn.watchdog
    fb, timeout = dog.feedback, defn.timeout_cycles
    ms = 1e3 / rate

    def t(c):
        return f"{c} cycles ({c * ms:.3g} ms)"

    p = loss_rate(n, int(round(AFTER * rate)), fb)
    off = 3 * timeout
    return (
        Fault("can_loss_random", "bus", f"{100 * p:.2g} % of all frames lost, both "
              "directions, at random", "track", f"the rate is such that a drive's feedback "
              f"missing {fb} cycles running (its bound) during the run has a chance below "
              f"{100 * LOSS_HOLD_CHANCE:g} %, and a command missing {timeout} running (the "
              "drives' timeout) far less", bus={"loss": p}),
        Fault("can_loss_short", "bus", f"every frame lost for {t(fb - 1)}: a cycle shorter "
              f"than the firmware's feedback bound ({t(fb)})", "track", "every drive's "
              "feedback age stays below its bound, the drives hold their last command",
              bus={"burst_cycles": fb - 1}),
        Fault("can_loss_burst", "bus", f"every frame lost for {t(fb + 1)}: a cycle longer "
              f"than the firmware's feedback bound ({t(fb)}), a cycle shorter than the "
              f"drives' command timeout ({t(timeout)}, at least the bound + 2 cycles)", "hold",
              "the feedback watchdog holds; the drives, commanded again within their "
              "timeout, do not fault", bus={"burst_cycles": fb + 1}),
        Fault("bus_off", "bus", f"every frame lost for {t(off)}: three times the drives' "
              "command timeout", "fault", "past their timeout the drives latch TIMEOUT and "
              "brake; their fault bits are a FAULT", bus={"burst_cycles": off}),
        Fault("delay_jitter", "bus", "5 % of the feedback frames a cycle late, and a "
              "second step of measurement delay in the plant", "track",
              f"a frame one cycle late is within each drive's {fb}-cycle feedback bound; the "
              "gains keep the loop stable with a step more of delay (docs/stability.md)",
              plant={"delay_steps": 2}, bus={"jitter": 0.05}),
        Fault("encoder_jump", "bus", f"joint {j + 1}'s position jumps by 20 mrad for one "
              "cycle", "track", "one sample off by less than the tracking bound: nothing to "
              "detect, nothing may break — unless the fault-free error there plus 20 mrad is "
              "past e_max: then the tracking watch holds", adds_error=0.02,
              bus={"glitch_joint": j, "glitch": 0.02, "glitch_cycles": 1}),
        Fault("encoder_stuck", "bus", "a joint's position frozen from the first cycle it moves "
              f"at {STUCK_MARGIN:g} × the speed the stuck-encoder test catches at this rate "
              "and encoder (codegen/stuck_encoder.speed_detected); the joint: the one whose "
              "fault-free run goes furthest past that", "fault", "the firmware's test (the "
              "joint was moving, its bits stop where it cannot have stopped) opens the loop: "
              "FAULT, drives off, brakes", bus={"stuck_joint": j, "stuck_margin": STUCK_MARGIN}),
        Fault("quantisation", "plant", "encoders of 12 bits (4096 counts a turn)", "track",
              "1.5 mrad counts are far inside e_max, and slow motion between counts is not a "
              "stuck encoder (the test learns the quantum)",
              plant={"encoder_resolution": 2 * np.pi / 4096}),
        Fault("drive_silent", "bus", f"drive {j + 1} stops answering (no feedback, commands "
              "ignored)", "fault", f"its feedback age passes {t(fb)} (HOLD), then "
              f"{t(dog.feedback_lost)} (FEEDBACK_LOST): FAULT", bus={"silent_joint": j}),
        Fault("host_link_loss", "link", "the setpoint stream stops", "hold",
              f"no setpoint for {t(dog.setpoint)}: the setpoint watchdog holds",
              link={"stop_stream": True}),
        Fault("forged_commands", "link", "DISARM and a controller change, sent "
              "unsigned, wrongly signed and replayed", "track", "the signed link refuses all "
              "six: nothing changes", link={"forge": True}),
        Fault("nan_setpoint", "link", "one setpoint with a NaN", "fault",
              "a non-finite setpoint is a FAULT in the cycle it arrives",
              link={"nan_joint": j}),
        Fault("torque_saturation", "bus", "the drives clip at what holds the arm anywhere on "
              f"the path ({SATURATION_HOLD:g} × its largest gravity torque, payload on, + "
              f"{100 * SATURATION_OTHER:g} % of τ_max), below what the motion needs",
              "hold", "where the fault-free run needs more than the clip the joint falls "
              "behind: the tracking watch holds, and the clip holds the arm there (where it "
              "never needs more: track)", bus={"saturate": True}),
        Fault("payload_drop", "plant", "the 1 kg payload released while moving", "track",
              "the UDEs re-estimate d̂ within k; PD+FF's error from the payload goes away",
              events=((0.0, "payload_attached", False),)),
        Fault("collision", "plant", "a 40 N push down at the tip for 50 ms", {"pd": "hold",
              "*": "compliant"}, "the UDEs' d̂ jumps: the collision watch; PD+FF has no d̂: "
              "~20 N·m on the shoulder against K_p ≈ 80 N·m/rad is past e_max: its tracking "
              "watch holds", events=((0.0, "wrench_fz", -40.0), (0.05, "wrench_fz", 0.0))),
        Fault("model_mismatch", "plant", "link masses +50 %, friction ×3",
              {"pd": "hold", "*": "track"}, "the UDEs estimate the difference; PD+FF's error "
              "Δg/K_p (half the shoulder's gravity torque over K_p) is past e_max: it holds",
              plant={"mass_scale": [1.5] * n, "coulomb_scale": 3.0, "viscous_scale": 3.0}),
    )


@dataclass
class Cell:
    """One fault × controller: what was expected, what happened."""

    fault: str
    controller: str
    expected: str
    reaction: str
    peak_e: float
    limit_crossed: list
    nan: bool
    samples_lost: int
    detail: str = ""
    baseline_peak_e: float | None = None

    @property
    def ok(self) -> bool:
        return (self.reaction == self.expected and not self.limit_crossed and not self.nan
                and self.samples_lost == 0)


def markdown(cells: list[Cell], settings: dict) -> str:
    """The matrix as a Markdown table: a row per fault, a column per controller."""
    faults = list(dict.fromkeys(c.fault for c in cells))
    controllers = list(dict.fromkeys(c.controller for c in cells))
    by = {(c.fault, c.controller): c for c in cells}
    head = "| fault | " + " | ".join(controllers) + " |"
    rows = [head, "|" + "---|" * (len(controllers) + 1)]
    for f in faults:
        out = []
        for c in controllers:
            cell = by.get((f, c))
            if cell is None:
                out.append("–")
                continue
            mark = "✓" if cell.ok else "✗"
            text = f"{mark} {cell.reaction}"
            if cell.reaction != cell.expected:
                text += f" (expected {cell.expected})"
            text += f", peak {cell.peak_e * 1e3:.2f} mrad"
            if cell.baseline_peak_e:
                text += f" (×{cell.peak_e / cell.baseline_peak_e:.1f})"
            if cell.limit_crossed:
                text += ", crossed " + "/".join(cell.limit_crossed)
            if cell.nan:
                text += ", NaN"
            if cell.samples_lost:
                text += f", {cell.samples_lost} lost"
            out.append(text)
        rows.append(f"| {f} | " + " | ".join(out) + " |")
    ok = sum(c.ok for c in cells)
    unjudged = [c for c in cells if c.reaction == "no reference"]
    why = (f" ({len(unjudged)} of the others not judged: no reference, "
           f"{', '.join(dict.fromkeys(c.controller for c in unjudged))})" if unjudged else "")
    lines = [f"{ok} of {len(cells)} cells as expected{why}; "
             + ", ".join(f"{k} {v}" for k, v in settings.items() if not isinstance(v, dict)),
             "", *rows]
    return "\n".join(lines) + "\n"


def heatmap(cells: list[Cell], path) -> None:
    """peak |e| per cell, log colour scale, ✓/✗ written in each."""
    from tvude.host.report.plotting import LABELS, pyplot

    plt = pyplot()
    faults = list(dict.fromkeys(c.fault for c in cells))
    controllers = list(dict.fromkeys(c.controller for c in cells))
    by = {(c.fault, c.controller): c for c in cells}
    grid = np.full((len(faults), len(controllers)), np.nan)
    for i, f in enumerate(faults):
        for k, c in enumerate(controllers):
            if (f, c) in by:
                grid[i, k] = max(by[(f, c)].peak_e, 1e-6) * 1e3
    fig, ax = plt.subplots(figsize=(2.2 + 1.6 * len(controllers), 0.9 + 0.42 * len(faults)))
    from matplotlib.colors import LogNorm

    im = ax.imshow(grid, cmap="viridis", norm=LogNorm(), aspect="auto")
    for i, f in enumerate(faults):
        for k, c in enumerate(controllers):
            cell = by.get((f, c))
            if cell is not None:
                ax.text(k, i, ("✓ " if cell.ok else "✗ ") + cell.reaction, ha="center",
                        va="center", fontsize=7, color="w" if cell.ok else "r")
    ax.set_xticks(range(len(controllers)), [LABELS.get(c, c) for c in controllers])
    ax.set_yticks(range(len(faults)), faults, fontsize=8)
    fig.colorbar(im, ax=ax, label="peak |e| after the fault (mrad)")
    ax.set_title("fault matrix: reaction (✓ as expected) and peak error", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- injection in the rig ------------------------------------------------------------------------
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
        from tvude.host.run.supervisor import RUNNING, stop_ramp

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
        if sup.state != RUNNING and state.state == 3 and sup.trip is None and k >= self.k_watch:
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


# -- the matrix ----------------------------------------------------------------------------------


def _plant_overrides(robot, fault: Fault) -> dict:
    """The fault's FMU parameters; `<name>_scale` multiplies the nominal value of `<name>`."""
    from tvude.fmu.plant import plant_values

    nominal = plant_values(robot, dict(robot.config.sections.get("plant", {})))
    out = {}
    for key, value in fault.plant.items():
        if key.endswith("_scale") and key[:-6] in nominal and key != "mass_scale":
            out[key[:-6]] = np.asarray(nominal[key[:-6]], dtype=float) * value
        else:
            out[key] = value
    return out


def fault_cycle(bench) -> int:
    """The cycle of a cell's run (settle included) that every fault starts at."""
    s = bench.settings
    return int(round(s.settle * s.rate)) + int(round(FAULT_AT * s.rate))


def run_cell(bench, fault: Fault | None, controller: str, firmware_cmd, baseline: float | None,
             seed: int = 0, supervise: bool = True, base=None,
             after: float = AFTER, reference_ok: bool = True) -> tuple[Cell, object]:
    """One fault × controller through the rig; `fault` None is the fault-free run. `baseline`
    the fault-free run's peak error, `base` its signals (e, qd, tau, q: (K, n)), from which
    some expectations and the saturation's clip are derived; `after` the seconds run after the
    fault (the matrix: AFTER); `reference_ok` False: the fault-free run did not track, so the
    cell has nothing to be judged by."""
    import tempfile
    from pathlib import Path

    import cantools
    from tvude.codegen.bus import bus_definition, write_bus
    from tvude.host.rig.firmware_rig import Rig, gain_changes
    from tvude.host.run.collision_calibration import bench_calibration
    from tvude.host.run.supervisor import Limits, Supervisor, SupervisorConfig, supervisor_config
    from tvude.host.sim.bench import run_setup
    from tvude.host.sim.cosim import Event, Setpoints
    from tvude.host.sim.plant_fmu import PlantFMU

    s = bench.settings
    robot = bench.robot
    sp, _, events, plant_params = run_setup(bench, SCENARIO)
    k0 = fault_cycle(bench)
    K = min(len(sp.t), k0 + int(round(after * s.rate)))
    sp = Setpoints(sp.t[:K], sp.q[:K], sp.qd[:K], sp.qdd[:K])
    none = Fault("fault_free", "-", "no fault: the reference of the track criterion", "track")
    f = fault or none
    plant_params = dict(plant_params, **_plant_overrides(robot, f))
    t0 = float(sp.t[k0])
    events = list(events) + [Event(t0 + dt, name, value) for dt, name, value in f.events]
    cfg = supervisor_config(robot.config.sections.get("supervisor"))
    sup = Supervisor(Limits.of(robot), cfg, rate=s.rate, collision_calibration=
                     bench_calibration(bench, controller, cfg.collision.lowpass,
                                       plant_params.get("encoder_resolution"))
                     ) if supervise else None
    defn = bus_definition(robot, s.rate)
    clip = None
    if f.bus.get("saturate"):
        if base is None:
            raise ModelError(f"{f.name}: the clip is derived from the fault-free run: none given")
        clip = saturation_clip(robot, plant_params, np.asarray(base["q"])[k0:])
    if "stuck_margin" in f.bus and base is not None:
        f = stuck_fault(f, stuck_speeds(robot, defn), np.asarray(base["qd"])[k0:])
    with tempfile.TemporaryDirectory(prefix="tvude-faults-") as tmp:
        write_bus(defn, tmp)
        db = cantools.database.load_file(str(Path(tmp) / "bus" / "tvude_bus.dbc"))
        with PlantFMU(bench.fmu, plant_params, step=1.0 / s.rate) as plant, \
                Rig(defn, db, plant, list(firmware_cmd)) as rig:
            plant.set_input("payload_attached", s.payload > 0)
            # the supervisor watches the recorded run, not the switch-on (the settle): as
            # the experiments' metrics do (host/sim/bench.py)
            inj = Injector(f, k0, s.rate, defn, db, sup, seed, clip,
                           k_watch=int(round(s.settle * s.rate)))
            rig.inject = inj
            kw = {"gains": gain_changes(bench, controller)} if _takes_gains(rig) else {}
            run = rig.run(controller, sp, events, **kw)
    run.meta["stuck_k"] = inj.stuck_k   # the cycle an encoder stuck in (None: none)
    e_max = sup.cfg.e_max if sup is not None else SupervisorConfig().e_max
    cell = _cell(robot, f, controller, run, inj, k0, baseline, e_max, base)
    if not reference_ok:
        cell.reaction = "no reference"
        cell.detail = "the fault-free run did not track: nothing to judge by; " + cell.detail
    return cell, run


def _takes_gains(rig) -> bool:
    import inspect

    return "gains" in inspect.signature(rig.run).parameters


def _cell(robot, f: Fault, controller: str, run, inj: Injector, k0: int,
          baseline: float | None, e_max: float, base=None) -> Cell:
    sig = run.signals
    q, q_des = sig["q"], sig["q_des"]
    end = inj.reaction_k if inj.reaction_k is not None else len(q)
    fw = np.asarray(inj.fw_states)
    left = np.flatnonzero(fw[k0:] != 3)   # the firmware left TRACKING
    if len(left):
        end = min(end, k0 + int(left[0]))
    window = slice(k0, max(end, k0 + 1))
    e = np.abs(q[window] - q_des[window])
    peak = float(np.nanmax(e)) if e.size else 0.0
    crossed = []
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    if ((q < lo) | (q > hi)).any():
        crossed.append("position")
    if (np.abs(sig["qd"]) > np.asarray(robot.qd_max)).any():
        crossed.append("velocity")
    if (np.abs(sig["tau"]) > np.asarray(robot.tau_max) * (1 + 1e-6)).any():
        crossed.append("torque")
    nan = not all(np.isfinite(sig[k]).all() for k in ("q", "qd", "tau_applied", "tau",
                                                       "tau_drive"))
    # what a stopped arm did after the reaction: how far it moved from where it was
    drift = 0.0
    if end < len(q):
        drift = float(np.abs(q[end:] - q[end]).max())
    reaction = inj.reaction()
    expected = f.expectation(controller, base, k0, e_max, inj.clip)
    if expected in ("track", "compliant") and reaction == "hold" and baseline is not None \
            and (1 - TRACK_FRACTION) * e_max < baseline <= e_max and inj.trip is not None \
            and inj.trip.watch == "tracking" and peak <= baseline + TRACK_FRACTION * e_max:
        # the fault-free run leaves less than the stated degradation below e_max: the
        # tracking watch holds within it, before the degradation (or the collision watch)
        expected = "hold"
        headroom = f"the fault-free peak {baseline * 1e3:.1f} mrad is within ½ e_max of e_max"
    else:
        headroom = ""
    if reaction == "track" and baseline is not None and \
            peak > baseline + TRACK_FRACTION * e_max:
        reaction = "degraded"
    detail = [headroom] if headroom else []
    if inj.pre_trip is not None:
        detail.append(f"supervisor {inj.pre_trip.watch} before the fault: {inj.pre_trip.cause}")
    if inj.trip is not None:
        detail.append(f"supervisor {inj.trip.watch}: {inj.trip.cause}")
    from tvude.host.run.supervisor import LATCHED_REASONS, reason_text

    reasons = np.bitwise_or.reduce(np.asarray(inj.reasons[k0:], dtype=np.int64)
                                   & LATCHED_REASONS) if len(inj.reasons) > k0 else 0
    if reasons:

        detail.append(f"firmware {reason_text(int(reasons))}")
    if inj.rejected_after is not None:
        got = {k: inj.rejected_after.get(k, 0) - (inj.rejected_before or {}).get(k, 0)
               for k in inj.rejected_after}
        detail.append("rejected " + ", ".join(f"{k} {v}" for k, v in got.items() if v))
    if inj.dropped:
        detail.append(f"{inj.dropped} frames dropped")
    if inj.stuck_k is not None:
        j = f.bus["stuck_joint"]
        detail.append(f"joint {j + 1} stuck {inj.stuck_k - k0} cycles after the fault at "
                      f"{abs(sig['qd'][inj.stuck_k, j]):.3f} rad/s")
    if inj.clip is not None and base is not None:
        need = np.abs(np.asarray(base["tau"])[k0:]).max(axis=0)
        detail.append("clip " + "/".join(f"{c:.2f}" for c in inj.clip) + " N·m, needed "
                      + "/".join(f"{x:.2f}" for x in need))
    if end < len(q):
        when = (f"{end - k0} cycles after the fault" if end >= k0 else
                f"{k0 - end} cycles before FAULT_AT (a plant fault acts from the start)")
        detail.append(f"reacted {when}; then moved {drift * 1e3:.2f} mrad")
    lost = int(len(q) - len(inj.fw_states))
    return Cell(f.name, controller, expected, reaction, peak, crossed, nan, lost,
                "; ".join(detail), baseline)


def run_matrix(robot, controllers, settings, work, firmware_cmd, names=None,
               progress=None, announce=None, seed: int = 0) -> tuple[list[Cell], dict]:
    """Every fault (or those `names`) × controller, after a fault-free run per controller
    (the track criterion's reference)."""
    from tvude.codegen.bus import bus_definition
    from tvude.host.sim.bench import prepare

    faults = catalogue(robot, bus_definition(robot, settings.rate))
    if names:
        known = {f.name: f for f in faults}
        bad = [x for x in names if x not in known]
        if bad:
            raise ModelError(f"--fault {bad[0]}: unknown (known: {', '.join(known)})")
        faults = tuple(known[x] for x in names)
    bench = prepare(robot, [SCENARIO], list(controllers), settings, work)
    cells: list[Cell] = []
    total = len(controllers) * (len(faults) + 1)
    done = 0
    for c in controllers:
        label = f"fault-free/{c} ({done + 1}/{total})"
        if progress:
            progress(label, 0.0)
        base, base_run = run_cell(bench, None, c, firmware_cmd, None, seed)
        cells.append(base)   # the reference: it must track too
        if announce:
            announce(f"    {base.reaction}" + ("" if base.ok else "  ✗ expected track") +
                     (f"  ({base.detail})" if base.detail else ""))
        done += 1
        if progress:
            progress(label, 1.0)
        for f in faults:
            label = f"{f.name}/{c} ({done + 1}/{total})"
            if progress:
                progress(label, 0.0)
            try:
                cell, _ = run_cell(bench, f, c, firmware_cmd, base.peak_e, seed,
                                   base=base_run.signals, reference_ok=base.ok)
            except ModelError as exc:   # the cell failed to run: recorded, the matrix goes on
                cell = Cell(f.name, c, f.expectation(c), "error", float("nan"), [], False, -1,
                            str(exc), base.peak_e)
            cells.append(cell)
            done += 1
            if progress:
                progress(label, 1.0)
            if announce:
                announce(f"    {cell.reaction}" + ("" if cell.ok else
                                                   f"  ✗ expected {cell.expected}") +
                         (f"  ({cell.detail})" if cell.detail else ""))
    s = bench.settings
    defn = bus_definition(robot, s.rate)
    meta = {"rate_hz": s.rate, "delay_steps": s.delay_steps, "scenario": SCENARIO,
            "fault_at_s": FAULT_AT, "after_s": AFTER, "track_fraction_of_e_max": TRACK_FRACTION,
            "feedback_bound_cycles": defn.watchdog.feedback,
            "drive_timeout_cycles": defn.timeout_cycles, "robot": robot.name, "seed": seed}
    return cells, meta


def write_outputs(cells: list[Cell], meta: dict, out, json_path=None) -> list:
    """faults.json, faults.md and faults.png in `out` (and the JSON at `json_path`): each
    written whole to a temporary name, then renamed."""
    import json
    import os
    from dataclasses import asdict
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"cells": [dict(asdict(c), ok=c.ok) for c in cells], "settings": meta}
    text = json.dumps(doc, indent=2) + "\n"
    written = []
    for path, body in ((out / "faults.json", text), (out / "faults.md", markdown(cells, meta))):
        tmp = path.with_suffix(path.suffix + ".part")
        tmp.write_text(body)
        os.replace(tmp, path)
        written.append(path)
    tmp = out / "faults.part.png"
    heatmap(cells, tmp)
    os.replace(tmp, out / "faults.png")
    written.append(out / "faults.png")
    if json_path:
        tmp = Path(str(json_path) + ".part")
        tmp.write_text(text)
        os.replace(tmp, json_path)
        written.append(Path(json_path))
    return written
