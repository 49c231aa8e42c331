"""The fault matrix through the real rig (the unix MicroPython firmware, its CAN bus to the
emulated drives, the plant FMU): one cell of each kind of reaction, each asserted against
what the fault must provoke, plus `tvude faults` as a user runs it.

  forged_commands  unsigned, wrongly signed and replayed DISARM / controller changes: every
                   one refused and counted by its kind, and tracking goes on untouched
  host_link_loss   the setpoint stream stops → HOLD (the firmware's own watchdog) within
                   its bound, and the arm stays where it was held
  nan_setpoint     → FAULT in the same cycle; no NaN reaches a drive
  bus_off          30 ms without a frame → the drives time out and brake, FAULT; the arm
                   does not fall (no limit crossed)
  payload_drop     1 kg released while moving → tracking goes on within the stated bound
  encoder_stuck    → FAULT (ENCODER_STUCK) in a few cycles, drives off, the brakes hold
  delay_jitter     late frames within the per-drive bound → tracking goes on
and, cycle by cycle through fw_rig_driver: per-drive feedback ages (late frames on every
drive keep tracking, one silent drive holds within the bound), the stuck-encoder test (a
moving joint frozen → FAULT within two cycles; the same joint braking as it can → none).
The whole matrix (every fault × the three controllers) is `tvude faults`: docs/faults.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fw_names import Reason, State
from tvude.host.sim.bench import Settings, prepare
from tvude.host.study.fault_catalogue import SCENARIO, catalogue
from tvude.host.study.fault_matrix import fault_cycle, run_cell

CONTROLLER = "tvude"


@pytest.fixture(scope="module")
def bench(default_arm, tmp_path_factory):
    return prepare(default_arm, [SCENARIO], [CONTROLLER], Settings(),
                   tmp_path_factory.mktemp("faults"))


@pytest.fixture(scope="module")
def reference(bench, fw_cmd):
    """The fault-free run: its peak error and signals (some faults are sized from them)."""
    cell, run = run_cell(bench, None, CONTROLLER, fw_cmd, None)
    assert cell.ok, cell
    return cell.peak_e, run.signals


@pytest.fixture(scope="module")
def baseline(reference):
    return reference[0]


def cell(bench, fw_cmd, reference, name):
    from tvude.codegen.bus import bus_definition

    defn = bus_definition(bench.robot, bench.settings.rate)
    fault = {f.name: f for f in catalogue(bench.robot, defn)}[name]
    return run_cell(bench, fault, CONTROLLER, fw_cmd, reference[0], base=reference[1])


def test_forged_commands_are_refused_and_counted(bench, fw_cmd, reference, baseline):
    c, run = cell(bench, fw_cmd, reference, "forged_commands")
    assert c.ok, c
    # two forged commands of each kind: unsigned, another key, an old timestamp
    for kind in ("unsigned 2", "signature 2", "replay 2"):
        assert kind in c.detail, c.detail
    assert c.peak_e <= baseline * 1.01 + 1e-6   # nothing they asked for happened


def test_host_link_loss_holds_within_the_watchdog_bound(bench, fw_cmd, reference):
    c, run = cell(bench, fw_cmd, reference, "host_link_loss")
    assert c.ok, c
    assert "SETPOINT_TIMEOUT" in c.detail
    state = run.meta["fw_state"]
    k0 = fault_cycle(bench)
    held = int(np.argmax(state[k0:] == State.HOLD))
    from tvude.codegen.bus import bus_definition

    bound = bus_definition(bench.robot, bench.settings.rate).watchdog.setpoint
    assert 1 <= held <= bound + 1


def test_a_nan_setpoint_faults_and_reaches_no_drive(bench, fw_cmd, reference):
    c, run = cell(bench, fw_cmd, reference, "nan_setpoint")
    assert c.ok, c
    assert "NONFINITE" in c.detail
    assert np.isfinite(run.signals["tau_drive"]).all()


def test_a_bus_off_brakes_the_arm_instead_of_dropping_it(bench, fw_cmd, reference):
    c, run = cell(bench, fw_cmd, reference, "bus_off")
    assert c.ok, c
    assert not c.limit_crossed
    k0 = fault_cycle(bench)
    sag = np.abs(run.signals["q"][k0:] - run.signals["q"][k0]).max()
    assert sag < 0.02, f"the arm moved {sag:.3f} rad after the bus went off"


def test_payload_drop_keeps_tracking(bench, fw_cmd, reference):
    c, _ = cell(bench, fw_cmd, reference, "payload_drop")
    assert c.ok, c
    assert c.reaction == "track"


def test_tvude_faults_command(fw_cmd, tmp_path, capsys):
    from tvude.host.cli import main

    out = tmp_path / "m"
    code = main(["faults", "--controller", "pd", "--fault", "host_link_loss",
                 "--firmware", " ".join(fw_cmd), "--out", str(out), "--json",
                 str(tmp_path / "f.json")])
    doc = json.loads((tmp_path / "f.json").read_text())
    assert code == 0, capsys.readouterr()
    reference, only = doc["cells"]     # the fault-free run is a row of the matrix too
    for key in ("fault", "controller", "expected", "reaction", "peak_e", "limit_crossed",
                "nan", "samples_lost"):
        assert key in only
    assert (reference["fault"], reference["reaction"], reference["ok"]) == ("fault_free",
                                                                            "track", True)
    assert (only["fault"], only["controller"], only["reaction"]) == ("host_link_loss", "pd",
                                                                     "hold")
    assert doc["settings"]["rate_hz"] == 1000.0
    assert (doc["settings"]["feedback_bound_cycles"], doc["settings"]["drive_timeout_cycles"]) \
        == (3, 10)
    assert (out / "faults.md").read_text().count("✓") == 2
    assert (out / "faults.png").stat().st_size > 0
    assert not list(out.glob("*.part*"))


def test_an_unknown_fault_is_one_line(fw_cmd, tmp_path, capsys):
    from tvude.host.cli import main

    code = main(["faults", "--fault", "gremlins", "--firmware", " ".join(fw_cmd), "--out",
                 str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "gremlins" in err and "bus_off" in err


# -- the firmware's feedback supervision, cycle by cycle (fw_rig_driver, the real firmware) --
N = 6
Q = [0.1, 0.3, -0.2, 0.4, 0.0, 0.5]
FEEDBACK_CYCLES = 3          # the firmware's bound at 1 kHz (codegen/watchdog.py): checked below
QUANTUM = 2 * np.pi / 2**19  # the default arm's encoder (fmu/plant.py encoder_resolution)


@pytest.fixture
def fw(fw_cmd):
    from fw_rig_driver import Rig

    r = Rig(fw_cmd[0], N)
    yield r
    r.close()


def _feedback(rig, q, qd, joints):
    """FB frames of `joints` only (the others' feedback missing this cycle)."""
    import fw_frames
    from fw_rig_driver import frame

    defn = fw_frames.bus()[0]
    return [frame(defn.ids("fb")[j], fw_frames.fb_frame(j, q[j], qd[j]),
                  bus=defn.bus_of_joint[j], cycle=rig.k) for j in joints]


def _cycle(rig, q, qd=None, joints=range(N)):
    qd = [0.0] * N if qd is None else qd
    return rig.cycle(q=q, qd=qd, setpoint_q=q, feedback=False,
                     extra=_feedback(rig, q, qd, joints))


def _tracking(rig):
    from fw_rig_driver import ARM, command

    _cycle(rig, Q)
    rig.send_link(command(ARM))
    assert _cycle(rig, Q)[2].state == "TRACKING"   # armed, and the setpoint came with it


def test_late_frames_on_every_drive_keep_tracking(fw):
    """Each cycle one drive's frame is missing (a different one each cycle), and drive 2's
    twice running: every cycle lacks some feedback, no drive's is older than the bound. The
    watchdog before (all drives fresh in a cycle) held on the third such cycle."""
    _tracking(fw)
    for k in range(40):
        missing = {k % N} | ({1} if k in (21, 22) else set())
        tel = _cycle(fw, Q, joints=[j for j in range(N) if j not in missing])[2]
        assert tel.state == "TRACKING" and tel.reason & 0xFF == 0, (k, tel.state, tel.reason)


def test_one_silent_drive_holds_within_the_bound(fw):
    from tvude.codegen.bus import bus_definition
    from tvude.codegen.model import load_robot

    assert bus_definition(load_robot(None), 1000.0).watchdog.feedback == FEEDBACK_CYCLES
    _tracking(fw)
    states = [_cycle(fw, Q, joints=[0, 1, 3, 4, 5])[2] for _ in range(FEEDBACK_CYCLES + 1)]
    assert [t.state for t in states] == ["TRACKING"] * (FEEDBACK_CYCLES - 1) + ["HOLD"] * 2
    assert states[-1].reason & 0xFF == Reason.R_FEEDBACK_TIMEOUT


def _quantised(x):
    return round(x / QUANTUM) * QUANTUM


def _move_elbow(rig, speeds):
    """Joint 3 moved at each of `speeds` (rad/s) for a cycle, its encoder quantised; the
    telemetry of each cycle and the enable frames sent."""
    q = list(Q)
    out, enables = [], []
    import fw_frames

    enable_ids = fw_frames.ids("enable")
    pos = Q[2]
    for v in speeds:
        pos += v * 1e-3
        q[2] = _quantised(pos)
        qd = [0.0] * N
        qd[2] = v
        _, frames, tel = _cycle(rig, q, qd)
        out.append(tel)
        enables += [d for _, i, d in frames if i in enable_ids]
    return out, enables


def test_a_stuck_encoder_faults_and_disables_the_drives(fw):
    """The elbow creeps (one quantum at a time: the encoder's quantum is learned), then moves
    at 0.3 rad/s, then its position freezes: FAULT (ENCODER_STUCK) within two cycles — to
    stop within two quanta (24 µrad) from 0.3 rad/s is 1900 rad/s², some 57 N·m on the
    elbow's lightest inertia against its 15 N·m — and every drive is disabled in that cycle
    (their brakes hold)."""
    _tracking(fw)
    tels, _ = _move_elbow(fw, [0.012] * 20 + [0.3] * 30)
    assert {t.state for t in tels} == {"TRACKING"}
    q = list(Q)
    q[2] = tels[-1].q[2]
    states, enables = [], []
    import fw_frames

    for _ in range(4):
        _, frames, tel = _cycle(fw, q)                  # frozen, velocity 0
        states.append(tel.state)
        enables += [d for _, i, d in frames if i in fw_frames.ids("enable")]
    assert states.index("FAULT") <= 1, states
    assert states[-1] == "FAULT" and tel.reason & Reason.R_ENCODER_STUCK
    assert enables == [b"\x00"] * N
    # latched until RESET; then the joint at rest may be armed again (nothing says it moves)
    from fw_rig_driver import ARM, RESET, command

    fw.send_link(command(RESET))
    assert _cycle(fw, q)[2].state == "IDLE"
    fw.send_link(command(ARM))
    assert [_cycle(fw, q)[2].state for _ in range(3)] == ["TRACKING"] * 3


def test_a_joint_that_stops_as_it_can_is_not_stuck(fw):
    """The control: the same motion, but the elbow brakes at 20 rad/s² (what 15 N·m does to
    it, less) to rest and stays there: TRACKING throughout, the drives stay enabled."""
    _tracking(fw)
    speeds = [0.012] * 20 + [0.3] * 30 + [max(0.0, 0.3 - 0.02 * k) for k in range(1, 16)]
    tels, enables = _move_elbow(fw, speeds + [0.0] * 20)
    assert {t.state for t in tels} == {"TRACKING"}, [t.state for t in tels]
    assert not enables


def test_encoder_stuck_cell_faults_before_the_arm_runs_away(bench, fw_cmd, reference):
    """The matrix's cell in the rig: the encoder sticks once its joint moves at 1.1 × the
    detectable speed; FAULT (ENCODER_STUCK) within a few cycles; the brakes hold the arm where
    it was (no limit crossed, it moves less than 5 mrad after)."""
    c, run = cell(bench, fw_cmd, reference, "encoder_stuck")
    assert c.ok, c
    assert "ENCODER_STUCK" in c.detail
    ks = run.meta["stuck_k"]
    assert ks is not None and ks >= fault_cycle(bench)
    state = run.meta["fw_state"]
    assert (state[:ks] != State.FAULT).all() and int(np.argmax(state[ks:] == State.FAULT)) <= 5
    q = run.signals["q"]
    assert np.abs(q[ks:] - q[ks]).max() < 0.005


def test_delay_jitter_cell_keeps_tracking(bench, fw_cmd, reference):
    c, _ = cell(bench, fw_cmd, reference, "delay_jitter")
    assert c.ok and c.reaction == "track", c


@pytest.mark.parametrize("rate", [100.0, 250.0, 1000.0, 4000.0])
def test_stuck_encoder_constants_fit_the_firmware_integers(default_arm, rate):
    """Every product the firmware's test forms stays a 32-bit small int (no allocation on the
    Teensy), and rounding only makes the test more careful: the deceleration allowed is at
    least the physical bound, never less."""
    from tvude.codegen import stuck_encoder as se

    c = se.constants(default_arm, rate, 1e-6, 1e-3)
    f = 1 << c["ENC_SHIFT"]
    kb, a, vmax, dt_max = (np.asarray(c[k], float) for k in ("ENC_KB", "ENC_A", "ENC_VMAX",
                                                              "ENC_DT_MAX"))
    assert c["ENC_SHIFT"] >= 4 and (kb >= 1).all() and (a >= 1).all()
    # and the distance the test integrates, at most v (v // a + 1) with v = vmax f (the bound
    # tvude.Feedback and fw_feedback refuse constants beyond)
    for biggest in (vmax * f + a * dt_max, kb * 65536, 4 * vmax * dt_max * f,
                    vmax * f * ((vmax * f) // a + 1)):
        assert biggest.max() < 1 << 29
    inv_m = se.max_inverse_inertia(default_arm)
    T = 1.0 / rate
    assert (kb / f >= 1e-3 * inv_m * T * T / 1e-6 * (1 - 1e-12)).all()
    assert (a / f >= se.budget_torque(default_arm) * inv_m * T * T / 1e-6 * (1 - 1e-12)).all()
    # past dt_max cycles the speed bound (step over dt, at most vmax) is below zero
    assert (vmax * f - a * dt_max // 2 <= 0).all()


def test_max_inverse_inertia_is_at_least_one_over_the_diagonal(default_arm):
    """(M⁻¹)_jj ≥ 1/M_jj for any positive definite M: the lightest the joint is, with the
    others free, is lighter than with them locked."""
    from tvude.codegen.stuck_encoder import max_inverse_inertia

    inv_m = max_inverse_inertia(default_arm)
    m0 = np.diag(np.asarray(default_arm.M(np.zeros(default_arm.n)), float))
    assert (inv_m >= 1.0 / m0).all()
    # the matrix's stuck elbow moved at 0.15 rad/s: faster than the test's detectable speed
    from tvude.codegen.stuck_encoder import speed_detected

    assert speed_detected(default_arm, 1000.0, 1e-6, QUANTUM)[2] < 0.15
