"""The firmware's generated modules: which there are, from what, and written where. Those of
its two protocols, which no model changes (the dialect's `tvude_mav.py` and `tvude_states.py`,
codegen/mavlink.py; the rig's `tvude_rig.py`, codegen/rig_protocol.py), and the arm's PARAM
table `tvude_params.py` (codegen/param_service.py)."""

from __future__ import annotations

from pathlib import Path

from .mavlink import Dialect, load_dialect, render_firmware_codec, render_firmware_states
from .param_service import render_param_module
from .rig_protocol import render_firmware_module


def write_protocol_modules(out: Path, d: Dialect | None = None) -> list[Path]:
    """The firmware's modules of its two protocols, which no model changes, into `out`:
    tvude_mav.py and tvude_states.py (the dialect), tvude_rig.py (codegen/rig_protocol.py)."""
    d = d or load_dialect()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    texts = {"tvude_mav.py": render_firmware_codec(d), "tvude_states.py":
             render_firmware_states(d), "tvude_rig.py": render_firmware_module()}
    for name, text in texts.items():
        (out / name).write_text(text)
    return [out / name for name in texts]


def write_firmware_modules(robot, params, settings, out: Path) -> list[Path]:
    """The firmware's generated modules beside the core's into `out`: those of the protocols
    (write_protocol_modules) and tvude_params.py."""
    paths = write_protocol_modules(out)
    paths.append(Path(out) / "tvude_params.py")
    paths[-1].write_text(render_param_module(robot, params, settings))
    return paths
