#!/usr/bin/env python3
"""Real-time factor of the co-simulation: one 5 s run of the default arm at 1 kHz (the free
scenario's line, TvUDE), with a breakdown, against the usual glue.

  tvude   IK plan (generated C) + the plant FMU instantiated + the closed loop in C
          (host/templates/tvude_cosim.c: the FMU's fmi2 functions and the generated core's
          tvude_step called from C, one ctypes call a run)
  python  the same with the loop in Python (engine="python", the C loop's oracle)
  peer    the same closed loop glued the usual way: fmpy's FMU2Slave API (setReal, doStep,
          getReal) and the controller step evaluated by casadi.Function (CasADi's own VM)

Breakdown of ours (medians, µs per control step): the plant's fmi2DoStep alone and the
controller's tvude_step alone (each timed in a loop of ctypes calls, so each includes a
ctypes call's overhead), the IK plan, the FMU's instantiation, and the harness (the rest:
instantiation, FMI reads and writes, logging, the loop). `loop_realtime_factor` leaves the IK
plan out: what each run costs when runs share a plan (the experiment's three controllers,
a sweep's samples).

    python tools/bench_cosim.py [--reps 7] [--json FILE]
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
STEPS = 5000


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from tvude.codegen.controller import build_derive, build_step
    from tvude.codegen.model import load_robot
    from tvude.host.cosim import simulate
    from tvude.host.experiments import Settings, plan_setpoints, prepare
    from tvude.host.plant import PlantFMU

    robot = load_robot()
    settings = Settings(settle=0.0, duration=SECONDS, move_time=3.0)
    times: dict[str, list[float]] = {k: [] for k in (
        "total", "ik", "instantiate", "loop", "plant", "controller", "python_loop", "peer",
        "total_cpu", "loop_cpu")}
    with tempfile.TemporaryDirectory() as tmp:
        bench = prepare(robot, ["free"], ["tvude"], settings, Path(tmp))
        s = bench.settings

        def one_run(engine: str) -> tuple[float, float, float, float, float, float]:
            c0, t0 = time.thread_time(), time.perf_counter()
            sp, _ = plan_setpoints(robot, s, "free", bench.ik)
            t1 = time.perf_counter()
            with PlantFMU(bench.fmu, {"q0": sp.q[0]}) as plant:
                plant.set_input("payload_attached", False)
                c2, t2 = time.thread_time(), time.perf_counter()
                simulate(bench.lib, plant, "tvude", sp, bench.params.vector, engine=engine)
                c3, t3 = time.thread_time(), time.perf_counter()
            return (time.perf_counter() - t0, t1 - t0, t2 - t1, t3 - t2, time.thread_time() - c0,
                    c3 - c2)

        one_run("c")  # the loop library's first build or load is not the run's cost
        for _ in range(args.reps):
            total, ik, inst, loop, total_cpu, loop_cpu = one_run("c")
            for key, value in (("total", total), ("ik", ik), ("instantiate", inst),
                               ("loop", loop), ("total_cpu", total_cpu), ("loop_cpu", loop_cpu)):
                times[key].append(value)
            times["python_loop"].append(one_run("python")[3])
            with PlantFMU(bench.fmu, {"q0": np.asarray(s.q0)}) as plant:
                step, comp = plant.raw_do_step, plant.raw_comp
                t3 = time.perf_counter()
                t = 0.0
                for _k in range(STEPS):
                    step(comp, t, 1e-3, 1)
                    t += 1e-3
                times["plant"].append(time.perf_counter() - t3)
            ctl = bench.lib.controller()
            ctl.set_params(bench.params.vector)
            fn, args_c = bench.lib.dll.tvude_step, ctl._args
            t4 = time.perf_counter()
            for _k in range(STEPS):
                fn(*args_c)
            times["controller"].append(time.perf_counter() - t4)
        # the usual glue
        f = build_step(robot, "tvude")
        d = np.asarray(build_derive(robot)(bench.params.vector)).ravel()
        for _ in range(max(2, args.reps // 3)):
            sp, _ = plan_setpoints(robot, s, "free", bench.ik)
            t0 = time.perf_counter()
            peer_loop(bench, f, d, sp)
            times["peer"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    spread = {k: [min(v), max(v)] for k, v in times.items()}
    harness = med["total"] - med["ik"] - med["plant"] - med["controller"]
    rtf, rtf_peer = SECONDS / med["total"], SECONDS / med["peer"]
    rtf_loop = SECONDS / (med["total"] - med["ik"])
    rtf_python = SECONDS / (med["ik"] + med["instantiate"] + med["python_loop"])
    rtf_cpu = SECONDS / med["total_cpu"]  # this thread's CPU time: less of the machine's load

    def us(x: float) -> float:
        return 1e6 * x / STEPS

    print(f"default arm, {SECONDS:g} s at 1 kHz, TvUDE, free scenario (median of {args.reps}; "
          "min–max in brackets)")
    print(f"{'':<46}{'wall s':>9}{'real-time ×':>13}")
    rows = (("tvude: IK plan + FMU + loop in C", med["total"], rtf, spread["total"]),
            ("  the same, the IK plan shared", med["total"] - med["ik"], rtf_loop, None),
            ("python: the same, the loop in Python", SECONDS / rtf_python, rtf_python, None),
            ("peer: fmpy FMU2Slave API + casadi.Function", med["peer"], rtf_peer,
             spread["peer"]))
    for label, wall, factor, rng in rows:
        extra = f"  [{SECONDS / rng[1]:.0f}–{SECONDS / rng[0]:.0f}]" if rng else ""
        print(f"{label:<46}{wall:>9.4f}{factor:>13.1f}{extra}")
    print(f"breakdown (µs per step): plant {us(med['plant']):.2f}, controller "
          f"{us(med['controller']):.2f}, IK {us(med['ik']):.2f}, harness {us(harness):.2f} "
          f"(of which instantiation {us(med['instantiate']):.2f}); the loop in C "
          f"{us(med['loop']):.2f} per step, in Python {us(med['python_loop']):.2f}")
    print(f"ratio {med['total'] / med['peer']:.3f}; real-time factor {rtf:.1f} (target ≥ 200); "
          f"on this thread's CPU time {rtf_cpu:.1f}, the loop in C alone "
          f"{us(med['loop_cpu']):.2f} µs CPU per step")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "ratio": med["total"] / med["peer"], "peer": "fmpy FMU2Slave API + casadi.Function",
            "engine": "c", "realtime_factor": rtf, "peer_realtime_factor": rtf_peer,
            "loop_realtime_factor": rtf_loop, "python_engine_realtime_factor": rtf_python,
            "cpu_realtime_factor": rtf_cpu,
            "reps": args.reps, "medians_s": med, "min_max_s": spread,
            "breakdown_us_per_step": {
                "plant": us(med["plant"]), "controller": us(med["controller"]),
                "ik": us(med["ik"]), "harness": us(harness),
                "instantiate": us(med["instantiate"]), "loop_c": us(med["loop"]),
                "loop_python": us(med["python_loop"])}}, indent=2) + "\n")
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
