"""Hardware layer with no hardware, for the emulated Cortex-M7 (QEMU) and the benchmark:
every tick hands over the same feedback frames and setpoint datagram (given as bytes, made
on the host from the bus definition), and commands at given cycles; what the firmware sends
is kept in memory. Nothing here allocates after construction. The frames are handed over as
the records of one buffer, and the commands taken in one call, as the Teensy's layer does
with the C module's can_recv_all and send_all (what a driver costs per frame is not here).
"""

from fw_drives import REC, put_record


class Hardware:
    def __init__(self, frames, setpoint, commands, cycles):
        self.frames = tuple((can_id, memoryview(data)) for can_id, data in frames)
        self.rx = bytearray(max(1, len(frames)) * REC)
        for i, (can_id, data) in enumerate(frames):
            put_record(memoryview(self.rx), i, can_id, data)
        self.n_frames = len(frames)
        self.setpoint = setpoint
        self.commands = commands           # {cycle: command datagram}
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

    def link_recv(self, buf):
        s = self.link_step
        self.link_step = s + 1
        if s == 0:
            cmd = self.commands.get(self.k)
            if cmd is not None:
                buf[0:len(cmd)] = cmd
                return len(cmd)
            s = 1
            self.link_step = 2
        if s == 1:
            buf[0:len(self.setpoint)] = self.setpoint
            return len(self.setpoint)
        return 0

    def link_send(self, buf):
        self.states[self.k] = buf[8]
        self.reasons[self.k] = buf[10]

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
