"""What `tvude run --task` moves the arm through, checked before the arm is armed (docs/run.md).

  line                    the experiments' straight line: from the config's [experiment] q0,
                          the tool by `displacement` (orientation held) in 3 s, then held 1 s
  joint:J=ANGLE,...       a joint move to these angles (J a joint name or its 1-based index;
                          ANGLE in rad, or with a `deg` suffix); other joints stay; an optional
                          `duration=S` (default: the fastest within 0.5 rad/s, 2 rad/s²)
  FILE.toml               waypoints one after another (below)

A task file:

    hold = 1.0                          # s held at the last waypoint (default 0.5)
    [[waypoint]]
    q = [0.0, 0.5, 1.1, 0.0, 0.9, 0.0]  # a joint waypoint, rad, every joint
    duration = 2.0                      # s to get there (optional, as for joint:)
    [[waypoint]]
    position = [0.35, 0.10, 0.40]       # a Cartesian waypoint: the tool point, m, base frame,
    duration = 2.0                      # reached by a straight line, orientation held

Every task starts where the arm is: if that is not the task's first pose, a joint move there
comes first. Checks, each one line naming the waypoint (ModelError, exit 2), in two steps:
`parse_task` before connecting (syntax, NaN, joint limits, beyond the arm's reach) and
`plan_task` once the arm's position is known, before arming (the IK's plan reaches every
Cartesian waypoint within `REACH_TOL`, and stays within the joint limits).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tvude.codegen.errors import ModelError
from tvude.host.sim.cosim import Setpoints

JOINT_SPEED, JOINT_ACCEL = 0.5, 2.0   # rad/s, rad/s²: joint moves without a duration
LINE_TIME, LINE_HOLD, END_HOLD = 3.0, 1.0, 0.5  # s
REACH_TOL = 2e-3   # m: a Cartesian waypoint farther than this from the plan's end: unreachable
START_TOL = 1e-4   # rad: closer than this to the task's start, no joint move first


@dataclass
class Waypoint:
    label: str                      # "waypoint 2", "line end", "joint target"
    q: np.ndarray | None = None     # a joint waypoint
    position: np.ndarray | None = None  # a Cartesian one (the tool point, base frame)
    duration: float | None = None


@dataclass
class Task:
    name: str
    waypoints: list[Waypoint]
    hold: float = END_HOLD
    partial: dict = field(default_factory=dict)  # joint: only these joints (index → angle)


def _finite(values, what: str, n: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ModelError(f"{what}: not a list of numbers") from None
    if n is not None and a.size != n:
        raise ModelError(f"{what}: {a.size} values, expected {n}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise ModelError(f"{what}: value {int(np.argmax(bad)) + 1} is {a[bad][0]} (NaN or "
                         "infinite)")
    return a


def _duration(value, what: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            not math.isfinite(value) or value <= 0:
        raise ModelError(f"{what}: duration {value!r} must be a positive number of seconds")
    return float(value)


def _check_limits(robot, q: np.ndarray, what: str) -> None:
    for j, name in enumerate(robot.joint_names):
        if not robot.q_min[j] <= q[j] <= robot.q_max[j]:
            raise ModelError(f"{what}: joint {name} at {q[j]:.4g} rad is outside its limits "
                             f"[{robot.q_min[j]:.4g}, {robot.q_max[j]:.4g}]")


def _check_reach(robot, p: np.ndarray, what: str) -> None:
    from tvude.host.motion.workspace import reach

    frames = robot.chain.home_frames()
    shoulder = frames[min(1, robot.n - 1)][:3, 3]
    far = float(np.linalg.norm(p - shoulder))
    if far > reach(robot):
        raise ModelError(f"{what}: position {np.round(p, 4).tolist()} m is {far:.3f} m from the "
                         f"shoulder, beyond the arm's reach {reach(robot):.3f} m: unreachable")


def parse_task(spec: str, robot) -> Task:
    """The task `spec` names, checked as far as it can be without the arm's position."""
    if spec == "line":
        return _line_task(robot)
    if spec.startswith("joint:"):
        return _joint_task(spec[len("joint:"):], robot)
    path = Path(spec)
    try:
        named_file = path.suffix == ".toml" or path.is_file()
    except OSError:    # e.g. a name too long for the OS (is_file lets that through)
        named_file = False
    if named_file:
        return _file_task(path, robot)
    raise ModelError(f"task {spec!r}: expected line, joint:J=ANGLE,... or a .toml file of "
                     "waypoints")


def _line_task(robot) -> Task:
    from tvude.host.sim.bench import Settings, experiment_defaults

    s = experiment_defaults(robot, Settings())
    q0 = np.asarray(s.q0)
    p1 = np.asarray(robot.fk(q0), dtype=float)[:3, 3] + np.asarray(s.displacement)
    _check_reach(robot, p1, "task line: the line's end")
    return Task("line", [Waypoint("task line: the start q0", q=q0, duration=None),
                         Waypoint("task line: the line's end", position=p1,
                                  duration=LINE_TIME)], hold=LINE_HOLD)


_ANGLE = re.compile(r"^\s*([A-Za-z_][\w]*|\d+)\s*=\s*([^,]+?)\s*(deg)?\s*$")


def _joint_task(body: str, robot) -> Task:
    targets: dict[int, float] = {}
    duration = None
    if not body.strip():
        raise ModelError("task joint: give J=ANGLE pairs, e.g. joint:elbow_pitch=1.2")
    for item in body.split(","):
        m = _ANGLE.match(item)
        if not m:
            raise ModelError(f"task joint: {item.strip()!r}: expected J=ANGLE (rad, or "
                             "ANGLEdeg) or duration=S")
        key, text, deg = m.groups()
        try:
            value = float(text)
        except ValueError:
            raise ModelError(f"task joint: {key} = {text!r} is not a number") from None
        if not math.isfinite(value):
            raise ModelError(f"task joint: {key} = {text} (NaN or infinite)")
        if key == "duration":
            duration = _duration(value, "task joint")
            continue
        if key.isdigit():   # an index of a few digits (int() refuses 4300 and more)
            j = int(key) - 1 if len(key) < 10 else -1
            if not 0 <= j < robot.n:
                raise ModelError(f"task joint: joint index {key} (the arm has joints 1 to "
                                 f"{robot.n})")
        elif key in robot.joint_names:
            j = robot.joint_names.index(key)
        else:
            raise ModelError(f"task joint: unknown joint '{key}' (joints: "
                             f"{', '.join(robot.joint_names)})")
        value = math.radians(value) if deg else value
        name = robot.joint_names[j]
        if not robot.q_min[j] <= value <= robot.q_max[j]:
            raise ModelError(f"task joint: joint target: joint {name} at {value:.4g} rad is "
                             f"outside its limits [{robot.q_min[j]:.4g}, {robot.q_max[j]:.4g}]")
        targets[j] = value
    if not targets:
        raise ModelError("task joint: no joint target given")
    return Task("joint", [Waypoint("task joint: joint target", duration=duration)],
                partial=targets)


def _file_task(path: Path, robot) -> Task:
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ModelError(f"task file {path}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ModelError(f"task file {path}: not valid TOML: {exc}") from None
    except ValueError:   # a NUL in the name: open() refuses it before the OS sees it
        raise ModelError(f"task file {str(path)!r}: not a valid file name") from None
    unknown = set(data) - {"hold", "waypoint"}
    if unknown:
        raise ModelError(f"task file {path}: unknown key '{sorted(unknown)[0]}' (known: hold, "
                         "waypoint)")
    hold = _duration(data.get("hold", END_HOLD), f"task file {path}: hold")
    table = data.get("waypoint")
    if not isinstance(table, list) or not table:
        raise ModelError(f"task file {path}: no [[waypoint]] given")
    out = []
    for i, w in enumerate(table):
        what = f"task file {path}: waypoint {i + 1}"
        if not isinstance(w, dict):
            raise ModelError(f"{what}: expected a table")
        extra = set(w) - {"q", "position", "duration"}
        if extra:
            raise ModelError(f"{what}: unknown key '{sorted(extra)[0]}' (known: q, position, "
                             "duration)")
        if ("q" in w) == ("position" in w):
            raise ModelError(f"{what}: give either q (joint, rad) or position (m)")
        wp = Waypoint(what, duration=_duration(w.get("duration"), what))
        if "q" in w:
            wp.q = _finite(w["q"], f"{what}: q", robot.n)
            _check_limits(robot, wp.q, what)
        else:
            wp.position = _finite(w["position"], f"{what}: position", 3)
            _check_reach(robot, wp.position, what)
        out.append(wp)
    return Task(path.stem, out, hold=hold)


# -- the plan ------------------------------------------------------------------------------------
def plan_task(task: Task, robot, q_start, rate: float, ik=None) -> Setpoints:
    """The setpoints at `rate` from the arm's position `q_start`, checked: every Cartesian
    waypoint reached within REACH_TOL, every joint within its limits (one line, naming the
    waypoint)."""
    from tvude.host.motion.cartesian_ik import CartesianIK
    from tvude.host.motion.trajectory import CartesianLine, Hold, JointMove, Trajectory

    q_start = _finite(q_start, "the arm's position", robot.n)
    ik = CartesianIK(robot, rate_hz=rate) if ik is None else ik
    segments, labels = [], []
    here_q, here_T = q_start.copy(), None      # where the previous segment ends
    waypoints = task.waypoints
    if task.partial:
        target = q_start.copy()
        for j, v in task.partial.items():
            target[j] = v
        waypoints = [Waypoint(waypoints[0].label, q=target, duration=waypoints[0].duration)]
    for k, wp in enumerate(waypoints):
        if wp.q is not None:
            if here_q is not None and np.abs(wp.q - here_q).max() < START_TOL:
                continue
            if here_q is None:   # after a Cartesian segment: from where the IK ends it
                here_q = ik.run(Trajectory(segments), q_start).q_des[-1].copy()
            start = here_q
            segments.append(JointMove(start, wp.q, duration=wp.duration, qd_max=JOINT_SPEED,
                                      qdd_max=JOINT_ACCEL))
            labels.append(wp.label if k or task.name != "line" else
                          "task line: the move to q0")
            here_q, here_T = wp.q, None
        else:
            T0 = here_T if here_T is not None else np.asarray(robot.fk(here_q), dtype=float)
            if np.linalg.norm(wp.position - T0[:3, 3]) < 1e-6:
                continue
            line = CartesianLine(T0, wp.position, duration=wp.duration)
            segments.append(line)
            labels.append(wp.label)
            here_q, here_T = None, line.end
    if not segments:
        segments.append(Hold(task.hold, q=q_start))
        labels.append("hold")
    else:
        segments.append(Hold(task.hold))
        labels.append("final hold")
    try:
        plan = ik.run(Trajectory(segments), q_start)
    except ModelError as exc:   # the IK names its segment ("trajectory segment 2 ..."): the
        m = re.match(r"trajectory segment (\d+)", str(exc))    # waypoint that made it too
        if m is None or not 0 < int(m.group(1)) <= len(labels):
            raise
        raise ModelError(f"{labels[int(m.group(1)) - 1]}: {exc}") from None
    _check_plan(robot, plan, segments, labels)
    return Setpoints(plan.t, plan.q_des, plan.qd_des, plan.qdd_des)


def _check_plan(robot, plan, segments, labels) -> None:
    for i, seg in enumerate(segments):
        rows = np.flatnonzero(plan.segment == i)
        if seg.kind != "cartesian" or rows.size == 0 or labels[i] == "final hold":
            continue
        last = rows[-1]
        T = np.asarray(robot.fk(plan.q_des[last]), dtype=float)
        gap = float(np.linalg.norm(T[:3, 3] - seg.end[:3, 3]))
        if gap > REACH_TOL:
            raise ModelError(f"{labels[i]}: unreachable: the IK ends {gap * 1e3:.1f} mm from it "
                             f"(tolerance {REACH_TOL * 1e3:g} mm; a joint limit or the "
                             "workspace's edge)")
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    bad = (plan.q_des < lo - 1e-9) | (plan.q_des > hi + 1e-9)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise ModelError(f"{labels[int(plan.segment[k])]}: the plan takes joint "
                         f"{robot.joint_names[j]} to {plan.q_des[k, j]:.4g} rad, outside "
                         f"[{lo[j]:.4g}, {hi[j]:.4g}]")
