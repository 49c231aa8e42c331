"""The plant's holding brakes (the FMU's `brake` input): a brake is Coulomb friction of
`brake_torque`, so a braked joint holds as long as the torque on it stays below that, and
slips — decelerating by exactly the brake's torque — beyond it.

Oracles: the gravity torque of the pose from the nominal model (the plant is made nominal,
friction off), and for the slipping joint the constant deceleration that Coulomb friction of
known size gives (M q̈ = τ_g − brake on one joint with the others held).
"""

from __future__ import annotations

import numpy as np
import pytest
from plant_setups import QUIET, nominal, plant_fmu
from tvude.host.sim.plant_fmu import PlantFMU

POSE = [0.0, -0.9, 0.6, 0.0, -0.8, 0.0]


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return plant_fmu(tmp_path_factory)


def gravity(robot, q):
    return np.asarray(robot.g(q)).ravel()


def test_braked_arm_holds_against_gravity(default_arm, fmu):
    g = gravity(default_arm, POSE)
    params = dict(QUIET, **nominal(default_arm), q0=POSE, brake_torque=1.5 * np.abs(g) + 0.1)
    with PlantFMU(fmu, params, step=1e-3) as plant:
        plant.set_input("brake", True)
        for _ in range(300):
            plant.set_torque(np.zeros(default_arm.n))
            plant.step()
        moved = np.abs(plant.get("q") - POSE).max()
    assert moved == 0.0, f"a braked arm moved {moved} rad"
    # and without the brake the same arm falls
    with PlantFMU(fmu, dict(params, brake_torque=np.zeros(default_arm.n)), step=1e-3) as plant:
        for _ in range(100):
            plant.set_torque(np.zeros(default_arm.n))
            plant.step()
        assert np.abs(plant.get("q") - POSE).max() > 1e-3


def test_a_weak_brake_slips_at_the_coulomb_deceleration(default_arm, fmu):
    """Every joint braked hard but the shoulder (joint 2), whose brake holds only half its
    gravity torque: it slips from rest with q̈ = (g₂ − ½|g₂|·sgn(g₂)) / M₂₂ at the start."""
    g = gravity(default_arm, POSE)
    strong = 1.5 * np.abs(g) + 5.0
    strong[1] = 0.5 * abs(g[1])
    params = dict(QUIET, **nominal(default_arm), q0=POSE, brake_torque=strong)
    h = 1e-4
    with PlantFMU(fmu, dict(params, internal_step=h), step=h) as plant:
        plant.set_input("brake", True)
        plant.set_torque(np.zeros(default_arm.n))
        plant.step()
        q1 = plant.get("q")
    M = np.asarray(default_arm.M(POSE))
    qdd = -(g[1] - np.sign(g[1]) * strong[1]) / M[1, 1]   # M q̈ + g = −f_brake
    others = np.delete(q1 - POSE, 1)
    assert np.abs(others).max() == 0.0
    np.testing.assert_allclose(q1[1] - POSE[1], 0.5 * qdd * h * h, rtol=1e-3)
