"""One distribution, `tvude`, whose top-level folders install as tvude.codegen, tvude.host, …"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_editable_install_maps_the_folders():
    import tvude.codegen
    import tvude.fmu
    import tvude.host

    assert Path(tvude.codegen.__file__).parent == ROOT / "codegen"
    assert Path(tvude.host.__file__).parent == ROOT / "host"
    assert Path(tvude.fmu.__file__).parent == ROOT / "fmu"


def test_regular_wheel_installs_and_runs(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(wheels), str(ROOT)], check=True, capture_output=True)
    (wheel,) = wheels.glob("tvude-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("tvude/codegen/model.py", "tvude/codegen/robots/default_arm.urdf",
                   "tvude/codegen/robots/default_arm.toml", "tvude/fmu/__init__.py",
                   "tvude/host/sim/templates/tvude_cosim.c"):
        assert needed in names, needed
    # every module of host/'s subpackages (a subpackage left out of pyproject's list is lost)
    for module in sorted((ROOT / "host").rglob("*.py")):
        needed = "tvude/host/" + module.relative_to(ROOT / "host").as_posix()
        assert needed in names, needed
    from tvude.firmware.usermod import FILES  # the C module, one job a file, and its build files

    for name in FILES:
        assert f"tvude/firmware/usermod/{name}" in names, name
    assert any(n.endswith("entry_points.txt") for n in names)
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(target), str(wheel)], check=True, capture_output=True)
    code = ("import tvude.codegen, sys; from tvude.codegen.model import load_robot; "
            "r = load_robot(); print(tvude.codegen.__file__); print(r.n, r.urdf_path)")
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, env=env, cwd=tmp_path).stdout.split("\n")
    assert out[0].startswith(str(target))  # imported from the wheel, not the source tree
    assert out[1].startswith("6 ") and str(target) in out[1]
