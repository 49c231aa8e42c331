"""The co-simulation's loop in C (templates/tvude_cosim.c), called once per run through ctypes.

The loop library knows neither the robot nor the model: it drives the FMU instance fmpy
instantiated, through that FMU's own fmi2 functions (by address, from its shared library),
and the generated core's `tvude_step`, by address too. Python prepares everything before the
loop (value references, the events' steps and values, the preallocated logs) and reads the
logs after it; the C loop makes the same calls in the same order as host/sim/cosim.py's Python
loop, so both give the same bits (tests/test_cosim_engines.py).

    loop = CLoop.get()
    fail, k, t = loop.run(spec, k0, k1)     # spec: a CosimSpec (ctypes twin of tvude_cosim)
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
from tvude.codegen import __version__
from tvude.codegen.errors import ModelError, ToolchainError
from tvude.codegen.toolchain import build_shared, load

_P = ctypes.c_void_p
_I = ctypes.c_int32
TEMPLATE = Path(__file__).parent / "templates" / "tvude_cosim.c"
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
EV_KIND = {"Real": 0, "Integer": 1, "Boolean": 2}
FAIL_NONE, FAIL_GET, FAIL_STEP, FAIL_EVENT = 0, 1, 2, 3
EV_MAX_VALUES = 64  # the C loop's buffer for one event's integer or boolean values


class CosimSpec(ctypes.Structure):
    """The ctypes twin of tvude_cosim (same fields, same order)."""

    _fields_ = [("comp", _P), ("get_real", _P), ("set_real", _P), ("set_integer", _P),
                ("set_boolean", _P), ("do_step", _P), ("vr_log", _P), ("vr_tau", _P),
                ("n_log", _I), ("n", _I), ("step", _P), ("ctx", _P), ("diag", _P),
                ("n_diag", _I), ("off_q", _I), ("off_qd", _I), ("period", ctypes.c_double),
                ("sp_q", _P), ("sp_qd", _P), ("sp_qdd", _P), ("plant_log", _P),
                ("ctl_log", _P), ("tau_log", _P), ("status", _P), ("n_events", _I),
                ("ev_step", _P), ("ev_kind", _P), ("ev_first", _P), ("ev_count", _P),
                ("ev_vr", _P), ("ev_value", _P)]


def sources() -> dict[str, str]:
    """The loop's source, with a header line naming it and the generator, and the FMI 2.0
    headers it includes (fmpy's copy of the standard's)."""
    from tvude.fmu.package import fmi_headers

    head = (f"/* Built by tvude {__version__} from host/sim/templates/{TEMPLATE.name}. "
            "Do not edit. */\n")
    files = {TEMPLATE.name: head + TEMPLATE.read_text()}
    for name in FMI_HEADERS:
        files[name] = (fmi_headers() / name).read_text()
    return files


class CLoop:
    """The compiled loop library (built once per content, in the toolchain's cache)."""

    _loaded: CLoop | None = None

    def __init__(self, path: Path):
        self.path = path
        self.dll = load(path)
        self.dll.tvude_cosim_size.restype = ctypes.c_uint32
        if self.dll.tvude_cosim_size() != ctypes.sizeof(CosimSpec):
            raise ToolchainError(f"{path}: tvude_cosim layout differs from its ctypes twin")
        self._run = self.dll.tvude_cosim_run
        self._run.argtypes = [_P, _I, _I, _P, _P, _P]
        self._run.restype = _I

    @classmethod
    def get(cls) -> CLoop:
        if cls._loaded is None:
            lib = build_shared(sources(), (TEMPLATE.name,), "cosim", "the co-simulation loop")
            cls._loaded = CLoop(lib)
        return cls._loaded

    def run(self, spec: CosimSpec, k0: int, k1: int, time: float,
            next_event: int) -> tuple[int, int, float, int]:
        """Steps k0 .. k1-1 from the plant's `time`: (failure code, the step it stopped at,
        the plant's time then, the next event)."""
        t, e, where = ctypes.c_double(time), _I(next_event), _I(0)
        fail = self._run(ctypes.byref(spec), k0, k1, ctypes.byref(t), ctypes.byref(e),
                         ctypes.byref(where))
        return int(fail), int(where.value), float(t.value), int(e.value)


def fmi_address(dll: ctypes.CDLL, name: str) -> int:
    """The address of one of the FMU's fmi2 functions, from its own shared library."""
    return ctypes.cast(getattr(dll, name), _P).value


def event_table(plant, events, times: np.ndarray) -> dict[str, np.ndarray]:
    """The events as the C loop takes them: the step each applies at (the first step k with
    time ≤ t_k + 1e-12, as the Python loop checks), its kind, value references and values."""
    step, kind, first, count, vrs, values = [], [], [], [], [], []
    due = times + 1e-12
    for ev in events:
        k = int(np.searchsorted(due, ev.time, side="left"))
        if k >= len(times):
            break  # never due within the run (and neither is any later one)
        vtype, vr, val = plant.encode_input(ev.name, ev.value)
        if vtype != "Real" and len(vr) > EV_MAX_VALUES:
            raise ModelError(f"event {ev.name}: {len(vr)} values, the loop takes at most "
                             f"{EV_MAX_VALUES} at once")
        step.append(k)
        kind.append(EV_KIND[vtype])
        first.append(len(vrs))
        count.append(len(vr))
        vrs += vr
        values += val
    i32 = np.int32
    return {"ev_step": np.array(step, dtype=i32), "ev_kind": np.array(kind, dtype=i32),
            "ev_first": np.array(first, dtype=i32), "ev_count": np.array(count, dtype=i32),
            "ev_vr": np.array(vrs, dtype=np.uint32), "ev_value": np.array(values, dtype=float)}


def time_alone(plant, ctl, setpoint: np.ndarray, period: float, steps: int,
               torques: np.ndarray | None = None) -> dict:
    """(wall s, CPU s) of `steps` plant steps alone and of `steps` controller steps alone,
    called from C as the loop calls them (tools/bench_cosim.py splits the loop's time so).
    `torques` (steps x n): set on the plant before each of its steps, as in the loop (a run's
    torque log replayed on a plant started as that run's was: the same trajectory, so the
    same cost); without, the plant steps under the torque input as it stands."""
    import time

    q = np.ascontiguousarray(setpoint, dtype=float)
    zero, tau = np.zeros_like(q), np.zeros_like(q)
    common = dict(comp=plant.raw_comp, do_step=fmi_address(plant.fmu.dll, "fmi2DoStep"),
                  period=period, step=ctypes.cast(ctl.lib.dll.tvude_step, _P).value,
                  ctx=ctl.ctx, n=q.size, sp_q=q.ctypes.data, sp_qd=zero.ctypes.data,
                  sp_qdd=zero.ctypes.data)
    specs = [CosimSpec(**common, tau_log=tau.ctypes.data), CosimSpec(**common,
                                                                   tau_log=tau.ctypes.data)]
    if torques is not None:
        torques = np.ascontiguousarray(torques, dtype=float)
        if torques.shape != (steps, q.size):
            raise ModelError(f"time_alone: torques of shape {torques.shape}, "
                             f"({steps}, {q.size}) needed")
        vr_tau = np.array([plant.vars[f"tau[{i + 1}]"].valueReference for i in range(q.size)],
                          dtype=np.uint32)
        specs[0] = CosimSpec(**common, tau_log=torques.ctypes.data,
                             set_real=fmi_address(plant.fmu.dll, "fmi2SetReal"),
                             vr_tau=vr_tau.ctypes.data)
    repeat = CLoop.get().dll.tvude_cosim_repeat
    repeat.argtypes, repeat.restype = [_P, _I, _I], None
    out = {}
    for what, name in enumerate(("plant", "controller")):
        c0, t0 = time.thread_time(), time.perf_counter()
        repeat(ctypes.byref(specs[what]), what, steps)
        out[name] = (time.perf_counter() - t0, time.thread_time() - c0)
    return out
