"""The host's supervisor: pure logic over the arm's state samples (docs/run.md).

It sees what the link reports each cycle (an `ArmState` of host/wire/link.py, or any object with
its fields: cycle, time, state, reason, q, qd, tau, e, d_hat, drive_faults), the wall clock,
and the drives' CAN frames, and decides when the run must end and how:

  watch        trips when
  position     a joint, continuing at its present velocity for the reaction latency and then
               braking at the deceleration available, would pass its limit minus the margin
  velocity     |q̇| above a fraction of the joint's velocity limit
  torque       |τ| above a fraction of the torque limit for `torque_cycles` cycles running
  tracking     |e| above `e_max`
  collision    the disturbance estimate d̂ jumps beyond an adaptive threshold (CollisionDetector)
  drive        a drive reports fault bits (ARM_STATUS drive_faults, or its CAN frames)
  firmware     the firmware left TRACKING on its own (HOLD, FAULT: its reason is logged)
  link         no message from the firmware for `firmware_timeout` s ("firmware lost")

Each watch's reaction is configurable: ``stop`` (the stream is replaced by a ramp to rest at
the deceleration available, then held), ``hold`` (ARM_CMD_HOLD: the firmware holds its
present setpoint at once), ``compliant`` (ARM_CMD_COMPLIANT: κ pinned to κ_min, feedforward
only, and hold). Every state change is a `Transition` with its cause.

Nothing here touches a socket: `tvude run` feeds it, and the tests feed it the co-simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from tvude.codegen.errors import ModelError
from tvude.codegen.mavlink import CYCLE_REASONS, firmware_names

WATCHES = ("position", "velocity", "torque", "tracking", "collision", "drive", "firmware",
           "link")
REACTIONS = ("stop", "hold", "compliant")
DEFAULT_REACTIONS = {"position": "stop", "velocity": "stop", "torque": "hold",
                     "tracking": "hold", "collision": "compliant", "drive": "hold",
                     "firmware": "hold", "link": "hold"}

# the run's states (docs/run.md has the table of transitions)
IDLE, ARMING, RUNNING, STOPPING, HELD, COMPLIANT, DONE, LOST, DISARMED = (
    "idle", "arming", "running", "stopping", "held", "compliant", "done", "lost", "disarmed")
# the firmware's states and reason bits: the dialect's ARM_STATE and ARM_REASON
# (codegen/dialect/tvude_arm.xml) under the names the firmware's code uses (its tvude_states.py
# is generated from the same table)
_FIRMWARE = firmware_names()
FW_STATE = _FIRMWARE["ARM_STATE"]          # {"IDLE": 1, ...}
FW_IDLE, FW_ARMED, FW_TRACKING, FW_HOLD, FW_FAULT = (
    FW_STATE[s] for s in ("IDLE", "ARMED", "TRACKING", "HOLD", "FAULT"))
FW_STATE_NAMES = {v: k for k, v in FW_STATE.items()}
REASON_NAMES = {v: k.removeprefix("R_") for k, v in _FIRMWARE["ARM_REASON"].items()}
# what the firmware latches until RESET or re-ARM: every reason but those of one cycle
LATCHED_REASONS = sum(v for v, k in REASON_NAMES.items() if k not in CYCLE_REASONS)


def reason_text(reason: int) -> str:
    names = [name for bit, name in REASON_NAMES.items() if reason & bit & LATCHED_REASONS]
    return "|".join(names) or "none"


@dataclass(frozen=True)
class CollisionSettings:
    """The d̂-jump detector (docs/run.md, "Collision detection").

    residual r = d̂ − LP(d̂) (first-order low-pass, `lowpass` s): what is new in d̂;
    normal level σ = EWMA of |r| (`adapt` s), updated only while no alarm is pending and with
    |r| clipped at the threshold, so a collision does not raise its own bar;
    threshold = max(floor_fraction · τ_max · step gain, the encoders' noise floor, factor · σ)
    per joint (the floor is a jump of d, seen through the UDE's filter: the step gain and the
    noise floor are derived from the loop, host/run/collision_calibration.py);
    alarm when |r| > threshold on any joint for `confirm_time` s running, at least `confirm`
    samples (one bad sample is not a collision): max(confirm, ⌈confirm_time · rate⌉)."""

    lowpass: float = 0.02
    adapt: float = 0.5
    factor: float = 8.0
    floor_fraction: float = 0.6
    confirm: int = 2
    confirm_time: float = 0.003


@dataclass(frozen=True)
class SupervisorConfig:
    q_margin: float = 0.05          # rad inside each position limit
    qd_fraction: float = 0.95       # of each joint's velocity limit
    tau_fraction: float = 0.98      # of each joint's torque limit ...
    torque_cycles: int = 50         # ... held this many cycles running (saturation, not a peak)
    e_max: float = 0.05             # rad, tracking error bound
    stop_time: float = 0.1          # s: the deceleration available is q̇_max / stop_time
    latency_cycles: int = 32        # cycles before a stop acts: the firmware's buffer ahead (28),
                                    # the link both ways, a cycle of telemetry
    firmware_timeout: float = 3.0   # s without a message from the firmware: "firmware lost"
    collision: CollisionSettings = CollisionSettings()
    reactions: dict = field(default_factory=lambda: dict(DEFAULT_REACTIONS))


def supervisor_config(table: dict | None, where: str = "[supervisor]") -> SupervisorConfig:
    """A SupervisorConfig from a config's ``[supervisor]`` table (every key optional; a
    ``[supervisor.reactions]`` table maps a watch to stop/hold/compliant, a
    ``[supervisor.collision]`` table sets the detector)."""
    table = dict(table or {})
    cfg = SupervisorConfig()
    reactions = dict(DEFAULT_REACTIONS)
    for watch, value in (table.pop("reactions", {}) or {}).items():
        if watch not in WATCHES:
            raise ModelError(f"{where}: reactions: unknown watch '{watch}' (known: "
                             f"{', '.join(WATCHES)})")
        if value not in REACTIONS:
            raise ModelError(f"{where}: reactions.{watch} = {value!r}: choose "
                             f"{', '.join(REACTIONS)}")
        reactions[watch] = value
    coll = CollisionSettings()
    coll_table = table.pop("collision", {}) or {}
    coll = replace(coll, **_numbers(coll_table, coll, f"{where}.collision"))
    cfg = replace(cfg, **_numbers(table, cfg, where), collision=coll, reactions=reactions)
    return cfg


def _numbers(table: dict, default, where: str) -> dict:
    known = {f.name: f for f in fields(default) if f.name not in ("collision", "reactions")}
    out = {}
    for key, value in table.items():
        if key not in known:
            raise ModelError(f"{where}: unknown key '{key}' (known: {', '.join(known)})")
        kind = type(getattr(default, key))
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                not math.isfinite(value) or value < 0:
            raise ModelError(f"{where}: {key} = {value!r} must be a non-negative number")
        out[key] = kind(value)
    return out


class CollisionDetector:
    """The d̂-jump detector of CollisionSettings, sample by sample (`update`), per joint."""

    def __init__(self, tau_max, settings: CollisionSettings = CollisionSettings(),
                 calibration=None):
        self.s = settings
        gain = 1.0 if calibration is None else calibration.step_gain
        self.floor = settings.floor_fraction * gain * np.asarray(tau_max, dtype=float)
        if calibration is not None and calibration.noise_floor is not None:
            self.floor = np.maximum(self.floor, calibration.noise_floor)
        self.lp: np.ndarray | None = None
        self.sigma = np.zeros_like(self.floor)
        self.count = 0
        self.confirm = settings.confirm
        self.residual = np.zeros_like(self.floor)

    @property
    def threshold(self) -> np.ndarray:
        return np.maximum(self.floor, self.s.factor * self.sigma)

    def confirm_samples(self, dt: float) -> int:
        """Samples running over the threshold that confirm an alarm at the sample time `dt`."""
        return max(int(self.s.confirm), math.ceil(self.s.confirm_time / dt - 1e-9))

    def update(self, d_hat, dt: float) -> bool:
        """One sample of d̂, `dt` s after the last; True while an alarm is confirmed."""
        self.update_batch(np.asarray(d_hat, dtype=float)[None, :], dt)
        return self.count >= self.confirm

    def update_batch(self, D: np.ndarray, dt: float) -> int:
        """Samples of d̂ (K, n), `dt` s apart: the row where an alarm is first confirmed (or
        already was, 0), else -1. The threshold is the one at the batch's start (σ moves over
        `adapt` = 0.5 s, a batch is a few ms); the low-pass, σ and the count run sample by
        sample (first-order recursions, `ewma`)."""
        D = np.asarray(D, dtype=float)
        if self.lp is None:
            self.lp = D[0].copy()
        a = dt / (self.s.lowpass + dt)
        Y = ewma(D, a, self.lp)
        self.lp = Y[-1].copy()
        R = np.abs(D - Y)
        thr = self.threshold
        over = (R > thr).any(axis=1)
        runs = run_lengths(over[:, None], np.array([self.count]))[:, 0]
        self.count = int(runs[-1])
        quiet = runs == 0
        if quiet.any():
            b = dt / (self.s.adapt + dt)
            self.sigma = ewma(np.minimum(R[quiet], thr), b, self.sigma)[-1].copy()
        self.confirm = self.confirm_samples(dt)
        alarm = np.flatnonzero(runs >= self.confirm)
        k = int(alarm[0]) if alarm.size else -1
        self.residual = R[k] if k >= 0 else R[-1]
        return k

    def joints_over(self) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.residual > self.threshold)]


def ewma(X: np.ndarray, a: float, y0: np.ndarray) -> np.ndarray:
    """y_k = y_{k−1} + a (x_k − y_{k−1}) over the rows of X from y0, in one product: y_k =
    (1−a)^(k+1) y0 + Σ_{i≤k} a (1−a)^(k−i) x_i."""
    K = X.shape[0]
    W = _weights(K, a)
    return W @ X + (1.0 - a) ** np.arange(1, K + 1)[:, None] * y0[None, :]


_WEIGHTS: dict = {}


def _weights(K: int, a: float) -> np.ndarray:
    key = (K, a)
    if key not in _WEIGHTS:
        if len(_WEIGHTS) > 256:
            _WEIGHTS.clear()
        lag = np.arange(K)[:, None] - np.arange(K)[None, :]
        _WEIGHTS[key] = np.where(lag >= 0, a * (1.0 - a) ** np.maximum(lag, 0), 0.0)
    return _WEIGHTS[key]


def run_lengths(flags: np.ndarray, carry: np.ndarray) -> np.ndarray:
    """For a (K, m) boolean array: how many rows running each column has been true up to and
    including each row, `carry` (m) the count before the first row."""
    K = flags.shape[0]
    idx = np.arange(K)[:, None]
    last_false = np.maximum.accumulate(np.where(flags, -1, idx), axis=0)
    return np.where(flags, np.where(last_false < 0, carry[None, :] + idx + 1, idx - last_false),
                    0)


BATCH = 10   # rows a detector sees at once offline: what the live loop gets per poll


def detect_collisions(d_hat: np.ndarray, dt: float, tau_max,
                      settings: CollisionSettings = CollisionSettings(),
                      batch: int = BATCH, calibration=None) -> list[int]:
    """The sample indices where an alarm starts, over a recorded run (K, n) of d̂, fed to
    the detector `batch` rows at a time as the live loop does."""
    det = CollisionDetector(tau_max, settings, calibration)
    starts, up = [], False
    for b in range(0, len(d_hat), batch):
        k = det.update_batch(d_hat[b:b + batch], dt)
        if k >= 0 and not up:
            starts.append(b + k)
        up = det.count >= det.confirm
    return starts


@dataclass(frozen=True)
class Limits:
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    tau_max: np.ndarray
    names: tuple

    @staticmethod
    def of(robot) -> Limits:
        return Limits(np.asarray(robot.q_min, float), np.asarray(robot.q_max, float),
                      np.asarray(robot.qd_max, float), np.asarray(robot.tau_max, float),
                      tuple(robot.joint_names))


@dataclass(frozen=True)
class Trip:
    watch: str
    reaction: str
    cause: str
    cycle: int
    time: float


@dataclass(frozen=True)
class Transition:
    time: float        # s, the host's clock (monotonic, from the supervisor's start)
    cycle: int         # the firmware's cycle it was decided on (-1: none)
    before: str
    after: str
    cause: str


class Supervisor:
    """The run's state machine and its watches. `observe` every ArmState, `tick` often (the
    link watch), `drive_frame` every CAN frame of a drive; each returns the Trip that ended the
    run, or None. The caller carries out the trip's reaction (run_script.py)."""

    def __init__(self, limits: Limits, config: SupervisorConfig = SupervisorConfig(),
                 rate: float = 1000.0, log=None, collision_calibration=None):
        self.lim, self.cfg, self.T = limits, config, 1.0 / rate
        self.decel = limits.qd_max / config.stop_time
        self.collision = CollisionDetector(limits.tau_max, config.collision,
                                           collision_calibration)
        self.state = IDLE
        self.transitions: list[Transition] = []
        self.trip: Trip | None = None
        self.last_seen: float | None = None
        self.last_cycle = -1
        self.last_time = 0.0
        self.torque_run = np.zeros(len(limits.q_min), dtype=int)
        self.drive_faults_seen = 0
        self.sent: tuple | None = None  # the last setpoint sent (q, qd): the stream's future
        self._log = log

    # -- the run's states ------------------------------------------------------------------
    def go(self, after: str, cause: str, now: float, cycle: int = -1) -> None:
        if after == self.state:
            return
        t = Transition(now, cycle, self.state, after, cause)
        self.transitions.append(t)
        self.state = after
        if self._log is not None:
            self._log(t)

    def setpoint_sent(self, q, qd) -> None:
        self.sent = (np.asarray(q, float), np.asarray(qd, float))

    # -- the watches -----------------------------------------------------------------------
    def tick(self, now: float) -> Trip | None:
        """The link watch: no message from the firmware for firmware_timeout s."""
        if self.last_seen is None:
            self.last_seen = now
        if self.trip is None and now - self.last_seen > self.cfg.firmware_timeout and \
                self.state in (ARMING, RUNNING, STOPPING, HELD, COMPLIANT):
            return self._trip("link", f"firmware lost: no message for "
                              f"{now - self.last_seen:.1f} s (bound "
                              f"{self.cfg.firmware_timeout:g} s)", self.last_cycle, now)
        return None

    def heard(self, now: float) -> None:
        """Any message from the firmware (HEARTBEAT included) keeps the link watch quiet."""
        self.last_seen = now

    def observe(self, s, now: float) -> Trip | None:
        """One cycle's ArmState."""
        return self.observe_batch([s], now)

    def observe_batch(self, states: list, now: float) -> Trip | None:
        """The ArmStates received since the last call, in order: every watch over all of them
        at once (a Python host cannot afford a numpy pass per joint per cycle at 1 kHz); the
        earliest row that trips any watch decides."""
        if not states:
            return None
        self.heard(now)
        n = len(self.lim.q_min)
        cycles = np.array([s.cycle for s in states])
        gap = cycles[0] - self.last_cycle if self.last_cycle >= 0 else 1
        dt = self.T * max(1, int(np.median(np.diff(cycles)))) if len(cycles) > 1 else \
            self.T * max(1, int(gap))
        self.last_cycle, self.last_time = int(cycles[-1]), now
        rows = {k: np.array([np.asarray(getattr(s, k), float)[:n] for s in states])
                for k in ("q", "qd", "tau", "e", "d_hat")}
        first_alarm = self.collision.update_batch(rows["d_hat"], dt)
        if self.trip is not None or self.state not in (RUNNING, STOPPING):
            return None
        K = len(states)
        found: list[tuple[int, int, str, object]] = []   # (row, watch order, watch, detail)

        def first(mask):
            hit = np.flatnonzero(mask)
            return int(hit[0]) if hit.size else None

        fw = np.array([s.state not in (FW_ARMED, FW_TRACKING) for s in states])
        if (k := first(fw)) is not None:
            found.append((k, 0, "firmware", None))
        lo = self.lim.q_min + self.cfg.q_margin
        hi = self.lim.q_max - self.cfg.q_margin
        q, qd = rows["q"], rows["qd"]
        reach = q + np.sign(qd) * self.stopping_distance(qd)
        if (k := first(((reach > hi) | (reach < lo)).any(axis=1))) is not None:
            found.append((k, 1, "position", ("measured", q[k], qd[k], reach[k])))
        elif self.sent is not None:
            sq, sqd = self.sent
            sreach = sq + np.sign(sqd) * self.stopping_distance(sqd)
            if ((sreach > hi) | (sreach < lo)).any():
                found.append((K - 1, 1, "position", ("streamed", sq, sqd, sreach)))
        vel = np.abs(qd) > self.cfg.qd_fraction * self.lim.qd_max
        if (k := first(vel.any(axis=1))) is not None:
            found.append((k, 2, "velocity", None))
        high = np.abs(rows["tau"]) >= self.cfg.tau_fraction * self.lim.tau_max
        runs = run_lengths(high, self.torque_run)
        self.torque_run = runs[-1].copy()
        if (k := first((runs >= self.cfg.torque_cycles).any(axis=1))) is not None:
            found.append((k, 3, "torque", runs[k]))
        if self.state == RUNNING:
            if (k := first((np.abs(rows["e"]) > self.cfg.e_max).any(axis=1))) is not None:
                found.append((k, 4, "tracking", None))
            if first_alarm >= 0:
                found.append((first_alarm, 5, "collision", None))
        faults = np.array([np.asarray(getattr(s, "drive_faults", np.zeros(n)), int)[:n]
                           for s in states])
        if (k := first(faults.any(axis=1))) is not None:
            found.append((k, 6, "drive", faults[k]))
        if not found:
            return None
        k, _, watch, detail = min(found, key=lambda f: (f[0], f[1]))
        s, names = states[k], self.lim.names
        if watch == "firmware":
            cause = (f"firmware went {FW_STATE_NAMES.get(s.state, str(s.state))} on its own "
                     f"(reason {reason_text(s.reason)})")
        elif watch == "position":
            what, pos, v, r = detail
            j = int(np.argmax((r > hi) | (r < lo)))
            side, bound = ("upper", hi[j]) if r[j] > hi[j] else ("lower", lo[j])
            cause = (f"joint {names[j]} would stop at {r[j]:+.4f} rad ({what} {pos[j]:+.4f} "
                     f"rad at {v[j]:+.3f} rad/s), past its {side} limit less the margin "
                     f"{bound:+.4f}")
        elif watch == "velocity":
            j = int(np.argmax(vel[k]))
            cause = (f"joint {names[j]} at {qd[k, j]:+.3f} rad/s, bound "
                     f"{self.cfg.qd_fraction * self.lim.qd_max[j]:.3f}")
        elif watch == "torque":
            j = int(np.argmax(detail))
            cause = (f"joint {names[j]} at {rows['tau'][k, j]:+.2f} N·m for {detail[j]} cycles "
                     f"(bound {self.cfg.tau_fraction * self.lim.tau_max[j]:.2f})")
        elif watch == "tracking":
            j = int(np.argmax(np.abs(rows["e"][k])))
            cause = (f"joint {names[j]} tracking error {rows['e'][k, j] * 1e3:+.1f} mrad "
                     f"(bound {self.cfg.e_max * 1e3:g})")
        elif watch == "collision":
            det = self.collision
            over = det.joints_over()
            cause = "d̂ jumped on " + ", ".join(
                f"{names[i]} ({det.residual[i]:.2f} N·m > {det.threshold[i]:.2f})"
                for i in over[:3])
        else:
            j = int(np.flatnonzero(detail)[0])
            cause = f"drive {names[j]} reports faults {int(detail[j]):#04x} (ARM_STATUS)"
        return self._trip(watch, cause, s.cycle, now)

    def drive_frame(self, joint: int, faults: int, now: float, source: str = "CAN") -> Trip | None:
        """A drive's fault byte as the host read it on the bus."""
        if faults and self.trip is None and self.state in (RUNNING, STOPPING):
            return self._trip("drive", f"drive {self.lim.names[joint]} reports faults "
                              f"{faults:#04x} ({source})", self.last_cycle, now)
        return None

    def stopping_distance(self, qd) -> np.ndarray:
        """|q̇|·(latency + one cycle to the next sample) + q̇²/(2a): how far a joint goes
        before a stop decided now or at the next sample has it at rest."""
        v = np.abs(np.asarray(qd, float))
        return v * (self.cfg.latency_cycles + 1) * self.T + v * v / (2 * self.decel)

    def _trip(self, watch: str, cause: str, cycle: int, now: float) -> Trip:
        reaction = self.cfg.reactions.get(watch, "hold")
        self.trip = Trip(watch, reaction, cause, cycle, now)
        after = {"stop": STOPPING, "hold": HELD, "compliant": COMPLIANT}[reaction]
        if watch == "link":
            after = LOST
        self.go(after, f"{watch}: {cause} → {reaction}", now, cycle)
        return self.trip


def stop_ramp(q, qd, decel, rate: float, hold_cycles: int = 0) -> tuple[np.ndarray, ...]:
    """Setpoints from (q, q̇) to rest, each joint braking at its `decel` (rad/s²), then held
    `hold_cycles`: (q, qd, qdd), each (K, n)."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    a = np.asarray(decel, float) * np.ones_like(q)
    T = 1.0 / rate
    t_stop = np.abs(qd) / a
    K = int(math.ceil(t_stop.max() / T)) + 1 + hold_cycles
    t = (np.arange(1, K + 1) * T)[:, None]
    tc = np.minimum(t, t_stop)
    sign = np.sign(qd)
    v = qd - sign * a * tc
    pos = q + qd * tc - 0.5 * sign * a * tc * tc
    acc = np.where(t < t_stop, -sign * a, 0.0) * np.ones_like(pos)
    return pos, v, acc
