#!/usr/bin/env python3
"""Real-time factor of the co-simulation: one 5 s run of the default arm at 1 kHz (the free
scenario's line, TvUDE), with a breakdown, against the usual glue.

  tvude   IK plan (generated C) + the pointer-only loop of host/cosim.py: FMU through its raw
          C functions, the generated C core through ctypes
  peer    the same closed loop glued the usual way: fmpy's FMU2Slave API (setReal, doStep,
          getReal) and the controller step evaluated by casadi.Function (CasADi's own VM)

Breakdown of ours (medians): the plant's fmi2DoStep alone, the controller's tvude_step alone,
the IK plan, and the harness (the rest: the loop, FMI reads and writes, logging).

    python tools/bench_cosim.py [--reps 5] [--json FILE]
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from tvude.codegen.controller import build_derive, build_step
    from tvude.codegen.model import load_robot
    from tvude.host.cosim import simulate
    from tvude.host.experiments import Settings, plan_setpoints, prepare
    from tvude.host.plant import PlantFMU

    robot = load_robot()
    settings = Settings(settle=0.0, duration=SECONDS, move_time=3.0)
    with tempfile.TemporaryDirectory() as tmp:
        bench = prepare(robot, ["free"], ["tvude"], settings, Path(tmp))
        s = bench.settings
        total, ik, plant_only, ctl_only, peer = [], [], [], [], []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            sp, _ = plan_setpoints(robot, s, "free", bench.ik)
            t1 = time.perf_counter()
            with PlantFMU(bench.fmu, {"q0": sp.q[0]}) as plant:
                plant.set_input("payload_attached", False)
                simulate(bench.lib, plant, "tvude", sp, bench.params.vector)
            t2 = time.perf_counter()
            ik.append(t1 - t0)
            total.append(t2 - t0)
            K = len(sp.t)
            with PlantFMU(bench.fmu, {"q0": sp.q[0]}) as plant:
                step, comp = plant.raw_do_step, plant.raw_comp
                t3 = time.perf_counter()
                t = 0.0
                for _k in range(K):
                    step(comp, t, 1e-3, 1)
                    t += 1e-3
                plant_only.append(time.perf_counter() - t3)
            ctl = bench.lib.controller()
            ctl.set_params(bench.params.vector)
            fn, args_c = bench.lib.dll.tvude_step, ctl._args
            t4 = time.perf_counter()
            for _k in range(K):
                fn(*args_c)
            ctl_only.append(time.perf_counter() - t4)
        # the usual glue
        f = build_step(robot, "tvude")
        d = np.asarray(build_derive(robot)(bench.params.vector)).ravel()
        for _ in range(max(2, args.reps // 2)):
            sp, _ = plan_setpoints(robot, s, "free", bench.ik)
            t0 = time.perf_counter()
            peer_loop(bench, f, d, sp)
            peer.append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in (("total", total), ("ik", ik),
                                                 ("plant", plant_only), ("controller", ctl_only),
                                                 ("peer", peer))}
    harness = med["total"] - med["ik"] - med["plant"] - med["controller"]
    rtf, rtf_peer = SECONDS / med["total"], SECONDS / med["peer"]
    print(f"default arm, {SECONDS:g} s at 1 kHz, TvUDE, free scenario (median of {args.reps})")
    print(f"{'':<44}{'wall s':>9}{'real-time ×':>13}")
    print(f"{'tvude: IK plan + pointer-only loop':<44}{med['total']:>9.3f}{rtf:>13.1f}")
    print(f"{'peer: fmpy FMU2Slave API + casadi.Function':<44}{med['peer']:>9.3f}"
          f"{rtf_peer:>13.1f}")
    print(f"breakdown (µs per step): plant {1e6 * med['plant'] / 5000:.2f}, controller "
          f"{1e6 * med['controller'] / 5000:.2f}, IK {1e6 * med['ik'] / 5000:.2f}, harness "
          f"{1e6 * harness / 5000:.2f}")
    print(f"ratio {med['total'] / med['peer']:.3f}; real-time factor {rtf:.1f} (target ≥ 50)")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "ratio": med["total"] / med["peer"], "peer": "fmpy FMU2Slave API + casadi.Function",
            "realtime_factor": rtf, "peer_realtime_factor": rtf_peer,
            "medians_s": med, "breakdown_us_per_step": {
                "plant": 1e6 * med["plant"] / 5000, "controller": 1e6 * med["controller"] / 5000,
                "ik": 1e6 * med["ik"] / 5000, "harness": 1e6 * harness / 5000}}, indent=2) + "\n")
    return 0


def peer_loop(bench, f, d, sp) -> None:
    """The closed loop through fmpy's high-level API and CasADi's evaluation of the step."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(bench.fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    n = bench.robot.n
    names = [f"{fam}[{i + 1}]" for fam in ("q_meas", "qd_meas") for i in range(n)]
    out_vr = [vr[k] for k in names]
    tau_vr = [vr[f"tau[{i + 1}]"] for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        extract(str(bench.fmu), tmp)
        s = FMU2Slave(guid=md.guid, unzipDirectory=tmp,
                      modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate()
        s.setupExperiment(startTime=0)
        s.enterInitializationMode()
        s.setReal([vr[f"q0[{i + 1}]"] for i in range(n)], list(sp.q[0]))
        s.setBoolean([vr["payload_attached"]], [False])
        s.exitInitializationMode()
        x = np.zeros(7 * n + 1)
        p = bench.params.vector
        t = 0.0
        for k in range(len(sp.t)):
            y = np.array(s.getReal(out_vr))
            tau, x_next, _diag = f(y[:n], y[n:], sp.q[k], sp.qd[k], sp.qdd[k], x, p, d)
            x = np.asarray(x_next).ravel()
            s.setReal(tau_vr, list(np.asarray(tau).ravel()))
            s.doStep(t, 1e-3)
            t += 1e-3
        s.terminate()
        s.freeInstance()



if __name__ == "__main__":
    sys.exit(main())
