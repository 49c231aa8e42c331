"""The real firmware in the real rig: `tvude experiment free|transient --via sil` with the unix
MicroPython that `tvude firmware build --board unix` makes (the C core, the application and the
generated bus codec frozen in), against the direct co-simulation of the same controller, gains,
plant and delay.

Margin: per joint, RMS error within 2 % (+ 2 µrad), torque RMS within 2 % (+ 5 mN·m), the
transient's recovery within 2 control periods (counted in whole periods, or neither back in the
band), each plus the direct co-simulation's own spread: how far its metric moves when the plan
is moved by half the bus's position quantum either way. What differs is only the DBC's
quantisation on the rig's bus (position 1 µrad, velocity 0.5 mrad/s, torque 1 mN·m); measured:
≤ 0.5 % on the RMS errors (free, TvUDE: 0.288/0.312/1.282 mrad on joints 2/3/5 against
0.289/0.311/1.278). Why the spread: under stiction the transient is not continuous in its
inputs — a joint that comes to rest sticks where it happens to stop, and its holding torque
follows (the wrist: a plan moved by 1e-9 rad, far below any encoder, flips the torque RMS by
3 %, measured with the same constant added to the plan on both sides). The rig cannot be held
closer to the co-simulation than the co-simulation is to itself under a change of the size the
rig's quantisation makes; where the run is continuous the spread is ≈ 0 and the margin is the
stated one.
UDE: the firmware is built with TvUDE's gains (κ = κ_min); `run_sil` sets UDE's κ = κ_max
(the co-simulation's fair comparison, `Bench.params_for`) through PARAM_SET before arming, so
the rig's UDE is compared with the co-simulation's default UDE.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import tvude.host.sim.bench as ex
from fw_fixtures import robot_and_params
from fw_names import Reason, State
from tvude.codegen.bus import bus_definition
from tvude.host.report.metrics import metrics
from tvude.host.rig.firmware_rig import run_sil
from tvude.host.sim.bench import Settings, prepare, run_one
from tvude.host.study.experiments import run_experiment

SCENARIOS = ("free", "transient")
CONTROLLERS = ("tvude", "pd")


@pytest.fixture(scope="module")
def both(fw_cmd, tmp_path_factory):
    """The whole experiments (default settings) direct and through the rig, as `tvude
    experiment SCENARIO --controller tvude,pd [--via sil --firmware ...]` runs them."""
    robot, _ = robot_and_params()
    work = tmp_path_factory.mktemp("sil")
    ref = run_experiment(robot, SCENARIOS, CONTROLLERS, Settings(), work / "cosim")
    sil = run_experiment(robot, SCENARIOS, CONTROLLERS, Settings(), work / "sil",
                         runner=functools.partial(run_sil, firmware_cmd=fw_cmd))
    half_quantum = bus_definition(robot, Settings().rate).scales["q_scale"] / 2
    moved = [metrics(_moved_plan(robot, work / f"moved{i}", sign * half_quantum))
             for i, sign in enumerate((1.0, -1.0))]
    return ref, sil, _spread(metrics(ref), moved)


def _moved_plan(robot, work, offset: float):
    """The direct co-simulation with every planned position moved by `offset` rad."""
    planned = ex.plan_setpoints

    def moved(*args, **kwargs):
        sp, messages = planned(*args, **kwargs)
        return ex.Setpoints(sp.t, sp.q + offset, sp.qd, sp.qdd), messages

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ex, "plan_setpoints", moved)
        return run_experiment(robot, SCENARIOS, CONTROLLERS, Settings(), work)


def _spread(ref: dict, moved: list[dict]) -> dict:
    """Per scenario, controller, joint and metric: the largest |moved − ref| (recovery in
    whole periods; 0 where a run is not back in the band)."""
    out = {}
    for sc in SCENARIOS:
        for c in CONTROLLERS:
            for j, a in ref["scenarios"][sc][c]["joints"].items():
                bs = [m["scenarios"][sc][c]["joints"][j] for m in moved]
                d = {k: max(abs(b[k] - a[k]) for b in bs) for k in ("rms_e", "tau_rms")}
                rec = [_periods(b["recovery_s"]) for b in bs] + [_periods(a["recovery_s"])]
                d["recovery"] = 0 if None in rec else max(rec) - min(rec)
                out[sc, c, j] = d
    return out


def _periods(t: float | None) -> int | None:
    return None if t is None else round(t * Settings().rate)


def test_the_firmware_has_the_gains_the_cosimulation_runs(tmp_path):
    """The premise of the comparison: `tvude firmware build` bakes in the gains that
    `tvude experiment` runs TvUDE and PD+FF with (same config, rate, delay)."""
    robot, baked = robot_and_params()
    bench = prepare(robot, ["free"], list(CONTROLLERS), Settings(), tmp_path)
    for c in CONTROLLERS:
        np.testing.assert_array_equal(bench.params_for(c).vector, baked.vector)


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_sil_with_the_real_firmware_tracks_the_cosimulation(both, scenario, controller):
    ref, sil = (metrics(e)["scenarios"][scenario][controller] for e in both[:2])
    run = both[1].runs[scenario][controller]
    assert run.meta["via"] == "sil"
    assert np.all(run.meta["fw_state"][-len(run.t):] == State.TRACKING)   # every recorded cycle
    for j, a in ref["joints"].items():
        b, spread = sil["joints"][j], both[2][scenario, controller, j]
        assert abs(b["rms_e"] - a["rms_e"]) <= 0.02 * a["rms_e"] + 2e-6 + spread["rms_e"], \
            (j, a, b, spread)
        assert abs(b["tau_rms"] - a["tau_rms"]) <= \
            0.02 * a["tau_rms"] + 5e-3 + spread["tau_rms"], (j, a, b, spread)
        if scenario == "transient":   # None: not back in the band by the end (PD+FF)
            ra, rb = _periods(a["recovery_s"]), _periods(b["recovery_s"])
            assert (ra is None) == (rb is None) and \
                (ra is None or abs(rb - ra) <= 2 + spread["recovery"]), (j, a, b, spread)
    assert sil["faults"] == ref["faults"] == 0
    # the drives applied the firmware's torques, quantised by the DBC (1 mN·m); the telemetry
    # (ARM_JOINT_STATE.tau) carries them as float32: half an ulp of |τ| besides
    tau_fw, tau_drive = run.signals["tau"], run.signals["tau_drive"]
    assert np.all(np.abs(tau_drive - tau_fw) <= 0.0005 + 1e-9 + np.abs(tau_fw) * 2.0**-24)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_firmware_loop_allocated_nothing(both, scenario):
    """Each run's firmware exit line (BYE at the end of the run): the C core, the heap locked
    around every tick and cycle for the whole run (an allocation there is a MemoryError and
    R_ALLOC), and gc.mem_alloc() unchanged from the first link datagram to the end."""
    for c in CONTROLLERS:
        s = both[1].runs[scenario][c].meta["firmware"]
        assert s is not None, "the firmware printed no summary line"
        assert s["native"] == "1" and s["heap_locked"] == "1", s
        assert s["allocated"] == "0", s
        assert int(s["reason"], 16) & Reason.R_ALLOC == 0, s
        assert s["malformed_frames"] == s["unknown_frames"] == s["bad_link"] == "0", s


def test_ude_in_the_firmware_runs_at_kappa_max_set_over_the_param_protocol(fw_cmd, tmp_path):
    """UDE through the rig equals the co-simulation's UDE at κ = κ_max (set by PARAM_SET in
    the first cycle), not UDE at the firmware's built κ (κ_min)."""
    robot, _ = robot_and_params()
    bench = prepare(robot, ["free"], ["ude"], Settings(duration=1.5, settle=0.5,
                                                       move_time=1.0), tmp_path)
    sil = run_sil(bench, "free", "ude", fw_cmd)
    fair = run_one(bench, "free", "ude")
    built = run_one(bench, "free", "ude", params=bench.params)
    assert not np.array_equal(bench.params["kappa"], bench.params_for("ude")["kappa"])

    def rms(run):
        return np.sqrt(np.mean((run.signals["q"] - run.signals["q_des"]) ** 2, axis=0))

    assert np.all(np.abs(rms(sil) - rms(fair)) <= 0.02 * rms(fair) + 2e-6), (rms(sil), rms(fair))
    assert np.any(np.abs(rms(sil) - rms(built)) > 0.1 * rms(built))
    # the gain the firmware reports (ARM_ESTIMATE.kappa, float32) is κ_max
    np.testing.assert_allclose(sil.signals["kappa"], fair.signals["kappa"], rtol=2.0**-23)
    assert sil.meta["firmware"]["allocated"] == "0"


def test_the_real_firmware_in_lockstep_is_deterministic(fw_cmd, tmp_path):
    """Two runs, two firmware processes: the same bus trace and the same signals, bit for bit
    (nothing depends on the machine's timing)."""
    robot, _ = robot_and_params()
    bench = prepare(robot, ["transient"], ["tvude"], Settings(duration=0.6, settle=0.3,
                                                             release_at=0.2), tmp_path)
    a, b = (run_sil(bench, "transient", "tvude", fw_cmd) for _ in range(2))
    assert a.meta["bus_trace_sha256"] == b.meta["bus_trace_sha256"]
    assert a.meta["frames"] == b.meta["frames"] > 0
    for name, x in a.signals.items():
        np.testing.assert_array_equal(x, b.signals[name], err_msg=name)
