"""The coverage-guided fuzzers (tools/fuzz_atheris.py: libFuzzer through atheris) on the
URDF loader, the TOML config, the drives' frame handler and the task reader, a few seconds
each: no input may raise anything but a one-line ModelError. (A longer run: the tool itself, e.g.
-max_total_time=600.)"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("atheris", reason="atheris is not installed")

TOOL = Path(__file__).resolve().parents[1] / "tools" / "fuzz_atheris.py"


@pytest.mark.parametrize("target", ["urdf", "toml", "drives", "tasks"])
def test_atheris_finds_no_crash(target, tmp_path):
    r = subprocess.run([sys.executable, str(TOOL), target, "-runs=5000", "-max_total_time=5",
                        f"-artifact_prefix={tmp_path}/"], capture_output=True, text=True,
                       timeout=120)
    crashes = list(tmp_path.glob("crash-*"))
    assert r.returncode == 0 and not crashes, r.stderr[-3000:]
    assert "Done" in r.stderr  # libFuzzer ran and finished its budget
