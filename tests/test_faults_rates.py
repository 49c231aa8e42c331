"""The fault matrix away from 1 kHz, through the rig (the real firmware built for the rate):
a bounded subset, TvUDE, at 250, 500 and 2000 Hz. Each would have failed before the bounds
were derived from the rate (codegen/watchdog.py) and the faults sized from them:

  250 Hz   can_loss_burst  FEEDBACK_MS = 3 ms, the drives' 10 ms timeout and the 6 ms burst all
                           rounded to 2 cycles: the drives timed out, FAULT instead of HOLD.
                           Now the bound is 2 cycles, the timeout 4, the burst 3: HOLD, and
                           the drives are enabled throughout
           encoder_stuck   the elbow stuck at 0.15 rad/s, below what the test catches at 250 Hz
                           (0.30: the old speed bound was half that): the arm ran through its
                           limits. Now the encoder sticks at 1.1 × the speed the test catches:
                           FAULT, the brakes hold
  2000 Hz  can_loss_short  a burst a cycle shorter than the 6-cycle bound keeps tracking
           torque_saturation  the drives clip below what the motion needs (before: at 60 % of
                           τ_max, which the motion never reached): the clip acts, the joint
                           falls behind, the tracking watch holds, and the clip holds the arm
           quantisation    12-bit counts made the UDE's d̂ jump past the collision floor: a
                           false collision. Now the floor has the counts' noise floor: track
  500 Hz   collision       the push's residual peaked below a floor fixed for 1 kHz: the
                           tracking watch held first. Now the floor is a jump of d: compliant

At 2000 Hz the default arm's three buses are too busy (at most 1261 Hz): it runs on six, a
joint each. The runs after the fault are cut to what the reactions need, to keep this short
(the firmware builds, once per rate, are cached under build/micropython/builds/).
"""

from __future__ import annotations

import contextlib
import functools
import io
import tempfile
from pathlib import Path

import numpy as np
from fw_fixtures import skip_unless
from fw_names import State
from tvude.codegen.bus import bus_definition
from tvude.codegen.model import load_robot
from tvude.host.sim.bench import Settings, prepare
from tvude.host.study.fault_catalogue import SCENARIO, catalogue
from tvude.host.study.fault_matrix import fault_cycle, run_cell

CONTROLLER = "tvude"


def _robot(rate: float):
    if rate <= 1000:
        return load_robot(None)
    cfg = Path(tempfile.mkdtemp(prefix="tvude-arm6-")) / "arm.toml"
    cfg.write_text(Path(load_robot(None).config.path).read_text() + "\n[bus]\nbuses = 6\n")
    return load_robot(None, config=cfg)


@functools.cache
def _firmware(rate: float, config: str | None) -> list[str]:
    from tvude.host.cli import main

    out = Path(tempfile.mkdtemp(prefix=f"tvude-fw-{rate:g}-")) / "fw"
    args = ["firmware", "build", "--board", "unix", "--rate", str(rate), "--out", str(out)]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(args + (["--config", config] if config else []))
    if code != 0:
        raise RuntimeError(f"tvude {' '.join(args)}: {err.getvalue()[-2000:]}")
    return [str(out / "micropython"), "-m", "main"]


@functools.cache
def _setup(rate: float, after: float):
    """The bench, the firmware, the catalogue and the fault-free run at `rate`."""
    skip_unless("unix")
    robot = _robot(rate)
    fw = _firmware(rate, robot.config.path if rate > 1000 else None)
    bench = prepare(robot, [SCENARIO], [CONTROLLER], Settings(rate=rate, settle=0.3),
                    Path(tempfile.mkdtemp(prefix=f"tvude-faults-{rate:g}-")))
    ref, run = run_cell(bench, None, CONTROLLER, fw, None, after=after)
    assert ref.ok, ref
    defn = bus_definition(robot, rate)
    return bench, fw, {f.name: f for f in catalogue(robot, defn)}, ref, run, defn


def _cell(rate: float, after: float, name: str):
    bench, fw, known, ref, base, defn = _setup(rate, after)
    cell, run = run_cell(bench, known[name], CONTROLLER, fw, ref.peak_e,
                                base=base.signals, after=after)
    assert cell.ok, cell
    assert not cell.limit_crossed and not cell.nan and cell.samples_lost == 0
    return cell, run, bench, defn


def test_a_burst_past_the_feedback_bound_holds_without_the_drives_timing_out_at_250_hz():
    cell, run, bench, defn = _cell(250.0, 0.8, "can_loss_burst")
    assert (defn.watchdog.feedback, defn.timeout_cycles) == (2, 4)
    assert cell.reaction == "hold" and "FEEDBACK_TIMEOUT" in cell.detail
    assert "DRIVE_FAULT" not in cell.detail
    k0 = fault_cycle(bench)
    state = run.meta["fw_state"]
    assert State.HOLD in state[k0:k0 + defn.watchdog.feedback + 2]   # within the bound
    assert State.FAULT not in state


def test_a_stuck_encoder_is_caught_at_250_hz():
    cell, run, bench, defn = _cell(250.0, 0.8, "encoder_stuck")
    assert cell.reaction == "fault" and "ENCODER_STUCK" in cell.detail
    ks = run.meta["stuck_k"]
    assert ks is not None
    state = run.meta["fw_state"]
    assert int(np.argmax(state[ks:] == State.FAULT)) <= 3
    q = run.signals["q"]
    assert np.abs(q[ks:] - q[ks]).max() < 0.005     # braked where it was


def test_a_burst_shorter_than_the_feedback_bound_keeps_tracking_at_2000_hz():
    cell, run, bench, defn = _cell(2000.0, 0.15, "can_loss_short")
    assert defn.watchdog.feedback == 6
    assert cell.reaction == "track" and f"{6 - 1} cycles" in \
        {f.name: f for f in catalogue(bench.robot, defn)}["can_loss_short"].doc
    assert "frames dropped" in cell.detail


def test_torque_saturation_bites_and_holds_at_2000_hz():
    cell, run, bench, defn = _cell(2000.0, 0.15, "torque_saturation")
    assert cell.reaction == "hold"
    k0 = fault_cycle(bench)
    tau, applied = run.signals["tau"][k0:], run.signals["tau_drive"][k0:]
    clipped = np.abs(applied) < np.abs(tau) - 1e-3    # the drives gave less than commanded
    assert clipped.any(), "the clip never acted"


def test_a_push_is_caught_before_the_tracking_bound_at_500_hz():
    """The 40 N push: before, the collision watch's floor was a residual fixed for 1 kHz, and
    at 500 Hz (the UDE's k 10 ms, not 6.9) the push's residual peaked at 0.95 of it: the
    error reached e_max first and the cell held. The floor is now a jump of d seen through
    the UDE's filter (host/collision_calibration.step_gain): compliant."""
    cell, run, bench, defn = _cell(500.0, 0.3, "collision")
    assert cell.reaction == "compliant", cell
    assert "supervisor collision" in cell.detail


def test_twelve_bit_counts_are_no_collision_at_2000_hz():
    """12-bit encoders at 2 kHz: a count over 0.5 ms made d̂ jump past the old floor, a false
    collision. The threshold's noise floor is now derived from the count and the rate
    (host/collision_calibration.quantisation_floor): track."""
    cell, run, bench, defn = _cell(2000.0, 0.3, "quantisation")
    assert cell.reaction == "track", cell
