"""The host link over MAVLink 2 (codegen/dialect/tvude_arm.xml; docs/link.md).

Frames in: `drain()` (one C call, tvmav.drain) reads datagrams and takes their frames until one
needs the application, and says what it was (COMMAND, PARAM_SET, PARAM_READ, PARAM_LIST, a
signed HEARTBEAT, BAD, NONFINITE, NONE); setpoints are queued into the FIFO on the way
(`queue_into`). The payload of the frame returned is in self.pay, zero-extended to the
message's whole length (MAVLink 2 trims trailing zeros). ARM_SETPOINT, COMMAND_LONG and
PARAM_SET must be signed: unsigned, wrongly signed and replayed ones are refused and counted in
self.ls. (A frame-by-frame reader, the drain's reference, is the tests': tests/fw_link_reader.py.)
Frames out are queued in self.tx, signed with the same key, and leave in one datagram per cycle
(`flush`).

The layouts are generated (tvude_mav.py); the CRC, SHA-256 signing, the replay table and the
number conversions are the C module `tvmav`, so nothing here makes a float or allocates. A frame
in is one C call (`tvmav.take`: framing, message table, CRC, signature, replay, target, payload
copy), a message out one (`tvmav.frame`: packed from its generated layout, framed, signed):
a call from bytecode costs more on the M7 than the CRC of a whole frame.
"""

from array import array

import tvmav
from micropython import const
from tvude_mav import (
    ARM_JOINT_STATE_TIME_USEC,
    ARM_SETPOINT_N,
    COMMAND_LONG_COMMAND,
    COMMAND_LONG_PARAM1,
    COMMAND_LONG_TARGET_SYSTEM,
    CRC_ARM_ESTIMATE,
    CRC_ARM_JOINT_STATE,
    CRC_ARM_SETPOINT,
    CRC_ARM_STATUS,
    CRC_COMMAND_ACK,
    CRC_COMMAND_LONG,
    CRC_HEARTBEAT,
    CRC_PARAM_REQUEST_LIST,
    CRC_PARAM_REQUEST_READ,
    CRC_PARAM_SET,
    CRC_PARAM_VALUE,
    CRC_STATUSTEXT,
    FW_COMPID,
    FW_SYSID,
    ID_ARM_ESTIMATE,
    ID_ARM_JOINT_STATE,
    ID_ARM_SETPOINT,
    ID_ARM_STATUS,
    ID_COMMAND_ACK,
    ID_COMMAND_LONG,
    ID_HEARTBEAT,
    ID_PARAM_REQUEST_LIST,
    ID_PARAM_REQUEST_READ,
    ID_PARAM_SET,
    ID_PARAM_VALUE,
    ID_STATUSTEXT,
    LEN_PARAM_VALUE,
    MAV_AUTOPILOT_GENERIC,
    MAV_PARAM_TYPE_REAL32,
    MAV_TYPE_GENERIC,
    OUT_ARM_ESTIMATE,
    OUT_ARM_JOINT_STATE,
    OUT_ARM_STATUS,
    OUT_COMMAND_ACK,
    OUT_HEARTBEAT,
    OUT_STATUSTEXT,
    PARAM_REQUEST_LIST_TARGET_SYSTEM,
    PARAM_REQUEST_READ_PARAM_INDEX,
    PARAM_REQUEST_READ_TARGET_SYSTEM,
    PARAM_SET_TARGET_SYSTEM,
    PARAM_VALUE_PARAM_COUNT,
    PARAM_VALUE_PARAM_ID,
    PARAM_VALUE_PARAM_INDEX,
    PARAM_VALUE_PARAM_TYPE,
    PARAM_VALUE_PARAM_VALUE,
)

NONE = const(0)
SETPOINT = const(1)
COMMAND = const(2)
PARAM_SET = const(3)
PARAM_READ = const(4)
PARAM_LIST = const(5)
HEARTBEAT = const(6)
BAD = const(7)
OTHER = const(8)        # a good frame the firmware has no use for
NONFINITE = const(9)    # drain(): a setpoint with a NaN or an infinity (not queued)
# drain()'s kinds, in tvmav.drain's order: NONE, SETPOINT, HEARTBEAT, BAD, OTHER, NONFINITE
KINDS = bytes((NONE, SETPOINT, HEARTBEAT, BAD, OTHER, NONFINITE))
# self.ls: the datagram in rx (its length, its next frame's offset), the refusals, the sender
LS_RX_N = const(0)
LS_RX_AT = const(1)
LS_UNSIGNED = const(2)
LS_SIGNATURE = const(3)
LS_REPLAY = const(4)
LS_BAD = const(5)
LS_SYSID = const(6)
LS_COMPID = const(7)
SEQ_MASK = const(0x3FFFFFFF)  # ints stay small (no long-int allocation on 32-bit ports)
RX_LEN = const(1024)
TX_LEN = const(2048)
FRAME_MAX = const(280)   # 10 header + 255 payload + 2 CRC + 13 signature
PAY_LEN = const(256)
HEADER = const(10)
C_B = const(66)   # ord("B")
C_H = const(72)
C_I = const(73)
C_Q = const(81)
C_F = const(102)
C_D = const(100)
C_h = const(104)
NO_TARGET = const(0xFF)
# the faults byte of every joint when none has one (tvmav.frame zero-fills what is not given)
NO_FAULTS = b""


def _reads(msgid, crc, kind, signed_only, target, check=NO_TARGET, value=0):
    """One entry of the table tvmav.take reads frames by."""
    return bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16, crc, kind, signed_only, target,
                  check, value))


def _read_table(n):
    """What a frame in is: the kind of a frame not for us, our system id, then per message
    read its kind, whether it must be signed (the messages that change state), its
    target_system's offset, and a byte it must hold (a setpoint's joint count: n); the
    messages the firmware only sends are checked (CRC, signature) and are OTHER."""
    return (bytes((OTHER, FW_SYSID))
            + _reads(ID_ARM_SETPOINT, CRC_ARM_SETPOINT, SETPOINT, 1, NO_TARGET, ARM_SETPOINT_N, n)
            + _reads(ID_HEARTBEAT, CRC_HEARTBEAT, HEARTBEAT, 0, NO_TARGET)
            + _reads(ID_COMMAND_LONG, CRC_COMMAND_LONG, COMMAND, 1, COMMAND_LONG_TARGET_SYSTEM)
            + _reads(ID_PARAM_SET, CRC_PARAM_SET, PARAM_SET, 1, PARAM_SET_TARGET_SYSTEM)
            + _reads(ID_PARAM_REQUEST_READ, CRC_PARAM_REQUEST_READ, PARAM_READ, 0,
                     PARAM_REQUEST_READ_TARGET_SYSTEM)
            + _reads(ID_PARAM_REQUEST_LIST, CRC_PARAM_REQUEST_LIST, PARAM_LIST, 0,
                     PARAM_REQUEST_LIST_TARGET_SYSTEM)
            + _reads(ID_COMMAND_ACK, CRC_COMMAND_ACK, OTHER, 0, NO_TARGET)
            + _reads(ID_PARAM_VALUE, CRC_PARAM_VALUE, OTHER, 0, NO_TARGET)
            + _reads(ID_STATUSTEXT, CRC_STATUSTEXT, OTHER, 0, NO_TARGET)
            + _reads(ID_ARM_JOINT_STATE, CRC_ARM_JOINT_STATE, OTHER, 0, NO_TARGET)
            + _reads(ID_ARM_ESTIMATE, CRC_ARM_ESTIMATE, OTHER, 0, NO_TARGET)
            + _reads(ID_ARM_STATUS, CRC_ARM_STATUS, OTHER, 0, NO_TARGET))


def _times(layout, offset):
    """`layout` with the field at `offset` the product of two values (tvmav.PRODUCT)."""
    out = bytearray(layout)
    for r in range(7, len(out), 3):
        if out[r] == offset:
            out[r + 2] |= tvmav.PRODUCT
    return bytes(out)


def _ls(i):
    """A read-only attribute of a Link: its self.ls[i]."""
    return property(lambda self: self.ls[i])


# ARM_JOINT_STATE's time_usec: the cycle times its period, in 64 bits in C (a Python product
# would be a long int, allocated, past 2**30)
OUT_JOINT_STATE = _times(OUT_ARM_JOINT_STATE, ARM_JOINT_STATE_TIME_USEC)


class Link:
    def __init__(self, n, hw, key=None, timestamp=None, link_id=0):
        self.n = n
        self.hw = hw
        self.st = bytearray(tvmav.STATE_LEN)
        if key is not None:
            tvmav.set_key(self.st, key, link_id, timestamp or bytes(6))
        self.rx = bytearray(RX_LEN + 1)   # one byte more: a longer datagram shows (dropped)
        # the datagram in rx (its length, where its next frame starts), the frames refused
        # (unsigned, signature, replay, bad), the sender of the last frame returned
        self.ls = array("i", [0] * 8)
        self.pay = bytearray(PAY_LEN)   # the payload of the frame drain() returned
        self.reads = _read_table(n)
        self.ctx = None     # drain()'s buffers (queue_into)
        self.tx = bytearray(TX_LEN)
        self.tx_n = 0
        self.seq = 0        # MAVLink sequence of the frames sent
        # the loop's signals (the telemetry's): written by the app, packed from here;
        # memoryviews, whose slice stores do not allocate
        self.q = memoryview(array("d", [0.0] * n))
        self.qd = memoryview(array("d", [0.0] * n))
        self.tau = memoryview(array("d", [0.0] * n))
        self.drive_faults = bytearray(n)   # ARM_STATUS's, per joint, when a drive has one

    # --- in --------------------------------------------------------------------------
    # the refusals counted and the sender of the last frame returned, read-only
    rejected_unsigned = _ls(LS_UNSIGNED)
    rejected_signature = _ls(LS_SIGNATURE)
    rejected_replay = _ls(LS_REPLAY)
    bad = _ls(LS_BAD)
    sysid = _ls(LS_SYSID)
    compid = _ls(LS_COMPID)

    def queue_into(self, fifo, ring, seqs, layout):
        """The setpoint FIFO drain() pushes into (tvmav.push's buffers)."""
        self.ctx = (self.st, self.rx, self.ls, self.pay, self.reads, fifo, ring, seqs, layout,
                    KINDS)

    def drain(self, src):
        """The link read until a frame needs the application (tvmav.drain, one C call):
        setpoints queued on the way, NONE when nothing more waits, else the frame's kind
        (COMMAND, PARAM_*, a signed HEARTBEAT; BAD: refused, counted; NONFINITE). `src`: the
        hardware layer's link_source, a socket or its link_recv."""
        return tvmav.drain(src, self.ctx)

    def command(self):
        return tvmav.get(self.pay, COMMAND_LONG_COMMAND, C_H)

    def command_arg(self):
        """COMMAND_LONG's param1, rounded to an int (-1 if it is not finite)."""
        return tvmav.get(self.pay, COMMAND_LONG_PARAM1, C_F)

    def read_index(self):
        return tvmav.get(self.pay, PARAM_REQUEST_READ_PARAM_INDEX, C_h)

    # --- out -------------------------------------------------------------------------
    def flush(self, hw):
        if self.tx_n:
            hw.link_send(self.tx, self.tx_n)
            self.tx_n = 0

    def _room(self, frames):
        """Room in self.tx for `frames` more frames."""
        if self.tx_n + frames * FRAME_MAX > TX_LEN:
            self.flush(self.hw)          # the queue is full: this datagram leaves now

    def _sent(self, size):
        self.tx_n += size
        self.seq = (self.seq + 1) & 0xFF

    def heartbeat(self, state, base_mode, system_status):
        self._room(1)
        self._sent(tvmav.frame(self.tx, self.tx_n, self.seq, self.st, OUT_HEARTBEAT,
                               MAV_TYPE_GENERIC, MAV_AUTOPILOT_GENERIC, base_mode, state,
                               system_status, 3))

    def ack(self, command, result):
        self._room(1)
        self._sent(tvmav.frame(self.tx, self.tx_n, self.seq, self.st, OUT_COMMAND_ACK, command,
                               result, 0, 0, self.sysid, self.compid))

    def param_value(self, ids, values, index, count):
        """PARAM_VALUE of entry `index` (its id: 16 bytes of `ids`; value: values[index])."""
        self._room(1)
        b = self.tx
        o = self.tx_n + HEADER           # its payload, packed here (a value of an array)
        tvmav.zero(b, o, LEN_PARAM_VALUE)
        tvmav.putf(b, o + PARAM_VALUE_PARAM_VALUE, values, index, 1, C_F)
        tvmav.put(b, o + PARAM_VALUE_PARAM_COUNT, count, C_H)
        tvmav.put(b, o + PARAM_VALUE_PARAM_INDEX, index, C_H)
        tvmav.copy(b, o + PARAM_VALUE_PARAM_ID, ids, 16 * index, 16)
        b[o + PARAM_VALUE_PARAM_TYPE] = MAV_PARAM_TYPE_REAL32
        self._sent(tvmav.finish(b, self.tx_n, LEN_PARAM_VALUE, ID_PARAM_VALUE, CRC_PARAM_VALUE,
                                self.seq, FW_SYSID, FW_COMPID, self.st))

    def statustext(self, severity, text):
        self._room(1)
        self._sent(tvmav.frame(self.tx, self.tx_n, self.seq, self.st, OUT_STATUSTEXT, severity,
                               text, 0, 0))

    def telemetry(self, k, period_us, seq, queued, state, controller, reason, status, stats,
                  faults, fault_joints, e, d_hat, kappa):
        """ARM_JOINT_STATE, ARM_ESTIMATE and ARM_STATUS of cycle k: one tvmav.frame each
        (the values in the messages' declared order, pymavlink's)."""
        n = self.n
        if self.tx_n + 3 * FRAME_MAX > TX_LEN:
            self.flush(self.hw)          # the queue is full: this datagram leaves now
        b = self.tx
        st = self.st
        s0 = self.seq
        at = self.tx_n
        at += tvmav.frame(b, at, s0, st, OUT_JOINT_STATE, k, period_us, k, n, seq, queued,
                          self.q, self.qd, self.tau)
        at += tvmav.frame(b, at, (s0 + 1) & 0xFF, st, OUT_ARM_ESTIMATE, k, n, e, d_hat, kappa)
        drive_faults = NO_FAULTS
        ls = self.ls
        if fault_joints:
            drive_faults = self.drive_faults
            for j in range(n):
                drive_faults[j] = faults & 0xFF if fault_joints & (1 << j) else 0
        at += tvmav.frame(b, at, (s0 + 2) & 0xFF, st, OUT_ARM_STATUS, k, state, controller,
                          reason, status, stats.mean, stats.jitter, stats.max_exec,
                          stats.overruns, ls[LS_UNSIGNED] & 0xFFFF,
                          ls[LS_SIGNATURE] & 0xFFFF, ls[LS_REPLAY] & 0xFFFF,
                          ls[LS_BAD] & 0xFFFF, drive_faults)
        self.tx_n = at
        self.seq = (s0 + 3) & 0xFF
