"""The errors by kind (codegen/errors.py): every kind a TvudeError of one line, and the
`tvude` command turning each into `tvude: error: ...` and status 2, without a traceback,
from a real trigger of each kind."""

from __future__ import annotations

import pickle
import socket
import subprocess
import sys
from contextlib import ExitStack

import pytest
from tvude.codegen.errors import (
    KINDS,
    FirmwareError,
    LinkError,
    ModelError,
    OutputError,
    RigError,
    ToolchainError,
    TvudeError,
)
from tvude.host.cli import main
from tvude.host.rig.firmware_rig import free_port

CONTROL = "a\nb\r\tc\x00\x1b\x7f d"            # every one of them shown escaped
ESCAPED = r"a\nb\r\tc\x00\x1b\x7f d"


def test_every_kind_is_a_tvude_error_and_none_is_another():
    assert set(KINDS) == set(TvudeError.__subclasses__())   # no kind left out of KINDS
    assert len(KINDS) == 6
    for kind in KINDS:
        assert issubclass(kind, TvudeError) and issubclass(kind, Exception)
        assert "What to do" in kind.__doc__
        for other in KINDS:
            assert other is kind or not issubclass(kind, other)
    # ModelError stays a ValueError (callers catching ValueError keep working); the others
    # are not bad values, and are not ValueErrors
    assert issubclass(ModelError, ValueError)
    assert [k for k in KINDS if issubclass(k, ValueError)] == [ModelError]


@pytest.mark.parametrize("kind", (TvudeError, *KINDS), ids=lambda k: k.__name__)
def test_every_kind_is_one_line_with_control_characters_escaped(kind):
    err = kind(f"{kind.__name__}: {CONTROL}")
    assert str(err) == f"{kind.__name__}: {ESCAPED}"
    assert not any(ord(c) < 0x20 or ord(c) == 0x7F for c in str(err))
    assert str(kind(OSError(2, "No such file\nor folder"))) == r"[Errno 2] No such file\nor folder"
    back = pickle.loads(pickle.dumps(err))          # as a sweep's worker sends it back
    assert type(back) is kind and str(back) == str(err)


# -- a real trigger of each kind: (argv for `tvude`, the same failure through the API) ------

def _model(tmp_path, stack):
    from tvude.host.rig.sil_service import parse_serve_address

    address = "udp:10.0.0.1:5"                      # the rig serves on the loopback only
    return ["sil", "--mavlink", address], lambda: parse_serve_address(address)


def _link(tmp_path, stack):
    from tvude.host.wire.link import load_key

    key = tmp_path / "short.key"
    key.write_text("abcd\n")
    return (["sil", "--mavlink", f"udpin:127.0.0.1:{free_port()}", "--key", str(key)],
            lambda: load_key(key))


def _rig(tmp_path, stack):
    from tvude.host.rig.sil_service import parse_serve_address

    taken = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    taken.bind(("127.0.0.1", 0))
    address = f"udpin:127.0.0.1:{taken.getsockname()[1]}"
    return ["sil", "--mavlink", address], lambda: parse_serve_address(address)


def _firmware(tmp_path, stack):
    from tvude.host.rig.firmware_rig import firmware_command

    interpreter = str(tmp_path / "not-built" / "micropython")
    return (["experiment", "free", "--via", "sil", "--firmware", interpreter, "--out",
             str(tmp_path / "out")], lambda: firmware_command(interpreter))


def _output(tmp_path, stack):
    from tvude.host.wire.link import new_key

    a_file = tmp_path / "a\nfile"                   # a folder's place taken by a file
    a_file.write_text("mine")
    return ["key", "new", str(a_file / "x.key")], lambda: new_key(a_file / "x.key")


def _toolchain(tmp_path, stack):
    from tvude.codegen.toolchain import find_compiler

    mp = stack.enter_context(pytest.MonkeyPatch.context())
    mp.setenv("PATH", str(tmp_path / "no-compilers"))   # no gcc, no cc
    return (["fmu", "--out", str(tmp_path / "plant.fmu")],
            lambda: find_compiler("the plant binary"))


TRIGGERS = {ModelError: _model, LinkError: _link, RigError: _rig, FirmwareError: _firmware,
            OutputError: _output, ToolchainError: _toolchain}


def test_every_kind_has_a_trigger():
    assert set(TRIGGERS) == set(KINDS)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.__name__)
def test_the_cli_turns_each_kind_into_one_line(kind, tmp_path, capsys):
    with ExitStack() as stack:
        argv, call = TRIGGERS[kind](tmp_path, stack)
        with pytest.raises(TvudeError) as info:
            call()
        assert type(info.value) is kind
        capsys.readouterr()
        assert main(argv) == 2
        out, err = capsys.readouterr()
    assert err == f"tvude: error: {info.value}\n", err   # the same line, and only it
    assert "Traceback" not in out + err
    if kind is OutputError:                             # the path's newline, escaped
        assert r"a\nfile" in err
    if kind is ToolchainError:
        assert "no C compiler" in err and not (tmp_path / "plant.fmu").exists()


def test_the_command_itself_says_a_rig_error_in_one_line(tmp_path):
    """The `tvude` process (python -m tvude.host.cli), not only `main`: one line on stderr,
    status 2, no traceback."""
    with ExitStack() as stack:
        argv, _ = _rig(tmp_path, stack)
        proc = subprocess.run([sys.executable, "-m", "tvude.host.cli", *argv],
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tvude: error: --mavlink udpin:127.0.0.1:")
    assert "cannot serve there" in lines[0] and "Traceback" not in proc.stderr
