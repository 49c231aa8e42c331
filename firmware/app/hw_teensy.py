"""Hardware layer for the Teensy 4.1 (mimxrt port): the drives on FlexCAN (machine.CAN), the
tick from machine.Timer, the host link over Ethernet (lwIP UDP).

Pins (ports/mimxrt/boards/TEENSY41/mpconfigboard.h): CAN1 TX pin 22 / RX pin 23, CAN2 TX pin 1
/ RX pin 0, CAN3 TX pin 31 / RX pin 30, each to a 3.3 V CAN transceiver. Bus b of the codec
(tvude_bus.BUS_OF_JOINT) is CAN(b + 1). machine.CAN here is classic CAN (8 data bytes).

The tick: a periodic machine.Timer (a soft timer on the 1 ms SysTick, so the period is a whole
number of ms: 1 kHz, 500 Hz, ...) with a hard callback that only counts; the loop waits for
the count to change, so the cycle itself runs in thread context (sockets are not allowed in an
interrupt) and a late cycle shows as missed ticks (overruns).
"""

import socket
from array import array
from time import ticks_us

import machine
from fw_drives import REC, RX_FRAMES
from machine import CAN
from micropython import const
from tvmav import send_n
from tvude import can_recv_all, recv_once, send_all
from tvude_bus import N_BUSES

BITRATE = const(1_000_000)
LINK_PORT = const(14560)
TELEMETRY_PORT = const(14561)


KEY_FILE = "mavlink.key"   # on the board's filesystem (docs/link.md)


def _key():
    """The link's signing key from KEY_FILE (64 hex characters), or None: then the firmware
    refuses every message that must be signed."""
    import binascii

    try:
        with open(KEY_FILE) as f:
            text = f.read().strip()
        return binascii.unhexlify(text) if len(text) == 64 else None
    except (OSError, ValueError):
        return None


class Hardware:
    learn_peer = None    # no per-cycle hooks (fw_app skips them)
    cycle_done = None

    def __init__(self, period_us, host="192.168.1.10", address="192.168.1.20",
                 netmask="255.255.255.0", gateway="192.168.1.1"):
        self.cans = tuple(CAN(b + 1, BITRATE) for b in range(N_BUSES))
        for can in self.cans:
            can.set_filters(None)
        self.rx = [0, memoryview(bytearray(8)), 0, 0]
        # bound methods made once: the C module calls them for every frame of a cycle
        self.recvs = tuple(can.recv for can in self.cans)
        self.sends = tuple(can.send for can in self.cans)
        self.flag_skip = CAN.FLAG_EXT_ID | CAN.FLAG_RTR
        self.tx_drops = 0
        self.bad_datagrams = 0
        import network

        lan = network.LAN()
        lan.active(True)
        lan.ipconfig(addr4=(address, netmask), gw4=gateway)
        self.link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.link.bind(socket.getaddrinfo("0.0.0.0", LINK_PORT)[0][-1])
        self.link.setblocking(False)
        self.link.connect(socket.getaddrinfo(host, TELEMETRY_PORT)[0][-1])
        self.peer = host
        self.link_source = self.link   # read by the C drain itself (tvmav.drain)
        self.key = _key()
        self.timestamp = bytes(6)   # no clock: the first accepted host message sets it
        self.ticks = array("i", [0])
        self.seen = 0
        self.k = 0                        # the tick's number, missed ticks included
        self.tick_us = 0
        ticks = self.ticks

        def on_tick(_timer):
            ticks[0] += 1

        self.timer = machine.Timer(-1, mode=machine.Timer.PERIODIC,
                                   period=period_us // 1000, callback=on_tick, hard=True)

    def wait_tick(self, drives):
        t = self.ticks
        while t[0] == self.seen:
            pass
        now = t[0]
        missed = now - self.seen - 1
        self.seen = now
        self.k = now & 0x3FFFFFFF
        self.tick_us = ticks_us()
        count = RX_FRAMES
        while count == RX_FRAMES:          # every frame waiting, in buffers of RX_FRAMES
            count = can_recv_all(self.recvs, self.rx, drives.rx, 0, REC, self.flag_skip)
            drives.on_frames(drives.rx, count)
        return missed

    def link_recv(self, buf):
        got = recv_once(self.link, buf)
        while got == 0:     # an empty datagram: skipped (0 would end the cycle's link drain)
            got = recv_once(self.link, buf)
        return got if got else 0

    def link_send(self, buf, n):
        send_n(self.link, buf, n)      # a full lwIP queue: the datagram is dropped

    def can_send(self, bus, can_id, data):
        if self.cans[bus].send(can_id, data) is None:
            self.tx_drops += 1

    def can_send_all(self, bus_of, ids, datas):
        self.tx_drops += send_all(self.sends, bus_of, ids, datas)
