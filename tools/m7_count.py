#!/usr/bin/env python3
"""Cortex-M7 instructions per control step (QEMU, exact count) and the core's .text/.data/.bss.

    python tools/m7_count.py [--core DIR] [--robot URDF] [--precision double|single] [--json F]

Without --core, the default arm's core is generated into a temporary folder first. The count
covers one full `tvude_step` call (input checks, the generated step, output checks, the call
itself) after 20 warm-up steps, for each controller.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

# the Cortex-M7 harness (QEMU, start-up, linker script) is the tests' (tests/m7/, used by
# tests/test_m7.py): this tool counts with the same build the tests check bit for bit
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from m7 import harness  # noqa: E402
from tvude.codegen.names import Mode  # noqa: E402

MODES = {m.name.lower(): int(m) for m in Mode}


def measure(core: Path, work: Path) -> dict:
    counts = {}
    for name, mode in MODES.items():
        elf = harness.build(core, harness.count_program(mode), work / name)
        counts[name] = harness.run(elf, count=True).instructions
    return {"instructions_per_step": counts, "sections": harness.object_sizes(core)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--core", default=None, help="a `tvude codegen` output folder")
    ap.add_argument("--robot", default=None)
    ap.add_argument("--precision", default="double", choices=("double", "single"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    missing = harness.available()
    if missing:
        print(f"m7_count: {missing}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        core = Path(args.core) if args.core else Path(tmp) / "core"
        if not args.core:
            from tvude.codegen.core import generate_core
            from tvude.codegen.model import load_robot
            from tvude.codegen.params import controller_params

            robot = load_robot(args.robot)
            generate_core(robot, controller_params(robot), core, precision=args.precision,
                          footprint=False)
        result = measure(core, Path(tmp) / "work")
    s = result["sections"]
    print(f"{'controller':<10}{'M7 instructions/step':>22}{'µs at 600 MHz (1 IPC)':>24}")
    for name, count in result["instructions_per_step"].items():
        print(f"{name:<10}{count:>22}{count / 600:>24.2f}")
    print(f"core sections: .text {s['text']} B, .data {s['data']} B, .bss {s['bss']} B")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
