"""The bench: what every run of the paper's scenarios shares, by co-simulation or in the rig.

  free       a straight line of the tool from P0 to Pt, orientation held (3 s), then hold
  static     the same with an unmodelled payload (1 kg) on the tip
  transient  holding P0 with the payload, which is removed at 0.8 s

`prepare` checks the settings, derives and checks the gains, and builds the generated core and
the plant FMU once; `Bench.plan` gives a scenario's setpoints; `run_setup` what a run starts
from; `run_one` one co-simulated run. The experiments themselves (every scenario × controller,
section V of the paper) are `tvude.host.study.experiments`.

Every run starts from rest at the first setpoint and is first held there for `settle`
seconds (not recorded; the payload, where there is one, is on), so each controller starts
settled and the metrics measure the task, not the switch-on. The setpoints come from the
QP IK (eq. 2), rounded to float32 as the link carries them to the firmware
(`link.setpoint_on_wire`); the controller is the generated C core; the plant is the FMU of
the true arm, its measurement `delay_steps` samples late (default 1: a CAN round trip).

Gains: the config's ``[controller]`` values; every velocity gain it does not give is derived
for the rate and delay in use (`codegen/gains.py`), and all are checked against the sampled
loop's stability bound before anything runs. The comparison is fair: UDE runs at the best
safe constant gain — TvUDE's cap κ_max, the largest gain the bound allows — and TvUDE moves
between κ_min and that cap; PD+FF at its own bound.

Poses (the config's ``[experiment]`` table): ``q0`` the line's start, ``displacement`` the
line (m, base frame), ``q_transient`` the transient's posture (default q0), ``joints_shown``
the joints of the figures and the Markdown table (default: all).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np
from tvude.codegen.chain import model_hash
from tvude.codegen.errors import ModelError
from tvude.codegen.gains import controller_gains, stability_settings
from tvude.codegen.model import Robot
from tvude.codegen.names import REPORT_ORDER
from tvude.host.wire.link import setpoint_on_wire

from .cosim import Event, Run, Setpoints, simulate

SCENARIOS = ("free", "static", "transient")
CONTROLLERS = REPORT_ORDER

DEFAULT_DURATION = {"free": 4.0, "static": 4.0, "transient": 2.5}
# an arm whose config has no [experiment] table: every joint at 0.4 rad (within its limits),
# a line a fifth of the reach long, inward and sideways in equal parts (horizontal, away from
# the stretched singularity)
GENERIC_Q0 = 0.4
GENERIC_LINE_FRACTION = 0.2
UDE_GAINS = ("kappa_max", "kappa")
MAX_INTERNAL_STEP = 1e-3  # s, the plant's RK4 step when the config sets none


@dataclass(frozen=True)
class Settings:
    rate: float = 1000.0          # Hz, control rate
    payload: float = 1.0          # kg, the unmodelled mass (static, transient)
    release_at: float = 0.8       # s, transient: when the payload goes
    duration: float | None = None  # s, recorded; None: 4 s (free, static), 2.5 s (transient)
    settle: float = 1.0           # s, held at the start before recording
    move_time: float = 3.0        # s, the line's duration
    q0: tuple[float, ...] | None = None           # start; None: the config's [experiment]
    displacement: tuple[float, ...] | None = None  # m, Pt − P0 in the base frame
    band: float = 1e-3            # rad, recovery band after the release
    seed: int = 1                 # sensor noise
    joints: tuple[int, ...] | None = None  # 0-based joints in the figures; None: the config's
    delay_steps: int | None = None  # measurement delay, samples; None: config, else 1
    margin: float | None = None   # of the stability bound; None: config, else 0.5
    q_transient: tuple[float, ...] | None = None  # the transient's posture; None: config or q0
    ude_gain: str = "kappa_max"   # UDE's constant gain: the best safe one (fair), or "kappa"
                                  # (κ_min of TvUDE: the paper's comparison)

    def duration_of(self, scenario: str) -> float:
        return self.duration if self.duration is not None else DEFAULT_DURATION[scenario]


def _numbers(value) -> np.ndarray | None:
    """`value` as an array of floats, or None if it is not numbers (a string, a table)."""
    if isinstance(value, bool | str | dict) or (isinstance(value, list) and any(
            isinstance(v, bool | str | dict | list) for v in value)):
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


def _pose(robot: Robot, value, what: str) -> tuple[float, ...]:
    q = _numbers(value)
    if q is None or q.shape != (robot.n,) or not np.all(np.isfinite(q)):
        raise ModelError(f"experiment: {what} must be {robot.n} finite joint angles")
    return tuple(q)


def generic_q0(robot: Robot) -> list[float]:
    """GENERIC_Q0 on every joint, kept a tenth of the range inside the limits."""
    lo = np.where(np.isfinite(robot.q_min), robot.q_min, -math.pi)
    hi = np.where(np.isfinite(robot.q_max), robot.q_max, math.pi)
    inset = 0.1 * (hi - lo)
    return np.clip(GENERIC_Q0, lo + inset, hi - inset).tolist()


def experiment_defaults(robot: Robot, s: Settings) -> Settings:
    """Fill the poses from the config's ``[experiment]`` table, or the generic values, and the
    delay and margin from its ``[stability]`` table."""
    from tvude.host.motion.workspace import reach

    table = robot.config.sections.get("experiment", {})
    known = ("q0", "displacement", "q_transient", "joints_shown")
    for key in table:
        if key not in known:
            raise ModelError(f"{robot.config.path}: [experiment]: unknown key '{key}' (known: "
                             f"{', '.join(known)})")
    q0 = _pose(robot, s.q0 if s.q0 is not None else table.get("q0", generic_q0(robot)), "q0")
    q_tr = s.q_transient if s.q_transient is not None else table.get("q_transient", q0)
    disp = s.displacement if s.displacement is not None else table.get("displacement")
    if disp is None:
        p0 = np.asarray(robot.fk(np.asarray(q0)), dtype=float)[:3, 3]
        radial = np.array([p0[0], p0[1], 0.0])
        radial = radial / np.linalg.norm(radial) if np.linalg.norm(radial) > 1e-6 \
            else np.array([1.0, 0.0, 0.0])
        u = -radial + np.cross([0.0, 0.0, 1.0], radial)
        disp = (GENERIC_LINE_FRACTION * reach(robot) * u / np.linalg.norm(u)).tolist()
    disp = _numbers(disp)
    if disp is None or disp.shape != (3,) or not np.all(np.isfinite(disp)):
        raise ModelError("experiment: displacement must be 3 finite numbers (m)")
    joints = s.joints
    if joints is None:
        shown = table.get("joints_shown", robot.joint_names)
        if not isinstance(shown, list) or not all(isinstance(j, str) for j in shown):
            raise ModelError(f"{robot.config.path}: [experiment]: joints_shown = {shown!r} must "
                             "be a list of joint names")
        unknown = [j for j in shown if j not in robot.joint_names]
        if unknown:
            raise ModelError(f"{robot.config.path}: [experiment]: joints_shown: unknown joint "
                             f"'{unknown[0]}' (joints: {', '.join(robot.joint_names)})")
        joints = tuple(robot.joint_names.index(j) for j in shown)
    stab = stability_settings(robot, rate=s.rate, delay=s.delay_steps, margin=s.margin)
    return replace(s, q0=q0, displacement=tuple(disp), joints=tuple(joints),
                   q_transient=_pose(robot, q_tr, "q_transient"), delay_steps=stab.delay,
                   margin=stab.margin)


def check_settings(s: Settings, scenarios, controllers, internal_step: float):
    """Every check before any simulation runs; one line each."""
    for sc in scenarios:
        if sc not in SCENARIOS:
            raise ModelError(f"unknown scenario '{sc}' (known: {', '.join(SCENARIOS)}, all)")
    for c in controllers:
        if c not in CONTROLLERS:
            raise ModelError(f"unknown controller '{c}' (known: {', '.join(CONTROLLERS)})")
    if not controllers:
        raise ModelError("no controller given")
    period = 1.0 / s.rate  # positive: `prepare` checked the rate before deriving the step
    ratio = period / internal_step
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ModelError(f"rate {s.rate:g} Hz: the plant's internal step {internal_step:g} s "
                         f"does not divide the control period {period:g} s (set [plant] "
                         "internal_step)")
    if not (math.isfinite(s.payload) and s.payload >= 0):
        raise ModelError(f"payload {s.payload:g} kg must not be negative")
    for sc in scenarios:
        d = s.duration_of(sc)
        if not (math.isfinite(d) and d > 0):
            raise ModelError(f"duration {d} s must be positive")
        if sc == "transient" and not 0 < s.release_at < d:
            raise ModelError(f"release time {s.release_at:g} s must be inside the transient "
                             f"run (0, {d:g}) s")
    if s.duration is not None and s.duration < s.move_time and any(
            sc in ("free", "static") for sc in scenarios):
        raise ModelError(f"duration {s.duration} s is shorter than the move ({s.move_time} s)")
    if not s.settle >= 0:
        raise ModelError("settle time must not be negative")
    if s.ude_gain not in UDE_GAINS:
        raise ModelError(f"ude gain '{s.ude_gain}' (known: {', '.join(UDE_GAINS)})")


def plan_setpoints(robot: Robot, s: Settings, scenario: str,
                   ik=None) -> tuple[Setpoints, list[str]]:
    """The IK's setpoints for a scenario, the settle hold included at the front. `ik`: a
    CartesianIK for this robot and rate to reuse (building one compiles its C)."""
    from tvude.host.motion.cartesian_ik import CartesianIK
    from tvude.host.motion.trajectory import CartesianLine, Hold, Trajectory

    q0 = np.asarray(s.q_transient if scenario == "transient" else s.q0)
    total = s.settle + s.duration_of(scenario)
    ik = CartesianIK(robot, rate_hz=s.rate) if ik is None else ik
    if scenario == "transient":
        segments = [Hold(total, q=q0)]
    else:
        T0 = ik.fk(q0)  # the tool's pose at q0 (eq. 1), once
        p1 = T0[:3, 3] + np.asarray(s.displacement)
        segments = [Hold(s.settle, q=q0)] if s.settle > 0 else []
        segments += [CartesianLine(T0, p1, duration=s.move_time),
                     Hold(max(total - s.settle - s.move_time, 1.0 / s.rate))]
    plan = ik.run(Trajectory(segments), q0)
    K = int(round(total * s.rate))
    if len(plan.t) < K:
        raise ModelError(f"the IK plan is {len(plan.t)} steps long, {K} needed")
    # as the link carries them (float32): the rig's firmware and the direct co-simulation
    # track the same setpoints
    return (Setpoints(np.arange(K) / s.rate, *(setpoint_on_wire(a[:K]) for a in (
        plan.q_des, plan.qd_des, plan.qdd_des))), plan.messages)


def controller_params(params, controller: str, ude_gain: str = "kappa_max"):
    """The parameters `controller` runs with, from the derived `params`: UDE at the best safe
    constant gain (κ = κ_max, the cap TvUDE's gain moves up to) or, with ``ude_gain =
    "kappa"``, at TvUDE's κ_min as in the paper; the others as derived (`params` itself)."""
    if controller != "ude" or ude_gain == "kappa":
        return params
    p = params.copy()
    p["kappa"] = p["kappa_max"]
    return p


@dataclass
class Bench:
    """What the runs share: the generated core, the plant FMU, the plans; built once."""

    robot: Robot
    settings: Settings
    lib: object
    fmu: Path
    params: object  # ControllerParams: TvUDE's and PD+FF's
    plans: dict = field(default_factory=dict)
    messages: dict = field(default_factory=dict)
    assumed: list = field(default_factory=list)
    plant_params: dict = field(default_factory=dict)  # FMU parameters set per run

    def params_for(self, controller: str):
        """The parameters a controller runs with (`controller_params`)."""
        return controller_params(self.params, controller, self.settings.ude_gain)

    @cached_property
    def ik(self):
        """The IK planner, built (its C compiled) once for every scenario."""
        from tvude.host.motion.cartesian_ik import CartesianIK

        return CartesianIK(self.robot, rate_hz=self.settings.rate)

    def plan(self, scenario: str) -> Setpoints:
        if scenario not in self.plans:
            self.plans[scenario], self.messages[scenario] = plan_setpoints(
                self.robot, self.settings, scenario, self.ik)
        return self.plans[scenario]


def prepare(robot: Robot, scenarios, controllers, settings: Settings, work: Path,
            plant_table: dict | None = None) -> Bench:
    """Checks, then builds the core and the plant: every check runs before any simulation."""
    from tvude.fmu.package import build_fmu
    from tvude.fmu.plant import assumed_friction, plant_values

    table = dict(robot.config.sections.get("plant", {}) if plant_table is None
                 else plant_table)
    if not (math.isfinite(settings.rate) and settings.rate > 0):
        raise ModelError(f"rate {settings.rate} Hz must be positive")
    if "internal_step" not in table:  # the largest step ≤ 1 ms that divides the period
        period = 1.0 / settings.rate
        table["internal_step"] = period / math.ceil(period / MAX_INTERNAL_STEP - 1e-9)
    values = plant_values(robot, table)
    s = experiment_defaults(robot, settings)
    check_settings(s, scenarios, controllers, float(values["internal_step"]))
    stab = stability_settings(robot, rate=s.rate, delay=s.delay_steps, margin=s.margin,
                              velocity_filter=float(values["velocity_filter"]))
    params = controller_gains(robot, stab)
    nominal, assumed = assumed_friction(robot)
    if assumed and "fc" not in robot.config.sections.get("controller", {}):
        params["fc"] = nominal["coulomb"]  # PD+FF compensates the assumed nominal friction
    work.mkdir(parents=True, exist_ok=True)
    # the rate and the delay are the FMU's parameters, set per run: one build serves them all
    per_run = {"delay_steps": s.delay_steps, "internal_step": float(values["internal_step"])}
    baked = {k: v for k, v in values.items() if k not in per_run}
    key = (model_hash(robot.chain), stab.gain_form, repr(sorted(
        (k, np.asarray(v).tolist()) for k, v in baked.items())))
    if key not in _BUILT or not _BUILT[key][1].is_file():
        _BUILT[key] = (_core(robot, params, work, stab.gain_form),
                       build_fmu(robot, work / "plant.fmu", values))
    lib, fmu = _BUILT[key]
    return Bench(robot, s, lib, fmu, params, assumed=assumed, plant_params=per_run)


# generated core and plant FMU by (model, gain form, baked plant values): built once a process
_BUILT: dict[tuple, tuple] = {}


def run_setup(bench: Bench, scenario: str) -> tuple[Setpoints, int, list[Event], dict]:
    """What every run of a scenario starts from, by co-simulation or in the rig: the
    setpoints, the settle steps to drop, the plant's events and its per-run parameters."""
    s = bench.settings
    sp = bench.plan(scenario)
    events = []
    if scenario == "transient":
        events.append(Event(s.settle + s.release_at, "payload_attached", False))
    plant_params = dict(bench.plant_params, q0=sp.q[0], seed=s.seed, payload_mass=s.payload)
    return sp, int(round(s.settle * s.rate)), events, plant_params


def run_one(bench: Bench, scenario: str, controller: str, params=None,
            progress: Callable[[str, float], None] | None = None, engine: str = "c") -> Run:
    """One co-simulated run; `engine` "c" (the loop in C) or "python" (its oracle)."""
    from .plant_fmu import PlantFMU

    s = bench.settings
    sp, settle_steps, events, plant_params = run_setup(bench, scenario)
    vector = (bench.params_for(controller) if params is None else params).vector
    with PlantFMU(bench.fmu, plant_params, step=1.0 / s.rate) as plant:
        plant.set_input("payload_attached", scenario != "free" and s.payload > 0)
        report = (lambda f: progress(f"{scenario}/{controller}", f)) if progress else None
        run = simulate(bench.lib, plant, controller, sp, vector, events, report, engine)
    return drop_settle(run, settle_steps, s.settle)


def _core(robot: Robot, params, work: Path, gain_form: str = "diagonal"):
    import shutil

    from tvude.codegen.core import generate_core

    from .core_library import CoreLibrary

    core = work / "core"
    if core.exists():
        shutil.rmtree(core)
    generate_core(robot, params, core, footprint=False, gain_form=gain_form)
    return CoreLibrary.build(core)


def drop_settle(run: Run, steps: int, settle: float) -> Run:
    signals = {k: v[steps:] for k, v in run.signals.items()}
    return Run(run.t[steps:] - settle, signals, run.status[steps:], run.controller, run.meta)
