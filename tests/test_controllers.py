"""The controllers behave as the maths says: analytic cases, run on the generated C core."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import TURNTABLE_URDF
from tvude.codegen.core import generate_core
from tvude.codegen.model import load_robot
from tvude.codegen.params import controller_params
from tvude.host.sim.core_library import CoreLibrary

# the one-joint turntable (tests/helpers.py): P = M q̇, H = 0, the plant integrates exactly
T = 1e-3


@pytest.fixture(scope="module")
def turntable(tmp_path_factory):
    d = tmp_path_factory.mktemp("turntable")
    (d / "turntable.urdf").write_text(TURNTABLE_URDF)
    robot = load_robot(d / "turntable.urdf")
    params = controller_params(robot, {"rate": 1000, "k": 0.05, "eta": 10.0, "kappa": 0.5,
                                       "kappa_max": 1.0, "warm_start": 0})
    generate_core(robot, params, d / "core", footprint=False)
    return robot, params, CoreLibrary.build(d / "core")


def _run_turntable(turntable, disturbance, steps, mode="ude", qd0=0.0, warm_start=0.0):
    """Hold q = 0 under d(t), from q̇ = `qd0`; return times and (d̂, d) at each sample."""
    robot, params, lib = turntable
    M = float(np.asarray(robot.M(np.zeros(1))).item())
    ctl = lib.controller()
    ctl.set_mode(mode)
    p = params.copy()
    p["warm_start"] = warm_start
    assert ctl.set_params(p.vector) == 0
    q, qd = 0.0, qd0
    zero = np.zeros(1)
    out = []
    for j in range(steps):
        t = j * T
        ctl.step([q], [qd], zero, zero, zero)
        d_hat = float(ctl.diag[2])
        tau = float(ctl.tau[0])
        out.append((t, d_hat, disturbance(t)))
        # exact integration over the period with the torque held and ∫d, ∫∫d analytic
        imp, imp2 = disturbance.integrals(t, T)
        q += qd * T + (tau * T * T / 2 + imp2) / M
        qd += (tau * T + imp) / M
    return np.array(out)


class Constant:
    def __init__(self, d):
        self.d = d

    def __call__(self, t):
        return self.d

    def integrals(self, t, h):
        return self.d * h, self.d * h * h / 2


class Sine:
    """d(t) = c + A sin(ω t)."""

    def __init__(self, c, A, w):
        self.c, self.A, self.w = c, A, w

    def __call__(self, t):
        return self.c + self.A * np.sin(self.w * t)

    def integrals(self, t, h):
        c, A, w = self.c, self.A, self.w
        i1 = c * h + A / w * (np.cos(w * t) - np.cos(w * (t + h)))
        # ∫_0^h ∫_0^s d(t+u) du ds
        i2 = c * h * h / 2 + A / w * (h * np.cos(w * t) - (np.sin(w * (t + h)) - np.sin(w * t)) / w)
        return i1, i2


def test_constant_disturbance_is_estimated_as_exp(turntable):
    """d̂[j] = d (1 − e^{−jT/k}) exactly (the exact discretisation of eqs. 9–11)."""
    d, k = 0.7, 0.05
    rows = _run_turntable(turntable, Constant(d), 600)
    t, d_hat = rows[:, 0], rows[:, 1]
    expected = d * (1 - np.exp(-t / k))
    assert np.abs(d_hat - expected).max() < 1e-12
    assert d_hat[-1] == pytest.approx(d, rel=1e-5)


@pytest.mark.parametrize("warm_start", [0.0, 1.0])
def test_start_from_motion_cold_and_warm(turntable, warm_start):
    """No disturbance, the arm moving at the start (P[0] = M q̇0 ≠ 0). Cold start (the
    filters from zero): d̂ = P[0]/k at the first sample, decaying as a^j = e^{−jT/k}, exactly.
    Warm start (the filters from the first sample): d̂ = 0 from the first sample on."""
    robot, k, qd0 = turntable[0], 0.05, 0.3
    rows = _run_turntable(turntable, Constant(0.0), 300, qd0=qd0, warm_start=warm_start)
    t, d_hat = rows[:, 0], rows[:, 1]
    kick = float(np.asarray(robot.M(np.zeros(1))).item()) * qd0 / k
    expected = (1 - warm_start) * kick * np.exp(-t / k)
    assert np.abs(d_hat - expected).max() < 1e-12 * kick
    if warm_start:
        assert d_hat[0] == 0.0
    else:
        assert d_hat[0] == pytest.approx(kick, rel=1e-15)


def test_theorem_1_bound_holds(turntable):
    """|d̃(t)| ≤ sqrt(|d(0)|² e^{−t/k} + k² d0²), d0 = sup|ḋ|, along a run."""
    dist = Sine(0.4, 0.6, 8.0)
    k = 0.05
    rows = _run_turntable(turntable, dist, 3000)
    t, d_hat, d = rows.T
    err = np.abs(d - d_hat)
    d0 = dist.A * dist.w
    bound = np.sqrt(dist(0.0) ** 2 * np.exp(-t / k) + (k * d0) ** 2)
    assert np.all(err <= bound)
    assert err[t > 1].max() > 0.5 * k * d0 / np.sqrt(1 + (k * dist.w) ** 2)  # not trivial


def test_gain_rises_under_persistent_s_and_returns_without_freezing(core_dir, params):
    """φ(s) = s (the case where eq. 19's literal rule would freeze the gain at κ_min)."""
    lib = CoreLibrary.build(core_dir)
    p = params.copy()
    p["phi_abs"], p["lam"], p["sigma"] = 0.0, 200.0, 1e-3
    ctl = lib.controller()
    assert ctl.set_params(p.vector) == 0
    q = np.array([0.0, 0.5, -0.5, 0.0, 0.3, 0.0])
    zero = np.zeros(6)
    kmin, kmax = p["kappa"], p["kappa_max"]
    s = 10 * 0.05  # S = η e with e = 0.05 rad, ė = 0

    def run(err, steps):
        for _ in range(steps):
            ctl.step(q + err, zero, q, zero, zero)
        return ctl.diag[18:24].copy()

    first = run(0.05, 1)
    assert np.allclose(first, kmin + T * 200 * (s - 1e-3 * kmin))  # one Euler step of eq. 19
    assert np.allclose(run(0.05, 3000), kmax)  # rises under a persistent s, up to κ_max
    back = run(0.0, 20000)  # s = 0: the σ-modification brings it back to κ_min ...
    assert np.allclose(back, kmin)
    assert np.allclose(run(-0.05, 2000), kmin)  # ... a negative s cannot push it below ...
    assert np.all(run(0.05, 1) > kmin)  # ... and it rises again at once: not frozen


def test_gain_with_abs_phi_rises_for_either_sign(core_dir, params):
    lib = CoreLibrary.build(core_dir)
    ctl = lib.controller()
    q = np.array([0.0, 0.5, -0.5, 0.0, 0.3, 0.0])
    zero = np.zeros(6)
    for err in (0.01, -0.01):
        ctl.reset()
        for _ in range(200):
            ctl.step(q + err, zero, q, zero, zero)
        assert np.all(ctl.diag[18:24] > params["kappa"])


def test_sliding_variable_decays_with_a_perfect_model(default_arm, core_dir, params):
    """Plant = the nominal model (d = 0, so d̂ → d): V = ½ SᵀMS decays (eq. 18)."""
    lib = CoreLibrary.build(core_dir)
    ctl = lib.controller()
    ctl.set_mode("ude")
    fd = default_arm.forward_dynamics.expand()
    q_des = np.array([0.2, 0.6, -0.8, 0.1, 0.4, 0.0])
    q, qd = q_des + np.array([0.02, -0.03, 0.02, 0.01, -0.02, 0.03]), np.zeros(6)
    zero = np.zeros(6)
    V = []
    for _ in range(1500):
        ctl.step(q, qd, q_des, zero, zero)
        S = ctl.diag[6:12].copy()
        V.append(0.5 * S @ np.asarray(default_arm.M(q)) @ S)
        tau = ctl.tau.copy()
        h = T / 4
        for _ in range(4):  # RK4, torque held over the period
            k1 = np.asarray(fd(q, qd, tau)).ravel()
            k2 = np.asarray(fd(q + h / 2 * qd, qd + h / 2 * k1, tau)).ravel()
            k3 = np.asarray(fd(q + h / 2 * (qd + h / 2 * k1), qd + h / 2 * k2, tau)).ravel()
            k4 = np.asarray(fd(q + h * (qd + h / 2 * k2), qd + h * k3, tau)).ravel()
            q, qd = (q + h * qd + h * h / 6 * (k1 + k2 + k3),
                     qd + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    V = np.array(V)
    assert V[-1] < 1e-6 * V[0]
    assert np.abs(q - q_des).max() < 1e-5
    # monotone up to the estimator's start-up transient
    assert np.all(np.diff(V[100:]) <= 1e-12 * V[0])
