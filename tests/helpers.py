"""Helpers the test files share (plain functions; fixtures are in conftest.py)."""

from __future__ import annotations

import sysconfig
from pathlib import Path

import numpy as np
import pytest

ERD = (Path(sysconfig.get_paths()["purelib"])
       / "cmeel.prefix/share/example-robot-data/robots")
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"
PANDA = ERD / "panda_description/urdf/panda.urdf"


def example_robot(urdf: Path) -> Path:
    """The URDF of example-robot-data, or a skip that names the package."""
    if not urdf.exists():
        pytest.skip(f"example-robot-data is not installed ({urdf.name} not found)")
    return urdf


def random_states(robot, count: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-np.pi, np.pi, robot.n), rng.uniform(-3, 3, robot.n),
               rng.uniform(-5, 5, robot.n), rng.uniform(-3, 3, robot.n))


def random_cases(robot, params, count, seed):
    """Random measured states, setpoints, states and valid parameters (T, k, gains varied)."""
    from tvude.codegen.controller import build_derive, state_size

    rng = np.random.default_rng(seed)
    n = robot.n
    derive = build_derive(robot)
    for _ in range(count):
        p = params.copy()
        p["T"] = rng.choice([5e-4, 1e-3, 2e-3])
        p["k"] = rng.uniform(0.01, 0.2, n)
        p["kappa"] = rng.uniform(0.1, 30, n)
        p["kappa_max"] = p["kappa"] * rng.uniform(1, 3, n)
        p["phi_abs"] = float(rng.integers(0, 2))
        p["warm_start"] = float(rng.integers(0, 2))
        x = rng.uniform(-5, 5, state_size(n))
        x[-1] = float(rng.integers(0, 2))
        yield (*rng.uniform(-2, 2, (5, n)), x, p.vector,
               np.asarray(derive(p.vector), dtype=float).ravel())


def arr(x) -> np.ndarray:
    return np.asarray(x, dtype=float).squeeze()


def rel_err(ours, ref) -> float:
    ours, ref = arr(ours), arr(ref)
    assert ours.shape == ref.shape, (ours.shape, ref.shape)
    # relative to the largest entry; a result that is zero (|ref| < 1e-6) is compared absolutely
    return float(np.abs(ours - ref).max() / max(np.abs(ref).max(), 1e-6))


# One joint about the vertical: no gravity torque, no Coriolis, so P = M q̇, H = 0, and the
# plant M q̈ = τ + d can be integrated exactly between samples.
TURNTABLE_URDF = """<robot name="turntable">
  <link name="base"/>
  <joint name="spin" type="continuous">
    <parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit velocity="10" effort="50"/>
  </joint>
  <link name="arm"><inertial><origin xyz="0.1 0 0"/><mass value="2.0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.004"/></inertial></link>
</robot>
"""


def written_bus(robot, rate: float, out: Path):
    """The bus of `robot` at `rate` written into `out` as `tvude codegen` writes it (bus/ and
    micropython/), and cantools' reading of its DBC: (BusDefinition, cantools Database)."""
    import cantools
    from tvude.codegen.bus import bus_definition, write_bus

    defn = bus_definition(robot, rate)
    write_bus(defn, out)
    return defn, cantools.database.load_file(str(Path(out) / "bus" / "tvude_bus.dbc"))


def interruptible() -> None:
    """`preexec_fn` for a child a test will Ctrl-C: SIGINT back to its default. A shell that
    starts a job in the background (`make test &`) ignores SIGINT in it, the children inherit
    that, and a Python child then never sees KeyboardInterrupt: the test would test the
    shell's job control, not the program."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
