#!/usr/bin/env python3
"""µs of CPU per simulated millisecond: the plant FMU against MuJoCo (RK4, the same step).

MuJoCo steps an equivalent 6-hinge arm written from our loader's numbers (the true arm's
bodies, armature, viscous damping, Coulomb friction as `frictionloss`), with its RK4
integrator at the FMU's internal step. Both run 5 s. Reported:

  model        the integration alone: one fmi2DoStep of 5 s for the FMU (5 000 internal RK4
               steps in C); `mujoco.rollout` (C) for MuJoCo
  loop         a Python loop of 1 ms steps: our raw ctypes path (host/sim/plant_fmu.py) with the
               torque set and q, qd read each step; mj_step with ctrl and qpos/qvel read
  fmpy API     the same loop through fmpy's FMU2Slave.setReal/doStep/getReal, to state what
               the fmpy layer costs on its own

    python tools/bench_plant.py [--friction on|off] [--reps 7] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SECONDS = 5.0
STEP = 1e-3


def mjcf(robot, values, friction: bool) -> str:
    from scipy.spatial.transform import Rotation
    from tvude.fmu.plant import true_robot

    truth = true_robot(robot, values, payload=True)
    chain = truth.chain
    parts, close = [], []
    for i, (X, a, body) in enumerate(zip(chain.X, chain.axes, chain.bodies, strict=True)):
        qw = Rotation.from_matrix(X[:3, :3]).as_quat(scalar_first=True)
        m = float(body.m)
        c = np.asarray(body.h) / m
        Ic = np.asarray(body.I) - m * (c @ c * np.eye(3) - np.outer(c, c))
        full = " ".join(f"{v:.12g}" for v in (Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1],
                                               Ic[0, 2], Ic[1, 2]))
        fl = values["coulomb"][i] if friction else 0.0
        damp = values["viscous"][i] if friction else 0.0
        parts.append(
            f'<body name="b{i}" pos="{" ".join(f"{v:.12g}" for v in X[:3, 3])}" '
            f'quat="{" ".join(f"{v:.12g}" for v in qw)}">'
            f'<joint name="j{i}" type="hinge" axis="{" ".join(f"{v:.12g}" for v in a)}" '
            f'armature="{truth.armature[i]:.12g}" damping="{damp:.12g}" '
            f'frictionloss="{fl:.12g}" limited="false"/>'
            f'<inertial pos="{" ".join(f"{v:.12g}" for v in c)}" mass="{m:.12g}" '
            f'fullinertia="{full}"/>')
        close.append("</body>")
    motors = "".join(f'<motor joint="j{i}" gear="1" ctrllimited="false"/>'
                     for i in range(robot.n))
    return (f'<mujoco model="tvude_arm"><option timestep="{values["internal_step"]:g}" '
            f'integrator="RK4" gravity="0 0 -9.81"/><worldbody>{"".join(parts)}'
            f'{"".join(close)}</worldbody><actuator>{motors}</actuator></mujoco>')


def bench_fmu(fmu: Path, params: dict, tau: np.ndarray, reps: int) -> dict:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from tvude.host.sim.plant_fmu import PlantFMU

    steps = int(round(SECONDS / STEP))
    model, loop, api = [], [], []
    for _ in range(reps):
        with PlantFMU(fmu, params) as p:
            p.set_torque(tau)
            t0 = time.process_time()
            p.step(SECONDS)
            model.append((time.process_time() - t0) / (SECONDS * 1e3) * 1e6)
        with PlantFMU(fmu, params) as p:
            t0 = time.process_time()
            for _ in range(steps):
                p.set_torque(tau)
                p.step()
                p.get("q")
                p.get("qd")
            loop.append((time.process_time() - t0) / (SECONDS * 1e3) * 1e6)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    n = len(tau)
    tau_vr = [vr[f"tau[{i + 1}]"] for i in range(n)]
    out_vr = [vr[f"q[{i + 1}]"] for i in range(n)] + [vr[f"qd[{i + 1}]"] for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        extract(str(fmu), tmp)
        for _ in range(max(3, reps // 2)):
            s = FMU2Slave(guid=md.guid, unzipDirectory=tmp,
                          modelIdentifier=md.coSimulation.modelIdentifier)
            s.instantiate()
            s.setupExperiment(startTime=0)
            s.enterInitializationMode()
            for name, value in params.items():
                names = [name] if name in vr else [f"{name}[{i + 1}]" for i in range(n)]
                vals = list(np.broadcast_to(value, (len(names),)))
                if isinstance(value, bool):
                    s.setBoolean([vr[k] for k in names], [bool(v) for v in vals])
                else:
                    s.setReal([vr[k] for k in names], [float(v) for v in vals])
            s.exitInitializationMode()
            t0 = time.process_time()
            t = 0.0
            for _ in range(steps):
                s.setReal(tau_vr, list(tau))
                s.doStep(t, STEP)
                s.getReal(out_vr)
                t += STEP
            api.append((time.process_time() - t0) / (SECONDS * 1e3) * 1e6)
            s.terminate()
            s.freeInstance()
    return {"model": statistics.median(model), "loop": statistics.median(loop),
            "fmpy_api": statistics.median(api)}


def bench_mujoco(xml: str, q0, tau, reps: int) -> dict:
    import mujoco
    from mujoco import rollout

    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    steps = int(round(SECONDS / m.opt.timestep))
    model, loop = [], []
    for _ in range(reps):
        d.qpos[:], d.qvel[:] = q0, 0
        mujoco.mj_forward(m, d)
        state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
        mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        ctrl = np.tile(tau, (1, steps, 1))
        t0 = time.process_time()
        rollout.rollout(m, d, state[None, :], ctrl)
        model.append((time.process_time() - t0) / (SECONDS * 1e3) * 1e6)
        d.qpos[:], d.qvel[:] = q0, 0
        t0 = time.process_time()
        for _ in range(steps):
            d.ctrl[:] = tau
            mujoco.mj_step(m, d)
            d.qpos.copy()
            d.qvel.copy()
        loop.append((time.process_time() - t0) / (SECONDS * 1e3) * 1e6)
    return {"model": statistics.median(model), "loop": statistics.median(loop)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--friction", choices=("on", "off"), default="on")
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from tvude.codegen.model import load_robot
    from tvude.fmu.package import build_fmu
    from tvude.fmu.plant import plant_values, true_robot

    robot = load_robot()
    values = plant_values(robot)
    friction = args.friction == "on"
    q0 = np.array([0.3, 0.7, -0.9, 0.4, 0.6, -0.2])
    # hold against gravity plus a push, so the arm moves and the joints slide
    tau = np.asarray(true_robot(robot, values, payload=True).g(q0)).ravel() \
        + np.array([2.0, 1.5, -1.0, 0.8, 0.6, 0.5])
    params = {"q0": q0, "friction": friction, "noise_q": 0.0, "noise_qd": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        fmu = build_fmu(robot, Path(tmp) / "plant.fmu", values)
        ours = bench_fmu(fmu, params, tau, args.reps)
    peer = bench_mujoco(mjcf(robot, values, friction), q0, tau, args.reps)
    ratio = ours["model"] / peer["model"]
    print(f"default arm, 5 s at {STEP * 1e3:g} ms, RK4, friction {args.friction}; "
          f"µs of CPU per simulated ms (median of {args.reps})")
    print(f"{'':<34}{'model':>10}{'python loop':>14}")
    print(f"{'tvude plant FMU':<34}{ours['model']:>10.2f}{ours['loop']:>14.2f}")
    print(f"{'MuJoCo (RK4)':<34}{peer['model']:>10.2f}{peer['loop']:>14.2f}")
    print(f"{'FMU through the fmpy API':<34}{'':>10}{ours['fmpy_api']:>14.2f}")
    print(f"ratio {ratio:.3f} (model; target ≤ 1.0); loop ratio "
          f"{ours['loop'] / peer['loop']:.3f}; fmpy API overhead "
          f"{ours['fmpy_api'] - ours['loop']:.2f} µs per step over the raw calls")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "ratio": ratio, "peer": "mujoco RK4 (rollout), same arm and step",
            "ours_us_per_ms": ours, "peer_us_per_ms": peer, "friction": friction,
            "loop_ratio": ours["loop"] / peer["loop"]}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
