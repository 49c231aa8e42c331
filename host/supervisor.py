"""The host's supervisor: pure logic over the arm's state samples (docs/run.md).

It sees what the link reports each cycle (an `ArmState` of host/link.py, or any object with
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

WATCHES = ("position", "velocity", "torque", "tracking", "collision", "drive", "firmware",
           "link")
REACTIONS = ("stop", "hold", "compliant")
DEFAULT_REACTIONS = {"position": "stop", "velocity": "stop", "torque": "hold",
                     "tracking": "hold", "collision": "compliant", "drive": "hold",
                     "firmware": "hold", "link": "hold"}

# the run's states (docs/run.md has the table of transitions)
IDLE, ARMING, RUNNING, STOPPING, HELD, COMPLIANT, DONE, LOST, DISARMED = (
    "idle", "arming", "running", "stopping", "held", "compliant", "done", "lost", "disarmed")
# the firmware's states (codegen/dialect/tvude_arm.xml ARM_STATE)
FW_IDLE, FW_ARMED, FW_TRACKING, FW_HOLD, FW_FAULT = 1, 2, 3, 4, 5
FW_STATE_NAMES = {0: "BOOT", 1: "IDLE", 2: "ARMED", 3: "TRACKING", 4: "HOLD", 5: "FAULT"}
REASON_NAMES = {1: "SETPOINT_TIMEOUT", 2: "FEEDBACK_TIMEOUT", 4: "DRIVE_FAULT",
                8: "NONFINITE", 16: "STOP", 32: "FEEDBACK_LOST", 64: "ALLOC", 128: "HOST_LOST",
                4096: "LIMIT", 8192: "SUPERVISOR"}
LATCHED_REASONS = 0xFF | 0x1000 | 0x2000  # the low byte, LIMIT and SUPERVISOR


def reason_text(reason: int) -> str:
    names = [name for bit, name in REASON_NAMES.items() if reason & bit & LATCHED_REASONS]
    return "|".join(names) or "none"


@dataclass(frozen=True)
class CollisionSettings:
    """The d̂-jump detector (docs/run.md, "Collision detection").

    residual r = d̂ − LP(d̂) (first-order low-pass, `lowpass` s): what is new in d̂;
    normal level σ = EWMA of |r| (`adapt` s), updated only while no alarm is pending and with
    |r| clipped at the threshold, so a collision does not raise its own bar;
    threshold = max(floor_fraction · τ_max, factor · σ) per joint;
    alarm when |r| > threshold on any joint for `confirm` samples running."""

    lowpass: float = 0.02
    adapt: float = 0.5
    factor: float = 8.0
    floor_fraction: float = 0.35
    confirm: int = 3


@dataclass(frozen=True)
class SupervisorConfig:
    q_margin: float = 0.05          # rad inside each position limit
    qd_fraction: float = 0.95       # of each joint's velocity limit
    tau_fraction: float = 0.98      # of each joint's torque limit ...
    torque_cycles: int = 50         # ... held this many cycles running (saturation, not a peak)
    e_max: float = 0.05             # rad, tracking error bound
    stop_time: float = 0.1          # s: the deceleration available is q̇_max / stop_time
    latency_cycles: int = 20        # cycles before a stop acts: the firmware's buffer ahead (16),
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

    def __init__(self, tau_max, settings: CollisionSettings = CollisionSettings()):
        self.s = settings
        self.floor = settings.floor_fraction * np.asarray(tau_max, dtype=float)
        self.lp: np.ndarray | None = None
        self.sigma = np.zeros_like(self.floor)
        self.count = 0
        self.residual = np.zeros_like(self.floor)

    @property
    def threshold(self) -> np.ndarray:
        return np.maximum(self.floor, self.s.factor * self.sigma)

    def update(self, d_hat, dt: float) -> bool:
        """One sample of d̂, `dt` s after the last; True while an alarm is confirmed."""
        d = np.asarray(d_hat, dtype=float)
        if self.lp is None:
            self.lp = d.copy()
        a_lp = dt / (self.s.lowpass + dt)
        self.lp += a_lp * (d - self.lp)
        r = np.abs(d - self.lp)
        self.residual = r
        over = r > self.threshold
        self.count = self.count + 1 if over.any() else 0
        if self.count == 0:
            a_s = dt / (self.s.adapt + dt)
            self.sigma += a_s * (np.minimum(r, self.threshold) - self.sigma)
        return self.count >= self.s.confirm

    def joints_over(self) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.residual > self.threshold)]


def detect_collisions(d_hat: np.ndarray, dt: float, tau_max,
                      settings: CollisionSettings = CollisionSettings()) -> list[int]:
    """The sample indices where an alarm starts, over a recorded run (K, n) of d̂."""
    det = CollisionDetector(tau_max, settings)
    starts, up = [], False
    for k, row in enumerate(d_hat):
        alarm = det.update(row, dt)
        if alarm and not up:
            starts.append(k)
        up = alarm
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
                 rate: float = 1000.0, log=None):
        self.lim, self.cfg, self.T = limits, config, 1.0 / rate
        self.decel = limits.qd_max / config.stop_time
        self.collision = CollisionDetector(limits.tau_max, config.collision)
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
        self.heard(now)
        dt = self.T if self.last_cycle < 0 else max(1, s.cycle - self.last_cycle) * self.T
        self.last_cycle, self.last_time = s.cycle, now
        collided = self.collision.update(s.d_hat, dt)
        if self.trip is not None or self.state not in (RUNNING, STOPPING):
            return None
        if s.state not in (FW_ARMED, FW_TRACKING):
            name = FW_STATE_NAMES.get(s.state, str(s.state))
            return self._trip("firmware", f"firmware went {name} on its own (reason "
                              f"{reason_text(s.reason)})", s.cycle, now)
        q, qd = np.asarray(s.q, float), np.asarray(s.qd, float)
        n = len(self.lim.q_min)
        q, qd = q[:n], qd[:n]
        cause = self._position(q, qd)
        if cause:
            return self._trip("position", cause, s.cycle, now)
        over = np.abs(qd) > self.cfg.qd_fraction * self.lim.qd_max
        if over.any():
            j = int(np.argmax(over))
            return self._trip("velocity", f"joint {self.lim.names[j]} at {qd[j]:+.3f} rad/s, "
                              f"bound {self.cfg.qd_fraction * self.lim.qd_max[j]:.3f}",
                              s.cycle, now)
        tau = np.asarray(s.tau, float)[:n]
        high = np.abs(tau) >= self.cfg.tau_fraction * self.lim.tau_max
        self.torque_run = np.where(high, self.torque_run + 1, 0)
        if (self.torque_run >= self.cfg.torque_cycles).any():
            j = int(np.argmax(self.torque_run))
            return self._trip("torque", f"joint {self.lim.names[j]} at {tau[j]:+.2f} N·m for "
                              f"{self.torque_run[j]} cycles (bound "
                              f"{self.cfg.tau_fraction * self.lim.tau_max[j]:.2f})", s.cycle, now)
        e = np.asarray(s.e, float)[:n]
        if self.state == RUNNING and (np.abs(e) > self.cfg.e_max).any():
            j = int(np.argmax(np.abs(e)))
            return self._trip("tracking", f"joint {self.lim.names[j]} tracking error "
                              f"{e[j] * 1e3:+.1f} mrad (bound {self.cfg.e_max * 1e3:g})",
                              s.cycle, now)
        if collided and self.state == RUNNING:
            over = self.collision.joints_over()
            return self._trip("collision", "d̂ jumped on " + ", ".join(
                f"{self.lim.names[i]} ({self.collision.residual[i]:.2f} N·m > "
                f"{self.collision.threshold[i]:.2f})" for i in over[:3]), s.cycle, now)
        df = getattr(s, "drive_faults", None)
        faults = [] if df is None else [int(b) for b in np.asarray(df)[:n]]
        if any(faults):
            j = next(i for i, b in enumerate(faults) if b)
            return self._trip("drive", f"drive {self.lim.names[j]} reports faults "
                              f"{faults[j]:#04x} (ARM_STATUS)", s.cycle, now)
        return None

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

    def _position(self, q, qd) -> str | None:
        lo = self.lim.q_min + self.cfg.q_margin
        hi = self.lim.q_max - self.cfg.q_margin
        ahead = [(q, qd, "measured")]
        if self.sent is not None:
            ahead.append((self.sent[0], self.sent[1], "streamed"))
        for pos, vel, what in ahead:
            reach = pos + np.sign(vel) * self.stopping_distance(vel)
            bad = (reach > hi) | (reach < lo)
            if bad.any():
                j = int(np.argmax(bad))
                side, bound = ("upper", hi[j]) if reach[j] > hi[j] else ("lower", lo[j])
                return (f"joint {self.lim.names[j]} would stop at {reach[j]:+.4f} rad "
                        f"({what} {pos[j]:+.4f} rad at {vel[j]:+.3f} rad/s), past its {side} "
                        f"limit less the margin {bound:+.4f}")
        return None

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
