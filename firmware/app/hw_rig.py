"""Hardware layer for the software-in-the-loop rig (RIG_CONTRACT §2, §5): CAN frames as UDP
datagrams through the rig's hub on loopback, its SYNC datagram as the tick, DONE after the
commands; the host link on its own UDP port.

    micropython -m main --rig 127.0.0.1:PORT_BUS --link PORT [--key-file FILE]

The link's signing key: FILE (64 hex characters, docs/link.md); without it the firmware signs
nothing and refuses every message that must be signed. Its first signing timestamp is the
clock's (MAVLink's 10 us units since 2015-01-01).
Datagrams are read with tvude.recv_once into preallocated buffers, one datagram at a time
(without the C module, with recv: it allocates, as the portable step does anyway).
The host link's peer (where telemetry goes) is the sender of the first link datagram: learnt
once, outside the locked loop (learn_peer), and then the socket is connected to it.
"""

import socket

from micropython import const
from tvude_bus import N_BUSES

try:
    from tvude import recv_once
except ImportError:     # an interpreter without the C module (the portable step): allocates
    def recv_once(sock, buf):
        try:
            data = sock.recv(len(buf))
        except OSError:
            return None
        buf[0:len(data)] = data
        return len(data)

try:
    from tvmav import send_n
except ImportError:
    def send_n(sock, buf, n):
        return sock.send(memoryview(buf)[:n])

MAVLINK_EPOCH = const(1420070400)   # 2015-01-01 in unix seconds

HEADER = const(14)
MAX_DATA = const(64)
VERSION = const(1)
F_EXT = const(0x01)
F_FD = const(0x02)
F_RTR = const(0x04)
F_CONTROL = const(0x10)
C_SYNC = const(1)
C_DONE = const(2)
C_HELLO = const(3)
C_BYE = const(4)
MASK30 = const(0x3FFFFFFF)


def _addr(host, port):
    return socket.getaddrinfo(host, port)[0][-1]


def parse_argv(argv):
    """(hub host, hub port, link port, key file or None) from `--rig HOST:PORT --link PORT
    [--key-file FILE]`."""
    rig = link = key = None
    i = 0
    while i < len(argv):
        if argv[i] == "--rig" and i + 1 < len(argv):
            rig = argv[i + 1]
            i += 1
        elif argv[i] == "--link" and i + 1 < len(argv):
            link = int(argv[i + 1])
            i += 1
        elif argv[i] == "--key-file" and i + 1 < len(argv):
            key = argv[i + 1]
            i += 1
        i += 1
    if rig is None or link is None:
        raise SystemExit("usage: micropython -m main --rig HOST:PORT --link PORT "
                         "[--key-file FILE]")
    host, port = rig.rsplit(":", 1)
    return host, int(port), link, key


def read_key(path):
    """The 32-byte key of a key file (64 hex characters, a trailing newline allowed)."""
    import binascii

    with open(path) as f:
        text = f.read().strip()
    if len(text) != 64:
        raise SystemExit("tvude-fw: key file " + path + ": expected 64 hex characters")
    return binascii.unhexlify(text)


def clock_timestamp():
    """Now as a MAVLink signing timestamp, 6 bytes little-endian."""
    import time

    t = int((time.time() - MAVLINK_EPOCH) * 100000)
    return bytes((t >> (8 * i)) & 0xFF for i in range(6))


class Hardware:
    def __init__(self, hub_host, hub_port, link_port, period_us, key_file=None):
        self.period_us = period_us
        self.key = read_key(key_file) if key_file else None
        self.timestamp = clock_timestamp()
        self.bus = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.bus.bind(_addr("127.0.0.1", 0))
        self.bus.connect(_addr(hub_host, hub_port))
        self.link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.link.bind(_addr("127.0.0.1", link_port))
        self.link.setblocking(False)
        self.peer = None
        self.pending = 0
        # one byte more than the largest frame, so that an over-long datagram shows
        self.rx = bytearray(HEADER + MAX_DATA + 1)
        rxv = memoryview(self.rx)
        self.rx_data = tuple(rxv[HEADER:HEADER + n] for n in range(MAX_DATA + 1))
        self.tx = bytearray(HEADER + MAX_DATA)
        self.txv = memoryview(self.tx)
        self.tx_frames = tuple(self.txv[0:HEADER + n] for n in range(MAX_DATA + 1))
        self.tx[0] = 0x54  # 'T'
        self.tx[1] = 0x43  # 'C'
        self.tx[2] = VERSION
        self.k = 0
        self.k_last = -1
        self.tick_us = 0
        self.bad_datagrams = 0
        self.done_frame = self.tx_frames[0]
        self._control(C_HELLO)

    def _header(self, flags, bus, dlc, can_id):
        t = self.tx
        t[3] = flags
        t[4] = bus
        t[5] = dlc
        t[6] = can_id & 0xFF
        t[7] = (can_id >> 8) & 0xFF
        t[8] = (can_id >> 16) & 0xFF
        t[9] = (can_id >> 24) & 0xFF
        k = self.k
        t[10] = k & 0xFF
        t[11] = (k >> 8) & 0xFF
        t[12] = (k >> 16) & 0xFF
        t[13] = (k >> 24) & 0xFF

    def _control(self, code):
        self._header(F_CONTROL, 0, 0, code)
        self.bus.send(self.tx_frames[0])

    def wait_tick(self, drives):
        """Dispatch the frames that arrive until SYNC; returns the ticks missed before it
        (0 normally), or -1 when the rig says BYE."""
        rx = self.rx
        while True:
            got = recv_once(self.bus, rx)
            if got is None or got < HEADER or got > HEADER + MAX_DATA or rx[0] != 0x54 \
                    or rx[1] != 0x43 or rx[2] != VERSION or rx[5] != got - HEADER:
                self.bad_datagrams += 1
                drives.events_malformed += 1
                continue
            flags = rx[3]
            can_id = rx[6] | (rx[7] << 8) | (rx[8] << 16) | ((rx[9] & 0x3F) << 24)
            if flags & F_CONTROL:
                if can_id == C_SYNC:
                    k = rx[10] | (rx[11] << 8) | (rx[12] << 16) | ((rx[13] & 0x3F) << 24)
                    missed = 0
                    if self.k_last >= 0:
                        step = (k - self.k_last) & MASK30
                        missed = step - 1 if step > 0 else 0
                        self.tick_us = (self.tick_us + step * self.period_us) & MASK30
                    self.k_last = k
                    self.k = k
                    drives.flush()
                    return missed
                if can_id == C_BYE:
                    drives.flush()
                    return -1
                continue                     # HELLO etc. are not for us
            if flags & (F_EXT | F_RTR) or rx[4] >= N_BUSES:
                drives.put(-1, self.rx_data[got - HEADER])   # not a frame of this arm
            else:
                drives.put(can_id, self.rx_data[got - HEADER])

    def learn_peer(self):
        """Until the host has spoken: take its first datagram's address (allocates; called
        outside the locked loop) and connect the link socket to it."""
        if self.peer is not None:
            return
        try:
            data, addr = self.link.recvfrom(2048)   # longer than the link buffer: it shows
        except OSError:
            return
        self.peer = addr
        self.link.connect(addr)
        self.pending_data = data
        self.pending = len(data)

    def link_recv(self, buf):
        """One host-link datagram into buf: its length, or 0 if none is waiting."""
        if self.pending:
            n = self.pending
            self.pending = 0
            if n <= len(buf):   # a longer one is not copied: its length alone marks it bad
                buf[0:n] = self.pending_data
            return n
        if self.peer is None:
            return 0
        got = recv_once(self.link, buf)
        while got == 0:     # an empty datagram: skipped (0 would end the cycle's link drain)
            got = recv_once(self.link, buf)
        return got if got else 0

    def link_send(self, buf, n):
        """buf[0:n] as one datagram to the host."""
        if self.peer is not None:
            send_n(self.link, buf, n)

    def can_send(self, bus, can_id, data):
        n = len(data)
        self._header(F_FD if n > 8 else 0, bus, n, can_id)
        self.txv[HEADER:HEADER + n] = data
        self.bus.send(self.tx_frames[n])

    def can_send_all(self, bus_of, ids, datas):
        for j in range(len(ids)):
            self.can_send(bus_of[j], ids[j], datas[j])

    def cycle_done(self):
        self._control(C_DONE)
