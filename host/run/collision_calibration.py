"""What the collision watch's d̂-jump detector (host/run/supervisor.py) must know of the loop it
watches, derived from the rate, the UDE's filter and the encoders (docs/run.md, "Collision
detection"):

- `step_gain`: the detector sees a jump in the disturbance d through the UDE's filter —
  d̂ = d (1 − a^j), a = e^{−T/k} (Lemma 1, eq. 11) — and its own high-pass r = d̂ − LP(d̂).
  The residual's peak for a unit step of d is this gain, below 1 and smaller the longer k is
  against the low-pass (k is derived from the rate: 17 ms at 250 Hz, 7 ms at 1 kHz). The
  floor, a size of jump in d (floor_fraction · τ_max), is compared with the residual scaled
  by it, so the same push is caught alike at every rate.
- `quantisation_floor`: an encoder's count is measurement error of up to half a count either
  way; through the drive's velocity difference and filter, the controller and the UDE (the
  linear loop of codegen/stability.py, `measurement_step_response`) it reaches the residual
  with at most ‖h‖₁ · count/2 per unit inertia (h: the impulse response; the bound is reached
  by the worst sequence of errors), times the nominal inertia coupling each joint's count into
  each joint's d̂ (P = M̂ q̇, eq. 6). The threshold never goes below it: a count is no
  collision. It grows with the rate (a count over a shorter period is a larger speed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CollisionCalibration:
    """The detector's derived constants: `step_gain` (1: the residual taken as the jump) and
    `noise_floor` (N·m per joint, the least threshold; None: none)."""

    step_gain: float = 1.0
    noise_floor: np.ndarray | None = None


def _highpass(x: np.ndarray, T: float, lowpass: float) -> np.ndarray:
    """x − LP(x), LP the detector's first-order low-pass from rest (host/supervisor.ewma's
    recursion, y_j = y_{j−1} + a (x_j − y_{j−1}))."""
    from scipy.signal import lfilter

    a = T / (lowpass + T)
    return x - lfilter([a], [1.0, a - 1.0], x)


def _horizon(T: float, k: float, lowpass: float) -> int:
    return int(math.ceil(12 * (k + lowpass) / T)) + 2


def step_gain(k: float, lowpass: float, T: float) -> float:
    """The peak of r = d̂ − LP(d̂) for a unit step of d: d̂[j] = 1 − e^{−jT/k}, LP the
    detector's first-order low-pass (time constant `lowpass`) from rest."""
    j = np.arange(_horizon(T, k, lowpass))
    d_hat = -np.expm1(-j * T / k)
    return float(np.max(np.abs(_highpass(d_hat, T, lowpass))))


def residual_l1(loop, gamma: float, lowpass: float) -> float:
    """‖h‖₁ of the detector's residual per unit of measured-position error, per unit inertia,
    for the mode's loop `loop` at γ (codegen/stability.Loop)."""
    from tvude.codegen.stability import measurement_step_response

    n = _horizon(loop.T, loop.k, lowpass)
    r = _highpass(measurement_step_response(loop, gamma, n), loop.T, lowpass)
    h = np.diff(r, prepend=0.0)
    return float(np.abs(h).sum())


def quantisation_floor(robot, params, stab, quantum, lowpass: float, ws=None) -> np.ndarray:
    """Per joint (N·m): the largest residual that encoders of `quantum` rad (scalar or per
    joint) can make, for the UDE loop of `params` (k, η, κ_min…κ_max) at the settings `stab`
    (codegen/gains.StabilitySettings: rate, delay, velocity filter, gain form)."""
    from tvude.codegen.gains import Workspace, sampled_loop, workspace_poses

    ws = ws or Workspace(robot, workspace_poses(robot), (0.0,))
    loop = sampled_loop(stab, params, "ude")
    if stab.gain_form == "inertia":
        per_gain = np.ones(robot.n)
    else:
        per_gain = np.max(np.diagonal(ws.M_nom_inv, axis1=1, axis2=2), axis=0)
    gammas = {float(g) for key in ("kappa", "kappa_max")
              for g in stab.T * np.asarray(params[key], float) * per_gain}
    l1 = max(residual_l1(loop, g, lowpass) for g in gammas)
    q = np.broadcast_to(np.asarray(quantum, float), (robot.n,))
    coupling = np.max(np.abs(ws.M_nom), axis=0)      # max over poses of |M̂_ji|
    return l1 * coupling @ (0.5 * q)


def calibration(robot, params, stab, quantum, lowpass: float) -> CollisionCalibration:
    """Both constants for the UDE loop of `params` at `stab` with encoders of `quantum`."""
    return CollisionCalibration(step_gain(float(np.min(params["k"])), lowpass, stab.T),
                                quantisation_floor(robot, params, stab, quantum, lowpass))


def bench_calibration(bench, controller: str, lowpass: float, quantum=None
                      ) -> CollisionCalibration:
    """The constants for `controller` on an experiments' bench (host/experiments.Bench): its
    rate, delay, margin and gains; the plant's encoders unless `quantum` is given."""
    from tvude.codegen.gains import stability_settings
    from tvude.fmu.plant import plant_values

    s, robot = bench.settings, bench.robot
    values = plant_values(robot, dict(robot.config.sections.get("plant", {})))
    stab = stability_settings(robot, rate=s.rate, delay=s.delay_steps, margin=s.margin,
                              velocity_filter=float(values["velocity_filter"]))
    q = values["encoder_resolution"] if quantum is None else quantum
    return calibration(robot, bench.params_for(controller), stab, q, lowpass)


def robot_calibration(robot, rate: float, controller: str, lowpass: float
                      ) -> CollisionCalibration:
    """The constants for `controller` on `robot` at `rate` with the gains codegen derives
    there (what `tvude firmware build` puts in the firmware) and the config's encoders."""
    from tvude.codegen.gains import controller_gains, stability_settings
    from tvude.fmu.plant import plant_values
    from tvude.host.sim.bench import controller_params

    values = plant_values(robot, dict(robot.config.sections.get("plant", {})))
    stab = stability_settings(robot, rate=rate,
                              velocity_filter=float(values["velocity_filter"]))
    params = controller_params(controller_gains(robot, stab), controller)
    return calibration(robot, params, stab, values["encoder_resolution"], lowpass)
