"""The host link over MAVLink 2 (codegen/dialect/tvude_arm.xml; docs/link.md).

Frames in: `next()` takes one frame at a time from the datagram it last read and says what it
was (SETPOINT, COMMAND, PARAM_SET, PARAM_READ, PARAM_LIST, HEARTBEAT, BAD, NONE); its payload
is then in self.pay, zero-extended to the message's whole length (MAVLink 2 trims trailing
zeros). ARM_SETPOINT, COMMAND_LONG and PARAM_SET must be signed: unsigned, wrongly signed and
replayed ones are refused and counted here. Frames out are queued in self.tx, signed with the
same key, and leave in one datagram per cycle (`flush`).

The layouts are generated (tvude_mav.py); the CRC, SHA-256 signing, the replay table and the
number conversions are the C module `tvmav`, so nothing here makes a float or allocates.
"""

from array import array

from micropython import const
from tvude_mav import (
    ARM_ESTIMATE_CYCLE,
    ARM_ESTIMATE_D_HAT,
    ARM_ESTIMATE_E,
    ARM_ESTIMATE_KAPPA,
    ARM_ESTIMATE_N,
    ARM_JOINT_STATE_CYCLE,
    ARM_JOINT_STATE_N,
    ARM_JOINT_STATE_Q,
    ARM_JOINT_STATE_QD,
    ARM_JOINT_STATE_QUEUED,
    ARM_JOINT_STATE_SETPOINT_SEQ,
    ARM_JOINT_STATE_TAU,
    ARM_JOINT_STATE_TIME_USEC,
    ARM_SETPOINT_N,
    ARM_SETPOINT_SEQ,
    ARM_STATUS_BAD_MESSAGES,
    ARM_STATUS_CONTROLLER,
    ARM_STATUS_CORE_STATUS,
    ARM_STATUS_CYCLE,
    ARM_STATUS_DRIVE_FAULTS,
    ARM_STATUS_JITTER_US,
    ARM_STATUS_MAX_EXEC_US,
    ARM_STATUS_OVERRUNS,
    ARM_STATUS_PERIOD_MEAN_US,
    ARM_STATUS_REASON,
    ARM_STATUS_REJECTED_REPLAY,
    ARM_STATUS_REJECTED_SIGNATURE,
    ARM_STATUS_REJECTED_UNSIGNED,
    ARM_STATUS_STATE,
    COMMAND_ACK_COMMAND,
    COMMAND_ACK_RESULT,
    COMMAND_ACK_TARGET_COMPONENT,
    COMMAND_ACK_TARGET_SYSTEM,
    COMMAND_LONG_COMMAND,
    COMMAND_LONG_PARAM1,
    COMMAND_LONG_TARGET_SYSTEM,
    CRC_ARM_ESTIMATE,
    CRC_ARM_JOINT_STATE,
    CRC_ARM_STATUS,
    CRC_COMMAND_ACK,
    CRC_HEARTBEAT,
    CRC_PARAM_VALUE,
    CRC_STATUSTEXT,
    FW_COMPID,
    FW_SYSID,
    HEARTBEAT_AUTOPILOT,
    HEARTBEAT_BASE_MODE,
    HEARTBEAT_CUSTOM_MODE,
    HEARTBEAT_MAVLINK_VERSION,
    HEARTBEAT_SYSTEM_STATUS,
    HEARTBEAT_TYPE,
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
    LEN_ARM_ESTIMATE,
    LEN_ARM_JOINT_STATE,
    LEN_ARM_STATUS,
    LEN_COMMAND_ACK,
    LEN_HEARTBEAT,
    LEN_PARAM_VALUE,
    LEN_STATUSTEXT,
    MAV_AUTOPILOT_GENERIC,
    MAV_PARAM_TYPE_REAL32,
    MAV_TYPE_GENERIC,
    PARAM_REQUEST_LIST_TARGET_SYSTEM,
    PARAM_REQUEST_READ_PARAM_INDEX,
    PARAM_REQUEST_READ_TARGET_SYSTEM,
    PARAM_SET_TARGET_SYSTEM,
    PARAM_VALUE_PARAM_COUNT,
    PARAM_VALUE_PARAM_ID,
    PARAM_VALUE_PARAM_INDEX,
    PARAM_VALUE_PARAM_TYPE,
    PARAM_VALUE_PARAM_VALUE,
    STATUSTEXT_SEVERITY,
    STATUSTEXT_TEXT,
    crc_extra,
)

try:
    import tvmav
except ImportError:    # an interpreter without the C modules: the same in Python (allocates)
    import fw_tvmav as tvmav

BAD_CRC = tvmav.BAD_CRC
OK_SIGNED = tvmav.OK_SIGNED
OK_UNSIGNED = tvmav.OK_UNSIGNED
REPLAY = tvmav.REPLAY

NONE = const(0)
SETPOINT = const(1)
COMMAND = const(2)
PARAM_SET = const(3)
PARAM_READ = const(4)
PARAM_LIST = const(5)
HEARTBEAT = const(6)
BAD = const(7)
OTHER = const(8)        # a good frame the firmware has no use for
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


class Link:
    def __init__(self, n, hw, key=None, timestamp=None, link_id=0):
        self.n = n
        self.hw = hw
        self.st = bytearray(tvmav.STATE_LEN)
        if key is not None:
            tvmav.set_key(self.st, key, link_id, timestamp or bytes(6))
        self.rx = bytearray(RX_LEN + 1)   # one byte more: a longer datagram shows (dropped)
        self.rx_n = 0       # bytes of the datagram in rx
        self.rx_at = 0      # where its next frame starts
        self.pay = bytearray(PAY_LEN)   # the payload of the frame `next` returned
        self.sysid = 0      # its sender
        self.compid = 0
        self.tx = bytearray(TX_LEN)
        self.tx_n = 0
        self.seq = 0        # MAVLink sequence of the frames sent
        self.rejected_unsigned = 0
        self.rejected_signature = 0
        self.rejected_replay = 0
        self.bad = 0
        # the loop's signals (the telemetry's): written by the app, packed from here;
        # memoryviews, whose slice stores do not allocate
        self.q = memoryview(array("d", [0.0] * n))
        self.qd = memoryview(array("d", [0.0] * n))
        self.tau = memoryview(array("d", [0.0] * n))

    # --- in --------------------------------------------------------------------------
    def next(self, hw):
        """The next frame (a datagram is read when the last is used up): its kind."""
        rx = self.rx
        if self.rx_at >= self.rx_n:
            self.rx_n = hw.link_recv(rx)
            self.rx_at = 0
            if not self.rx_n:
                return NONE
            if self.rx_n > RX_LEN:       # longer than the buffer: not read, dropped
                self.rx_n = 0
                self.bad += 1
                return BAD
        at = self.rx_at
        size = tvmav.frame_len(rx, at, self.rx_n)
        if size < 0:                     # not MAVLink 2 (or cut short): the rest is dropped
            self.rx_at = self.rx_n
            self.bad += 1
            return BAD
        self.rx_at = at + size
        msgid = rx[at + 7] | (rx[at + 8] << 8) | (rx[at + 9] << 16)
        crc = crc_extra(msgid)
        if crc < 0:
            return OTHER
        verdict = tvmav.accept(self.st, rx, at, crc)
        if verdict == BAD_CRC:
            self.bad += 1
            return BAD
        if verdict != OK_SIGNED and verdict != OK_UNSIGNED:
            if verdict == REPLAY:
                self.rejected_replay += 1
            else:                        # BAD_SIGNATURE, or signed while no key is set
                self.rejected_signature += 1
            return BAD
        self.sysid = rx[at + 5]
        self.compid = rx[at + 6]
        tvmav.zero(self.pay, 0, PAY_LEN)
        tvmav.copy(self.pay, 0, rx, at + HEADER, rx[at + 1])
        if msgid == ID_HEARTBEAT:
            return HEARTBEAT
        if msgid == ID_PARAM_REQUEST_LIST:
            return PARAM_LIST if self._for_us(PARAM_REQUEST_LIST_TARGET_SYSTEM) else OTHER
        if msgid == ID_PARAM_REQUEST_READ:
            return PARAM_READ if self._for_us(PARAM_REQUEST_READ_TARGET_SYSTEM) else OTHER
        # the messages that change state: signed only
        if verdict != OK_SIGNED:
            if msgid == ID_ARM_SETPOINT or msgid == ID_COMMAND_LONG or msgid == ID_PARAM_SET:
                self.rejected_unsigned += 1
                return BAD
            return OTHER
        if msgid == ID_ARM_SETPOINT:
            if self.pay[ARM_SETPOINT_N] != self.n:
                self.bad += 1
                return BAD
            return SETPOINT
        if msgid == ID_COMMAND_LONG:
            return COMMAND if self._for_us(COMMAND_LONG_TARGET_SYSTEM) else OTHER
        if msgid == ID_PARAM_SET:
            return PARAM_SET if self._for_us(PARAM_SET_TARGET_SYSTEM) else OTHER
        return OTHER

    def _for_us(self, at):
        target = self.pay[at]
        return target == 0 or target == FW_SYSID

    def setpoint_seq(self):
        return tvmav.get(self.pay, ARM_SETPOINT_SEQ, C_I) & SEQ_MASK

    def command(self):
        return tvmav.get(self.pay, COMMAND_LONG_COMMAND, C_H)

    def command_arg(self):
        """COMMAND_LONG's param1, rounded to an int (-1 if it is not finite)."""
        return tvmav.get(self.pay, COMMAND_LONG_PARAM1, C_F)

    def read_index(self):
        return tvmav.get(self.pay, PARAM_REQUEST_READ_PARAM_INDEX, C_h)

    # --- out -------------------------------------------------------------------------
    def _begin(self, length):
        """Room for a frame with a payload of `length`: its payload offset in self.tx."""
        if self.tx_n + FRAME_MAX > TX_LEN:
            self.flush(self.hw)          # the queue is full: this datagram leaves now
        at = self.tx_n + HEADER
        tvmav.zero(self.tx, at, length)
        return at

    def _end(self, length, msgid, crc):
        self.tx_n += tvmav.finish(self.tx, self.tx_n, length, msgid, crc, self.seq, FW_SYSID,
                                  FW_COMPID, self.st)
        self.seq = (self.seq + 1) & 0xFF

    def flush(self, hw):
        if self.tx_n:
            hw.link_send(self.tx, self.tx_n)
            self.tx_n = 0

    def heartbeat(self, state, base_mode, system_status):
        o = self._begin(LEN_HEARTBEAT)
        if o < 0:
            return
        b = self.tx
        b[o + HEARTBEAT_CUSTOM_MODE] = state
        b[o + HEARTBEAT_TYPE] = MAV_TYPE_GENERIC
        b[o + HEARTBEAT_AUTOPILOT] = MAV_AUTOPILOT_GENERIC
        b[o + HEARTBEAT_BASE_MODE] = base_mode
        b[o + HEARTBEAT_SYSTEM_STATUS] = system_status
        b[o + HEARTBEAT_MAVLINK_VERSION] = 3
        self._end(LEN_HEARTBEAT, ID_HEARTBEAT, CRC_HEARTBEAT)

    def ack(self, command, result):
        o = self._begin(LEN_COMMAND_ACK)
        if o < 0:
            return
        b = self.tx
        tvmav.put(b, o + COMMAND_ACK_COMMAND, command, C_H)
        b[o + COMMAND_ACK_RESULT] = result
        b[o + COMMAND_ACK_TARGET_SYSTEM] = self.sysid
        b[o + COMMAND_ACK_TARGET_COMPONENT] = self.compid
        self._end(LEN_COMMAND_ACK, ID_COMMAND_ACK, CRC_COMMAND_ACK)

    def param_value(self, ids, values, index, count):
        """PARAM_VALUE of entry `index` (its id: 16 bytes of `ids`; value: values[index])."""
        o = self._begin(LEN_PARAM_VALUE)
        if o < 0:
            return
        b = self.tx
        tvmav.putf(b, o + PARAM_VALUE_PARAM_VALUE, values, index, 1, C_F)
        tvmav.put(b, o + PARAM_VALUE_PARAM_COUNT, count, C_H)
        tvmav.put(b, o + PARAM_VALUE_PARAM_INDEX, index, C_H)
        tvmav.copy(b, o + PARAM_VALUE_PARAM_ID, ids, 16 * index, 16)
        b[o + PARAM_VALUE_PARAM_TYPE] = MAV_PARAM_TYPE_REAL32
        self._end(LEN_PARAM_VALUE, ID_PARAM_VALUE, CRC_PARAM_VALUE)

    def statustext(self, severity, text):
        o = self._begin(LEN_STATUSTEXT)
        if o < 0:
            return
        self.tx[o + STATUSTEXT_SEVERITY] = severity
        tvmav.copy(self.tx, o + STATUSTEXT_TEXT, text, 0, len(text))
        self._end(LEN_STATUSTEXT, ID_STATUSTEXT, CRC_STATUSTEXT)

    def telemetry(self, k, period_us, seq, queued, state, controller, reason, status, stats,
                  faults, fault_joints, e, d_hat, kappa):
        """ARM_JOINT_STATE, ARM_ESTIMATE and ARM_STATUS of cycle k."""
        n = self.n
        b = self.tx
        o = self._begin(LEN_ARM_JOINT_STATE)
        if o < 0:
            return
        tvmav.put(b, o + ARM_JOINT_STATE_TIME_USEC, k, C_Q, period_us)
        tvmav.put(b, o + ARM_JOINT_STATE_CYCLE, k, C_I)
        tvmav.put(b, o + ARM_JOINT_STATE_SETPOINT_SEQ, seq, C_I)
        b[o + ARM_JOINT_STATE_N] = n
        b[o + ARM_JOINT_STATE_QUEUED] = queued
        tvmav.putf(b, o + ARM_JOINT_STATE_Q, self.q, 0, n, C_F)
        tvmav.putf(b, o + ARM_JOINT_STATE_QD, self.qd, 0, n, C_F)
        tvmav.putf(b, o + ARM_JOINT_STATE_TAU, self.tau, 0, n, C_F)
        self._end(LEN_ARM_JOINT_STATE, ID_ARM_JOINT_STATE, CRC_ARM_JOINT_STATE)
        o = self._begin(LEN_ARM_ESTIMATE)
        if o < 0:
            return
        tvmav.put(b, o + ARM_ESTIMATE_CYCLE, k, C_I)
        b[o + ARM_ESTIMATE_N] = n
        tvmav.putf(b, o + ARM_ESTIMATE_E, e, 0, n, C_F)
        tvmav.putf(b, o + ARM_ESTIMATE_D_HAT, d_hat, 0, n, C_F)
        tvmav.putf(b, o + ARM_ESTIMATE_KAPPA, kappa, 0, n, C_F)
        self._end(LEN_ARM_ESTIMATE, ID_ARM_ESTIMATE, CRC_ARM_ESTIMATE)
        o = self._begin(LEN_ARM_STATUS)
        if o < 0:
            return
        tvmav.put(b, o + ARM_STATUS_CYCLE, k, C_I)
        b[o + ARM_STATUS_STATE] = state
        b[o + ARM_STATUS_CONTROLLER] = controller
        tvmav.put(b, o + ARM_STATUS_REASON, reason, C_H)
        tvmav.put(b, o + ARM_STATUS_CORE_STATUS, status, C_I)
        tvmav.put(b, o + ARM_STATUS_PERIOD_MEAN_US, stats.mean, C_F)
        tvmav.put(b, o + ARM_STATUS_JITTER_US, stats.jitter, C_F)
        tvmav.put(b, o + ARM_STATUS_MAX_EXEC_US, stats.max_exec, C_F)
        tvmav.put(b, o + ARM_STATUS_OVERRUNS, stats.overruns, C_I)
        tvmav.put(b, o + ARM_STATUS_REJECTED_UNSIGNED, self.rejected_unsigned & 0xFFFF, C_H)
        tvmav.put(b, o + ARM_STATUS_REJECTED_SIGNATURE, self.rejected_signature & 0xFFFF, C_H)
        tvmav.put(b, o + ARM_STATUS_REJECTED_REPLAY, self.rejected_replay & 0xFFFF, C_H)
        tvmav.put(b, o + ARM_STATUS_BAD_MESSAGES, self.bad & 0xFFFF, C_H)
        for j in range(n):
            if fault_joints & (1 << j):
                b[o + ARM_STATUS_DRIVE_FAULTS + j] = faults & 0xFF
        self._end(LEN_ARM_STATUS, ID_ARM_STATUS, CRC_ARM_STATUS)
