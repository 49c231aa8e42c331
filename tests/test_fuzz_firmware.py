"""Fuzzing the firmware's MAVLink handler for real: the firmware application under the real
unix MicroPython (the C module tvmav framing and signing), tracking a setpoint stream in the
test rig (fw_rig_driver), fed hypothesis-generated host datagrams: random bytes, pymavlink's
signed frames mutated (bit flips, truncations, wrong lengths, CRCs, signatures, flags,
unknown ids), unsigned and wrongly keyed ones, replays, frames for other systems, several
frames a datagram, empty and oversize datagrams.

The oracle is fw_link_model (the spec's rules, independent of the firmware): every cycle
the firmware's counters (ARM_STATUS), its replies (COMMAND_ACK, PARAM_VALUE), the setpoint
it applies and its queue are the model's; the state stays TRACKING (only harmless frames are
ever validly signed, so nothing may change it); the driver's setpoint after the junk is
still taken (resync). At the end the loop allocated nothing (heap locked throughout).

One firmware process runs a batch of cycles (an example); the budget: TVUDE_FUZZ_EXAMPLES
(150 by default) / 4 batches of 4 to 24 cycles."""

from __future__ import annotations

import math
import os

import pytest
from fw_fixtures import firmware, skip_unless
from fw_link_model import TS_MAX, LinkModel, known
from fw_names import Reason
from fw_rig_driver import KEY, Rig, summary_fields
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context, event
from tvude.host.wire import mavlink_dialect as mav
from tvude.host.wire.link import setpoint_on_wire

N = 6
Q = [0.1, 0.3, -0.2, 0.4, 0.0, 0.5]
Q_DES = [0.12, 0.28, -0.2, 0.41, 0.02, 0.5]
Q_DES_WIRE = setpoint_on_wire(Q_DES).tolist()   # as ARM_SETPOINT carries it (float32)
FIFO = 32
WRONG_KEY = bytes(range(1, 33))
TS0 = mav.timestamp_now()
EXAMPLES = max(4, int(os.environ.get("TVUDE_FUZZ_EXAMPLES", 150)) // 4)
BUDGET = settings(max_examples=EXAMPLES, deadline=None, phases=[Phase.explicit, Phase.reuse,
                  Phase.generate, Phase.target, Phase.shrink],
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                         HealthCheck.function_scoped_fixture])
M = mav.dialect()
R_ACCEPTED, R_TEMP, R_DENIED, R_UNSUPPORTED = (M.MAV_RESULT_ACCEPTED,
                                               M.MAV_RESULT_TEMPORARILY_REJECTED,
                                               M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED)
UNKNOWN_IDS = sorted({0x1234, 50000, 9, 0xFFFFFF} - set(known()))
COMMON_IDS = [1, 24, 33]          # the dialect's, not the firmware's: skipped


def _event(text: str) -> None:
    """A hypothesis event (the statistics' coverage of the paths), outside a test nothing."""
    if currently_in_test_context():
        event(text)


@pytest.fixture(scope="module")
def micropython():
    skip_unless("unix")
    return str(firmware("unix") / "micropython")


def _pack(msg, key, sysid=255, compid=190, link_id=0, ts=TS0, seq=0) -> bytes:
    enc = mav.encoder(key, link_id=link_id, sysid=sysid, compid=compid, timestamp=ts)
    enc.seq = seq
    return bytes(msg.pack(enc))


def param_ids() -> list[bytes]:
    from fw_fixtures import robot_and_params
    from tvude.codegen.param_service import param_entries

    return [e["id"].encode() for e in param_entries(*robot_and_params())]


def param_values() -> list[float]:
    """The firmware's PARAM table as built, as float32 on the wire (the spec's oracle)."""
    import numpy as np
    from fw_fixtures import robot_and_params
    from tvude.codegen.param_service import param_entries

    return [float(np.float32(e["value"])) for e in param_entries(*robot_and_params())]


# -- the messages: harmless when valid, the others sent only mutated, unsigned or misaddressed

def _command(target: int, cmd: int, p1: float) -> object:
    return M.MAVLink_command_long_message(target, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0)


# per state the commands that change nothing there (with their answer, docs/link.md), and
# those that would (ARM, DISARM, RESET, HOLD, SET_CONTROLLER, COMPLIANT): sent only spoilt
NAN = float("nan")
HARMLESS = {
    "TRACKING": {(9999, 0.0): R_UNSUPPORTED, (0, 0.0): R_UNSUPPORTED, (400, 1.0): R_TEMP,
                 (400, 5.0): R_DENIED, (53750, 0.0): R_TEMP, (53750, 2.0): R_TEMP,
                 (53750, 7.0): R_DENIED, (53750, NAN): R_DENIED, (53753, 5.0): R_DENIED},
    "IDLE": {(9999, 0.0): R_UNSUPPORTED, (400, 0.0): R_ACCEPTED, (400, 5.0): R_DENIED,
             (53752, 0.0): R_TEMP, (53750, 7.0): R_DENIED, (53750, -1.0): R_DENIED,
             (53753, 5.0): R_DENIED}}
DANGEROUS = {"TRACKING": [(400, 0.0), (53751, 0.0), (53752, 0.0), (53753, 1.0)],
             "IDLE": [(400, 1.0), (53751, 0.0), (53750, 1.0), (53753, 1.0)]}


def expected_ack(cmd: int, p1: float, state: str) -> int:
    for (c, p), result in HARMLESS[state].items():
        if c == cmd and (p == p1 or math.isnan(p) and math.isnan(p1)):
            return result
    raise AssertionError(f"the generator signed a command it should not: {cmd} {p1}")


@st.composite
def message(draw, state: str):
    """(pymavlink message, harmless for us in `state`)."""
    kind = draw(st.sampled_from(["setpoint", "command", "danger", "read", "list", "heartbeat",
                                 "param_set", "status", "common"]))
    target = draw(st.sampled_from([0, 1, 1, 7, 255]))
    if kind == "setpoint":
        n = draw(st.sampled_from([N, N, N, 0, 9, 255]))
        pad = [0.0] * 3
        return M.MAVLink_arm_setpoint_message(0, draw(st.integers(0, 2**32 - 1)), n,
                                              Q_DES + pad, [0.0] * 9, [0.0] * 9), True
    if kind == "command":
        cmd, p1 = draw(st.sampled_from(sorted(HARMLESS[state], key=str)))
        return _command(target, cmd, p1), True
    if kind == "danger":
        cmd, p1 = draw(st.sampled_from(DANGEROUS[state]))
        return _command(target, cmd, p1), target not in (0, 1)
    if kind == "read":
        index = draw(st.integers(-2, len(param_ids()) + 2))
        pid = draw(st.one_of(st.sampled_from(param_ids()), st.binary(max_size=16)))
        return M.MAVLink_param_request_read_message(target, 1, pid, index), True
    if kind == "list":
        return M.MAVLink_param_request_list_message(target, 1), True
    if kind == "heartbeat":
        return M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), True
    if kind == "param_set":
        pid = draw(st.sampled_from(param_ids()))
        return M.MAVLink_param_set_message(target, 1, pid, 1e6, 9), target not in (0, 1)
    if kind == "status":
        return M.MAVLink_command_ack_message(400, 0, 0, 0, target, 1), True
    return M.MAVLink_sys_status_message(*([0] * 13)), True


@st.composite
def mutated(draw, frame: bytes) -> bytes:
    f = bytearray(frame)
    how = draw(st.sampled_from(["flip", "truncate", "length", "crc", "sig", "flags", "magic",
                                "msgid"]))
    plen = f[1]
    if how == "flip" or how == "sig" and not f[2] & 1:
        i = draw(st.integers(0, len(f) - 1))
        f[i] ^= 1 << draw(st.integers(0, 7))
    elif how == "truncate":
        f = f[:draw(st.integers(0, len(f) - 1))]
    elif how == "length":
        f[1] = draw(st.integers(0, 255).filter(lambda v: v != plen))
    elif how == "crc":
        f[10 + plen + draw(st.integers(0, 1))] ^= draw(st.integers(1, 255))
    elif how == "sig" and f[2] & 1:
        f[-1 - draw(st.integers(0, 12))] ^= draw(st.integers(1, 255))
    elif how == "flags":
        f[2] |= draw(st.sampled_from([2, 4, 0x80]))
    elif how == "magic":
        f[0] = draw(st.sampled_from([0xFE, 0x55, 0x00]))
    else:
        mid = draw(st.sampled_from(UNKNOWN_IDS + COMMON_IDS))
        f[7:10] = mid.to_bytes(3, "little")
    return bytes(f)


@st.composite
def piece(draw, history: list, state: str) -> tuple[bytes, bool]:
    """Some bytes of a datagram, and whether they may be accepted as harmless frames."""
    kind = draw(st.sampled_from(["random", "fd", "frame", "frame", "frame", "replay"]))
    if kind == "random":
        return draw(st.binary(max_size=200)), False
    if kind == "fd":
        return b"\xfd" + draw(st.binary(max_size=40)), False
    if kind == "replay" and history:
        return draw(st.sampled_from(history)), True
    msg, harmless = draw(message(state))
    key = draw(st.sampled_from([KEY, KEY, WRONG_KEY, None]))
    ts = TS0 + draw(st.one_of(st.integers(-10**7, 10**7), st.sampled_from(
        [-TS0, 1 - TS0, TS_MAX - 1 - TS0, TS_MAX - TS0, 2**48 - 1 - TS0])))
    frame = _pack(msg, key, sysid=draw(st.sampled_from([255, 7, 1])),
                  compid=draw(st.sampled_from([190, 0])), link_id=draw(st.integers(1, 3)),
                  ts=ts, seq=draw(st.integers(0, 255)))
    if draw(st.booleans()) or key is KEY and not harmless:  # never a valid harmful frame
        return draw(mutated(frame)), False
    if key is KEY and harmless:
        history.append(frame)
    return frame, harmless or key is not KEY


@st.composite
def datagram(draw, history: list, state: str) -> tuple[bytes, bool]:
    kind = draw(st.sampled_from(["pieces", "pieces", "pieces", "empty", "oversize"]))
    if kind == "empty":
        return b"", True
    parts = draw(st.lists(piece(history, state), min_size=1, max_size=4))
    data = b"".join(p for p, _ in parts)
    if kind == "oversize":
        data = (data * (1 + 1100 // max(1, len(data))))[:draw(st.integers(1025, 1500))]
    return data, all(ok for _, ok in parts)


@st.composite
def batch(draw, state: str) -> list[list[tuple[bytes, bool]]]:
    history: list[bytes] = []
    return draw(st.lists(st.lists(datagram(history, state), max_size=3), min_size=4,
                         max_size=24))


# -- the session: the firmware in the rig, the model beside it ----------------------------------

class Session:
    def __init__(self, micropython: str):
        self.rig = Rig(micropython, N)
        self.rig.heartbeats = False
        self.model = LinkModel(KEY, n=N)
        self.fifo: list[int] = []
        self.listing = None             # the next PARAM_VALUE index of a list being streamed
        self.values = param_values()
        self.ids = param_ids()
        self.driver_ts = TS0
        self.driver_seq = 0
        self.applied = 0
        self.arming = False
        self.mode = "TRACKING"          # the state the firmware is kept in
        self.log: list = []

    def driver_setpoint(self) -> bytes:
        self.driver_ts += 1
        self.driver_seq += 1
        msg = M.MAVLink_arm_setpoint_message(0, self.driver_seq, N, Q_DES + [0.0] * 3,
                                             [0.0] * 9, [0.0] * 9)
        return _pack(msg, KEY, ts=self.driver_ts, seq=self.driver_seq & 0xFF)

    def driver_command(self, cmd: int, p1: float) -> bytes:
        self.driver_ts += 1
        return _pack(_command(1, cmd, p1), KEY, ts=self.driver_ts)

    def cycle(self, datagrams: list[bytes]):
        """One cycle with these link datagrams; the firmware's telemetry and replies checked
        against the model's."""
        self.rig.pending += datagrams
        self.model.rejected = 0
        acks, values, texts = [], [], []
        for d in self.rig.pending:
            for a in self.model.datagram(d):
                self._effect(a, acks, values, texts)
        self.log.append(list(self.rig.pending))
        if self.fifo:
            self.applied = self.fifo.pop(0)
        if self.listing is not None:
            for _ in range(4):
                values.append((self.listing, self.values[self.listing]))
                self.listing += 1
                if self.listing == len(self.values):
                    self.listing = None
                    break
        _, _, tel = self.rig.cycle(q=Q)
        got = self.rig.received
        st_ = next(m for m in got if m.get_type() == "ARM_STATUS")
        js = next(m for m in got if m.get_type() == "ARM_JOINT_STATE")
        c = self.model.counts
        where = f"cycle {self.rig.k - 1}; datagrams {self.log[-1]!r}"
        assert (st_.rejected_unsigned, st_.rejected_signature, st_.rejected_replay,
                st_.bad_messages) == (c["unsigned"], c["signature"], c["replay"],
                                      c["bad"] & 0xFFFF), where
        assert bool(st_.reason & Reason.R_BAD_LINK) == bool(self.model.rejected), where
        assert [(m.command, m.result) for m in got if m.get_type() == "COMMAND_ACK"] == acks, \
            where
        assert [(m.param_index, m.param_value) for m in got
                if m.get_type() == "PARAM_VALUE"] == values, where
        assert [m.text for m in got if m.get_type() == "STATUSTEXT"] == texts, where
        assert (js.setpoint_seq, js.queued) == (self.applied & 0x3FFFFFFF, len(self.fifo)), \
            where
        return tel

    def _effect(self, a, acks: list, values: list, texts: list) -> None:
        """What an accepted frame does in TRACKING (docs/link.md)."""
        _event(f"accepted {a.name}")
        f = a.fields
        if a.name == "ARM_SETPOINT":
            assert f["q_des"][:N] == Q_DES_WIRE, "the generator signed a setpoint it should not"
            if len(self.fifo) >= FIFO:
                self.model.counts["bad"] += 1   # the FIFO full: dropped
                self.model.rejected += 1
            else:
                self.fifo.append(f["seq"])
        elif a.name == "COMMAND_LONG":
            cmd, p1 = f["command"], f["param1"]
            acks.append((cmd, R_ACCEPTED if self.arming else
                         expected_ack(cmd, p1, self.mode)))
        elif a.name == "PARAM_SET":
            self.param_set(a.fields, values, texts)
        elif a.name == "PARAM_REQUEST_READ":
            i = f["param_index"]
            if i < 0:
                pid = f["param_id"].ljust(16, b"\0")
                i = next((k for k, x in enumerate(self.ids) if x.ljust(16, b"\0") == pid), -1)
            if 0 <= i < len(self.values):
                values.append((i, self.values[i]))
        elif a.name == "PARAM_REQUEST_LIST":
            self.listing = 0

    def param_set(self, fields: dict, values: list, texts: list) -> None:
        raise AssertionError("the generator signed a PARAM_SET for us")

    def driver_heartbeat(self) -> bytes:
        self.driver_ts += 1
        return _pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), KEY, ts=self.driver_ts)

    def start_tracking(self) -> None:
        self.rig.pending = []                   # the driver's own frames only (its stream)
        assert self.cycle([self.driver_heartbeat()]).state == "IDLE"     # BOOT → IDLE
        self.arming = True
        assert self.cycle([self.driver_command(400, 1.0)]).state == "ARMED"
        self.arming = False
        for _ in range(2):
            assert self.cycle([self.driver_setpoint()]).state == "TRACKING"

    def close(self) -> dict:
        return summary_fields(self.rig.close())


def _run(micropython: str, cycles: list[list[tuple[bytes, bool]]], where: int,
         state: str = "TRACKING") -> None:
    """`where`: the driver's setpoint's place among each cycle's datagrams (after the junk);
    `state`: TRACKING, or IDLE (the setpoints drained unused there)."""
    s = Session(micropython)
    s.mode = state
    try:
        if state == "TRACKING":
            s.start_tracking()
        else:
            s.rig.pending = []
            assert s.cycle([s.driver_heartbeat()]).state == "IDLE"
        for datagrams in cycles:
            junk = [d for d, _ in datagrams]
            at = min(where, len(junk))
            tel = s.cycle(junk[:at] + [s.driver_setpoint()] + junk[at:])
            status = next(m for m in s.rig.received if m.get_type() == "ARM_STATUS")
            latched = 0xFF | Reason.R_LIMIT | Reason.R_SUPERVISOR
            assert tel.state == state and tel.reason & latched == 0, tel
            assert status.controller == 0, status        # no SET_CONTROLLER got through
    finally:
        summary = s.close()
    c = s.model.counts
    for k, v in c.items():
        if v:
            _event(f"refused: {k}")
    assert (summary["bad_link"], summary["rejected_unsigned"], summary["rejected_signature"],
            summary["rejected_replay"]) == tuple(str(c[k]) for k in ("bad", "unsigned",
                                                                     "signature", "replay"))
    assert summary["heap_locked"] == "1" and summary["allocated"] == "0", summary
    assert int(summary["reason"], 16) & Reason.R_ALLOC == 0, summary   # nothing allocated


@BUDGET
@given(data=st.data(), where=st.sampled_from([99, 99, 0, 1]))
@pytest.mark.parametrize("state", ["TRACKING", "IDLE"])
def test_fuzz_firmware_link(micropython, state, data, where):
    _run(micropython, data.draw(batch(state)), where, state)


# -- the findings, each with its concrete input --------------------------------------------------

def test_found_an_empty_datagram_does_not_end_the_link_drain(micropython):
    """Found by test_fuzz_firmware_link: an empty datagram made link_recv answer 0 ("nothing
    waiting"): the setpoint behind it waited a cycle (a stream of them: HOLD)."""
    _run(micropython, [[(b"", True)], [(b"", True), (b"", True), (b"\0", False)]], 99)


def test_found_an_oversize_datagram_is_dropped_whole(micropython):
    """Found by test_fuzz_firmware_link: a datagram over the 1024-byte buffer was read cut to
    1024 bytes and the whole frames in them taken; it is dropped and counted once."""
    frames = b"".join(_pack(_command(1, 9999, 0.0), KEY, link_id=1, ts=TS0 + i)
                      for i in range(30))
    assert len(frames) > 1024
    _run(micropython, [[(frames, False)], [(frames[:1024], False)]], 99)


def test_found_a_timestamp_at_the_48_bit_end_is_refused(micropython):
    """Found by probing the link fuzzer's timestamps: a validly signed frame stamped 2^48 - 2
    was taken, the firmware's own timestamp followed it and wrapped to 0 two frames later,
    and the host refused every frame the firmware sent from then on. It is refused (counted
    as rejected_signature) and the telemetry goes on; just below the limit is still taken."""
    beat = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    end = _pack(beat, KEY, link_id=2, ts=2**48 - 2)
    below = _pack(beat, KEY, link_id=3, ts=TS_MAX - 1)
    _run(micropython, [[(end, False)], [], [(below, True)], [], []], 99)
