"""Installs the MicroPython user C module beside a generated core (`tvude codegen`).

The module source is hand-written (firmware/usermod/); it wraps the core's stable API
(tvude.h), so it does not change when the robot does. Its table of constants (modes, status
bits) is filled in from codegen/names.py.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from tvude.codegen.names import fill, micropython_module_names

USERMOD = Path(__file__).parent / "usermod"
MAVMOD = Path(__file__).parent / "mavmod"   # `tvmav`: the MAVLink framing (CRC, signing)
# the module, one job a file (modtvude.c, the globals table, lists them), and its build files
FILES = ("modtvude.c", "modtvude.h", "tvude_buffers.c", "tvude_controller.c", "tvude_codec.c",
         "tvude_route.c", "tvude_stats.c", "tvude_feedback.c", "micropython.mk",
         "micropython.cmake")
MAV_FILES = ("modtvmav.c", "micropython.mk", "micropython.cmake")


def install_usermod(core_dir: Path) -> None:
    """Copy the module into ``core_dir/usermod/tvude/`` and the link's `tvmav` into
    ``core_dir/usermod/tvmav/`` (the layout MicroPython's USER_C_MODULES expects: one folder
    per module, two levels below the core)."""
    dest = Path(core_dir) / "usermod" / "tvude"
    dest.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        if name == "modtvude.c":   # the globals table, its names marked
            text = fill((USERMOD / name).read_text(), micropython_module_names())
            (dest / name).write_text(text)
        else:
            shutil.copyfile(USERMOD / name, dest / name)
    mav = Path(core_dir) / "usermod" / "tvmav"
    mav.mkdir(parents=True, exist_ok=True)
    for name in MAV_FILES:
        shutil.copyfile(MAVMOD / name, mav / name)
