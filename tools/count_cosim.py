#!/usr/bin/env python3
"""Machine instructions of one default bench run (tools/bench_cosim.py's: default arm, TvUDE,
the free scenario, 5 s at 1 kHz), counted by callgrind: the host-independent figure behind
its real-time factor (wall times on a shared host vary by 2× between sessions; these do not).

The run is made as the bench makes it, in one process under valgrind: a warm-up run (the
libraries' first load, the FMU's unpacking are not a run's cost), then `--reps` counted runs,
each split into
  plan         plan_setpoints (the IK plan: numpy sampling + tvude_ik_run/_hold in C)
  instantiate  PlantFMU(...) + set_input (an idle instance reset, or a new one)
  loop         simulate (the C loop: fmi2DoStep, the core's tvude_step, the harness)
  free         the plant's exit (fmi2Reset, kept idle)
and within them, inclusively, the C: the IK's library (every call into it), its generated
functions and box QP; the plant FMU's library (its fmi2 calls), fmi2DoStep; the core's
tvude_step; and the rest of each part (numpy, Python, the C loop's own work). "whole" is the
sum of the parts, "shared plan" the run without its plan (runs that share one). Medians over
reps. The counts vary by ≈ 0.1 % between reps (Python's allocator), the C's not at all.

    python tools/count_cosim.py [--reps 3] [--json FILE] [--keep DIR]

`--keep DIR` keeps callgrind's dumps (one a part and rep: callgrind_annotate reads them).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

MARKS = Path(__file__).parent / "bench" / "cg_mark.c"
PARTS = ("plan", "instantiate", "loop", "free")
# inside the parts, inclusively: a C function by name, or a shared object (every call into
# it from outside it)
FUNCTIONS = {
    "plan": {"the IK's C (libik.so)": ("libik.so",),
             "ik_step_kin": ("tvude_ik_gen_ik_step_kin",),
             "ik_step_rate_aux": ("tvude_ik_gen_ik_step_rate_aux",),
             "boxqp_solve_f + boxqp_rate_f": ("boxqp_solve_f", "boxqp_rate_f")},
    "loop": {"the plant FMU (its fmi2 calls)": ("tvude_plant.so",),
             "fmi2DoStep": ("fmi2DoStep",),
             "the core (tvude_step)": ("libcore.so",)},
}
# what is left of a part once its C is taken out
REST = {"plan": ("numpy + Python", ("the IK's C (libik.so)",)),
        "loop": ("harness: the C loop, numpy, Python", ("the plant FMU (its fmi2 calls)",
                                                       "the core (tvude_step)"))}


def child(reps: int, marks_lib: str) -> None:
    """The runs, under callgrind: a dump after each part (the dump resets the counters)."""
    from tvude.codegen.model import load_robot
    from tvude.host.sim.bench import Settings, plan_setpoints, prepare
    from tvude.host.sim.cosim import simulate
    from tvude.host.sim.plant_fmu import PlantFMU

    cg = ctypes.CDLL(marks_lib)
    cg.cg_dump.argtypes = [ctypes.c_char_p]
    robot = load_robot()
    with tempfile.TemporaryDirectory() as tmp:
        bench = prepare(robot, ["free"], ["tvude"],
                        Settings(settle=0.0, duration=5.0, move_time=3.0), Path(tmp))
        s = bench.settings

        def one_run(mark) -> int:
            mark(None)
            sp, _ = plan_setpoints(robot, s, "free", bench.ik)
            mark(b"plan")
            plant = PlantFMU(bench.fmu, {"q0": sp.q[0]})
            with plant:
                plant.set_input("payload_attached", False)
                mark(b"instantiate")
                run = simulate(bench.lib, plant, "tvude", sp, bench.params.vector)
                mark(b"loop")
            mark(b"free")
            return len(run.t)

        one_run(lambda _: None)  # warm-up, not instrumented
        cg.cg_start()
        one_run(lambda _: None)  # warm-up, instrumented (nothing counted is dumped)
        for _ in range(reps):
            one_run(lambda what: cg.cg_zero() if what is None else cg.cg_dump(what))


def read_dump(path: Path) -> tuple[int, dict[str, int], dict[str, int]]:
    """(the dump's total, the inclusive count of every function by name, the count of the
    calls into each shared object from outside it, by file name), from callgrind's file
    itself (callgrind_annotate lists only the top of the inclusive ranking, and names some
    functions by address): a function's own cost lines plus the cost of the calls it makes
    (the line after `calls=`). Recursion would count twice; the functions looked at do not
    recurse."""
    tables: dict[str, dict[str, str]] = {"fn": {}, "ob": {}, "fl": {}}
    kind = {"fn": "fn", "cfn": "fn", "ob": "ob", "cob": "ob", "fl": "fl", "fi": "fl",
            "fe": "fl", "cfi": "fl", "cfl": "fl"}
    inc: dict[str, int] = {}
    into: dict[str, int] = {}
    total, fn, ob, cob, call = 0, "", "", "", False

    def name(table: dict[str, str], ref: str) -> str:
        ref = ref.strip()
        if ref.startswith("("):
            key, _, text = ref.partition(")")
            if text.strip():
                table[key] = text.strip()
            return table.get(key, key)
        return ref

    for line in path.read_text(errors="replace").splitlines():
        key, eq, rest = line.partition("=")
        if eq and key in kind:
            value = name(tables[kind[key]], rest)
            if key == "fn":
                fn, cob = value, ob
            elif key == "ob":
                ob = cob = value
            elif key == "cob":
                cob = value
        elif line.startswith("calls="):
            call = True  # the next cost line is the call's (counted with fn's own too)
        elif line.startswith("summary:"):  # the dump's count ("totals:" adds the calls
            total = int(line.split()[1])     # still running at the dump once more)
        elif line[:1].isdigit() or line[:1] in "+-*":
            parts = line.split()
            cost = int(parts[-1]) if len(parts) > 1 else 0
            inc[fn] = inc.get(fn, 0) + cost
            if call and cob != ob:
                target = Path(cob).name
                into[target] = into.get(target, 0) + cost
            if call:
                call, cob = False, ob
    return total, inc, into


def count(reps: int, keep: Path | None = None) -> dict:
    from tvude.codegen.toolchain import find_compiler

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        lib = out / "cg_mark.so"
        subprocess.run([find_compiler("callgrind's marks"), "-O2", "-shared", "-fPIC", "-o",
                        str(lib), str(MARKS)], check=True)
        cg = out / "cg.out"
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no",
               f"--callgrind-out-file={cg}", sys.executable, __file__, "--child", str(reps),
               str(lib)]
        proc = subprocess.run(cmd, capture_output=True, text=True,
                              env={**os.environ, "PYTHONHASHSEED": "0"})
        if proc.returncode != 0:
            raise SystemExit(f"count_cosim: the counted run failed: "
                             f"{proc.stderr.strip()[-400:]}")
        dumps = sorted(out.glob("cg.out.*"), key=lambda p: int(p.suffix[1:]))
        if len(dumps) != reps * len(PARTS):
            raise SystemExit(f"count_cosim: {len(dumps)} callgrind dumps, "
                             f"{reps * len(PARTS)} expected")
        per: dict[str, list[int]] = {}
        for i, dump in enumerate(dumps):
            part = PARTS[i % len(PARTS)]
            whole, inc, into = read_dump(dump)
            per.setdefault(part, []).append(whole)
            for label, names in FUNCTIONS.get(part, {}).items():
                got = sum(into.get(n, 0) if n.endswith(".so") else inc.get(n, 0)
                          for n in names)
                per.setdefault(f"{part}: {label}", []).append(got)
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                shutil.copy(dump, keep / f"{i // len(PARTS)}-{part}.callgrind")
    for part, (label, minus) in REST.items():
        per[f"{part}: {label}"] = [whole - sum(per[f"{part}: {m}"][i] for m in minus)
                                   for i, whole in enumerate(per[part])]
    med = {k: statistics.median(v) for k, v in per.items()}
    med["whole"] = sum(med[p] for p in PARTS)
    med["shared plan"] = med["whole"] - med["plan"]
    return {"reps": reps, "instructions": med, "per_rep": per}


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(int(sys.argv[2]), sys.argv[3])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--keep", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.reps < 1:
        print("count_cosim: --reps must be at least 1", file=sys.stderr)
        return 2
    if not (shutil.which("valgrind") and shutil.which("callgrind_annotate")):
        print("count_cosim: valgrind (callgrind) is not installed", file=sys.stderr)
        return 1
    got = count(args.reps, args.keep)
    med, steps = got["instructions"], 5000
    print(f"default bench run (default arm, TvUDE, free, 5 s at 1 kHz): instructions, "
          f"callgrind, median of {args.reps}")
    print(f"{'':<46}{'M instr':>10}{'per step':>10}")
    for k in ("whole", "shared plan", *PARTS):
        print(f"{k:<46}{med[k] / 1e6:>10.2f}{med[k] / steps:>10.0f}")
        for sub in (x for x in med if x.startswith(k + ": ")):
            print(f"{'  ' + sub.split(': ', 1)[1]:<46}{med[sub] / 1e6:>10.2f}"
                  f"{med[sub] / steps:>10.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps(got, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
