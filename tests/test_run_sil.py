"""`tvude run` against the real firmware in a free-running rig (host → MAVLink → MicroPython
firmware → CAN → drive emulator → FMU; tests/run_rig.py): the line end to end through the
CLI with its tlog read back, a joint limit approached, the host killed mid-move, a collision."""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink", reason="pymavlink not installed")
from fw_fixtures import skip_unless  # noqa: E402
from fw_names import Reason, State  # noqa: E402
from helpers import interruptible  # noqa: E402
from run_rig import PACE, FreeRig  # noqa: E402

LINE_END_TOL = 2e-3        # m: the tool's final position against the line's end
COLLISION_BOUND = 0.030    # s from the wrench's first cycle to the trip
SETPOINT_CYCLES = 5        # the firmware's setpoint watchdog at 1 kHz (codegen/watchdog.py)
MOVE_CYCLES = 4000         # the line task: 3 s of line and 1 s of hold at 1 kHz


@pytest.fixture
def keyed(tmp_path):
    key = secrets.token_bytes(32)
    path = tmp_path / "mavlink.key"
    path.write_text(key.hex() + "\n")
    return key, str(path)


def _tvude(*args):
    return subprocess.Popen([sys.executable, "-m", "tvude.host.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=interruptible)


def test_line_end_to_end_through_the_cli(fw_cmd, keyed, tmp_path, default_arm):
    from tvude.host.run.runlog import read_tlog
    from tvude.host.wire.mavlink_dialect import dialect

    key, key_file = keyed
    out, js = tmp_path / "out", tmp_path / "m.json"
    with FreeRig(fw_cmd, key, tmp_path) as rig:
        p = _tvude("run", "--link", rig.address, "--key", key_file, "--task", "line",
                   "--out", str(out), "--json", str(js), "--timeout", "10")
        stdout, stderr = p.communicate(timeout=600)
        rig.finish()
    assert rig.error is None, rig.error
    assert p.returncode == 0, stderr[-2000:]
    assert "| tvude |" in stdout   # the tracking metrics, printed
    assert "running → done" in stderr and "done → disarmed" in stderr
    m = __import__("json").loads(js.read_text())
    joints = m["scenarios"]["line"]["tvude"]["joints"]
    assert set(joints) == set(default_arm.joint_names)
    peak = max(v["peak_e"] for v in joints.values())
    print(f"line in the rig: peak |e| {peak * 1e3:.2f} mrad; RMS e " + ", ".join(
        f"{k} {v['rms_e'] * 1e3:.3f}" for k, v in joints.items()) + " mrad")
    # the tool got where the line ends (the plant's true q, FK)
    q0 = np.array([0.0, 0.5, 1.1, 0.0, 0.9, 0.0])
    want = np.asarray(default_arm.fk(q0), float)[:3, 3] + [-0.12, 0.20, -0.08]
    got = np.asarray(default_arm.fk(rig.q_log[-1]), float)[:3, 3]
    assert np.linalg.norm(got - want) < LINE_END_TOL
    # the tlog, read back by mavutil: both ends' HEARTBEATs, the arm's messages, our stream
    msgs = read_tlog(out / "run.tlog", dialect())
    kinds = {}
    for msg in msgs:
        kinds.setdefault((msg.get_type(), msg.get_srcSystem()), 0)
        kinds[(msg.get_type(), msg.get_srcSystem())] += 1
    assert kinds.get(("HEARTBEAT", 1), 0) >= 2 and kinds.get(("HEARTBEAT", 255), 0) >= 2
    for kind in ("ARM_JOINT_STATE", "ARM_ESTIMATE", "ARM_STATUS"):
        assert kinds.get((kind, 1), 0) > 3000, (kind, kinds)
    assert kinds.get(("ARM_SETPOINT", 255), 0) >= 4000   # 3 s line + 1 s hold at 1 kHz
    for f in ("samples.parquet", "run.png", "metrics.json", "transitions.json"):
        assert (out / f).is_file()


def test_joint_limit_approached_is_stopped_before_it(fw_cmd, keyed, tmp_path, default_arm):
    """A joint move (1.5 s) to 14 mrad short of the shoulder's limit, inside the supervisor's
    margin (0.05 rad): the position watch stops it before the margin; the firmware's own guard
    never has to act."""
    from tvude.host.run.control_script import RunOptions, execute

    key, key_file = keyed
    j, q_max = 1, float(default_arm.q_max[1])
    with FreeRig(fw_cmd, key, tmp_path) as rig:
        task = f"joint:shoulder_pitch={q_max - 0.014},duration=1.5"
        res = execute(default_arm, RunOptions(link=rig.address, key=key_file, task=task,
                                              out=tmp_path / "out", timeout=10))
        time.sleep(0.3)
        rig.finish()
    assert res.trip is not None and res.trip.watch == "position", res.trip
    reached = float(rig.q_log[:, j].max())
    soft = q_max - 0.05
    print(f"joint limit: stopped at {reached:.4f} rad; limit {q_max:.4f}, less the margin "
          f"{soft:.4f}; {res.trip.cause}")
    assert reached <= soft + 2e-3   # the tracking lag of a stop on top of the plan
    assert not any(s.reason & Reason.R_LIMIT for s in res.samples.states)


def _udp_port_of(pid: int) -> int:
    """The local UDP port of a process's socket (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[9] in inodes:
            return int(cols[1].split(":")[1], 16)
    raise RuntimeError("no UDP socket")


def test_host_killed_mid_move_firmware_holds(fw_cmd, keyed, tmp_path):
    """SIGKILL to `tvude run` mid-line; a listener takes over its UDP port at once and reads
    what the firmware keeps sending: HOLD (SETPOINT_TIMEOUT) within the setpoint watchdog
    after the buffered setpoints ran out."""
    from tvude.host.wire.mavlink_dialect import dialect

    key, key_file = keyed
    with FreeRig(fw_cmd, key, tmp_path) as rig:
        p = _tvude("run", "--link", rig.address, "--key", key_file, "--task", "line",
                   "--out", str(tmp_path / "out"), "--timeout", "10")
        seen = ""
        while "→ running" not in seen:
            line = p.stderr.readline()
            assert line, seen + p.stderr.read()
            seen += line
        time.sleep(1.0)
        port = _udp_port_of(p.pid)
        p.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        p.wait()
        sniff = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sniff.bind(("127.0.0.1", port))
        sniff.settimeout(0.5)
        mav = dialect().MAVLink(None)
        mav.robust_parsing = True
        status: list = []   # (cycle, state, reason, received at)
        queued: dict = {}
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not any(s[1] == 4 for s in status[-1:]):
            try:
                data = sniff.recv(65536)
            except TimeoutError:
                continue
            at = time.monotonic()
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "ARM_STATUS":
                    status.append((m.cycle, m.state, m.reason, at))
                elif m.get_type() == "ARM_JOINT_STATE":
                    queued[m.cycle] = m.queued
        sniff.close()
        rig.finish()
    assert status, "the firmware sent nothing after the host died"
    hold = next(s for s in status if s[1] == State.HOLD)
    assert hold[2] & 0x01, f"reason {hold[2]:#x}: not SETPOINT_TIMEOUT"
    dry = [c for c, q in sorted(queued.items()) if q == 0 and c <= hold[0]]
    print(f"host killed: first status seen at cycle {status[0][0]}; buffer dry at cycle "
          f"{dry[0] if dry else '?'}; HOLD at cycle {hold[0]}, {hold[3] - killed:.3f} s "
          "after the kill")
    if dry:
        assert hold[0] - dry[0] <= SETPOINT_CYCLES + 1
    assert hold[3] - killed < 1.5   # well before the host-lost bound (host_lost: 1.5 s)


def test_collision_in_the_rig(fw_cmd, keyed, tmp_path, default_arm):
    """40 N down at the tip for 50 ms halfway along the line, through the FMU's input: the
    collision watch trips (compliant) within COLLISION_BOUND of the wrench's first cycle."""
    from tvude.host.run.control_script import RunOptions, execute

    key, key_file = keyed
    with FreeRig(fw_cmd, key, tmp_path) as rig:
        state = {"on": None}

        def hook(s):
            if state["on"] is None and s.setpoint_seq >= 1500:
                rig.set_plant_input("wrench_fz", -40.0)
                state["on"] = s.cycle
            elif state["on"] is not None and s.cycle >= state["on"] + 50 and \
                    state.get("off") is None:
                rig.set_plant_input("wrench_fz", 0.0)
                state["off"] = s.cycle

        res = execute(default_arm, RunOptions(link=rig.address, key=key_file, task="line",
                                              out=tmp_path / "out", timeout=10,
                                              on_state=hook))
        rig.finish()
    assert res.trip is not None and res.trip.watch == "collision", res.trip
    assert res.trip.reaction == "compliant"
    applied = next(c for c, name, v in rig.applied if name == "wrench_fz" and v != 0)
    delay = (res.trip.cycle - applied) * 1e-3
    print(f"collision in the rig: wrench from cycle {applied}, tripped at cycle "
          f"{res.trip.cycle}: {delay * 1e3:.0f} ms; {res.trip.cause}")
    assert 0 <= delay <= COLLISION_BOUND


PEAK_BAND = (0.8, 1.2)     # the rig's peak |e| against the co-simulation's, per joint: the
                           # same C core and plant; the rig samples 1 cycle in 10 (it can miss
                           # the peak) and adds CAN, the drive emulator, real time


def test_the_acceptance_command_sil_line(tmp_path, default_arm):
    """Exactly `tvude run --sil --task line --out DIR --json FILE`, as typed on a fresh clone
    (no key file: --sil makes one for the run): the rig at real time, its telemetry 1 cycle in
    10 as the Teensy sends it. Exit 0, the metrics printed and written, each joint's peak |e|
    within PEAK_BAND of the direct co-simulation of the same line, the arm at the line's end
    (FK of the last reported joints), the tlog read back by mavutil."""
    import json

    from tvude.host.report.metrics import metrics
    from tvude.host.run.runlog import read_tlog
    from tvude.host.sim.bench import Settings
    from tvude.host.study.experiments import run_experiment
    from tvude.host.wire.mavlink_dialect import dialect

    skip_unless("unix")
    out, js = tmp_path / "out", tmp_path / "m.json"
    env = dict(os.environ, HOME=str(tmp_path / "home"))   # no ~/.config/tvude/mavlink.key
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "tvude.host.cli", "run", "--sil", "--task",
                        "line", "--out", str(out), "--json", str(js)],
                       capture_output=True, text=True, timeout=900, env=env)
    took = time.monotonic() - t0
    assert p.returncode == 0, p.stderr[-2000:]
    assert "| tvude |" in p.stdout
    assert "running → done" in p.stderr and "SETPOINT_TIMEOUT" not in p.stderr
    got = json.loads(js.read_text())["scenarios"]["line"]["tvude"]["joints"]
    assert json.loads((out / "metrics.json").read_text())["scenarios"]["line"]["tvude"][
        "joints"] == got
    exp = run_experiment(default_arm, ["free"], ["tvude"], Settings(), tmp_path / "cosim")
    want = metrics(exp)["scenarios"]["free"]["tvude"]["joints"]
    print(f"acceptance run in {took:.1f} s; peak |e| rig / co-simulation (mrad): " + ", ".join(
        f"{k} {got[k]['peak_e'] * 1e3:.3f}/{want[k]['peak_e'] * 1e3:.3f}" for k in want))
    for k in want:
        ratio = got[k]["peak_e"] / want[k]["peak_e"]
        assert PEAK_BAND[0] <= ratio <= PEAK_BAND[1], (k, got[k], want[k])
        assert got[k]["ss_e"] < 0.1 * want[k]["peak_e"], (k, got[k])   # at rest at the end
    msgs = read_tlog(out / "run.tlog", dialect())
    kinds: dict = {}
    for msg in msgs:
        kinds[(msg.get_type(), msg.get_srcSystem())] = \
            kinds.get((msg.get_type(), msg.get_srcSystem()), 0) + 1
    assert kinds.get(("HEARTBEAT", 1), 0) >= 2 and kinds.get(("HEARTBEAT", 255), 0) >= 2
    # 4 s of line at 1 kHz, reported 1 cycle in 10
    for kind in ("ARM_JOINT_STATE", "ARM_ESTIMATE", "ARM_STATUS"):
        assert kinds.get((kind, 1), 0) >= 390, (kind, kinds)
    last = [m for m in msgs if m.get_type() == "ARM_JOINT_STATE"][-1]
    q0 = np.array([0.0, 0.5, 1.1, 0.0, 0.9, 0.0])
    end = np.asarray(default_arm.fk(q0), float)[:3, 3] + [-0.12, 0.20, -0.08]
    reached = np.asarray(default_arm.fk(np.array(last.q[:6])), float)[:3, 3]
    assert np.linalg.norm(reached - end) < LINE_END_TOL


def test_a_second_client_watches_a_run(tmp_path, keyed):
    """`tvude sil` serving, `tvude run --link` driving it, and meanwhile a second client in a
    process of its own (tests/watch_client.py: mavutil, unsigned HEARTBEATs only) on the same
    address: it receives the firmware's HEARTBEATs and the same telemetry the host logs, the
    whole line through."""
    import json

    from tvude.host.rig.firmware_rig import free_port
    from tvude.host.run.runlog import read_tlog
    from tvude.host.wire.mavlink_dialect import dialect

    skip_unless("unix")
    _key, key_file = keyed
    port = free_port()
    sil = _tvude("sil", "--mavlink", f"udpin:127.0.0.1:{port}", "--key", key_file)
    try:
        said = [sil.stdout.readline()]
        while said[-1] and "serving MAVLink" not in said[-1]:   # EOF: it exited
            said.append(sil.stdout.readline())
        if not said[-1]:
            sil.wait(30)
            raise AssertionError("".join(said) + sil.stderr.read()[-2000:])
        watcher = subprocess.Popen([sys.executable, str(Path(__file__).parent /
                                                        "watch_client.py"), str(port), "120"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)   # it is a client before the run starts
        out = tmp_path / "out"
        run = subprocess.run([sys.executable, "-m", "tvude.host.cli", "run", "--link",
                              f"udp:127.0.0.1:{port}", "--key", key_file, "--task", "line",
                              "--out", str(out), "--timeout", "30"],
                             capture_output=True, text=True, timeout=300)
        seen_out, seen_err = watcher.communicate(timeout=130)
    finally:
        sil.send_signal(signal.SIGTERM)
        sil.wait(30)
    assert run.returncode == 0, run.stderr[-2000:]
    assert watcher.returncode == 0, seen_err[-2000:]
    seen = json.loads(seen_out.splitlines()[-1])
    host = [m for m in read_tlog(out / "run.tlog", dialect())
            if m.get_type() == "ARM_JOINT_STATE"]
    print(f"second client: {seen}; the host logged {len(host)} ARM_JOINT_STATEs")
    assert seen["counts"].get("HEARTBEAT", 0) >= 2
    assert 3 in seen["states"]                                 # it saw the arm TRACKING
    assert seen["counts"].get("ARM_JOINT_STATE", 0) >= len(host) // 2
    # the line to its end (the host stops logging when it disarms; the watcher goes on)
    assert seen["seq_max"] >= max(m.setpoint_seq for m in host)
    assert sil.returncode == 0


def test_ctrl_c_mid_move_holds_then_disarms(fw_cmd, keyed, tmp_path):
    """SIGINT (Ctrl-C) while the arm moves: the run holds, disarms, writes its logs and exits
    130; the firmware's last reports say IDLE (disarmed), not TRACKING.

    The SIGINT goes when the run's progress line first shows a setpoint of the line applied
    (the firmware tracks it). The move cannot end first: the rig makes up no lost time
    (max_late), so it runs at most PACE + LATE_CYCLES cycles a second, and the line's
    MOVE_CYCLES leave the signal over a minute to land."""
    import re
    import threading

    from tvude.host.rig.sil_service import LATE_CYCLES
    from tvude.host.run.runlog import read_tlog
    from tvude.host.wire.mavlink_dialect import dialect

    key, key_file = keyed
    out = tmp_path / "out"
    assert (MOVE_CYCLES - LATE_CYCLES) / PACE > 60.0
    with FreeRig(fw_cmd, key, tmp_path, max_late=LATE_CYCLES) as rig:
        p = _tvude("run", "--link", rig.address, "--key", key_file, "--task", "line",
                   "--out", str(out), "--timeout", "10")
        said: list[str] = []
        reader = threading.Thread(target=lambda: said.extend(iter(lambda: p.stderr.read(1),
                                                                  "")), daemon=True)
        reader.start()
        moving = re.compile(r"\]\s+(\d+\.\d)%")   # the progress bar: % of the line applied
        end = time.monotonic() + 600                 # a ceiling: the rig and the host start
        while p.poll() is None and time.monotonic() < end and not any(
                float(x) > 0 for x in moving.findall("".join(said))):
            time.sleep(0.05)
        assert p.poll() is None, "".join(said)[-2000:]
        p.send_signal(signal.SIGINT)
        p.wait(timeout=120)
        rig.finish()
    reader.join(60)                           # its stderr to the end
    err = "".join(said)
    assert p.returncode == 130, err[-2000:]
    assert "interrupted (Ctrl-C): hold, then disarm" in err and "→ disarmed" in err
    tlog = next(out.glob("*.tlog"))
    states = [m.state for m in read_tlog(tlog, dialect()) if m.get_type() == "ARM_STATUS"]
    assert State.TRACKING in states           # it was tracking ...
    assert states[-1] == State.IDLE           # ... and the firmware ends disarmed
