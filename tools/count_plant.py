#!/usr/bin/env python3
"""Machine instructions per fmi2DoStep of the plant FMU in the default experiment's run,
counted by callgrind (exact and repeatable on a loaded machine, unlike times).

The free scenario's run (default arm, TvUDE, 5 s at 1 kHz) is simulated once; its torques are
then replayed through the FMU's binary by a small C driver (tools/bench/plant_replay.c) under
valgrind's callgrind, and the instructions inside fmi2DoStep are divided by the steps, with
the generated terms (joint angles, M, the bias; `plant_gen_terms` while a wrench is on), the
solves (the generated LDLᵀ and substitutions among them), d (the energies and tip pose are
evaluated only when read), the sensors and their normal variates, and exp apart.

    python tools/count_plant.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

DRIVER = Path(__file__).parent / "bench" / "plant_replay.c"
# what is reported: the functions (inclusive), and the generated terms of a state together
PARTS = ("fmi2DoStep", "plant_gen_angles", "plant_gen_mass", "plant_gen_bias", "plant_gen_terms",
         "solve", "plant_gen_ldl", "plant_gen_ldl_solve", "plant_gen_disturbance", "sense",
         "gauss", "exp")
TERMS = ("plant_gen_angles", "plant_gen_mass", "plant_gen_bias", "plant_gen_terms")


def record_run(out: Path) -> tuple[Path, str, list[int]]:
    """The free scenario's run: q0.bin and tau.bin in `out`, the FMU unpacked there; (its
    binary, its GUID, the value references q0..., tau..., payload_attached)."""
    from tvude.codegen.model import load_robot
    from tvude.fmu.package import MODEL_IDENTIFIER, platform_folder
    from tvude.host.sim.bench import Settings, plan_setpoints, prepare
    from tvude.host.sim.cosim import simulate
    from tvude.host.sim.plant_fmu import PlantFMU

    robot = load_robot()
    bench = prepare(robot, ["free"], ["tvude"], Settings(settle=0.0, duration=5.0,
                                                          move_time=3.0), out)
    sp, _ = plan_setpoints(robot, bench.settings, "free", bench.ik)
    with PlantFMU(bench.fmu, {"q0": sp.q[0]}) as plant:
        plant.set_input("payload_attached", False)
        run = simulate(bench.lib, plant, "tvude", sp, bench.params.vector)
        v = plant.vars
        vrs = ([v[f"q0[{i + 1}]"].valueReference for i in range(robot.n)]
               + [v[f"tau[{i + 1}]"].valueReference for i in range(robot.n)]
               + [v["payload_attached"].valueReference])
    np.asarray(sp.q[0], dtype=float).tofile(out / "q0.bin")
    np.ascontiguousarray(run.signals["tau"], dtype=float).tofile(out / "tau.bin")
    with zipfile.ZipFile(bench.fmu) as zf:
        zf.extractall(out / "fmu")
        guid = re.search(r'guid="([^"]+)"', zf.read("modelDescription.xml").decode()).group(1)
    binary = out / "fmu" / "binaries" / platform_folder() / f"{MODEL_IDENTIFIER}.so"
    return binary, guid, vrs


def inclusive(report: str, name: str) -> int:
    """The inclusive instruction count of function `name` in callgrind_annotate's report."""
    m = re.search(r"^\s*([\d,]+) \([^)]*\)\s+\S*:" + re.escape(name) + r"(@@\S+)? ", report,
                  re.M)
    return int(m.group(1).replace(",", "")) if m else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from tvude.codegen.toolchain import find_compiler
    from tvude.fmu.package import fmi_headers

    if not (shutil.which("valgrind") and shutil.which("callgrind_annotate")):
        print("count_plant: valgrind (callgrind) is not installed", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        binary, guid, vrs = record_run(out)
        exe = out / "plant_replay"
        subprocess.run([find_compiler("the replay driver"), "-O2", "-I", str(fmi_headers()),
                        "-o", str(exe), str(DRIVER), "-ldl"], check=True)
        n = (len(vrs) - 1) // 2
        cmd = [str(exe), str(binary), guid, str(out), str(n), *map(str, vrs)]
        cg = out / "callgrind.out"
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}",
                               *cmd], capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"count_plant: the replay failed: {proc.stderr.strip()[-300:]}",
                  file=sys.stderr)
            return 1
        steps = int(proc.stdout.split()[0])
        report = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(cg)],
                                capture_output=True, text=True, check=True).stdout
    per_step = {name: inclusive(report, name) / steps for name in PARTS}
    per_step["terms (angles, mass, bias, terms)"] = sum(per_step[name] for name in TERMS)
    print(f"plant FMU, the default experiment's free run ({steps} steps): instructions per "
          "fmi2DoStep (callgrind, inclusive; gauss and exp wherever called)")
    for name, value in per_step.items():
        print(f"  {name:<36}{value:>10.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"steps": steps,
                                               "instructions_per_step": per_step}, indent=2)
                                   + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
