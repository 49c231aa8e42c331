"""`tvude model info`: what a robot description amounts to, as a table a person can check."""

from __future__ import annotations

import math

import numpy as np
from tvude.codegen.model import Robot
from tvude.host.motion.workspace import reach


def _deg(x: float) -> str:
    return "   ∞" if not math.isfinite(x) else f"{math.degrees(x):6.1f}"


def worst_gravity(robot: Robot, samples: int = 4000, seed: int = 0) -> np.ndarray:
    """max |g_i(q)| over uniformly sampled q within the limits (±π where unbounded)."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.q_min), robot.q_min, -math.pi)
    hi = np.where(np.isfinite(robot.q_max), robot.q_max, math.pi)
    Q = rng.uniform(lo, hi, size=(samples, robot.n)).T
    G = np.asarray(robot.g.map(samples)(Q))
    return np.abs(G).max(axis=1)


def render(robot: Robot, payload: float = 1.0) -> str:
    lines = []
    chain = robot.chain
    lines.append(f"robot  {robot.name}   ({robot.urdf_path})")
    lines.append(f"chain  {robot.base_link} → {robot.tip_link}, {robot.n} joints"
                 + (f"; config {robot.config.path}" if robot.config.path else "; no config"))
    lines.append("")
    head = (f"{'#':>2} {'joint':<16}{'axis (base, q=0)':<22}{'q_min°':>7}{'q_max°':>7}"
            f"{'qd_max':>7}{'τ_max':>7}{'gear':>6}{'armature':>9}{'coulomb':>8}{'viscous':>8}"
            f"{'mass':>7}")
    lines.append(head)
    lines.append(f"{'':>2} {'':<16}{'':<22}{'':>7}{'':>7}{'rad/s':>7}{'N·m':>7}{'':>6}"
                 f"{'kg·m²':>9}{'N·m':>8}{'N·m·s':>8}{'kg':>7}")
    S = robot.S
    for i, name in enumerate(robot.joint_names):
        axis = " ".join(f"{v:+.2f}" for v in S[:3, i])
        lines.append(
            f"{i + 1:>2} {name:<16}{axis:<22}{_deg(chain.q_min[i]):>7}{_deg(chain.q_max[i]):>7}"
            f"{chain.qd_max[i]:>7.2f}{chain.tau_max[i]:>7.1f}{robot.gear_ratio[i]:>6.0f}"
            f"{robot.armature[i]:>9.4f}{robot.coulomb[i]:>8.2f}{robot.viscous[i]:>8.2f}"
            f"{robot.masses[i]:>7.3f}")
    lines.append("")
    lines.append(f"moving mass {robot.masses.sum():.3f} kg;  reach {reach(robot):.3f} m "
                 "(second joint to tip, fully extended)")
    g0 = worst_gravity(robot)
    g1 = worst_gravity(robot.with_payload(payload))
    lines.append(f"gravity torque, worst case over the joint range, N·m "
                 f"(and with {payload:g} kg at the tip):")
    for i, name in enumerate(robot.joint_names):
        margin = g1[i] / chain.tau_max[i]
        lines.append(f"   {name:<16}{g0[i]:>8.2f}{g1[i]:>8.2f}   {100 * margin:5.1f} % of τ_max")
    stretched = robot.config.sections.get("robot", {}).get("stretched_pose")
    if stretched is not None:
        q = np.asarray(stretched, dtype=float)
        lines.append(f"gravity torque in the stretched pose q = {np.round(q, 4).tolist()}:")
        lines.append("   " + "  ".join(f"{v:7.2f}" for v in np.asarray(robot.g(q)).ravel()))
        lines.append(f"   with {payload:g} kg: " + "  ".join(
            f"{v:7.2f}" for v in np.asarray(robot.with_payload(payload).g(q)).ravel()))
    lines.append("")
    lines.append("generated functions (CasADi SX, after common-subexpression elimination):")
    for name, count in robot.op_counts().items():
        lines.append(f"   {name:<18}{count.ops:>6} ops  {count.trig:>3} sin/cos")
    return "\n".join(lines)
