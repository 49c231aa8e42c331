"""The host's MAVLink module for the arm's dialect: pymavlink's mavgen run on
codegen/dialect/tvude_arm.xml at first use, cached in build/mavlink/<key>/ (key: the XML's
hash and pymavlink's version), and a signing encoder/decoder on top of it.

    mav = dialect()                    # the generated module (MAVLink, MAVLink_*_message, enums)
    enc = encoder(key, link_id=0)      # a MAVLink object, sysid 255 / compid 190, signing
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import io
import os
import sys
import tempfile
import time
from pathlib import Path

from tvude.codegen.errors import ToolchainError
from tvude.codegen.mavlink import (
    DIALECT,
    HOST_COMPID,
    HOST_SYSID,
    dialect_folder,
    pymavlink_version,
)

CACHE = Path(__file__).resolve().parents[2] / "build" / "mavlink"
MODULE = "tvude_arm"
MAVLINK_EPOCH = 1420070400  # 2015-01-01, the signing timestamp's origin


def _cache_dir() -> Path:
    key = hashlib.sha256(DIALECT.read_bytes() + pymavlink_version().encode()).hexdigest()[:16]
    base = CACHE if os.access(CACHE.parent, os.W_OK) or CACHE.is_dir() else \
        Path(tempfile.gettempdir()) / "tvude-mavlink"
    return base / key


def generate(out: Path) -> Path:
    """mavgen's Python module for the dialect, written to out/tvude_arm.py (atomically)."""
    from pymavlink.generator import mavgen

    out.mkdir(parents=True, exist_ok=True)
    target = out / f"{MODULE}.py"
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        xml = dialect_folder(Path(tmp))
        opts = mavgen.Opts(str(Path(tmp) / MODULE), wire_protocol="2.0", language="Python3")
        with contextlib.redirect_stdout(io.StringIO()) as said:
            ok = mavgen.mavgen(opts, [str(xml)])
        if not ok or not (Path(tmp) / f"{MODULE}.py").is_file():
            raise ToolchainError(f"mavgen failed on {DIALECT.name}: {said.getvalue()[-300:]}")
        os.replace(Path(tmp) / f"{MODULE}.py", target)
    return target


@functools.cache
def dialect():
    """The generated module (imported once per process)."""
    folder = _cache_dir()
    path = folder / f"{MODULE}.py"
    if not path.is_file():
        generate(folder)
    spec = importlib.util.spec_from_file_location(f"tvude_mavlink_{MODULE}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def timestamp_now() -> int:
    """A MAVLink signing timestamp for now (10 µs units since 2015-01-01)."""
    return int((max(time.time(), MAVLINK_EPOCH) - MAVLINK_EPOCH) * 100_000)


class _Sink:
    """A file-like for MAVLink(file=...) that keeps what was packed (send() writes here)."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def encoder(key: bytes | None, link_id: int = 0, sysid: int = HOST_SYSID,
            compid: int = HOST_COMPID, timestamp: int | None = None):
    """A MAVLink object of the dialect that signs what it packs with `key` (None: unsigned),
    and checks signatures of what it parses; frames it sends go to `.file.frames`."""
    mav = dialect()
    m = mav.MAVLink(_Sink(), srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = key
        m.signing.link_id = link_id
        m.signing.sign_outgoing = True
        m.signing.timestamp = timestamp_now() if timestamp is None else timestamp
    return m

