"""Hardware layer for the software-in-the-loop rig (docs/bus.md, "The rig"): CAN frames as UDP
datagrams through the rig's hub on loopback, its SYNC datagram as the tick, DONE after the
commands; the host link on its own UDP port. The datagrams' layout and codes are
codegen/rig_protocol.py's (generated here as tvude_rig).

    micropython -m main --rig 127.0.0.1:PORT_BUS --link PORT [--key-file FILE]

The link's signing key: FILE (64 hex characters, docs/link.md); without it the firmware signs
nothing and refuses every message that must be signed. Its first signing timestamp is the
clock's (MAVLink's 10 us units since 2015-01-01).
Datagrams are read with tvude.recv_once into preallocated buffers, one datagram at a time
(without the C module, with recv: it allocates, as the portable step does anyway).
The host link serves up to PEERS clients at once (a host, a ground station, a script): each
one's first datagram, on the listening socket, gives its address (learn_peer, outside the
locked loop: that allocates, once a client); it gets a socket of its own on the same port,
connected to it, so that the kernel delivers its datagrams there and every datagram out is a
plain send (nothing allocated in the loop). Every datagram out goes to every client heard
within PEER_TTL_MS: telemetry and HEARTBEATs, and the answers to what one asked (which the
others see too, as MAVLink's broadcast PARAM_VALUEs). What a client may do is the link's
business (fw_link: state-changing messages signed only), not the socket's.
"""

import select
import socket

from micropython import const
from tvmav import send_n
from tvude_bus import N_BUSES
from tvude_rig import (
    AT_BUS,
    AT_CYCLE,
    AT_FLAGS,
    AT_ID,
    AT_LENGTH,
    AT_MAGIC,
    AT_VERSION,
    BYE,
    DONE,
    FLAG_CONTROL,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    HEADER_LEN,
    HELLO,
    MAGIC,
    MAX_DATA,
    SYNC,
    VERSION,
)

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


MAVLINK_EPOCH = const(1420070400)   # 2015-01-01 in unix seconds

# the datagrams: codegen/rig_protocol.py (tvude_rig); ids and cycles are read into 30 bits
# (small ints: nothing allocated; a CAN id has 29)
MAGIC_0 = MAGIC[0]
MAGIC_1 = MAGIC[1]
MASK30 = const(0x3FFFFFFF)
PEERS = const(4)              # clients served at once
PEER_TTL_MS = const(3000)     # a client not heard this long gets nothing more (a ground
                              # station's HEARTBEAT comes every 1 s)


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
        self.link_addr = _addr("127.0.0.1", link_port)
        self.link = self._link_socket()          # the listening one: new clients
        self.poller = select.poll()
        self.poller.register(self.link, select.POLLIN)
        for _ in self.poller.ipoll(0):           # its result tuple made now, not in the loop
            pass
        self.peer = None                          # the first client's address
        self.peer_addrs = [None] * PEERS
        self.peer_socks = [None] * PEERS
        self.peer_heard = [0] * PEERS             # the tick (k) a datagram came from it
        self.peer_ttl = (PEER_TTL_MS * 1000) // period_us
        self.peers_refused = 0                    # new clients while the table was full
        self.rx_peer = 0
        self.pending = []                         # (datagram, client) read by learn_peer
        self.pending_at = 0
        # one byte more than the largest frame, so that an over-long datagram shows
        self.rx = bytearray(HEADER_LEN + MAX_DATA + 1)
        rxv = memoryview(self.rx)
        self.rx_data = tuple(rxv[HEADER_LEN:HEADER_LEN + n] for n in range(MAX_DATA + 1))
        self.tx = bytearray(HEADER_LEN + MAX_DATA)
        self.txv = memoryview(self.tx)
        self.tx_frames = tuple(self.txv[0:HEADER_LEN + n] for n in range(MAX_DATA + 1))
        self.tx[AT_MAGIC] = MAGIC_0
        self.tx[AT_MAGIC + 1] = MAGIC_1
        self.tx[AT_VERSION] = VERSION
        self.k = 0
        self.k_last = -1
        self.tick_us = 0
        self.bad_datagrams = 0
        self.done_frame = self.tx_frames[0]
        self._control(HELLO)

    def _header(self, flags, bus, dlc, can_id):
        t = self.tx
        t[AT_FLAGS] = flags
        t[AT_BUS] = bus
        t[AT_LENGTH] = dlc
        t[AT_ID] = can_id & 0xFF
        t[AT_ID + 1] = (can_id >> 8) & 0xFF
        t[AT_ID + 2] = (can_id >> 16) & 0xFF
        t[AT_ID + 3] = (can_id >> 24) & 0xFF
        k = self.k
        t[AT_CYCLE] = k & 0xFF
        t[AT_CYCLE + 1] = (k >> 8) & 0xFF
        t[AT_CYCLE + 2] = (k >> 16) & 0xFF
        t[AT_CYCLE + 3] = (k >> 24) & 0xFF

    def _control(self, code):
        self._header(FLAG_CONTROL, 0, 0, code)
        self.bus.send(self.tx_frames[0])

    def wait_tick(self, drives):
        """Dispatch the frames that arrive until SYNC; returns the ticks missed before it
        (0 normally), or -1 when the rig says BYE."""
        rx = self.rx
        while True:
            got = recv_once(self.bus, rx)
            if got is None or got < HEADER_LEN or got > HEADER_LEN + MAX_DATA \
                    or rx[AT_MAGIC] != MAGIC_0 or rx[AT_MAGIC + 1] != MAGIC_1 \
                    or rx[AT_VERSION] != VERSION or rx[AT_LENGTH] != got - HEADER_LEN:
                self.bad_datagrams += 1
                drives.events_malformed += 1
                continue
            flags = rx[AT_FLAGS]
            can_id = rx[AT_ID] | (rx[AT_ID + 1] << 8) | (rx[AT_ID + 2] << 16) \
                | ((rx[AT_ID + 3] & 0x3F) << 24)
            if flags & FLAG_CONTROL:
                if can_id == SYNC:
                    k = rx[AT_CYCLE] | (rx[AT_CYCLE + 1] << 8) | (rx[AT_CYCLE + 2] << 16) \
                        | ((rx[AT_CYCLE + 3] & 0x3F) << 24)
                    missed = 0
                    if self.k_last >= 0:
                        step = (k - self.k_last) & MASK30
                        missed = step - 1 if step > 0 else 0
                        self.tick_us = (self.tick_us + step * self.period_us) & MASK30
                    self.k_last = k
                    self.k = k
                    drives.flush()
                    return missed
                if can_id == BYE:
                    drives.flush()
                    return -1
                continue                     # HELLO etc. are not for us
            if flags & (FLAG_EXTENDED | FLAG_REMOTE) or rx[AT_BUS] >= N_BUSES:
                drives.put(-1, self.rx_data[got - HEADER_LEN])   # not a frame of this arm
            else:
                drives.put(can_id, self.rx_data[got - HEADER_LEN])

    def _link_socket(self):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # one port, many sockets
        sock.bind(self.link_addr)
        sock.setblocking(False)
        return sock

    def _fresh(self, i):
        return self.peer_socks[i] is not None and \
            ((self.k - self.peer_heard[i]) & MASK30) < self.peer_ttl

    def learn_peer(self):
        """Datagrams on the listening socket: a new client's first (and what it sent before
        its own socket was connected), kept for link_recv. Called every cycle outside the
        locked loop; allocates only when a client is new (and then everything waiting is
        read at once, so that nothing later does)."""
        if self.pending_at < len(self.pending):
            return
        for _ in self.poller.ipoll(0):
            break
        else:
            return
        got = []
        while True:
            try:
                data, addr = self.link.recvfrom(2048)   # longer than the link buffer: it shows
            except OSError:
                break
            i = self._peer_slot(addr)
            if i < 0:
                self.peers_refused += 1
            else:
                got.append((data, i))
        self.pending = got
        self.pending_at = 0

    def _peer_slot(self, addr):
        free = -1
        for i in range(PEERS):
            if self.peer_addrs[i] == addr:
                return i
            if free < 0 and not self._fresh(i):
                free = i
        if free < 0:
            return -1
        if self.peer_socks[free] is not None:
            self.peer_socks[free].close()
        sock = self._link_socket()
        sock.connect(addr)
        self.peer_socks[free] = sock
        self.peer_addrs[free] = addr
        self.peer_heard[free] = self.k
        if self.peer is None:
            self.peer = addr
        return free

    def link_recv(self, buf):
        """One host-link datagram into buf (from any client, one after the other): its
        length, or 0 when none is waiting (then the next call starts again at the first)."""
        if self.pending_at < len(self.pending):
            data, i = self.pending[self.pending_at]
            self.pending_at += 1
            self.peer_heard[i] = self.k
            n = len(data)
            if n == 0:          # an empty datagram is skipped (0 would end the drain)
                return self.link_recv(buf)
            if n <= len(buf):   # a longer one is not copied: its length alone marks it bad
                buf[0:n] = data
            return n
        socks = self.peer_socks
        while self.rx_peer < PEERS:
            i = self.rx_peer
            sock = socks[i]
            if sock is not None:
                got = 0
                while got == 0:      # an empty datagram is skipped (0 would end the drain)
                    try:
                        got = recv_once(sock, buf)
                    except OSError:  # its port closed (an ICMP error): nothing from it
                        got = None
                if got:
                    self.peer_heard[i] = self.k
                    return got
            self.rx_peer = i + 1
        self.rx_peer = 0
        return 0

    def link_send(self, buf, n):
        """buf[0:n] as one datagram to every client heard within PEER_TTL_MS."""
        socks = self.peer_socks
        for i in range(PEERS):
            if self._fresh(i):
                send_n(socks[i], buf, n)    # an error (its port closed) is returned, not raised

    def can_send(self, bus, can_id, data):
        n = len(data)
        self._header(FLAG_FD if n > 8 else 0, bus, n, can_id)
        self.txv[HEADER_LEN:HEADER_LEN + n] = data
        self.bus.send(self.tx_frames[n])

    def can_send_all(self, bus_of, ids, datas):
        for j in range(len(ids)):
            self.can_send(bus_of[j], ids[j], datas[j])

    def cycle_done(self):
        self._control(DONE)
