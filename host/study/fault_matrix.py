"""The fault matrix (docs/faults.md): the catalogue's faults (`fault_catalogue`) × controllers,
each run through the rig (the real firmware, its bus and the plant FMU), its faults injected at
the rig's seams (`fault_injection`) and judged against its expectation (`fault_verdict`)."""

from __future__ import annotations

import numpy as np
from tvude.codegen.errors import ModelError, TvudeError

from .fault_catalogue import (
    AFTER,
    FAULT_AT,
    SCENARIO,
    TRACK_FRACTION,
    Fault,
    catalogue,
    saturation_clip,
    stuck_fault,
    stuck_speeds,
)
from .fault_injection import Injector
from .fault_verdict import Cell, judge


def _plant_overrides(robot, fault: Fault) -> dict:
    """The fault's FMU parameters; `<name>_scale` multiplies the nominal value of `<name>`."""
    from tvude.fmu.plant import plant_values

    nominal = plant_values(robot, dict(robot.config.sections.get("plant", {})))
    out = {}
    for key, value in fault.plant.items():
        if key.endswith("_scale") and key[:-6] in nominal and key != "mass_scale":
            out[key[:-6]] = np.asarray(nominal[key[:-6]], dtype=float) * value
        else:
            out[key] = value
    return out


def fault_cycle(bench) -> int:
    """The cycle of a cell's run (settle included) that every fault starts at."""
    s = bench.settings
    return int(round(s.settle * s.rate)) + int(round(FAULT_AT * s.rate))


def run_cell(bench, fault: Fault | None, controller: str, firmware_cmd, baseline: float | None,
             seed: int = 0, supervise: bool = True, base=None,
             after: float = AFTER, reference_ok: bool = True) -> tuple[Cell, object]:
    """One fault × controller through the rig; `fault` None is the fault-free run. `baseline`
    the fault-free run's peak error, `base` its signals (e, qd, tau, q: (K, n)), from which
    some expectations and the saturation's clip are derived; `after` the seconds run after the
    fault (the matrix: AFTER); `reference_ok` False: the fault-free run did not track, so the
    cell has nothing to be judged by."""
    import tempfile
    from pathlib import Path

    import cantools
    from tvude.codegen.bus import bus_definition, write_bus
    from tvude.host.rig.firmware_rig import Rig, gain_changes
    from tvude.host.run.collision_calibration import bench_calibration
    from tvude.host.run.supervisor import Limits, Supervisor, SupervisorConfig, supervisor_config
    from tvude.host.sim.bench import run_setup
    from tvude.host.sim.cosim import Event, Setpoints
    from tvude.host.sim.plant_fmu import PlantFMU

    s = bench.settings
    robot = bench.robot
    sp, _, events, plant_params = run_setup(bench, SCENARIO)
    k0 = fault_cycle(bench)
    K = min(len(sp.t), k0 + int(round(after * s.rate)))
    sp = Setpoints(sp.t[:K], sp.q[:K], sp.qd[:K], sp.qdd[:K])
    none = Fault("fault_free", "-", "no fault: the reference of the track criterion", "track")
    f = fault or none
    plant_params = dict(plant_params, **_plant_overrides(robot, f))
    t0 = float(sp.t[k0])
    events = list(events) + [Event(t0 + dt, name, value) for dt, name, value in f.events]
    cfg = supervisor_config(robot.config.sections.get("supervisor"))
    sup = Supervisor(Limits.of(robot), cfg, rate=s.rate, collision_calibration=
                     bench_calibration(bench, controller, cfg.collision.lowpass,
                                       plant_params.get("encoder_resolution"))
                     ) if supervise else None
    defn = bus_definition(robot, s.rate)
    clip = None
    if f.bus.get("saturate"):
        if base is None:
            raise ModelError(f"{f.name}: the clip is derived from the fault-free run: none given")
        clip = saturation_clip(robot, plant_params, np.asarray(base["q"])[k0:])
    if "stuck_margin" in f.bus and base is not None:
        f = stuck_fault(f, stuck_speeds(robot, defn), np.asarray(base["qd"])[k0:])
    with tempfile.TemporaryDirectory(prefix="tvude-faults-") as tmp:
        write_bus(defn, tmp)
        db = cantools.database.load_file(str(Path(tmp) / "bus" / "tvude_bus.dbc"))
        with PlantFMU(bench.fmu, plant_params, step=1.0 / s.rate) as plant, \
                Rig(defn, db, plant, list(firmware_cmd)) as rig:
            plant.set_input("payload_attached", s.payload > 0)
            # the supervisor watches the recorded run, not the switch-on (the settle): as
            # the experiments' metrics do (host/sim/bench.py)
            inj = Injector(f, k0, s.rate, defn, db, sup, seed, clip,
                           k_watch=int(round(s.settle * s.rate)))
            rig.inject = inj
            kw = {"gains": gain_changes(bench, controller)} if _takes_gains(rig) else {}
            run = rig.run(controller, sp, events, **kw)
    run.meta["stuck_k"] = inj.stuck_k   # the cycle an encoder stuck in (None: none)
    e_max = sup.cfg.e_max if sup is not None else SupervisorConfig().e_max
    cell = judge(robot, f, controller, run, inj, k0, baseline, e_max, base)
    if not reference_ok:
        cell.reaction = "no reference"
        cell.detail = "the fault-free run did not track: nothing to judge by; " + cell.detail
    return cell, run


def _takes_gains(rig) -> bool:
    import inspect

    return "gains" in inspect.signature(rig.run).parameters


def run_matrix(robot, controllers, settings, work, firmware_cmd, names=None,
               progress=None, announce=None, seed: int = 0) -> tuple[list[Cell], dict]:
    """Every fault (or those `names`) × controller, after a fault-free run per controller
    (the track criterion's reference)."""
    from tvude.codegen.bus import bus_definition
    from tvude.host.sim.bench import prepare

    faults = catalogue(robot, bus_definition(robot, settings.rate))
    if names:
        known = {f.name: f for f in faults}
        bad = [x for x in names if x not in known]
        if bad:
            raise ModelError(f"--fault {bad[0]}: unknown (known: {', '.join(known)})")
        faults = tuple(known[x] for x in names)
    bench = prepare(robot, [SCENARIO], list(controllers), settings, work)
    cells: list[Cell] = []
    total = len(controllers) * (len(faults) + 1)
    done = 0
    for c in controllers:
        label = f"fault-free/{c} ({done + 1}/{total})"
        if progress:
            progress(label, 0.0)
        base, base_run = run_cell(bench, None, c, firmware_cmd, None, seed)
        cells.append(base)   # the reference: it must track too
        if announce:
            announce(f"    {base.reaction}" + ("" if base.ok else "  ✗ expected track") +
                     (f"  ({base.detail})" if base.detail else ""))
        done += 1
        if progress:
            progress(label, 1.0)
        for f in faults:
            label = f"{f.name}/{c} ({done + 1}/{total})"
            if progress:
                progress(label, 0.0)
            try:
                cell, _ = run_cell(bench, f, c, firmware_cmd, base.peak_e, seed,
                                   base=base_run.signals, reference_ok=base.ok)
            except TvudeError as exc:   # the cell failed to run: recorded, the matrix goes on
                cell = Cell(f.name, c, f.expectation(c), "error", float("nan"), [], False, -1,
                            str(exc), base.peak_e)
            cells.append(cell)
            done += 1
            if progress:
                progress(label, 1.0)
            if announce:
                announce(f"    {cell.reaction}" + ("" if cell.ok else
                                                   f"  ✗ expected {cell.expected}") +
                         (f"  ({cell.detail})" if cell.detail else ""))
    s = bench.settings
    defn = bus_definition(robot, s.rate)
    meta = {"rate_hz": s.rate, "delay_steps": s.delay_steps, "scenario": SCENARIO,
            "fault_at_s": FAULT_AT, "after_s": AFTER, "track_fraction_of_e_max": TRACK_FRACTION,
            "feedback_bound_cycles": defn.watchdog.feedback,
            "drive_timeout_cycles": defn.timeout_cycles, "robot": robot.name, "seed": seed}
    return cells, meta
