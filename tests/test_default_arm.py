"""The shipped arm has the character of docs/background.md §4, and `tvude model info` shows
it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import UR5, arr, rel_err
from tvude.codegen.model import DEFAULT_URDF, load_robot
from tvude.host.motion.workspace import reach


def test_default_arm_character(default_arm):
    r = default_arm
    assert r.n == 6
    assert r.urdf_path == str(DEFAULT_URDF)
    assert r.base_link == "base_link" and r.tip_link == "flange"
    assert r.masses.sum() == pytest.approx(4.0)
    assert reach(r) == pytest.approx(0.60)
    assert np.all(r.gear_ratio == 50)
    assert np.all((r.armature > 0.01 - 1e-12) & (r.armature < 0.03 + 1e-12))
    # torque limits hold 1 kg at full reach with margin, and the shoulder is the big joint
    stretched = np.array([0, np.pi / 2, 0, 0, 0, 0])
    g1 = np.abs(arr(r.with_payload(1.0).g(stretched)))
    assert np.all(g1 < 0.6 * r.tau_max)
    assert r.tau_max[1] == pytest.approx(30) and r.tau_max[4] == pytest.approx(5)
    # the stretched pose really is horizontal and 0.6 m from the shoulder
    T = arr(r.fk(stretched))
    assert T[2, 3] == pytest.approx(0.10) and T[0, 3] == pytest.approx(0.60)


def test_control_step_operation_budget(default_arm):
    """The design target: M ż + C z + g, P and H under 2 000 operations for 6 joints."""
    from tvude.codegen.ops import count_ops

    assert count_ops(default_arm.control_terms).ops < 2000


def test_snapping_removes_residues_without_changing_the_model():
    """UR5's rpy 1.57079632679 snaps to π/2: fewer operations, same numbers to 1e-10."""
    from tvude.codegen.ops import count_ops

    raw, snapped = load_robot(UR5, snap_angle=0), load_robot(UR5)
    assert count_ops(snapped.control_terms).ops < count_ops(raw.control_terms).ops
    rng = np.random.default_rng(4)
    for _ in range(20):
        q, qd = rng.uniform(-3, 3, 6), rng.uniform(-2, 2, 6)
        assert rel_err(snapped.M(q), raw.M(q)) < 1e-10
        assert rel_err(snapped.fk(q), raw.fk(q)) < 1e-10
        assert rel_err(snapped.H(q, qd), raw.H(q, qd)) < 1e-10
    assert set(np.unique(snapped.chain.X[1][:3, :3])) <= {0.0, 1.0, -1.0}


def test_model_info_cli():
    proc = subprocess.run([sys.executable, "-m", "tvude.host.cli", "model", "info"],
                          capture_output=True, text=True, check=True)
    out = proc.stdout
    for needle in ("shoulder_pitch", "moving mass 4.000 kg", "reach 0.600 m", "control_terms",
                   "with 1 kg", "armature"):
        assert needle in out, needle
