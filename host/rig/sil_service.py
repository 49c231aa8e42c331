"""The rig as a service: the firmware (unix MicroPython), its drives and the plant FMU
free-running at the control rate, paced to the wall clock, the firmware idle until a client
arms it. A drive that is not running engages its joint's holding brake (the plant FMU's
`brake` input), so an idle service holds the arm where it stands. The firmware's own
link socket serves MAVLink on the given address to up to 4 clients at once (firmware/app/
hw_rig.py: each heard within 3 s gets every datagram out), signed with the key file's key;
state-changing messages are accepted from any client that signs them with that key.

    with SilService(robot, firmware_cmd, mavlink="udpin:127.0.0.1:14560", key_file=path) as s:
        ...                                  # a client connects with ArmLink("udp:...")
        s.set_plant_input("f_tip_x", 20.0)    # the plant's inputs, applied at the next cycle

`tvude sil --mavlink udpin:127.0.0.1:PORT --key FILE` runs one until SIGINT or SIGTERM.
"""

from __future__ import annotations

import queue
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from tvude.codegen.errors import ModelError, RigError
from tvude.host.wire.link import load_key

BEHIND = 0.1    # s behind the wall clock: the rig says (once) that it runs slower
LATE_CYCLES = 2  # cycles late made up at once; beyond, the time is lost (as a board's missed
                 # ticks): a rig sprinting to catch up would eat the firmware's setpoint
                 # buffer faster than any host refills it


def parse_serve_address(address: str) -> int:
    """The port of `udpin:127.0.0.1:PORT` (the rig serves on the loopback only)."""
    kind, _, rest = address.partition(":")
    host, _, port = rest.rpartition(":")
    if kind != "udpin" or host not in ("127.0.0.1", "localhost") or not port.isdigit():
        raise ModelError(f"--mavlink '{address}': expected udpin:127.0.0.1:PORT (the rig serves "
                         "on the loopback)")
    p = int(port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", p))
        except OSError as exc:
            raise RigError(f"--mavlink {address}: cannot serve there: "
                           f"{exc.strerror or exc}") from None
    return p


class SilService:
    """The rig, free-running in a thread of its own (context manager)."""

    def __init__(self, robot, firmware_cmd: Sequence[str], mavlink: str, key_file: str | Path,
                 rate: float = 1000.0, work: Path | None = None, say=None):
        self.robot, self.firmware_cmd, self.rate = robot, list(firmware_cmd), rate
        self.address = mavlink
        self.port = parse_serve_address(mavlink)
        self.key_file = Path(key_file).expanduser()
        self.key = load_key(self.key_file)
        self._work = work
        self._say = say or (lambda line: print(line, file=sys.stderr, flush=True))
        self._inputs: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self.cycles = 0
        self.slow = False
        self.lost = 0.0     # s of wall clock the rig fell behind and did not make up

    # -- set up ------------------------------------------------------------------------------
    def __enter__(self) -> SilService:
        import cantools
        from tvude.codegen.bus import bus_definition, write_bus
        from tvude.host.sim.bench import Settings, prepare
        from tvude.host.sim.plant_fmu import PlantFMU

        from .firmware_rig import Rig

        self._tmp = tempfile.TemporaryDirectory(prefix="tvude-sil-")
        work = Path(self._work or self._tmp.name)
        bench = prepare(self.robot, ["free"], ["tvude"], Settings(rate=self.rate), work / "bench")
        self.defn = bus_definition(self.robot, self.rate)
        write_bus(self.defn, work)
        db = cantools.database.load_file(str(work / "bus" / "tvude_bus.dbc"))
        q0 = bench.settings.q0
        self.plant = PlantFMU(bench.fmu, dict(bench.plant_params, q0=q0, seed=1),
                              step=1.0 / self.rate).__enter__()
        self.plant.set_input("payload_attached", False)
        try:
            self.rig = Rig(self.defn, db, self.plant, self.firmware_cmd, key=self.key,
                           link_port=self.port, key_file=self.key_file)
            self.rig.hub.keep_log = False    # it runs for hours: no bus trace
            self.rig.start()
        except BaseException:
            self.plant.__exit__(None, None, None)
            raise
        self._thread = threading.Thread(target=self._loop, name="tvude-sil", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if hasattr(self, "_thread"):
            self._thread.join(5.0)
        if hasattr(self, "rig"):
            self.rig.finish()
            self.rig.close()
            self.plant.__exit__(None, None, None)
            del self.rig
        if hasattr(self, "_tmp"):
            self._tmp.cleanup()

    @property
    def can_address(self) -> str:
        """The rig's CAN bus for python-can (`--can`): interface tvude (host/rig/can_plugin.py)."""
        return f"tvude:127.0.0.1:{self.rig.hub.port}"

    # -- running -----------------------------------------------------------------------------
    def set_plant_input(self, name: str, value) -> None:
        """An input of the plant FMU (e.g. a tip wrench), applied at the next cycle."""
        self._inputs.put((name, value))

    def check(self) -> None:
        """The loop's error, if it stopped with one."""
        if self._error is not None:
            raise self._error

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    def _loop(self) -> None:
        from tvude.host.sim.cosim import PLANT_SIGNALS

        n, T = self.defn.n, 1.0 / self.rate
        i_q, i_qd = PLANT_SIGNALS.index("q_meas"), PLANT_SIGNALS.index("qd_meas")
        start = time.monotonic()
        k = 0
        brakes_on = None
        try:
            while not self._stop.is_set():
                while not self._inputs.empty():
                    self.plant.set_input(*self._inputs.get())
                q = self.plant.get(PLANT_SIGNALS[i_q])
                qd = self.plant.get(PLANT_SIGNALS[i_qd])
                self.rig.tick(self.plant.time, q[:n], qd[:n])
                self.rig.drives.apply(T)
                brakes = self.rig.drives.brakes()   # a drive not running holds its joint
                if brakes_on is None or (brakes != brakes_on).any():
                    self.plant.set_input("brake", brakes)
                    brakes_on = brakes
                self.plant.set_torque(self.rig.drives.tau)
                self.plant.step(T)
                k += 1
                self.cycles = k
                if k == 1:              # the firmware's first cycle includes its start-up
                    start = time.monotonic() - T
                ahead = start + k * T - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
                elif -ahead > LATE_CYCLES * T:
                    start -= ahead + LATE_CYCLES * T     # the rest is lost, not sprinted
                    self.lost += -ahead - LATE_CYCLES * T
                    if self.lost > BEHIND and not self.slow:
                        self.slow = True
                        self._say(f"tvude sil: the rig runs slower than real time ("
                                  f"{self.lost * 1e3:.0f} ms lost after {k} cycles); it goes "
                                  "on slower")
        except BaseException as exc:  # reported by check() in the serving thread
            self._error = exc
            self._stop.set()
