"""The UDE's τ filter takes the torque actually applied, after saturation
(docs/background.md §2).

On a turntable (one joint about the vertical: no gravity, no Coriolis, P = M q̇, H = 0) under a
constant disturbance d, integrated exactly between samples with the *applied* torque held,
the exact discretisation of eqs. (9)–(11) gives d̂[j] = d (1 − e^{−jT/k}) to round-off, whatever
the torque does — also while the command saturates. With the unsaturated command in the
filter, the excess the drive cut off would leak into d̂. Here τ_max is below |d|, so the
generated C core (the real one) saturates from the second sample on and the arm runs away.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import TURNTABLE_URDF
from tvude.codegen.core import generate_core
from tvude.codegen.model import load_robot
from tvude.codegen.params import controller_params
from tvude.host.sim.core_library import CoreLibrary

T, K_FILTER, TAU_MAX, D = 1e-3, 0.05, 0.3, 0.7


@pytest.fixture(scope="module")
def turntable(tmp_path_factory):
    folder = tmp_path_factory.mktemp("turntable_sat")
    (folder / "turntable.urdf").write_text(TURNTABLE_URDF)
    robot = load_robot(folder / "turntable.urdf")
    params = controller_params(robot, {"rate": 1 / T, "k": K_FILTER, "eta": 10.0,
                                       "kappa": 0.5, "kappa_max": 1.0, "warm_start": 0,
                                       "tau_max": TAU_MAX})
    generate_core(robot, params, folder / "core", footprint=False)
    return robot, CoreLibrary.build(folder / "core")


@pytest.mark.parametrize("mode", ["ude", "tvude"])
def test_estimate_is_exact_while_the_torque_saturates(turntable, mode):
    robot, lib = turntable
    M = float(np.asarray(robot.M(np.zeros(1))).item())
    ctl = lib.controller()
    ctl.set_mode(mode)
    q, qd, zero = 0.0, 0.0, np.zeros(1)
    d_hat, saturated = [], 0
    for _ in range(400):
        ctl.step([q], [qd], zero, zero, zero)
        d_hat.append(float(ctl.diag[2]))
        saturated += int(ctl.diag[4] != 0)
        tau = float(ctl.tau[0])
        assert abs(tau) <= TAU_MAX
        q += qd * T + (tau + D) * T * T / (2 * M)  # exact: τ and d constant over the period
        qd += (tau + D) * T / M
    t = np.arange(400) * T
    assert saturated > 300  # the limit cut the command on nearly every sample
    assert np.abs(np.array(d_hat) - D * (1 - np.exp(-t / K_FILTER))).max() < 1e-12
