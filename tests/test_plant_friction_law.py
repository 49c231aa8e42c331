"""The plant's sliding friction as torque against velocity, against the formula.

    f_i(v) = −sgn(v) (f_c,i + f_s,i e^{−(v/v_s,i)²}) − f_v,i v          (docs/plant.md)

Read from the real FMU: with the true arm equal to the nominal model (no perturbation, no
payload) its output d = M̂ q̈ + Ĉ q̇ + ĝ − τ is exactly the friction torque, at any state. Each
instance starts sliding at its qd0, so d at t = 0 is f(qd0) on all joints at once; velocities
from a tenth to ten times the Stribeck velocity, both senses, and parameters different on
every joint so that a crossed wire shows.
"""

from __future__ import annotations

import numpy as np
import pytest
from plant_setups import QUIET, nominal, plant_fmu
from tvude.host.sim.plant_fmu import PlantFMU

POSE = [0.3, 0.7, -0.9, 0.4, 0.6, -0.2]
FRICTION = {"coulomb": [1.1, 1.4, 0.7, 0.5, 0.8, 0.3],
            "stribeck": [0.45, 0.6, 0.35, 0.25, 0.3, 0.15],
            "stribeck_velocity": [0.04, 0.06, 0.05, 0.03, 0.08, 0.02],
            "viscous": [0.3, 0.35, 0.2, 0.12, 0.1, 0.06]}
RATIOS = [-10.0, -2.0, -1.0, -0.4, -0.1, 0.1, 0.4, 1.0, 1.5, 3.0, 10.0]


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return plant_fmu(tmp_path_factory)


def formula(v):
    fc, fs, vs, fv = (np.asarray(FRICTION[k]) for k in ("coulomb", "stribeck",
                                                         "stribeck_velocity", "viscous"))
    return -np.sign(v) * (fc + fs * np.exp(-(v / vs) ** 2)) - fv * v


def test_friction_torque_against_velocity(default_arm, fmu):
    vs = np.asarray(FRICTION["stribeck_velocity"])
    worst, stribeck = 0.0, 0.0
    for k, ratio in enumerate(RATIOS):
        # every joint at its own point of the curve (rotated through the ratios)
        v = vs * np.array([RATIOS[(k + j) % len(RATIOS)] for j in range(6)]) * np.sign(ratio)
        params = dict(QUIET, **nominal(default_arm), **FRICTION, friction=True, q0=POSE,
                      qd0=v)
        with PlantFMU(fmu, params) as p:
            f = p.get("d")
        with PlantFMU(fmu, dict(params, friction=False)) as p:
            rigid = p.get("d")
        assert np.abs(rigid).max() < 1e-12  # without friction, nothing but the nominal arm
        worst = max(worst, np.abs(f - formula(v)).max())
        stribeck = max(stribeck, (np.asarray(FRICTION["stribeck"])
                                  * np.exp(-(v / vs) ** 2)).min())
    assert worst < 1e-12
    assert stribeck > 0.05  # the Stribeck term was sizeable on every joint of some state


def test_friction_is_odd_from_breakaway_down_to_coulomb(default_arm, fmu):
    """The shape, on joint 2 alone: f(−v) = −f(v); just off rest |f| is the breakaway torque
    f_c + f_s, a few v_s on it is down to f_c + f_v v (the Stribeck dip is gone)."""
    vs = FRICTION["stribeck_velocity"][1]
    speeds = vs * np.array([0.01, 0.5, 1.0, 5.0])
    torque = {}
    for sense in (1, -1):
        for s in speeds:
            qd0 = np.zeros(6)
            qd0[1] = sense * s
            with PlantFMU(fmu, dict(QUIET, **nominal(default_arm), **FRICTION, friction=True,
                                    q0=POSE, qd0=qd0)) as p:
                torque[sense, s] = p.get("d")[1]
    up = np.array([torque[1, s] for s in speeds])
    down = np.array([torque[-1, s] for s in speeds])
    assert np.allclose(up, -down, rtol=0, atol=1e-12)
    breakaway = FRICTION["coulomb"][1] + FRICTION["stribeck"][1]
    assert abs(-up[0] - breakaway) < 1e-3 * breakaway
    sliding = FRICTION["coulomb"][1] + FRICTION["viscous"][1] * speeds[3]
    assert abs(-up[3] - sliding) < 1e-9
    assert -up[0] > -up[1] > -up[2] > -up[3]  # with these values the dip outweighs f_v v
