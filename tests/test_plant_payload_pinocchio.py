"""The plant's true arm — perturbed bodies, armature and payload — against Pinocchio.

The oracle shares no code with `fmu/plant.py`: Pinocchio builds the arm from the URDF, the
perturbation is applied to its inertias by the plant's documented rules (mass × mass_scale,
rotational inertia about the centre of mass × inertia_scale, centre shifted by com_shift in
the joint frame, armature set), and the payload is an extra body appended to the last joint at
the tip link's frame, as a link fixed there would be. The FMU is compared through its outputs
at t = 0: the lumped disturbance d = M̂ q̈ + Ĉ q̇ + ĝ − τ (M̂ … the nominal model, Pinocchio's
unperturbed twin; q̈ from Pinocchio's aba of the true arm) and the kinetic energy ½ q̇ᵀM q̇.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracles import pin_twin
from plant_setups import QUIET, plant_fmu
from tvude.host.sim.plant_fmu import PlantFMU

PERTURBATION = {"mass_scale": [1.1, 0.9, 1.2, 0.85, 1.15, 0.8],
                "inertia_scale": [0.9, 1.2, 0.8, 1.3, 1.1, 0.7],
                "com_shift_x": [0.004, -0.006, 0.003, 0.002, -0.002, 0.001],
                "com_shift_y": [-0.003, 0.005, -0.004, 0.001, 0.003, -0.002],
                "com_shift_z": [0.006, 0.01, -0.008, 0.004, 0.002, 0.003],
                "armature": [0.035, 0.025, 0.018, 0.012, 0.009, 0.011]}
PAYLOAD = {"payload_mass": 1.3, "payload_com_x": 0.02, "payload_com_y": -0.015,
           "payload_com_z": 0.06, "payload_ixx": 6e-4, "payload_iyy": 9e-4,
           "payload_izz": 4e-4, "payload_ixy": 1e-4, "payload_ixz": -5e-5,
           "payload_iyz": 8e-5}


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return plant_fmu(tmp_path_factory)


def pin_true_arm(robot, payload: bool):
    """Pinocchio's model of the plant's true arm, built from the URDF and the numbers above."""
    import pinocchio as pin

    model, data, fid, to_pin = pin_twin(robot)
    P = {k: np.asarray(v, dtype=float) for k, v in PERTURBATION.items()}
    for i in range(1, model.njoints):
        Y = model.inertias[i]
        j = i - 1
        shift = np.array([P["com_shift_x"][j], P["com_shift_y"][j], P["com_shift_z"][j]])
        model.inertias[i] = pin.Inertia(Y.mass * P["mass_scale"][j], Y.lever + shift,
                                        Y.inertia * P["inertia_scale"][j])
    model.armature = P["armature"].copy()
    if payload:
        c = PAYLOAD
        Ic = np.array([[c["payload_ixx"], c["payload_ixy"], c["payload_ixz"]],
                       [c["payload_ixy"], c["payload_iyy"], c["payload_iyz"]],
                       [c["payload_ixz"], c["payload_iyz"], c["payload_izz"]]])
        com = np.array([c["payload_com_x"], c["payload_com_y"], c["payload_com_z"]])
        frame = model.frames[fid]
        model.appendBodyToJoint(frame.parentJoint, pin.Inertia(c["payload_mass"], com, Ic),
                                frame.placement)
    return model, model.createData(), to_pin


def _states(count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(-1.5, 1.5, 6), rng.uniform(-1.5, 1.5, 6), rng.uniform(-4, 4, 6)


@pytest.mark.parametrize("attached", [True, False])
def test_true_arm_dynamics_against_pinocchio(default_arm, fmu, attached):
    import pinocchio as pin

    true_model, true_data, to_pin = pin_true_arm(default_arm, payload=attached)
    nominal, nominal_data, _, _ = pin_twin(default_arm)
    worst_d, worst_T, payload_effect = 0.0, 0.0, 0.0
    for q, qd, tau in _states(4, seed=21 if attached else 22):
        params = dict(QUIET, **PERTURBATION, **PAYLOAD, payload_attached=attached, q0=q,
                      qd0=qd, tau=tau)
        with PlantFMU(fmu, params) as p:
            d, T = p.get("d"), p.get("kinetic_energy")[0]
        qp = to_pin(q)
        qdd = pin.aba(true_model, true_data, qp, qd, tau).copy()
        d_ref = pin.rnea(nominal, nominal_data, qp, qd, qdd) - tau
        T_ref = pin.computeKineticEnergy(true_model, true_data, qp, qd)
        worst_d = max(worst_d, np.abs(d - d_ref).max() / np.abs(d_ref).max())
        worst_T = max(worst_T, abs(T - T_ref) / T_ref)
        if attached:  # how much the payload changes d: what this test would miss without it
            bare, bare_data, _ = pin_true_arm(default_arm, payload=False)
            qdd0 = pin.aba(bare, bare_data, qp, qd, tau)
            d0 = pin.rnea(nominal, nominal_data, qp, qd, qdd0) - tau
            payload_effect = max(payload_effect, np.abs(d_ref - d0).max() / np.abs(d_ref).max())
    assert worst_d < 1e-10 and worst_T < 1e-12
    if attached:
        assert payload_effect > 0.05
