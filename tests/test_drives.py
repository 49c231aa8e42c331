"""The drive emulator on its own: frames in (encoded with cantools from the generated DBC),
torques and feedback frames out; enable, limits, timeout, STOP, faults, malformed frames."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import written_bus
from tvude.codegen.model import load_robot
from tvude.host.rig.drives import (
    ENABLED,
    INTERNAL,
    LIMITED,
    OVERTEMP,
    STOPPED,
    TIMEOUT,
    DriveEmulator,
    DriveModel,
)

T = 1e-3


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return written_bus(load_robot(None), 1000.0, tmp_path_factory.mktemp("drives"))


def _frame(db, name, **values):
    m = db.get_message_by_name(name)
    return m.frame_id, m.encode(values)


def _send(drives, db, name, bus, **values):
    can_id, data = _frame(db, name, **values)
    drives.receive(bus, can_id, data)


def _enable_all(drives, db, defn):
    for j in range(defn.n):
        _send(drives, db, f"ENABLE_J{j + 1}", defn.bus_of_joint[j], Enable=1)


def _decoded(drives, db, defn, kind, signal):
    """`signal` of every joint's `kind` frame (decoded with cantools), over ten cycles."""
    out = {}
    for k in range(defn.status_every):
        for _bus, can_id, data in drives.feedback(k, np.zeros(defn.n), np.zeros(defn.n)):
            m = db.get_message_by_frame_id(can_id)
            if m.name.startswith(kind + "_"):
                out[int(m.name.split("_J")[1]) - 1] = m.decode(data)[signal]
    return [out[j] for j in range(defn.n)]


def _faults(drives, db, defn):
    faults = _decoded(drives, db, defn, "FB", "Faults")
    assert faults == _decoded(drives, db, defn, "STATUS", "Faults")
    return faults


def _states(drives, db, defn):
    return _decoded(drives, db, defn, "STATUS", "State")


def test_starts_disabled_and_ignores_commands(setup):
    defn, db = setup
    d = DriveEmulator(defn, db)
    _send(d, db, "CMD_J1", 0, Torque=5.0, Seq=1)
    assert np.all(d.apply(T) == 0.0)
    assert _faults(d, db, defn) == [0] * defn.n and _states(d, db, defn) == [0] * defn.n
    _enable_all(d, db, defn)
    assert _states(d, db, defn) == [ENABLED] * defn.n


def test_applies_quantised_command_holds_it_then_times_out(setup):
    defn, db = setup
    d = DriveEmulator(defn, db)
    _enable_all(d, db, defn)
    _send(d, db, "CMD_J3", 1, Torque=1.23456, Seq=9)
    tau = d.apply(T)
    assert tau[2] == pytest.approx(1.235, abs=1e-12)  # the DBC's 0.001 N·m
    assert np.all(np.delete(tau, 2) == 0.0)
    for _ in range(defn.timeout_cycles - 1):  # held without new commands up to the timeout
        assert d.apply(T)[2] == pytest.approx(1.235, abs=1e-12)
    assert _faults(d, db, defn)[2] == 0
    assert d.apply(T)[2] == 0.0
    assert _faults(d, db, defn)[2] & TIMEOUT
    _send(d, db, "CMD_J3", 1, Torque=2.0, Seq=10)
    assert d.apply(T)[2] == 0.0  # latched until enabled again
    _send(d, db, "ENABLE_J3", 1, Enable=1)
    _send(d, db, "CMD_J3", 1, Torque=2.0, Seq=11)
    assert d.apply(T)[2] == 2.0 and _faults(d, db, defn)[2] == 0


def test_torque_limit_clips_and_flags(setup):
    defn, db = setup
    d = DriveEmulator(defn, db)
    _enable_all(d, db, defn)
    limit = defn.torque_limit[4]
    _send(d, db, "CMD_J5", 2, Torque=-(limit + 3.0), Seq=0)
    assert d.apply(T)[4] == -limit
    assert _faults(d, db, defn)[4] == 0 and _states(d, db, defn)[4] == ENABLED | LIMITED


def test_stop_stops_the_drives_of_its_bus(setup):
    defn, db = setup
    d = DriveEmulator(defn, db)
    _enable_all(d, db, defn)
    for j in range(defn.n):
        _send(d, db, f"CMD_J{j + 1}", defn.bus_of_joint[j], Torque=1.0, Seq=0)
    d.receive(0, defn.stop_id, b"")
    tau = d.apply(T)
    on_bus0 = np.asarray(defn.bus_of_joint) == 0
    assert np.all(tau[on_bus0] == 0.0) and np.all(tau[~on_bus0] == 1.0)
    faults = _faults(d, db, defn)
    states = _states(d, db, defn)
    for j in range(defn.n):
        assert (faults[j], states[j]) == ((STOPPED, 0) if on_bus0[j] else (0, ENABLED))
    assert d.counts["stop"] == 1


def test_malformed_unknown_and_foreign_frames_are_ignored(setup):
    defn, db = setup
    d = DriveEmulator(defn, db)
    _enable_all(d, db, defn)
    cmd = db.get_message_by_name("CMD_J1")
    d.receive(0, cmd.frame_id, b"\x10\x27")          # two bytes: malformed
    d.receive(0, 0x555, b"\x00" * 8)                 # no frame of this bus
    can_id, data = _frame(db, "CMD_J1", Torque=3.0, Seq=0)
    d.receive(2, can_id, data)                       # joint 1's drive is on bus 0
    assert np.all(d.apply(T) == 0.0)
    assert (d.counts["malformed"], d.counts["unknown"]) == (1, 1)


def test_overtemperature_and_internal_faults_turn_the_torque_off(setup):
    defn, db = setup
    d = DriveEmulator(defn, db, DriveModel(thermal_capacity=1e-3))  # heats up in milliseconds
    _enable_all(d, db, defn)
    _send(d, db, "CMD_J1", 0, Torque=float(defn.torque_limit[0]), Seq=0)
    cycles = 0
    while d.apply(T)[0] != 0.0:
        _send(d, db, "CMD_J1", 0, Torque=float(defn.torque_limit[0]), Seq=0)
        cycles += 1
        assert cycles < 50
    assert cycles > 0 and _faults(d, db, defn)[0] & OVERTEMP
    # heating at the limit (10 A, 0.5 Ω, 2 K/W: 125 °C steady) crossed 90 °C, cooling since
    assert 25.0 < d.temperature[0] < 90.0
    d2 = DriveEmulator(defn, db)
    _enable_all(d2, db, defn)
    _send(d2, db, "CMD_J2", 0, Torque=1.0, Seq=0)
    d2.inject_fault(1)
    assert d2.apply(T)[1] == 0.0 and _faults(d2, db, defn)[1] & INTERNAL


def test_feedback_quantised_and_status_staggered(setup):
    defn, db = setup
    d = DriveEmulator(defn, db)
    q = np.array([0.1234567, -1.0, 2.5, 0.0, 3.14159265, -2.0])
    qd = np.array([0.33333, -1.0, 20.0, 0.0, 1e-5, -0.25])
    for k in range(12):
        frames = d.feedback(k, q, qd)
        names = [db.get_message_by_frame_id(i).name for _, i, _ in frames]
        assert names[:6] == [f"FB_J{j + 1}" for j in range(6)]
        assert names[6:] == [f"STATUS_J{j + 1}" for j in range(6) if j % 10 == k % 10]
    fb = {db.get_message_by_frame_id(i).name: db.decode_message(i, data)
          for _, i, data in d.feedback(0, q, qd)}
    for j in range(6):
        got = fb[f"FB_J{j + 1}"]
        assert got["Position"] == pytest.approx(round(q[j] / 1e-6) * 1e-6, abs=1e-12)
        assert abs(got["Velocity"] - min(qd[j], 16.3835)) <= 2.5e-4 + 1e-12
