"""Test-side stand-in for the rig (docs/bus.md, "The rig"): a minimal CPython driver that plays
the hub, the drives and the host's MAVLink link against the firmware running under the real
unix MicroPython. Not the real rig (host/rig/firmware_rig.py, whose own tests run the
firmware in it): just enough to drive one cycle at a time and see what the firmware sent.
Bus frames are the generated DBC's, encoded and decoded with cantools (fw_frames); link
frames are pymavlink's (mavgen's module of the dialect), signed with KEY. The datagrams are
tvude.codegen.rig_protocol's, the states the generated ones (fw_names).
"""

from __future__ import annotations

import atexit
import functools
import shutil
import socket
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import fw_frames
from fw_names import State
from tvude.codegen.rig_protocol import (
    BYE,
    DONE,
    FLAG_CONTROL,
    HELLO,
    SYNC,
    pack_datagram,
    unpack_datagram,
)
from tvude.host.wire import mavlink_dialect as mav

ARM, DISARM, RESET, MODE = 1, 2, 3, 4      # the driver's names for the MAVLink commands
KEY = bytes(range(32))                     # the test link's signing key
HOST = mav.encoder(KEY)                    # signs every frame it packs; timestamps ascend


def frame(can_id: int, data: bytes, bus: int = 0, flags: int = 0, cycle: int = 0) -> bytes:
    return pack_datagram(bus, can_id, data, cycle, flags)


def _pack(msg, enc=None) -> bytes:
    enc = enc or HOST
    out = msg.pack(enc)
    enc.seq = (enc.seq + 1) % 256
    return bytes(out)


def setpoint(seq: int, q, qd, qdd, enc=None) -> bytes:
    n = len(q)
    pad = [0.0] * (9 - n)
    return _pack(mav.dialect().MAVLink_arm_setpoint_message(
        seq * 1000, seq, n, list(q) + pad, list(qd) + pad, list(qdd) + pad), enc)


def command(code: int, arg: int = 0, enc=None) -> bytes:
    m = mav.dialect()
    arm = m.MAV_CMD_COMPONENT_ARM_DISARM
    cmd, p1 = {ARM: (arm, 1), DISARM: (arm, 0), RESET: (m.ARM_CMD_RESET, 0),
               MODE: (m.ARM_CMD_SET_CONTROLLER, arg)}.get(code, (code, arg))
    return _pack(m.MAVLink_command_long_message(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0), enc)


def heartbeat(enc=None) -> bytes:
    m = mav.dialect()
    return _pack(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0,
                                             3), enc)


@functools.cache
def key_file() -> str:
    """The test key as a file, one per process (KEY never changes), removed at exit: a
    folder per firmware started had left thousands in /tmp."""
    folder = tempfile.mkdtemp(prefix="tvude-fw-key-")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    path = Path(folder) / "mavlink.key"
    path.write_text(KEY.hex() + "\n")
    return str(path)


@dataclass
class Telemetry:
    cycle: int
    state: str
    reason: int
    status: int
    stats: tuple
    q: tuple
    qd: tuple
    tau: tuple
    d_hat: tuple
    kappa: tuple
    e: tuple


def telemetry_of(msgs: dict, n: int) -> Telemetry:
    """The cycle's ARM_JOINT_STATE, ARM_ESTIMATE and ARM_STATUS as one record."""
    js, es, st = msgs["ARM_JOINT_STATE"], msgs["ARM_ESTIMATE"], msgs["ARM_STATUS"]
    assert js.cycle == es.cycle == st.cycle and js.n == es.n == n

    def t(v):
        return tuple(float(x) for x in v[:n])

    stats = (float(st.period_mean_us), float(st.jitter_us), float(st.max_exec_us),
             float(st.overruns))
    return Telemetry(st.cycle, State(st.state).name, st.reason, st.core_status, stats, t(js.q),
                     t(js.qd), t(js.tau), t(es.d_hat), t(es.kappa), t(es.e))


class Rig:
    def __init__(self, micropython: str, n: int, cwd: str | None = None, key: str | None = "",
                 link_port: int | None = None):
        """`key`: the firmware's key file ("": KEY's; None: none)."""
        self.n = n
        self.hub = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.hub.bind(("127.0.0.1", 0))
        self.hub.settimeout(5.0)
        self.host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.host.bind(("127.0.0.1", 0))
        self.host.settimeout(5.0)
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        self.link_port = link_port or probe.getsockname()[1]
        probe.close()
        key = key_file() if key == "" else key
        self.proc = subprocess.Popen(
            [micropython, "-m", "main", "--rig", f"127.0.0.1:{self.hub.getsockname()[1]}",
             "--link", str(self.link_port)] + (["--key-file", key] if key else []),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd)
        self.decoder = mav.encoder(KEY)    # checks the firmware's signatures
        self.received: list = []           # every MAVLink message of the last cycle
        data, self.fw = self.hub.recvfrom(256)        # HELLO
        hello = unpack_datagram(data)
        assert hello is not None and hello.control and hello.can_id == HELLO, data
        self.k = 0
        # the firmware sends to whoever spoke on its link first: a HEARTBEAT (the firmware
        # holds when the host's stop for 1.5 s: `heartbeats` sends one every cycle)
        self.pending: list[bytes] = [heartbeat()]
        self.heartbeats = True
        self.summary = ""

    def send_link(self, datagram: bytes) -> None:
        self.pending.append(datagram)

    def cycle(self, q=None, qd=None, setpoint_q=None, faults=0, feedback=True,
              extra=()) -> tuple[dict, list, Telemetry | None]:
        """One lockstep cycle: link datagrams, feedback frames, `extra` bus datagrams, SYNC;
        then the firmware's frames until DONE. Returns ({joint: torque}, all frames,
        telemetry)."""
        n = self.n
        q = q if q is not None else [0.1] * n
        qd = qd if qd is not None else [0.0] * n
        if self.heartbeats and self.k % 100 == 0:
            self.pending.append(heartbeat())
        if setpoint_q is not None:
            self.pending.append(setpoint(self.k, setpoint_q, [0.0] * n, [0.0] * n))
        for d in self.pending:
            self.host.sendto(d, ("127.0.0.1", self.link_port))
        self.pending = []
        if feedback:
            defn = fw_frames.bus()[0]
            for j in range(n):
                f = faults if j == 0 else 0
                self.hub.sendto(frame(defn.ids("fb")[j], fw_frames.fb_frame(j, q[j], qd[j], f),
                                      bus=defn.bus_of_joint[j], cycle=self.k), self.fw)
        for d in extra:
            self.hub.sendto(d, self.fw)
        self.hub.sendto(frame(SYNC, struct.pack("<d", self.k * 1e-3), flags=FLAG_CONTROL,
                              cycle=self.k), self.fw)
        torques, frames = {}, []
        while True:
            data, _ = self.hub.recvfrom(256)
            d = unpack_datagram(data)
            assert d is not None, data                 # the firmware sends none malformed
            if d.control:
                if d.can_id == DONE:
                    assert d.cycle == self.k
                    break
                continue
            frames.append((d.bus, d.can_id, d.data))
            cmd = fw_frames.decode_cmd(d.can_id, d.data)
            if cmd is not None:
                torques[cmd[0]] = cmd[1]
        telemetry = None
        self.received = []
        parts: dict = {}
        self.host.setblocking(False)
        try:
            while True:
                for msg in self.decoder.parse_buffer(bytearray(self.host.recv(65536))) or []:
                    assert msg.get_type() != "BAD_DATA", msg
                    self.received.append(msg)
                    parts[msg.get_type()] = msg
                    if msg.get_type() == "ARM_STATUS":
                        telemetry = telemetry_of(parts, n)
        except BlockingIOError:
            pass
        self.host.settimeout(5.0)
        self.k += 1
        return torques, frames, telemetry

    def close(self) -> str:
        """BYE; the firmware prints its summary line and exits. Returns its output."""
        if self.summary:
            return self.summary
        if self.proc.poll() is None:
            self.hub.sendto(frame(BYE, b"", flags=FLAG_CONTROL, cycle=self.k), self.fw)
            try:
                out, _ = self.proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, _ = self.proc.communicate()
        else:
            out = self.proc.stdout.read()
        self.hub.close()
        self.host.close()
        self.summary = out
        return out


def summary_fields(text: str) -> dict[str, str]:
    line = next(x for x in text.splitlines() if x.startswith("tvude-fw:"))
    return dict(kv.split("=", 1) for kv in line.split()[1:])
