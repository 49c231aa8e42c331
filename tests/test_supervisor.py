"""host/run/supervisor.py: the watches, pure logic; the collision detector over the co-simulation
(the experiments' normal runs: no alarm; a tip wrench impulse from the FMU's input: an alarm
within DETECT_BOUND)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from tvude.codegen.errors import ModelError
from tvude.host.run.collision_calibration import bench_calibration
from tvude.host.run.supervisor import (
    COMPLIANT,
    FW_HOLD,
    FW_TRACKING,
    HELD,
    LOST,
    RUNNING,
    STOPPING,
    CollisionDetector,
    CollisionSettings,
    Limits,
    Supervisor,
    SupervisorConfig,
    detect_collisions,
    stop_ramp,
    supervisor_config,
)

DETECT_BOUND = 0.025   # s from the impulse's onset to the alarm
IMPULSE = (40.0, 0.05)  # N down at the tip, s: a light bump (≈ 4 kg pressed for 50 ms)


@dataclass
class Sample:   # the fields of host/wire/link.py's ArmState the supervisor reads
    cycle: int
    time: float
    state: int
    reason: int
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    e: np.ndarray
    d_hat: np.ndarray
    drive_faults: list


def _sample(k, n=6, state=FW_TRACKING, **kw):
    z = np.zeros(n)
    values = {"q": z, "qd": z, "tau": z, "e": z, "d_hat": z, "drive_faults": [0] * n}
    values.update(kw)
    return Sample(k, k * 1e-3, state, 0, **values)


@pytest.fixture
def sup(default_arm):
    s = Supervisor(Limits.of(default_arm), SupervisorConfig(), rate=1000.0)
    s.go(RUNNING, "test", 0.0)
    return s


def test_position_trips_before_the_limit_and_the_stop_ends_short_of_it(default_arm, sup):
    """A joint driving at 1 rad/s towards its upper limit: the watch trips as soon as the
    latency plus the braking distance (v·t_l + v²/2a) would pass the limit less the margin,
    and the stop that follows (the latency at v, then stop_ramp) ends inside the margin."""
    j, v = 1, 1.0
    hi = default_arm.q_max[j] - sup.cfg.q_margin
    q = np.zeros(6)
    trip, k = None, 0
    while trip is None:
        q[j] = 1.5 + v * k * 1e-3
        trip = sup.observe(_sample(k, q=q.copy(), qd=np.eye(6)[j] * v), k * 1e-3)
        k += 1
    assert trip.watch == "position" and trip.reaction == "stop" and sup.state == STOPPING
    assert "shoulder_pitch" in trip.cause and "upper" in trip.cause
    a = default_arm.qd_max[j] / sup.cfg.stop_time
    latency = sup.cfg.latency_cycles * 1e-3
    closed_form = q[j] + v * latency + v * v / (2 * a)   # where the stop decided now ends
    assert hi - v * 1e-3 - 1e-9 <= closed_form <= hi   # not earlier than a cycle before need
    pos, vel, acc = stop_ramp(q + v * latency * np.eye(6)[j], np.eye(6)[j] * v,
                              default_arm.qd_max / sup.cfg.stop_time, 1000.0)
    assert pos[-1, j] <= hi + 1e-9 and abs(vel[-1, j]) < 1e-12
    assert np.all(np.diff(pos[:, j]) >= -1e-12)   # braking, never reversing


def test_streamed_setpoints_count_as_the_future(default_arm, sup):
    """Measured at rest, but the host has streamed a setpoint running at the limit: trips."""
    q = np.zeros(6)
    sup.setpoint_sent(np.r_[0, default_arm.q_max[1] - 0.06, 0, 0, 0, 0], np.eye(6)[1] * 0.5)
    trip = sup.observe(_sample(0, q=q), 0.0)
    assert trip is not None and trip.watch == "position" and "streamed" in trip.cause


def test_velocity_torque_tracking_and_drive_watches(default_arm):
    lim = Limits.of(default_arm)
    cases = [
        ("velocity", dict(qd=np.eye(6)[3] * 0.96 * default_arm.qd_max[3]), 1),
        ("tracking", dict(e=np.eye(6)[2] * 0.051), 1),
        ("torque", dict(tau=np.eye(6)[4] * 0.99 * default_arm.tau_max[4]), 50),
        ("drive", dict(drive_faults=[0, 0, 4, 0, 0, 0]), 1),
    ]
    for watch, kw, cycles in cases:
        sup = Supervisor(lim)
        sup.go(RUNNING, "test", 0.0)
        trips = [sup.observe(_sample(k, **kw), k * 1e-3) for k in range(cycles)]
        assert all(t is None for t in trips[:-1]), watch
        assert trips[-1] is not None and trips[-1].watch == watch, (watch, trips[-1])
        assert sup.state == (STOPPING if watch == "velocity" else HELD)
        assert sup.transitions[-1].cause.startswith(f"{watch}: ")
    # a torque peak shorter than torque_cycles is not a trip
    sup = Supervisor(lim)
    sup.go(RUNNING, "test", 0.0)
    peak = dict(tau=np.eye(6)[4] * 0.99 * default_arm.tau_max[4])
    for k in range(49):
        assert sup.observe(_sample(k, **peak), 0.0) is None
    assert sup.observe(_sample(49), 0.0) is None


def test_firmware_hold_and_link_loss(default_arm):
    sup = Supervisor(Limits.of(default_arm))
    sup.go(RUNNING, "test", 0.0)
    s = _sample(0, state=FW_HOLD)
    s.reason = 128
    trip = sup.observe(s, 0.0)
    assert trip.watch == "firmware" and "HOLD" in trip.cause and "HOST_LOST" in trip.cause
    sup = Supervisor(Limits.of(default_arm), SupervisorConfig(firmware_timeout=3.0))
    sup.go(RUNNING, "test", 0.0)
    sup.observe(_sample(0), 10.0)
    assert sup.tick(12.9) is None
    trip = sup.tick(13.1)
    assert trip.watch == "link" and "firmware lost" in trip.cause and sup.state == LOST


def test_can_drive_status(default_arm, sup):
    assert sup.drive_frame(2, 0, 0.0) is None
    trip = sup.drive_frame(2, 0x04, 0.1)
    assert trip.watch == "drive" and "elbow_pitch" in trip.cause and "CAN" in trip.cause


def test_reactions_are_configurable(default_arm):
    cfg = supervisor_config({"e_max": 0.01, "reactions": {"tracking": "compliant"},
                             "collision": {"factor": 5}})
    assert cfg.e_max == 0.01 and cfg.collision.factor == 5.0
    sup = Supervisor(Limits.of(default_arm), cfg)
    sup.go(RUNNING, "test", 0.0)
    trip = sup.observe(_sample(0, e=np.eye(6)[0] * 0.02), 0.0)
    assert trip.reaction == "compliant" and sup.state == COMPLIANT
    for table, words in (({"reactions": {"tracking": "brake"}}, "choose stop, hold"),
                         ({"reactions": {"wind": "stop"}}, "unknown watch 'wind'"),
                         ({"e_max": -1}, "non-negative"), ({"emax": 1}, "unknown key 'emax'")):
        with pytest.raises(ModelError, match=words):
            supervisor_config(table)


def test_detector_threshold_adapts_and_has_a_floor():
    """σ follows the normal |residual|; the threshold is factor·σ above the floor; a jump
    beyond it is confirmed after `confirm` samples."""
    det = CollisionDetector([10.0])
    rng = np.random.default_rng(0)
    for _ in range(3000):   # a noisy d̂: the normal level rises, the floor still holds
        det.update(rng.normal(0, 0.05, 1), 1e-3)
    floor = CollisionSettings().floor_fraction * 10.0   # no calibration: a step gain of 1
    assert det.threshold[0] == pytest.approx(floor)
    det2 = CollisionDetector([10.0])
    for _ in range(3000):
        det2.update(rng.normal(0, 2.0, 1), 1e-3)
    assert det2.threshold[0] > floor   # a rough motion: the adaptive term above the floor
    alarms = [det.update([8.0], 1e-3) for _ in range(5)]
    assert alarms == [False, False, True, True, True]


def test_a_one_sample_spike_is_no_collision_and_confirm_samples_are():
    """The batch form (what `tvude run` calls): one sample over the threshold — a glitch in
    d̂ — is not an alarm; `confirm` samples running are, at the row that confirms them."""
    det = CollisionDetector([10.0])
    for _ in range(100):
        assert det.update_batch(np.zeros((10, 1)), 1e-3) == -1
    spike = np.zeros((20, 1))
    spike[5] = 8.0
    assert det.update_batch(spike, 1e-3) == -1
    for _ in range(50):
        det.update_batch(np.zeros((10, 1)), 1e-3)
    push = np.zeros((20, 1))
    push[5:] = 8.0
    assert det.update_batch(push, 1e-3) == 5 + det.confirm_samples(1e-3) - 1


def test_a_collision_does_not_raise_its_own_bar():
    """σ learns only from quiet samples, clipped at the threshold: after a long push the
    threshold is what the normal motion set, so a second push is caught like the first."""
    rng = np.random.default_rng(1)
    det = CollisionDetector([10.0])
    for _ in range(300):   # a rough motion: the adaptive term above the floor
        det.update_batch(rng.normal(0, 1.0, (10, 1)), 1e-3)
    before = det.threshold[0]
    assert before > CollisionSettings().floor_fraction * 10.0   # above the floor
    for _ in range(20):    # a 200 ms push far above it
        det.update_batch(rng.normal(0, 1.0, (10, 1)) + 30.0, 1e-3)
    for _ in range(30):
        det.update_batch(rng.normal(0, 1.0, (10, 1)), 1e-3)
    assert det.threshold[0] < 1.3 * before
    push = rng.normal(0, 1.0, (40, 1))
    push[10:] += 30.0
    assert 0 <= det.update_batch(push, 1e-3) <= 10 + det.s.confirm


# -- the co-simulation -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bench(default_arm, tmp_path_factory):
    from tvude.host.sim.bench import Settings, prepare

    return prepare(default_arm, ["free", "static", "transient"], ["tvude", "ude", "pd"],
                   Settings(), tmp_path_factory.mktemp("bench"))


def test_no_false_alarm_over_the_experiments(bench, default_arm):
    """The nine normal runs (free, static, transient × TvUDE, UDE, PD+FF): no alarm. The
    payload's release in the transient is the largest normal jump of d̂; the margin to the
    threshold is reported."""
    from tvude.host.sim.bench import run_one

    worst = 0.0
    for sc in ("free", "static", "transient"):
        for c in ("tvude", "ude", "pd"):
            run = run_one(bench, sc, c)
            d_hat = run.signals["d_hat"]
            cal = bench_calibration(bench, c, CollisionSettings().lowpass)
            assert detect_collisions(d_hat, 1e-3, default_arm.tau_max,
                                     calibration=cal) == [], (sc, c)
            det = CollisionDetector(default_arm.tau_max, calibration=cal)
            for row in d_hat:
                det.update(row, 1e-3)
                worst = max(worst, float((det.residual / det.threshold).max()))
    print(f"false alarms: 0 over 9 runs; largest residual / threshold {worst:.2f}")
    assert worst > 0.3   # the detector saw the normal motion's d̂ (PD+FF's d̂ is zero)


@pytest.mark.parametrize("controller", ["tvude", "ude"])
def test_tip_impulse_is_detected_in_time(bench, default_arm, controller):
    """The FMU's wrench input: 40 N down at the tip for 50 ms, halfway through the line."""
    from tvude.host.sim.bench import drop_settle, run_setup
    from tvude.host.sim.cosim import Event, simulate
    from tvude.host.sim.plant_fmu import PlantFMU

    s = bench.settings
    sp, settle, events, plant_params = run_setup(bench, "free")
    force, width = IMPULSE
    onset = s.settle + 1.5
    events = events + [Event(onset, "wrench_fz", -force), Event(onset + width, "wrench_fz", 0.0)]
    with PlantFMU(bench.fmu, plant_params, step=1e-3) as plant:
        plant.set_input("payload_attached", False)
        run = simulate(bench.lib, plant, controller, sp, bench.params_for(controller).vector,
                       events)
    run = drop_settle(run, settle, s.settle)
    alarms = detect_collisions(run.signals["d_hat"], 1e-3, default_arm.tau_max,
                               calibration=bench_calibration(bench, controller,
                                                             CollisionSettings().lowpass))
    k0 = int(round(1.5e3))
    assert alarms and alarms[0] >= k0, alarms   # nothing before the impulse
    delay = (alarms[0] - k0) * 1e-3
    print(f"{controller}: {force:g} N × {width * 1e3:g} ms detected after {delay * 1e3:.0f} ms")
    assert delay <= DETECT_BOUND


def test_ewma_is_the_recursion():
    from tvude.host.run.supervisor import ewma

    rng = np.random.default_rng(3)
    x, y0, a = rng.normal(size=(25, 4)), rng.normal(size=4), 0.047
    y, out = y0.copy(), []
    for row in x:
        y = y + a * (row - y)
        out.append(y.copy())
    assert np.allclose(ewma(x, a, y0), out, atol=1e-14)
