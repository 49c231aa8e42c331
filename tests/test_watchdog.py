"""The firmware's watchdog bounds in cycles (codegen/watchdog.py): a time or a least number
of cycles, whichever is longer, at any rate; the drives' command timeout at least the feedback
bound + 2 cycles; both carried by the generated bus codec and the DBC; configuration errors
one line."""

from __future__ import annotations

import ast
import importlib.util
import math
from pathlib import Path

import cantools
import pytest
from tvude.codegen.bus import bus_definition, write_bus
from tvude.codegen.errors import ModelError
from tvude.codegen.model import load_robot
from tvude.codegen.watchdog import BOUNDS


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    """The default arm on six buses, a joint each: its three buses carry at most 1261 Hz."""
    cfg = tmp_path_factory.mktemp("arm6") / "arm.toml"
    cfg.write_text(Path(load_robot(None).config.path).read_text() + "\n[bus]\nbuses = 6\n")
    return load_robot(None, config=cfg)


def _arm_with(tmp_path, arm, text: str):
    cfg = tmp_path / "arm.toml"
    cfg.write_text(Path(load_robot(None).config.path).read_text() + "\n" + text + "\n")
    return load_robot(None, config=cfg)


@pytest.mark.parametrize("rate", [100.0, 250.0, 300.0, 500.0, 1000.0, 1500.0, 2000.0])
def test_each_bound_is_its_time_or_its_least_cycles_whichever_is_longer(arm, rate):
    defn = bus_definition(arm, rate)
    dog = defn.watchdog
    for name, (seconds, least, _) in BOUNDS.items():
        c = getattr(dog, name)
        assert c >= least and c / rate >= seconds * (1 - 1e-9), (name, c)
        # and no longer than it must be: one cycle less is below both
        assert c == least or (c - 1) / rate < seconds, (name, c)
    # a gap that holds (feedback + 1 cycles) is shorter than the drives' timeout
    assert defn.timeout_cycles >= dog.feedback + 2
    assert defn.timeout_cycles / rate >= 0.01 * (1 - 1e-9)


def test_the_values_at_250_1000_and_2000_hz(arm):
    """By hand: 3 ms is 0.75 of a 250 Hz cycle — the least, 2 — and the drives' 10 ms is 2.5
    cycles, which rounded to 2 before, the feedback bound's own: no gap could hold without the
    drives timing out. Now 4."""
    got = {rate: (d.watchdog.setpoint, d.watchdog.feedback, d.watchdog.feedback_lost,
                  d.watchdog.host_lost, d.timeout_cycles)
           for rate in (250.0, 1000.0, 2000.0) for d in [bus_definition(arm, rate)]}
    assert got == {250.0: (3, 2, 13, 375, 4), 1000.0: (5, 3, 50, 1500, 10),
                   2000.0: (10, 6, 100, 3000, 20)}


@pytest.mark.parametrize("rate", [250.0, 2000.0])
def test_the_codec_and_the_dbc_carry_them(arm, rate, tmp_path):
    defn = bus_definition(arm, rate)
    write_bus(defn, tmp_path)
    spec = importlib.util.spec_from_file_location("tvude_bus_wd",
                                                  tmp_path / "micropython" / "tvude_bus.py")
    codec = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(codec)
    dog = defn.watchdog
    assert (codec.SETPOINT_CYCLES, codec.FEEDBACK_CYCLES, codec.FEEDBACK_LOST_CYCLES,
            codec.HOST_LOST_CYCLES, codec.TIMEOUT_CYCLES) == (
        dog.setpoint, dog.feedback, dog.feedback_lost, dog.host_lost, defn.timeout_cycles)
    db = cantools.database.load_file(str(tmp_path / "bus" / "tvude_bus.dbc"))
    attrs = db.dbc.attributes
    assert attrs["TvudeFeedbackCycles"].value == dog.feedback
    assert attrs["TvudeTimeoutCycles"].value == defn.timeout_cycles


def test_the_firmware_takes_its_bounds_from_the_codec():
    """fw_app defines none of its own: a bound in the firmware would be one rate's."""
    src = (Path(__file__).resolve().parents[1] / "firmware" / "app" / "fw_app.py").read_text()
    imported = {a.name for node in ast.walk(ast.parse(src))
                if isinstance(node, ast.ImportFrom) and node.module == "tvude_bus"
                for a in node.names}
    assert {"FEEDBACK_CYCLES", "FEEDBACK_LOST_CYCLES", "HOST_LOST_CYCLES",
            "SETPOINT_CYCLES"} <= imported, imported
    for name in ("SETPOINT_CYCLES", "FEEDBACK_CYCLES", "FEEDBACK_LOST_CYCLES",
                 "HOST_LOST_CYCLES", "FEEDBACK_MS"):
        assert f"\n{name} =" not in src


def test_a_configured_watchdog(arm, tmp_path):
    robot = _arm_with(tmp_path, arm, "[watchdog]\nfeedback = 0.008\nfeedback_min_cycles = 4\n"
                      "[bus]\ncommand_timeout = 0.002")
    d = bus_definition(robot, 1000.0)
    assert d.watchdog.feedback == 8
    assert d.timeout_cycles == 10      # 2 ms asked, the feedback bound + 2 cycles given
    assert bus_definition(robot, 250.0).watchdog.feedback == 4   # 2 cycles of 4 ms: least 4


@pytest.mark.parametrize("text, match", [
    ("feedback = -1", r"\[watchdog\]: feedback = -1 must be a positive number"),
    ("feedback_min_cycles = 1.5", r"feedback_min_cycles = 1\.5 must be an integer"),
    ("feedback = 0.2", r"feedback_lost \(50 cycles at 1000 Hz\) must be longer than feedback "
                       r"\(200 cycles\)"),
    ("gremlins = 1", r"unknown key 'gremlins'"),
    ("host_lost = 1e308", r"host_lost = 1e\+308 must be a positive number of seconds, at "
                          r"most 3600"),
])
def test_a_bad_watchdog_is_one_line(arm, tmp_path, text, match):
    robot = _arm_with(tmp_path, arm, "[watchdog]\n" + text)
    with pytest.raises(ModelError, match=match) as err:
        bus_definition(robot, 1000.0)
    assert "\n" not in str(err.value) and str(robot.config.path) in str(err.value)


def test_a_bus_of_another_rate_is_refused(arm, tmp_path):
    from tvude.codegen.core import generate_core
    from tvude.codegen.gains import controller_gains, stability_settings

    params = controller_gains(arm, stability_settings(arm, rate=1000.0))
    with pytest.raises(ModelError, match=r"bus is defined at 250 Hz but the controller runs "
                                         r"at 1000 Hz"):
        generate_core(arm, params, tmp_path / "core", bus=bus_definition(arm, 250.0))
    assert not (tmp_path / "core").exists()
    assert math.isclose(1.0 / float(params["T"][0]), 1000.0)
