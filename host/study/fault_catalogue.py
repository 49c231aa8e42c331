"""The fault catalogue (docs/faults.md): named, parameterised faults, each with the reaction it
must provoke in each controller when run through the rig (`fault_matrix`).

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
