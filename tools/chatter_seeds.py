#!/usr/bin/env python3
"""TvUDE's free-motion torque chatter against UDE's at κ_max (the fair gain), summed over the
paper's joints 2, 3, 5, over noise seeds, at every rate and delay of tests/test_experiments.py:
the numbers behind that test's chatter claim (host/study/seeds.py's rule) and docs/study.md;
exits 1 where the claim does not hold by that rule.

    python tools/chatter_seeds.py [--seeds 1-10] [--rates 250,500] [--delays 0,1] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from tvude.codegen.model import load_robot
from tvude.host.sim.bench import Settings, prepare
from tvude.host.study.seeds import chatter_over_seeds

PAPER = (1, 2, 4)  # the paper's joints 2, 3, 5 (0-based)


def _ints(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(v) for v in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--rates", default="250,500,1000,2000")
    ap.add_argument("--delays", default="0,1,2")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    robot = load_robot()
    seeds = _ints(args.seeds)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rate in _ints(args.rates):
            for delay in _ints(args.delays):
                t0 = time.process_time()
                bench = prepare(robot, ["free"], ["ude", "tvude"],
                                Settings(rate=rate, delay_steps=delay), Path(tmp))
                p = chatter_over_seeds(bench, PAPER, seeds)
                cpu = time.process_time() - t0
                key = f"{rate}Hz-delay{delay}"
                out[key] = {"seeds": seeds, "tvude": p.a.tolist(), "ude": p.b.tolist(),
                            "mean": p.mean, "standard_error": p.standard_error,
                            "wins": p.wins, "holds": p.holds, "cpu_s": cpu}
                print(f"{key:>16}: {p.summary()}  [{cpu:.0f} s CPU]", flush=True)
                print("    (tvude − ude)/ude %: "
                      + " ".join(f"{100 * v:+.2f}" for v in p.diff), flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0 if all(v["holds"] for v in out.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
