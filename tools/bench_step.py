#!/usr/bin/env python3
"""ns per control step: the generated core (TvUDE step, C) against Pinocchio (C++).

Pinocchio computes the same model quantities one step needs — crba, computeCoriolisMatrix,
computeGeneralizedGravity and the mat-vecs M ż + C z + g, P = M q̇, H = −Cᵀq̇ + g — on exactly
our chain (written from our loader's numbers, so both models are the same); our side runs the
whole `tvude_step` (input guards, UDE, gain, torque law, saturation). Both in one C++ program,
alternating, so they share the machine's state. Pinocchio is built -O3 -DNDEBUG against the
`pin` wheel's headers; the core -O2 -ffp-contract=off as shipped. The shipped core (Slotine–Li
C in the torque law) gives the ratio; the core built with the Christoffel C — Pinocchio's C —
is measured beside it. The Cortex-M7 instruction count (QEMU, exact) is added when the cross
toolchain is installed.

    python tools/bench_step.py [--robot URDF] [--reps 15] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))   # m7_count.py, beside this file


def chain_text(robot) -> str:
    rows = [str(robot.n)]
    for X, a, body, arm in zip(robot.chain.X, robot.chain.axes, robot.chain.bodies,
                               robot.armature, strict=True):
        code = next((k for k in range(3) if np.array_equal(a, np.eye(3)[k])), 3)
        vals = [code, *a, *X[:3, :3].ravel(), *X[:3, 3], body.m, *body.h, *body.I.ravel(), arm]
        rows.append(" ".join(repr(float(v)) for v in vals))
    return "\n".join(rows) + "\n"


# what pinocchio's CMake config adds for its joint variant
SHIPPED = "slotine-li"  # the core's default factorisation of C (`tvude codegen --coriolis`)
PIN_DEFINES = ["-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
               "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30"]


def build(cores: dict[str, Path], work: Path, native: bool = False) -> dict[str, Path]:
    """One benchmark program per core (the C++ side compiled once: the cores share their API
    and layout, only the generated steps differ)."""
    site = Path(sysconfig.get_paths()["purelib"])
    prefix = site / "cmeel.prefix"
    eigen = site / "casadi/include/eigen3"
    first = next(iter(cores.values()))
    bench_obj = work / "step_bench.o"
    subprocess.run(["g++", "-std=c++17", "-O3", "-DNDEBUG", *PIN_DEFINES,
                    *(["-march=native", "-w"] if native else []), f"-I{prefix / 'include'}",
                    f"-I{eigen}", f"-I{first}", "-c", str(HERE / "bench/step_bench.cpp"),
                    "-o", str(bench_obj)], check=True)
    exes = {}
    for name, core in cores.items():
        objs = []
        for src in ("tvude_gen.c", "tvude.c"):
            obj = work / f"{name}_{src}.o"
            flags = ["-O3", "-march=native"] if native else ["-O2"]
            subprocess.run(["gcc", "-std=c99", *flags, "-ffp-contract=off", "-c",
                            str(core / src), "-o", str(obj)], check=True)
            objs.append(str(obj))
        exes[name] = work / f"step_bench_{name}"
        subprocess.run(["g++", str(bench_obj), *objs, "-o", str(exes[name]),
                        f"-L{prefix / 'lib'}", "-lpinocchio_default",
                        f"-Wl,-rpath,{prefix / 'lib'}"], check=True)
    return exes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=None)
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--json", default=None)
    ap.add_argument("--native", action="store_true",
                    help="both sides -O3 -march=native (default: the core -O2 as shipped, "
                         "Pinocchio -O3)")
    args = ap.parse_args(argv)
    from tvude.codegen.core import generate_core
    from tvude.codegen.model import load_robot
    from tvude.codegen.params import controller_params
    from tvude.codegen.torque_law import CORIOLIS

    robot = load_robot(args.robot)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        cores = {c: work / f"core_{c}" for c in CORIOLIS}
        manifests = {c: generate_core(robot, controller_params(robot), d, footprint=False,
                                      coriolis=c) for c, d in cores.items()}
        (work / "chain.txt").write_text(chain_text(robot))
        print("building (Pinocchio's templates take a while) ...", file=sys.stderr)
        exes = build(cores, work, args.native)
        runs, per_rep = {}, {}
        for c, exe in exes.items():
            out = subprocess.run([str(exe), str(work / "chain.txt"), str(args.reps)],
                                 capture_output=True, text=True, check=True).stdout
            rows = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
            runs[c] = statistics.median(rows[:, 0]), statistics.median(rows[:, 1])
            per_rep[c] = rows[:, 0] / rows[:, 1]  # each rep times both sides back to back
        m7 = None
        # tools/m7_count.py, with the tests' Cortex-M7 harness (tests/m7/) it imports
        from m7_count import harness, measure

        if harness.available() is None:
            m7 = measure(cores[SHIPPED], work / "m7")
    ours, peer = runs[SHIPPED]
    print(f"{robot.name}, {robot.n} joints; median of {args.reps} runs of 20 000 steps")
    print(f"{'':<52}{'ns/step':>10}{'ratio':>8}")
    flags = "-O3 -march=native" if args.native else "-O2"
    for c, (t, p) in runs.items():
        label = f"tvude core, {c} C ({flags})" + (", shipped" if c == SHIPPED else "")
        print(f"{label:<52}{t:>10.1f}{t / p:>8.3f}")
    print(f"{'Pinocchio: crba + Coriolis + g + mat-vecs':<52}{peer:>10.1f}")
    q1, q3 = np.percentile(per_rep[SHIPPED], [25, 75])
    print(f"ratio {ours / peer:.3f}   (target ≤ 0.1); per-repetition ratios: median "
          f"{np.median(per_rep[SHIPPED]):.3f}, quartiles {q1:.3f}–{q3:.3f}")
    result = {"ratio": ours / peer, "peer": "pinocchio C++ (crba, computeCoriolisMatrix, "
              "computeGeneralizedGravity, mat-vecs)", "native": args.native,
              "coriolis": SHIPPED, "ours_ns_median": ours, "peer_ns_median": peer,
              "ratio_per_rep_median": float(np.median(per_rep[SHIPPED])),
              "ratio_per_rep_quartiles": [float(q1), float(q3)],
              "ops": manifests[SHIPPED]["operations"],
              "by_coriolis": {c: {"ours_ns_median": t, "peer_ns_median": p, "ratio": t / p,
                                  "ops": manifests[c]["operations"]["tvude_step"]}
                              for c, (t, p) in runs.items()}}
    if m7:
        counts = m7["instructions_per_step"]
        print(f"Cortex-M7 instructions per step: {counts} (target ≤ 5000); "
              f"core .text {m7['sections']['text']} B; RAM {manifests[SHIPPED]['ram_bytes']} B")
        result.update(m7_instructions=counts["tvude"], m7_by_controller=counts,
                      m7_sections=m7["sections"], ram_bytes=manifests[SHIPPED]["ram_bytes"])
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
