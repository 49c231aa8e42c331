"""A free-running rig for the run's tests, in its own process: the real firmware (unix
MicroPython, a process of its own), the drive emulator and the plant FMU stepped as fast as
the firmware answers (at most the control rate), its MAVLink served by the firmware's own link
socket; the joints braked while every drive is disabled (as a real arm's brakes hold it before
it is armed). It stands in for host/rig/sil_service.py's SilService where that is not there; the run
connects to `address` as to an arm. A process, not a thread: the rig's Python and the host's
would share one interpreter lock and starve the setpoint stream."""

from __future__ import annotations

import multiprocessing as mp
import queue
import tempfile
import time
from pathlib import Path

import numpy as np


def _serve(robot_args, fw_cmd, key, work, rate, pace, max_late, inbox, outbox):
    from helpers import written_bus
    from tvude.codegen.model import load_robot
    from tvude.host.rig.firmware_rig import Rig
    from tvude.host.sim.bench import Settings, prepare, run_setup
    from tvude.host.sim.plant_fmu import PlantFMU

    robot = load_robot(*robot_args)
    bench = prepare(robot, ["free"], ["tvude"], Settings(rate=rate), Path(work) / "bench")
    _, _, _, plant_params = run_setup(bench, "free")
    q_log, applied = [], []
    with tempfile.TemporaryDirectory(prefix="tvude-runrig-") as tmp:
        defn, db = written_bus(robot, rate, Path(tmp))
        with PlantFMU(bench.fmu, plant_params, step=1.0 / rate) as plant, \
                Rig(defn, db, plant, fw_cmd, work=Path(work), key=key) as rig:
            plant.set_input("payload_attached", False)
            rig.start()
            relay = _Relay(rig.link_port)
            outbox.put(("ready", relay.port, rig.hub.port))
            while not relay.pump():   # no cycle before the host has spoken (see _Relay)
                time.sleep(0.005)
                try:
                    if inbox.get_nowait() == "stop":
                        outbox.put(("done", np.zeros((0, defn.n)), [], None, 0))
                        return
                except queue.Empty:
                    pass
            rig.on_cycle = lambda rig, k: relay.pump()   # after the feedback, before SYNC
            start = time.monotonic()
            T, n = 1.0 / rate, defn.n
            error = None
            try:
                while True:
                    k = rig.cycle
                    try:
                        msg = inbox.get_nowait()
                    except queue.Empty:
                        msg = None
                    if msg == "stop":
                        break
                    if msg is not None and msg[0] == "!fault":
                        rig.drives.inject_fault(msg[1], msg[2])
                    elif msg is not None:
                        plant.set_input(*msg)
                        applied.append((k, *msg))
                    q_log.append(plant.get("q")[:n])
                    # the rig's own cycle: feedback, the host's frames (on_cycle), SYNC, the
                    # commands until DONE
                    rig.tick(plant.time, plant.get("q_meas"), plant.get("qd_meas"))
                    rig.hub.log.clear()
                    relay.pump()
                    tau = rig.drives.apply(T)
                    if rig.drives.enabled.any():
                        plant.set_torque(tau)
                        plant.step(T)
                    ahead = start + rig.cycle / pace - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
                    elif max_late is not None and -ahead > max_late / pace:
                        start -= ahead + max_late / pace   # lost, not sprinted (rig/sil_service.py)
            except Exception as exc:  # noqa: BLE001 - reported to the test
                error = f"{type(exc).__name__}: {exc}"
            outbox.put(("done", np.array(q_log), applied, error, rig.cycle))


PACE = 50.0    # cycles per second of wall clock at most: a twentieth of real time at 1 kHz, so
               # that a Python host parses every cycle's telemetry on a loaded machine (the
               # run is paced by the firmware's cycles, not the clock: the same run, slower)


class _Relay:
    """The host's address: datagrams both ways between the host and the firmware's link port.
    The rig cycles only once the host has spoken: the firmware, until it knows its peer,
    allocates a little every cycle (learn_peer) and runs out of heap in ~1800 cycles."""

    def __init__(self, fw_port: int):
        import socket

        self.outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.outer.bind(("127.0.0.1", 0))
        self.outer.setblocking(False)
        self.inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.inner.bind(("127.0.0.1", 0))
        self.inner.connect(("127.0.0.1", fw_port))
        self.inner.setblocking(False)
        self.port = self.outer.getsockname()[1]
        self.host = None

    def pump(self) -> bool:
        """Forward what waits either way; True once the host has spoken."""
        while True:
            try:
                data, addr = self.outer.recvfrom(65536)
            except BlockingIOError:
                break
            self.host = addr
            self.inner.send(data)
        while self.host is not None:
            try:
                data = self.inner.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                break
            try:
                self.outer.sendto(data, self.host)
            except OSError:
                pass   # the host is gone
        return self.host is not None


class FreeRig:
    def __init__(self, fw_cmd, key: bytes, work: Path, rate: float = 1000.0,
                 robot_args=(None,), pace: float = PACE, max_late: int | None = None):
        """`max_late`: cycles behind the pace made up at once, the rest lost, so that the rig
        never runs faster than `pace` (+ max_late); None: all made up, at the firmware's
        speed."""
        ctx = mp.get_context("spawn")
        self.inbox, self.outbox = ctx.Queue(), ctx.Queue()
        self.proc = ctx.Process(target=_serve, args=(robot_args, list(fw_cmd), key, str(work),
                                                     rate, pace, max_late, self.inbox,
                                                     self.outbox),
                                daemon=True)
        self.address = self.bus_channel = None
        self.q_log = self.applied = self.error = None
        self.cycles = 0

    def set_plant_input(self, name: str, value) -> None:
        self.inbox.put((name, value))

    def inject_fault(self, joint: int, bits: int) -> None:
        """A fault of joint's drive (the emulator's inject_fault), at the next cycle."""
        self.inbox.put(("!fault", joint, bits))

    def __enter__(self) -> FreeRig:
        self.proc.start()
        kind, link_port, hub_port = self.outbox.get(timeout=300)
        self.address = f"udp:127.0.0.1:{link_port}"
        self.bus_channel = f"127.0.0.1:{hub_port}"
        return self

    def finish(self) -> None:
        """Stop the rig and fetch its logs (q of the plant every cycle, the inputs applied)."""
        if self.q_log is not None:
            return
        self.inbox.put("stop")
        _, self.q_log, self.applied, self.error, self.cycles = self.outbox.get(timeout=60)

    def __exit__(self, *exc) -> None:
        try:
            self.finish()
        finally:
            self.proc.join(10)
            if self.proc.is_alive():
                self.proc.terminate()
