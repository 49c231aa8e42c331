"""python-can interface plugin for the rig's bus (entry point group ``can.interface``, name
``tvude``): standard tools attach to a running rig.

    python -m can.logger -i tvude -c 127.0.0.1:PORT
    bus = can.Bus(interface="tvude", channel="127.0.0.1:PORT", bus=0)

It registers with the rig's hub (HELLO), then receives every frame on every bus of the rig
(the message's ``channel`` is the bus index), and registers again after a second without
frames (a rig restarted on the same port); ``bus=`` keeps one bus only and is where sent
frames go (default 0; a message with an integer ``channel`` goes to that bus). Control
datagrams (SYNC, DONE) are not CAN frames and are not shown.
"""

from __future__ import annotations

import select
import socket
import time
from typing import Any

import can
from tvude.codegen.rig_protocol import (
    BYE,
    CLIENT_HELLO,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    HELLO,
    control,
    pack_datagram,
    parse_address,
    unpack_datagram,
)

HELLO_AGAIN = 1.0  # s without a frame before the plugin registers again


class TvudeBus(can.BusABC):
    def __init__(self, channel: Any = "127.0.0.1:43120", bus: int | None = None,
                 can_filters=None, **kwargs: Any) -> None:
        if not isinstance(channel, str):
            raise can.CanInitializationError("tvude: channel must be 'HOST:PORT' of a rig")
        try:
            self._hub = parse_address(channel)
        except ValueError as exc:
            raise can.CanInitializationError(str(exc)) from None
        self._bus = bus
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self.channel_info = f"tvude rig at {channel}" + (f", bus {bus}" if bus is not None
                                                         else "")
        self.malformed = 0
        super().__init__(channel, can_filters=can_filters, **kwargs)
        self._sock.sendto(control(HELLO, 0, CLIENT_HELLO), self._hub)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        wait = HELLO_AGAIN if timeout is None else min(timeout, HELLO_AGAIN)
        ready, _, _ = select.select([self._sock], [], [], wait)
        if not ready:
            # a quiet bus: the rig may not have started yet, or restarted (the next run of an
            # experiment, on the same port): register again
            self._sock.sendto(control(HELLO, 0, CLIENT_HELLO), self._hub)
            return None, False
        raw, _ = self._sock.recvfrom(2048)
        d = unpack_datagram(raw)
        if d is None:
            self.malformed += 1
            return None, False
        if d.control or (self._bus is not None and d.bus != self._bus):
            return None, False
        return can.Message(timestamp=time.time(), arbitration_id=d.can_id,
                           is_extended_id=bool(d.flags & FLAG_EXTENDED),
                           is_remote_frame=bool(d.flags & FLAG_REMOTE),
                           is_fd=bool(d.flags & FLAG_FD), channel=d.bus, data=d.data,
                           dlc=len(d.data)), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        bus = msg.channel if isinstance(msg.channel, int) else (self._bus or 0)
        flags = (FLAG_EXTENDED if msg.is_extended_id else 0) | (FLAG_FD if msg.is_fd else 0) | (
            FLAG_REMOTE if msg.is_remote_frame else 0)
        self._sock.sendto(pack_datagram(bus, msg.arbitration_id, bytes(msg.data), 0, flags),
                          self._hub)

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        try:
            self._sock.sendto(control(BYE, 0), self._hub)
        except OSError:
            pass  # the rig is gone already
        self._sock.close()
