"""codegen/stuck_encoder.speed_detected against the firmware's own test (PyFeedback, the
twin of the C module's tvude.Feedback, tests/fw_feedback_twin.py, run here under CPython;
tests/test_firmware_feedback.py holds the two equal cycle by cycle): a joint that
learns its quantum creeping, then steps the same number of bits every cycle, then freezes, is
caught at the speed speed_detected states and not one bit a cycle slower — at 250 Hz, where
a cycle's allowed deceleration is most of that speed, as at 1 and 2 kHz. The bound before
(continuous, the last cycle's deceleration counted) said 0.15 rad/s for the elbow at 250 Hz;
the firmware catches it from 0.30."""

from __future__ import annotations

import importlib.util
import math
import struct
import sys
import types
from array import array
from pathlib import Path

import pytest
from tvude.codegen.bus import SCALES
from tvude.codegen.model import load_robot
from tvude.codegen.stuck_encoder import constants, speed_detected

TWIN = Path(__file__).with_name("fw_feedback_twin.py")
QUANTUM = 2 * math.pi / 2**19     # the default arm's encoders (fmu/plant.py)
Q_SCALE, TAU_SCALE = SCALES["q_scale"], SCALES["tau_scale"]


@pytest.fixture(scope="module")
def fw_feedback():
    if "micropython" not in sys.modules:     # the twin's only MicroPython import
        shim = types.ModuleType("micropython")
        shim.const = lambda x: x
        sys.modules["micropython"] = shim
    spec = importlib.util.spec_from_file_location("fw_feedback_cpython", TWIN)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def arm():
    return load_robot(None)


def _caught(ff, c: dict, joint: int, step: int, quanta: int) -> bool:
    """Joint `joint` creeps a quantum every 5 cycles (the quantum learned), steps `step` bits
    a cycle for 20 cycles, then its bits freeze for 200: is it found stuck?"""
    n = len(c["ENC_A"])
    fb_of = tuple(bytearray(8) for _ in range(n))
    cmd_of = tuple(bytearray(3) for _ in range(n))
    fb = ff.PyFeedback(fb_of, cmd_of, c["ENC_SHIFT"],
                       *(array("i", c[k]) for k in ("ENC_KB", "ENC_A", "ENC_VMAX", "ENC_DT_MAX")))
    pos = 0
    moves = [quanta if k % 5 == 0 else 0 for k in range(60)] + [step] * 20 + [0] * 200
    for k, dx in enumerate(moves):
        pos += dx
        fb_of[joint][0:4] = struct.pack("<i", pos)
        fb.update((1 << n) - 1)
        if fb.stuck >= 0:
            assert fb.stuck == joint and k >= 80, (k, fb.stuck)   # only once frozen
            return True
    return False


@pytest.mark.parametrize("rate", [250.0, 1000.0, 2000.0])
def test_speed_detected_is_where_the_firmware_catches_a_stuck_encoder(fw_feedback, arm, rate):
    c = constants(arm, rate, Q_SCALE, TAU_SCALE)
    quanta = round(QUANTUM / Q_SCALE)
    v = speed_detected(arm, rate, Q_SCALE, QUANTUM, TAU_SCALE)
    for j in range(arm.n):
        step = round(v[j] / (Q_SCALE * rate))
        assert _caught(fw_feedback, c, j, step, quanta), (j, step)
        assert not _caught(fw_feedback, c, j, step - 1, quanta), (j, step - 1)


def test_the_elbow_at_250_hz(arm):
    """The matrix's elbow moved at 0.15 rad/s at 250 Hz and was not caught: the test needs
    twice that there."""
    v = speed_detected(arm, 250.0, Q_SCALE, QUANTUM)[2]
    assert 0.25 < v < 0.35
    assert speed_detected(arm, 1000.0, Q_SCALE, QUANTUM)[2] < 0.1
