"""The TOML configuration beside a URDF: what a URDF cannot say about the drives.

```toml
[robot]                      # optional: defaults for load_robot's base_link / tip_link
base_link = "base_link"
tip_link = "flange"
stretched_pose = [0, 1.5708, 0, 0, 0, 0]   # shown by `tvude model info`

[joint_defaults]             # applied to every joint of the chain, then overridden per joint
gear_ratio = 50

[joints.shoulder_pitch]
rotor_inertia = 1.2e-5       # kg·m², motor side: armature = gear_ratio² · rotor_inertia
coulomb = 1.3                # N·m, joint side (or <dynamics friction> in the URDF)
viscous = 0.4                # N·m·s/rad (or <dynamics damping>)
stribeck = 0.3               # N·m of static friction above Coulomb
stribeck_velocity = 0.05     # rad/s, the Stribeck curve's velocity scale
```

``armature`` (reflected rotor inertia, kg·m², joint side) may be given directly instead of
``rotor_inertia``. Other top-level tables (``[controller]``, ``[plant]``, …) belong to the
modules that read them; an unknown top-level table or key is an error, so a typo never passes
silently.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ModelError

SECTIONS = ("robot", "joint_defaults", "joints", "controller", "plant", "experiment", "sensors",
            "bus", "link", "stability", "watchdog")
JOINT_KEYS = ("gear_ratio", "rotor_inertia", "armature", "coulomb", "viscous", "stribeck",
              "stribeck_velocity")


@dataclass(frozen=True)
class JointParams:
    """Drive parameters of one joint; friction is joint-side. ``None``: not given (yet)."""

    gear_ratio: float = 1.0
    armature: float = 0.0
    coulomb: float | None = None
    viscous: float | None = None
    stribeck: float = 0.0
    stribeck_velocity: float = 0.02


@dataclass(frozen=True)
class RobotConfig:
    path: str | None = None
    base_link: str | None = None
    tip_link: str | None = None
    joints: dict[str, JointParams] = field(default_factory=dict)
    defaults: JointParams = field(default_factory=JointParams)  # for joints not in [joints]
    sections: dict[str, Any] = field(default_factory=dict)  # the raw tables, for other readers

    def table(self, name: str, known: tuple[str, ...]) -> tuple[dict[str, Any], str]:
        """The raw ``[name]`` table ({} when absent) and where it is, for error messages:
        a one-line ModelError if it is not a table or has a key not in `known`."""
        table = self.sections.get(name, {})
        where = f"{self.path}: [{name}]" if self.path else f"[{name}]"
        if not isinstance(table, dict):
            raise ModelError(f"{where} is not a table")
        for key in table:
            if key not in known:
                raise ModelError(f"{where}: unknown key '{key}' (known: {', '.join(known)})")
        return table, where


def _number(path: str, where: str, key: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelError(f"{path}: [{where}]: {key} = {value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise ModelError(f"{path}: [{where}]: {key} = {value} is not finite")
    if value < 0 or (positive and value == 0):
        raise ModelError(f"{path}: [{where}]: {key} = {value:g} must be "
                         f"{'positive' if positive else 'non-negative'}")
    return value


def _joint(path: str, where: str, table: Any, base: dict[str, float]) -> JointParams:
    if not isinstance(table, dict):
        raise ModelError(f"{path}: [{where}] is not a table")
    values = dict(base)
    for key, value in table.items():
        if key not in JOINT_KEYS:
            raise ModelError(f"{path}: [{where}]: unknown key '{key}' "
                             f"(known: {', '.join(JOINT_KEYS)})")
        values[key] = _number(path, where, key, value,
                              positive=key in ("gear_ratio", "stribeck_velocity"))
    if "armature" in table and "rotor_inertia" in table:
        raise ModelError(f"{path}: [{where}]: give armature or rotor_inertia, not both")
    gear = values.get("gear_ratio", 1.0)
    armature = values.get("armature", 0.0)
    if "rotor_inertia" in values and "armature" not in table:
        armature = gear**2 * values["rotor_inertia"]
    return JointParams(gear_ratio=gear, armature=armature, coulomb=values.get("coulomb"),
                       viscous=values.get("viscous"), stribeck=values.get("stribeck", 0.0),
                       stribeck_velocity=values.get("stribeck_velocity", 0.02))


def read_config(path: str | Path | None) -> RobotConfig:
    """Read a robot TOML config; ``None`` gives the empty config (URDF values and defaults)."""
    if path is None:
        return RobotConfig()
    path = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ModelError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{path}: malformed TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ModelError(f"{path}: not a UTF-8 text file (TOML is UTF-8)") from None
    for key in data:
        if key not in SECTIONS:
            raise ModelError(f"{path}: unknown table [{key}] (known: {', '.join(SECTIONS)})")
    robot = data.get("robot", {})
    for key, value in robot.items():
        if key in ("base_link", "tip_link") and isinstance(value, str):
            continue
        if key == "stretched_pose" and isinstance(value, list) and all(
                isinstance(v, int | float) and math.isfinite(v) for v in value):
            continue
        raise ModelError(f"{path}: [robot]: unexpected {key} = {value!r} (known: base_link, "
                         "tip_link as strings; stretched_pose as a list of angles)")
    defaults_table = data.get("joint_defaults", {})
    defaults = _joint(path, "joint_defaults", defaults_table, {})
    base = dict(defaults_table)
    joints_table = data.get("joints", {})
    if not isinstance(joints_table, dict):
        raise ModelError(f"{path}: [joints] is not a table of joint tables")
    joints = {name: _joint(path, f"joints.{name}", table, base)
              for name, table in joints_table.items()}
    return RobotConfig(path=path, base_link=robot.get("base_link"),
                       tip_link=robot.get("tip_link"), joints=joints, defaults=defaults,
                       sections=data)


def config_beside(urdf_path: str | Path) -> Path | None:
    """``arm.toml`` beside ``arm.urdf``, if there is one."""
    candidate = Path(urdf_path).with_suffix(".toml")
    return candidate if candidate.is_file() else None
