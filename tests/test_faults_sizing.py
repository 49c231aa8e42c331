"""The fault matrix's faults sized from the bus definition at the run's rate, and the
expectations derived from the fault-free run — without the rig (tests/test_faults*.py run
the cells themselves)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tvude.codegen.bus import bus_definition
from tvude.codegen.model import load_robot
from tvude.host.study.fault_catalogue import (
    AFTER,
    LOSS_HOLD_CHANCE,
    LOSS_RATE,
    STUCK_MARGIN,
    catalogue,
    loss_rate,
    saturation_clip,
    stuck_fault,
    stuck_speeds,
)


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    cfg = tmp_path_factory.mktemp("arm6") / "arm.toml"   # six buses: 2 kHz fits
    cfg.write_text(Path(load_robot(None).config.path).read_text() + "\n[bus]\nbuses = 6\n")
    return load_robot(None, config=cfg)


@pytest.mark.parametrize("rate", [250.0, 500.0, 1000.0, 2000.0])
def test_the_bursts_are_counted_from_the_bounds(arm, rate):
    defn = bus_definition(arm, rate)
    fb, timeout = defn.watchdog.feedback, defn.timeout_cycles
    known = {f.name: f for f in catalogue(arm, defn)}
    short, burst, off = (known[n].bus["burst_cycles"] for n in ("can_loss_short",
                                                                  "can_loss_burst", "bus_off"))
    assert short < fb < burst < timeout < off       # track, hold, fault: each with a margin
    assert (short, burst) == (fb - 1, fb + 1)
    # random loss: a run of `fb` losses on some drive's feedback stays unlikely
    p = known["can_loss_random"].bus["loss"]
    cycles = AFTER * rate
    assert p <= LOSS_RATE and arm.n * cycles * p**fb <= LOSS_HOLD_CHANCE * 1.0001
    assert f"{fb + 1} cycles" in known["can_loss_burst"].doc


def test_the_random_loss_is_1_percent_at_1_khz_and_less_at_250_hz(arm):
    assert loss_rate(arm.n, 800, 3) == pytest.approx(0.01)
    assert loss_rate(arm.n, 200, 2) == pytest.approx((0.01 / 1200) ** 0.5)


def test_the_stuck_encoder_sticks_where_the_test_can_catch_it(arm):
    from tvude.codegen.stuck_encoder import speed_detected

    defn = bus_definition(arm, 250.0)
    speeds = stuck_speeds(arm, defn)
    caught = speed_detected(arm, 250.0, 1e-6, 2 * np.pi / 2**19)
    np.testing.assert_allclose(speeds, STUCK_MARGIN * caught)
    stuck = {f.name: f for f in catalogue(arm, defn)}["encoder_stuck"]
    qd = np.zeros((100, arm.n))
    qd[:, 5] = np.linspace(0, 2 * speeds[5], 100)     # joint 6 goes furthest past its speed
    qd[:, 2] = np.linspace(0, 1.2 * speeds[2], 100)
    f = stuck_fault(stuck, speeds, qd)
    assert (f.bus["stuck_joint"], f.bus["stuck_speed"]) == (5, speeds[5])
    assert f.expectation("tvude", {"qd": qd}, 0) == "fault"
    slow = qd * 0.4                                     # never fast enough: nothing sticks
    assert stuck_fault(stuck, speeds, slow).expectation("tvude", {"qd": slow}, 0) \
        == "track"


def test_the_saturation_clip_holds_the_arm_and_bites_the_motion(arm):
    """The clip is above the gravity torque at every pose of the path (payload on), below
    τ_max; the expectation is hold where the fault-free demand exceeds it by 5 %, else
    track."""
    from tvude.fmu.plant import plant_values, true_robot

    q_path = np.linspace(np.zeros(arm.n), np.full(arm.n, 0.3), 50)
    clip = saturation_clip(arm, {"payload_mass": 1.0}, q_path)
    values = plant_values(arm)
    values["payload_mass"] = 1.0
    true = true_robot(arm, values, payload=True)
    g = np.max([np.abs(np.asarray(true.g(q), float).ravel()) for q in q_path], axis=0)
    tau_max = np.asarray(arm.tau_max)
    assert (clip >= np.minimum(g * 1.1, tau_max) - 1e-9).all() and (clip <= tau_max).all()
    sat = {f.name: f for f in catalogue(arm, bus_definition(arm, 1000.0))}[
        "torque_saturation"]
    under = np.tile(clip * 0.9, (10, 1))
    over = under.copy()
    over[5, 4] = clip[4] * 1.2
    assert sat.expectation("pd", {"tau": under}, 0, clip=clip) == "track"
    assert sat.expectation("pd", {"tau": over}, 0, clip=clip) == "hold"


def test_the_summary_counts_the_cells_without_a_reference():
    """A column whose fault-free run did not track is ✗ throughout (nothing to judge by),
    and the summary says how many and whose, apart from the cells that failed."""
    from tvude.host.study.fault_report import markdown
    from tvude.host.study.fault_verdict import Cell

    cells = [Cell("fault_free", "pd", "track", "held before", 0.15, [], False, 0),
             Cell("bus_off", "pd", "fault", "no reference", 0.15, [], False, 0),
             Cell("fault_free", "ude", "track", "track", 0.002, [], False, 0),
             Cell("bus_off", "ude", "fault", "fault", 0.002, [], False, 0)]
    first = markdown(cells, {}).splitlines()[0]
    assert first.startswith("2 of 4 cells as expected (1 of the others not judged: no "
                            "reference, pd)")
