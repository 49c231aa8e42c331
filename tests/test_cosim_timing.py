"""The co-simulation loop's timing, sample by sample, against an independent loop.

The real core (PD mode) and the real plant FMU with everything off that a plain rigid-body
oracle would lack (true arm = nominal model, no payload, friction, noise, quantisation,
velocity filter or delay). Then each sample is known: at t_k the controller sees q(t_k) and,
as the drive's velocity, (q(t_k) − q(t_{k−1}))/T (q̇(0) at k = 0); its torque
τ_k = −K_p e_k − K_d q̇_meas,k + g(q_des,k) is held over [t_k, t_k + T]. The oracle does exactly
that with Pinocchio's rnea (the feedforward) and aba (the plant) under scipy's DOP853, in its
own loop. The arm holds still under gravity compensation until the setpoint steps at sample
K0; the step acts from t_{K0} on and shows first in the sample after it.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracles import pin_twin
from plant_setups import QUIET, nominal, plant_fmu
from scipy.integrate import solve_ivp
from tvude.host.sim.core_library import CoreLibrary
from tvude.host.sim.cosim import Setpoints, simulate
from tvude.host.sim.plant_fmu import PlantFMU

POSE = np.array([0.3, 0.7, -0.9, 0.4, 0.6, -0.2])
STEP = np.array([0.02, -0.03, 0.04, -0.02, 0.03, 0.05])
K0, K = 5, 25  # the setpoint steps at sample K0; K samples in all


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return plant_fmu(tmp_path_factory)


def _setpoints(T, n):
    t = np.arange(K) * T
    q = np.tile(POSE, (K, 1))
    q[K0:] += STEP
    return Setpoints(t, q, np.zeros((K, n)), np.zeros((K, n)))


def _oracle(robot, p, sp):
    """The same loop, written out: measure, command, hold, integrate."""
    import pinocchio as pin

    model, data, _, to_pin = pin_twin(robot)
    T = float(p["T"][0])
    q, v = POSE.copy(), np.zeros(robot.n)
    q_log, tau_log = [], []
    q_prev = None
    for k in range(K):
        v_meas = v if q_prev is None else (q - q_prev) / T
        ff = pin.rnea(model, data, to_pin(sp.q[k]), sp.qd[k], sp.qdd[k])
        tau = (-p["kp"] * (q - sp.q[k]) - p["kd"] * (v_meas - sp.qd[k]) + ff
               + p["fc"] * np.tanh(sp.qd[k] / p["eps"][0]))
        tau = np.clip(tau, -p["tau_max"], p["tau_max"])
        q_log.append(q.copy())
        tau_log.append(tau)

        def rhs(_t, x, tau=tau):
            return np.concatenate([x[6:], pin.aba(model, data, to_pin(x[:6]), x[6:], tau)])

        sol = solve_ivp(rhs, (0, T), np.concatenate([q, v]), method="DOP853", rtol=1e-12,
                        atol=1e-13)
        q_prev = q
        q, v = sol.y[:6, -1], sol.y[6:, -1]
    return np.array(q_log), np.array(tau_log)


def test_step_response_sample_by_sample(default_arm, params, core_dir, fmu):
    lib = CoreLibrary.build(core_dir)
    p = params
    T = float(p["T"][0])
    sp = _setpoints(T, default_arm.n)
    plant = dict(QUIET, **nominal(default_arm), q0=POSE, qd0=np.zeros(6), internal_step=T / 4)
    with PlantFMU(fmu, plant, step=T) as fm:
        run = simulate(lib, fm, "pd", sp, p.vector)
    q_ref, tau_ref = _oracle(default_arm, p, sp)
    q, tau = run.signals["q"], run.signals["tau"]
    # what is known without the oracle: still until the step, moving from the sample after it
    assert np.abs(q[:K0 + 1] - POSE).max() < 1e-12
    assert np.all(np.sign(q[K0 + 1] - POSE) == np.sign(STEP))
    assert np.abs(q[K0 + 1] - POSE).min() > 1e-7
    assert np.array_equal(run.signals["q_meas"], q)  # no sensor effects: the true position
    # and every sample, against the oracle loop
    assert np.abs(tau - tau_ref).max() < 1e-9 * np.abs(tau_ref).max()
    assert np.abs(q - q_ref).max() < 1e-10
    moved = np.abs(q[-1] - POSE).min()
    assert moved > 1e-4  # a real response, not a few round-offs
