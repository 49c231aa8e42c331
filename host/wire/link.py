"""The host's end of the arm's MAVLink 2 link (docs/link.md): commands, the setpoint stream,
the PARAM protocol and the firmware's per-cycle state, signed with the key of a key file.

    with ArmLink("udp:127.0.0.1:14560", n=6, key=load_key(path)) as arm:
        arm.connect()                  # the firmware's HEARTBEAT, or LinkError after timeout
        arm.command("arm")             # MAV_RESULT
        arm.send_setpoint(seq, t, q, qd, qdd)
        for state in arm.poll(0.01): ...

Addresses: `udp:HOST:PORT` (this end sends first: the firmware listens there), `udpin:HOST:PORT`
(this end listens), `serial:DEVICE[:BAUD]`. The transport is pymavlink's mavutil; the
frames are parsed and signed here with the dialect's own module (host/wire/mavlink_dialect.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tvude.codegen.errors import LinkError, ModelError, OutputError
from tvude.codegen.mavlink import FIRMWARE_COMPID, FIRMWARE_SYSID
from tvude.codegen.names import Mode

from . import mavlink_dialect as mavmod

HEARTBEAT_PERIOD = 0.25   # s: the host's HEARTBEAT (the firmware holds after 1.5 s without)
FIRMWARE_LOST = 3.0       # s without the firmware's HEARTBEAT: "firmware lost"
KEY_HEX = 64
DEFAULT_KEY = Path("~/.config/tvude/mavlink.key")
COMMANDS = {"arm": ("MAV_CMD_COMPONENT_ARM_DISARM", 1.0),
            "disarm": ("MAV_CMD_COMPONENT_ARM_DISARM", 0.0),
            "controller": ("ARM_CMD_SET_CONTROLLER", None), "reset": ("ARM_CMD_RESET", 0.0),
            "hold": ("ARM_CMD_HOLD", 0.0), "compliant": ("ARM_CMD_COMPLIANT", None)}
# ARM_CONTROLLER by name: the core's mode numbers (codegen/names.py, the dialect checked equal)
CONTROLLERS = {m.name.lower(): m.value for m in Mode}
SETPOINT_WIRE = np.float32   # ARM_SETPOINT's q_des, qd_des, qdd_des (codegen/dialect)


def setpoint_on_wire(values) -> np.ndarray:
    """A setpoint's values as ARM_SETPOINT carries them: rounded to float32 (to nearest, as
    pymavlink packs them), back as doubles, which is what the firmware's FIFO holds. Both ends
    of a comparison with the rig use it: the link sends these values and the direct
    co-simulation's plan is made of them (host/sim/bench.py), so that the rig and the
    co-simulation track the same setpoint (docs/link.md: float32 resolves 2.4e-7 rad at
    3 rad). A value beyond float32's range becomes ±inf, which the firmware refuses."""
    with np.errstate(over="ignore"):
        return np.asarray(values, dtype=float).astype(SETPOINT_WIRE).astype(float)


def load_key(path: str | Path) -> bytes:
    """The 32-byte signing key of a key file: 64 hex characters, an optional trailing newline.
    Anything else is a one-line LinkError."""
    p = Path(path).expanduser()
    try:
        text = p.read_text()
    except OSError as exc:
        raise LinkError(f"key file {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise LinkError(f"key file {p}: not text (64 hex characters expected)") from None
    body = text[:-1] if text.endswith("\n") else text
    if len(body) != KEY_HEX:
        raise LinkError(f"key file {p}: {len(body)} characters, expected {KEY_HEX} hex "
                        "characters (32 bytes)")
    try:
        return bytes.fromhex(body)
    except ValueError:
        raise LinkError(f"key file {p}: not hexadecimal (64 hex characters expected)") from None


def new_key(path: str | Path) -> Path:
    """A fresh random key written to `path` (mode 0600; an existing file is not replaced)."""
    import os
    import secrets

    p = Path(path).expanduser()
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:   # a file where its folder should be, or no right to make it
        raise OutputError(f"key file {p}: cannot make its folder: {exc.strerror or exc}") from None
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise OutputError(f"key file {p} exists: remove it first to rotate the key") from None
    except OSError as exc:
        raise OutputError(f"key file {p}: {exc.strerror or exc}") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p


@dataclass
class ArmState:
    """One control cycle as the firmware reported it (numpy arrays of length n)."""

    cycle: int
    time: float
    state: int
    controller: int
    reason: int
    core_status: int
    setpoint_seq: int
    queued: int
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    e: np.ndarray
    d_hat: np.ndarray
    kappa: np.ndarray
    drive_faults: np.ndarray
    loop: dict = field(default_factory=dict)   # period_mean_us, jitter_us, max_exec_us, overruns


def _mavutil_address(address: str) -> tuple[str, dict]:
    kind, _, rest = address.partition(":")
    if kind == "udp" and rest:
        return f"udpout:{rest}", {}
    if kind == "udpin" and rest:
        return f"udpin:{rest}", {}
    if kind == "serial" and rest:
        dev, _, baud = rest.partition(":")
        try:
            return dev, {"baud": int(baud) if baud else 115200}
        except ValueError:
            raise ModelError(f"link address '{address}': the baud rate is not a number") from None
    raise ModelError(f"link address '{address}': expected udp:HOST:PORT, udpin:HOST:PORT or "
                     "serial:DEVICE[:BAUD]")


class ArmLink:
    def __init__(self, address: str, n: int, key: bytes | None, timeout: float = 3.0,
                 on_message: Callable[[bytes, float], None] | None = None, link_id: int = 0):
        self.address, self.n, self.key, self.timeout = address, n, key, timeout
        self.on_message = on_message
        self.mav = mavmod.dialect()
        self.enc = mavmod.encoder(key, link_id)
        self.conn = None
        self.rejected: dict = {}
        self.statustexts: list[tuple[int, str]] = []
        self.acks: dict[int, int] = {}
        self.params: dict[str, float] = {}
        self.param_index: dict[int, str] = {}
        self.param_count: int | None = None
        self.firmware_heartbeat: float | None = None   # time.monotonic() of the last
        self.firmware_mode: int | None = None           # its custom_mode: ARM_STATE
        self.bad_frames = 0
        self._partial: dict[int, dict] = {}
        self._states: list[ArmState] = []
        self._last_heartbeat = -1e9

    # -- the transport ------------------------------------------------------------------
    def open(self) -> None:
        """The transport only (the lockstep rig: the firmware runs no cycle before SYNC)."""
        if self.conn is not None:
            return
        from pymavlink import mavutil

        device, kw = _mavutil_address(self.address)
        try:
            self.conn = mavutil.mavlink_connection(device, source_system=255,
                                                   source_component=190, **kw)
        except Exception as exc:   # mavutil raises what its transport raises
            raise LinkError(f"link {self.address}: cannot open: {exc}") from None

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def __enter__(self) -> ArmLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _send(self, msg) -> None:
        self.open()
        frame = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) % 256
        self.conn.write(frame)
        if self.on_message is not None:
            self.on_message(bytes(frame), time.time())

    def _pump(self, timeout: float) -> bool:
        """Read what has arrived (waiting up to `timeout` s for the first bytes); True if
        anything came."""
        self.open()
        got = False
        end = time.monotonic() + timeout
        while True:
            data = self.conn.recv(65536) if hasattr(self.conn, "recv") else b""
            if data:
                got = True
                for msg in self.enc.parse_buffer(bytearray(data)) or []:
                    self._dispatch(msg)
                continue
            if got or time.monotonic() >= end:
                return got
            self._wait_readable(min(0.01, max(0.0, end - time.monotonic())))

    def _wait_readable(self, timeout: float) -> None:
        import select

        port = getattr(self.conn, "port", None)
        sock = port if port is not None and hasattr(port, "fileno") else None
        try:
            if sock is not None:
                select.select([sock], [], [], timeout)
                return
        except (OSError, ValueError):
            pass
        time.sleep(timeout)

    # -- what arrives -------------------------------------------------------------------
    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad_frames += 1
            return
        if self.on_message is not None:
            self.on_message(bytes(msg.get_msgbuf()), time.time())
        if msg.get_srcSystem() != FIRMWARE_SYSID or msg.get_srcComponent() != FIRMWARE_COMPID:
            return
        if kind == "HEARTBEAT":
            self.firmware_heartbeat = time.monotonic()
            self.firmware_mode = msg.custom_mode
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        elif kind == "PARAM_VALUE":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            pid = pid.rstrip("\0")
            self.params[pid] = float(msg.param_value)
            self.param_index[msg.param_index] = pid
            self.param_count = msg.param_count
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.statustexts.append((msg.severity, text.rstrip("\0")))
        elif kind in ("ARM_JOINT_STATE", "ARM_ESTIMATE", "ARM_STATUS"):
            part = self._partial.setdefault(msg.cycle, {})
            part[kind] = msg
            if kind == "ARM_STATUS":
                self.rejected = {"unsigned": msg.rejected_unsigned,
                                 "signature": msg.rejected_signature,
                                 "replay": msg.rejected_replay, "bad": msg.bad_messages}
            if len(part) == 3:
                self._states.append(self._state(part))
                del self._partial[msg.cycle]
                for old in [c for c in self._partial if c < msg.cycle - 10]:
                    del self._partial[old]   # a cycle whose messages never all came

    def _state(self, part: dict) -> ArmState:
        n = self.n
        js, es, st = part["ARM_JOINT_STATE"], part["ARM_ESTIMATE"], part["ARM_STATUS"]

        def arr(v):
            return np.array(v[:n], dtype=float)

        return ArmState(cycle=st.cycle, time=js.time_usec * 1e-6, state=st.state,
                        controller=st.controller, reason=st.reason,
                        core_status=st.core_status, setpoint_seq=js.setpoint_seq,
                        queued=js.queued, q=arr(js.q), qd=arr(js.qd), tau=arr(js.tau),
                        e=arr(es.e), d_hat=arr(es.d_hat), kappa=arr(es.kappa),
                        drive_faults=np.array(st.drive_faults[:n], dtype=np.uint8),
                        loop={"period_mean_us": st.period_mean_us, "jitter_us": st.jitter_us,
                              "max_exec_us": st.max_exec_us, "overruns": st.overruns})

    def poll(self, timeout: float = 0.0) -> list[ArmState]:
        """Every complete cycle received since the last poll (waiting up to `timeout` s for
        something to arrive when nothing is waiting)."""
        if not self._states:
            self._pump(timeout)
        else:
            self._pump(0.0)
        out, self._states = self._states, []
        return out

    def wait_cycle(self, cycle: int, timeout: float) -> ArmState:
        """The state of `cycle` (earlier ones are dropped); LinkError after `timeout` s."""
        end = time.monotonic() + timeout
        while True:
            for i, s in enumerate(self._states):
                if s.cycle == cycle:
                    self._states = self._states[i + 1:]
                    return s
            self._states = [s for s in self._states if s.cycle > cycle]
            left = end - time.monotonic()
            if left <= 0:
                raise LinkError(f"link {self.address}: no state of cycle {cycle} within "
                                f"{timeout:g} s")
            self._pump(min(left, 0.05))

    @property
    def firmware_lost(self) -> bool:
        return self.firmware_heartbeat is None or \
            time.monotonic() - self.firmware_heartbeat > FIRMWARE_LOST

    # -- what is sent -------------------------------------------------------------------
    def heartbeat(self, force: bool = False) -> None:
        """The host's HEARTBEAT, at most every HEARTBEAT_PERIOD s (call often)."""
        now = time.monotonic()
        if force or now - self._last_heartbeat >= HEARTBEAT_PERIOD:
            m = self.mav
            self._send(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID,
                                                   0, 0, m.MAV_STATE_ACTIVE, 3))
            self._last_heartbeat = now

    def connect(self) -> None:
        """Open the link and wait for the firmware's HEARTBEAT (the host's go out meanwhile);
        a LinkError naming the address after `timeout` s."""
        self.open()
        end = time.monotonic() + self.timeout
        self.firmware_heartbeat = None
        while self.firmware_heartbeat is None:
            if time.monotonic() > end:
                raise LinkError(f"link {self.address}: no HEARTBEAT from the firmware within "
                                f"{self.timeout:g} s")
            self.heartbeat()
            self._pump(0.05)

    def send_setpoint(self, seq: int, t: float, q, qd, qdd) -> None:
        n = self.n

        def pad(v):
            v = setpoint_on_wire(v).ravel().tolist()
            if len(v) != n:
                raise ValueError(f"setpoint of {len(v)} values, the arm has {n} joints")
            return v + [0.0] * (9 - n)

        self._send(self.mav.MAVLink_arm_setpoint_message(
            int(round(t * 1e6)), seq & 0xFFFFFFFF, n, pad(q), pad(qd), pad(qdd)))

    def send_command(self, name: str, arg: float = 0) -> int:
        """COMMAND_LONG for `name` (see COMMANDS), not waiting for its ACK: the command id."""
        if name not in COMMANDS:
            raise ModelError(f"command '{name}': choose {', '.join(COMMANDS)}")
        cmd_name, fixed = COMMANDS[name]
        cmd = getattr(self.mav, cmd_name)
        p1 = fixed if fixed is not None else float(arg)
        self.acks.pop(cmd, None)
        self._send(self.mav.MAVLink_command_long_message(
            FIRMWARE_SYSID, FIRMWARE_COMPID, cmd, 0, p1, 0, 0, 0, 0, 0, 0))
        return cmd

    def command(self, name: str, arg: float = 0) -> int:
        """A command and its COMMAND_ACK: the MAV_RESULT; LinkError if none within timeout.
        "controller" takes the ARM_CONTROLLER number (or a name: tvude, ude, pd)."""
        if isinstance(arg, str):
            if arg not in CONTROLLERS:
                raise ModelError(f"controller '{arg}': choose {', '.join(CONTROLLERS)}")
            arg = CONTROLLERS[arg]
        cmd = self.send_command(name, arg)
        end = time.monotonic() + self.timeout
        while cmd not in self.acks:
            if time.monotonic() > end:
                raise LinkError(f"link {self.address}: no COMMAND_ACK for {name} within "
                                f"{self.timeout:g} s")
            self.heartbeat()
            self._pump(0.02)
        return self.acks.pop(cmd)

    # -- parameters ---------------------------------------------------------------------
    def _wait(self, done: Callable[[], bool], what: str) -> None:
        end = time.monotonic() + self.timeout
        while not done():
            if time.monotonic() > end:
                raise LinkError(f"link {self.address}: {what} not answered within "
                                f"{self.timeout:g} s")
            self.heartbeat()
            self._pump(0.02)

    def param_list(self) -> dict[str, float]:
        """Every parameter (PARAM_REQUEST_LIST; the missing ones asked again by index)."""
        self.param_index.clear()
        self._send(self.mav.MAVLink_param_request_list_message(FIRMWARE_SYSID,
                                                               FIRMWARE_COMPID))
        self._wait(lambda: self.param_count is not None and
                   len(self.param_index) >= self.param_count, "PARAM_REQUEST_LIST")
        return {self.param_index[i]: self.params[self.param_index[i]]
                for i in sorted(self.param_index)}

    def param_get(self, id: str | int) -> float:
        """One parameter by id (or index)."""
        if isinstance(id, int):
            self.param_index.pop(id, None)
            self._send(self.mav.MAVLink_param_request_read_message(
                FIRMWARE_SYSID, FIRMWARE_COMPID, b"", id))
            self._wait(lambda: id in self.param_index, f"PARAM_REQUEST_READ {id}")
            return self.params[self.param_index[id]]
        self.params.pop(id, None)
        self._send(self.mav.MAVLink_param_request_read_message(
            FIRMWARE_SYSID, FIRMWARE_COMPID, id.encode(), -1))
        self._wait(lambda: id in self.params, f"PARAM_REQUEST_READ {id}")
        return self.params[id]

    def send_param_set(self, id: str, value: float) -> None:
        """PARAM_SET, not waiting for its echo (the lockstep rig)."""
        self._send(self.mav.MAVLink_param_set_message(
            FIRMWARE_SYSID, FIRMWARE_COMPID, id.encode(), float(value),
            self.mav.MAV_PARAM_TYPE_REAL32))

    def param_set(self, id: str, value: float) -> tuple[bool, float]:
        """PARAM_SET: (accepted, the value now). A refusal echoes the old value (and the
        firmware's STATUSTEXT says why: in self.statustexts)."""
        self.params.pop(id, None)
        said = len(self.statustexts)
        self.send_param_set(id, value)
        self._wait(lambda: id in self.params, f"PARAM_SET {id}")
        self._pump(0.0)    # its STATUSTEXT, if refused, follows in the same datagram
        now = self.params[id]
        refused = any(t.startswith("PARAM_SET refused") for _, t in self.statustexts[said:])
        return bool(not refused and np.float32(value) == np.float32(now)), now
