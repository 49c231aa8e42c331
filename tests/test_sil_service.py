"""`tvude sil --mavlink udpin:127.0.0.1:PORT --key FILE`, driven from this (separate) process
as an outside client would: pymavlink frames (mavgen's module of the dialect) over UDP, signed
with the key file's key. Connect, HEARTBEAT, the PARAM protocol, a gain refused, unsigned /
forged / replayed commands refused and counted, arm and a short stream tracked, SIGTERM → 0.
Bad input: a key file of the wrong length, an address that does not answer."""

from __future__ import annotations

import os
import queue
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from fw_fixtures import firmware, skip_unless
from tvude.host.cli import main
from tvude.host.rig.firmware_rig import free_port
from tvude.host.wire import mavlink_dialect as mav
from tvude.host.wire.link import ArmLink, load_key

N = 6
START_TIMEOUT = 240.0   # s: the service builds the core and the plant FMU first


class Client:
    """A bare pymavlink client: a UDP socket to the service, mavgen's MAVLink object."""

    def __init__(self, port: int, key: bytes | None):
        self.m = mav.dialect()
        self.enc = mav.encoder(key)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self.backlog: list = []
        self.latest: dict = {}

    def frame(self, msg, enc=None) -> bytes:
        enc = enc or self.enc
        raw = bytes(msg.pack(enc))
        enc.seq = (enc.seq + 1) % 256
        return raw

    def send(self, msg, enc=None) -> bytes:
        raw = self.frame(msg, enc)
        self.sock.sendto(raw, self.addr)
        return raw

    def heartbeat(self) -> None:
        self.send(self.m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def pump(self, timeout: float, freshest: bool = False) -> list:
        """The messages that arrived (waiting up to `timeout` s). `freshest`: of the
        datagrams waiting only the newest is decoded: pymavlink takes ~0.7 ms for a cycle's
        three telemetry messages, so a Python client falls behind a 1 kHz stream."""
        got = []
        end = time.monotonic() + timeout
        while True:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, end - time.monotonic()))
            if not ready:
                return got
            data = self.sock.recv(65536)
            while freshest and select.select([self.sock], [], [], 0)[0]:
                data = self.sock.recv(65536)
            for msg in self.enc.parse_buffer(bytearray(data)) or []:
                assert msg.get_type() != "BAD_DATA", msg      # every firmware frame verifies
                got.append(msg)
                self.latest[msg.get_type()] = msg
            if time.monotonic() >= end:
                return got

    def wait_for(self, kind: str, timeout: float = 5.0, where=lambda m: True):
        """The next such message (those before it are dropped; those after it kept)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.backlog += self.pump(0.05)
            for i, msg in enumerate(self.backlog):
                if msg.get_type() == kind and where(msg):
                    self.backlog = self.backlog[i + 1:]
                    return msg
            self.backlog = []
            self.heartbeat()
        raise AssertionError(f"no {kind} within {timeout} s")

    def command(self, cmd: int, p1: float = 0.0, enc=None) -> bytes:
        return self.send(self.m.MAVLink_command_long_message(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0),
                         enc)


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("key") / "mavlink.key"
    assert main(["key", "new", str(path)]) == 0
    assert (path.stat().st_mode & 0o777) == 0o600
    return path


@pytest.fixture(scope="module")
def service(key_file):
    skip_unless("unix")
    fw = f"{firmware('unix') / 'micropython'} -m main"
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "tvude.host.cli", "sil", "--mavlink",
                             f"udpin:127.0.0.1:{port}", "--key", str(key_file),
                             "--firmware", fw],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # its lines through a thread: select on the pipe would miss a second line already in
    # the text wrapper's buffer (it prints two at once when ready)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    line, end, seen = "", time.monotonic() + START_TIMEOUT, []
    while "serving MAVLink" not in line:
        try:
            line = lines.get(timeout=1.0)
            seen.append(line)
        except queue.Empty:
            pass
        if proc.poll() is not None or time.monotonic() > end:
            proc.kill()
            raise AssertionError("the service did not start: " + "".join(seen)[-2000:])
    assert line.strip() == f"tvude sil: serving MAVLink on udpin:127.0.0.1:{port}"
    yield proc, port
    if proc.poll() is None:      # SIGTERM first: SIGKILL would leave its firmware running
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_an_outside_client_connects_sets_params_is_refused_unsigned_and_tracks(service,
                                                                                key_file):
    proc, port = service
    c = Client(port, load_key(key_file))
    m = c.m
    # connect: the firmware's HEARTBEAT, signed, from system 1 / component 1, IDLE
    # (20 s: the service's first cycles may be slow on a loaded machine)
    hb = c.wait_for("HEARTBEAT", timeout=20, where=lambda x: x.get_srcSystem() == 1)
    assert hb.get_srcComponent() == 1 and hb.custom_mode == m.ARM_STATE_IDLE
    assert hb.get_signed()

    # PARAM list: every entry once, index/count consistent
    c.send(m.MAVLink_param_request_list_message(1, 1))
    values: dict[int, tuple[str, float]] = {}
    end = time.monotonic() + 10
    count = None
    while (count is None or len(values) < count) and time.monotonic() < end:
        for msg in c.pump(0.05):
            if msg.get_type() == "PARAM_VALUE":
                values[msg.param_index] = (msg.param_id, msg.param_value)
                count = msg.param_count
        c.heartbeat()
    ids = {pid: v for pid, v in values.values()}
    assert count == len(values) == len(ids) > 20 and "KAPPA_MAX_1" in ids and "T" in ids
    assert ids["T"] == pytest.approx(1e-3)

    # PARAM get by id
    c.send(m.MAVLink_param_request_read_message(1, 1, b"KAPPA_MAX_1", -1))
    got = c.wait_for("PARAM_VALUE", where=lambda x: x.param_id == "KAPPA_MAX_1")
    old = got.param_value
    assert old == ids["KAPPA_MAX_1"] > 0

    # PARAM set within range and bound: echoed, and read back
    new = float(np.float32(0.9 * old))
    c.send(m.MAVLink_param_set_message(1, 1, b"KAPPA_MAX_1", new, 9))
    echo = c.wait_for("PARAM_VALUE", where=lambda x: x.param_id == "KAPPA_MAX_1")
    assert echo.param_value == new
    # above the stability bound: the old value echoed, and a STATUSTEXT (WARNING) says why
    c.send(m.MAVLink_param_set_message(1, 1, b"KAPPA_MAX_1", 50 * old, 9))
    echo = c.wait_for("PARAM_VALUE", where=lambda x: x.param_id == "KAPPA_MAX_1")
    text = c.wait_for("STATUSTEXT")
    assert echo.param_value == new
    assert text.severity == m.MAV_SEVERITY_WARNING and "stability bound" in text.text
    # out of its range (κ_max ≥ 0)
    c.send(m.MAVLink_param_set_message(1, 1, b"KAPPA_MAX_1", -1.0, 9))
    echo = c.wait_for("PARAM_VALUE", where=lambda x: x.param_id == "KAPPA_MAX_1")
    assert echo.param_value == new and "out of range" in c.wait_for("STATUSTEXT").text

    # unsigned, wrongly signed and replayed COMMAND_LONG: no ACK, each counted once
    before = c.wait_for("ARM_STATUS")
    arm = m.MAV_CMD_COMPONENT_ARM_DISARM
    c.command(m.ARM_CMD_SET_CONTROLLER, 2, enc=mav.encoder(None))                  # unsigned
    c.command(m.ARM_CMD_SET_CONTROLLER, 2, enc=mav.encoder(bytes(32)))             # forged
    good = c.command(m.ARM_CMD_SET_CONTROLLER, 0)                                  # accepted
    ack = c.wait_for("COMMAND_ACK", where=lambda x: x.command == m.ARM_CMD_SET_CONTROLLER)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    c.sock.sendto(good, c.addr)                                                    # replayed
    # (this client reads the 1 kHz telemetry slower than it comes: wait for the count)
    after = c.wait_for("ARM_STATUS", timeout=10,
                       where=lambda x: x.rejected_replay > before.rejected_replay)
    assert after.rejected_unsigned - before.rejected_unsigned == 1
    assert after.rejected_signature - before.rejected_signature == 1
    assert after.rejected_replay - before.rejected_replay == 1
    acks = [x for x in c.pump(0.2) if x.get_type() == "COMMAND_ACK"]
    assert acks == []                       # the three refused commands were never answered
    assert after.controller == m.ARM_CONTROLLER_TVUDE

    # arm, then a short stream: a 0.05 rad ramp on every joint, kept ~10 setpoints ahead
    c.command(arm, 1)
    assert c.wait_for("COMMAND_ACK", where=lambda x: x.command == arm).result == \
        m.MAV_RESULT_ACCEPTED
    js = c.wait_for("ARM_JOINT_STATE")
    q0 = np.array(js.q[:N])
    seq, total = 0, 600
    states, errors, last = [], [], None
    end = time.monotonic() + 60
    while (last is None or last.setpoint_seq < total - 1) and time.monotonic() < end:
        # ahead of the cycle last seen (its applied setpoint), not of the firmware's `queued`,
        # which lags by what is still on the way
        ahead = seq - (last.setpoint_seq + 1 if last is not None else 0)
        while seq < total and ahead < 30:      # of the 32 the firmware buffers
            q = q0 + 0.05 * min(1.0, seq / 300)
            c.send(m.MAVLink_arm_setpoint_message(seq * 1000, seq, N, list(q) + [0.0] * 3,
                                                  [0.0] * 9, [0.0] * 9))
            seq += 1
            ahead += 1
        for msg in c.pump(0.002, freshest=True):
            if msg.get_type() == "ARM_JOINT_STATE":
                last = msg
            elif msg.get_type() == "ARM_STATUS" and (last is None or
                                                     last.setpoint_seq < total - 1):
                states.append((msg.state, msg.reason))   # while the stream lasts
            elif msg.get_type() == "ARM_ESTIMATE":
                errors.append(np.abs(msg.e[:N]).max())
        c.heartbeat()
    assert last is not None and last.setpoint_seq == total - 1
    assert states[-1][0] == m.ARM_STATE_TRACKING, (states[-1], last.q, q0)
    assert {s for s, _ in states} <= {m.ARM_STATE_ARMED, m.ARM_STATE_TRACKING}, set(states)
    assert np.abs(np.array(last.q[:N]) - (q0 + 0.05)).max() < 0.01   # it followed the ramp
    assert max(errors[-100:]) < 0.01
    # the stream over, the buffer runs dry: the watchdog holds
    st = c.wait_for("ARM_STATUS", where=lambda x: x.state == m.ARM_STATE_HOLD)
    assert st.reason & m.ARM_REASON_SETPOINT_TIMEOUT

    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 0


def test_a_key_file_of_the_wrong_length_is_one_line(tmp_path, capsys):
    bad = tmp_path / "short.key"
    bad.write_text("abcd\n")
    assert main(["sil", "--mavlink", f"udpin:127.0.0.1:{free_port()}", "--key",
                 str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"tvude: error: key file {bad}: 4 characters, expected 64 hex characters " \
                  "(32 bytes)"
    assert len(err.splitlines()) == 1
    notahex = tmp_path / "x.key"
    notahex.write_text("zz" * 32)
    assert main(["key", "new", str(notahex)]) == 2     # an existing file is not replaced
    assert "exists" in capsys.readouterr().err


def test_an_address_that_does_not_answer_is_a_clear_error_after_the_timeout():
    from tvude.codegen.errors import LinkError

    port = free_port()          # nobody listens there
    with ArmLink(f"udp:127.0.0.1:{port}", N, key=os.urandom(32), timeout=1.0) as link, \
            pytest.raises(LinkError) as err:
        link.open()             # the transport (pymavlink's import: seconds, loaded) untimed:
        t0 = time.monotonic()   # the wait for the HEARTBEAT is what the timeout bounds
        try:
            link.connect()
        finally:
            took = time.monotonic() - t0
    assert str(err.value) == f"link udp:127.0.0.1:{port}: no HEARTBEAT from the firmware " \
                             "within 1 s"
    assert 1.0 <= took < 2.0
