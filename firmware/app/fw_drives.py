"""Drive I/O over CAN through the generated codec (tvude_bus) and a hardware layer.

The hardware layer hands over the frames of a cycle as records of one buffer (put_record;
REC bytes each), and on_frames sorts them all in one C call (tvude.fx_route): a feedback
frame is copied into its joint's record of fb_all, a status frame into status_all, and STOP,
unknown and malformed frames are counted. take() then unpacks every joint's feedback in one
codec call (unpack_fb_all) into the loop's q and qd, and send_torques packs every command in
one (pack_cmd_all) and hands them to the hardware layer in one call (can_send_all). The
per-frame bytecode (dispatch, copy, send) was half of the cycle. on_frame is the same sorting
for one frame, in Python (without the C module).
"""

from array import array

import tvude_bus as bus
from micropython import const

try:
    from tvude import fx_route
except ImportError:     # the portable step's interpreter: on_frame, frame by frame
    fx_route = None
if not hasattr(bus, "FB_FIELDS"):   # a codec without the router's field table
    fx_route = None

KIND_FB = const(0x000)     # | joint
KIND_STATUS = const(0x100)  # | joint
KIND_STOP = const(0x200)
# a received frame's record: the id (uint32 LE; NOT_OURS for an extended, RTR or foreign
# frame), the data length, the data from REC_DATA_AT (longer frames are cut: none is ours)
REC_DATA_AT = const(8)
REC_DATA = max(8, bus.FB_LEN, bus.STATUS_LEN, bus.STOP_LEN)
REC = REC_DATA_AT + REC_DATA
RX_FRAMES = const(64)    # records of the receive buffer; a fuller cycle is sorted in parts
# fx_route's out (the array `routed`, RT_* its places): the joints whose feedback came this
# cycle (kept across calls), and per call the status joints (bit mask), STOP, unknown,
# malformed, the feedback's fault bits and the joints that reported them
RT_SEEN = const(0)
RT_STATUS = const(1)
RT_STOP = const(2)
RT_UNKNOWN = const(3)
RT_MALFORMED = const(4)
RT_FAULTS = const(5)
RT_FAULT_JOINTS = const(6)


def put_record(buf, i, can_id, data):
    """Frame `i` of a receive buffer (a memoryview: its slice store allocates nothing);
    can_id < 0 for a frame that is not this arm's."""
    at = i * REC
    if can_id < 0:
        buf[at] = buf[at + 1] = buf[at + 2] = buf[at + 3] = 0xFF
    else:
        buf[at] = can_id & 0xFF
        buf[at + 1] = (can_id >> 8) & 0xFF
        buf[at + 2] = (can_id >> 16) & 0xFF
        buf[at + 3] = (can_id >> 24) & 0xFF
    n = len(data)
    buf[at + 4] = n if n < 255 else 255
    if n <= REC_DATA:    # a longer frame is none of ours: its length alone says so
        buf[at + REC_DATA_AT:at + REC_DATA_AT + n] = data


def _pack_cmd_value(buf, j, tau, seq):
    # the contract's pack_cmd takes a float: reading tau[j] makes one (heap) on these ports
    bus.pack_cmd(buf, j, tau[j], seq)


class Drives:
    def __init__(self, hw, n, q, qd):
        if bus.N_JOINTS != n:
            raise ValueError(f"tvude_bus has {bus.N_JOINTS} joints, the core {n}")
        self.hw = hw
        self.n = n
        self.q = q
        self.qd = qd
        self.current = array("d", [0.0] * n)
        self.temperature = array("d", [0.0] * n)
        self.kind = {bus.STOP_ID: KIND_STOP}
        for j in range(n):
            self.kind[bus.FB_ID[j]] = KIND_FB | j
            self.kind[bus.STATUS_ID[j]] = KIND_STATUS | j
        self.all_joints = (1 << n) - 1
        self.cmd = bytearray(bus.CMD_LEN)
        self.cmd_all = bytearray(n * bus.CMD_LEN)       # record j: joint j's command
        mv = memoryview(self.cmd_all)
        self.cmd_of = tuple(mv[j * bus.CMD_LEN:(j + 1) * bus.CMD_LEN] for j in range(n))
        self.fb_all = bytearray(n * bus.FB_LEN)         # record j: joint j's last feedback
        mv = memoryview(self.fb_all)
        self.fb_of = tuple(mv[j * bus.FB_LEN:(j + 1) * bus.FB_LEN] for j in range(n))
        self.status_all = bytearray(n * bus.STATUS_LEN)
        mv = memoryview(self.status_all)
        self.status_of = tuple(mv[j * bus.STATUS_LEN:(j + 1) * bus.STATUS_LEN]
                               for j in range(n))
        self.route_ids = array("i", list(bus.FB_ID) + list(bus.STATUS_ID) + [bus.STOP_ID])
        # routed[RT_SEEN]: the joints whose feedback arrived this cycle (bit mask)
        self.routed = array("i", [0] * 7)
        if fx_route is not None:
            self.route = (REC, self.route_ids, self.fb_all, self.status_all, self.routed,
                          bus.FB_FIELDS, (q, qd), bus.FB_FAULTS_AT)
        self.rx = bytearray(RX_FRAMES * REC)   # the frames a hardware layer collects
        self.rx_mv = memoryview(self.rx)
        self.rx_count = 0
        self.bus_of = tuple(bus.BUS_OF_JOINT)
        self.cmd_id = tuple(bus.CMD_ID)
        self.enable = bytearray(bus.ENABLE_LEN)
        self.send_all = getattr(hw, "can_send_all", None)   # bound once: one load a cycle
        # an allocation-free pack from the torque array when the codec has one
        self.pack_cmd = getattr(bus, "pack_cmd_from", _pack_cmd_value)
        self.pending = 0     # joints whose feedback on_frame copied and take() is to unpack
        self.faults = 0      # fault bits reported since the last RESET (OR over drives)
        self.fault_joints = 0
        self.stop = False
        self.unknown = 0     # frames that are not this arm's, counted and ignored
        self.malformed = 0   # this arm's ids with the wrong length
        self.events_unknown = 0
        self.events_malformed = 0

    def allocation_free(self):
        """True if the codec's per-cycle calls allocate nothing (tried once, heap locked);
        the loop locks the heap only then. A codec that allocates still works, unlocked."""
        import micropython

        n = self.n
        fb = bytearray(bus.FB_LEN)
        status = bytearray(bus.STATUS_LEN)
        q = array("d", [0.0] * n)
        qd = array("d", [0.0] * n)
        cur = array("d", [0.0] * n)
        tmp = array("d", [0.0] * n)
        fb_all = bytearray(n * bus.FB_LEN)
        cmd_all = bytearray(n * bus.CMD_LEN)
        micropython.heap_lock()
        try:
            bus.unpack_fb(fb, 0, q, qd)
            bus.unpack_status(status, 0, cur, tmp)
            self.pack_cmd(self.cmd, 0, q, 0)
            bus.unpack_fb_all(fb_all, self.all_joints, q, qd)
            bus.pack_cmd_all(cmd_all, q, 0)
            self.on_frames(self.rx, 0)
            ok = True
        except MemoryError:
            ok = False
        micropython.heap_unlock()
        return ok

    def on_frame(self, can_id, data):
        """One received frame (data: a memoryview of its bytes)."""
        k = self.kind.get(can_id, -1)
        if k < 0:
            self.unknown += 1
            self.events_unknown += 1
            return
        if k == KIND_STOP:
            self.stop = True
            return
        j = k & 0xFF
        if k < KIND_STATUS:
            if len(data) != bus.FB_LEN:
                self.malformed += 1
                self.events_malformed += 1
                return
            self.fb_of[j][:] = data          # unpacked by take(), with the others
            self.routed[RT_SEEN] |= 1 << j
            self.pending |= 1 << j
            return
        if len(data) != bus.STATUS_LEN:
            self.malformed += 1
            self.events_malformed += 1
            return
        f = bus.unpack_status(data, j, self.current, self.temperature)
        if f:
            self.faults |= f
            self.fault_joints |= 1 << j

    def on_frames(self, frames, count):
        """The `count` frames recorded in `frames` (put_record), in order: as on_frame for
        each."""
        if fx_route is None:
            mv = memoryview(frames)
            for i in range(count):
                at = i * REC
                can_id = frames[at] | frames[at + 1] << 8 | frames[at + 2] << 16 \
                    | (frames[at + 3] & 0x3F) << 24
                if frames[at + 3] & 0xC0:
                    can_id = -1
                n = frames[at + 4]
                self.on_frame(can_id, mv[at + REC_DATA_AT:at + REC_DATA_AT
                                         + (n if n < REC_DATA else REC_DATA)])
            return
        # feedback is unpacked into q and qd here (take() has nothing left); -1: nothing else
        i = fx_route(frames, 0, count, self.route)
        while i >= 0:
            self._routed_rest(self.routed)
            i = fx_route(frames, i, count, self.route) if i < count else -1

    def _routed_rest(self, out):
        if out[RT_FAULTS]:
            self.faults |= out[RT_FAULTS]
            self.fault_joints |= out[RT_FAULT_JOINTS]
        if out[RT_STOP]:
            self.stop = True
        if out[RT_UNKNOWN]:
            self.unknown += out[RT_UNKNOWN]
            self.events_unknown += out[RT_UNKNOWN]
        if out[RT_MALFORMED]:
            self.malformed += out[RT_MALFORMED]
            self.events_malformed += out[RT_MALFORMED]
        joints = out[RT_STATUS]
        if joints:
            for j in range(self.n):
                if joints & (1 << j):
                    f = bus.unpack_status(self.status_of[j], j, self.current, self.temperature)
                    if f:
                        self.faults |= f
                        self.fault_joints |= 1 << j

    def put(self, can_id, data):
        """One received frame into the receive buffer (sorted by flush(), or now if full)."""
        if self.rx_count == RX_FRAMES:
            self.flush()
        put_record(self.rx_mv, self.rx_count, can_id, data)
        self.rx_count += 1

    def flush(self):
        """Sort the frames put() since the last flush."""
        if self.rx_count:
            self.on_frames(self.rx, self.rx_count)
            self.rx_count = 0

    def take(self):
        """After the tick: every feedback frame of this cycle into q and qd, its fault bits
        (on_frames has done it already when the C module routes the frames)."""
        if self.pending:
            f = bus.unpack_fb_all(self.fb_all, self.pending, self.q, self.qd)
            self.pending = 0
            if f:
                self.faults |= f & 0xFF
                self.fault_joints |= f >> 8

    def fresh(self):
        """True if every joint's feedback arrived this cycle."""
        return self.routed[RT_SEEN] == self.all_joints

    def seen(self):
        """The joints whose feedback arrived this cycle (bit mask)."""
        return self.routed[RT_SEEN]

    def new_cycle(self):
        self.routed[RT_SEEN] = 0
        self.events_unknown = 0
        self.events_malformed = 0

    def send_torques(self, tau, seq):
        bus.pack_cmd_all(self.cmd_all, tau, seq)
        self.send_all(self.bus_of, self.cmd_id, self.cmd_of)

    def send_enable(self, on):
        hw = self.hw
        buf = self.enable
        for j in range(self.n):
            bus.pack_enable(buf, j, on)
            hw.can_send(bus.BUS_OF_JOINT[j], bus.ENABLE_ID[j], buf)

    def clear_faults(self):
        self.faults = 0
        self.fault_joints = 0
        self.stop = False
