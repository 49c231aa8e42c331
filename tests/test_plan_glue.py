"""The plan's cheaper Python paths against the formulas they replaced, bit for bit: the
line's samples (component by component) against the (3, N) block formulas, the time grid's
segments against the direct count, the FK by CasADi's buffer against `robot.fk`, the pose
check's determinant sign, the C's addresses, the pose distance's shortcut for equal poses.
tools/plan_bits.py compares whole plans."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from tvude.codegen.errors import ModelError
from tvude.host.motion.cartesian_ik import ToolPose
from tvude.host.motion.ik_library import _address
from tvude.host.motion.trajectory import (
    CartesianLine,
    Hold,
    Trajectory,
    as_pose,
    pose_distance,
    rotation_angle,
    skew,
    so3_exp,
)


def _blocks(line: CartesianLine, t: np.ndarray):
    """The samples by the formulas on (3, N) blocks and (N, 3, 3) rotations (the code before)."""
    s, sd, sdd = line.scaling(t)
    R0, p0 = line.start[:3, :3], line.start[:3, 3]
    axis = R0 @ line.phi
    theta = float(np.linalg.norm(line.phi))
    if theta < 1e-12:
        R = np.broadcast_to(R0, (t.size, 3, 3))
    else:
        K = skew(line.phi / theta)
        RK = R0 @ K
        R = R0 + np.sin(theta * s)[:, None, None] * RK + (1 - np.cos(theta * s))[:, None,
                                                                                   None] * (RK @ K)

    def cross(a, b):
        return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                         a[0] * b[1] - a[1] * b[0]])

    d = line.delta[:, None]
    p = p0[:, None] + s * d
    w, alpha, pd, pdd = sd * axis[:, None], sdd * axis[:, None], sd * d, sdd * d
    T = np.zeros((t.size, 4, 4))
    T[:, 3, 3] = 1.0
    T[:, :3, :3], T[:, :3, 3] = R, p.T
    V = np.concatenate([w.T, (pd - cross(w, p)).T], axis=1)
    A = np.concatenate([alpha.T, (pdd - cross(alpha, p) - cross(w, pd)).T], axis=1)
    return T, V, A


@pytest.mark.parametrize("profile", ["minimum_jerk", "trapezoidal"])
@pytest.mark.parametrize("turn", [None, [0.3, -0.5, 0.8], [1e-13, 0.0, 0.0]])
def test_line_samples_are_the_block_formulas_bits(profile, turn):
    rng = np.random.default_rng(7)
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = so3_exp(rng.normal(size=3)), rng.normal(size=3)
    if turn is None:
        end = T0[:3, 3] + [0.2, -0.1, 0.3]
    else:
        end = T0.copy()
        end[:3, :3], end[:3, 3] = T0[:3, :3] @ so3_exp(np.array(turn)), T0[:3, 3] + 0.1
    line = CartesianLine(T0, end, profile=profile)
    t = np.concatenate([[-0.1], np.linspace(0, line.duration, 997), [line.duration + 1]])
    got = line.sample(t)
    for name, want in zip("TVA", _blocks(line, t), strict=True):
        assert getattr(got, name).tobytes() == want.tobytes(), name


def test_grid_segments_are_the_direct_count():
    rng = np.random.default_rng(11)
    for _ in range(300):
        durations = rng.choice([1e-3, 1.5e-3, 0.25, 1 / 3, rng.uniform(1e-4, 2.0)],
                               size=rng.integers(1, 6))
        traj = Trajectory([Hold(float(d), q=[0.0]) for d in durations])
        rate = float(rng.choice([250.0, 333.3, 1000.0, 2000.0]))
        t, seg = traj.grid(rate)
        want = np.clip(np.searchsorted(traj.starts, t + 1e-12, side="right") - 1, 0,
                       len(traj.segments) - 1)
        assert seg.dtype == want.dtype and np.array_equal(seg, want)


@pytest.mark.parametrize("arm", ["default_arm", "ur5", "panda"])
def test_tool_pose_is_robot_fk_bits(arm, request):
    robot = request.getfixturevalue(arm)
    fk = ToolPose(robot)
    rng = np.random.default_rng(5)
    for q in rng.uniform(-3.5, 3.5, size=(300, robot.n)):
        assert fk(q).tobytes() == np.asarray(robot.fk(q), dtype=float).tobytes()


def test_pose_check_determinant_sign():
    rng = np.random.default_rng(2)
    for _ in range(2000):
        T = np.eye(4)
        T[:3, :3] = so3_exp(rng.normal(size=3) * 2) + rng.normal(size=(3, 3)) * 1e-7
        assert as_pose(T, "pose")[:3, :3].tobytes() == T[:3, :3].tobytes()
        T[:3, :3] = T[:3, :3] @ np.diag([1.0, 1.0, -1.0])  # a reflection: det -1
        with pytest.raises(ModelError, match="not a rigid transform"):
            as_pose(T, "pose")


def test_addresses_for_the_c():
    a = np.arange(12.0).reshape(3, 4)
    assert _address(a) == a.ctypes.data
    assert _address(a[1:]) == a.ctypes.data + a.strides[0]
    ro = a.copy()
    ro.flags.writeable = False
    assert _address(ro) == ro.ctypes.data  # no writable buffer: numpy's own address
    assert ctypes.c_double.from_address(_address(a[2:])).value == 8.0


def test_pose_distance_of_equal_poses_is_the_formulas_zero():
    """pose_distance returns (0, 0) for equal poses without the log: the formula gives exactly
    that there (RᵀR is exactly symmetric), and the formula's values elsewhere."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        T = np.eye(4)
        T[:3, :3] = so3_exp(rng.normal(size=3) * rng.uniform(0, 3))
        T[:3, 3] = rng.normal(size=3)
        assert float(np.linalg.norm(T[:3, 3] - T[:3, 3])) == 0.0
        assert rotation_angle(T[:3, :3].T @ T[:3, :3]) == 0.0
        assert pose_distance(T, T.copy()) == (0.0, 0.0)
        turned, moved = T.copy(), T.copy()  # only turned, then only moved
        turned[:3, :3] = turned[:3, :3] @ so3_exp(rng.normal(size=3) * 1e-3)
        moved[:3, 3] += rng.normal(size=3) * 1e-3
        for U in (turned, moved):
            assert pose_distance(T, U) == (float(np.linalg.norm(U[:3, 3] - T[:3, 3])),
                                           rotation_angle(T[:3, :3].T @ U[:3, :3]))
