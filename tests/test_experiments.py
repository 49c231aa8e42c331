"""The paper's claims, checked on the default arm in co-simulation at 250, 500, 1000 and
2000 Hz with 0, 1 and 2 steps of measurement delay, every gain derived for the rate and delay
(codegen/gains.py), and on UR5 and Panda (free motion and payload); margins stated inline.

Two comparisons of UDE with TvUDE: the fair one (the default: UDE at the best safe constant
gain, TvUDE's cap κ_max) and the paper's (UDE at TvUDE's κ_min)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from tvude.host.report.metrics import metrics, tau_chatter
from tvude.host.sim.bench import Settings, prepare, run_one
from tvude.host.study.experiments import run_experiment
from tvude.host.study.seeds import chatter_over_seeds as paired_chatter

PAPER = (1, 2, 4)  # the paper's joints 2, 3, 5 (0-based)
RATES = (250, 500, 1000, 2000)
DELAYS = (0, 1, 2)
CONFIGS = [(r, d) for r in RATES for d in DELAYS]
SCENARIOS = ["free", "static", "transient"]


@pytest.fixture(scope="module")
def benches():
    """(rate, delay) → the bench (core, FMU, gains, plans) `matrix` ran on."""
    return {}


@pytest.fixture(scope="module")
def matrix(default_arm, tmp_path_factory, benches):
    """(rate, delay) → (experiment, metrics), the fair comparison; one core and FMU build."""
    work = tmp_path_factory.mktemp("exp")
    out = {}
    for rate, delay in CONFIGS:
        def runner(bench, scenario, controller, progress=None, config=(rate, delay)):
            benches[config] = bench
            return run_one(bench, scenario, controller, progress=progress)

        exp = run_experiment(default_arm, SCENARIOS, ["pd", "ude", "tvude"],
                             Settings(rate=rate, delay_steps=delay), work, runner=runner)
        out[(rate, delay)] = (exp, metrics(exp))
    return out


@pytest.fixture(scope="module")
def paper_matrix(default_arm, tmp_path_factory):
    """Free motion and the transient with UDE at κ_min, as the paper compares them."""
    work = tmp_path_factory.mktemp("exp_paper")
    return {(rate, delay): metrics(run_experiment(
        default_arm, ["free", "transient"], ["ude", "tvude"],
        Settings(rate=rate, delay_steps=delay, ude_gain="kappa"), work))
        for rate, delay in CONFIGS}


def j(m, scenario, controller, joint, key):
    return m["scenarios"][scenario][controller]["joints"][joint][key]


def _names(robot, idx=PAPER):
    return [robot.joint_names[i] for i in idx]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c[0]}Hz-delay{c[1]}")
def test_estimation_beats_pd_ff(matrix, default_arm, config):
    """UDE and TvUDE: at least 2x smaller RMS error than PD+FF on joints 2, 3, 5, in free
    motion and with the static payload."""
    m = matrix[config][1]
    for scenario in ("free", "static"):
        for c in ("ude", "tvude"):
            for joint in _names(default_arm):
                assert j(m, scenario, c, joint, "rms_e") < \
                    0.5 * j(m, scenario, "pd", joint, "rms_e"), (scenario, c, joint)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c[0]}Hz-delay{c[1]}")
def test_no_controller_chatters(matrix, default_arm, config):
    """RMS of |τ[k] − τ[k−1]| below 5 % of τ_max on every joint, scenario and controller."""
    m = matrix[config][1]
    for scenario, runs in m["scenarios"].items():
        for c, r in runs.items():
            for i, joint in enumerate(default_arm.joint_names):
                assert r["joints"][joint]["tau_chatter"] < 0.05 * default_arm.tau_max[i], \
                    (scenario, c, joint)


def test_chatter_metric_is_the_rms_of_the_torque_step():
    tau = np.array([[0.0, 1.0], [3.0, 1.0], [-1.0, 1.0]])
    assert np.allclose(tau_chatter(tau), [np.sqrt((9 + 16) / 2), 0.0])


def _transient_wins(m, robot) -> list[str]:
    """The paper's joints where TvUDE has both the lower peak and the faster recovery (a run
    that recovers against one that never does counts as faster)."""
    won = []
    for joint in _names(robot):
        peak = j(m, "transient", "tvude", joint, "peak_e") < \
            j(m, "transient", "ude", joint, "peak_e")
        rt, ru = (j(m, "transient", c, joint, "recovery_s") for c in ("tvude", "ude"))
        faster = rt is not None and (ru is None or rt < ru)
        if peak and faster:
            won.append(joint)
    return won


# Measured: at 250 and 500 Hz with a delay the derived gains are low enough that neither
# estimator settles into the 1 mrad band within the 2.5 s run on joint 5, and TvUDE wins on
# the elbow only (docs/study.md, section 3). Strict: a change that fixes it must say so.
LIMITED = {(250, 1), (250, 2), (500, 1), (500, 2)}


@pytest.mark.parametrize("config", [
    pytest.param(c, marks=pytest.mark.xfail(strict=True, reason="documented limit at "
                                            f"{c[0]} Hz with {c[1]} steps of delay"))
    if c in LIMITED else c for c in CONFIGS], ids=lambda c: f"{c[0]}Hz-delay{c[1]}")
def test_tvude_recovers_faster_than_the_papers_ude(paper_matrix, default_arm, config):
    """Payload released at 0.8 s, UDE at TvUDE's κ_min (the paper's comparison): TvUDE has the
    lower peak and the faster recovery into 1 mrad on at least two of joints 2, 3, 5, and its
    gain rises above κ_min there."""
    m = paper_matrix[config]
    won = _transient_wins(m, default_arm)
    assert len(won) >= 2, won
    kmin = np.asarray(m["scenarios"]["transient"]["ude"]["kappa_peak"])
    kpeak = np.asarray(m["scenarios"]["transient"]["tvude"]["kappa_peak"])
    for joint in won:
        i = default_arm.joint_names.index(joint)
        assert kpeak[i] > 1.5 * kmin[i], joint


@pytest.fixture(scope="module")
def chatter_over_seeds(matrix, benches):
    """(rate, delay) → TvUDE's and UDE-at-κ_max's free-motion chatter summed over joints 2,
    3, 5, paired over host/seeds.CHATTER_SEEDS (the matrix's bench and plan, only the noise
    seed changes; ≈ 40 s of CPU for the 12 settings)."""
    done = {}

    def over_seeds(config):
        if config not in done:
            done[config] = paired_chatter(benches[config], PAPER)
        return done[config]
    return over_seeds


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c[0]}Hz-delay{c[1]}")
def test_adaptation_lies_between_the_constant_gains(matrix, paper_matrix, chatter_over_seeds,
                                                   default_arm, config):
    """What adaptation buys, measured: in free motion TvUDE tracks better than UDE at its
    κ_min (the paper's UDE), with less torque chatter than UDE at its cap κ_max (the best safe
    constant gain) over joints 2, 3 and 5 together. The chatter over 100 noise seeds, by
    host/study/seeds.py's rule (the mean paired difference below zero by 2 standard errors): at
    250 Hz with a delay the difference is about 1 %, its spread from seed to seed 2 %, and
    one seed's sign decides nothing (docs/study.md, section 3)."""
    fair, paper = matrix[config][1], paper_matrix[config]
    for joint in _names(default_arm):
        assert j(fair, "free", "tvude", joint, "rms_e") < \
            j(paper, "free", "ude", joint, "rms_e"), joint
    seeded = chatter_over_seeds(config)
    assert seeded.seeds[0] == Settings().seed  # the matrix's own run is the first pair
    assert seeded.a[0] == sum(j(fair, "free", "tvude", n, "tau_chatter")
                              for n in _names(default_arm))
    assert seeded.holds, seeded.summary()


def test_payload_hurts_pd_ff_not_the_estimators(matrix, default_arm):
    """At 1 kHz with a step of delay: PD+FF's RMS error grows under the payload (by half at
    least); the estimators' grows by less than a fifth of PD+FF's growth."""
    m = matrix[(1000, 1)][1]
    for joint in _names(default_arm):
        pd_growth = j(m, "static", "pd", joint, "rms_e") - j(m, "free", "pd", joint, "rms_e")
        assert pd_growth > 0.5 * j(m, "free", "pd", joint, "rms_e"), joint
        for c in ("ude", "tvude"):
            growth = j(m, "static", c, joint, "rms_e") - j(m, "free", c, joint, "rms_e")
            assert growth < 0.2 * pd_growth, (c, joint)


@pytest.mark.parametrize("config", [(250, 0), (1000, 1), (2000, 2)],
                         ids=lambda c: f"{c[0]}Hz-delay{c[1]}")
def test_estimate_tracks_the_true_disturbance(matrix, default_arm, config):
    """RMS of d̂ − d below a third of RMS of d on joints 2, 3, 5."""
    m = matrix[config][1]
    for scenario in ("free", "static"):
        for c in ("ude", "tvude"):
            for joint in _names(default_arm):
                assert j(m, scenario, c, joint, "d_err_rms") < \
                    j(m, scenario, c, joint, "d_rms") / 3, (scenario, c, joint)


def test_transient_posture_loads_every_paper_joint_beyond_breakaway(default_arm):
    """The release changes the gravity load on joints 2, 3 and 5 by more than the true arm's
    breakaway friction there, so none of them is held by stiction (issue: joint 5 was)."""
    from tvude.fmu.plant import default_plant_values
    from tvude.host.sim.bench import experiment_defaults

    s = experiment_defaults(default_arm, Settings())
    q = np.asarray(s.q_transient)
    loaded = default_arm.with_payload(1.0, com=(0.0, 0.0, 0.05))
    dg = np.abs(np.asarray(loaded.g(q)).ravel() - np.asarray(default_arm.g(q)).ravel())
    v = default_plant_values(default_arm)
    breakaway = v["coulomb"] + v["stribeck"]
    for i in PAPER:
        assert dg[i] > breakaway[i], default_arm.joint_names[i]


@pytest.mark.parametrize("delay", DELAYS)
def test_measurement_is_delay_steps_late(default_arm, tmp_path_factory, delay):
    """The controller sees the arm `delay` samples late: the measured position matches the true
    one shifted by that many samples (to the encoder's quantum and noise), and no other."""
    exp = run_experiment(default_arm, ["free"], ["tvude"],
                         Settings(delay_steps=delay, duration=3.0, move_time=1.0),
                         tmp_path_factory.mktemp("delay"))
    run = exp.runs["free"]["tvude"]
    q, q_meas = run.signals["q"][:, 1], run.signals["q_meas"][:, 1]
    err = {lag: np.abs(q_meas[5:] - q[5 - lag:len(q) - lag]).max() for lag in range(4)}
    assert min(err, key=err.get) == delay
    assert err[delay] < 2e-5  # quantum 1.2e-5 rad plus noise 2e-6 rad


def test_the_transient_moves_joint_5(matrix, default_arm):
    m = matrix[(1000, 1)][1]
    assert j(m, "transient", "tvude", "wrist_pitch", "peak_e") > 1e-4


@pytest.fixture(scope="module", params=["ur5", "panda"])
def other_arm(request, tmp_path_factory):
    robot = request.getfixturevalue(request.param)
    exp = run_experiment(robot, ["free", "static"], ["pd", "ude", "tvude"], Settings(),
                         tmp_path_factory.mktemp(request.param))
    return robot, exp


def test_other_arms_estimation_beats_pd_ff(other_arm):
    """An arm with no drive config (example-robot-data's UR5 and Panda): gains derived, friction
    assumed (and stated); on the paper's joints 2, 3, 5 both estimators beat PD+FF by 2x, and
    no controller chatters."""
    from tvude.fmu.plant import default_plant_values

    robot, exp = other_arm
    m = metrics(exp)
    assert np.all(default_plant_values(robot)["coulomb"] > 0)  # from the URDF, or assumed
    assert any("armature" in note for note in exp.assumed)
    for scenario in ("free", "static"):
        for c in ("ude", "tvude"):
            for joint in _names(robot):
                assert j(m, scenario, c, joint, "rms_e") < \
                    0.5 * j(m, scenario, "pd", joint, "rms_e"), (scenario, c, joint)
        for c, r in m["scenarios"][scenario].items():
            for i, joint in enumerate(robot.joint_names):
                assert r["joints"][joint]["tau_chatter"] < 0.05 * robot.tau_max[i], (c, joint)


def test_rate_change_just_works_and_keeps_the_bound(tmp_path):
    """`--rate 500` with the default config: the gains are derived for 500 Hz, not kept from
    1 kHz (they would be unsafe there), and the run completes."""
    proc = _tvude("experiment", "free", "--rate", "500", "--controller", "tvude",
                  "--duration", "3.2", "--out", str(tmp_path / "o"), "--json",
                  str(tmp_path / "m.json"))
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["settings"]["rate_hz"] == 500.0
    assert m["settings"]["gains"]["tvude"]["T"] == pytest.approx(2e-3)


def test_theorem_1_bound_along_a_run(default_arm, tmp_path):
    """|d − d̂| ≤ sqrt(|d(0) − d̂(0)|² e^{−t/k} + k² d0²), d0 = sup|ḋ| (from the run), on a
    free move with friction and sensor noise off, so that ḋ is bounded as the theorem asks."""
    s = Settings(settle=0.0)
    plant = {"friction": False, "noise_q": 0.0, "noise_qd": 0.0, "encoder_resolution": 0.0}
    bench = prepare(default_arm, ["free"], ["ude"], s, tmp_path, plant_table=plant)
    run = run_one(bench, "free", "ude")
    k = float(bench.params["k"][0])
    d, d_hat, t = run.signals["d"], run.signals["d_hat"], run.t
    d0 = np.abs(np.diff(d, axis=0)).max(axis=0) / (t[1] - t[0])
    err = np.linalg.norm(d - d_hat, axis=1)
    bound = np.sqrt(np.linalg.norm(d[0] - d_hat[0]) ** 2 * np.exp(-t / k)
                    + k ** 2 * np.sum(d0 ** 2))
    assert np.all(err <= bound)
    assert err.max() > 0.01 * bound.min()  # the estimate is not trivially exact


def test_same_run_twice_is_identical(matrix, default_arm, tmp_path):
    again = run_experiment(default_arm, ["free"], ["tvude"], Settings(), tmp_path)
    a, b = again.runs["free"]["tvude"].signals, matrix[(1000, 1)][0].runs["free"]["tvude"].signals
    for key in ("q", "q_meas", "tau", "d_hat", "kappa"):
        assert np.array_equal(a[key], b[key]), key


def test_metrics_json_schema(matrix, default_arm):
    m = matrix[(1000, 1)][1]
    assert set(m["scenarios"]) == {"free", "static", "transient"}
    for sc, runs in m["scenarios"].items():
        assert set(runs) == {"pd", "ude", "tvude"}
        for r in runs.values():
            assert list(r["joints"]) == default_arm.joint_names
            assert len(r["kappa_peak"]) == default_arm.n
            for v in r["joints"].values():
                assert set(v) == {"rms_e", "peak_e", "ss_e", "recovery_s", "tau_rms",
                                  "tau_chatter", "d_err_rms", "d_rms"}
                if sc != "transient":
                    assert v["recovery_s"] is None
    st = m["settings"]
    assert st["rate_hz"] == 1000.0 and st["delay_steps"] == 1
    assert st["tau_max"] == dict(zip(default_arm.joint_names, default_arm.tau_max.tolist(),
                                     strict=True))
    assert st["gains"]["ude"]["kappa"] == st["gains"]["tvude"]["kappa_max"]  # the fair gain
    json.dumps(m)


def _tvude(*args):
    return subprocess.run([sys.executable, "-m", "tvude.host.cli", *args], capture_output=True,
                          text=True)


def test_experiment_command_writes_figures_tables_metrics(tmp_path):
    out = tmp_path / "out"
    proc = _tvude("experiment", "free", "--controller", "pd,tvude", "--duration", "3.5",
                  "--out", str(out), "--json", str(tmp_path / "m.json"))
    assert proc.returncode == 0, proc.stderr
    for name in ("fig3a_ik.png", "fig3b_free.png", "metrics.md", "metrics.json",
                 "signals.csv", "signals.parquet"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "fig3b_free.png").read_bytes()[:4] == b"\x89PNG"
    m = json.loads((tmp_path / "m.json").read_text())
    assert set(m["scenarios"]["free"]) == {"pd", "tvude"}
    import pyarrow.parquet as pq

    table = pq.read_table(out / "signals.parquet")
    assert {"time", "joint", "q", "q_des", "e", "S", "tau", "d_hat", "d_true",
            "kappa"} <= set(table.column_names)
    assert table.num_rows == 2 * 3500 * 6
    assert "| tvude |" in proc.stdout and "figures:" in proc.stdout


@pytest.mark.parametrize("args, expected", [
    (["all", "--controller", "pid"], "unknown controller 'pid'"),
    (["static", "--payload", "-1"], "payload -1 kg must not be negative"),
    (["transient", "--release-at", "3"], "release time 3 s must be inside"),
    (["free", "--rate", "-5"], "rate -5"),
    (["free", "--delay-steps", "-1"], "--delay-steps"),
    (["free", "--margin", "2"], "--margin"),
    (["free", "--margin", "nan"], "--margin"),
    (["sideways"], "invalid choice: 'sideways'"),
])
def test_experiment_bad_input(tmp_path, args, expected):
    proc = _tvude("experiment", *args, "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert expected in lines[-1] and "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / "build" / "plant.fmu").exists()  # nothing was simulated
