"""Trajectories: time scalings, Cartesian lines on SO(3), joint moves, holds, and bad input.

Oracles: the closed forms of the profiles, finite differences of the sampled poses (a twist is
Ṫ T⁻¹), scipy's rotation vectors for the SO(3) maps, and plain geometry of a segment.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tvude.codegen.errors import ModelError
from tvude.host.motion.trajectory import (
    CartesianLine,
    Hold,
    JointMove,
    MinimumJerk,
    Trajectory,
    Trapezoidal,
    so3_exp,
    so3_log,
)


def pose(rotvec=(0, 0, 0), p=(0, 0, 0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = p
    return T


def _fd(x: np.ndarray, dt: float) -> np.ndarray:
    return (x[2:] - x[:-2]) / (2 * dt)


@pytest.mark.parametrize("scaling", [MinimumJerk(1.7), Trapezoidal(1.0, 3.0), Trapezoidal(3.0, 2.0),
                                     Trapezoidal.with_duration(2.0)])
def test_scaling_ends_and_derivatives(scaling):
    T = scaling.duration
    t = np.linspace(0, T, 20001)
    s, sd, sdd = scaling(t)
    assert s[0] == 0 and abs(s[-1] - 1) < 1e-12 and sd[0] == 0 and abs(sd[-1]) < 1e-12
    dt = t[1] - t[0]
    kink = 0 if isinstance(scaling, MinimumJerk) else np.abs(sdd).max() * dt  # at a corner
    assert np.abs(_fd(s, dt) - sd[1:-1]).max() < 1e-6 * max(1, sd.max()) + kink
    assert (np.diff(s) >= -1e-15).all()  # monotone: the path never goes back
    if isinstance(scaling, MinimumJerk):
        assert abs(sdd[0]) < 1e-12 and abs(sdd[-1]) < 1e-12
        assert np.abs(_fd(sd, dt) - sdd[1:-1]).max() < 1e-5 * np.abs(sdd).max()
        assert abs(sd.max() - 1.875 / T) < 1e-6
        assert abs(np.abs(sdd).max() - 5.7735 / T**2) < 1e-3 / T**2
    else:
        assert sd.max() <= scaling.sd_max * (1 + 1e-12)
        assert np.abs(sdd).max() <= scaling.sdd_max * (1 + 1e-12)


def test_trapezoid_one_third_rule_and_triangle():
    tr = Trapezoidal.with_duration(3.0)
    assert abs(tr.duration - 3.0) < 1e-12
    tri = Trapezoidal(10.0, 4.0)  # cruise never reached: peak sqrt(a) = 2, duration 2/sqrt(a)·2
    assert abs(tri.duration - 1.0) < 1e-12
    assert abs(tri(0.5)[1] - 2.0) < 1e-12


def test_minimum_jerk_fit_respects_limits():
    mj = MinimumJerk.fit(0.5, 0.8)
    t = np.linspace(0, mj.duration, 5001)
    _, sd, sdd = mj(t)
    assert sd.max() <= 0.5 * (1 + 1e-9) and np.abs(sdd).max() <= 0.8 * (1 + 1e-6)
    assert sd.max() > 0.5 * 0.999 or np.abs(sdd).max() > 0.8 * 0.999  # and is the shortest


def test_so3_maps_against_scipy():
    rng = np.random.default_rng(3)
    vecs = [rng.normal(size=3) * a for a in (1e-9, 1e-4, 0.5, 2.0, 3.0)]
    vecs += [np.array([np.pi - 1e-9, 0, 0]), np.array([0, 0, np.pi]),
             np.pi * np.array([1, 1, 0]) / np.sqrt(2)]
    for v in vecs:
        R = Rotation.from_rotvec(v).as_matrix()
        assert np.abs(so3_exp(v) - R).max() < 1e-12
        back = so3_log(R)
        assert np.abs(so3_exp(back) - R).max() < 1e-9  # ±π are the same rotation
        if np.linalg.norm(v) < 3.0:
            assert np.abs(back - v).max() < 1e-9


@pytest.mark.parametrize("orientation", ["interpolate", "hold"])
@pytest.mark.parametrize("profile", ["minimum_jerk", "trapezoidal"])
def test_line_geometry_and_twists(orientation, profile):
    T0 = pose((0.3, -0.2, 0.4), (0.4, 0.1, 0.3))
    T1 = pose((0.3, -0.2, 0.4), (0.2, -0.15, 0.45)) if orientation == "hold" else \
        pose((-0.5, 0.9, 0.1), (0.2, -0.15, 0.45))
    line = CartesianLine(T0, T1, orientation=orientation, profile=profile, v_max=0.3,
                         a_max=1.5, w_max=0.8, alpha_max=3.0)
    dt = 1e-4
    t = np.arange(0, line.duration + dt / 2, dt)
    S = line.sample(t)
    p0, p1 = T0[:3, 3], T1[:3, 3]
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    off = S.p - p0 - ((S.p - p0) @ u)[:, None] * u
    assert np.abs(off).max() < 1e-12  # on the line
    assert np.abs(S.T[-1] - T1).max() < 1e-9 and np.abs(S.T[0] - T0).max() < 1e-12
    # orientation: on the geodesic, angle from R0 proportional to the travelled fraction
    frac = (S.p - p0) @ u / np.linalg.norm(p1 - p0)
    ang = np.array([np.linalg.norm(so3_log(T0[:3, :3].T @ R)) for R in S.T[:, :3, :3]])
    total = np.linalg.norm(so3_log(T0[:3, :3].T @ T1[:3, :3]))
    assert np.abs(ang - frac * total).max() < 1e-9
    # the twist is Ṫ T⁻¹ (space frame), A its rate, ṗ = v + ω × p
    Td = (S.T[2:] - S.T[:-2]) / (2 * dt)
    Vhat = np.einsum("kij,kjl->kil", Td, np.linalg.inv(S.T[1:-1]))
    w_fd = np.stack([Vhat[:, 2, 1], Vhat[:, 0, 2], Vhat[:, 1, 0]], axis=1)
    kink = np.abs(S.A).max() * dt if profile == "trapezoidal" else 0  # at its corners
    tol = 1e-5 * np.abs(S.V).max() + kink
    assert np.abs(w_fd - S.V[1:-1, :3]).max() < tol
    assert np.abs(Vhat[:, :3, 3] - S.V[1:-1, 3:]).max() < tol
    if profile == "minimum_jerk":  # A is continuous there: compare with finite differences
        assert np.abs(_fd(S.V, dt) - S.A[1:-1]).max() < 1e-4 * np.abs(S.A).max()
    assert np.abs(_fd(S.p, dt) - S.pd[1:-1]).max() < 1e-6 + kink
    # limits
    assert np.linalg.norm(S.pd, axis=1).max() <= 0.3 * (1 + 1e-9)
    assert np.linalg.norm(S.V[:, :3], axis=1).max() <= 0.8 * (1 + 1e-9)


def test_line_to_a_position_holds_the_orientation():
    T0 = pose((0.1, 0.2, 0.3), (0.3, 0, 0.3))
    line = CartesianLine(T0, [0.3, 0.2, 0.3])
    assert line.orientation == "hold"
    S = line.sample(np.linspace(0, line.duration, 50))
    assert np.abs(S.T[:, :3, :3] - T0[:3, :3]).max() == 0 and np.abs(S.V[:, :3]).max() == 0


def test_trajectory_grid_segments_and_holds():
    T0 = pose(p=(0.3, 0, 0.3))
    line = CartesianLine(T0, [0.3, 0.1, 0.3], duration=1.2345)
    traj = Trajectory([line, Hold(0.5)])
    assert abs(traj.duration - 1.7345) < 1e-12
    t, seg = traj.grid(1000.0)
    assert t[0] == 0 and t[-1] >= traj.duration and t[-1] - traj.duration < 1e-3
    assert np.allclose(np.diff(t), 1e-3)
    assert (seg[t < 1.2345] == 0).all() and (seg[t > 1.2346] == 1).all()
    held = traj.sample(1.6)
    assert np.abs(held.T[0] - line.end).max() == 0 and np.abs(held.V).max() == 0
    jm = JointMove(np.zeros(3), [0.5, -0.2, 0.1], qd_max=1.0, qdd_max=2.0)
    jt = Trajectory([jm, Hold(0.2)])
    S = jm.sample(np.linspace(0, jm.duration, 4001))
    peak_v, peak_a = np.abs(S.qd).max(), np.abs(S.qdd).max()
    assert peak_v <= 1.0 + 1e-9 and peak_a <= 2.0 * (1 + 1e-6)
    assert max(peak_v / 1.0, peak_a / 2.0) > 0.999  # the fastest move within both limits
    assert np.abs(jt.sample(jt.duration).q - jm.end).max() < 1e-12


BAD = [
    (lambda: CartesianLine(np.full((4, 4), np.nan), [0, 0, 0]), "NaN"),
    (lambda: CartesianLine(np.eye(4) * 2, [0, 0, 1]), "rigid"),
    (lambda: CartesianLine(np.eye(4), [0, 0, 1], duration=0), "positive"),
    (lambda: CartesianLine(np.eye(4), [0, 0, 1], duration=-1.0), "positive"),
    (lambda: CartesianLine(np.eye(4), [0, 0, 1], v_max=0), "positive"),
    (lambda: CartesianLine(np.eye(4), [0, 0, np.nan]), "NaN"),
    (lambda: CartesianLine(np.eye(4), np.eye(4)), "coincide"),
    (lambda: CartesianLine(np.eye(4), pose((0, 0, 1)), orientation="hold"), "hold"),
    (lambda: CartesianLine(np.eye(4), [0, 0, 1], profile="cubic"), "profile"),
    (lambda: CartesianLine(np.eye(4), [0, 0, 1], orientation="slerp"), "orientation"),
    (lambda: Hold(0.0, pose=np.eye(4)), "positive"),
    (lambda: Trajectory([Hold(1.0)]), "where to hold"),
    (lambda: Trajectory([CartesianLine(np.eye(4), [0, 0, 1]),
                         CartesianLine(pose(p=(0, 0, 2)), [0, 0, 3])]), "away"),
    (lambda: Trajectory([]), "no segments"),
    (lambda: Trajectory(["line"]), "not a"),
    (lambda: JointMove([0, 0], [1, 1, 1]), "expected"),
    (lambda: Trajectory([Hold(1.0, q=[0, 0])]).grid(0), "positive"),
]


@pytest.mark.parametrize("make, words", BAD)
def test_bad_input_is_a_one_line_model_error(make, words):
    with pytest.raises(ModelError) as info:
        make()
    msg = str(info.value)
    assert "\n" not in msg and words in msg
