"""Hardware layer with no hardware, for the emulated Cortex-M7 (QEMU) and the benchmark:
every tick hands over the same feedback frames and a setpoint (a signed MAVLink frame), and
commands at given cycles (made on the host: the bus definition's frames, pymavlink's); what
the firmware sends is kept in memory. Nothing here allocates after construction. The frames
are handed over as the records of one buffer, and the commands taken in one call, as the
Teensy's layer does with the C module's can_recv_all and send_all (what a driver costs per
frame is not here).

The host's end of the link is played at construction, not in the cycle: a replayed frame would
be refused (its signature's timestamp must be newer), so every link frame of the run is signed
here with `key` (tvmav.finish, timestamps one more each), in the order it will be handed over:
the commands whole, the setpoints as the 12 bytes that differ between them (timestamp and
signature; the frames are otherwise the same). `cycles` ticks get a setpoint each, and `spare`
more are signed for whoever reads past the last tick (the benchmark's drain alone); after the
last the host falls silent (link_recv returns 0, and the firmware holds). Handing a setpoint
over is then what a driver does, one copy: the frame's fixed part is written into the
firmware's buffer once (again after a command took its place) and each tick only its tail (the
firmware never writes into its receive buffer; if it did, the signature check would refuse
the frame).
"""

import tvmav
from fw_drives import REC, put_record
from micropython import const
from tvude_mav import ARM_STATUS_REASON, ARM_STATUS_STATE, ID_ARM_STATUS, crc_extra

TAIL = 12            # a signed frame's timestamp (6) and signature (6)
DUE_NONE = const(0)  # link_step: nothing more this tick,
DUE_SETPOINT = const(1)  # the tick's setpoint,
DUE_COMMAND = const(2)  # a command first, then the setpoint
FRAME_MAX = 280


class Hardware:
    learn_peer = None    # no per-cycle hooks (fw_app skips them)
    cycle_done = None

    def __init__(self, frames, setpoint, commands, cycles, key=None, spare=0):
        self.frames = tuple((can_id, memoryview(data)) for can_id, data in frames)
        self.rx = bytearray(max(1, len(frames)) * REC)
        for i, (can_id, data) in enumerate(frames):
            put_record(memoryview(self.rx), i, can_id, data)
        self.n_frames = len(frames)
        self.key = key
        self.timestamp = bytes(6)
        self.host = None                   # the host end's signing state
        if key is not None:
            self.host = bytearray(tvmav.STATE_LEN)
            tvmav.set_key(self.host, key, 0, b"\x01\x00\x00\x00\x00\x00")
        self.setpoint = bytearray(FRAME_MAX)
        self.setpoint[0:len(setpoint)] = setpoint
        self.sp_len = self._sign(self.setpoint)
        count = cycles + spare
        self.tails = bytearray(TAIL * count) if key is not None else None
        self.commands = {}                 # {cycle: signed frame}
        for i in range(count):             # the host's frames in the order they are sent
            cmd = commands.get(i) if i < cycles else None
            if cmd is not None:
                f = bytearray(FRAME_MAX)
                f[0:len(cmd)] = cmd
                self.commands[i] = memoryview(f)[0:self._sign(f)]
            if key is not None:
                self._sign(self.setpoint)
                at = self.sp_len - TAIL
                self.tails[TAIL * i:TAIL * (i + 1)] = self.setpoint[at:self.sp_len]
        self.sp_count = count
        self.sp_next = 0                   # the next setpoint handed over
        self.primed = None                 # the buffer holding the setpoint's fixed part
        self.k = -1
        self.tick_us = 0
        self.peer = True
        self.bad_datagrams = 0
        self.sent = 0                      # CAN frames sent
        self.last_id = -1
        self.last_data = bytearray(64)
        self.states = bytearray(cycles)    # the telemetry's state byte, per cycle
        self.reasons = bytearray(cycles)   # and the low byte of its reason
        self.cycles = cycles
        self.tail_at = self.sp_len - TAIL
        self.link_step = DUE_NONE          # what link_recv hands over next in this tick

    def _sign(self, f):
        """The frame in f signed by the host (unsigned without a key), in place: its length."""
        msgid = f[7] | (f[8] << 8) | (f[9] << 16)
        return tvmav.finish(f, 0, f[1], msgid, crc_extra(msgid), f[4], f[5], f[6], self.host)

    def setpoints_left(self):
        return self.sp_count - self.sp_next

    def wait_tick(self, drives):
        k = self.k + 1
        self.k = k
        if k >= self.cycles:
            return -1
        self.tick_us += 1000
        self.link_step = DUE_COMMAND if k in self.commands else DUE_SETPOINT
        drives.on_frames(self.rx, self.n_frames)
        return 0

    def link_recv(self, buf):
        s = self.link_step
        if s == DUE_SETPOINT:
            self.link_step = DUE_NONE
            i = self.sp_next
            if i >= self.sp_count:
                return 0
            self.sp_next = i + 1
            if self.primed is not buf:
                tvmav.copy(buf, 0, self.setpoint, 0, self.sp_len)
                self.primed = buf
            if self.tails is not None:
                tvmav.copy(buf, self.tail_at, self.tails, TAIL * i, TAIL)
            return self.sp_len
        if s == DUE_COMMAND:
            self.link_step = DUE_SETPOINT
            cmd = self.commands[self.k]
            n = len(cmd)
            tvmav.copy(buf, 0, cmd, 0, n)
            self.primed = None
            return n
        return 0

    def link_send(self, buf, n):
        """Keeps the state and the reason's low byte of the ARM_STATUS among the frames."""
        at = tvmav.seek(buf, 0, n, ID_ARM_STATUS)
        if at >= 0:
            plen = buf[at + 1]
            p = at + 10
            self.states[self.k] = buf[p + ARM_STATUS_STATE] if plen > ARM_STATUS_STATE else 0
            self.reasons[self.k] = buf[p + ARM_STATUS_REASON] if plen > ARM_STATUS_REASON \
                else 0

    def can_send(self, bus, can_id, data):
        self.sent += 1
        self.last_id = can_id
        self.last_data[0:len(data)] = data

    def can_send_all(self, bus_of, ids, datas):
        """One frame a joint (tuples: bus, id, data), as can_send for each."""
        self.sent += len(ids)
        self.last_id = ids[-1]
        data = datas[-1]
        self.last_data[0:len(data)] = data
