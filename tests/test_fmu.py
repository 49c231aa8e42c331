"""The plant FMU: standard conformance, a second importer, physics, bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from tvude.codegen.model import load_robot
from tvude.fmu.package import build_fmu
from tvude.fmu.plant import plant_values, true_robot
from tvude.host.sim.plant_fmu import PlantError, PlantFMU

QUIET = {"friction": False, "noise_q": 0.0, "noise_qd": 0.0, "encoder_resolution": 0.0}
POSE = [0.3, 0.7, -0.9, 0.4, 0.6, -0.2]


@pytest.fixture(scope="session")
def plant_fmu(tmp_path_factory, default_arm):
    return build_fmu(default_arm, tmp_path_factory.mktemp("fmu") / "plant.fmu")


@pytest.fixture(scope="session")
def values(default_arm):
    return plant_values(default_arm)


def arr(x):
    return np.asarray(x, dtype=float).ravel()


def test_fmpy_validates_and_simulates(plant_fmu):
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(plant_fmu)) == []
    res = simulate_fmu(str(plant_fmu), stop_time=0.2, step_size=1e-3, output_interval=1e-3,
                       start_values={"q0[2]": 0.6, "friction": False},
                       output=["q[2]", "kinetic_energy"])
    assert len(res) == 201 and res["q[2]"][-1] > 0.6  # it falls under gravity


def test_deterministic_and_content_guid(tmp_path, default_arm, plant_fmu):
    again = build_fmu(default_arm, tmp_path / "again.fmu")
    assert again.read_bytes() == plant_fmu.read_bytes()
    from fmpy import read_model_description

    other = build_fmu(default_arm.with_payload(0.5), tmp_path / "other.fmu")
    assert read_model_description(str(other)).guid != \
        read_model_description(str(plant_fmu)).guid


def test_sources_build_elsewhere(tmp_path, plant_fmu):
    """fmpy rebuilds the binary from sources/ alone, and it runs the same."""
    import shutil

    from fmpy import extract
    from fmpy.build import build_platform_binary

    unzipped = tmp_path / "unzipped"
    extract(str(plant_fmu), str(unzipped))
    shutil.rmtree(unzipped / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipped, build_dir=tmp_path / "build")
    assert list((unzipped / "binaries").rglob("tvude_plant.so"))
    copy = Path(shutil.make_archive(str(tmp_path / "rebuilt"), "zip", unzipped))
    copy = copy.rename(copy.with_suffix(".fmu"))
    runs = []
    for path in (plant_fmu, copy):
        with PlantFMU(path, dict(QUIET, q0=POSE)) as p:
            for _ in range(100):
                p.step()
            runs.append(p.get("q"))
    assert np.allclose(runs[0], runs[1], rtol=0, atol=1e-12)


def test_container_importer_gives_the_same_outputs(tmp_path, plant_fmu):
    """fmu-manipulation-toolbox's FMU container (its own C importer) wraps the plant."""
    import shutil

    from fmpy import simulate_fmu
    from fmu_manipulation_toolbox.assembly import Assembly

    shutil.copyfile(plant_fmu, tmp_path / "plant.fmu")
    (tmp_path / "wrapped.csv").write_text("rule;from_fmu;from_port;to_fmu;to_port\n"
                                          "FMU;plant.fmu;;;\n")
    Assembly("wrapped.csv", fmu_directory=tmp_path, default_step_size=1e-3).make_fmu()
    t = np.arange(0, 0.301, 1e-3)
    signal = np.zeros(len(t), dtype=[("time", float), ("tau[2]", float), ("tau[3]", float)])
    signal["time"], signal["tau[2]"], signal["tau[3]"] = t, 2.0 * np.sin(20 * t), -1.5
    names = ["q[2]", "q[3]", "qd[2]", "q_meas[2]", "d[2]", "tip_z"]
    direct = simulate_fmu(str(plant_fmu), stop_time=0.3, step_size=1e-3, output_interval=1e-3,
                          input=signal, output=names)
    wrapped = simulate_fmu(str(tmp_path / "wrapped.fmu"), stop_time=0.3, step_size=1e-3,
                           output_interval=1e-3, input=signal, output=names)
    assert len(direct) == len(wrapped) > 250
    moved = 0.0
    for name in names:
        assert np.allclose(wrapped[name], direct[name], rtol=1e-12, atol=1e-12), name
        moved = max(moved, np.ptp(direct[name]))
    assert moved > 0.01


def test_instances_do_not_share_state(plant_fmu):
    solo = {}
    for q0 in (0.5, -0.8):
        with PlantFMU(plant_fmu, dict(QUIET, q0=[0, q0, 0, 0, 0, 0])) as p:
            for _ in range(200):
                p.step()
            solo[q0] = p.get("q")
    a = PlantFMU(plant_fmu, dict(QUIET, q0=[0, 0.5, 0, 0, 0, 0]), instance="a")
    b = PlantFMU(plant_fmu, dict(QUIET, q0=[0, -0.8, 0, 0, 0, 0]), instance="b")
    try:
        for _ in range(200):
            a.step()
            b.step()
        assert np.array_equal(a.get("q"), solo[0.5]) and np.array_equal(b.get("q"), solo[-0.8])
    finally:
        a.close()
        b.close()


def test_readouts_read_now_and_then_equal_those_read_every_step(plant_fmu):
    """The energies and the tip pose are evaluated only when read: read every 7th step, and
    after the payload is released, they are bit for bit those of an instance that reads them
    at every step (a stale or skipped evaluation would differ)."""
    fams = ("kinetic_energy", "potential_energy", "tip_x", "tip_z", "tip_R12", "tip_R33")
    params = dict(q0=POSE, qd0=[0.5, -0.4, 0.8, 1.0, -0.6, 0.3])
    with PlantFMU(plant_fmu, params, instance="every") as a, \
            PlantFMU(plant_fmu, params, instance="sparse") as b:
        def read(p):
            return np.concatenate([p.get(f) for f in fams])

        assert np.array_equal(read(a), read(b))
        for k in range(300):
            tau = 20 * np.sin(0.02 * k + np.arange(6))
            for p in (a, b):
                p.set_torque(tau)
                if k == 100:
                    p.set_input("payload_attached", False)
                p.step()
            every = read(a)
            if k % 7 == 0 or k == 100:
                assert np.array_equal(read(b), every), k
    assert every[0] > 0  # a moving arm: kinetic energy


def test_energy_is_conserved_without_friction(plant_fmu):
    with PlantFMU(plant_fmu, dict(QUIET, q0=POSE, qd0=[0.5, -0.4, 0.8, 1.0, -0.6, 0.3],
                                  payload_mass=0.0)) as p:
        E0 = p.get("kinetic_energy")[0] + p.get("potential_energy")[0]
        worst, swing = 0.0, 0.0
        q_start = p.get("q")
        for _ in range(2000):
            p.step()
            E = p.get("kinetic_energy")[0] + p.get("potential_energy")[0]
            worst = max(worst, abs(E - E0))
            swing = max(swing, np.abs(p.get("q") - q_start).max())
    assert swing > 0.5  # a real motion
    assert worst < 1e-6 * abs(E0)


def test_gravity_compensation_holds_the_arm(default_arm, values, plant_fmu):
    truth = true_robot(default_arm, values, payload=True)
    g = arr(truth.g(POSE))
    with PlantFMU(plant_fmu, dict(QUIET, q0=POSE)) as p:
        p.set_torque(g)
        for _ in range(2000):
            p.step()
        assert np.abs(p.get("q") - POSE).max() < 1e-9
        assert np.abs(p.get("tau_applied") - g).max() < 1e-12


def test_matches_independent_integration(default_arm, values, plant_fmu):
    """The FMU (CRBA + LDLᵀ, RK4) against scipy's DOP853 on ABA of the same true arm."""
    truth = true_robot(default_arm, values, payload=True)
    tau = np.array([0.5, -3.0, 1.0, 0.2, -0.3, 0.1])
    qd0 = np.array([0.2, 0.0, -0.3, 0.5, 0.0, 0.1])
    fd = truth.forward_dynamics

    def rhs(_t, x):
        return np.concatenate([x[6:], arr(fd(x[:6], x[6:], tau))])

    sol = solve_ivp(rhs, (0, 0.3), np.concatenate([POSE, qd0]), method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=[0.3])
    errors = []
    for h in (1e-3, 5e-4):
        with PlantFMU(plant_fmu, dict(QUIET, q0=POSE, qd0=qd0, internal_step=h)) as p:
            p.set_torque(tau)
            for _ in range(300):
                p.step()
            q, qd = p.get("q"), p.get("qd")
        errors.append(np.abs(np.concatenate([q, qd]) - sol.y[:, -1]).max())
    assert np.abs(q - POSE).max() > 0.2  # the arm falls and swings
    assert errors[0] < 1e-9
    assert 10 < errors[0] / errors[1] < 24  # fourth order: 16 (third: 8, fifth: 32)


def test_wrench_set_mid_run_matches_independent_integration(default_arm, values, plant_fmu):
    """A tip wrench switched on after 0.1 s (the FMU's terms of the state before are reused
    only while the inputs they depend on stay the same): against DOP853 on ABA with
    τ + J_sᵀ F_s. A stale first stage would be off by ~h/6 · M⁻¹ J_sᵀ F_s ≈ 1e-4."""
    truth = true_robot(default_arm, values, payload=True)
    tau = np.array([0.5, -3.0, 1.0, 0.2, -0.3, 0.1])
    force, moment = np.array([4.0, -2.0, 6.0]), np.array([0.3, 0.5, -0.8])
    qd0 = np.array([0.2, 0.0, -0.3, 0.5, 0.0, 0.1])
    fd, fk, jac = truth.forward_dynamics, truth.fk, truth.jacobian

    def rhs(_t, x, on):
        q = x[:6]
        ext = np.zeros(6)
        if on:
            p_tip = arr(np.asarray(fk(q))[:3, 3])
            ext = np.asarray(jac(q)).T @ np.concatenate([moment + np.cross(p_tip, force), force])
        return np.concatenate([x[6:], arr(fd(q, x[6:], tau + ext))])

    x = np.concatenate([POSE, qd0])
    for span, on in (((0, 0.1), False), ((0.1, 0.3), True)):
        x = solve_ivp(rhs, span, x, args=(on,), method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    with PlantFMU(plant_fmu, dict(QUIET, q0=POSE, qd0=qd0)) as p:
        p.set_torque(tau)
        for k in range(300):
            if k == 100:
                for axis, v in zip(("fx", "fy", "fz", "mx", "my", "mz"),
                                   np.concatenate([force, moment]), strict=True):
                    p.set_input(f"wrench_{axis}", float(v))
            p.step()
        got = np.concatenate([p.get("q"), p.get("qd")])
    assert np.abs(got - x).max() < 1e-9


def test_stiction_holds_below_breakaway(values, plant_fmu):
    """Joint 1 (vertical axis, no gravity on it): below breakaway nothing moves, at all."""
    breakaway = values["coulomb"][0] + values["stribeck"][0]
    quiet = dict(QUIET, friction=True, q0=POSE)
    with PlantFMU(plant_fmu, quiet) as p:
        hold = np.zeros(6)
        hold[1:] = arr(true_robot(load_robot(), values, payload=True).g(POSE))[1:]
        hold[0] = 0.95 * breakaway
        p.set_torque(hold)
        for _ in range(500):
            p.step()
        assert p.get("q")[0] == POSE[0] and p.get("qd")[0] == 0.0
        assert p.get("stuck")[0] == 1
        hold[0] = 1.05 * breakaway
        p.set_torque(hold)
        for _ in range(500):
            p.step()
        assert p.get("q")[0] > POSE[0] + 1e-3 and p.get("stuck")[0] == 0


def test_payload_release_steps_d(default_arm, values, plant_fmu):
    """Holding with the payload, then releasing it: d jumps by the payload's gravity torque."""
    with_payload = arr(true_robot(default_arm, values, payload=True).g(POSE))
    without = arr(true_robot(default_arm, values, payload=False).g(POSE))
    with PlantFMU(plant_fmu, dict(QUIET, q0=POSE)) as p:
        p.set_torque(with_payload)
        p.step()
        d_before = p.get("d")
        p.set_input("payload_attached", False)
        p.step()
        d_after = p.get("d")
    # the arm is at rest at the step: d = ĝ − τ + M̂ q̈, and the jump is the gravity torque the
    # payload no longer adds, seen through the nominal mass matrix
    jump = d_after - d_before
    assert np.abs(jump).max() > 1.0
    nominal = load_robot()
    qdd_after = np.asarray(true_robot(default_arm, values).forward_dynamics(
        POSE, np.zeros(6), with_payload)).ravel()
    expected = arr(nominal.rnea(POSE, np.zeros(6), qdd_after)) - with_payload \
        - (arr(nominal.g(POSE)) - with_payload)
    assert np.allclose(jump, expected, atol=1e-3 * np.abs(expected).max() + 1e-6)
    assert np.abs(d_before - (arr(nominal.g(POSE)) - with_payload)).max() < 1e-6
    del without


def test_sensors(plant_fmu, values):
    res = values["encoder_resolution"][0]
    with PlantFMU(plant_fmu, {"friction": False, "q0": POSE, "seed": 7}) as p:
        qs = []
        for _ in range(50):
            p.step()
            qs.append(p.get("q_meas"))
        k = np.array(qs) / res
        assert np.allclose(k, np.round(k), atol=1e-6)  # on the encoder's grid
    runs = []
    for seed in (7, 7, 8):
        with PlantFMU(plant_fmu, {"q0": POSE, "seed": seed, "noise_q": 1e-3,
                                  "encoder_resolution": 0.0}) as p:
            p.step()
            runs.append(p.get("q_meas"))
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])
    # a delay of 3 steps: the measurement is the true position of 3 steps ago
    with PlantFMU(plant_fmu, dict(QUIET, friction=False, q0=POSE, delay_steps=3)) as p:
        true, meas = [], []
        for _ in range(30):
            p.step()
            true.append(p.get("q"))
            meas.append(p.get("q_meas"))
        assert np.allclose(np.array(meas)[3:], np.array(true)[:-3], atol=1e-15)


@pytest.mark.parametrize("params, message", [
    ({"mass_scale": -1.0}, "mass_scale[1] = -1 must be positive"),
    ({"internal_step": 0.0}, "internal_step = 0 must be positive"),
    ({"payload_mass": float("nan")}, "payload_mass = nan is not finite"),
    ({"delay_steps": 40}, "delay_steps"),
])
def test_bad_parameters_are_refused_and_logged(plant_fmu, params, message):
    with pytest.raises(PlantError, match=message.replace("[", r"\[").replace("]", r"\]")):
        PlantFMU(plant_fmu, params)


def test_bad_steps_and_inputs(plant_fmu):
    with PlantFMU(plant_fmu, dict(QUIET, q0=POSE)) as p:
        p.step()
        q = p.get("q")
        with pytest.raises(PlantError, match="not a whole multiple of internal_step"):
            p.step(1.5e-3)
        with pytest.raises(PlantError, match="must be positive"):
            p.step(-1e-3)
        p.set_torque([0, np.nan, 0, 0, 0, 0])
        with pytest.raises(PlantError, match=r"input tau\[2\] = nan is not finite"):
            p.step()
        assert np.array_equal(p.get("q"), q) and np.all(np.isfinite(p.get("qd")))
        p.set_torque(np.zeros(6))
        p.step()  # and it goes on


def test_fmu_command(tmp_path):
    out = tmp_path / "plant.fmu"
    ok = subprocess.run([sys.executable, "-m", "tvude.host.cli", "fmu", "--out", str(out)],
                        capture_output=True, text=True)
    assert ok.returncode == 0 and out.stat().st_size > 10000
    bad = subprocess.run([sys.executable, "-m", "tvude.host.cli", "fmu", "--out",
                          str(tmp_path / "x.zip")], capture_output=True, text=True)
    assert bad.returncode == 2 and "must end in .fmu" in bad.stderr and "Traceback" not in \
        bad.stderr
    assert not (tmp_path / "x.zip").exists() and not list(Path(tmp_path).glob(".*.part"))
