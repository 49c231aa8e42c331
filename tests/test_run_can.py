"""The host on the drives' CAN bus (host/wire/can_watch.py): each drive's fault byte from its FB
and STATUS frames, decoded with cantools from the arm's DBC, into the supervisor's drive watch.
Over python-can's `virtual` interface, the frames made by the rig's drive emulator
(host/rig/drives.py); and on the rig's own bus (python-can interface `tvude`), a drive fault
injected in the rig during `tvude run --can tvude:HOST:PORT`: the drive watch stops the run."""

from __future__ import annotations

import secrets
import uuid
from contextlib import contextmanager

import numpy as np
import pytest

can = pytest.importorskip("can", reason="python-can not installed")
pytest.importorskip("pymavlink", reason="pymavlink not installed")

RATE = 1000.0


def _emulator(robot):
    import tempfile
    from pathlib import Path

    import cantools
    from tvude.codegen.bus import bus_definition, write_bus
    from tvude.host.rig.drives import DriveEmulator

    defn = bus_definition(robot, RATE)
    with tempfile.TemporaryDirectory() as tmp:
        write_bus(defn, tmp)
        db = cantools.database.load_file(str(Path(tmp) / "bus" / "tvude_bus.dbc"))
    return defn, DriveEmulator(defn, db)


@contextmanager
def _watched(robot, budget):
    """The emulator's drives on one end of a fresh virtual bus, a DriveWatch on the other:
    (bus definition, emulator, the drives' bus, the watch); both closed after."""
    from tvude.host.wire.can_watch import DriveWatch

    defn, drives = _emulator(robot)
    channel = f"tvude-test-{uuid.uuid4().hex}"
    drives_side = can.Bus(interface="virtual", channel=channel)
    watch = DriveWatch(robot, RATE, can.Bus(interface="virtual", channel=channel),
                       budget=budget)
    try:
        yield defn, drives, drives_side, watch
    finally:
        watch.close()
        drives_side.shutdown()


def _send_cycle(bus, drives, k, n):
    for _b, can_id, data in drives.feedback(k, np.zeros(n), np.zeros(n)):
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                             is_fd=len(data) > 8))


def test_fault_bytes_from_the_virtual_bus_trip_the_drive_watch(default_arm):
    from tvude.host.rig.drives import INTERNAL
    from tvude.host.run import supervisor as sv

    n = default_arm.n
    with _watched(default_arm, budget=10.0) as (defn, drives, drives_side, watch):
        for k in range(defn.status_every):    # every STATUS frame once, no fault
            _send_cycle(drives_side, drives, k, n)
        got = watch.poll()
        assert len(got) == n * defn.status_every + n       # FB every cycle, STATUS staggered
        assert sorted({j for j, _ in got}) == list(range(n)) and all(f == 0 for _, f in got)
        sup = sv.Supervisor(sv.Limits.of(default_arm), sv.supervisor_config({}, "test"),
                            rate=RATE)
        sup.go(sv.RUNNING, "test", 0.0)
        for j, f in got:
            assert sup.drive_frame(j, f, 0.0) is None
        drives.inject_fault(3, INTERNAL)
        _send_cycle(drives_side, drives, defn.status_every, n)
        got = watch.poll()
        assert (3, INTERNAL) in got and all(f == 0 for j, f in got if j != 3)
        trips = [sup.drive_frame(j, f, 0.1) for j, f in got]
        trip = next(t for t in trips if t is not None)
        assert trip.watch == "drive" and default_arm.joint_names[3] in trip.cause
        assert "(CAN)" in trip.cause and sup.state == sv.HELD
        # a frame of another id, and one that does not decode, are not faults
        drives_side.send(can.Message(arbitration_id=0x7FF, data=b"\xff" * 8,
                                     is_extended_id=False))
        fb3 = defn.frames[[f.kind == "fb" and f.joint == 3 for f in defn.frames].index(True)]
        drives_side.send(can.Message(arbitration_id=fb3.can_id, data=b"\xff",
                                     is_extended_id=False))
        assert watch.poll() == []


def test_a_poll_stops_at_its_budget_and_the_next_goes_on(default_arm):
    """A poll that would take longer than its budget returns what it has read; the frames
    left are the next poll's, none lost on the way."""
    n = default_arm.n
    with _watched(default_arm, budget=0.0) as (defn, drives, drives_side, watch):
        for k in range(defn.status_every):
            _send_cycle(drives_side, drives, k, n)
        sizes = []
        while len(sizes) < 1000 and (got := watch.poll()):
            sizes.append(len(got))
        assert max(sizes) == 1                     # a zero budget: one frame a poll
        assert sum(sizes) == n * defn.status_every + n


def test_a_bad_can_spec_is_one_line():
    from tvude.codegen.errors import LinkError, ModelError
    from tvude.host.wire.can_watch import open_bus

    with pytest.raises(ModelError, match="expected INTERFACE:CHANNEL"):
        open_bus("can0")
    with pytest.raises(LinkError, match="cannot open the bus"):
        open_bus("nosuchinterface:x")


def test_a_drive_fault_in_the_rig_trips_the_drive_watch_over_can(tmp_path, default_arm):
    """`tvude run --link` to the rig, `--can tvude:` its bus: a fault injected in the elbow's
    drive emulator halfway along the line; the host reads it on the bus (FB frame, cantools)
    before the firmware's telemetry reports it, and the drive watch holds the run."""
    from fw_fixtures import firmware, skip_unless
    from run_rig import FreeRig
    from tvude.host.rig.drives import INTERNAL
    from tvude.host.run.control_script import RunOptions, execute

    skip_unless("unix")
    fw_cmd = [str(firmware("unix") / "micropython"), "-m", "main"]
    key = secrets.token_bytes(32)
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(key.hex() + "\n")
    j = 2
    with FreeRig(fw_cmd, key, tmp_path) as rig:
        state = {"at": None}

        def hook(s):
            if state["at"] is None and s.setpoint_seq >= 100:
                rig.inject_fault(j, INTERNAL)
                state["at"] = s.cycle

        res = execute(default_arm, RunOptions(link=rig.address, key=str(key_file),
                                              task="line", can=f"tvude:{rig.bus_channel}",
                                              out=tmp_path / "out", timeout=10,
                                              on_state=hook))
        rig.finish()
    assert rig.error is None, rig.error
    print(f"drive fault in the rig at cycle {state['at']}: {res.trip}")
    assert res.trip is not None and res.trip.watch == "drive", res.trip
    assert default_arm.joint_names[j] in res.trip.cause and "(CAN)" in res.trip.cause
    assert res.status == "stopped"
    assert 0 <= res.trip.cycle - state["at"] <= 5       # cycles (the rig's 50 a second)
