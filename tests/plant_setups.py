"""Plant set-ups shared by the tests that use the real plant FMU (not a test file).

`plant_fmu(tmp_path_factory)` builds the default arm's FMU once per test session, whichever
test files ask for it (each file still runs alone). `NOMINAL` makes the true arm the nominal
one (no perturbation, no payload) and `QUIET` turns off what a test does not look at.
"""

from __future__ import annotations

import numpy as np
from tvude.codegen.model import load_robot

QUIET = {"friction": False, "noise_q": 0.0, "noise_qd": 0.0, "encoder_resolution": 0.0,
         "velocity_filter": 0.0, "delay_steps": 0}


def nominal(robot) -> dict:
    """Plant parameters under which the true arm is exactly `robot`'s nominal model."""
    return {"mass_scale": 1.0, "inertia_scale": 1.0, "com_shift_x": 0.0, "com_shift_y": 0.0,
            "com_shift_z": 0.0, "armature": np.asarray(robot.armature, dtype=float),
            "payload_attached": False}


def plant_fmu(tmp_path_factory=None):
    """The default arm's plant FMU, built once per test run (shared by the xdist workers;
    `tmp_path_factory` is no longer needed and kept for the callers)."""
    from run_once import built_once
    from tvude.fmu.package import build_fmu

    return built_once("plant-fmu", lambda d: build_fmu(load_robot(), d / "plant.fmu")) \
        / "plant.fmu"
