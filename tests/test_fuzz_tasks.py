"""Fuzzing the task reader (host/run/tasks.py parse_task): `--task` strings (line, joint:J=...,
paths) and task files (TOML waypoints), random and built from the format's keys with nasty
values. A rejection is one line of ModelError naming the task (and for a file, the file and
the waypoint or key); anything else raised is a finding. An accepted task has finite joint
waypoints of the arm's size within its joint limits, finite Cartesian ones within its reach,
positive finite durations. Budget: TVUDE_FUZZ_EXAMPLES (150)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fuzz_loaders import BUDGET, NASTY, TOML_VALUE, _toml_literal
from tvude.codegen.errors import ModelError
from tvude.host.run.tasks import Task, parse_task


def _event(text: str) -> None:
    from hypothesis.control import currently_in_test_context, event

    if currently_in_test_context():
        event(text)


def _parse(spec: str, robot, prefix: str) -> Task | None:
    try:
        task = parse_task(spec, robot)
    except ModelError as exc:
        msg = str(exc)
        assert msg.strip() and "\n" not in msg, f"not one line: {msg!r}"
        assert msg.startswith(prefix), msg
        return None
    _check_accepted(task, robot)
    return task


def _check_accepted(task: Task, robot) -> None:
    from tvude.host.motion.workspace import reach

    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    for j, v in task.partial.items():
        assert 0 <= j < robot.n and math.isfinite(v) and lo[j] <= v <= hi[j]
    shoulder = robot.chain.home_frames()[min(1, robot.n - 1)][:3, 3]
    for w in task.waypoints:
        assert w.duration is None or (math.isfinite(w.duration) and w.duration > 0)
        if w.q is not None:
            assert w.q.shape == (robot.n,) and np.all(np.isfinite(w.q))
            assert np.all((lo <= w.q) & (w.q <= hi))
        if w.position is not None:
            assert w.position.shape == (3,) and np.all(np.isfinite(w.position))
            assert np.linalg.norm(w.position - shoulder) <= reach(robot)
    assert math.isfinite(task.hold) and task.hold > 0


# -- --task strings --------------------------------------------------------------------------

def _number_text():
    return st.one_of(NASTY, st.floats(allow_nan=True, allow_infinity=True).map(repr),
                     st.integers(-10, 10).map(str), st.text(max_size=6),
                     st.just("9" * 5000))


@st.composite
def joint_spec(draw, robot) -> str:
    keys = st.one_of(st.sampled_from(robot.joint_names), st.integers(-1, robot.n + 1).map(str),
                     st.just("duration"), st.text(max_size=5), st.just("9" * 5000))
    items = draw(st.lists(st.tuples(keys, _number_text(), st.sampled_from(["", "deg", " deg"])),
                          max_size=4))
    sep = draw(st.sampled_from(["=", " = ", "==", ""]))
    return "joint:" + ",".join(f"{k}{sep}{v}{d}" for k, v, d in items)


@BUDGET
@given(data=st.data())
def test_fuzz_task_strings(default_arm, data):
    spec = data.draw(st.one_of(joint_spec(default_arm), st.text(max_size=30),
                               st.text(max_size=10).map(lambda t: t + ".toml"),
                               st.just("line")))
    _parse(spec, default_arm, "task")


# -- task files ------------------------------------------------------------------------------

@st.composite
def waypoint(draw, robot) -> dict:
    n = robot.n
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    angle = st.one_of(st.floats(-4.0, 4.0), st.sampled_from([float(x) for x in lo] +
                                                            [float(x) for x in hi]),
                      TOML_VALUE)
    w: dict = {}
    if draw(st.booleans()):
        w["q"] = draw(st.one_of(st.lists(angle, min_size=n, max_size=n),
                                st.lists(angle, max_size=n + 2), TOML_VALUE))
    if draw(st.booleans()):
        w["position"] = draw(st.one_of(st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
                                       st.lists(TOML_VALUE, max_size=4), TOML_VALUE))
    if draw(st.booleans()):
        w["duration"] = draw(st.one_of(st.floats(-1, 10), TOML_VALUE))
    if draw(st.integers(0, 5)) == 0:
        w[draw(st.text(min_size=1, max_size=6))] = draw(TOML_VALUE)
    return w


def _toml_file(hold, waypoints: list[dict]) -> str:
    lines = [] if hold is None else [f"hold = {_toml_literal(hold)}"]
    for w in waypoints:
        lines.append("[[waypoint]]")
        lines += [f'"{k.encode("unicode_escape").decode("ascii").replace(chr(34), "")}" = '
                  f"{_toml_literal(v)}" for k, v in w.items()]
    return "\n".join(lines) + "\n"


@BUDGET
@given(data=st.data())
def test_fuzz_task_files(default_arm, tmp_path_factory, data):
    hold = data.draw(st.one_of(st.none(), st.floats(-1, 5), TOML_VALUE))
    wps = data.draw(st.lists(waypoint(default_arm), max_size=4))
    text = data.draw(st.one_of(st.just(_toml_file(hold, wps)), st.just(_toml_file(hold, wps)),
                               st.text(max_size=80)))
    path = tmp_path_factory.mktemp("task") / "task.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    _parse(str(path), default_arm, f"task file {path}")


# -- the findings, each with its concrete input ---------------------------------------------

@pytest.mark.parametrize("spec, message", [
    ("joint:" + "9" * 5000 + "=1", "task joint: joint index 999"),   # int() refused it
    ("\0.toml", "task file '\\x00.toml': not a valid file name"),   # open() refused it
    ("joint" + "\xff" * 300 + "t.2", "task 'joint"),    # atheris: is_file's ENAMETOOLONG
    ("x" * 300 + ".toml", "task file xxx"),                 # the same, read as a file
])
def test_found_task_strings_are_one_line_errors(default_arm, spec, message):
    with pytest.raises(ModelError) as exc:
        parse_task(spec, default_arm)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


# -- the plan of an accepted task -------------------------------------------------------------

@pytest.fixture(scope="module")
def ik(default_arm):
    from tvude.host.motion.cartesian_ik import CartesianIK

    return CartesianIK(default_arm, rate_hz=250.0)


@settings(BUDGET, max_examples=max(6, BUDGET.max_examples // 15), deadline=None)
@given(data=st.data())
def test_fuzz_accepted_tasks_plan_within_limits(default_arm, ik, tmp_path_factory, data):
    """A file of one or two waypoints within the limits or the reach (the tool point of a
    pose within them), accepted; planned from a random start within the limits: setpoints
    finite and within the joint limits, ending at a joint waypoint, or a one-line ModelError
    naming a waypoint (unreachable, or the plan leaves the limits)."""
    from tvude.host.run.tasks import plan_task

    lo, hi = np.asarray(default_arm.q_min), np.asarray(default_arm.q_max)
    n = default_arm.n

    def pose():   # within the limits (a continuous joint's: one turn)
        a, b = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
        return a + np.asarray(data.draw(st.lists(st.floats(0.0, 1.0), min_size=n,
                                                 max_size=n))) * (b - a)

    wps = []
    for _ in range(data.draw(st.integers(1, 2))):
        q = pose()    # a joint waypoint, or the tool point of one (within reach)
        wps.append({"q": q.tolist()} if data.draw(st.booleans()) else
                   {"position": np.asarray(default_arm.fk(q), dtype=float)[:3, 3].tolist()})
    path = tmp_path_factory.mktemp("task") / "task.toml"
    fast = data.draw(st.booleans())   # a short duration, or the default (within the limits)
    path.write_text(_toml_file(0.1, [{**w, "duration": 0.3} if fast else w for w in wps]))
    task = _parse(str(path), default_arm, f"task file {path}")
    assert task is not None, path.read_text()
    q_start = pose()
    try:
        sp = plan_task(task, default_arm, q_start, 250.0, ik)
    except ModelError as exc:
        assert "\n" not in str(exc) and "waypoint" in str(exc), str(exc)
        _event("refused: " + str(exc).split(": ", 2)[-1][:40])
        return
    _event("planned")
    assert np.all(np.isfinite(sp.q)) and np.all(np.isfinite(sp.qd))
    assert np.all((sp.q >= lo - 1e-9) & (sp.q <= hi + 1e-9))
    last = task.waypoints[-1]
    if last.q is not None:
        assert np.allclose(sp.q[-1], last.q, atol=1e-6)


def test_found_a_too_fast_waypoint_is_named(default_arm, ik, tmp_path):
    """Found by test_fuzz_accepted_tasks_plan_within_limits: a joint waypoint too far for its
    duration was refused by the IK as "trajectory segment 1 ...", naming neither the file
    nor the waypoint."""
    from tvude.host.run.tasks import plan_task

    path = tmp_path / "task.toml"
    path.write_text("[[waypoint]]\nq = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]\nduration = 0.05\n")
    with pytest.raises(ModelError) as exc:
        plan_task(parse_task(str(path), default_arm), default_arm, np.zeros(6), 250.0, ik)
    assert str(exc.value).startswith(f"task file {path}: waypoint 1: trajectory segment 1 "
                                     "(joint move): joint wrist_roll reaches velocity")
