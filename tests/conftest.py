"""Shared fixtures: robots, and their Pinocchio twins (the independent oracle)."""

from __future__ import annotations

import sysconfig
from pathlib import Path

import numpy as np
import pytest
from tvude.codegen.model import Robot, load_robot

ERD = (Path(sysconfig.get_paths()["purelib"])
       / "cmeel.prefix/share/example-robot-data/robots")
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"
PANDA = ERD / "panda_description/urdf/panda.urdf"


def pin_twin(robot: Robot, urdf: str | Path | None = None):
    """The same chain in Pinocchio: joints off the chain locked at zero, armature copied.

    Returns (model, data, tip frame id, q_to_pin) — q_to_pin maps our joint angles to
    Pinocchio's configuration (a continuous joint is (cos q, sin q) there)."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf or robot.urdf_path))
    keep = set(robot.joint_names)
    lock = [model.getJointId(name) for name in list(model.names)[1:] if name not in keep]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    assert [model.names[i] for i in range(1, model.njoints)] == robot.joint_names
    model.armature = np.asarray(robot.armature, dtype=float)
    data = model.createData()
    fid = model.getFrameId(robot.tip_link)
    neutral = pin.neutral(model)

    def q_to_pin(q):
        return pin.integrate(model, neutral, np.asarray(q, dtype=float))

    return model, data, fid, q_to_pin


def random_states(robot: Robot, count: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-np.pi, np.pi, robot.n), rng.uniform(-3, 3, robot.n),
               rng.uniform(-5, 5, robot.n), rng.uniform(-3, 3, robot.n))


def arr(x) -> np.ndarray:
    return np.asarray(x, dtype=float).squeeze()


def rel_err(ours, ref) -> float:
    ours, ref = arr(ours), arr(ref)
    assert ours.shape == ref.shape, (ours.shape, ref.shape)
    # relative to the largest entry; a result that is zero (|ref| < 1e-6) is compared absolutely
    return float(np.abs(ours - ref).max() / max(np.abs(ref).max(), 1e-6))


@pytest.fixture(scope="session")
def default_arm() -> Robot:
    return load_robot()


@pytest.fixture(scope="session")
def ur5() -> Robot:
    return load_robot(UR5, snap_angle=0)


@pytest.fixture(scope="session")
def panda() -> Robot:
    return load_robot(PANDA)


@pytest.fixture(scope="session")
def params(default_arm):
    from tvude.codegen.params import controller_params

    return controller_params(default_arm)


@pytest.fixture(scope="session")
def core_dir(tmp_path_factory, default_arm, params):
    """The default arm's generated core (double precision)."""
    from tvude.codegen.core import generate_core

    out = tmp_path_factory.mktemp("core") / "double"
    generate_core(default_arm, params, out)
    return out


@pytest.fixture(scope="session")
def core_single(tmp_path_factory, default_arm, params):
    from tvude.codegen.core import generate_core

    out = tmp_path_factory.mktemp("core") / "single"
    generate_core(default_arm, params, out, precision="single")
    return out


# CI runs are reproducible: hypothesis explores a fixed sequence there, fresh ones locally.
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("ci", derandomize=True, print_blob=True)
if __import__("os").environ.get("CI"):
    _hyp_settings.load_profile("ci")
