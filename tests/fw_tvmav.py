"""The C module `tvmav` (firmware/mavmod/modtvmav.c) in Python: the tests' oracle of it, and
its stand-in under the plain MicroPython interpreter (no C modules), installed there as
`tvmav` by the tests (fw_fixtures.plain_app; the rig's stand-in firmware): the same functions,
the same results, but it allocates (floats, bytes, hashlib). The firmware never imports it:
every image has the C module. Compared with it in the unix firmware by
tests/test_firmware_frames.py and, frame for frame, by tests/test_firmware_mavlink.py.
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
NOT_FRAME = 6
UNSIGNED = 7
MISMATCH = 8
PRODUCT = 0x80
FIFO_OK = 0
FIFO_FULL = 1
FIFO_NONFINITE = 2
FIFO_EMPTY = -1
FIFO_OUTSIDE = -2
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


def getf(buf, off, dst, start, count, code, stride=None, times=1):
    f = _FMT[code]
    size = struct.calcsize(f)
    if stride is None:
        stride = count * size
    bad = 0
    for t in range(times):
        for i in range(count):
            v = float(struct.unpack_from("<" + f, buf, off + t * stride + i * size)[0])
            bad += v != v or v in (float("inf"), float("-inf"))
            dst[start + t * count + i] = v
    return bad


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


def push(fifo, ring, seqs, pay, layout):
    head, queued, slots = fifo[0], fifo[1], fifo[2]
    if queued >= slots:
        return FIFO_FULL
    i = (head + queued) % slots
    width = len(ring) // slots
    count, times = layout[1], layout[4]
    if getf(pay, layout[0], ring, i * width, count, layout[2], layout[3], times):
        return FIFO_NONFINITE
    seqs[i] = get(pay, layout[5], layout[6])
    fifo[1] = queued + 1
    return FIFO_OK


def pop(fifo, ring, seqs=None, dst=None, lo=None, hi=None):
    """As the C module's: pop(fifo, ring, seqs, dst, lo, hi), or pop(ctx, bounded) with
    ctx = (fifo, ring, seqs, dst, lo, hi)."""
    if seqs is None:
        ctx, bounded = fifo, ring
        if len(ctx) != 6:
            raise ValueError("pop context")
        fifo, ring, seqs, dst, lo, hi = ctx
        if not bounded:
            lo = None
    if fifo[1] <= 0:
        return FIFO_EMPTY
    i = fifo[0]
    at = i * (len(ring) // fifo[2])
    if lo is not None:
        for j in range(len(lo)):
            if not (lo[j] <= ring[at + j] <= hi[j]):
                return FIFO_OUTSIDE
    for j in range(len(dst)):
        dst[j] = ring[at + j]
    fifo[0] = (i + 1) % fifo[2]
    fifo[1] -= 1
    return seqs[i]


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



def frame(buf, off, seq, st, layout, *values):
    plen = layout[4]
    for i in range(plen):
        buf[off + _HEADER + i] = 0
    v = 0
    for r in range(7, len(layout), 3):
        at, code, count = off + _HEADER + layout[r], layout[r + 1], layout[r + 2]
        if count & PRODUCT:
            put(buf, at, values[v], code, values[v + 1])
            v += 2
            continue
        x = values[v]
        v += 1
        if count == 1:
            put(buf, at, x, code)
        elif isinstance(x, (bytes, bytearray)):
            data = bytes(x[:count])
            buf[at:at + len(data)] = data
        else:
            putf(buf, at, x, 0, min(len(x), count), code)
    if v != len(values):
        raise TypeError("values do not match the layout")
    msgid = layout[0] | (layout[1] << 8) | (layout[2] << 16)
    return finish(buf, off, plen, msgid, layout[3], seq, layout[5], layout[6], st)

def frame_len(buf, off, avail):
    if off + _HEADER > avail or buf[off] != 0xFD or buf[off + 2] & 0xFE:
        return -1
    n = _HEADER + buf[off + 1] + 2 + (13 if buf[off + 2] & 1 else 0)
    return n if off + n <= avail else -1


def take(st, buf, off, avail, pay, table):
    size = frame_len(buf, off, avail) if avail <= len(buf) else -1
    if size < 0:
        return (max(avail - off, 0) << 8) | (NOT_FRAME << 4)
    msgid = buf[off + 7] | (buf[off + 8] << 8) | (buf[off + 9] << 16)
    for r in range(2, len(table) - 8, 9):
        if table[r] | (table[r + 1] << 8) | (table[r + 2] << 16) == msgid:
            break
    else:
        return (size << 8) | table[0]
    verdict = accept(st, buf, off, table[r + 3])
    if verdict != OK_SIGNED and verdict != OK_UNSIGNED:
        return (size << 8) | (verdict << 4)
    plen = min(buf[off + 1], len(pay))
    pay[0:plen] = bytes(buf[off + _HEADER:off + _HEADER + plen])
    for i in range(plen, len(pay)):
        pay[i] = 0
    if table[r + 5] and verdict != OK_SIGNED:
        return (size << 8) | (UNSIGNED << 4)
    target = table[r + 6]
    if target != 0xFF and target < len(pay) and pay[target] not in (0, table[1]):
        return (size << 8) | table[0]
    check = table[r + 7]
    if check != 0xFF and (check >= len(pay) or pay[check] != table[r + 8]):
        return (size << 8) | (MISMATCH << 4)
    return (size << 8) | (table[r + 4] & 0x0F)


def seek(buf, off, avail, msgid):
    while True:
        size = frame_len(buf, off, avail) if avail <= len(buf) else -1
        if size < 0:
            return -1
        if buf[off + 7] | (buf[off + 8] << 8) | (buf[off + 9] << 16) == msgid:
            return off
        off += size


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


def _recv(src, rx):
    if callable(src):
        return src(rx) or 0
    while True:
        try:
            data = src.recv(len(rx))
        except OSError:
            return 0
        if data:
            rx[0:len(data)] = data
            return len(data)


def drain(src, ctx):
    """As the C module's: the link read until a frame needs the application (its kind)."""
    st, rx, ls, pay, reads, fifo, ring, seqs, layout, kinds = ctx
    k_none, k_setpoint, k_heartbeat, k_bad, k_other, k_nonfinite = kinds
    while True:
        at = ls[1]
        if at < 0 or at >= ls[0]:
            got = _recv(src, rx)
            ls[0] = 0
            ls[1] = at = 0
            if got <= 0:
                return k_none
            if got > len(rx) - 1:
                ls[5] += 1
                return k_bad
            ls[0] = got
        r = take(st, rx, at, ls[0], pay, reads)
        ls[1] = at + (r >> 8)
        kind = r & 0xFF
        if kind == k_setpoint:
            p = push(fifo, ring, seqs, pay, layout)
            if p == FIFO_FULL:
                ls[5] += 1
                return k_bad
            if p == FIFO_NONFINITE:
                return k_nonfinite
            continue
        if kind < 16:
            if kind == k_other or (kind == k_heartbeat and not rx[at + 2] & 1):
                continue
            ls[6] = rx[at + 5]
            ls[7] = rx[at + 6]
            return kind
        verdict = kind >> 4
        if verdict == REPLAY:
            ls[4] += 1
        elif verdict == UNSIGNED:
            ls[2] += 1
        elif verdict == BAD_SIGNATURE or verdict == NO_KEY:
            ls[3] += 1
        else:
            ls[5] += 1
        return k_bad
