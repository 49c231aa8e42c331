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
The whole matrix (every fault × the three controllers) is `tvude faults`: docs/faults.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fw_fixtures import firmware, skip_unless
from tvude.host import faults
from tvude.host.experiments import Settings, prepare

CONTROLLER = "tvude"


@pytest.fixture(scope="module")
def fw_cmd():
    skip_unless("unix")
    return [str(firmware("unix") / "micropython"), "-m", "main"]


@pytest.fixture(scope="module")
def bench(default_arm, tmp_path_factory):
    return prepare(default_arm, [faults.SCENARIO], [CONTROLLER], Settings(),
                   tmp_path_factory.mktemp("faults"))


@pytest.fixture(scope="module")
def baseline(bench, fw_cmd):
    cell, run = faults.run_cell(bench, None, CONTROLLER, fw_cmd, None)
    assert cell.ok, cell
    return cell.peak_e


def cell(bench, fw_cmd, baseline, name):
    fault = {f.name: f for f in faults.catalogue(bench.robot)}[name]
    return faults.run_cell(bench, fault, CONTROLLER, fw_cmd, baseline)


def test_forged_commands_are_refused_and_counted(bench, fw_cmd, baseline):
    c, run = cell(bench, fw_cmd, baseline, "forged_commands")
    assert c.ok, c
    # two forged commands of each kind: unsigned, another key, an old timestamp
    for kind in ("unsigned 2", "signature 2", "replay 2"):
        assert kind in c.detail, c.detail
    assert c.peak_e <= baseline * 1.01 + 1e-6   # nothing they asked for happened


def test_host_link_loss_holds_within_the_watchdog_bound(bench, fw_cmd, baseline):
    c, run = cell(bench, fw_cmd, baseline, "host_link_loss")
    assert c.ok, c
    assert "SETPOINT_TIMEOUT" in c.detail
    state = run.meta["fw_state"]
    k0 = faults.fault_cycle(bench)
    held = int(np.argmax(state[k0:] == 4))
    assert 1 <= held <= bench.settings.rate * 0.005 + 1   # SETPOINT_MS = 5 ms


def test_a_nan_setpoint_faults_and_reaches_no_drive(bench, fw_cmd, baseline):
    c, run = cell(bench, fw_cmd, baseline, "nan_setpoint")
    assert c.ok, c
    assert "NONFINITE" in c.detail
    assert np.isfinite(run.signals["tau_drive"]).all()


def test_a_bus_off_brakes_the_arm_instead_of_dropping_it(bench, fw_cmd, baseline):
    c, run = cell(bench, fw_cmd, baseline, "bus_off")
    assert c.ok, c
    assert not c.limit_crossed
    k0 = faults.fault_cycle(bench)
    sag = np.abs(run.signals["q"][k0:] - run.signals["q"][k0]).max()
    assert sag < 0.02, f"the arm moved {sag:.3f} rad after the bus went off"


def test_payload_drop_keeps_tracking(bench, fw_cmd, baseline):
    c, _ = cell(bench, fw_cmd, baseline, "payload_drop")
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
    (only,) = doc["cells"]
    for key in ("fault", "controller", "expected", "reaction", "peak_e", "limit_crossed",
                "nan", "samples_lost"):
        assert key in only
    assert (only["fault"], only["controller"], only["reaction"]) == ("host_link_loss", "pd",
                                                                     "hold")
    assert doc["settings"]["rate_hz"] == 1000.0
    assert (out / "faults.md").read_text().count("✓") == 1
    assert (out / "faults.png").stat().st_size > 0
    assert not list(out.glob("*.part*"))


def test_an_unknown_fault_is_one_line(fw_cmd, tmp_path, capsys):
    from tvude.host.cli import main

    code = main(["faults", "--fault", "gremlins", "--firmware", " ".join(fw_cmd), "--out",
                 str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "gremlins" in err and "bus_off" in err
