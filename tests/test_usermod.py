"""The MicroPython user C module compiles against MicroPython's own headers.

Needs a MicroPython source tree: MICROPYTHON_DIR, or the shared archive the firmware builds
unpack (firmware/build.py `micropython_tree`); see tools/check_usermod.py."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_usermod_compiles_for_cortex_m7_and_host(tmp_path):
    from tvude.codegen.errors import FirmwareError
    from tvude.firmware.build import micropython_tree

    try:
        mp = str(micropython_tree(lambda _: None))
    except FirmwareError as exc:
        pytest.skip(f"no MicroPython source tree to compile the user C module against: {exc}")
    core = tmp_path / "core"
    gen = subprocess.run([sys.executable, "-m", "tvude.host.cli", "codegen", "--out", str(core)],
                         capture_output=True, text=True)
    assert gen.returncode == 0, gen.stderr
    proc = subprocess.run([sys.executable, str(ROOT / "tools/check_usermod.py"),
                           "--micropython", mp, "--core", str(core),
                           "--build", str(tmp_path / "build")],
                          capture_output=True, text=True)
    report = proc.stdout + proc.stderr
    assert proc.returncode == 0, report
    assert proc.stdout.splitlines() == ["cortex-m7: OK", "host: OK"], report


def test_every_source_of_the_module_is_installed_and_built(tmp_path):
    """The module is one job a file (firmware/usermod/modtvude.c lists them): every source is
    installed beside the core, every .c is in micropython.mk's SRC_USERMOD_C (each holds qstrs
    or MP_ERROR_TEXT, which only those sources are scanned for) and in micropython.cmake, one
    file registers the module, and its names' mark is filled in."""
    from tvude.firmware.usermod import FILES, USERMOD, install_usermod

    sources = {p.name for p in USERMOD.iterdir() if p.suffix in (".c", ".h")}
    assert sources <= set(FILES)
    install_usermod(tmp_path)
    dest = tmp_path / "usermod" / "tvude"
    assert sorted(p.name for p in dest.iterdir()) == sorted(FILES)
    mk = (USERMOD / "micropython.mk").read_text().replace("\\\n", " ")
    scanned = set(re.findall(r"\$\(TVUDE_MOD_DIR\)/(\w+\.c)",
                             re.search(r"^SRC_USERMOD_C \+=(.*)$", mk, re.M).group(1)))
    cmake = set(re.findall(r"\$\{CMAKE_CURRENT_LIST_DIR\}/(\w+\.c)",
                           (USERMOD / "micropython.cmake").read_text()))
    c_files = {s for s in sources if s.endswith(".c")}
    assert scanned == c_files == cmake
    registers = [s for s in sorted(c_files) if "MP_REGISTER_MODULE(" in (dest / s).read_text()]
    assert registers == ["modtvude.c"]
    assert not any("@TVUDE_NAMES@" in (dest / s).read_text() for s in sources)
    assert "MP_QSTR_MODE_TVUDE" in (dest / "modtvude.c").read_text()
