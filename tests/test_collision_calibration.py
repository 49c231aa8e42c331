"""The collision watch's constants derived from the loop (host/run/collision_calibration.py): the
floor is a jump of d at every rate, the confirmation a time, the encoders' counts no
collision."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvude.codegen.stability import Loop, measurement_step_response
from tvude.host.run.collision_calibration import (
    CollisionCalibration,
    _horizon,
    quantisation_floor,
    residual_l1,
    robot_calibration,
    step_gain,
)
from tvude.host.run.supervisor import CollisionDetector, CollisionSettings, ewma

RATES = (250.0, 500.0, 1000.0, 2000.0)


def test_step_gain_is_the_continuous_peak_as_the_period_vanishes():
    """d through 1/(k s + 1), then the detector's high-pass τ s/(τ s + 1): the residual of a
    unit step is τ/(τ − k) (e^{−t/τ} − e^{−t/k}), peak (k/τ)^{k/(τ − k)} (by hand)."""
    for k, tau in ((0.0169, 0.02), (0.0069, 0.02), (0.005, 0.05)):
        exact = (k / tau) ** (k / (tau - k))
        assert step_gain(k, tau, 1e-6) == pytest.approx(exact, rel=2e-3)


@pytest.mark.parametrize("rate", RATES)
def test_the_floor_is_a_jump_of_d_at_every_rate(default_arm, rate):
    """With the UDE's k at that rate, a step of d 5 % above the floor (floor_fraction · τ_max)
    is caught and one 5 % below is not, on every joint: the same push alike at every rate
    (before, at 500 Hz a step 1.9× the floor was not: the residual of the slower k peaks
    lower)."""
    cal = robot_calibration(default_arm, rate, "ude", CollisionSettings().lowpass)
    k = _k(default_arm, rate)
    T = 1.0 / rate
    tau_max = np.asarray(default_arm.tau_max, float)
    floor = CollisionSettings().floor_fraction * tau_max
    quiet = int(0.5 * rate)
    j = np.arange(int(0.3 * rate))
    step = -np.expm1(-j * T / k)          # d̂ of a unit step of d (eq. 11, Lemma 1)
    for scale, caught in ((1.05, True), (0.95, False)):
        det = CollisionDetector(tau_max, CollisionSettings(), CollisionCalibration(
            cal.step_gain))
        for _ in range(quiet):
            det.update(np.zeros(default_arm.n), T)
        alarms = [det.update(scale * floor * s, T) for s in step]
        assert any(alarms) == caught, (rate, scale)


def _k(robot, rate):
    from tvude.codegen.gains import controller_gains, stability_settings

    return float(controller_gains(robot, stability_settings(robot, rate=rate))["k"][0])


@pytest.mark.parametrize("rate, samples", [(250.0, 2), (500.0, 2), (1000.0, 3), (2000.0, 6)])
def test_confirmation_is_a_time_not_a_count(rate, samples):
    """3 ms at least two samples: max(2, ⌈0.003 · rate⌉); an alarm confirms after them."""
    det = CollisionDetector([10.0])
    assert det.confirm_samples(1.0 / rate) == samples
    for _ in range(int(rate)):
        det.update([0.0], 1.0 / rate)
    alarms = [det.update([20.0], 1.0 / rate) for _ in range(samples + 1)]
    assert alarms == [False] * (samples - 1) + [True, True]


def test_quantisation_bound_is_reached_and_not_passed():
    """‖h‖₁ · q/2 bounds the residual that an encoder error within ±q/2 makes: the error
    sequence sign(h) reversed in time reaches it, random errors stay below."""
    T, lowpass = 5e-4, 0.02
    loop = Loop(T=T, delay=1, velocity_filter=0.002, k=0.0054, eta=10.0)
    gamma = 0.15
    bound = residual_l1(loop, gamma, lowpass) * 0.5
    n = _horizon(T, loop.k, lowpass)
    s = measurement_step_response(loop, gamma, n)
    r = s - ewma(s[:, None], T / (lowpass + T), np.zeros(1))[:, 0]
    h = np.diff(r, prepend=0.0)

    def residual(err):   # the linear response to an error sequence, by superposition
        return np.convolve(np.diff(err, prepend=0.0), r)[:len(err)]

    worst = 0.5 * np.sign(h[::-1])
    assert abs(residual(worst)[-1]) == pytest.approx(bound, rel=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(20):
        err = rng.uniform(-0.5, 0.5, n)
        assert np.abs(residual(err)).max() <= bound


def test_a_count_over_a_shorter_period_is_a_larger_jump(default_arm):
    """The noise floor of 12-bit encoders grows with the rate (a count over a shorter period
    is a larger speed through the UDE's (P − P_f)/k) and scales with the count."""
    from tvude.codegen.gains import controller_gains, stability_settings

    q12 = 2 * math.pi / 4096
    floors = []
    for rate in (500.0, 2000.0):
        stab = stability_settings(default_arm, rate=rate)
        p = controller_gains(default_arm, stab)
        f = quantisation_floor(default_arm, p, stab, q12, 0.02)
        half = quantisation_floor(default_arm, p, stab, q12 / 2, 0.02)
        assert np.allclose(half, f / 2)
        floors.append(f)
    assert (floors[1] > floors[0]).all()


@pytest.mark.parametrize("rate", [2000.0])
def test_twelve_bit_counts_stay_below_the_noise_floor(default_arm, tmp_path, rate):
    """The generated core against the plant FMU, the matrix's static scenario (UDE, payload
    on) with 12-bit encoders: the residual the counts make on each joint stays below the
    derived floor — and passes the old floor (0.35 τ_max), which made the false collision of
    the fault matrix's `quantisation` cell at 2 kHz."""
    from tvude.host.run.collision_calibration import bench_calibration
    from tvude.host.sim.bench import Settings, prepare, run_setup
    from tvude.host.sim.cosim import Setpoints, simulate
    from tvude.host.sim.plant_fmu import PlantFMU

    q12 = 2 * math.pi / 4096
    bench = prepare(default_arm, ["static"], ["ude"], Settings(rate=rate), tmp_path)
    sp, settle, events, pp = run_setup(bench, "static")
    K = settle + int(1.2 * rate)
    sp = Setpoints(sp.t[:K], sp.q[:K], sp.qd[:K], sp.qdd[:K])
    with PlantFMU(bench.fmu, dict(pp, encoder_resolution=q12), step=1 / rate) as plant:
        plant.set_input("payload_attached", True)
        run = simulate(bench.lib, plant, "ude", sp, bench.params_for("ude").vector, events)
    cal = bench_calibration(bench, "ude", CollisionSettings().lowpass, q12)
    det = CollisionDetector(default_arm.tau_max)
    worst = np.zeros(default_arm.n)
    for i, row in enumerate(run.signals["d_hat"]):
        det.update(row, 1 / rate)
        if i >= settle:
            worst = np.maximum(worst, det.residual)
    print("residual", np.round(worst, 2), "floor", np.round(cal.noise_floor, 2))
    assert (worst <= cal.noise_floor).all()
    assert (worst > 0.35 * np.asarray(default_arm.tau_max)).any()
