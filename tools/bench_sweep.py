#!/usr/bin/env python3
"""Speed-up of `tvude sweep` on a LocalCluster over one process: the same Monte-Carlo of an
experiment (default: the transient, three controllers) run serially in this process and on a
LocalCluster of `--workers` processes; the tables must be identical. The serial time is
this process's build (core, FMU, IK per rate; timed apart) plus its runs; the cluster's is
the wall time to the last result, the cluster's start and every worker's build included. On a
shared machine the load average (printed) says how far the wall times can be trusted.

    python tools/bench_sweep.py [--samples 500] [--serial-samples N] [--workers 2]
                                [--json FILE]

`--serial-samples` < samples times the serial run on the first N samples only and
extrapolates its steady per-sample time (said so in the output). `--json FILE` writes
`ratio` (the cluster's time over one process's: lower is better; 1 / `speedup`), `peer`, and
both totals (`cluster.total_s`, `serial.total_s`) with the rest.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=500)
    ap.add_argument("--serial-samples", type=int, default=None)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scenario", default="transient")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from tvude.host.study.sweep import (
        Study,
        design,
        evaluate_chunk,
        rate_bench,
        run_sweep,
        sorted_rows,
        to_table,
    )

    study = Study(args.scenario)
    samples = design(study, args.samples, args.seed)
    n_serial = min(args.serial_samples or args.samples, args.samples)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    for rate in sorted({s["rate"] for s in samples}):
        rate_bench(study, rate)  # this process's builds, timed apart
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    c1 = time.process_time()
    serial_rows = evaluate_chunk(study, samples[:n_serial])
    serial_steady = (time.perf_counter() - t1) / n_serial
    serial_cpu = (time.process_time() - c1) / n_serial
    serial_total = build + serial_steady * args.samples
    cluster = run_sweep(study, samples, workers=args.workers)
    same = (to_table(sorted_rows(serial_rows, study)).equals(to_table(cluster.rows))
            if n_serial == args.samples else None)
    out = {"ratio": cluster.seconds / serial_total,
           "peer": "the same samples serially in one process (tvude.host.study.sweep."
                   "evaluate_chunk, its build included)",
           "scenario": args.scenario, "samples": args.samples, "controllers": 3,
           "workers": cluster.workers, "cpus": os.cpu_count(),
           "load_average": [load_before, os.getloadavg()[0]],  # a shared machine's, 1 min
           "serial": {"build_s": build, "per_sample_s": serial_steady,
                      "cpu_per_sample_s": serial_cpu,
                      "samples_timed": n_serial, "total_s": serial_total,
                      "extrapolated": n_serial < args.samples},
           "cluster": {"total_s": cluster.seconds, "per_sample_s": cluster.seconds
                       / args.samples},
           "speedup": serial_total / cluster.seconds, "tables_identical": same}
    print(f"{args.scenario}, {args.samples} samples of 3 controllers; load average "
          f"{load_before:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'':<44}{'total s':>9}{'s/sample':>10}")
    print(f"{'tvude sweep: LocalCluster of ' + str(cluster.workers):<44}"
          f"{cluster.seconds:>9.2f}{cluster.seconds / args.samples:>10.3f}")
    serial_label = "peer: one process" + (
        f" ({n_serial} timed, extrapolated)" if n_serial < args.samples else "")
    print(f"{serial_label:<44}{serial_total:>9.2f}{serial_steady:>10.3f}  "
          f"(build {build:.1f} s)")
    print(f"ratio {out['ratio']:.3f} (cluster / one process; speed-up {out['speedup']:.2f}x); "
          f"tables identical: {same}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
