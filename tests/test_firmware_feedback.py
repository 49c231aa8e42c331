"""The firmware's feedback supervision (fw_feedback) in its two forms, cycle by cycle: the C
module's tvude.Feedback (the unix firmware's fw_feedback.Feedback) against its Python twin,
the tests' oracle PyFeedback (tests/fw_feedback_twin.py: FeedbackAges, then StuckEncoder), in
the same interpreter and under the plain unix MicroPython (no C module: the twin alone).
Scripted feedback (seeded):
joints at rest, creeping a quantum at a time, moving, braking under commanded torque, frozen
encoders, glitches, a position wrapping past the int32 range, dithering, frames missing for a
cycle or for a while; for the default arm's constants at two rates and for small ones that
reach the glitch and dt_max paths often. Every cycle: the oldest age, each drive's age, the
joint found stuck, and the whole state of the encoder test (state()) must be identical."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fw_fixtures import TESTS, firmware, plain_micropython, robot_and_params, skip_unless

N = 6
TWIN = TESTS / "fw_feedback_twin.py"
FB_LEN, CMD_LEN = 8, 3      # the frames' lengths (codegen/bus.py LAYOUTS); only 4 and 2 read

SCRIPT = """
import sys
from array import array
import fw_feedback_twin as tw
try:
    from fw_feedback import Feedback      # the application's: tvude.Feedback
except ImportError:                       # the plain interpreter: no C module
    Feedback = None
FB, CMD = FB_LEN_, CMD_LEN_

def run(path):
    with open(path, 'rb') as fh:
        blob = fh.read()
    def i32(at):
        v = blob[at] | blob[at + 1] << 8 | blob[at + 2] << 16 | blob[at + 3] << 24
        return v - (1 << 32) if v & 0x80000000 else v
    n, shift, cycles = i32(0), i32(4), i32(8)
    at = 12
    consts = []
    for k in range(4):
        consts.append(array('i', [i32(at + 4 * j) for j in range(n)]))
        at += 4 * n
    fb_all = bytearray(n * FB)
    cmd_all = bytearray(n * CMD)
    fv = memoryview(fb_all)
    cv = memoryview(cmd_all)
    fb_of = tuple(fv[j * FB:(j + 1) * FB] for j in range(n))
    cmd_of = tuple(cv[j * CMD:(j + 1) * CMD] for j in range(n))
    impls = [tw.PyFeedback(fb_of, cmd_of, shift, *consts)]
    if Feedback is not None:                    # the C module's first, the twin beside it
        impls.insert(0, Feedback(fb_of, cmd_of, shift, *consts))
    print('IMPL', 'C' if len(impls) == 2 else 'PY')
    out = array('i', [0] * (tw.ROWS * n))
    rec = 4 + 6 * n
    for k in range(cycles):
        r = at + k * rec
        seen = i32(r)
        for j in range(n):
            fb_of[j][0:4] = blob[r + 4 + 4 * j:r + 8 + 4 * j]
            cmd_of[j][0:2] = blob[r + 4 + 4 * n + 2 * j:r + 6 + 4 * n + 2 * j]
        lines = []
        for fb in impls:
            oldest = fb.update(seen)
            fb.state(out)
            lines.append(' '.join(str(x) for x in [oldest, fb.oldest, fb.stuck] + list(out)))
        if len(lines) == 2 and lines[0] != lines[1]:
            print('MISMATCH', k, '|', lines[0], '|', lines[1])
            return
        print('C', k, lines[0])

def bad(*args):
    out = []
    for cls in (Feedback, tw.PyFeedback):
        try:
            cls(*args)
            out.append('accepted')
        except ValueError as e:
            out.append(str(e))
    print('BAD', '|'.join(out))

if sys.argv[1] == 'bad':
    f6 = tuple(bytearray(8) for _ in range(6))
    c6 = tuple(bytearray(3) for _ in range(6))
    one = array('i', [1] * 6)
    big = array('i', [1 << 16] * 6)
    bad(f6, c6, 4, one, one, one, one)                          # fine
    bad(f6, c6, 4, big, one, one, one)                          # kb * 65536 too big
    bad(f6, c6, 4, one, array('i', [0] * 6), one, one)          # a < 1
    bad(f6, c6, 4, one, one, array('i', [1 << 12] * 6), big)    # vmax dt_max f
    bad(f6, c6, 21, one, one, one, one)                         # shift
    bad(f6, c6[:5], 4, one, one, one, one)                      # a frame short of the joints
    bad(f6, c6, 4, one, one, one, array('i', [1] * 5))          # a constant short
    bad(f6, tuple(bytearray(1) for _ in range(6)), 4, one, one, one, one)   # frame too short
else:
    run(sys.argv[1])
""".replace("FB_LEN_", str(FB_LEN)).replace("CMD_LEN_", str(CMD_LEN))


def _constants(rate: float) -> dict:
    from tvude.codegen.bus import SCALES
    from tvude.codegen.stuck_encoder import constants

    robot, _ = robot_and_params()
    return constants(robot, rate, SCALES["q_scale"], SCALES["tau_scale"])


SMALL = {"ENC_SHIFT": 4, "ENC_KB": [1, 3, 0, 7, 2, 1], "ENC_A": [1, 5, 2, 16, 3, 9],
         "ENC_VMAX": [20, 6, 50, 3, 9, 40], "ENC_DT_MAX": [33, 3, 90, 4, 7, 12]}


def _script_feedback(c: dict, cycles: int, seed: int) -> tuple[np.ndarray, ...]:
    """Per cycle: the seen mask, each joint's position bits (int32) and torque bits (int16).
    Each joint runs through random segments of motion, at speeds up to its velocity limit
    (ENC_VMAX quanta a cycle) and beyond (glitches), with an encoder quantum of its own."""
    rng = np.random.default_rng(seed)
    vmax = np.asarray(c["ENC_VMAX"], float)
    pos = np.zeros((cycles, N), np.int64)
    tau = np.zeros((cycles, N), np.int64)
    seen = np.zeros(cycles, np.int64)
    for j in range(N):
        qe = int(rng.choice([1, 2, 12, 37]))             # the encoder's quantum, bits
        p = float(rng.integers(-10**6, 10**6))
        if j == 5:
            p = 2**31 - 40 * vmax[j]                     # wraps past int32 on the way up
        v, frozen, t = 0.0, None, 0
        k = 0
        while k < cycles:
            kind = rng.choice(["rest", "creep", "move", "brake", "freeze", "glitch", "dither"])
            length = int(rng.integers(1, 60))
            if kind == "creep":
                v = qe * rng.uniform(0.05, 1.0) * rng.choice([-1, 1])
            elif kind == "move":
                v = rng.uniform(0.2, 1.1) * vmax[j] * rng.choice([-1, 1])
                t = int(rng.integers(-32768, 32768))
            elif kind == "rest":
                v = 0.0
            t_brake = int(rng.choice([-32768, 32767, rng.integers(-3000, 3000)]))
            decel = rng.uniform(0.0, 0.3) * vmax[j] / max(length, 1)
            for _ in range(length):
                if k >= cycles:
                    break
                if kind == "brake":
                    v = np.sign(v) * max(0.0, abs(v) - decel)
                    t = t_brake
                p += v
                reading = int(round(p / qe)) * qe
                if kind == "freeze":
                    frozen = reading if frozen is None else frozen
                    reading = frozen
                else:
                    frozen = None
                if kind == "glitch" and rng.random() < 0.2:
                    reading += int(rng.integers(-10**6, 10**6))
                if kind == "dither":
                    reading += qe * int(rng.integers(0, 2))
                pos[k, j] = reading
                tau[k, j] = t if rng.random() > 0.05 else int(rng.integers(-32768, 32768))
                k += 1
    for k in range(cycles):
        mask = 0
        for j in range(N):
            if rng.random() > 0.08:
                mask |= 1 << j
        seen[k] = mask
    for j in range(N):                                       # each drive silent for a while
        start = cycles * (j + 1) // (N + 2)
        for k in range(start, start + (40 if j in (1, 4) else 3 + 2 * j)):
            seen[k] &= ~(1 << j)
    pos = ((pos + 2**31) % 2**32) - 2**31                    # the int32 the frame carries
    return seen, pos, tau


def _blob(c: dict, cycles: int, seed: int) -> bytes:
    seen, pos, tau = _script_feedback(c, cycles, seed)
    out = [struct.pack("<3i", N, c["ENC_SHIFT"], cycles)]
    for key in ("ENC_KB", "ENC_A", "ENC_VMAX", "ENC_DT_MAX"):
        out.append(struct.pack(f"<{N}i", *c[key]))
    for k in range(cycles):
        out.append(struct.pack(f"<i{N}i{N}h", int(seen[k]), *map(int, pos[k]),
                               *map(int, tau[k])))
    return b"".join(out)


def _run(mp: str, cwd: Path, arg: str) -> list[str]:
    shutil.copyfile(TWIN, cwd / TWIN.name)
    proc = subprocess.run([mp, str(cwd / "feedback_twins.py"), arg], cwd=cwd,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.splitlines()


@pytest.fixture(scope="module")
def micropython():
    skip_unless("unix")
    return str(firmware("unix") / "micropython")


@pytest.fixture(scope="module")
def plain():
    return plain_micropython()


CASES = [("arm_1kHz", 1000.0, 3000, 1), ("arm_250Hz", 250.0, 3000, 2),
         ("small", None, 3000, 3)]


@pytest.mark.parametrize("name,rate,cycles,seed", CASES, ids=[c[0] for c in CASES])
def test_the_c_module_and_the_python_twin_agree_cycle_by_cycle(micropython, plain, tmp_path,
                                                               name, rate, cycles, seed):
    c = SMALL if rate is None else _constants(rate)
    (tmp_path / "seq.bin").write_bytes(_blob(c, cycles, seed))
    (tmp_path / "feedback_twins.py").write_text(SCRIPT)
    native = _run(micropython, tmp_path, "seq.bin")         # the frozen fw_feedback's
    assert native[0] == "IMPL C"
    assert not [x for x in native if x.startswith("MISMATCH")], \
        next(x for x in native if x.startswith("MISMATCH"))
    assert len(native) == cycles + 1
    portable = _run(plain, tmp_path, "seq.bin")
    assert portable[0] == "IMPL PY"
    assert len(portable) == len(native)
    for a, b in zip(native[1:], portable[1:], strict=True):
        assert a == b, (a, b)
    # the script reached what it is for: every joint moved (its quantum learned below the
    # initial bound), coasted (a speed bound), went unseen past the watchdog's bound; and
    # stuck encoders were reported, more than once and on more than one joint
    rows = np.array([[int(x) for x in line.split()[2:]] for line in native[1:]])
    oldest, stuck, state = rows[:, 0], rows[:, 2], rows[:, 3:]
    ages, v, quantum = state[:, :N], state[:, 6 * N:7 * N], state[:, 8 * N:9 * N]
    assert (v > 0).any(axis=0).all()
    assert (quantum[-1] < np.asarray(c["ENC_VMAX"]) * np.asarray(c["ENC_DT_MAX"])).all()
    assert (ages.max(axis=0) >= 3).all() and oldest.max() >= 40
    assert len(set(stuck[stuck >= 0])) >= 2 and (stuck >= 0).sum() >= 4


def test_both_refuse_the_same_constants_with_the_same_words(micropython, tmp_path):
    """Constants whose products would leave 32-bit ints (the C twin computes in int32) and
    frames or tables short of the joints: a ValueError from both, the same line."""
    (tmp_path / "feedback_twins.py").write_text(SCRIPT)
    bad = [x[4:].split("|") for x in _run(micropython, tmp_path, "bad") if x.startswith("BAD")]
    assert len(bad) == 8
    assert all(c == p for c, p in bad), bad
    assert bad[0] == ["accepted", "accepted"]
    assert all(c != "accepted" for c, _ in bad[1:]), bad
