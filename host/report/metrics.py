"""The experiments' metrics (the paper's section V) and their Markdown table.

Per scenario, controller and joint: RMS and peak |e|, steady-state |e| (the last 0.5 s), the
recovery time into the band after the release (transient), RMS torque, the torque chatter
(RMS over the run of |τ[k] − τ[k−1]|, N·m: a sampled loop near its limit shows it first), RMS
of d̂ − d and of d. Units: rad, N·m, s.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np


def rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=0))


def recovery_time(t: np.ndarray, e: np.ndarray, after: float, band: float) -> float | None:
    """Time from `after` until |e| enters the band and stays in it; None if it never does."""
    outside = np.nonzero((np.abs(e) > band) & (t >= after))[0]
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    if last == len(t) - 1:
        return None
    return float(t[last + 1] - after)


def tau_chatter(tau: np.ndarray) -> np.ndarray:
    """RMS over the run of |τ[k] − τ[k−1]| per joint (N·m)."""
    return rms(np.diff(tau, axis=0)) if len(tau) > 1 else np.zeros(tau.shape[1])


def metrics(exp) -> dict:
    s = exp.settings
    out = {"scenarios": {}, "settings": settings_dict(exp)}
    names = exp.robot.joint_names
    for sc, runs in exp.runs.items():
        out["scenarios"][sc] = {}
        for c, run in runs.items():
            sig = run.signals
            e = sig["q"] - sig["q_des"]
            t = run.t
            tail = t >= t[-1] - 0.5
            chatter = tau_chatter(sig["tau"])
            joints = {}
            for i, name in enumerate(names):
                rec = (recovery_time(t, e[:, i], s.release_at, s.band)
                       if sc == "transient" else None)
                d_err = sig["d_hat"][:, i] - sig["d"][:, i]
                joints[name] = {
                    "rms_e": float(rms(e[:, i])), "peak_e": float(np.abs(e[:, i]).max()),
                    "ss_e": float(np.abs(e[tail, i]).mean()),
                    "recovery_s": rec,
                    "tau_rms": float(rms(sig["tau"][:, i])),
                    "tau_chatter": float(chatter[i]),
                    "d_err_rms": None if c == "pd" else float(rms(d_err)),
                    "d_rms": float(rms(sig["d"][:, i])),
                }
            out["scenarios"][sc][c] = {
                "joints": joints,
                "kappa_peak": [float(v) for v in sig["kappa"].max(axis=0)],
                "faults": int(np.bitwise_or.reduce(run.status) & ~np.uint32(1)),
            }
    return out


def settings_dict(exp) -> dict:
    d = asdict(exp.settings)
    d["durations"] = {sc: exp.settings.duration_of(sc) for sc in exp.runs}
    d["robot"] = exp.robot.name
    d["urdf"] = exp.robot.urdf_path
    d["joints_shown"] = [exp.robot.joint_names[i] for i in exp.settings.joints]
    d["rate_hz"] = exp.settings.rate
    d["delay_steps"] = exp.settings.delay_steps
    d["tau_max"] = dict(zip(exp.robot.joint_names, exp.robot.tau_max.tolist(), strict=True))
    d["gains"] = exp.gains
    d["assumed"] = exp.assumed
    d["units"] = {"errors": "rad", "torques": "N.m", "times": "s"}
    return d


def markdown_table(m: dict, joints: list[str]) -> str:
    lines = []
    for sc, runs in m["scenarios"].items():
        lines.append(f"\n**{sc}** (mrad; N·m)\n")
        head = "| controller | " + " | ".join(
            f"{j} RMS e | {j} peak | {j} ss" for j in joints) + \
            " | τ chatter | d̂−d RMS | recovery s |"
        lines.append(head)
        lines.append("|" + "---|" * (head.count("|") - 1))
        for c, r in runs.items():
            cells = []
            for j in joints:
                v = r["joints"][j]
                cells += [f"{1e3 * v['rms_e']:.3f}", f"{1e3 * v['peak_e']:.3f}",
                          f"{1e3 * v['ss_e']:.3f}"]
            chat = " / ".join(f"{r['joints'][j]['tau_chatter']:.3f}" for j in joints)
            derr = [r["joints"][j]["d_err_rms"] for j in joints]
            derr_s = "—" if derr[0] is None else " / ".join(f"{x:.3f}" for x in derr)
            rec = [r["joints"][j]["recovery_s"] for j in joints]
            rec_s = " / ".join("—" if x is None else f"{x:.3f}" for x in rec) \
                if sc == "transient" else "—"
            lines.append(f"| {c} | " + " | ".join(cells) + f" | {chat} | {derr_s} | {rec_s} |")
    return "\n".join(lines) + "\n"
