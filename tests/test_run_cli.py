"""`tvude run`'s bad input, through the CLI as a user types it: one line, exit 2, nothing
written, nothing armed (the rig's end-to-end runs are in tests/test_run_sil.py)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("pymavlink", reason="pymavlink not installed")

KEY = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n"


def _tvude(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "tvude.host.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture
def key(tmp_path):
    p = tmp_path / "mavlink.key"
    p.write_text(KEY)
    return str(p)


def _silent_port() -> int:
    """A UDP port on which nothing answers (bound here and never read)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    _silent_port.keep = s   # keep it bound for the test's life: no ICMP refusal either
    return port


def test_link_that_does_not_answer(tmp_path, key):
    out = tmp_path / "out"
    start = time.monotonic()
    r = _tvude("run", "--link", f"udp:127.0.0.1:{_silent_port()}", "--timeout", "1.5",
               "--key", key, "--out", str(out), "--task", "line")
    took = time.monotonic() - start
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tvude: error: link udp:127.0.0.1:"), lines
    assert "no HEARTBEAT" in lines[0] and "1.5 s" in lines[0]
    assert took >= 1.5   # not before the stated timeout
    assert not out.exists()   # nothing written


def test_link_timeout_is_the_stated_one(default_arm, tmp_path, key):
    """In-process, the interpreter's start-up (the dialect module's import) left out: the
    error comes after the stated timeout and not much later."""
    from pymavlink import mavutil
    from tvude.codegen.errors import LinkError
    from tvude.host.run.control_script import RunOptions, execute
    from tvude.host.run.tasks import parse_task
    from tvude.host.wire.mavlink_dialect import dialect

    dialect()
    mavutil.mavlink_connection("udpout:127.0.0.1:9").close()   # mavutil's own dialect import
    parse_task("line", default_arm)   # its imports, once
    opts = RunOptions(link=f"udp:127.0.0.1:{_silent_port()}", timeout=1.0, key=key,
                      out=tmp_path / "out")
    start = time.monotonic()
    with pytest.raises(LinkError, match="no HEARTBEAT from the firmware within 1 s"):
        execute(default_arm, opts)
    took = time.monotonic() - start
    print(f"link timeout 1 s: the error after {took:.2f} s")
    assert 1.0 <= took < 2.0
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("body, words", [
    ("q = [0.0, nan, 1.1, 0.0, 0.9, 0.0]", "waypoint 2: q: value 2 is nan"),
    ("position = [0.0, 0.0, 0.95]", "beyond the arm's reach"),
    ("q = [0.0, 2.5, 1.1, 0.0, 0.9, 0.0]", "joint shoulder_pitch at 2.5 rad is outside"),
])
def test_bad_task_file_is_refused_before_connecting(tmp_path, key, body, words):
    """Checked before the link is even tried: a link that would never answer is not waited
    for."""
    task = tmp_path / "task.toml"
    task.write_text(f"[[waypoint]]\nq = [0.0, 0.5, 1.1, 0.0, 0.9, 0.0]\n[[waypoint]]\n{body}\n")
    start = time.monotonic()
    r = _tvude("run", "--link", f"udp:127.0.0.1:{_silent_port()}", "--timeout", "20",
               "--key", key, "--out", str(tmp_path / "out"), "--task", str(task))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], lines
    assert time.monotonic() - start < 15
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, words", [
    ("abc\n", "3 characters, expected 64"),
    ("zz" * 32 + "\n", "not hexadecimal"),
])
def test_bad_key_file(tmp_path, text, words):
    k = tmp_path / "bad.key"
    k.write_text(text)
    r = _tvude("run", "--link", f"udp:127.0.0.1:{_silent_port()}", "--key", str(k),
               "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"tvude: error: key file {k}") and \
        words in lines[0], lines


def test_sil_and_link_together(tmp_path):
    r = _tvude("run", "--sil", "--link", "udp:127.0.0.1:9", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "choose one" in r.stderr


@pytest.mark.parametrize("can_spec, words", [("rig", "with --sil only"),
                                             ("can0", "expected INTERFACE:CHANNEL")])
def test_can_rig_with_an_arm_or_a_bad_can_spec(tmp_path, key, can_spec, words):
    r = _tvude("run", "--link", f"udp:127.0.0.1:{_silent_port()}", "--key", key, "--can",
               can_spec, "--timeout", "0.5", "--out", str(tmp_path / "out"))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
    assert not (tmp_path / "out").exists()
