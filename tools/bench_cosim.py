#!/usr/bin/env python3
"""Real-time factor of the co-simulation: one 5 s run of the default arm at 1 kHz (the free
scenario's line, TvUDE), with a breakdown, against the usual glue.

  tvude   IK plan (generated C) + the plant FMU instantiated + the closed loop in C
          (host/sim/templates/tvude_cosim.c: the FMU's fmi2 functions and the generated core's
          tvude_step called from C, one ctypes call a run)
  python  the same with the loop in Python (engine="python", the C loop's oracle)
  peer    the same closed loop glued the usual way: fmpy's FMU2Slave API (setReal, doStep,
          getReal) and the controller step evaluated by casadi.Function (CasADi's own VM)

Breakdown of ours (medians, µs per control step): the plant's fmi2DoStep alone (the run's
torques replayed on a fresh instance started as the run's: the same trajectory) and the
controller's tvude_step alone (each called from C as the loop calls it, on the same FMU
and core: host/sim/cosim_loop.py's time_alone), the IK plan, the FMU's instantiation, and the
harness (the rest: instantiation, FMI reads and writes, events, logging, the loop). Wall
time and this thread's CPU time (the machine is shared: CPU time counts less of the others'
load). `loop_realtime_factor` leaves the IK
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
from contextlib import contextmanager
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
    from tvude.host.sim.bench import Settings, plan_setpoints, prepare
    from tvude.host.sim.cosim import simulate
    from tvude.host.sim.cosim_loop import time_alone
    from tvude.host.sim.plant_fmu import PlantFMU

    robot = load_robot()
    settings = Settings(settle=0.0, duration=SECONDS, move_time=3.0)
    wall: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}  # this thread's CPU time: less of the shared machine's load

    @contextmanager
    def timed(key: str):
        c0, t0 = time.thread_time(), time.perf_counter()
        yield
        wall.setdefault(key, []).append(time.perf_counter() - t0)
        cpu.setdefault(key, []).append(time.thread_time() - c0)

    with tempfile.TemporaryDirectory() as tmp:
        bench = prepare(robot, ["free"], ["tvude"], settings, Path(tmp))
        s = bench.settings

        def one_run(engine: str, prefix: str):
            with timed(prefix + "total"):
                with timed(prefix + "ik"):
                    sp, _ = plan_setpoints(robot, s, "free", bench.ik)
                with timed(prefix + "instantiate"):
                    plant = PlantFMU(bench.fmu, {"q0": sp.q[0]})
                with plant:
                    plant.set_input("payload_attached", False)
                    with timed(prefix + "loop"):
                        run = simulate(bench.lib, plant, "tvude", sp, bench.params.vector,
                                       engine=engine)
            return sp, run

        one_run("c", "warm-up ")  # the loop library's first build or load is not a run's cost
        for _ in range(args.reps):
            sp, run = one_run("c", "")
            one_run("python", "python ")
            ctl = bench.lib.controller()
            ctl.set_params(bench.params.vector)
            with PlantFMU(bench.fmu, {"q0": sp.q[0]}) as plant:  # the run's, replayed
                plant.set_input("payload_attached", False)
                alone = time_alone(plant, ctl, sp.q[0], 1e-3, STEPS, run.signals["tau"])
            for key, (w, c) in alone.items():
                wall.setdefault(key, []).append(w)
                cpu.setdefault(key, []).append(c)
        # the usual glue
        f = build_step(robot, "tvude")
        d = np.asarray(build_derive(robot)(bench.params.vector)).ravel()
        for _ in range(max(2, args.reps // 3)):
            sp, _ = plan_setpoints(robot, s, "free", bench.ik)
            with timed("peer"):
                peer_loop(bench, f, d, sp)
    med = {k: statistics.median(v) for k, v in wall.items() if not k.startswith("warm-up")}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items() if not k.startswith("warm-up")}
    spread = {k: [min(v), max(v)] for k, v in wall.items() if not k.startswith("warm-up")}

    def breakdown(m: dict[str, float]) -> dict[str, float]:
        us = {k: 1e6 * m[k] / STEPS for k in ("plant", "controller", "ik", "instantiate")}
        us["harness"] = 1e6 * (m["total"] - m["ik"] - m["plant"] - m["controller"]) / STEPS
        us["loop_c"], us["loop_python"] = (1e6 * m[k] / STEPS for k in ("loop", "python loop"))
        return us

    rtf, rtf_peer = SECONDS / med["total"], SECONDS / med["peer"]
    rtf_loop = SECONDS / (med["total"] - med["ik"])
    rtf_python = SECONDS / med["python total"]
    rtf_cpu, rtf_loop_cpu = SECONDS / med_cpu["total"], SECONDS / (med_cpu["total"] -
                                                                   med_cpu["ik"])
    b, b_cpu = breakdown(med), breakdown(med_cpu)
    print(f"default arm, {SECONDS:g} s at 1 kHz, TvUDE, free scenario (median of {args.reps}; "
          "min–max in brackets)")
    print(f"{'':<46}{'wall s':>9}{'real-time ×':>13}{'on CPU time':>13}")
    rows = (("tvude: IK plan + FMU + loop in C", "total", rtf, rtf_cpu),
            ("  the same, the IK plan shared", None, rtf_loop, rtf_loop_cpu),
            ("python: the same, the loop in Python", "python total", rtf_python,
             SECONDS / med_cpu["python total"]),
            ("peer: fmpy FMU2Slave API + casadi.Function", "peer", rtf_peer,
             SECONDS / med_cpu["peer"]))
    for label, key, factor, factor_cpu in rows:
        extra = (f"  [{SECONDS / spread[key][1]:.0f}–{SECONDS / spread[key][0]:.0f}]"
                 if key else "")
        wall_s = med[key] if key else SECONDS / factor
        print(f"{label:<46}{wall_s:>9.4f}{factor:>13.1f}{factor_cpu:>13.1f}{extra}")
    for what, u in (("wall", b), ("CPU", b_cpu)):
        print(f"breakdown, {what} µs per step: plant {u['plant']:.2f}, controller "
              f"{u['controller']:.2f}, IK {u['ik']:.2f}, harness {u['harness']:.2f} (of which "
              f"instantiation {u['instantiate']:.2f}); the whole loop in C {u['loop_c']:.2f}, "
              f"in Python {u['loop_python']:.2f}")
    print(f"ratio {med['total'] / med['peer']:.3f}; real-time factor {rtf:.1f} (target ≥ 200)")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "ratio": med["total"] / med["peer"], "peer": "fmpy FMU2Slave API + casadi.Function",
            "engine": "c", "realtime_factor": rtf, "peer_realtime_factor": rtf_peer,
            "loop_realtime_factor": rtf_loop, "python_engine_realtime_factor": rtf_python,
            "cpu_realtime_factor": rtf_cpu, "cpu_loop_realtime_factor": rtf_loop_cpu,
            "reps": args.reps, "medians_s": med, "cpu_medians_s": med_cpu, "min_max_s": spread,
            "breakdown_us_per_step": b, "cpu_breakdown_us_per_step": b_cpu}, indent=2) + "\n")
    return 0


def peer_loop(bench, f, d, sp) -> None:
    """The closed loop through fmpy's high-level API and CasADi's evaluation of the step."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from tvude.codegen.controller import state_size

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
        x = np.zeros(state_size(n))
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
