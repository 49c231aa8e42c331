"""The constants of the firmware's stuck-encoder test (firmware/app/fw_feedback.py; in C,
tvude.Feedback in firmware/usermod/tvude_feedback.c), from the arm's inertia, torque and velocity
limits, the control rate and the bus scales.

The test: joint j's position bits changed last at speed v (the step over the cycles it took).
A healthy joint cannot stop within less than v²/(2 a), a its largest possible deceleration;
if its bits stay the same over a distance the joint must have travelled (two encoder quanta,
the quantum learned from the smallest step seen), the encoder is stuck. The deceleration the
firmware allows for is what it commands as braking, scaled by the largest (M⁻¹)_jj over the
poses (the lightest the joint ever is), plus a budget for what it does not command: Stribeck
friction at low speed, coupling from the other joints, gravity's change, a light contact —
taken as OTHER_FRACTION of the joint's torque limit, or its breakaway friction (Coulomb +
Stribeck) where that is more: a joint sliding already has its Coulomb friction in the torque
balance, only the Stribeck rise is new when it slows down. Integers only: the firmware loop
allocates nothing, so positions are in bus quanta (q_scale), times are cycles, and velocities
and decelerations are fixed point (× 2^shift).
"""

from __future__ import annotations

import math

import numpy as np

OTHER_FRACTION = 0.1  # of τ_max,j: the torque the firmware does not command, allowed for
POSES = 512           # poses sampled for max (M⁻¹)_jj (and q = 0), seeded: deterministic
# every product the firmware forms stays below this (a 32-bit small int; the C twin computes
# in int32): both refuse constants beyond it, and those from constants() never are (the
# distance integrated, at most v (v / a + 1) with v = vmax f, is below 4 vmax dt_max f)
SMALL_INT = 1 << 29


def max_inverse_inertia(robot, poses: int = POSES) -> np.ndarray:
    """max over sampled poses of (M(q)⁻¹)_jj: how fast a unit torque on joint j can
    accelerate it (joint ranges beyond ±π are sampled over ±π)."""
    lo = np.maximum(np.asarray(robot.q_min, float), -np.pi)
    hi = np.minimum(np.asarray(robot.q_max, float), np.pi)
    rng = np.random.default_rng(0)
    Q = np.vstack([np.zeros(robot.n), rng.uniform(lo, hi, (poses, robot.n))])
    out = np.zeros(robot.n)
    for q in Q:
        out = np.maximum(out, np.diag(np.linalg.inv(np.asarray(robot.M(q), float))))
    return out


def budget_torque(robot) -> np.ndarray:
    """N·m per joint the test allows for beside the commanded braking."""
    return np.maximum(OTHER_FRACTION * np.asarray(robot.tau_max, float),
                      np.asarray(robot.coulomb, float) + np.asarray(robot.stribeck, float))


def constants(robot, rate: float, q_scale: float, tau_scale: float) -> dict:
    """{name: value or per-joint list} for the firmware (tvude_params.py ENC_*)."""
    T = 1.0 / rate
    inv_m = max_inverse_inertia(robot)
    per_bit = tau_scale * inv_m * T * T / q_scale             # quanta/cycle² per torque bit
    other = budget_torque(robot) * inv_m * T * T / q_scale
    vmax = np.ceil(np.asarray(robot.qd_max, float) * T / q_scale) + 1   # quanta/cycle
    for shift in range(10, -1, -1):
        f = 1 << shift
        kb = np.ceil(per_bit * f)
        a = np.maximum(np.ceil(other * f), 1)
        # past this many cycles since the step before, the speed bound v - a dt/2 is ≤ 0
        dt_max = np.floor(2 * vmax * f / a) + 1
        biggest = max((vmax * f).max() + a.max() * dt_max.max(), kb.max() * 65536,
                      dt_max.max() * f, 4 * vmax.max() * dt_max.max() * f)
        if biggest < SMALL_INT:
            break
    return {"ENC_SHIFT": shift, "ENC_KB": [int(x) for x in kb], "ENC_A": [int(x) for x in a],
            "ENC_VMAX": [int(x) for x in vmax], "ENC_DT_MAX": [int(x) for x in dt_max]}


def speed_detected(robot, rate: float, q_scale: float, quantum: float,
                   tau_scale: float = 1e-3) -> np.ndarray:
    """The slowest speed (rad/s) per joint at which a sticking encoder is caught, with the
    encoder's quantum `quantum` (rad): the joint stepping the same number of bus quanta every
    cycle, then its bits frozen, no braking commanded, in the firmware's own integers
    (tvude.Feedback; StuckEncoder in its twin tests/fw_feedback_twin.py). Its speed bound is the
    step less a quantum less half a cycle of the allowed deceleration; each cycle after, the
    distance it must have gone grows by the bound less half a cycle's deceleration, until the
    bound is within a cycle's deceleration of zero ("it may have stopped": the rest is not
    counted). Caught when that distance reaches two quanta. At a low rate a cycle's deceleration
    is most of the speed: 0.30 rad/s on the default arm's elbow at 250 Hz (19-bit encoders),
    0.086 at 1 kHz; inf: never (a quantum is more than the joint can move in a cycle)."""
    c = constants(robot, rate, q_scale, tau_scale)
    f = 1 << c["ENC_SHIFT"]
    quanta = max(1, round(quantum / q_scale))
    out = np.full(robot.n, np.inf)
    for j in range(robot.n):
        a = c["ENC_A"][j]
        for step in range(quanta, c["ENC_VMAX"][j] + 1):
            if _caught(step, quanta, a, f):
                out[j] = step * q_scale * rate
                break
    return out


def _caught(step: int, quanta: int, a: int, f: int) -> bool:
    """StuckEncoder._moved (dt = 1) and _coast (tests/fw_feedback_twin.py), cycle after cycle."""
    v = (step - quanta) * f - a // 2
    x = 0
    while v > a:
        x += v - a // 2
        v -= a
        if x >= 2 * quanta * f:
            return True
    return False


def render(robot, rate: float, q_scale: float, tau_scale: float) -> list[str]:
    """The lines of tvude_params.py that carry the constants."""
    c = constants(robot, rate, q_scale, tau_scale)
    lines = [f"ENC_SHIFT = const({c['ENC_SHIFT']})   # fixed point of the stuck-encoder test"]
    for key in ("ENC_KB", "ENC_A", "ENC_VMAX", "ENC_DT_MAX"):
        lines.append(f"{key} = array('i', {c[key]})")
    return lines


def _check() -> None:   # pragma: no cover - a by-hand look at the default arm
    from .model import load_robot

    r = load_robot()
    print(constants(r, 1000.0, 1e-6, 1e-3))
    print(speed_detected(r, 1000.0, 1e-6, 2 * math.pi / 2**19))


def firmware_constants(robot, rate: float) -> list[str]:
    """The test's constants for the firmware (firmware/app/fw_feedback.py) at the bus's scales
    (the config's `[bus]` table, else codegen/bus.py's defaults)."""
    from .bus import SCALES

    table = robot.config.sections.get("bus", {}) or {}
    return render(robot, rate, float(table.get("q_scale", SCALES["q_scale"])),
                  float(table.get("tau_scale", SCALES["tau_scale"])))
