#!/usr/bin/env python3
"""How far the rig's firmware is from the direct co-simulation, by test_sil_firmware's checks,
for one scenario and controller, with the plan optionally moved by a constant (both sides).

    python tools/sil_transient_probe.py --firmware "rig/micropython -m main"
        [--scenario transient] [--controller tvude] [--perturb 1e-9] [--round-float32]

Per joint: RMS error and RMS torque (direct / rig), steady-state error, recovery time, and
whether each of test_sil_firmware's bounds holds (RMS error within 2 % + 2 µrad, RMS torque
within 2 % + 5 mN·m, recovery within 2 ms). `--perturb` adds that many radians to every planned
position before either side runs; `--round-float32` rounds the plan to float32 (what the link
carries) after that. Made to show how sensitive the transient's comparison is: a plan moved by
far less than any encoder resolves changes which checks hold (firmware/README.md, the budget).
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--firmware", required=True, help="the unix firmware's command")
    ap.add_argument("--scenario", default="transient")
    ap.add_argument("--controller", default="tvude")
    ap.add_argument("--perturb", type=float, default=0.0, help="rad added to the plan")
    ap.add_argument("--round-float32", action="store_true")
    args = ap.parse_args(argv)

    import numpy as np
    import tvude.host.sim.bench as ex
    from tvude.codegen.errors import TvudeError
    from tvude.codegen.model import load_robot
    from tvude.host.report.metrics import metrics
    from tvude.host.rig.firmware_rig import firmware_command, run_sil

    planned = ex.plan_setpoints

    def moved(*a, **k):
        sp, messages = planned(*a, **k)
        q, qd, qdd = sp.q + args.perturb, sp.qd, sp.qdd
        if args.round_float32:
            q, qd, qdd = (np.asarray(x, np.float32).astype(float) for x in (q, qd, qdd))
        return ex.Setpoints(sp.t, q, qd, qdd), messages

    ex.plan_setpoints = moved
    try:
        cmd = firmware_command(args.firmware)
        robot = load_robot()
        work = Path(tempfile.mkdtemp(prefix="tvude-probe-"))
        runs = [ex.run_experiment(robot, [args.scenario], [args.controller], ex.Settings(),
                                  work / name, **kw)
                for name, kw in (("cosim", {}), ("sil", {"runner": functools.partial(
                    run_sil, firmware_cmd=cmd)}))]
    except TvudeError as exc:
        print(f"sil_transient_probe: {exc}", file=sys.stderr)
        return 2
    a_all, b_all = (metrics(r)["scenarios"][args.scenario][args.controller]["joints"]
                    for r in runs)
    failing = []
    for j, a in a_all.items():
        b = b_all[j]
        ok_rms = abs(b["rms_e"] - a["rms_e"]) <= 0.02 * a["rms_e"] + 2e-6
        ok_tau = abs(b["tau_rms"] - a["tau_rms"]) <= 0.02 * a["tau_rms"] + 5e-3
        ra, rb = a["recovery_s"], b["recovery_s"]
        ok_rec = (ra is None) == (rb is None) and (ra is None or abs(rb - ra) <= 2e-3)
        print(f"{j:16s} rms_e {a['rms_e']:.6g}/{b['rms_e']:.6g} tau_rms "
              f"{a['tau_rms']:.5f}/{b['tau_rms']:.5f} ss_e {a['ss_e']:.3g}/{b['ss_e']:.3g} "
              f"recovery {ra}/{rb}  ok: rms {ok_rms} tau {ok_tau} recovery {ok_rec}")
        if not (ok_rms and ok_tau and ok_rec):
            failing.append(j)
    print(f"perturb {args.perturb:g} rad, float32 {args.round_float32}: failing "
          f"{', '.join(failing) or 'none'}")
    return 1 if failing else 0


if __name__ == "__main__":
    sys.exit(main())
