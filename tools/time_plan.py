#!/usr/bin/env python3
"""Wall and CPU time of one IK plan of the default bench run (tools/bench_cosim.py's: default
arm, the free scenario, 5 s at 1 kHz, no settle): `plan_setpoints` warmed once, then timed
`--reps` times; medians, and the load average at the start and the end.

    python tools/time_plan.py [--reps 40] [--profile N]

`--profile N` prints cProfile's N costliest functions (cumulative) over the timed plans.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--profile", type=int, default=0)
    args = ap.parse_args()
    from tvude.codegen.model import load_robot
    from tvude.host.sim.bench import Settings, plan_setpoints, prepare

    robot = load_robot()
    with tempfile.TemporaryDirectory() as tmp:
        bench = prepare(robot, ["free"], ["tvude"],
                        Settings(settle=0.0, duration=5.0, move_time=3.0), Path(tmp))
        plan_setpoints(robot, bench.settings, "free", bench.ik)   # warm
        load0 = os.getloadavg()[0]
        wall, cpu = [], []
        for _ in range(args.reps):
            w, c = time.perf_counter(), time.process_time()
            plan_setpoints(robot, bench.settings, "free", bench.ik)
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
        load1 = os.getloadavg()[0]
        print(f"plan: wall median {statistics.median(wall) * 1e3:.2f} ms (min "
              f"{min(wall) * 1e3:.2f}), CPU median {statistics.median(cpu) * 1e3:.2f} ms, "
              f"{args.reps} plans; load average {load0:.2f} -> {load1:.2f}")
        if args.profile:
            import cProfile
            import pstats

            pr = cProfile.Profile()
            pr.enable()
            for _ in range(args.reps):
                plan_setpoints(robot, bench.settings, "free", bench.ik)
            pr.disable()
            pstats.Stats(pr).sort_stats("cumulative").print_stats(args.profile)


if __name__ == "__main__":
    main()
