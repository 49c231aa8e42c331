"""host/run/tasks.py: the run's tasks, checked before the arm is armed (docs/run.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvude.codegen.errors import ModelError
from tvude.host.motion.cartesian_ik import CartesianIK
from tvude.host.run.tasks import REACH_TOL, parse_task, plan_task

Q0 = [0.0, 0.5, 1.1, 0.0, 0.9, 0.0]   # the default arm's [experiment] q0


@pytest.fixture(scope="module")
def ik(default_arm):
    return CartesianIK(default_arm, rate_hz=1000.0)


def _file(tmp_path, text: str):
    p = tmp_path / "task.toml"
    p.write_text(text)
    return str(p)


def test_line_is_the_experiments_line(default_arm, ik):
    """From q0, the tool moves by the config's displacement in a straight line, orientation
    held; the plan is the IK's at 1 kHz and ends at rest."""
    sp = plan_task(parse_task("line", default_arm), default_arm, Q0, 1000.0, ik)
    assert np.allclose(sp.q[0], Q0)
    start = np.asarray(default_arm.fk(np.asarray(Q0)), float)
    end = np.asarray(default_arm.fk(sp.q[-1]), float)
    assert np.allclose(end[:3, 3] - start[:3, 3], [-0.12, 0.20, -0.08], atol=REACH_TOL)
    assert np.allclose(end[:3, :3], start[:3, :3], atol=1e-2)
    # straight: every tool point within 2 mm of the segment P0 -> Pt
    p = np.array([np.asarray(default_arm.fk(q), float)[:3, 3] for q in sp.q[::50]])
    u = (end[:3, 3] - start[:3, 3]) / np.linalg.norm(end[:3, 3] - start[:3, 3])
    rel = p - start[:3, 3]
    off = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1)
    assert off.max() < 2e-3
    assert np.abs(sp.qd[-1]).max() < 1e-6
    assert len(sp.t) == pytest.approx(1000 * 4.0, abs=2)   # 3 s line + 1 s hold


def test_line_from_elsewhere_moves_to_q0_first(default_arm, ik):
    sp = plan_task(parse_task("line", default_arm), default_arm, np.zeros(6), 1000.0, ik)
    assert np.allclose(sp.q[0], 0.0)
    assert len(sp.t) > 4500   # a joint move to q0 before the 4 s of the line


def test_joint_move_names_indices_and_degrees(default_arm, ik):
    task = parse_task("joint:elbow_pitch=1.2,5=30deg,duration=2", default_arm)
    sp = plan_task(task, default_arm, Q0, 1000.0, ik)
    want = np.array(Q0)
    want[2], want[4] = 1.2, math.radians(30)
    assert np.allclose(sp.q[-1], want)
    assert sp.t[-1] == pytest.approx(2.5, abs=2e-3)   # 2 s move + 0.5 s hold
    assert np.allclose(sp.q[:, [0, 1, 3, 5]], np.array(Q0)[[0, 1, 3, 5]])


def test_waypoint_file(default_arm, ik, tmp_path):
    path = _file(tmp_path, f"""hold = 0.2
[[waypoint]]
q = {Q0}
duration = 1.0
[[waypoint]]
position = [0.35, 0.10, 0.30]
duration = 1.5
[[waypoint]]
q = {Q0}
""")
    sp = plan_task(parse_task(path, default_arm), default_arm, np.zeros(6), 1000.0, ik)
    reached = [np.asarray(default_arm.fk(q), float)[:3, 3] for q in sp.q]
    gap = np.linalg.norm(np.array(reached) - [0.35, 0.10, 0.30], axis=1).min()
    assert gap < REACH_TOL
    assert np.allclose(sp.q[-1], Q0, atol=1e-9)


@pytest.mark.parametrize("body, words", [
    ("q = [0.0, nan, 1.1, 0.0, 0.9, 0.0]", ["waypoint 2", "q", "value 2", "NaN"]),
    ("position = [0.3, nan, 0.3]", ["waypoint 2", "position", "NaN"]),
    ("q = [0.0, 2.5, 1.1, 0.0, 0.9, 0.0]", ["waypoint 2", "shoulder_pitch", "outside"]),
    ("position = [0.0, 0.0, 0.95]", ["waypoint 2", "beyond the arm's reach"]),
    ("position = [0.3, 0.1, 0.3]\nduration = nan", ["waypoint 2", "duration"]),
    ("q = [0.0, 0.5]", ["waypoint 2", "2 values, expected 6"]),
    ("speed = 3", ["waypoint 2", "unknown key 'speed'"]),
])
def test_bad_waypoint_is_one_line_naming_it(default_arm, tmp_path, body, words):
    path = _file(tmp_path, f"[[waypoint]]\nq = {Q0}\n[[waypoint]]\n{body}\n")
    with pytest.raises(ModelError) as exc:
        parse_task(path, default_arm)
    text = str(exc.value)
    assert "\n" not in text
    for w in words:
        assert w in text, text


@pytest.mark.parametrize("position", [[0.0, 0.0, -0.3], [0.05, 0.0, 0.1]])
def test_unreachable_waypoint_within_reach_is_found_by_the_plan(default_arm, ik, tmp_path,
                                                               position):
    """Inside the reach sphere but not reachable (below the base, inside the arm): the IK's
    plan ends far from it: refused, naming the waypoint, before anything moves."""
    path = _file(tmp_path, f"[[waypoint]]\nq = {Q0}\n[[waypoint]]\nposition = {position}\n"
                 "duration = 2\n")
    task = parse_task(path, default_arm)   # passes the cheap checks
    with pytest.raises(ModelError, match=r"waypoint 2: unreachable: the IK ends \d"):
        plan_task(task, default_arm, Q0, 1000.0, ik)


@pytest.mark.parametrize("spec, words", [
    ("joint:elbow_pitch=nan", ["elbow_pitch", "NaN"]),
    ("joint:elbow_pitch=3.0", ["elbow_pitch", "outside its limits"]),
    ("joint:wrist=1", ["unknown joint 'wrist'"]),
    ("joint:7=0.1", ["joint index 7"]),
    ("joint:elbow_pitch=1,duration=0", ["duration"]),
    ("joint:", ["J=ANGLE"]),
    ("circle", ["expected line"]),
])
def test_bad_joint_spec(default_arm, spec, words):
    with pytest.raises(ModelError) as exc:
        parse_task(spec, default_arm)
    for w in words:
        assert w in str(exc.value)


def test_missing_and_malformed_task_files(default_arm, tmp_path):
    with pytest.raises(ModelError, match="task file .*nope.toml"):
        parse_task(str(tmp_path / "nope.toml"), default_arm)
    with pytest.raises(ModelError, match="not valid TOML"):
        parse_task(_file(tmp_path, "[[waypoint]\n"), default_arm)
    with pytest.raises(ModelError, match=r"no \[\[waypoint\]\]"):
        parse_task(_file(tmp_path, "hold = 1\n"), default_arm)
