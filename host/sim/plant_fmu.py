"""The plant FMU on the host: fmpy's FMU2Slave, driven through preallocated arrays.

    with PlantFMU("plant.fmu", {"friction": False, "q0": [...]}, step=1e-3) as plant:
        plant.set_torque(tau)
        plant.step()                       # one communication step
        plant.get("q")                     # numpy array, by variable family name

Instantiation goes through fmpy; the per-step calls (fmi2SetReal, fmi2DoStep, fmi2GetReal) go
straight to the FMU's C functions with value-reference arrays built once, so a step costs
about as much as the model itself.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import shutil
import tempfile
import threading
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from tvude.codegen.errors import ModelError

# FMU content (sha256) -> its model description and the folder it is unpacked in, shared by
# every instance of this process: parsing the XML and unzipping cost more than a short run
# (the folders go when the process exits)
_UNPACKED: dict[str, tuple[object, str]] = {}
# instances closed PlantFMUs left, fmi2Reset (as just instantiated), by (FMU content, instance
# name), with their callbacks: loading fmpy's wrappers of the library costs more than a run
_IDLE: dict[tuple[str, str], list[tuple[FMU2Slave, object, list]]] = {}
_SHARED = threading.Lock()
# the file's identity and stamp (device, inode, size, mtime in ns) -> its sha256: hashing the
# whole FMU at every instantiation costs more than unpacking it once; a rewrite changes the stamp
_DIGESTS: dict[tuple[int, int, int, int], str] = {}


def _digest(path: Path) -> str:
    st = path.stat()
    stamp = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    digest = _DIGESTS.get(stamp)
    if digest is None:
        digest = _DIGESTS[stamp] = hashlib.sha256(path.read_bytes()).hexdigest()
    return digest


def _unpacked(path: Path) -> tuple[str, object, str]:
    digest = _digest(path)
    with _SHARED:
        hit = _UNPACKED.get(digest)
        if hit is None or not Path(hit[1]).is_dir():
            md = read_model_description(str(path))
            folder = tempfile.mkdtemp(prefix="tvude-plant-")
            extract(str(path), folder)
            atexit.register(shutil.rmtree, folder, True)
            hit = _UNPACKED[digest] = (md, folder)
    return (digest, *hit)


def _idle(key: tuple[str, str]):
    with _SHARED:
        free = _IDLE.get(key)
        return free.pop() if free else None


class PlantError(ModelError, RuntimeError):
    """The FMU refused a call; the message is what it logged. A ModelError, as the
    co-simulation's other refusals of the plant are (a value the plant cannot take): the CLI
    prints it in one line without a traceback."""


class PlantFMU:
    def __init__(self, path: str | Path, params: dict | None = None, step: float = 1e-3,
                 start_time: float = 0.0, instance: str = "plant"):
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: no such FMU")
        digest, self.md, self._dir = _unpacked(self.path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.n = sum(1 for name in self.vars if name.startswith("tau["))
        self.step_size = step
        self.time = start_time
        self.log: list[str] = []
        self._key = (digest, instance)
        idle = _idle(self._key)
        if idle is not None:
            self.fmu, self._logger_cb, self._sink = idle
            self._sink[0] = self.log  # the instance's messages go to this log now
        else:
            self._sink = [self.log]
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=instance)
            self.fmu.instantiate(loggingOn=False, callbacks=self._callbacks())
        try:
            self.fmu.setupExperiment(startTime=start_time)
            self.fmu.enterInitializationMode()
            for name, value in (params or {}).items():
                self.set_parameter(name, value)
            self._call(self.fmu.exitInitializationMode)
        except BaseException:
            self.close()
            raise
        self._families: dict[str, tuple[ctypes.Array, np.ndarray]] = {}
        self._tau_vr = self._vrs("tau")
        self._tau_buf = (ctypes.c_double * self.n)()
        # fmpy instantiates; the per-step calls go straight to the FMU's C functions without
        # fmpy's argument conversion: plain addresses in, the status code out, so that loops
        # can move values by pointer (host/sim/cosim.py).
        P, S = ctypes.c_void_p, ctypes.c_size_t
        self.raw_comp = int(ctypes.cast(self.fmu.component, P).value)
        self.raw_get_real = ctypes.CFUNCTYPE(ctypes.c_int, P, P, S, P)(("fmi2GetReal",
                                                                        self.fmu.dll))
        self.raw_set_real = ctypes.CFUNCTYPE(ctypes.c_int, P, P, S, P)(("fmi2SetReal",
                                                                        self.fmu.dll))
        self.raw_do_step = ctypes.CFUNCTYPE(ctypes.c_int, P, ctypes.c_double, ctypes.c_double,
                                            ctypes.c_int)(("fmi2DoStep", self.fmu.dll))

    def last_message(self, default: str = "no message") -> str:
        """What the FMU logged last (why a call failed)."""
        return self.log[-1] if self.log else default

    # -- set-up ----------------------------------------------------------------------------
    def _callbacks(self):
        from fmpy.fmi2 import (
            calloc,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
            free,
        )

        sink = self._sink

        def logger(env, name, status, category, message):
            sink[0].append(message.decode(errors="replace"))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._logger_cb = cb
        return cb

    def _call(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # fmpy raises on fmi2Error; the FMU logged why
            raise PlantError(self.last_message(str(exc))) from None

    def _names(self, family: str) -> list[str]:
        if family in self.vars:
            return [family]
        names = [f"{family}[{i + 1}]" for i in range(self.n)]
        if names[0] not in self.vars:
            raise ModelError(f"{self.path.name}: no variable {family} or {family}[1]")
        return names

    def _vrs(self, family: str) -> ctypes.Array:
        vrs = [self.vars[name].valueReference for name in self._names(family)]
        return (ctypes.c_uint * len(vrs))(*vrs)

    def encode_input(self, name: str, value) -> tuple[str, list[int], list]:
        """The variable family's type, value references and values (cast to the type), as
        `set_parameter` sets them (and the C loop of host/sim/cosim_loop.py, for events)."""
        names = self._names(name)
        values = np.broadcast_to(np.asarray(value), (len(names),))
        kind = self.vars[names[0]].type
        cast = {"Real": float, "Integer": int, "Boolean": bool}[kind]
        return (kind, [self.vars[k].valueReference for k in names],
                [cast(v) for v in values])

    def set_parameter(self, name: str, value) -> None:
        kind, vrs, values = self.encode_input(name, value)
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean}[kind]
        self._call(setter, vrs, values)

    # -- stepping --------------------------------------------------------------------------
    def set_torque(self, tau) -> None:
        for i in range(self.n):
            self._tau_buf[i] = tau[i]
        if self.raw_set_real(self.raw_comp, ctypes.addressof(self._tau_vr), self.n,
                             ctypes.addressof(self._tau_buf)):
            raise PlantError(self.last_message("fmi2SetReal failed"))

    def set_input(self, name: str, value) -> None:
        self.set_parameter(name, value)

    def step(self, h: float | None = None) -> None:
        h = self.step_size if h is None else h
        if self.raw_do_step(self.raw_comp, self.time, h, 1):
            raise PlantError(self.last_message("fmi2DoStep failed"))
        self.time += h

    def get(self, family: str) -> np.ndarray:
        """The current values of `q`, `qd`, `d`, … (all joints), or of one scalar variable."""
        entry = self._families.get(family)
        if entry is None:
            vrs = self._vrs(family)
            kind = self.vars[self._names(family)[0]].type
            if kind != "Real":
                getter = {"Integer": self.fmu.getInteger, "Boolean": self.fmu.getBoolean}[kind]
                return np.array(getter(list(vrs)), dtype=float)
            buf = (ctypes.c_double * len(vrs))()
            entry = (vrs, buf, np.ctypeslib.as_array(buf))
            self._families[family] = entry
        vrs, buf, view = entry
        if self.raw_get_real(self.raw_comp, ctypes.addressof(vrs), len(vrs),
                             ctypes.addressof(buf)):
            raise PlantError(self.last_message("fmi2GetReal failed"))
        return view.copy()

    def close(self) -> None:
        """Terminates the instance; it is reset and kept for the next PlantFMU of this FMU
        (freed if the reset fails)."""
        if self.fmu is None:
            return
        fmu, self.fmu = self.fmu, None
        self._sink[0] = []  # nothing more reaches this object's log
        try:
            fmu.terminate()
        except Exception:  # noqa: BLE001 - terminating after an error is best effort
            pass
        try:
            fmu.reset()
        except Exception:  # noqa: BLE001 - not reusable: freed below
            fmu.freeInstance()
            return
        with _SHARED:
            _IDLE.setdefault(self._key, []).append((fmu, self._logger_cb, self._sink))

    def __enter__(self) -> PlantFMU:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
