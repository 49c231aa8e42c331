"""Figures laid out like the paper's: Fig. 3a (the IK's joint setpoints), Fig. 3b/3c (free and
static runs) and Fig. 4 (transient): rows e, τ, d̂ (true d dashed), κ; a column per joint; one
colour per controller (the paper's: PD blue, UDE green, TvUDE red)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tvude.host.report.plotting import COLOURS, LABELS, pyplot


def ik_figure(exp, path: Path, scenario: str = "free") -> Path:
    plt = pyplot()
    sp = exp.plans[scenario]
    joints = exp.settings.joints
    fig, axes = plt.subplots(2, len(joints), figsize=(3.6 * len(joints), 4.6), sharex=True,
                             squeeze=False)
    for col, j in enumerate(joints):
        name = exp.robot.joint_names[j]
        axes[0, col].plot(sp.t, sp.q[:, j], color="k")
        axes[1, col].plot(sp.t, sp.qd[:, j], color="k")
        axes[0, col].set_title(f"joint {j + 1}: {name}", fontsize=9)
        axes[1, col].set_xlabel("t (s)")
    axes[0, 0].set_ylabel("q_des (rad)")
    axes[1, 0].set_ylabel("q̇_des (rad/s)")
    fig.suptitle("Fig. 3a — joint setpoints from the QP IK (eq. 2), straight line P0 → Pt")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_figure(exp, scenario: str, path: Path, title: str, controllers=None) -> Path:
    plt = pyplot()
    runs = exp.runs[scenario]
    controllers = [c for c in (controllers or runs) if c in runs]
    joints = exp.settings.joints
    rows = (("e (mrad)", lambda s: 1e3 * (s["q"] - s["q_des"])), ("τ (N·m)", lambda s: s["tau"]),
            ("d̂, d (N·m)", lambda s: s["d_hat"]), ("κ (N·m·s/rad)", lambda s: s["kappa"]))
    fig, axes = plt.subplots(len(rows), len(joints), figsize=(3.6 * len(joints), 8.0),
                             sharex=True, squeeze=False)
    for col, j in enumerate(joints):
        axes[0, col].set_title(f"joint {j + 1}: {exp.robot.joint_names[j]}", fontsize=9)
        for c in controllers:
            run = runs[c]
            for r, (_, fn) in enumerate(rows):
                if c == "pd" and r >= 2:
                    continue  # PD+FF has no estimate and no gain
                axes[r, col].plot(run.t, fn(run.signals)[:, j], color=COLOURS[c], lw=0.9,
                                  label=LABELS[c])
            if c != "pd" and c == controllers[-1]:
                axes[2, col].plot(run.t, run.signals["d"][:, j], color="k", lw=0.8, ls="--",
                                  label="true d")
        if scenario == "transient":
            for r in range(len(rows)):
                axes[r, col].axvline(exp.settings.release_at, color="0.6", lw=0.6, ls=":")
        axes[-1, col].set_xlabel("t (s)")
    for r, (label, _) in enumerate(rows):
        axes[r, 0].set_ylabel(label)
    handles, labels = [], []
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="upper right", ncol=len(labels), fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def all_figures(exp, out: Path) -> list[Path]:
    paths = []
    if "free" in exp.plans:
        paths.append(ik_figure(exp, out / "fig3a_ik.png"))
    titles = {"free": "Fig. 3b — free-motion tracking",
              "static": f"Fig. 3c — static disturbance ({exp.settings.payload:g} kg payload)",
              "transient": f"Fig. 4 — transient disturbance (payload removed at "
                           f"{exp.settings.release_at:g} s)"}
    names = {"free": "fig3b_free.png", "static": "fig3c_static.png",
             "transient": "fig4_transient.png"}
    for sc in exp.runs:
        controllers = ("ude", "tvude") if sc == "transient" else None
        paths.append(run_figure(exp, sc, out / names[sc], titles[sc], controllers))
    return paths


def tidy_table(exp) -> dict[str, np.ndarray]:
    """Every signal of every run as one long table: a row per (scenario, controller, time,
    joint)."""
    cols: dict[str, list] = {k: [] for k in ("scenario", "controller", "time", "joint", "q",
                                             "qd", "q_des", "e", "S", "tau", "d_hat",
                                             "d_true", "kappa")}
    names = np.array(exp.robot.joint_names)
    for sc, runs in exp.runs.items():
        for c, run in runs.items():
            s = run.signals
            K, n = s["q"].shape
            cols["scenario"].append(np.full(K * n, sc))
            cols["controller"].append(np.full(K * n, c))
            cols["time"].append(np.repeat(run.t, n))
            cols["joint"].append(np.tile(names, K))
            for key, src in (("q", "q"), ("qd", "qd"), ("q_des", "q_des"), ("e", None),
                             ("S", "S"), ("tau", "tau"), ("d_hat", "d_hat"),
                             ("d_true", "d"), ("kappa", "kappa")):
                v = s["q"] - s["q_des"] if src is None else s[src]
                cols[key].append(v.ravel())
    return {k: np.concatenate(v) for k, v in cols.items()}


def write_tables(exp, out: Path) -> list[Path]:
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    table = tidy_table(exp)
    keys = list(table)
    csv_path, pq_path = out / "signals.csv", out / "signals.parquet"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        w.writerows(zip(*[table[k].tolist() for k in keys], strict=True))
    pq.write_table(pa.table(table), pq_path)
    return [csv_path, pq_path]
