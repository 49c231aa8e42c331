"""The PD + model-feedforward baseline against its formula, computed here independently.

τ = sat(−K_p e − K_d ė + RNEA(q_des, q̇_des, q̈_des) + f_c ⊙ tanh(q̇_des / ε))
(docs/background.md §2), with the feedforward from Pinocchio's rnea and the rest in numpy:
nothing shared with the law's code. Checked on the discrete step the C core is generated from
(`build_step('pd')`; the C equals that step by test_core), so a law that drops or mistunes a
term fails here, not only as a worse baseline in the experiments."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import pin_twin
from tvude.codegen.controller import build_derive, build_step, state_size
from tvude.codegen.names import DIAG


@pytest.fixture(scope="module")
def pd_step(default_arm):
    return build_step(default_arm, "pd")


def _numpy_pd(pin_model, q, qd, q_des, qd_des, qdd_des, p):
    import pinocchio as pin

    model, data, _, to_pin = pin_model
    ff = pin.rnea(model, data, to_pin(q_des), qd_des, qdd_des)
    tau = (-p["kp"] * (q - q_des) - p["kd"] * (qd - qd_des) + ff
           + p["fc"] * np.tanh(qd_des / p["eps"][0]))
    return np.clip(tau, -p["tau_max"], p["tau_max"]), np.abs(tau) > p["tau_max"]


def _cases(robot, p, count, seed):
    rng = np.random.default_rng(seed)
    eps = p["eps"][0]
    for k in range(count):
        q_des = rng.uniform(-2, 2, robot.n)
        # desired velocities across the tanh's knee (|q̇_des| ~ ε) and well beyond it
        qd_des = eps * rng.choice([-1, 1], robot.n) * 10 ** rng.uniform(-1, 2.5, robot.n)
        qdd_des = rng.uniform(-3, 3, robot.n)
        scale = 0.02 if k % 2 else 0.3  # small errors, and large ones that saturate
        q = q_des + rng.uniform(-scale, scale, robot.n)
        qd = qd_des + rng.uniform(-10 * scale, 10 * scale, robot.n)
        yield q, qd, q_des, qd_des, qdd_des


def test_pd_ff_step_equals_its_formula(default_arm, params, pd_step):
    """Every joint, 40 states: the torque to 1e-12 relative, the saturation flags exactly,
    and the diagnostics e, S = ė + η e, d̂ = κ = 0."""
    p = params.copy()
    p["fc"] = p["fc"] * np.linspace(0.7, 1.3, default_arm.n)  # per-joint values stay apart
    p["kp"] = p["kp"] * np.linspace(1.2, 0.8, default_arm.n)
    derived = np.asarray(build_derive(default_arm)(p.vector)).ravel()
    twin = pin_twin(default_arm)
    x = np.zeros(state_size(default_arm.n))
    n = default_arm.n
    worst, saturated, coulomb = 0.0, 0, 0.0
    for q, qd, q_des, qd_des, qdd_des in _cases(default_arm, p, 40, seed=3):
        tau, x_next, diag = (np.asarray(v).ravel() for v in
                             pd_step(q, qd, q_des, qd_des, qdd_des, x, p.vector, derived))
        ref, sat = _numpy_pd(twin, q, qd, q_des, qd_des, qdd_des, p)
        worst = max(worst, np.abs(tau - ref).max() / np.abs(ref).max())
        d = {name: diag[i * n:(i + 1) * n] for i, name in enumerate(DIAG)}
        assert np.array_equal(d["sat"] != 0, sat)
        assert np.allclose(d["e"], q - q_des, rtol=0, atol=1e-15)
        assert np.allclose(d["S"], (qd - qd_des) + p["eta"] * (q - q_des), rtol=1e-14,
                           atol=1e-14)
        assert not d["d_hat"].any() and not d["kappa"].any()
        saturated += int(sat.any())
        coulomb = max(coulomb, np.abs(p["fc"] * np.tanh(qd_des / p["eps"][0])).min())
    assert worst < 1e-12
    assert 5 < saturated < 40  # both regimes were exercised
    assert coulomb > 1e-3  # the Coulomb term was present on every joint of some state


def test_pd_ff_coulomb_term_is_tanh_shaped(default_arm, params, pd_step):
    """At zero error the command is exactly feedforward: RNEA + f_c tanh(q̇_des/ε), the tanh
    sampled through its knee (q̇_des = ±ε/2, ±ε, ±3ε) on every joint at once."""
    import pinocchio as pin

    p = params.copy()
    p["tau_max"] = 1e6
    derived = np.asarray(build_derive(default_arm)(p.vector)).ravel()
    model, data, _, to_pin = pin_twin(default_arm)
    x = np.zeros(state_size(default_arm.n))
    q_des = np.array([0.2, 0.5, -0.7, 0.3, 0.4, -0.1])
    eps = p["eps"][0]
    for ratio in (-3.0, -1.0, -0.5, 0.5, 1.0, 3.0):
        qd_des = np.full(default_arm.n, ratio * eps)
        qdd_des = np.zeros(default_arm.n)
        tau = np.asarray(pd_step(q_des, qd_des, q_des, qd_des, qdd_des, x, p.vector,
                                 derived)[0]).ravel()
        friction_part = tau - pin.rnea(model, data, to_pin(q_des), qd_des, qdd_des)
        assert np.allclose(friction_part, p["fc"] * np.tanh(ratio), rtol=1e-10, atol=1e-12)
