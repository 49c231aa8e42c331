"""What `tvude run --sil --task line` costs the host at real time: the run loop's CPU time,
pymavlink's receive path per message, a setpoint's encoding, signing and send, and the
firmware's buffer (setpoints queued at each TRACKING report: AHEAD less the cycles between
reports when the host keeps up). One run; the link's methods are wrapped, nothing else.

    .venv/bin/python tools/measure_run_host.py OUT_DIR
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from tvude.codegen.model import load_robot
from tvude.host.run import control_script as rs
from tvude.host.wire import link as lk

acc = {"pump": 0.0, "send": 0.0, "send_n": 0, "msgs": 0, "wall": 0.0, "cpu": 0.0}
_pump, _send, _dispatch, _run = (lk.ArmLink._pump, lk.ArmLink.send_setpoint,
                                 lk.ArmLink._dispatch, rs._run)


def pump(self, timeout):
    t = time.process_time()
    got = _pump(self, timeout)
    acc["pump"] += time.process_time() - t
    return got


def send(self, *args):
    t = time.process_time()
    _send(self, *args)
    acc["send"] += time.process_time() - t
    acc["send_n"] += 1


def dispatch(self, msg):
    acc["msgs"] += 1
    _dispatch(self, msg)


def run(*args, **kw):
    for k in acc:
        acc[k] = 0
    wall, cpu = time.monotonic(), time.process_time()
    res = _run(*args, **kw)
    acc["wall"], acc["cpu"] = time.monotonic() - wall, time.process_time() - cpu
    return res


def main(out: str) -> None:
    lk.ArmLink._pump, lk.ArmLink.send_setpoint, lk.ArmLink._dispatch = pump, send, dispatch
    rs._run = run
    res = rs.execute(load_robot(), rs.RunOptions(task="line", out=Path(out)))
    queued = res.samples.array("queued")[res.samples.array("state") == 3]
    print(f"status {res.status}, trip {res.trip}")
    print(f"run loop: wall {acc['wall']:.2f} s, host CPU {acc['cpu']:.2f} s; receive path "
          f"{acc['pump']:.2f} s CPU over {acc['msgs']} messages "
          f"({1e3 * acc['pump'] / max(acc['msgs'], 1):.3f} ms a message, socket reads "
          f"included); send {acc['send']:.2f} s over {acc['send_n']} setpoints "
          f"({1e3 * acc['send'] / max(acc['send_n'], 1):.3f} ms each)")
    median = int(sorted(queued)[len(queued) // 2])
    print(f"queued at a TRACKING report: min {queued.min()}, median {median}")


if __name__ == "__main__":
    main(sys.argv[1])
