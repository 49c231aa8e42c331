"""`tvude gains check | derive`: the stability margins as a table, and safe gains as TOML."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tvude.codegen.errors import ModelError
from tvude.codegen.gains import GAIN_FORMS, VELOCITY_GAINS, StabilityReport
from tvude.codegen.model import Robot
from tvude.codegen.outputs import atomic_file

LAW = {"pd": "PD+FF", "ude": "UDE/TvUDE"}


def render(robot: Robot, p, report: StabilityReport) -> str:
    s = report.settings
    lines = [f"{robot.name}: {s.rate:g} Hz, {s.delay} steps of delay, velocity filter "
             f"{1e3 * s.velocity_filter:g} ms, {s.gain_form} gain, margin {s.margin:g}, "
             f"payloads {', '.join(f'{m:g}' for m in s.payloads)} kg",
             "bound: T · max over poses and payloads of λ_max(M(q)⁻¹ K) ≤ margin · γ_c", ""]
    for c in report.checks:
        verdict = "ok" if c.ok else "UNSAFE"
        lines.append(f"{c.gain} ({LAW[c.law]} loop): γ = {c.gamma:.3f}, γ_c = {c.gamma_c:.3f}, "
                     f"limit {c.limit:.3f}, use {c.gamma / c.limit:5.1%} of it — {verdict}")
        head = f"  {'joint':<18}{'value':>11}{'largest safe':>14}{'share':>8}"
        lines.append(head)
        for j, name in enumerate(robot.joint_names):
            share = c.values[j] / c.safe[j] if c.safe[j] > 0 else np.inf
            lines.append(f"  {name:<18}{c.values[j]:>11.4g}{c.safe[j]:>14.4g}{share:>8.0%}")
        lines.append("")
    ok = "ok" if report.filter_ratio <= report.filter_limit else "UNSAFE"
    lines.append(f"UDE filter: T/k = {report.filter_ratio:.4f}, limit {report.filter_limit:.4f}"
                 f" at κ_max — {ok}")
    lines.append("(largest safe: that joint's gain alone raised, the others fixed)")
    return "\n".join(lines)


def write_toml(out: str | Path, robot: Robot, p, s) -> Path:
    """The derived gains as a ``[controller]`` table to paste into the arm's config."""
    if s.gain_form not in GAIN_FORMS:
        raise ModelError(f"gain_form '{s.gain_form}'")
    lines = [f"# Safe gains for {robot.name} at {s.rate:g} Hz with {s.delay} steps of delay, "
             f"margin {s.margin:g} ({s.gain_form} gain), written by `tvude gains derive`.",
             f"# Joints: {', '.join(robot.joint_names)}.", "", "[controller]",
             f"rate = {s.rate:g}"]
    if s.gain_form != "diagonal":
        lines.append(f'gain_form = "{s.gain_form}"')
    for key in VELOCITY_GAINS:
        lines.append(f"{key} = [" + ", ".join(f"{v:.6g}" for v in p[key]) + "]")
    out = Path(out)
    with atomic_file(out) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return out
