"""The C module `tvmav` (firmware/mavmod/modtvmav.c) in Python, for an interpreter built
without it (the portable step, the rig's stand-in firmware): the same functions, the same
results, but it allocates (floats, bytes, hashlib), so the loop then runs unlocked.
"""

import struct

try:
    from hashlib import sha256
except ImportError:   # CPython-only layouts
    from uhashlib import sha256

STATE_LEN = 120
OK_SIGNED = 0
OK_UNSIGNED = 1
BAD_CRC = 2
BAD_SIGNATURE = 3
REPLAY = 4
NO_KEY = 5
_HEADER = 10
_STREAMS = 8
_TS_MAX = (1 << 48) - (1 << 40)   # a signed timestamp from here on would wrap this end's own
_FMT = {66: "B", 98: "b", 72: "H", 104: "h", 73: "I", 105: "i", 81: "Q", 113: "q", 102: "f",
        100: "d"}


def _crc(data, extra):
    crc = 0xFFFF
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    tmp = (extra ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def _get48(b, at):
    v = 0
    for i in range(5, -1, -1):
        v = (v << 8) | b[at + i]
    return v


def _put48(b, at, v):
    for i in range(6):
        b[at + i] = (v >> (8 * i)) & 0xFF


def _sig(key, data):
    h = sha256(bytes(key))
    h.update(bytes(data))
    return h.digest()[:6]


def putf(buf, off, src, start, count, code):
    f = _FMT[code]
    size = struct.calcsize(f)
    for i in range(count):
        x = src[start + i]
        if f in "fd":
            struct.pack_into("<" + f, buf, off + i * size, x)
        else:
            struct.pack_into("<" + f, buf, off + i * size, int(x))


def getf(buf, off, dst, start, count, code):
    f = _FMT[code]
    size = struct.calcsize(f)
    for i in range(count):
        dst[start + i] = float(struct.unpack_from("<" + f, buf, off + i * size)[0])


def put(buf, off, value, code, mul=1):
    f = _FMT[code]
    v = value * mul
    if f in "fd":
        struct.pack_into("<" + f, buf, off, float(v))
    else:
        size = struct.calcsize(f)
        v = int(v) & ((1 << (8 * size)) - 1)
        for i in range(size):
            buf[off + i] = (v >> (8 * i)) & 0xFF


def get(buf, off, code):
    f = _FMT[code]
    v = struct.unpack_from("<" + f, buf, off)[0]
    if f in "fd":
        if v != v or v in (float("inf"), float("-inf")) or abs(v) > 0x3FFFFFFF:
            return -1
        return int(v + 0.5) if v >= 0 else int(v - 0.5)
    return v & 0x3FFFFFFF if v > 0x3FFFFFFF else v


def zero(buf, off, count):
    for i in range(count):
        buf[off + i] = 0


def copy(dst, doff, src, soff, count):
    data = bytes(src[soff:soff + count])
    for i in range(count):
        dst[doff + i] = data[i]


def find(names, buf, off):
    want = bytes(buf[off:off + 16])
    for i in range(len(names) // 16):
        if names[16 * i:16 * i + 16] == want:
            return i
    return -1


def within(x, i, lo, hi):
    v = x[i]
    return v == v and lo[i] <= v <= hi[i]


def outside(x, lo, hi):
    for j in range(len(x)):
        if not (lo[j] <= x[j] <= hi[j]):
            return j
    return -1


def set_key(st, key, link_id, ts):
    for i in range(STATE_LEN):
        st[i] = 0
    st[0:32] = key
    st[32] = link_id
    st[33] = 1
    st[34:40] = ts


def finish(buf, off, plen, msgid, extra, seq, sysid, compid, st):
    sign = st is not None and st[33]
    while plen > 1 and buf[off + _HEADER + plen - 1] == 0:
        plen -= 1
    head = bytes((0xFD, plen, 1 if sign else 0, 0, seq, sysid, compid, msgid & 0xFF,
                  (msgid >> 8) & 0xFF, (msgid >> 16) & 0xFF))
    buf[off:off + _HEADER] = head
    n = off + _HEADER + plen
    crc = _crc(bytes(buf[off + 1:n]), extra)
    buf[n] = crc & 0xFF
    buf[n + 1] = crc >> 8
    n += 2
    if sign:
        buf[n] = st[32]
        buf[n + 1:n + 7] = st[34:40]
        buf[n + 7:n + 13] = _sig(st[0:32], buf[off:n + 7])
        _put48(st, 34, _get48(st, 34) + 1)
        n += 13
    return n - off


def frame_len(buf, off, avail):
    if off + _HEADER > avail or buf[off] != 0xFD or buf[off + 2] & 0xFE:
        return -1
    n = _HEADER + buf[off + 1] + 2 + (13 if buf[off + 2] & 1 else 0)
    return n if off + n <= avail else -1


def accept(st, buf, off, extra):
    plen = buf[off + 1]
    end = off + _HEADER + plen
    crc = _crc(bytes(buf[off + 1:end]), extra)
    if buf[end] != crc & 0xFF or buf[end + 1] != crc >> 8:
        return BAD_CRC
    if not buf[off + 2] & 1:
        return OK_UNSIGNED
    if not st[33]:
        return NO_KEY
    sig = end + 2
    if _sig(st[0:32], buf[off:sig + 7]) != bytes(buf[sig + 7:sig + 13]):
        return BAD_SIGNATURE
    ts = _get48(buf, sig + 1)
    if ts >= _TS_MAX:
        return BAD_SIGNATURE
    sysid, compid, link = buf[off + 5], buf[off + 6], buf[sig]
    slot = oldest = -1
    for i in range(_STREAMS):
        e = 40 + 10 * i
        if st[e] and st[e + 1] == sysid and st[e + 2] == compid and st[e + 3] == link:
            slot = e
            break
        if oldest < 0 or not st[e] or (st[oldest] and _get48(st, e + 4) < _get48(st, oldest + 4)):
            oldest = e
    if slot >= 0 and ts <= _get48(st, slot + 4):
        return REPLAY
    if slot < 0:
        slot = oldest
        st[slot:slot + 4] = bytes((1, sysid, compid, link))
    _put48(st, slot + 4, ts)
    if ts > _get48(st, 34):
        _put48(st, 34, ts)
    return OK_SIGNED


def send_n(sock, buf, n):
    return sock.send(bytes(buf[:n]))
