# TEST STAND-IN, not the firmware: the real firmware (firmware/app/hw_rig.py) implements the
# same side of the rig's protocol (codegen/rig_protocol.py, docs/bus.md "The rig"). This
# MicroPython script follows the protocol just enough to
# test the rig: on SYNC it reads the FB frames, runs the generated portable controller
# (tvude_controller.py) on the setpoint, sends the CMD frames, its telemetry and DONE.
#
#   micropython rig_fake_firmware.py --lib CODEGEN_DIR/micropython --app firmware/app
#       [--mute-after K] [--hang-at K] --rig 127.0.0.1:PORT --link PORT [--key-file FILE]
# The host link is the firmware's own MAVLink module (fw_link; its C framing's Python twin,
# fw_tvmav beside this script, installed as tvmav) on the generated layouts (tvude_mav.py in
# --lib), read frame by frame (fw_link_reader, beside this script). The datagrams: the
# generated tvude_rig.py in --lib (codegen/rig_protocol.py); the states: tvude_states.py.
# --mute-after K: no CMD frames after cycle K (the drives' timeout); --hang-at K: never
# answer SYNC(K) (the rig's cycle timeout).
import select
import socket
import struct
import sys

import fw_tvmav

args = sys.argv[1:]


def arg(name, default=None):
    return args[args.index(name) + 1] if name in args else default


sys.path.insert(0, arg("--lib", "."))
sys.path.insert(0, arg("--app", "."))
sys.modules["tvmav"] = fw_tvmav     # the plain interpreter has no C modules
from array import array  # noqa: E402

import fw_link  # noqa: E402
import fw_link_reader  # noqa: E402
import tvude_bus as bus  # noqa: E402
import tvude_controller  # noqa: E402
import tvude_mav as mavdef  # noqa: E402
import tvude_rig as rig  # noqa: E402
from tvude_states import ARMED, FAULT, IDLE, TRACKING  # noqa: E402

host, port = arg("--rig").split(":")
HUB = socket.getaddrinfo(host, int(port))[0][-1]
LINK_PORT = int(arg("--link"))
N = bus.N_JOINTS
MUTE_AFTER = int(arg("--mute-after", "-1"))
HANG_AT = int(arg("--hang-at", "-1"))

can = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
can.bind(socket.getaddrinfo("127.0.0.1", 0)[0][-1])
link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
link.bind(socket.getaddrinfo("127.0.0.1", LINK_PORT)[0][-1])


def datagram(flags, bus_index, can_id, cycle, data):
    return struct.pack(rig.FORMAT, rig.MAGIC, rig.VERSION, flags, bus_index, len(data), can_id,
                       cycle) + bytes(data)


can.sendto(datagram(rig.FLAG_CONTROL, 0, rig.HELLO, 0, b""), HUB)

ctl = tvude_controller.Controller()
q, qd = [0.0] * N, [0.0] * N
q_des, qd_des, qdd_des = [0.0] * N, [0.0] * N, [0.0] * N
tau = [0.0] * N
faults = [0] * N
fb_seen = [False] * N
cmd_buf = bytearray(bus.CMD_LEN)
en_buf = bytearray(bus.ENABLE_LEN)
state = IDLE
have_setpoint = False
enable_pending = False
peer = None
unknown = 0

poller = select.poll()
poller.register(can, select.POLLIN)
link_poll = select.poll()
link_poll.register(link, select.POLLIN)


class LinkIO:
    """The hardware layer's link half, as fw_link wants it."""

    def link_recv(self, buf):
        global peer
        if not link_poll.poll(0):
            return 0
        raw, addr = link.recvfrom(2048)
        peer = addr
        buf[0:len(raw)] = raw
        return len(raw)

    def link_send(self, buf, n):
        if peer is not None:
            link.sendto(bytes(buf[:n]), peer)


class Stats:
    mean = jitter = max_exec = overruns = 0


def _key():
    path = arg("--key-file")
    if path is None:
        return None
    import binascii

    with open(path) as f:
        return binascii.unhexlify(f.read().strip())


io = LinkIO()
mav = fw_link.Link(N, io, _key(), bytes(6))
sp = array("d", [0.0] * (3 * N))
diag = [array("d", [0.0] * N) for _ in range(3)]


def drain_link():
    global have_setpoint, enable_pending, state
    while True:
        kind = fw_link_reader.next_frame(mav, io)
        if kind == fw_link.NONE:
            return
        if kind == fw_link.SETPOINT:
            for part, at in enumerate((mavdef.ARM_SETPOINT_Q_DES, mavdef.ARM_SETPOINT_QD_DES,
                                       mavdef.ARM_SETPOINT_QDD_DES)):
                fw_link.tvmav.getf(mav.pay, at, sp, part * N, N, mavdef.ARM_SETPOINT_Q_DES_T)
            for i in range(N):
                q_des[i], qd_des[i], qdd_des[i] = sp[i], sp[N + i], sp[2 * N + i]
            have_setpoint = True
        elif kind == fw_link.COMMAND:
            code, a = mav.command(), mav.command_arg()
            if code == mavdef.MAV_CMD_COMPONENT_ARM_DISARM and a == 1 and state != FAULT:
                enable_pending, state = True, ARMED
            elif code == mavdef.ARM_CMD_SET_CONTROLLER:
                ctl.set_mode(a)
            mav.ack(code, 0)


def cycle(k):
    global state, enable_pending
    if k == HANG_AT:
        return
    drain_link()
    if enable_pending:
        for j in range(N):
            bus.pack_enable(en_buf, j, True)
            can.sendto(datagram(0, bus.BUS_OF_JOINT[j], bus.ENABLE_ID[j], k, en_buf), HUB)
        enable_pending = False
    for j in range(N):
        if faults[j] & bus.FAULT_MASK and state in (ARMED, TRACKING):
            state = FAULT  # latched
    if state == ARMED and have_setpoint and all(fb_seen):
        state = TRACKING
    status = 0
    if state == TRACKING:
        status = ctl.step(q, qd, q_des, qd_des, qdd_des, tau)
    else:
        for j in range(N):
            tau[j] = 0.0
    if state in (ARMED, TRACKING, FAULT) and not 0 <= MUTE_AFTER < k:
        for j in range(N):
            bus.pack_cmd(cmd_buf, j, tau[j], k)
            can.sendto(datagram(0, bus.BUS_OF_JOINT[j], bus.CMD_ID[j], k, cmd_buf), HUB)
    if peer is not None:
        d = ctl.diag
        for i in range(N):
            mav.q[i], mav.qd[i], mav.tau[i] = q[i], qd[i], tau[i]
            diag[0][i], diag[1][i], diag[2][i] = d[i], d[2 * N + i], d[3 * N + i]
        Stats.overruns = unknown
        mav.telemetry(k, 1000, k, 0, state, 0, 0, status, Stats, 0, 0, *diag)
        mav.flush(io)
    can.sendto(datagram(rig.FLAG_CONTROL, 0, rig.DONE, k, b""), HUB)


while True:
    for obj, _ev in poller.poll(5000):
        if obj is link:
            drain_link()
            continue
        raw, _ = can.recvfrom(2048)
        if len(raw) < rig.HEADER_LEN or raw[:2] != rig.MAGIC:
            unknown += 1
            continue
        _magic, _version, flags, bus_index, length, can_id, k = struct.unpack_from(
            rig.FORMAT, raw)
        data = raw[rig.HEADER_LEN:rig.HEADER_LEN + length]
        if flags & rig.FLAG_CONTROL:
            if can_id == rig.SYNC:
                cycle(k)
            elif can_id == rig.BYE:           # the rig is done
                print("tvude-fw: stand-in")
                raise SystemExit
            continue
        j = bus.joint_of_id(can_id)
        kind = bus.kind_of_id(can_id)
        if kind == bus.KIND_FB and len(data) == bus.FB_LEN:
            faults[j] = bus.unpack_fb(data, j, q, qd)
            fb_seen[j] = True
        elif kind == bus.KIND_STATUS and len(data) == bus.STATUS_LEN:
            pass
        elif kind < 0:
            unknown += 1
