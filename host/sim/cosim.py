"""Co-simulation: the generated C core (ctypes) against the plant FMU (fmpy), in lockstep.

Timing, one control period T_c (a whole multiple of the plant's internal step):

    t_k:  the FMU's sensor outputs at t_k (q_meas, qd_meas: sampled, quantised, noisy,
          possibly delayed) are read into the controller's inputs;
          the controller computes τ_k from them and the setpoint at t_k;
          τ_k is set as the FMU's input and held over [t_k, t_k + T_c] (zero-order hold);
          fmi2DoStep(t_k, T_c).
So a measurement at t_k acts on the plant from t_k on, and its effect is first seen in the
measurement at t_{k+1}: the one-step delay of co-simulation falls between the plant's output
and its next output, as it does in a sampled loop with an instantaneous controller. Extra
computation or bus delay is the plant's `delay_steps` (whole samples).

Values move by pointer between the FMU, the controller and a preallocated log (one row per
step). The loop runs in C by default (`engine="c"`: host/sim/templates/tvude_cosim.c through
host/sim/cosim_loop.py, the FMU's own fmi2 functions and the core's tvude_step called from C, the
events turned into step numbers before the loop); `engine="python"` runs the same calls from
Python, the oracle the C loop is tested against bit for bit (tests/test_cosim_engines.py).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from tvude.codegen.errors import ModelError
from tvude.codegen.names import DIAG

from .core_library import CoreLibrary
from .plant_fmu import PlantFMU

PLANT_SIGNALS = ("q", "qd", "q_meas", "qd_meas", "tau_applied", "d")
CTL_SIGNALS = DIAG


@dataclass(frozen=True)
class Setpoints:
    """Joint setpoints sampled at the control rate, from t = 0."""

    t: np.ndarray
    q: np.ndarray  # (K, n)
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self):
        for name in ("q", "qd", "qdd"):
            a = getattr(self, name)
            if a.shape != self.q.shape or not np.all(np.isfinite(a)):
                raise ModelError(f"setpoints: {name} has shape {a.shape} or non-finite values")

    def after(self, steps: int) -> Setpoints:
        """The setpoints from step `steps` on, with that step as t = 0."""
        return Setpoints(self.t[steps:] - self.t[steps], self.q[steps:], self.qd[steps:],
                         self.qdd[steps:])


@dataclass
class Event:
    """A change of a plant input at a time (e.g. the payload released)."""

    time: float
    name: str
    value: object


@dataclass
class Run:
    t: np.ndarray
    signals: dict[str, np.ndarray]  # (K, n) each
    status: np.ndarray
    controller: str
    meta: dict = field(default_factory=dict)


ENGINES = ("c", "python")


def simulate(lib: CoreLibrary, plant: PlantFMU, controller: str, setpoints: Setpoints,
             params: np.ndarray, events: list[Event] | None = None,
             progress: Callable[[float], None] | None = None, engine: str = "c") -> Run:
    """One closed-loop run over the setpoints' time span (the plant's initial state is its
    parameters'). `params` is the controller's parameter vector (T must be the period).
    `engine`: "c", the loop in C (host/sim/cosim_loop.py), or "python", the same loop in Python (the
    oracle the C loop is tested against: both give the same bits)."""
    if engine not in ENGINES:
        raise ModelError(f"unknown co-simulation engine '{engine}' (known: "
                         f"{', '.join(ENGINES)})")
    n = lib.n
    K = len(setpoints.t)
    T = float(setpoints.t[1] - setpoints.t[0]) if K > 1 else float(params[0])
    if abs(params[0] - T) > 1e-12 * T:
        raise ModelError(f"controller period {params[0]} s differs from the setpoints' {T} s")
    if lib.single:
        raise ModelError("co-simulation runs the double-precision core")
    ctl = lib.controller()
    if ctl.set_params(params) != 0:
        raise ModelError("the controller refused its parameters")
    ctl.set_mode(controller)
    events = sorted(events or [], key=lambda e: e.time)
    # one FMI read a step fetches every plant signal into the log row
    vrs = []
    for family in PLANT_SIGNALS:
        vrs += [plant.vars[f"{family}[{i + 1}]"].valueReference for i in range(n)]
    loop = _Loop(
        vr_all=np.array(vrs, dtype=np.uint32),
        vr_tau=np.array([plant.vars[f"tau[{i + 1}]"].valueReference for i in range(n)],
                        dtype=np.uint32),
        # every row is written by either loop (a run that stops early raises): no zeros
        plant_log=np.empty((K, len(vrs))), ctl_log=np.empty((K, len(CTL_SIGNALS) * n)),
        tau_log=np.empty((K, n)), status=np.empty(K, dtype=np.uint32),
        sp=tuple(np.ascontiguousarray(a, dtype=float)
                 for a in (setpoints.q, setpoints.qd, setpoints.qdd)),
        T=T, n=n)
    run_loop = _c_loop if engine == "c" else _python_loop
    plant.time = run_loop(loop, plant, ctl, setpoints.t, events, progress)
    sp_q, sp_qd, sp_qdd = loop.sp
    signals = {name: loop.plant_log[:, i * n:(i + 1) * n]
               for i, name in enumerate(PLANT_SIGNALS)}
    signals.update({name: loop.ctl_log[:, i * n:(i + 1) * n]
                    for i, name in enumerate(CTL_SIGNALS)})
    signals["tau"] = loop.tau_log
    signals["q_des"], signals["qd_des"], signals["qdd_des"] = sp_q, sp_qd, sp_qdd
    if progress is not None:
        progress(1.0)
    return Run(setpoints.t.copy(), signals, loop.status, controller)


@dataclass
class _Loop:
    """What both engines fill: the value references, the preallocated logs, the setpoints."""

    vr_all: np.ndarray
    vr_tau: np.ndarray
    plant_log: np.ndarray
    ctl_log: np.ndarray
    tau_log: np.ndarray
    status: np.ndarray
    sp: tuple[np.ndarray, np.ndarray, np.ndarray]
    T: float
    n: int

    @property
    def offsets(self) -> tuple[int, int]:
        """Where q_meas and qd_meas sit in a plant log row (elements): the controller reads
        the measurement where the log row has just received it."""
        return (self.n * PLANT_SIGNALS.index("q_meas"), self.n * PLANT_SIGNALS.index("qd_meas"))


def _refused(t: float, what: str, plant: PlantFMU) -> ModelError:
    return ModelError(f"t = {t:g} s: the plant refused {what}: {plant.last_message()}")


def _python_loop(lp: _Loop, plant: PlantFMU, ctl, times: np.ndarray, events: list[Event],
                 progress) -> float:
    """The loop in Python: no arithmetic per step, values move by pointer between the FMU,
    the controller and the log rows. Returns the plant's time at the end."""
    n, T, K = lp.n, lp.T, len(times)
    get_real, set_real, do_step = plant.raw_get_real, plant.raw_set_real, plant.raw_do_step
    comp = plant.raw_comp
    step_fn = ctl.lib.dll.tvude_step
    memmove = ctypes.memmove
    ctx = ctl.ctx
    diag_ptr, diag_bytes = ctl.diag.ctypes.data, ctl.diag.nbytes
    p_vr_all, p_vr_tau = lp.vr_all.ctypes.data, lp.vr_tau.ctypes.data
    off_q, off_qd = (lp.plant_log.itemsize * o for o in lp.offsets)
    sp_q, sp_qd, sp_qdd = lp.sp
    row_sp, row_plant, row_ctl = sp_q.strides[0], lp.plant_log.strides[0], lp.ctl_log.strides[0]
    b_sp_q, b_sp_qd, b_sp_qdd = sp_q.ctypes.data, sp_qd.ctypes.data, sp_qdd.ctypes.data
    b_plant, b_ctl = lp.plant_log.ctypes.data, lp.ctl_log.ctypes.data
    b_tau = lp.tau_log.ctypes.data
    status = lp.status
    n_all = len(lp.vr_all)
    t = plant.time
    next_event = 0
    stride = max(1, K // 100)
    for k in range(K):
        while next_event < len(events) and events[next_event].time <= times[k] + 1e-12:
            plant.set_input(events[next_event].name, events[next_event].value)
            next_event += 1
        row = b_plant + k * row_plant
        if get_real(comp, p_vr_all, n_all, row):
            raise _refused(t, "fmi2GetReal", plant)
        tau_p = b_tau + k * row_sp
        status[k] = step_fn(ctx, row + off_q, row + off_qd, b_sp_q + k * row_sp,
                            b_sp_qd + k * row_sp, b_sp_qdd + k * row_sp, tau_p)
        memmove(b_ctl + k * row_ctl, diag_ptr, diag_bytes)
        if set_real(comp, p_vr_tau, n, tau_p) or do_step(comp, t, T, 1):
            raise _refused(t, "the step", plant)
        t += T
        if progress is not None and k % stride == 0:
            progress(k / K)
    return t


def _c_loop(lp: _Loop, plant: PlantFMU, ctl, times: np.ndarray, events: list[Event],
            progress) -> float:
    """The same loop in C (host/sim/cosim_loop.py): one call, or a call per progress report."""
    from .cosim_loop import (
        FAIL_EVENT,
        FAIL_GET,
        FAIL_NONE,
        CLoop,
        CosimSpec,
        event_table,
        fmi_address,
    )

    K = len(times)
    ev = event_table(plant, events, times)
    sp_q, sp_qd, sp_qdd = lp.sp
    dll = plant.fmu.dll
    off_q, off_qd = lp.offsets
    keep = [lp.vr_all, lp.vr_tau, *ev.values()]  # alive until the loop is done
    spec = CosimSpec(
        comp=plant.raw_comp, get_real=fmi_address(dll, "fmi2GetReal"),
        set_real=fmi_address(dll, "fmi2SetReal"), set_integer=fmi_address(dll, "fmi2SetInteger"),
        set_boolean=fmi_address(dll, "fmi2SetBoolean"), do_step=fmi_address(dll, "fmi2DoStep"),
        vr_log=lp.vr_all.ctypes.data, vr_tau=lp.vr_tau.ctypes.data, n_log=len(lp.vr_all),
        n=lp.n, step=ctypes.cast(ctl.lib.dll.tvude_step, ctypes.c_void_p).value, ctx=ctl.ctx,
        diag=ctl.diag.ctypes.data, n_diag=ctl.diag.size, off_q=off_q, off_qd=off_qd,
        period=lp.T, sp_q=sp_q.ctypes.data, sp_qd=sp_qd.ctypes.data, sp_qdd=sp_qdd.ctypes.data,
        plant_log=lp.plant_log.ctypes.data, ctl_log=lp.ctl_log.ctypes.data,
        tau_log=lp.tau_log.ctypes.data, status=lp.status.ctypes.data,
        n_events=len(ev["ev_step"]), **{k: v.ctypes.data for k, v in ev.items()})
    assert lp.ctl_log.shape[1] == ctl.diag.size and lp.plant_log.flags.c_contiguous
    loop = CLoop.get()
    t, next_event = plant.time, 0
    stride = max(1, K // 100)
    # the Python loop reports after the steps 0, stride, 2·stride, …: the same here
    bounds = [0] + list(range(1, K + 1, stride)) + [K] if progress is not None else [0, K]
    for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
        if k1 <= k0:
            continue
        fail, k, t, next_event = loop.run(spec, k0, k1, t, next_event)
        if fail == FAIL_EVENT:
            from .plant_fmu import PlantError

            raise PlantError(plant.last_message(f"the plant refused the event at step {k}"))
        if fail != FAIL_NONE:
            raise _refused(t, "fmi2GetReal" if fail == FAIL_GET else "the step", plant)
        if progress is not None and (k1 - 1) % stride == 0:
            progress((k1 - 1) / K)
    del keep
    return t
