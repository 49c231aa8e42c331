"""Hardware layer with no hardware, for the emulated Cortex-M7 (QEMU) and the benchmark:
every tick hands over the same feedback frames and setpoint (a signed MAVLink frame), and
commands at given cycles (made on the host: the bus definition's frames, pymavlink's); what
the firmware sends is kept in memory. Nothing here allocates after construction. The frames
are handed over as the records of one buffer, and the commands taken in one call, as the
Teensy's layer does with the C module's can_recv_all and send_all (what a driver costs per
frame is not here).

A replayed frame would be refused (its signature's timestamp is not newer), so the sim plays
the host's end too: every link frame is signed afresh with `key` before it is handed over
(tvmav.finish, its timestamp one more each time).
"""

import tvmav
from fw_drives import REC, put_record
from tvude_mav import ARM_STATUS_REASON, ARM_STATUS_STATE, ID_ARM_STATUS, crc_extra


class Hardware:
    def __init__(self, frames, setpoint, commands, cycles, key=None):
        self.frames = tuple((can_id, memoryview(data)) for can_id, data in frames)
        self.rx = bytearray(max(1, len(frames)) * REC)
        for i, (can_id, data) in enumerate(frames):
            put_record(memoryview(self.rx), i, can_id, data)
        self.n_frames = len(frames)
        self.setpoint = bytearray(setpoint)
        self.commands = {k: bytearray(v) for k, v in commands.items()}  # {cycle: frame}
        self.key = key
        self.timestamp = bytes(6)
        self.host = bytearray(tvmav.STATE_LEN)   # the host end's signing state
        if key is not None:
            tvmav.set_key(self.host, key, 0, b"\x01\x00\x00\x00\x00\x00")
        self.k = -1
        self.tick_us = 0
        self.peer = True
        self.bad_datagrams = 0
        self.sent = 0                      # CAN frames sent
        self.last_id = -1
        self.last_data = bytearray(64)
        self.states = bytearray(cycles)    # the telemetry's state byte, per cycle
        self.reasons = bytearray(cycles)   # and the low byte of its reason
        self.link_step = 0

    def wait_tick(self, drives):
        self.k += 1
        if self.k >= len(self.states):
            return -1
        self.tick_us += 1000
        self.link_step = 0
        drives.on_frames(self.rx, self.n_frames)
        return 0

    def learn_peer(self):
        pass

    def _signed(self, f, buf):
        """The frame f signed afresh, copied into buf: its length."""
        msgid = f[7] | (f[8] << 8) | (f[9] << 16)
        n = tvmav.finish(f, 0, f[1], msgid, crc_extra(msgid), f[4], f[5], f[6], self.host)
        buf[0:n] = f
        return n

    def link_recv(self, buf):
        s = self.link_step
        self.link_step = s + 1
        if s == 0:
            cmd = self.commands.get(self.k)
            if cmd is not None:
                return self._signed(cmd, buf)
            s = 1
            self.link_step = 2
        if s == 1:
            return self._signed(self.setpoint, buf)
        return 0

    def link_send(self, buf, n):
        """Keeps the state and the reason's low byte of the ARM_STATUS among the frames."""
        at = 0
        while at < n:
            size = tvmav.frame_len(buf, at, n)
            if size < 0:
                return
            if buf[at + 7] | (buf[at + 8] << 8) | (buf[at + 9] << 16) == ID_ARM_STATUS:
                plen = buf[at + 1]
                p = at + 10
                self.states[self.k] = buf[p + ARM_STATUS_STATE] if plen > ARM_STATUS_STATE \
                    else 0
                self.reasons[self.k] = buf[p + ARM_STATUS_REASON] \
                    if plen > ARM_STATUS_REASON else 0
            at += size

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

    def cycle_done(self):
        pass
