"""The C module's frame calls inside the real unix firmware (its C module and frozen
application): every received frame of a cycle sorted and unpacked in one call (fx_route,
through fw_drives.Drives.on_frames), the Teensy layer's receive and send of every frame in
one call each (can_recv_all, send_all), tvude.Stats and tvmav.pop against their Python twins
(the tests' oracles: tests/fw_stats_twin.py, tests/fw_tvmav.py, on the path). machine.CAN
does not run here; a Python class with its recv/send signature stands in for it. The frames
are the DBC's, encoded and decoded by cantools on the host."""

from __future__ import annotations

import struct
import subprocess

import fw_frames
import pytest
from fw_fixtures import TESTS, firmware, skip_unless

N = 6


@pytest.fixture(scope="module")
def micropython():
    skip_unless("unix")
    return str(firmware("unix") / "micropython")


def _run(micropython: str, script: str) -> dict[str, str]:
    """The script's lines "KEY VALUE" as {KEY: VALUE}; the twins importable beside the frozen
    application (after it on the path)."""
    script = f"import sys\nsys.path.append({str(TESTS)!r})\n" + script
    out = subprocess.run([micropython, "-c", script], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    return dict(line.split(" ", 1) for line in out.stdout.splitlines() if " " in line)


def _doubles(hex_text: str) -> list[float]:
    data = bytes.fromhex(hex_text)
    return list(struct.unpack(f"<{len(data) // 8}d", data))


DRIVES = """
import fw_drives, tvude_bus as bus
from array import array
class Hw:
    def can_send(self, b, i, d):
        pass
q = array('d', [0.0] * {n})
qd = array('d', [0.0] * {n})
d = fw_drives.Drives(Hw(), {n}, q, qd)
"""


def test_one_call_sorts_and_unpacks_every_frame_as_cantools_decodes_them(micropython):
    fb, status = fw_frames.ids("fb"), fw_frames.ids("status")
    db = fw_frames.bus()[1]
    qs = [0.1, -0.3, 0.25, 1.5, -2.0, 0.7]
    frames = [(fb[j], fw_frames.fb_frame(j, qs[j], 0.1 * j - 0.2)) for j in range(N)]
    # joint 4's feedback twice (the last counts), joint 2 reports a fault in its feedback,
    # joint 1 two status frames (the first with a fault bit, the second clear: both count),
    # a foreign id, a feedback id with a wrong length, and a STOP
    frames.insert(2, (fb[4], fw_frames.fb_frame(4, 9.0, 9.0)))
    frames[3] = (fb[2], fw_frames.fb_frame(2, qs[2], 0.0, faults=0x04))
    st = db.get_message_by_name("STATUS_J2")
    frames += [(status[1], st.encode({"Current": 1.0, "Temperature": 30.0, "Faults": 0x02,
                                      "State": 0})),
               (0x555, b"\1" * 8), (fb[0], b"\0" * 5),
               (status[1], st.encode({"Current": 2.5, "Temperature": 31.0, "Faults": 0,
                                      "State": 0})),
               (fw_frames.bus()[0].stop_id, b"")]
    script = DRIVES.format(n=N) + f"""
frames = {frames!r}
buf = bytearray(len(frames) * fw_drives.REC)
for i, (can_id, data) in enumerate(frames):
    fw_drives.put_record(memoryview(buf), i, can_id, data)
d.on_frames(buf, len(frames))
print('Q', bytes(q).hex())
print('QD', bytes(qd).hex())
print('FRESH', d.fresh(), 'STOP', d.stop, 'FAULTS', d.faults, d.fault_joints)
print('COUNTS', d.unknown, d.malformed, d.events_unknown, d.events_malformed)
print('CURRENT', repr(d.current[1]), 'TEMPERATURE', repr(d.temperature[1]))
"""
    out = _run(micropython, script)
    by_id = {}
    for can_id, data in frames:           # the last frame of each id is the one that counts
        if can_id in fb and len(data) == 8:
            by_id[can_id] = db.get_message_by_frame_id(can_id).decode(data)
    want = [by_id[fb[j]] for j in range(N)]
    assert _doubles(out["Q"]) == [w["Position"] for w in want]
    assert _doubles(out["QD"]) == [w["Velocity"] for w in want]
    assert out["FRESH"] == "True STOP True FAULTS 6 6"     # bits 0x04 | 0x02, joints 2 and 1
    assert out["COUNTS"] == "1 1 1 1"
    assert out["CURRENT"] == "2.5 TEMPERATURE 31.0"


def test_the_teensy_layers_calls_receive_and_send_every_frame_in_one(micropython):
    fb = fw_frames.ids("fb")
    a, b = fw_frames.fb_frame(0, 0.5, 0.0), fw_frames.fb_frame(3, -0.5, 1.0)
    script = DRIVES.format(n=N) + f"""
import tvude
EXT = 4
class Can:   # machine.CAN's recv(list) and send(id, data) -> index or None (queue full)
    def __init__(self, frames, room):
        self.frames = list(frames)
        self.room = room
        self.sent = []
    def recv(self, rx):
        if not self.frames:
            return None
        rx[0], data, rx[2] = self.frames.pop(0)
        rx[1] = memoryview(data)
        return rx
    def send(self, can_id, data):
        if len(self.sent) == self.room:
            return None
        self.sent.append((can_id, bytes(data)))
        return len(self.sent) - 1
cans = (Can([({fb[0]}, {a!r}, 0), (0x123, b'x', EXT)], 9), Can([({fb[3]}, {b!r}, 0)], 1))
rx = [0, memoryview(bytearray(8)), 0, 0]
count = tvude.can_recv_all(tuple(c.recv for c in cans), rx, d.rx, 0, fw_drives.REC, EXT)
print('COUNT', count)
d.on_frames(d.rx, count)
print('Q', bytes(q).hex(), 'UNKNOWN', d.unknown)
views = (b'ab', b'cd', b'ef')
failed = tvude.send_all(tuple(c.send for c in cans), (0, 1, 1), (7, 8, 9), views)
print('SENT', cans[0].sent, cans[1].sent, 'FAILED', failed)
"""
    out = _run(micropython, script)
    db = fw_frames.bus()[1]
    assert out["COUNT"] == "3"
    want = (db.get_message_by_frame_id(fb[0]).decode(a)["Position"],
            db.get_message_by_frame_id(fb[3]).decode(b)["Position"])
    q, _, unknown = out["Q"].split()
    assert (_doubles(q)[0], _doubles(q)[3], unknown) == (*want, "1")
    assert out["SENT"] == "[(7, b'ab')] [(8, b'cd')] FAILED 1"


def test_c_statistics_match_their_python_twin(micropython):
    script = """
import fw_stats, fw_stats_twin
c = fw_stats.Stats(1000)                            # the application's: tvude.Stats
p = fw_stats_twin.PyStats(1000, fw_stats.WINDOW)
print('WINDOW', fw_stats.WINDOW, fw_stats_twin.WINDOW, type(c).__name__)
t = 5
for k in range(700):
    t = (t + 1000 + (k % 7) * 3 - (300 if k % 97 == 0 else 0)) & 0x3FFFFFFF
    missed = 1 if k % 113 == 5 else 0
    c.tick(t, missed)
    p.tick(t, missed)
    c.done(k % 41)
    p.done(k % 41)
    if (c.mean, c.jitter, c.max_exec, c.overruns) != (p.mean, p.jitter, p.max_exec, p.overruns):
        print('DIFF', k)
print('LAST', c.mean, c.jitter, c.max_exec, c.overruns, c.nominal)
"""
    out = _run(micropython, script)
    assert "DIFF" not in out
    assert out["WINDOW"] == "256 256 Stats"      # the twin's own (the plain runs') the same
    mean, jitter, max_exec, overruns, nominal = map(int, out["LAST"].split())
    assert nominal == 1000 and max_exec == 40 and overruns == 7 and jitter >= 300
    assert 990 < mean < 1020


def test_statistics_time_the_cycle_from_tick_to_done_themselves(micropython):
    """done() without an argument: the time since tick(), read from ticks_us by Stats itself
    (the C type and its Python twin alike): a cycle that busy-waits 3 ms takes ≥ 3 ms, and
    one right after its tick far less."""
    script = """
import fw_stats, fw_stats_twin, time
for name, s in (('C', fw_stats.Stats(1000)), ('PY', fw_stats_twin.PyStats(1000))):
    s.tick(1000, 0)
    t = time.ticks_us()
    while time.ticks_diff(time.ticks_us(), t) < 3000:
        pass
    s.done()
    slow = s.max_exec
    s.tick(2000, 0)
    s.done()
    print(name, slow, s.max_exec, time.ticks_diff(time.ticks_us(), t))
"""
    out = _run(micropython, script)
    for name in ("C", "PY"):
        slow, kept, waited = map(int, out[name].split())
        assert 3000 <= slow <= waited and kept == slow, out


def test_pop_from_a_bound_context_is_pop_with_six_arguments(micropython):
    """tvmav.pop(ctx, bounded), ctx = (fifo, ring, seqs, dst, lo, hi), as the loop calls it,
    against pop(fifo, ring, seqs, dst, lo or None, hi); the C module and its Python twin."""
    script = """
import tvmav, fw_tvmav
from array import array
lo = array('d', [-1.0, -1.0]); hi = array('d', [1.0, 1.0])
def fifo_of(rows):
    ring = array('d', [x for r in rows for x in r]); seqs = array('i', range(10, 10 + len(rows)))
    return array('i', [0, len(rows), len(rows)]), ring, seqs
rows = [(0.5, 0.25, 7.0, 8.0), (0.5, 1.5, 7.0, 8.0), (-0.5, 0.0, 1.0, 2.0)]
for name, m in (('C', tvmav), ('PY', fw_tvmav)):
    got = []
    for bounded in (True, False, True, True):
        a = fifo_of(rows); b = fifo_of(rows)
        dst_a = array('d', [0.0] * 4); dst_b = array('d', [0.0] * 4)
        ctx = (a[0], a[1], a[2], dst_a, lo, hi)
        for _ in range(4):
            ra = m.pop(ctx, bounded)
            rb = m.pop(b[0], b[1], b[2], dst_b, lo if bounded else None, hi)
            got.append((ra, rb, list(dst_a) == list(dst_b), list(a[0]) == list(b[0])))
            if ra == m.FIFO_OUTSIDE:
                m.pop(ctx, False); m.pop(b[0], b[1], b[2], dst_b, None, None)
    print(name, ' '.join('%d,%d,%d,%d' % g for g in got))
"""
    out = _run(micropython, script)
    for name in ("C", "PY"):
        got = [tuple(int(x) for x in g.split(",")) for g in out[name].split()]
        assert all(ra == rb and same_dst and same_fifo for ra, rb, same_dst, same_fifo in got)
        firsts = [g[0] for g in got[0:4]]
        assert firsts == [10, -2, 12, -1], out     # the second row outside the bounds
        assert [g[0] for g in got[4:8]] == [10, 11, 12, -1], out   # unbounded: all taken
    assert out["C"] == out["PY"]
