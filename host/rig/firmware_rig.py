"""The software-in-the-loop rig: the firmware as its own process, the drives and the plant
FMU here, CAN frames over loopback UDP, in lockstep (docs/bus.md, "The rig").

    hub        a UDP socket on 127.0.0.1:PORT; every frame sent to it goes to every registered
               participant (HELLO) but its sender, like a real bus, and to the drive emulator
    lockstep   cycle k: SETPOINT(k) to the firmware's link port, the drives' FB (+ STATUS)
               frames of cycle k, SYNC(k); the firmware answers with its CMD frames, its
               TELEMETRY and DONE(k); the drives apply the torques and the FMU steps by T.

Nothing depends on wall-clock time but the 2 s a cycle may take: the same inputs give the
same frames, the same log and the same run on any machine.
"""

from __future__ import annotations

import hashlib
import select
import socket
import struct
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tvude.codegen.errors import FirmwareError, LinkError, ModelError, RigError
from tvude.codegen.names import Mode
from tvude.codegen.rig_protocol import (
    BYE,
    CLIENT_HELLO,
    DONE,
    HELLO,
    SYNC,
    Datagram,
    control,
    pack_datagram,
    unpack_datagram,
)
from tvude.host.sim.cosim import PLANT_SIGNALS, Event, Run, Setpoints
from tvude.host.wire.link import ArmLink, ArmState

from .drives import DriveEmulator

HEARTBEAT_CYCLES = 250   # the rig's host HEARTBEAT, by cycles (the firmware's bound: 1.5 s)
CYCLE_TIMEOUT = 2.0   # s of wall clock the firmware has for one cycle
ARM_CYCLES = 100      # cycles the firmware has to arm


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Hub:
    """The rig's bus: forwards every frame to every participant but its sender."""

    port: int = 0
    participants: list = field(default_factory=list)
    clients: set = field(default_factory=set)  # tools, whose HELLO says so: not the firmware
    joined: dict = field(default_factory=dict)  # participant -> len(log) when it registered
    malformed: int = 0
    log: list = field(default_factory=list)   # (cycle, source, bus, id, data): the bus trace
    keep_log: bool = True                     # False: no trace (the free-running service)

    def __post_init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.port))
        self.port = self.sock.getsockname()[1]

    def send(self, raw: bytes, exclude=None) -> None:
        for addr in self.participants:
            if addr != exclude:
                self.sock.sendto(raw, addr)

    def frame(self, bus: int, can_id: int, data: bytes, cycle: int) -> None:
        """A frame from the rig's own nodes (the drives)."""
        if self.keep_log:
            self.log.append((cycle, "rig", bus, can_id, data))
        self.send(pack_datagram(bus, can_id, data, cycle))

    def receive(self, timeout: float) -> tuple[Datagram, tuple] | None:
        """The next datagram from a participant (HELLO and BYE handled, frames forwarded),
        or None on timeout or when it was handled here."""
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return None
        raw, addr = self.sock.recvfrom(2048)
        d = unpack_datagram(raw)
        if d is None:
            self.malformed += 1
            return None
        if d.control:
            if d.can_id == HELLO and addr not in self.participants:
                self.participants.append(addr)
                self.joined[addr] = len(self.log)
                if d.data == CLIENT_HELLO:
                    self.clients.add(addr)
            elif d.can_id == BYE and addr in self.participants:
                self.participants.remove(addr)
            return (d, addr) if d.can_id not in (HELLO, BYE) else None
        self.send(raw, exclude=addr)
        return d, addr

    def close(self) -> None:
        self.sock.close()


class Rig:
    """One firmware process, its drives and the plant, in lockstep. Use as a context manager;
    `start` launches the firmware and waits for its HELLO."""

    def __init__(self, defn, db, plant, firmware_cmd: Sequence[str], work: Path | None = None,
                 port: int = 0, key: bytes | None = None, link_port: int = 0,
                 key_file: Path | None = None):
        self.defn, self.db, self.plant = defn, db, plant
        self.firmware_cmd = list(firmware_cmd)
        self.drives = DriveEmulator(defn, db)
        try:
            self.hub = Hub(port)
        except OSError as exc:
            raise RigError(f"rig: cannot open the bus on 127.0.0.1:{port}: "
                           f"{exc.strerror or exc}") from None
        self.link_port = link_port or free_port()
        # the link is signed: a key of this run's own unless given (the firmware reads it
        # from a key file)
        import secrets

        self.key = key if key is not None else secrets.token_bytes(32)
        self._keydir = tempfile.TemporaryDirectory(prefix="tvude-rig-key-")
        if key_file is not None:
            self.key_file = Path(key_file)
        else:
            self.key_file = Path(self._keydir.name) / "mavlink.key"
            self.key_file.write_text(self.key.hex() + "\n")
            self.key_file.chmod(0o600)
        self.link = ArmLink(f"udp:127.0.0.1:{self.link_port}", defn.n, self.key,
                            timeout=CYCLE_TIMEOUT)
        self._work = work
        self.proc: subprocess.Popen | None = None
        self.firmware_addr = None
        self.telemetry_bad = 0
        self.cycle = 0
        self.on_cycle: Callable[[Rig, int], None] | None = None  # a test's hook, before SYNC
        self.inject = None  # a fault injector (host/study/fault_injection.py): the seams below

    # -- the firmware process ----------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> None:
        self._log = tempfile.TemporaryFile() if self._work is None else open(
            Path(self._work) / "firmware.log", "w+b")
        cmd = self.firmware_cmd + ["--rig", f"127.0.0.1:{self.hub.port}", "--link",
                                   str(self.link_port), "--key-file", str(self.key_file)]
        try:
            self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)
        except OSError as exc:
            raise RigError(f"cannot start the firmware ({cmd[0]}): "
                           f"{exc.strerror or exc}") from None
        end = time.monotonic() + timeout
        while self.firmware_addr is None:
            self._check_alive()
            if time.monotonic() > end:
                raise RigError(f"the firmware sent no HELLO within {timeout:g} s: "
                               f"{self.firmware_output()}")
            self.hub.receive(0.05)
            self.firmware_addr = next((a for a in self.hub.participants
                                       if a not in self.hub.clients), None)

    def firmware_output(self, lines: int = 3) -> str:
        if not hasattr(self, "_log"):
            return ""
        self._log.seek(0)
        text = self._log.read().decode(errors="replace").strip().splitlines()
        return " | ".join(text[-lines:]) if text else "(no output)"

    def _check_alive(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise RigError(f"the firmware exited with status {self.proc.returncode}: "
                           f"{self.firmware_output()}")

    def finish(self, timeout: float = 2.0) -> dict[str, str] | None:
        """BYE to the firmware; it leaves its loop and prints its summary line (`tvude-fw:
        cycles=... allocated=...`), returned as {key: value}; None if it printed none within
        `timeout` s (a firmware that ignores BYE is terminated by close())."""
        if self.proc is None or self.firmware_addr is None:
            return None
        if self.proc.poll() is None:
            self.hub.sock.sendto(control(BYE, self.cycle), self.firmware_addr)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                return None
        self._log.seek(0)
        lines = self._log.read().decode(errors="replace").splitlines()
        line = next((x for x in reversed(lines) if x.startswith("tvude-fw:")), None)
        if line is None:
            return None
        return dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)

    def command(self, name: str, arg: float = 0) -> None:
        """A signed COMMAND_LONG (ArmLink.COMMANDS), applied in the next cycle."""
        self.link.send_command(name, arg)

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.hub.close()
        self.link.close()
        self._keydir.cleanup()
        if hasattr(self, "_log"):
            self._log.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- one cycle ---------------------------------------------------------------------------
    def step(self, t: float, q_des, qd_des, qdd_des, q_meas, qd_meas) -> ArmState:
        """Cycle k = self.cycle: setpoint, feedback, SYNC; wait for DONE; the drives' torques
        are then in self.drives.tau (not yet applied to the plant)."""
        k = self.cycle
        if k % HEARTBEAT_CYCLES == 0:
            self.link.heartbeat(force=True)
        inj = self.inject
        if inj is None or inj.setpoint(k):
            sp = (q_des, qd_des, qdd_des) if inj is None else inj.setpoint_values(
                k, q_des, qd_des, qdd_des)
            self.link.send_setpoint(k, t, *sp)
        self._exchange(k, t, q_meas, qd_meas)
        try:
            state = self.link.wait_cycle(k, CYCLE_TIMEOUT)
        except LinkError:
            raise RigError(f"the firmware sent no telemetry in cycle {k}") from None
        self.cycle += 1
        return state

    def tick(self, t: float, q_meas, qd_meas) -> None:
        """One cycle without the host link (the rig as a service: a client of the firmware's
        own link socket streams the setpoints): feedback, SYNC, the commands until DONE."""
        self._exchange(self.cycle, t, q_meas, qd_meas)
        self.cycle += 1

    def _exchange(self, k: int, t: float, q_meas, qd_meas) -> None:
        inj = self.inject
        frames = self.drives.feedback(k, q_meas, qd_meas)
        for bus, can_id, data in (frames if inj is None else inj.feedback(k, frames)):
            self.hub.frame(bus, can_id, data, k)
        if self.on_cycle is not None:
            self.on_cycle(self, k)
        self.hub.send(control(SYNC, k, struct.pack("<d", t)))
        end = time.monotonic() + CYCLE_TIMEOUT
        while True:
            left = end - time.monotonic()
            if left <= 0:
                self._check_alive()
                raise RigError(f"firmware did not answer cycle {k}: "
                               f"{self.firmware_output()}")
            got = self.hub.receive(min(left, 0.1))
            if got is None:
                if self.proc is not None and self.proc.poll() is not None:
                    self._check_alive()
                continue
            d, addr = got
            if d.control:
                if d.can_id == DONE and d.cycle == k:
                    break
                continue
            if self.hub.keep_log:
                self.hub.log.append((k, "fw" if addr == self.firmware_addr else "client",
                                     d.bus, d.can_id, d.data))
            if inj is None or inj.command(k, d.bus, d.can_id):
                self.drives.receive(d.bus, d.can_id, d.data)

    def _check_gains(self, gains: dict[str, float]) -> None:
        for pid, value in gains.items():
            now = self.link.params.get(pid)
            if now is None or np.float32(now) != np.float32(value):
                why = "; ".join(t for _, t in self.link.statustexts[-3:]) or "no echo"
                raise FirmwareError(f"the firmware did not take {pid} = {value:g} (it has "
                                    f"{now}): {why}")

    # -- a whole run -------------------------------------------------------------------------
    def run(self, controller: str, setpoints: Setpoints, events: list[Event] | None = None,
            progress: Callable[[float], None] | None = None,
            gains: dict[str, float] | None = None) -> Run:
        """A closed-loop run over the setpoints, as `cosim.simulate` returns it: plant signals
        from the FMU, the controller's from the firmware's telemetry (S and sat, which the
        telemetry does not carry, are NaN). `gains`: {MAVLink param id: value} set by
        PARAM_SET in the first cycle, before the firmware arms (each echo checked)."""
        plant, n = self.plant, self.defn.n
        K = len(setpoints.t)
        T = 1.0 / self.defn.rate
        if K > 1 and abs(setpoints.t[1] - setpoints.t[0] - T) > 1e-9 * T:
            raise ModelError(f"setpoints at {1 / (setpoints.t[1] - setpoints.t[0]):g} Hz, the "
                             f"bus at {self.defn.rate:g} Hz")
        if self.proc is None:
            self.start()
        events = sorted(events or [], key=lambda e: e.time)
        plant_log = np.zeros((K, len(PLANT_SIGNALS) * n))
        ctl = {name: np.zeros((K, n)) for name in ("e", "d_hat", "kappa", "tau", "q_fw",
                                                   "qd_fw", "tau_drive")}
        status = np.zeros(K, dtype=np.uint32)
        state = np.zeros(K, dtype=np.uint8)
        next_event, stride = 0, max(1, K // 100)
        armed, reason = False, 0
        up = (self.link.mav.ARM_STATE_ARMED, self.link.mav.ARM_STATE_TRACKING)  # the dialect's
        brakes_on = None
        i_q, i_qd = PLANT_SIGNALS.index("q_meas"), PLANT_SIGNALS.index("qd_meas")
        for k in range(K):
            while next_event < len(events) and events[next_event].time <= setpoints.t[k] + 1e-12:
                plant.set_input(events[next_event].name, events[next_event].value)
                next_event += 1
            row = np.concatenate([plant.get(name) for name in PLANT_SIGNALS])
            plant_log[k] = row
            if k == 0 and gains:
                for pid, value in gains.items():
                    self.link.params.pop(pid, None)
                    self.link.send_param_set(pid, value)
            if not armed:
                # MODE and ARM until the firmware says it is armed: it may want feedback first
                if k >= ARM_CYCLES:
                    raise FirmwareError(f"the firmware did not arm within {ARM_CYCLES} cycles "
                                        f"(state {state[k - 1]}, reason {reason:#x})")
                self.command("controller", Mode[controller.upper()])
                self.command("arm")
            tm = self.step(plant.time, setpoints.q[k], setpoints.qd[k], setpoints.qdd[k],
                           row[i_q * n:(i_q + 1) * n], row[i_qd * n:(i_qd + 1) * n])
            for name in ("e", "d_hat", "kappa", "tau"):
                ctl[name][k] = getattr(tm, name)
            ctl["q_fw"][k], ctl["qd_fw"][k] = tm.q, tm.qd
            status[k], state[k], reason = tm.core_status, tm.state, tm.reason
            if k == 0 and gains:
                self._check_gains(gains)
            armed = armed or tm.state in up
            if self.inject is not None:
                self.inject.after(self, k, tm)
            ctl["tau_drive"][k] = self.drives.apply(T)
            brakes = self.drives.brakes()
            if brakes_on is None or (brakes != brakes_on).any():
                plant.set_input("brake", brakes)
                brakes_on = brakes
            plant.set_torque(self.drives.tau)
            plant.step(T)
            if progress is not None and k % stride == 0:
                progress(k / K)
        signals = {name: plant_log[:, i * n:(i + 1) * n] for i, name in enumerate(PLANT_SIGNALS)}
        signals.update(ctl)
        signals["S"] = np.full((K, n), np.nan)
        signals["sat"] = np.full((K, n), np.nan)
        signals["q_des"], signals["qd_des"], signals["qdd_des"] = (
            np.array(setpoints.q), np.array(setpoints.qd), np.array(setpoints.qdd))
        if progress is not None:
            progress(1.0)
        trace = hashlib.sha256()
        for cycle, source, bus, can_id, data in self.hub.log:
            trace.update(struct.pack("<IBBI", cycle, source == "rig", bus, can_id) + data)
        meta = {"via": "sil", "fw_state": state, "frames": len(self.hub.log),
                "bus_trace_sha256": trace.hexdigest(),
                "malformed": self.hub.malformed, "drive_counts": dict(self.drives.counts)}
        return Run(setpoints.t.copy(), signals, status, controller, meta)


def firmware_command(spec: str | Sequence[str]) -> list[str]:
    """The firmware's command line (without --rig/--link), checked: its interpreter exists."""
    import shlex
    import shutil

    cmd = shlex.split(spec) if isinstance(spec, str) else list(spec)
    if not cmd:
        raise ModelError("--via sil: no firmware command given")
    if shutil.which(cmd[0]) is None and not Path(cmd[0]).is_file():
        raise FirmwareError(f"--via sil: the firmware interpreter '{cmd[0]}' is not found (build "
                            "it with `tvude firmware build --board unix`)")
    return cmd


def gain_changes(bench, controller: str) -> dict[str, float]:
    """{MAVLink id: value} of the parameters the controller runs with that differ from the
    bench's own (those the firmware is built with): UDE's κ = κ_max, as float32."""
    from tvude.codegen.param_service import param_entries

    want = param_entries(bench.robot, bench.params_for(controller))
    have = param_entries(bench.robot, bench.params)
    return {w["id"]: _float32_down(w["value"]) for w, h in zip(want, have, strict=True)
            if w["value"] != h["value"]}


def _float32_down(x: float) -> float:
    """PARAM_SET carries float32: x rounded down to one, so that a gain at a bound (UDE's
    κ = κ_max, which the core checks κ ≤ κ_max against) stays within it."""
    f = np.float32(x)
    return float(f if float(f) <= x else np.nextafter(f, np.float32(-np.inf)))


def run_sil(bench, scenario: str, controller: str, firmware_cmd: Sequence[str],
            progress: Callable[[str, float], None] | None = None, port: int = 0) -> Run:
    """`experiments.run_one` through the rig: the same plan, plant (its measurement delay
    included) and events, the firmware as the controller, with the gains it was built with
    (the bench's, when both come from the same config and rate) and, by PARAM_SET, those
    the controller's run differs in (UDE at κ_max, `Bench.params_for`); returns the same `Run`
    (settle dropped), so the metrics are the same.
    `port`: the rig's bus on 127.0.0.1 (0: any free port), where python-can attaches."""
    import cantools
    from tvude.codegen.bus import bus_definition, write_bus
    from tvude.host.sim.bench import drop_settle, run_setup
    from tvude.host.sim.plant_fmu import PlantFMU

    s = bench.settings
    sp, settle_steps, events, plant_params = run_setup(bench, scenario)
    defn = bus_definition(bench.robot, s.rate)
    cmd = firmware_command(firmware_cmd)
    with tempfile.TemporaryDirectory(prefix="tvude-rig-") as tmp:
        write_bus(defn, tmp)
        db = cantools.database.load_file(str(Path(tmp) / "bus" / "tvude_bus.dbc"))
        with PlantFMU(bench.fmu, plant_params, step=1.0 / s.rate) as plant, \
                Rig(defn, db, plant, cmd, port=port) as rig:
            plant.set_input("payload_attached", scenario != "free" and s.payload > 0)
            report = (lambda f: progress(f"{scenario}/{controller} sil", f)) if progress \
                else None
            run = rig.run(controller, sp, events, report, gains=gain_changes(bench, controller))
            run.meta["firmware"] = rig.finish()   # its exit summary: allocation, counters
    return drop_settle(run, settle_steps, s.settle)
