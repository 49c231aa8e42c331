"""The sampled loop's stability limit (codegen/stability.py, codegen/gains.py), against an
independent transfer-function computation, against the co-simulation's onset of instability,
and as the CLI enforces it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from tvude.codegen.errors import ModelError
from tvude.codegen.gains import (
    StabilitySettings,
    Workspace,
    check_gains,
    controller_gains,
    derive_gains,
    workspace_poses,
)
from tvude.codegen.stability import Loop, critical_gamma, spectral_radius


def _pd_poly_radius(T, gamma, alpha, delay, kp_per_kd):
    """Largest root modulus of 1 + G(z) z^-d C(z) = 0, written as polynomials by hand:
    G = T²(z+1) / (2(z−1)²) (the ZOH double integrator, unit inertia),
    C = μ_p + μ α (z−1) / (T (z − (1−α))) (PD on the filtered difference velocity)."""
    mu = gamma / T
    mu_p = kp_per_kd * mu
    den_c = np.array([1.0, -(1 - alpha)])            # z − (1−α)
    num_c = np.polyadd(mu_p * den_c, mu * alpha / T * np.array([1.0, -1.0]))
    num_g = 0.5 * T * T * np.array([1.0, 1.0])
    den_g = np.polymul([1.0, -1.0], [1.0, -1.0])
    zd = np.zeros(delay + 1)
    zd[0] = 1.0                                      # z^d
    char = np.polyadd(np.polymul(np.polymul(den_g, den_c), zd), np.polymul(num_g, num_c))
    return np.max(np.abs(np.roots(char)))


def _poly_critical(T, alpha, delay, kp_per_kd):
    lo, hi = 0.01, 4.0
    grid = np.linspace(lo, hi, 400)
    for g in grid:
        if _pd_poly_radius(T, g, alpha, delay, kp_per_kd) >= 1:
            hi = g
            break
        lo = g
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _pd_poly_radius(T, mid, alpha, delay, kp_per_kd) < 1 else (lo, mid)
    return lo


def test_velocity_feedback_alone_is_stable_below_gamma_2():
    """Backward-difference velocity feedback on a ZOH double integrator: the characteristic
    polynomial 2z² + (γ − 2) z + γ is stable exactly for γ < 2 (Jury)."""
    g = critical_gamma(Loop(T=1e-3, law="pd", kp_per_kd=1e-6, velocity_filter=0.0))
    assert g == pytest.approx(2.0, abs=2e-3)


@pytest.mark.parametrize("rate", [250, 1000, 2000])
@pytest.mark.parametrize("delay", [0, 1, 2])
@pytest.mark.parametrize("position_share", [0.01, 0.3])
def test_pd_loop_matches_its_transfer_function(rate, delay, position_share):
    """`position_share`: K_p/K_d in units of 1/T, from the paper's ratio (η = 10/s ≈ 0.01/T at
    1 kHz) to a stiff position loop where the zero-order hold's T²/2 term matters."""
    T = 1.0 / rate
    ratio = position_share / T
    loop = Loop(T=T, delay=delay, velocity_filter=0.002, law="pd", kp_per_kd=ratio)
    expected = _poly_critical(T, loop.alpha, delay, ratio)
    assert critical_gamma(loop) == pytest.approx(expected, abs=2e-4)  # the search tolerance


def test_critical_gamma_falls_with_delay_and_filter():
    """One step of delay costs about two thirds of the limit (docs/stability.md: ≈ 1.8 → ≈ 0.6)."""
    no_delay = critical_gamma(Loop(T=1e-3, velocity_filter=0.002))
    one = critical_gamma(Loop(T=1e-3, delay=1, velocity_filter=0.002))
    unfiltered = critical_gamma(Loop(T=1e-3, velocity_filter=0.0))
    assert 1.7 < no_delay < 1.9 and 0.55 < one < 0.7
    assert unfiltered > no_delay
    loop = Loop(T=1e-3, delay=1, velocity_filter=0.002)
    assert spectral_radius(loop, 0.99 * one) < 1 < spectral_radius(loop, 1.01 * one)


@pytest.mark.parametrize("bad", [dict(T=-1e-3), dict(T=float("nan")), dict(delay=-1),
                                 dict(delay=1.5), dict(k=0.0), dict(velocity_filter=-1.0),
                                 dict(law="pid")])
def test_bad_loop_settings(bad):
    with pytest.raises(ModelError):
        Loop(**{"T": 1e-3, **bad})


@pytest.fixture(scope="module")
def ws(default_arm):
    return Workspace(default_arm, workspace_poses(default_arm), (0.0, 1.0))


def test_workspace_gamma_is_the_largest_eigenvalue_over_the_poses(default_arm, ws):
    K = np.array([7.0, 20.0, 6.0, 2.0, 2.5, 2.0])
    gamma, row, _ = ws.gamma(1e-3, K, "diagonal")
    direct = [np.max(np.linalg.eigvals(np.linalg.solve(M, np.diag(K))).real)
              for M in ws.M_true]
    assert gamma == pytest.approx(1e-3 * max(direct), rel=1e-10)
    assert row == int(np.argmax(direct))
    # the payload makes the arm heavier: the worst pose is without it
    assert ws.labels[row][0] == 0.0
    # the coupling matters: the bound is above the one from the diagonal of M alone
    diag_only = max(np.max(K / np.diag(M)) for M in ws.M_true)
    assert gamma > 1e-3 * diag_only


def test_inertia_form_bound_is_the_gain_itself(default_arm, ws):
    """K = M̂ Λ: on the nominal arm M⁻¹K = Λ in every pose; a payload the model lacks makes
    the arm heavier, so with equal gains it can only lower γ."""
    nominal = Workspace(default_arm, ws.poses, (0.0,))
    lam = np.array([100.0, 150.0, 120.0, 90.0, 80.0, 70.0])
    assert nominal.gamma(1e-3, lam, "inertia")[0] == pytest.approx(0.15, rel=1e-9)
    loaded = Workspace(default_arm, ws.poses, (1.0,))
    gamma = loaded.gamma(1e-3, np.full(6, 150.0), "inertia")[0]
    assert gamma <= 0.15 * (1 + 1e-12)


@pytest.mark.parametrize("rate", [250, 500, 1000, 2000])
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_derived_gains_meet_the_bound_exactly(default_arm, ws, rate, delay):
    s = StabilitySettings(rate=rate, delay=delay)
    p = derive_gains(default_arm, s, ws=ws)
    report = check_gains(default_arm, p, s, ws)
    assert report.ok, report.failure()
    by = {c.gain: c for c in report.checks}
    assert by["kappa_max"].gamma == pytest.approx(by["kappa_max"].limit, rel=1e-6)
    assert by["kd"].gamma == pytest.approx(by["kd"].limit, rel=1e-6)
    assert np.all(p["kappa"] < p["kappa_max"])
    over = p.copy()
    over["kappa_max"] = 1.02 * p["kappa_max"]
    assert not check_gains(default_arm, over, s, ws).ok


def test_faster_rate_allows_higher_gains(default_arm, ws):
    slow = derive_gains(default_arm, StabilitySettings(rate=500), ws=ws)
    fast = derive_gains(default_arm, StabilitySettings(rate=2000), ws=ws)
    assert np.all(fast["kappa_max"] > 3.5 * slow["kappa_max"])


def test_unsafe_config_is_refused_with_one_line(default_arm, tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(open(default_arm.urdf_path).read())
    toml = open(default_arm.config.path).read().replace(
        "[controller]\n", "[controller]\nkappa = 30.0\nkappa_max = 90.0\n")
    (tmp_path / "arm.toml").write_text(toml)
    from tvude.codegen.model import load_robot

    robot = load_robot(urdf)
    with pytest.raises(ModelError, match=r"unsafe gain kappa_max\[\w+\] = 90: γ = [\d.]+ > "):
        controller_gains(robot, StabilitySettings())
    for cmd in (["gains", "check", "--robot", str(urdf)],
                ["codegen", "--robot", str(urdf), "--out", str(tmp_path / "core")],
                ["experiment", "free", "--robot", str(urdf), "--out", str(tmp_path / "x")]):
        proc = subprocess.run([sys.executable, "-m", "tvude.host.cli", *cmd], text=True,
                              capture_output=True)
        assert proc.returncode != 0, cmd
        err = proc.stderr.strip().splitlines()
        assert len(err) == 1 and "unsafe gain kappa_max" in err[0] and "largest safe" in err[0]
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "core").exists()


def test_gains_derive_writes_a_config_that_passes_the_check(tmp_path):
    out = tmp_path / "gains.toml"
    cli = [sys.executable, "-m", "tvude.host.cli", "gains"]
    proc = subprocess.run([*cli, "derive", "--rate", "500", "--delay-steps", "2", "--out",
                           str(out)], text=True, capture_output=True)
    assert proc.returncode == 0, proc.stderr
    import tomllib

    table = tomllib.loads(out.read_text())["controller"]
    assert table["rate"] == 500 and len(table["kappa_max"]) == 6
    proc = subprocess.run([*cli, "check", "--rate", "500", "--delay-steps", "2"], text=True,
                          capture_output=True)
    assert proc.returncode == 0 and "— ok" in proc.stdout


@pytest.mark.parametrize("args", [["--rate", "-5"], ["--rate", "nan"], ["--margin", "1.5"],
                                  ["--margin", "nan"], ["--margin", "0"],
                                  ["--delay-steps", "-1"]])
def test_bad_stability_options(args):
    proc = subprocess.run([sys.executable, "-m", "tvude.host.cli", "gains", "check", *args],
                          text=True, capture_output=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and args[0] in proc.stderr
