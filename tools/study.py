#!/usr/bin/env python3
"""The study behind the default gains: the sampled loop's limit, and the choices the paper
leaves open, measured in co-simulation of the default arm (generated core against the plant
FMU, the paper's three scenarios, joints 2, 3, 5).

Writes docs/study.md, docs/study_stability.png and docs/study_transient.png:

  1. the stability limit γ_c against the rate and delay, and where the paper's gains sit
  2. the rate × delay matrix with the derived gains (the claims, at every setting)
  3. the fair comparison (UDE at TvUDE's cap) against the paper's (UDE at κ_min), and the
     chatter comparison over 100 noise seeds at every rate and delay
  4. the gain form: diagonal against inertia-weighted
  5. the UDE filter k: derived against the paper's 0.05 s
  6. φ = |s| or s

    python tools/study.py [--out docs]
    python tools/study.py --quick --out DIR    # 1 kHz with a step of delay, 3 seeds only

`--quick` runs every section at one rate and delay with three noise seeds (the shortest
whole run of the tool, for its test); it never writes into docs/.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from tvude.codegen.gains import StabilitySettings, Workspace, check_gains, workspace_poses
from tvude.codegen.model import load_robot
from tvude.codegen.params import controller_params
from tvude.codegen.stability import Loop, critical_gamma
from tvude.host.report.metrics import metrics
from tvude.host.sim.bench import Settings, prepare, run_one
from tvude.host.study.experiments import run_experiment
from tvude.host.study.seeds import CHATTER_SEEDS as SEEDS
from tvude.host.study.seeds import STANDARD_ERRORS, chatter_over_seeds

PAPER_JOINTS = ("shoulder_pitch", "elbow_pitch", "wrist_pitch")
RATES = (250, 500, 1000, 2000)
DELAYS = (0, 1, 2)
QUICK = {"rates": (1000,), "delays": (1,), "seeds": range(1, 4)}   # --quick
# the settings of section 3's comparison (those of the matrix that were run)
COMPARED = ((250, 1), (500, 1), (1000, 0), (1000, 1), (1000, 2), (2000, 1))
# the paper's gains read as motor-side values (×50): κ, κ_max = 3κ, K_d (docs/background.md §3)
PAPER_X50 = {"kappa": [30.0, 30.0, 30.0, 20.0, 20.0, 20.0],
             "kappa_max": [90.0, 90.0, 90.0, 60.0, 60.0, 60.0], "kd": [25.0] * 6}


def _f(values, fmt="{:.2f}"):
    return " / ".join("—" if v is None else fmt.format(v) for v in values)


def _row(m, sc, c, key, scale=1e3):
    return [None if m["scenarios"][sc][c]["joints"][j][key] is None
            else scale * m["scenarios"][sc][c]["joints"][j][key] for j in PAPER_JOINTS]


def stability_section(robot, out: Path, rates_shown=RATES, delays=DELAYS) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ws = Workspace(robot, workspace_poses(robot), (0.0, 1.0))
    p = controller_params(robot)
    for key, v in PAPER_X50.items():
        p[key] = v
    p["kp"] = 10 * p["kd"]
    rates = np.array([200, 250, 350, 500, 700, 1000, 1400, 2000, 3000, 4000])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    lines = ["## 1. The sampled loop's limit", "",
             "γ_c from the loop's own model (`codegen/stability.py`: zero-order hold, measurement "
             "delay, the drive's 2 ms velocity filter, the UDE filters; here at the paper's "
             "k = 0.05 s), checked "
             "against the co-simulation's onset of instability to within 2 % "
             "(`tests/test_stability_onset.py`) and against the PD loop's transfer function "
             "(`tests/test_stability.py`). The gains may use `margin` = 0.5 of it.", "",
             "| rate (Hz) | delay | γ_c PD+FF | γ_c UDE/TvUDE | paper ×50: γ/γ_c PD (K_d) | "
             "UDE (κ) | TvUDE (κ_max) |", "|---|---|---|---|---|---|---|"]
    for d, style in zip(delays, ("-", "--", ":"), strict=False):
        share = {"pd": [], "ude": [], "tvude": []}
        for rate in rates:
            s = StabilitySettings(rate=float(rate), delay=d)
            rep = check_gains(robot, p, s, ws)
            by = {c.gain: c for c in rep.checks}
            share["pd"].append(by["kd"].gamma / by["kd"].gamma_c)
            share["ude"].append(by["kappa"].gamma / by["kappa"].gamma_c)
            share["tvude"].append(by["kappa_max"].gamma / by["kappa_max"].gamma_c)
            if rate in rates_shown:
                lines.append(f"| {rate} | {d} | {by['kd'].gamma_c:.3f} | "
                             f"{by['kappa'].gamma_c:.3f} | {share['pd'][-1]:.2f} | "
                             f"{share['ude'][-1]:.2f} | {share['tvude'][-1]:.2f} |")
        for c, colour in (("pd", "tab:blue"), ("ude", "tab:green"), ("tvude", "tab:red")):
            axes[0].loglog(rates, share[c], style, color=colour,
                           label=f"{c}, delay {d}" if d == 0 or c == "pd" else None)
        g_pd = [critical_gamma(Loop(T=1 / r, delay=d, velocity_filter=0.002, law="pd"))
                for r in rates]
        g_ude = [critical_gamma(Loop(T=1 / r, delay=d, velocity_filter=0.002, k=0.05))
                 for r in rates]
        axes[1].semilogx(rates, g_pd, style, color="tab:blue", label=f"PD+FF, delay {d}")
        axes[1].semilogx(rates, g_ude, style, color="tab:green", label=f"UDE, delay {d}")
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].axhline(0.5, color="grey", lw=0.8, ls="--")
    axes[0].set_title("the paper's gains ×50: share of the stability limit used\n"
                      "(1 = unstable; dashed grey: the margin the derived gains keep)",
                      fontsize=9)
    axes[0].set_xlabel("control rate (Hz)")
    axes[0].set_ylabel("γ / γ_c over the workspace")
    axes[0].legend(fontsize=7)
    axes[1].set_title("critical γ_c of one mode (k = 0.05 s for UDE)", fontsize=9)
    axes[1].set_xlabel("control rate (Hz)")
    axes[1].set_ylabel("γ_c = T λ_max(M⁻¹K) at the onset")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "study_stability.png", dpi=100)
    plt.close(fig)
    lines += ["", "The paper's gains read ×50 use 3–10 times the limit at 1 kHz with a step of "
              "delay: they cannot be run on this arm. The derived gains use half of it at every "
              "rate and delay (`tvude gains check`).", "", "![stability](study_stability.png)"]
    return lines


def matrix_section(robot, work: Path, rates=RATES, delays=DELAYS) -> tuple[list[str], dict]:
    lines = ["", "## 2. Every rate and delay, with the derived gains", "",
             "RMS tracking error (mrad, joints 2 / 3 / 5); transient: peak error and recovery "
             "into 1 mrad (s; — never within the run); chatter: the largest RMS of "
             "|τ[k] − τ[k−1]| over joints and controllers, as a share of that joint's τ_max. "
             "UDE at the best safe constant gain (TvUDE's cap).", "",
             "| rate | delay | free PD+FF | free UDE | free TvUDE | payload PD+FF | payload UDE "
             "| payload TvUDE | release peak UDE | TvUDE | recovery UDE | TvUDE | chatter |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    results = {}
    for rate in rates:
        for d in delays:
            print(f"  matrix {rate} Hz, delay {d}", file=sys.stderr)
            exp = run_experiment(robot, ["free", "static", "transient"],
                                 ["pd", "ude", "tvude"], Settings(rate=rate, delay_steps=d),
                                 work)
            m = metrics(exp)
            results[(rate, d)] = m
            chat = max(r["joints"][j]["tau_chatter"] / m["settings"]["tau_max"][j]
                       for runs in m["scenarios"].values() for r in runs.values()
                       for j in r["joints"])
            cells = [_f(_row(m, sc, c, "rms_e")) for sc in ("free", "static")
                     for c in ("pd", "ude", "tvude")]
            cells += [_f(_row(m, "transient", c, "peak_e")) for c in ("ude", "tvude")]
            cells += [_f(_row(m, "transient", c, "recovery_s", 1.0)) for c in ("ude", "tvude")]
            lines.append(f"| {rate} | {d} | " + " | ".join(cells) + f" | {100 * chat:.1f} % |")
    return lines, results


def comparison_section(robot, work: Path, fair: dict) -> list[str]:
    lines = ["", "## 3. What the adaptation buys", "",
             "The fair comparison runs UDE at the best constant gain the bound allows — the cap "
             "κ_max that TvUDE's gain moves up to. The paper's runs UDE at TvUDE's κ_min. "
             "Transient, release peak (mrad) and recovery (s), joints 2 / 3 / 5; free-motion "
             "torque chatter (N·m, joints 2 / 3 / 5).", "",
             "| rate | delay | UDE at κ_min: peak | recovery | UDE at κ_max: peak | recovery | "
             "TvUDE: peak | recovery | chatter UDE κ_max | chatter TvUDE |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for rate, d in (c for c in COMPARED if c in fair):
        paper = metrics(run_experiment(robot, ["transient"], ["ude"],
                                       Settings(rate=rate, delay_steps=d, ude_gain="kappa"),
                                       work))
        m = fair[(rate, d)]
        lines.append(
            f"| {rate} | {d} | {_f(_row(paper, 'transient', 'ude', 'peak_e'))} | "
            f"{_f(_row(paper, 'transient', 'ude', 'recovery_s', 1.0))} | "
            f"{_f(_row(m, 'transient', 'ude', 'peak_e'))} | "
            f"{_f(_row(m, 'transient', 'ude', 'recovery_s', 1.0))} | "
            f"{_f(_row(m, 'transient', 'tvude', 'peak_e'))} | "
            f"{_f(_row(m, 'transient', 'tvude', 'recovery_s', 1.0))} | "
            f"{_f(_row(m, 'free', 'ude', 'tau_chatter', 1.0), '{:.3f}')} | "
            f"{_f(_row(m, 'free', 'tvude', 'tau_chatter', 1.0), '{:.3f}')} |")
    lines += ["", "Against the paper's UDE, TvUDE halves the release peak and recovers where "
              "UDE does not: its gain climbs to κ_max when the payload goes. Against the best "
              "safe constant gain it buys nothing in tracking — a gain below the cap most of "
              "the time cannot beat the cap held all the time — and its peak is slightly "
              "higher. What it keeps is a lower gain in normal operation: less torque noise "
              "and a softer arm, the cap only when a disturbance asks for it."]
    return lines


def seeds_section(robot, work: Path, rates=RATES, delays=DELAYS, seeds=SEEDS) -> list[str]:
    """TvUDE's free-motion chatter against UDE at κ_max over noise seeds (host/study/seeds.py)."""
    paper_idx = [robot.joint_names.index(j) for j in PAPER_JOINTS]

    lines = ["", "### Chatter over the sensor noise's seeds", "",
             f"The same comparison of chatter (free motion, summed over joints 2, 3, 5) at "
             f"every rate and delay over {len(seeds)} seeds of the plant's sensor noise "
             f"(seeds {seeds[0]}–{seeds[-1]}; the same gains and plan, only the noise "
             f"changes): the paired difference (TvUDE − UDE)/UDE per seed, its mean ± one "
             f"standard error, its range, and in how many seeds TvUDE's is lower. "
             f"`test_adaptation_lies_between_the_constant_gains` asserts the mean below zero "
             f"by {STANDARD_ERRORS:g} standard errors (host/study/seeds.py).", "",
             "| rate | delay | UDE κ_max (N·m, mean) | TvUDE (N·m, mean) | (TvUDE − UDE)/UDE "
             "| range | TvUDE lower | holds |", "|---|---|---|---|---|---|---|---|"]
    for rate in rates:
        for d in delays:
            print(f"  seeds {rate} Hz, delay {d}", file=sys.stderr)
            bench = prepare(robot, ["free"], ["ude", "tvude"],
                            Settings(rate=rate, delay_steps=d), work)
            p = chatter_over_seeds(bench, paper_idx, seeds)
            lines.append(
                f"| {rate} | {d} | {p.b.mean():.4f} | {p.a.mean():.4f} | "
                f"{100 * p.mean:+.2f} % ± {100 * p.standard_error:.2f} % | "
                f"{100 * p.diff.min():+.2f} … {100 * p.diff.max():+.2f} % | "
                f"{p.wins} of {len(seeds)} | {'yes' if p.holds else '**no**'} |")
    lines += ["", "One seed decides nothing at 250 Hz with a delay: there TvUDE's gain sits near "
              "the cap and the difference, below 1 %, is a fraction of its spread from seed to "
              "seed (about 2 %); seed 1 alone gave TvUDE 2.9 % below UDE at 250 Hz with a step "
              "of delay with the former Box–Muller noise and 0.06 % above it with the "
              "ziggurat's. Over the seeds the mean is below zero by more than two standard "
              "errors at every setting, with either generator (Box–Muller, measured by "
              "`python tools/chatter_seeds.py --seeds 1-100` before the change: 250 Hz "
              "−0.70 % ± 0.20 % with a step of delay, −0.77 % ± 0.16 % with two). The "
              "tracking half of that test (TvUDE's RMS error below the paper's UDE's) is "
              "checked on seed 1 alone: over seeds 1–10 the ratio of the two is at most 0.90 "
              "(2 kHz without delay, the elbow) and moves by at most 0.04 from seed to seed."]
    return lines


def variants_section(robot, work: Path) -> list[str]:
    lines = ["", "## 4. Gain form, filter constant, φ (1 kHz, one step of delay)", "",
             "| variant | free UDE | free TvUDE | payload UDE | payload TvUDE | release peak "
             "UDE | TvUDE |", "|---|---|---|---|---|---|---|"]
    tmp = Path(tempfile.mkdtemp(dir=work))
    urdf = tmp / "arm.urdf"
    urdf.write_text(Path(robot.urdf_path).read_text())
    base = Path(robot.config.path).read_text()
    for label, extra in (("derived (diagonal, k derived, φ = |s|)", ""),
                         ("gain_form = inertia", 'gain_form = "inertia"\n'),
                         ("k = 0.05 s (the paper)", "k = 0.05\n"),
                         ("φ = s (eq. 19 as printed)", None)):
        text = base.replace("[controller]\n", "[controller]\n" + (extra or ""))
        if extra is None:
            text = text.replace("phi_abs = 1 ", "phi_abs = 0 ")
        (tmp / "arm.toml").write_text(text)
        arm = load_robot(urdf)
        m = metrics(run_experiment(arm, ["free", "static", "transient"], ["ude", "tvude"],
                                   Settings(), tmp / "w"))
        lines.append(f"| {label} | {_f(_row(m, 'free', 'ude', 'rms_e'))} | "
                     f"{_f(_row(m, 'free', 'tvude', 'rms_e'))} | "
                     f"{_f(_row(m, 'static', 'ude', 'rms_e'))} | "
                     f"{_f(_row(m, 'static', 'tvude', 'rms_e'))} | "
                     f"{_f(_row(m, 'transient', 'ude', 'peak_e'))} | "
                     f"{_f(_row(m, 'transient', 'tvude', 'peak_e'))} |")
    lines += ["", "The inertia form K = M̂(q) diag(κ) takes the pose out of the bound (T κ_i ≤ "
              "margin γ_c on any arm); its gains in 1/s carry across arms. The derived k "
              "(6.9 ms at 1 kHz with a step of delay) follows friction reversals far better "
              "than the paper's 50 ms, at the price of a lower γ_c, which the derivation "
              "accounts for."]
    return lines


def transient_figure(robot, path: Path, work: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fair = prepare(robot, ["transient"], ["ude", "tvude"], Settings(), work / "fig")
    paper = prepare(robot, ["transient"], ["ude"], Settings(ude_gain="kappa"), work / "fig")
    cases = (("UDE at κ_min (paper)", paper, "ude"), ("UDE at κ_max (fair)", fair, "ude"),
             ("TvUDE", fair, "tvude"))
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for label, bench, c in cases:
        run = run_one(bench, "transient", c)
        axes[0].plot(run.t, 1e3 * (run.signals["q"] - run.signals["q_des"])[:, 1], label=label)
        axes[1].plot(run.t, run.signals["kappa"][:, 1], label=label)
    axes[0].set_ylabel("e, joint 2 (mrad)")
    axes[1].set_ylabel("κ, joint 2 (N·m·s/rad)")
    axes[1].set_xlabel("t (s); payload removed at 0.8 s")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    docs = Path(__file__).resolve().parents[1] / "docs"
    ap.add_argument("--out", default=str(docs))
    ap.add_argument("--quick", action="store_true",
                    help="one rate and delay (1 kHz, one step), 3 seeds; not into docs/")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.quick and out.resolve() == docs:
        print("study: --quick writes a partial study; give --out another folder than docs/",
              file=sys.stderr)
        return 2
    grid = QUICK if args.quick else {"rates": RATES, "delays": DELAYS, "seeds": SEEDS}
    rd = {"rates": grid["rates"], "delays": grid["delays"]}
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot()
    md = ["# Study: the sampled loop's limit and the choices the paper leaves open", "",
          "Generated by `python tools/study.py`: co-simulation of the default arm (generated "
          "core against the plant FMU), measurement delay and gains as stated. Errors in mrad "
          "on the paper's joints 2 / 3 / 5 (shoulder, elbow and wrist pitch). The plant's "
          "sensor noise is drawn by a ziggurat (fmu/templates/plant_model.c), no longer by "
          "Box–Muller: the same normal law, another realisation for each seed, so every "
          "number below that the noise touches changed with it (at the noise's level).", ""]
    if args.quick:
        md += ["**`--quick`: 1 kHz with one step of delay and 3 noise seeds only.**", ""]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print("1/4 stability limit", file=sys.stderr)
        md += stability_section(robot, out, grid["rates"], grid["delays"])
        print("2/4 rate × delay", file=sys.stderr)
        lines, fair = matrix_section(robot, work / "m", **rd)
        md += lines
        print("3/4 comparisons", file=sys.stderr)
        md += comparison_section(robot, work / "c", fair)
        md += seeds_section(robot, work / "s", **rd, seeds=grid["seeds"])
        print("4/4 variants", file=sys.stderr)
        md += variants_section(robot, work)
        transient_figure(robot, out / "study_transient.png", work)
    md += ["", "![transient](study_transient.png)"]
    (out / "study.md").write_text("\n".join(md) + "\n")
    print(f"wrote {out / 'study.md'}, {out / 'study_stability.png'}, "
          f"{out / 'study_transient.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
