#!/usr/bin/env python3
"""One whole control cycle of the firmware on the emulated Cortex-M7, instructions counted.

    python tools/bench_firmware.py [--json FILE] [--cycles 200]

Builds MicroPython for the qemu port (board MPS2_AN500, the C module and the application
frozen in; `tvude firmware build --board qemu`) and runs the application there with the
memory-only hardware layer (hw_sim: the feedback frames and a setpoint replayed each tick)
under QEMU with `-icount shift=0`: virtual time advances exactly 1 ns per executed instruction,
so the board's microsecond clock (SysTick at 25 MHz) reads instructions / 1000. A cycle is the
difference between a run of 2C and a run of C cycles, divided by C (the run's own set-up
cancels): CAN unpack, the link drain with the firmware checking a signed setpoint's CRC,
signature and timestamp and copying it into its FIFO, supervision, the step, CAN pack and
send, statistics, and the telemetry datagram (three signed messages), all of it bytecode
through the interpreter plus the C modules. The host's end is not in the count: hw_sim signs
every frame the run hands over (and R more for the drain's part) when it is constructed, so
that the cycle only copies one in, as a driver would; the run checks that none ran out and
none was refused. Measured twice: telemetry every 10th cycle as on the Teensy (the headline
numbers), and every cycle as in the rig. The core's step alone is timed the
same way in the same run: `ctl.step(...)` from Python minus an empty loop, and the loop's
bound step (`Controller.bind`'s, called without arguments).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path

from tvude.firmware.build import TELEMETRY_DECIMATION

ROOT = Path(__file__).resolve().parents[1]
# the rig's test library (tests/fw_frames.py, fw_qemu.py, fw_rig_driver.py): the feedback
# frames, the signed setpoints and the QEMU runner the firmware tests drive the image with
sys.path.insert(0, str(ROOT / "tests"))
CLOCK_HZ = 600e6
IPC = 1.0          # assumed instructions per clock on the M7 (dual issue would give up to 2)
PERIOD_S = 1e-3
TEENSY_DECIMATION = TELEMETRY_DECIMATION["teensy41"]

SCRIPT = """
import hw_sim, fw_app, time
from array import array
W = 20
C = {cycles}
R = {reps}
hw = hw_sim.Hardware({frames!r}, {sp!r}, {{1: {hb!r}, 2: {arm!r}}}, W + 3 * C + 5, {key!r},
                     spare=R)
app = fw_app.App(hw)
app.run(W)
t0 = time.ticks_us()
app.run(C)
t1 = time.ticks_us()
app.run(2 * C)
t2 = time.ticks_us()
state = app.state
c = app.control.ctl
q = app.q; qd = app.qd; tau = app.tau; qdes = app.q_des; z = app.zero
s0 = time.ticks_us()
for i in range(R):
    c.step(q, qd, qdes, z, z, tau)
s1 = time.ticks_us()
for i in range(R):
    pass
s2 = time.ticks_us()
bound = app.track_step
b0 = time.ticks_us()
for i in range(R):
    bound()
b1 = time.ticks_us()
print('BOUND', time.ticks_diff(b1, b0) - time.ticks_diff(s2, s1), R)
import micropython, tvude_bus
d = app.drives
fb_id, fb = hw.frames[0]
def part(name, f):
    micropython.heap_lock()
    a = time.ticks_us()
    for i in range(R):
        f()
    b = time.ticks_us()
    for i in range(R):
        pass
    e = time.ticks_us()
    micropython.heap_unlock()
    print('PART', name, time.ticks_diff(b, a) - time.ticks_diff(e, b), R)
def drain():
    hw.link_step = hw_sim.DUE_SETPOINT
    app.fifo[1] = 0
    app._drain_link()
def supervise():
    app.fb_age = app.feedback.update(app.routed[0])   # the ages (in cycle_once)
    app._supervise()
def telemetry():
    c = app.control
    c.diagnostics()
    d = app.drives
    app.link.telemetry(app.cycle, 1000, app.seq, app.fifo[1], app.state, 0, app.reason,
                       c.status, app.stats, d.faults, d.fault_joints, c.e, c.d_hat, c.kappa)
    app.link.tx_n = 0
def stats():
    app.stats.tick(hw.tick_us, 0)
    app.stats.done(5)
part('an empty call (the lambda every part is timed through: its share of each part)',
     lambda: None)
part('on_frames (every frame of the cycle sorted and unpacked: one C call, fx_route)',
     lambda: d.on_frames(hw.rx, hw.n_frames))
part('on_frame (one feedback frame, the per-frame Python form)', lambda: d.on_frame(fb_id, fb))
part('take (after on_frames: nothing left to unpack)', d.take)
part('codec unpack_fb_all (every joint)',
     lambda: tvude_bus.unpack_fb_all(d.fb_all, d.all_joints, app.q, app.qd))
part('torques (state dispatch + step, TRACKING)', app._torques)
part('send_torques (all joints: pack_cmd_all and the sends)', lambda: d.send_torques(app.tau, 5))
part('can_send_all (hw_sim: the hardware layer takes every command frame)',
     lambda: hw.can_send_all(d.bus_of, d.cmd_id, d.cmd_of))
part('codec pack_cmd_all (every joint)', lambda: tvude_bus.pack_cmd_all(d.cmd_all, app.tau, 5))
part('codec pack_cmd_from (one joint, the per-frame form)',
     lambda: tvude_bus.pack_cmd_from(d.cmd, 0, app.tau, 5))
part('telemetry (diagnostics + pack, when sent)', telemetry)
part('statistics', stats)
part('link drain (one setpoint)', drain)
queued = app.fifo[1]
part('supervision and state machine (last: it moves the state on)', supervise)
lk = app.link
print('CHECK', hw.setpoints_left(), queued, lk.rejected_unsigned + lk.rejected_signature
      + lk.rejected_replay + lk.bad)
print('RESULT', time.ticks_diff(t2, t1) - time.ticks_diff(t1, t0), C,
      time.ticks_diff(s1, s0) - time.ticks_diff(s2, s1), R, state)
print(app.summary())
"""


def measure(elf: Path, n: int, cycles: int, reps: int) -> dict:
    import fw_frames
    from fw_qemu import run_on_m7
    from fw_rig_driver import ARM, KEY, command, heartbeat, setpoint

    q = [0.1, 0.3, -0.2, 0.4, 0.0, 0.5][:n] + [0.0] * max(0, n - 6)
    fb = fw_frames.ids("fb")
    frames = [(fb[j], fw_frames.fb_frame(j, q[j], 0.05)) for j in range(n)]
    sp = setpoint(1, [x + 0.02 for x in q], [0.0] * n, [0.0] * n)
    script = SCRIPT.format(cycles=cycles, frames=frames, sp=sp, arm=command(ARM), reps=reps,
                           hb=heartbeat(), key=KEY)
    out = run_on_m7(elf, script, timeout=600, extra=("-icount", "shift=0"))
    m = re.search(r"RESULT (-?\d+) (\d+) (-?\d+) (\d+) (\d+)", out)
    if not m:
        raise RuntimeError(out)
    loop_us, c, step_us, r, state = map(int, m.groups())
    bound_us, bound_r = map(int, re.search(r"BOUND (-?\d+) (\d+)", out).groups())
    summary = next(x for x in out.splitlines() if x.startswith("tvude-fw:"))
    parts = {}
    for line in out.splitlines():
        if line.startswith("PART "):
            name, us, reps_ = line[5:].rsplit(" ", 2)
            parts[name] = round(int(us) * 1000 / int(reps_))
    if state != 3 or "heap_locked=1" not in summary or "allocated=0" not in summary:
        raise RuntimeError(f"the benchmark did not track with the heap locked: {out}")
    left, queued, refused = map(int, re.search(r"CHECK (-?\d+) (\d+) (\d+)", out).groups())
    if left <= 0 or queued != 1 or refused:
        raise RuntimeError(f"the host's pre-signed setpoints ran out ({left} left), the drain "
                           f"queued {queued} (not 1) or {refused} link frames were refused: {out}")
    loop = loop_us * 1000 / c        # 1 µs of virtual time = 1000 instructions
    step = step_us * 1000 / r
    per_period = CLOCK_HZ * IPC * PERIOD_S
    return {
        "m7_loop_instructions": round(loop),
        "loop_rate_hz_estimate": round(CLOCK_HZ * IPC / loop),
        "ratio": round(loop / per_period, 4),
        "peer": f"one 1 kHz period of the Teensy 4.1's Cortex-M7: 600 MHz × IPC {IPC:g} = "
                f"{per_period:.0f} instructions",
        "assumed_ipc": IPC,
        "clock_hz": CLOCK_HZ,
        "core_step_instructions": round(step),
        "core_step_share_of_cycle": round(step / loop, 3),
        "core_step_bound_instructions": round(bound_us * 1000 / bound_r),
        "cycle_covers": "CAN unpack (hw_sim frames), link drain (a signed setpoint: CRC, "
                        "SHA-256 signature and replay checked, copied into the FIFO), "
                        "supervision, step (C module), CAN pack + send, statistics, "
                        "telemetry (three signed messages)",
        "host_end": "hw_sim signs the host's frames at construction, outside the count",
        "counted_with": "qemu-system-arm -machine mps2-an500 -icount shift=0 (1 ns per "
                        "instruction; ticks_us from SysTick)",
        "cycles_measured": c,
        "parts_instructions": parts,
        "goal_instructions": 60000,
        "firmware": summary,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--reps", type=int, default=500)
    args = ap.parse_args(argv)
    from fw_frames import bus
    from tvude.codegen.errors import TvudeError
    from tvude.codegen.gains import controller_gains, stability_settings
    from tvude.codegen.model import load_robot
    from tvude.firmware.build import build_firmware

    robot = load_robot()
    stab = stability_settings(robot)
    params = controller_gains(robot, stab)      # as `tvude firmware build`
    defn = bus()[0]
    results = {}
    for decimation in (TEENSY_DECIMATION, 1):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "m7"
            try:
                build_firmware(robot, params, "qemu", out, bus=defn, gain_form=stab.gain_form,
                               telemetry_decimation=decimation)
            except TvudeError as exc:
                print(f"bench_firmware: {exc}", file=sys.stderr)
                return 2
            results[decimation] = measure(out / "firmware.elf", robot.n, args.cycles,
                                          args.reps)
    result = results[TEENSY_DECIMATION]
    result["telemetry"] = (f"every {TEENSY_DECIMATION}th cycle, as on the Teensy (its cost "
                           "spread over the cycles)")
    result["m7_loop_instructions_telemetry_every_cycle"] = \
        results[1]["m7_loop_instructions"]
    result["codec"] = "generated from the DBC (codegen/templates/tvude_bus.py.in)"
    print(f"firmware cycle on the M7: {result['m7_loop_instructions']} instructions "
          f"({result['ratio'] * 100:.1f} % of a 1 kHz period at 600 MHz, IPC {IPC:g}); "
          f"the core's step {result['core_step_instructions']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
