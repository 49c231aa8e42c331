#!/usr/bin/env python3
"""ns per control step: the generated core (TvUDE step, C) against Pinocchio (C++).

Pinocchio computes the same model quantities one step needs — crba, computeCoriolisMatrix,
computeGeneralizedGravity and the mat-vecs M ż + C z + g, P = M q̇, H = −Cᵀq̇ + g — on exactly
our chain (written from our loader's numbers, so both models are the same); our side runs the
whole `tvude_step` (input guards, UDE, gain, torque law, saturation). Both in one C++ program,
alternating, so they share the machine's state. Pinocchio is built -O3 -DNDEBUG against the
`pin` wheel's headers; the core -O2 -ffp-contract=off as shipped. The Cortex-M7 instruction
count (QEMU, exact) is added when the cross toolchain is installed.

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
sys.path.insert(0, str(HERE))


def chain_text(robot) -> str:
    rows = [str(robot.n)]
    for X, a, body, arm in zip(robot.chain.X, robot.chain.axes, robot.chain.bodies,
                               robot.armature, strict=True):
        code = next((k for k in range(3) if np.array_equal(a, np.eye(3)[k])), 3)
        vals = [code, *a, *X[:3, :3].ravel(), *X[:3, 3], body.m, *body.h, *body.I.ravel(), arm]
        rows.append(" ".join(repr(float(v)) for v in vals))
    return "\n".join(rows) + "\n"


# what pinocchio's CMake config adds for its joint variant
PIN_DEFINES = ["-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
               "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30"]


def build(core: Path, work: Path, native: bool = False) -> Path:
    site = Path(sysconfig.get_paths()["purelib"])
    prefix = site / "cmeel.prefix"
    eigen = site / "casadi/include/eigen3"
    objs = []
    for src in ("tvude_gen.c", "tvude.c"):
        obj = work / (src + ".o")
        flags = ["-O3", "-march=native"] if native else ["-O2"]
        subprocess.run(["gcc", "-std=c99", *flags, "-ffp-contract=off", "-c", str(core / src),
                        "-o", str(obj)], check=True)
        objs.append(str(obj))
    exe = work / "step_bench"
    subprocess.run(["g++", "-std=c++17", "-O3", "-DNDEBUG", *PIN_DEFINES,
                    *(["-march=native", "-w"] if native else []), f"-I{prefix / 'include'}",
                    f"-I{eigen}", f"-I{core}", str(HERE / "bench/step_bench.cpp"), *objs,
                    "-o", str(exe), f"-L{prefix / 'lib'}", "-lpinocchio_default",
                    f"-Wl,-rpath,{prefix / 'lib'}"], check=True)
    return exe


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

    robot = load_robot(args.robot)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        core = work / "core"
        manifest = generate_core(robot, controller_params(robot), core, footprint=False)
        (work / "chain.txt").write_text(chain_text(robot))
        print("building (Pinocchio's templates take a while) ...", file=sys.stderr)
        exe = build(core, work, args.native)
        out = subprocess.run([str(exe), str(work / "chain.txt"), str(args.reps)],
                             capture_output=True, text=True, check=True).stdout
        rows = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
        m7 = None
        from m7 import harness

        if harness.available() is None:
            from m7_count import measure

            m7 = measure(core, work / "m7")
    ours, peer = statistics.median(rows[:, 0]), statistics.median(rows[:, 1])
    print(f"{robot.name}, {robot.n} joints; median of {args.reps} runs of 20 000 steps")
    print(f"{'':<44}{'ns/step':>10}")
    flags = "-O3 -march=native" if args.native else "-O2"
    print(f"{'tvude core: full TvUDE step (C, ' + flags + ')':<44}{ours:>10.1f}")
    print(f"{'Pinocchio: crba + Coriolis + g + mat-vecs':<44}{peer:>10.1f}")
    print(f"ratio {ours / peer:.3f}   (target ≤ 0.1)")
    result = {"ratio": ours / peer, "peer": "pinocchio C++ (crba, computeCoriolisMatrix, "
              "computeGeneralizedGravity, mat-vecs)", "native": args.native,
              "ours_ns_median": ours,
              "peer_ns_median": peer, "ops": manifest["operations"]}
    if m7:
        counts = m7["instructions_per_step"]
        print(f"Cortex-M7 instructions per step: {counts} (target ≤ 5000); "
              f"core .text {m7['sections']['text']} B; RAM {manifest['ram_bytes']} B")
        result.update(m7_instructions=counts["tvude"], m7_by_controller=counts,
                      m7_sections=m7["sections"], ram_bytes=manifest["ram_bytes"])
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
