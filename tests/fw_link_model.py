"""A reference of the firmware's host-link input rules (docs/link.md, "Signing"; MAVLink 2
framing and signing), written from the spec with pymavlink's CRC and hashlib's SHA-256 and
nothing of the firmware's: the oracle of the link fuzzers (tests/test_fuzz_firmware*.py).

`LinkModel.datagram(data)` says what the firmware must do with one host datagram: the
frames it accepts (their message id and fields) and the counters of what it refuses."""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field

from pymavlink.generator.mavcrc import x25crc
from tvude.codegen.mavlink import FIRMWARE_MESSAGES, FIRMWARE_SYSID
from tvude.host.wire import mavlink_dialect as mav

RX_LEN = 1024            # the firmware's datagram buffer: a longer datagram is dropped
TS_MAX = (1 << 48) - (1 << 40)   # a signed timestamp from here on: refused (would wrap)
STREAMS = 8              # the replay table: (sysid, compid, link_id) streams kept
SIGNED = 0x01            # MAVLINK_IFLAG_SIGNED, the only incompat flag
SIG_LEN = 13
STATE_CHANGING = ("ARM_SETPOINT", "COMMAND_LONG", "PARAM_SET")
UNSIGNED_OK = ("HEARTBEAT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ")


@functools.cache
def known() -> dict[int, tuple[str, int]]:
    """msgid → (name, CRC extra) of the messages the firmware knows (pymavlink's)."""
    m = mav.dialect()
    ids = {c.msgname: i for i, c in m.mavlink_map.items()}
    return {ids[name]: (name, m.mavlink_map[ids[name]].crc_extra) for name in FIRMWARE_MESSAGES}


def fields(msgid: int, payload: bytes) -> dict:
    """The message's fields from a payload (MAVLink 2: zero-extended to the full length)."""
    cls = mav.dialect().mavlink_map[msgid]
    size = cls.unpacker.size
    flat = list(cls.unpacker.unpack(bytes(payload[:size]).ljust(size, b"\0")))
    out = {}
    for name, count, kind in zip(cls.ordered_fieldnames, cls.array_lengths,
                                 [cls.fieldtypes[cls.fieldnames.index(f)]
                                  for f in cls.ordered_fieldnames], strict=True):
        if count and kind != "char":
            out[name], flat = flat[:count], flat[count:]
        else:
            out[name] = flat.pop(0)
    return out


def crc(frame: bytes, extra: int) -> int:
    c = x25crc(frame[1:10 + frame[1]])
    c.accumulate(bytes([extra]))
    return c.crc


def signature(key: bytes, frame_without_sig_bytes: bytes) -> bytes:
    return hashlib.sha256(key + frame_without_sig_bytes).digest()[:6]


@dataclass
class Accepted:
    name: str
    signed: bool
    sysid: int
    fields: dict


@dataclass
class LinkModel:
    key: bytes | None
    counts: dict = field(default_factory=lambda: dict(unsigned=0, signature=0, replay=0,
                                                      bad=0))
    streams: list = field(default_factory=lambda: [None] * STREAMS)  # [key, ts] or None
    rejected: int = 0      # rejections in the current cycle (the R_BAD_LINK event)
    n: int = 6             # the arm's joints (an ARM_SETPOINT's n must be this)

    def datagram(self, data: bytes) -> list[Accepted]:
        """One datagram: the frames accepted, in order (the counters updated)."""
        if not data:
            return []
        if len(data) > RX_LEN:
            self._refuse("bad")
            return []
        out = []
        at = 0
        while at < len(data):
            if len(data) - at < 10 or data[at] != 0xFD or data[at + 2] & ~SIGNED:
                self._refuse("bad")          # not a MAVLink 2 frame here: the rest dropped
                break
            size = 12 + data[at + 1] + (SIG_LEN if data[at + 2] & SIGNED else 0)
            if at + size > len(data):
                self._refuse("bad")          # cut short
                break
            frame = data[at:at + size]
            at += size
            got = self._frame(frame)
            if got is not None:
                out.append(got)
        return out

    def _refuse(self, counter: str) -> None:
        self.counts[counter] += 1
        self.rejected += 1

    def _frame(self, f: bytes) -> Accepted | None:
        plen = f[1]
        msgid = f[7] | f[8] << 8 | f[9] << 16
        if msgid not in known():
            return None                      # not the firmware's: skipped (no CRC to check)
        name, extra = known()[msgid]
        if f[10 + plen] | f[11 + plen] << 8 != crc(f, extra):
            return self._refuse("bad")
        signed = bool(f[2] & SIGNED)
        if signed:
            if self.key is None or signature(self.key, f[:-6]) != f[-6:]:
                return self._refuse("signature")
            stream = (f[5], f[6], f[12 + plen])
            ts = int.from_bytes(f[13 + plen:19 + plen], "little")
            if ts >= TS_MAX:
                return self._refuse("signature")
            slot = next((s for s in self.streams if s is not None and s[0] == stream), None)
            if slot is not None and ts <= slot[1]:
                return self._refuse("replay")
            if slot is None:                 # a new stream; the table full: the stalest goes
                free = [i for i, s in enumerate(self.streams) if s is None]
                i = free[0] if free else min(range(STREAMS), key=lambda i: self.streams[i][1])
                slot = self.streams[i] = [stream, ts]
            slot[1] = ts
        values = fields(msgid, f[10:10 + plen])
        if not signed and name in STATE_CHANGING:
            return self._refuse("unsigned")
        if name == "ARM_SETPOINT" and values["n"] != self.n:
            return self._refuse("bad")
        target = values.get("target_system", 0)
        if target not in (0, FIRMWARE_SYSID):
            return None                      # for another system
        if not signed and name not in UNSIGNED_OK:
            return None
        return Accepted(name, signed, f[5], values)
