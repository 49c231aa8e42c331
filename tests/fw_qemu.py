"""Run a script on MicroPython for the emulated Cortex-M7 (qemu port, MPS2_AN500) through its
raw REPL on the serial port, and the same script in the sim hardware layer's scenario."""

from __future__ import annotations

import os
import select
import subprocess
import time
from pathlib import Path

import fw_frames
from fw_rig_driver import ARM, KEY, command, heartbeat, setpoint

QEMU = ["qemu-system-arm", "-machine", "mps2-an500", "-nographic", "-monitor", "null",
        "-semihosting", "-serial", "stdio"]


def _read_until(proc: subprocess.Popen, marker: bytes, timeout: float) -> bytes:
    out = b""
    end = time.monotonic() + timeout
    fd = proc.stdout.fileno()
    while marker not in out:
        left = end - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no {marker!r} from QEMU; got {out[-400:]!r}")
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                raise RuntimeError(f"QEMU ended; got {out[-400:]!r}")
            out += chunk
    return out


def run_on_m7(elf: Path, script: str, timeout: float = 60.0, extra=()) -> str:
    """The script's stdout (raw REPL: ^A, the code, ^D → OK<stdout>^D<stderr>^D)."""
    proc = subprocess.Popen([*QEMU, *extra, "-kernel", str(elf)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        _read_until(proc, b">>> ", timeout)
        proc.stdin.write(b"\r\x01")
        proc.stdin.flush()
        _read_until(proc, b"raw REPL; CTRL-B to exit\r\n>", timeout)
        data = script.encode()
        for i in range(0, len(data), 256):       # the UART is slow: feed it in pieces
            proc.stdin.write(data[i:i + 256])
            proc.stdin.flush()
            time.sleep(0.01)
        proc.stdin.write(b"\x04")
        proc.stdin.flush()
        out = _read_until(proc, b"\x04>", timeout)
    finally:
        proc.kill()
        proc.wait()
    body = out.split(b"OK", 1)[1]
    stdout, stderr = body.split(b"\x04")[:2]
    if stderr.strip():
        raise RuntimeError(stderr.decode(errors="replace"))
    return stdout.decode().replace("\r\n", "\n")


def sim_script(n: int, cycles: int, q, q_des, qd=None) -> str:
    """The sim scenario: the arm still at q, a setpoint q_des every cycle (each signed afresh
    by the sim), a HEARTBEAT at cycle 1, ARM at cycle 2; prints the states, the summary line
    and the last torques."""
    qd = qd or [0.0] * n
    fb = fw_frames.ids("fb")
    frames = [(fb[j], fw_frames.fb_frame(j, q[j], qd[j])) for j in range(n)]
    sp = setpoint(1, q_des, [0.0] * n, [0.0] * n)
    return (
        "import hw_sim, fw_app\n"
        f"hw = hw_sim.Hardware({frames!r}, {sp!r}, {{1: {heartbeat()!r}, 2: {command(ARM)!r}}}, "
        f"{cycles}, {KEY!r})\n"
        "app = fw_app.App(hw)\n"
        "app.run()\n"
        "print('STATES', bytes(hw.states).hex())\n"
        "print(app.summary())\n"
        "print('TAU', bytes(app.tau).hex())\n"
        "print('SENT', hw.sent)\n")
