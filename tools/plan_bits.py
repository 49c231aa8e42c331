#!/usr/bin/env python3
"""Digests of IK plans, to show that a change to the planning code keeps them bit for bit.

Plans every move below (default arm, UR5, panda; the QP and clamping; `run` and step by step;
limits binding, a singularity, an unreachable target, joint moves between Cartesian ones, a
Cartesian hold; the experiments' free, static and transient setpoints, with and without the
settle hold) and writes one SHA-256 an array (its dtype, shape and bytes) to a JSON file, or
compares with one written before:

    python tools/plan_bits.py --write before.json          # on the code before
    python tools/plan_bits.py --compare before.json        # on the code after: exit 1 on a change

To run the code before without checking it out: `git archive <commit> | tar -x -C DIR`, then
this script with PYTHONPATH=DIR/pkg where DIR/pkg/tvude/{codegen,host,fmu,firmware} link to
DIR's folders (the package's layout, pyproject.toml's package-dir).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

# tests/helpers.py: the example arms (UR5, Panda) the tests load, so the plans are the same arms
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

PLAN_FIELDS = ("t", "q_des", "qd_des", "qdd_des", "status", "err", "sigma", "segment")


def digest(a) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def robots() -> dict:
    from helpers import PANDA, UR5, example_robot
    from tvude.codegen.model import load_robot

    return {"default": load_robot(), "ur5": load_robot(example_robot(UR5), snap_angle=0),
            "panda": load_robot(example_robot(PANDA))}


def moves(robot):
    """(name, q0, trajectory, planner options) of the moves planned on `robot`."""
    from tvude.host.motion.trajectory import CartesianLine, Hold, JointMove, Trajectory
    from tvude.host.sim.bench import generic_q0

    q0 = np.asarray(generic_q0(robot))
    T0 = np.asarray(robot.fk(q0), dtype=float)
    n = robot.n
    elbow, j1 = robot.q_max.copy(), robot.q_max.copy()
    elbow[min(2, n - 1)], j1[0] = q0[min(2, n - 1)] + 0.05, q0[0] + 0.05
    out = []

    def line(d, **kw):
        return CartesianLine(T0, T0[:3, 3] + np.asarray(d), **kw)

    out.append(("free line", q0, Trajectory([line([0.10, -0.15, -0.10]), Hold(0.3)]), {}))
    out.append(("position limit", q0, Trajectory([line([-0.2, 0.05, -0.1]), Hold(0.2)]),
                {"q_max": elbow}))
    out.append(("joint 1 limit", q0, Trajectory([line([0.0, 0.2, 0.0]), Hold(0.2)]),
                {"q_max": j1}))
    out.append(("velocity limit", q0, Trajectory([line([-0.15, -0.05, -0.2], duration=0.4),
                                                  Hold(0.2)]), {"qd_max": 0.6}))
    out.append(("acceleration limit", q0, Trajectory([line([0.1, 0.1, 0.0], duration=0.3)]),
                {"qdd_max": 2.0}))
    out.append(("unreachable", q0, Trajectory([line([1.5, 0.0, 0.0], duration=1.0),
                                               Hold(0.3)]), {}))
    R1 = T0[:3, :3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T1 = T0.copy()
    T1[:3, :3], T1[:3, 3] = R1, T0[:3, 3] + [0.05, 0.0, 0.05]
    out.append(("turn, trapezoidal", q0, Trajectory([
        CartesianLine(T0, T1, profile="trapezoidal"), Hold(0.25, pose=T1)]), {}))
    q1 = q0 + 0.1
    out.append(("joint, line, joint", q0, Trajectory([
        JointMove(q0, q1, duration=0.3), Hold(0.1),
        CartesianLine.from_robot(robot, q1, np.asarray(robot.fk(q1))[:3, 3] + [0.0, 0.0, 0.05],
                                 duration=0.4),
        JointMove(q1, q0, duration=1.0)]), {}))
    out.append(("start outside", np.where(np.arange(n) == 1, robot.q_max + 0.02, q0)
                if np.isfinite(robot.q_max[1]) else q0,
                Trajectory([Hold(0.3, pose=np.asarray(robot.fk(
                    np.where(np.arange(n) == 1, robot.q_max + 0.02, q0)), dtype=float))]), {}))
    return out


def plans(robot, name: str) -> dict[str, str]:
    from tvude.host.motion.cartesian_ik import CartesianIK, ClampingIK
    from tvude.host.sim.bench import Settings, experiment_defaults, plan_setpoints

    got: dict[str, str] = {}
    for move, q0, traj, limits in moves(robot):
        t, seg = traj.grid(1000.0)
        for i in range(len(traj.segments)):  # the references the IK is given
            samples = traj.sample_segment(i, t[seg == i])
            for f in ("t", "T", "V", "A") if hasattr(samples, "T") else ("t", "q", "qd", "qdd"):
                got[f"{name}/{move}/samples {i}/{f}"] = digest(getattr(samples, f))
        for cls in (CartesianIK, ClampingIK):
            ik = cls(robot, 1000.0, **limits)
            plan = ik.run(traj, q0)
            key = f"{name}/{move}/{cls.__name__}"
            for f in PLAN_FIELDS:
                got[f"{key}/{f}"] = digest(getattr(plan, f))
            got[f"{key}/messages"] = hashlib.sha256("\n".join(plan.messages).encode()
                                                    ).hexdigest()
            got[f"{key}/final_error"] = digest(np.array(plan.final_error))
        if move in ("free line", "position limit", "turn, trapezoidal"):
            ik = CartesianIK(robot, 1000.0, **limits)
            ik.reset(q0)
            t, _ = traj.grid(1000.0)
            rows = []
            for tk in t:
                q, qd, qdd, status = ik.follow(traj.sample(float(tk)))
                rows.append(np.concatenate([q, qd, qdd, [status]]))
            got[f"{name}/{move}/steps"] = digest(np.array(rows))
    for settle in (0.0, 0.25):
        s = experiment_defaults(robot, Settings(settle=settle, duration=2.0, move_time=1.2))
        ik = CartesianIK(robot, rate_hz=s.rate)
        for scenario in ("free", "static", "transient"):
            sp, messages = plan_setpoints(robot, s, scenario, ik)
            key = f"{name}/experiment {scenario} settle {settle}"
            for f in ("t", "q", "qd", "qdd"):
                got[f"{key}/{f}"] = digest(getattr(sp, f))
            got[f"{key}/messages"] = hashlib.sha256("\n".join(messages).encode()).hexdigest()
    s = experiment_defaults(robot, Settings(settle=0.0, duration=5.0, move_time=3.0))
    sp, _ = plan_setpoints(robot, replace(s), "free", CartesianIK(robot, rate_hz=s.rate))
    for f in ("t", "q", "qd", "qdd"):
        got[f"{name}/bench free/{f}"] = digest(getattr(sp, f))
    return got


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", type=Path, help="write the digests to this JSON file")
    g.add_argument("--compare", type=Path, help="compare with the digests in this JSON file")
    args = ap.parse_args()
    got: dict[str, str] = {}
    for name, robot in robots().items():
        got.update(plans(robot, name))
    if args.write:
        args.write.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"{len(got)} digests written to {args.write}")
        return 0
    want = json.loads(args.compare.read_text())
    changed = sorted(k for k in want.keys() | got.keys() if want.get(k) != got.get(k))
    for k in changed:
        print(f"differs: {k}")
    print(f"{len(got)} digests, {len(want)} before: {len(changed)} differ")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
