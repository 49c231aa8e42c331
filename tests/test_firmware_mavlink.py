"""The firmware's MAVLink codec (fw_link on the generated tvude_mav.py, framed and signed by
the C module tvmav) against pymavlink (mavgen's module of the same dialect): the frames the
firmware sends are byte-identical to pymavlink's for the same message, sequence number, key,
link id and timestamp; pymavlink's frames are read back by the firmware, and unsigned,
forged and replayed ones are refused and counted, frame by frame (tests/fw_link_reader.py, the
reference) and through the loop's drain (tvmav.drain: setpoints queued in the FIFO on the
way). In the real unix firmware build, and with the C module's Python twin (tests/fw_tvmav.py)
in its place under the plain interpreter."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

from fw_fixtures import firmware, plain_app, plain_micropython, robot_and_params, skip_unless
from tvude.host.wire import mavlink_dialect as mav
from tvude.host.wire.link import setpoint_on_wire

READER = Path(__file__).with_name("fw_link_reader.py")   # the frame-by-frame reference

KEY = bytes(range(100, 132))
TS = 123_456_789_012          # the firmware's first signing timestamp (10 µs units)
N = 6

FIRMWARE_SIDE = """
import fw_link
from fw_link_reader import next_frame, setpoint_seq
import tvude_mav as M
from array import array
class HW:
    def __init__(s, frames): s.sent = []; s.frames = list(frames)
    def link_send(s, buf, n): s.sent.append(bytes(buf[:n]))
    def link_recv(s, buf):
        if not s.frames: return 0
        f = s.frames.pop(0); buf[0:len(f)] = f; return len(f)
class Stats:
    mean = 1000; jitter = 3; max_exec = 211; overruns = 2
hw = HW(INCOMING)
link = fw_link.Link(6, hw, KEY, TS6)
for j in range(6):
    link.q[j] = 0.1 * j - 0.2; link.qd[j] = -0.01 * j; link.tau[j] = 1.5 + j
e = array('d', [1e-4 * j for j in range(6)]); d = array('d', [0.3 - 0.1 * j for j in range(6)])
kappa = array('d', [2.0 + j for j in range(6)])
link.heartbeat(3, 128, 4)
link.ack(400, 0)
link.param_value(b'KAPPA_1' + bytes(9) + b'KAPPA_MAX_1' + bytes(5), array('d', [1.25, 3.5]), 1, 2)
link.statustext(4, b'PARAM_SET refused: out of range')
link.telemetry(4321, 1000, 77, 5, 3, 1, 0x1001, 0x10, Stats, 0x44, 0b10, e, d, kappa)
link.flush(hw)
print('SENT', hw.sent[0].hex())
kinds = []
sp = array('d', [0.0] * 18)
while True:
    k = next_frame(link, hw)
    if k == fw_link.NONE: break
    kinds.append(k)
    if k == fw_link.SETPOINT:
        for part, at in enumerate((M.ARM_SETPOINT_Q_DES, M.ARM_SETPOINT_QD_DES,
                                   M.ARM_SETPOINT_QDD_DES)):
            fw_link.tvmav.getf(link.pay, at, sp, 6 * part, 6, M.ARM_SETPOINT_Q_DES_T)
        print('SETPOINT', setpoint_seq(link), bytes(sp).hex())
    if k == fw_link.COMMAND:
        print('COMMAND', link.command(), link.command_arg())
print('KINDS', ' '.join(str(k) for k in kinds))
print('COUNTS', link.rejected_unsigned, link.rejected_signature, link.rejected_replay, link.bad)
# the same datagrams through the loop's drain (tvmav.drain: the setpoints queued on the way)
hw = HW(INCOMING)
link = fw_link.Link(6, hw, KEY, TS6)
fifo = array('i', [0, 0, 4]); ring = array('d', [0.0] * 72); seqs = array('i', [0] * 4)
link.queue_into(fifo, ring, seqs, bytes((M.ARM_SETPOINT_Q_DES, 6, M.ARM_SETPOINT_Q_DES_T,
                                         M.ARM_SETPOINT_QD_DES - M.ARM_SETPOINT_Q_DES, 3,
                                         M.ARM_SETPOINT_SEQ, 73)))
kinds = []
while True:
    k = link.drain(hw.link_recv)
    if k == fw_link.NONE: break
    kinds.append(k)
    if k == fw_link.COMMAND:
        print('DCOMMAND', link.command(), link.command_arg(), link.sysid, link.compid)
print('DKINDS', ' '.join(str(k) for k in kinds))
print('DQUEUED', fifo[1], seqs[0], bytes(ring[0:18]).hex())
print('DCOUNTS', link.rejected_unsigned, link.rejected_signature, link.rejected_replay, link.bad)
"""


def _pack(enc, msg) -> bytes:
    raw = bytes(msg.pack(enc))
    enc.seq = (enc.seq + 1) % 256
    return raw


def expected_sent() -> bytes:
    """What pymavlink sends for the same messages, system 1 / component 1."""
    m = mav.dialect()
    enc = mav.encoder(KEY, sysid=1, compid=1, timestamp=TS)
    e = [1e-4 * j for j in range(6)] + [0.0] * 3
    d = [0.3 - 0.1 * j for j in range(6)] + [0.0] * 3
    kappa = [2.0 + j for j in range(6)] + [0.0] * 3
    q = [0.1 * j - 0.2 for j in range(6)] + [0.0] * 3
    qd = [-0.01 * j for j in range(6)] + [0.0] * 3
    tau = [1.5 + j for j in range(6)] + [0.0] * 3
    msgs = [m.MAVLink_heartbeat_message(m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_GENERIC, 128, 3, 4,
                                        3),
            m.MAVLink_command_ack_message(400, 0, 0, 0, 0, 0),
            m.MAVLink_param_value_message(b"KAPPA_MAX_1", 3.5, m.MAV_PARAM_TYPE_REAL32, 2, 1),
            m.MAVLink_statustext_message(4, b"PARAM_SET refused: out of range"),
            m.MAVLink_arm_joint_state_message(4321 * 1000, 4321, N, 77, 5, q, qd, tau),
            m.MAVLink_arm_estimate_message(4321, N, e, d, kappa),
            m.MAVLink_arm_status_message(4321, 3, 1, 0x1001, 0x10, 1000, 3, 211, 2, 0, 0, 0, 0,
                                         [0, 0x44] + [0] * 7)]
    return b"".join(_pack(enc, x) for x in msgs)


def incoming() -> tuple[list[bytes], list[float]]:
    """Host frames, and the setpoint's values as the firmware must hold them (float32 on the
    wire, `setpoint_on_wire`): a signed setpoint and command, that command again, an unsigned
    command, a forged one, the setpoint replayed, an unsigned HEARTBEAT (a watcher's: OTHER, not the
    host's, not refused); then a signed setpoint of 5 joints
    (the firmware has 6), a signed command for another system, and a datagram that is not
    MAVLink 2."""
    m = mav.dialect()
    host = mav.encoder(KEY, timestamp=TS + 1000)
    q = [0.5 - 0.1 * j for j in range(N)]
    values = q + [0.01 * j for j in range(N)] + [-0.2 * j for j in range(N)]
    pad = [0.0] * (9 - N)
    sp = _pack(host, m.MAVLink_arm_setpoint_message(5000, 5, N, q + pad, values[N:2 * N] + pad,
                                                    values[2 * N:] + pad))
    cmd = m.MAVLink_command_long_message(1, 1, 53750, 0, 2.0, 0, 0, 0, 0, 0, 0)
    five = m.MAVLink_arm_setpoint_message(5001, 6, N - 1, q[:-1] + pad + [0.0], [0.0] * 9,
                                          [0.0] * 9)
    elsewhere = m.MAVLink_command_long_message(7, 1, 53750, 0, 2.0, 0, 0, 0, 0, 0, 0)
    # packed in the order sent: the host's signing timestamps ascend
    signed_cmd = _pack(host, cmd)
    # the command again at once (its very timestamp: not newer, a replay), then unsigned, ...
    frames = [sp, signed_cmd, signed_cmd, _pack(mav.encoder(None), cmd),
              _pack(mav.encoder(bytes(32)), cmd), sp,
              _pack(mav.encoder(None), m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
              _pack(host, five), _pack(host, elsewhere), b"\xfe\x09\x00garbage"]
    return frames, setpoint_on_wire(values).tolist()


def _script(frames) -> str:
    ts6 = TS.to_bytes(6, "little")
    return f"INCOMING = {frames!r}\nKEY = {KEY!r}\nTS6 = {ts6!r}\n" + FIRMWARE_SIDE


def _check(out: str, values) -> None:
    lines = dict(line.split(" ", 1) for line in out.splitlines() if " " in line)
    assert bytes.fromhex(lines["SENT"]) == expected_sent()
    seq, got = lines["SETPOINT"].split()
    assert int(seq) == 5 and bytes.fromhex(got) == struct.pack(f"<{len(values)}d", *values)
    assert lines["COMMAND"] == "53750 2"
    # SETPOINT, COMMAND; the command again (same timestamp), the unsigned command, the forged
    # one, the setpoint replayed: BAD; the unsigned HEARTBEAT OTHER; the setpoint of 5 joints
    # BAD, the command for system 7 OTHER, the garbage BAD
    assert lines["KINDS"].split() == ["1", "2", "7", "7", "7", "7", "8", "7", "8", "7"]
    # rejected unsigned, signature, replay (2); bad: the 5-joint setpoint and the garbage
    assert lines["COUNTS"].split() == ["1", "1", "2", "2"]
    # the drain: the setpoint queued (not returned), the command returned with its sender
    # (pymavlink's ground station), every refusal BAD and counted the same, what is of no use
    # here (the watcher's HEARTBEAT, the command for system 7) skipped
    assert lines["DCOMMAND"] == "53750 2 255 190"
    assert lines["DKINDS"].split() == ["2", "7", "7", "7", "7", "7", "7"]
    queued, seq, got = lines["DQUEUED"].split()
    assert (int(queued), int(seq)) == (1, 5)
    assert bytes.fromhex(got) == struct.pack(f"<{len(values)}d", *values)
    assert lines["DCOUNTS"].split() == ["1", "1", "2", "2"]


def test_firmware_frames_are_pymavlinks_and_it_reads_pymavlinks(tmp_path):
    skip_unless("unix")
    frames, values = incoming()
    script = tmp_path / "codec.py"
    script.write_text(_script(frames))
    shutil.copyfile(READER, tmp_path / READER.name)
    out = subprocess.run([str(firmware("unix") / "micropython"), str(script)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    _check(out.stdout, values)


def test_the_python_twin_of_the_c_module_gives_the_same_frames(tmp_path):
    """tests/fw_tvmav.py as tvmav under the plain unix MicroPython (no C modules): the same
    bytes."""
    from tvude.codegen.firmware_modules import write_firmware_modules
    from tvude.codegen.gains import stability_settings

    plain = plain_micropython()
    run = plain_app(tmp_path / "run")
    robot, params = robot_and_params()
    write_firmware_modules(robot, params, stability_settings(robot), run)
    frames, values = incoming()
    (run / "codec.py").write_text(_script(frames))
    shutil.copyfile(READER, run / READER.name)
    out = subprocess.run([plain, "codec.py"], capture_output=True, text=True, timeout=60,
                         cwd=run)
    assert out.returncode == 0, out.stdout + out.stderr
    _check(out.stdout, values)
