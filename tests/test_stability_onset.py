"""The computed γ_c predicts where the co-simulation (generated core against the plant FMU)
turns unstable, within 10 %: UDE at K = c·W on the nominal arm held at a pose, friction,
noise, quantisation and saturation off, measurement delay and the drive's velocity filter on."""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.errors import ModelError
from tvude.codegen.gains import Workspace
from tvude.codegen.params import controller_params
from tvude.codegen.stability import Loop, critical_gamma

Q0 = np.array([0.0, 0.5, 1.1, 0.0, 0.9, 0.0])
FILTER = 0.002


@pytest.fixture(scope="module")
def rig(default_arm, tmp_path_factory):
    from tvude.codegen.core import generate_core
    from tvude.fmu.package import build_fmu
    from tvude.fmu.plant import plant_values
    from tvude.host.sim.core_library import CoreLibrary

    work = tmp_path_factory.mktemp("onset")
    p = controller_params(default_arm)
    generate_core(default_arm, p, work / "core", footprint=False)
    lib = CoreLibrary.build(work / "core")
    nominal = {"friction": False, "noise_q": 0.0, "noise_qd": 0.0, "encoder_resolution": 0.0,
               "mass_scale": 1.0, "inertia_scale": 1.0, "com_shift_x": 0.0,
               "com_shift_y": 0.0, "com_shift_z": 0.0,
               "armature": default_arm.armature.tolist(), "tau_max": 1e4,
               "velocity_filter": FILTER}
    fmu = build_fmu(default_arm, work / "plant.fmu", plant_values(default_arm, nominal))
    return lib, fmu, p


def _grows(rig, rate: int, delay: int, kappa: np.ndarray) -> bool:
    """Does a small initial velocity grow instead of dying out (over 1 s)?"""
    from tvude.host.sim.cosim import Setpoints, simulate
    from tvude.host.sim.plant_fmu import PlantFMU

    lib, fmu, p = rig
    T = 1.0 / rate
    pp = p.copy()
    pp["T"], pp["kappa"], pp["kappa_max"], pp["tau_max"] = T, kappa, kappa, 1e4
    K = rate
    sp = Setpoints(np.arange(K) * T, np.tile(Q0, (K, 1)), np.zeros((K, 6)), np.zeros((K, 6)))
    params = {"q0": Q0, "qd0": np.full(6, 0.01), "delay_steps": delay, "payload_mass": 0.0,
              "internal_step": min(1e-3, T)}
    with PlantFMU(fmu, params, step=T) as plant:
        plant.set_input("payload_attached", False)
        try:
            run = simulate(lib, plant, "ude", sp, pp.vector)
        except ModelError:  # the state overflowed: it grew
            return True
    e = np.abs(run.signals["q"] - Q0)
    if not np.all(np.isfinite(e)):
        return True
    n = K // 5
    return e[-n:].max() > e[n:2 * n].max() or e.max() > 20 * e[:50].max()


@pytest.mark.parametrize(("rate", "delay"), [(250, 0), (1000, 1), (2000, 2)])
def test_gamma_c_predicts_the_onset(default_arm, rig, rate, delay):
    ws = Workspace(default_arm, Q0[None, :], (0.0,))
    W = ws.effective_inertia()
    unit = ws.gamma(1.0 / rate, W, "diagonal")[0]
    loop = Loop(T=1.0 / rate, delay=delay, velocity_filter=FILTER, k=0.05, eta=10.0)
    predicted = critical_gamma(loop) / unit  # the factor c at which K = c W reaches γ_c
    lo, hi = 0.8 * predicted, 1.2 * predicted
    assert not _grows(rig, rate, delay, lo * W)
    assert _grows(rig, rate, delay, hi * W)
    for _ in range(4):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _grows(rig, rate, delay, mid * W) else (mid, hi)
    onset = 0.5 * (lo + hi)
    assert onset == pytest.approx(predicted, rel=0.1)
