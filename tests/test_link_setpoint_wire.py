"""The setpoint's precision on the link: ARM_SETPOINT carries q_des, qd_des, qdd_des as float32
(codegen/dialect/tvude_arm.xml), `host.link.setpoint_on_wire` says what arrives, and the
experiments' plans are made of exactly that (so the direct co-simulation tracks the setpoint
the rig's firmware gets). Oracles: pymavlink's own parser of a datagram `ArmLink` sent over a
real UDP socket, and numpy's float32."""

from __future__ import annotations

import socket

import numpy as np
from tvude.codegen.mavlink import load_dialect
from tvude.host.wire import mavlink_dialect as mav
from tvude.host.wire.link import SETPOINT_WIRE, ArmLink, setpoint_on_wire

KEY = bytes(range(7, 39))
N = 6


def test_the_dialects_setpoint_arrays_are_the_wire_type_setpoint_on_wire_rounds_to():
    fields = {f.name: f for f in load_dialect().messages["ARM_SETPOINT"].fields}
    for name in ("q_des", "qd_des", "qdd_des"):
        assert fields[name].type == "float" and fields[name].array_length == 9
    assert np.dtype(SETPOINT_WIRE).itemsize == 4


def test_send_setpoint_puts_on_the_wire_what_setpoint_on_wire_says():
    rng = np.random.default_rng(3)
    q, qd, qdd = (rng.uniform(-3.0, 3.0, N) for _ in range(3))   # not float32 numbers
    assert np.all(setpoint_on_wire(q) != q)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fw:
        fw.bind(("127.0.0.1", 0))
        fw.settimeout(5.0)
        with ArmLink(f"udp:127.0.0.1:{fw.getsockname()[1]}", N, KEY) as link:
            link.send_setpoint(7, 0.125, q, qd, qdd)
            data, _ = fw.recvfrom(4096)
    parser = mav.encoder(KEY)
    msgs = [m for m in parser.parse_buffer(bytearray(data)) or []
            if m.get_type() == "ARM_SETPOINT"]
    assert len(msgs) == 1
    got = msgs[0]
    assert (got.seq, got.n, got.time_usec) == (7, N, 125_000)
    for sent, arrived in ((q, got.q_des), (qd, got.qd_des), (qdd, got.qdd_des)):
        assert np.array_equal(np.asarray(arrived[:N]), setpoint_on_wire(sent))
        assert np.array_equal(np.asarray(arrived[:N]),
                              np.asarray(sent, np.float32).astype(float))
        assert list(arrived[N:]) == [0.0] * (9 - N)
    # the rounding is to nearest: at most half a float32 ulp off
    assert np.all(np.abs(setpoint_on_wire(q) - q) <= np.spacing(np.float32(3.0)) / 2)


def test_setpoint_on_wire_keeps_nonfinite_values_and_overflows_to_infinity():
    out = setpoint_on_wire([np.nan, np.inf, -np.inf, 1e39, -1e39, 0.5])
    assert np.isnan(out[0]) and list(out[1:]) == [np.inf, -np.inf, np.inf, -np.inf, 0.5]


def test_the_experiments_plan_is_made_of_wire_values(tmp_path):
    from tvude.codegen.model import load_robot
    from tvude.host.sim.bench import Settings, experiment_defaults, plan_setpoints

    robot = load_robot()
    s = experiment_defaults(robot, Settings(duration=0.3, settle=0.05, move_time=0.2))
    sp, _ = plan_setpoints(robot, s, "free")
    for a in (sp.q, sp.qd, sp.qdd):
        assert np.array_equal(a, setpoint_on_wire(a))
    assert np.ptp(sp.q, axis=0).max() > 1e-3      # the line moves the arm
