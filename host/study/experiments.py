"""The paper's experiments (section V) in co-simulation: every scenario × controller on the
bench (`tvude.host.sim.bench`), with the setpoints they shared and the gains they ran with."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tvude.codegen.model import Robot
from tvude.host.sim.bench import Settings, prepare, run_one
from tvude.host.sim.cosim import Run, Setpoints


@dataclass
class Experiment:
    """Runs by scenario and controller, with the setpoints they shared."""

    settings: Settings
    robot: Robot
    plans: dict[str, Setpoints] = field(default_factory=dict)
    runs: dict[str, dict[str, Run]] = field(default_factory=dict)
    ik_messages: list[str] = field(default_factory=list)
    gains: dict = field(default_factory=dict)     # the parameters each controller ran with
    assumed: list[str] = field(default_factory=list)  # defaults taken for missing drive data


def run_experiment(robot: Robot, scenarios, controllers, settings: Settings, work: Path,
                   progress: Callable[[str, float], None] | None = None,
                   announce: Callable[[str], None] | None = None,
                   runner: Callable[..., Run] | None = None) -> Experiment:
    """Every scenario × controller. `announce` receives what a user should see before the
    runs: the settings, the defaults assumed for missing drive data, the gains. `runner(bench,
    scenario, controller, progress=...)` runs one (default `run_one`, the direct
    co-simulation; `rig.run_sil` goes through the firmware)."""
    runner = runner or run_one
    bench = prepare(robot, scenarios, controllers, settings, work)
    s = bench.settings
    if announce is not None:
        announce(f"tvude experiment: {', '.join(scenarios)} × {', '.join(controllers)} on "
                 f"{robot.name}, {s.rate:g} Hz, {s.delay_steps} steps of delay, gains at "
                 f"{s.margin:g} of the stability limit")
        for note in bench.assumed:
            announce(f"  assumed: {note}")
        p = bench.params
        for key in ("kappa", "kappa_max", "kd", "kp"):
            announce(f"  {key:<9} " + " ".join(f"{v:8.3g}" for v in p[key]))
    exp = Experiment(s, robot, assumed=list(bench.assumed))
    exp.gains = {c: bench.params_for(c).as_dict() for c in controllers}
    for sc in scenarios:
        exp.plans[sc] = bench.plan(sc).after(int(round(s.settle * s.rate)))
        exp.ik_messages += [f"{sc}: {m}" for m in bench.messages[sc]]
        exp.runs[sc] = {c: runner(bench, sc, c, progress=progress) for c in controllers}
    return exp
