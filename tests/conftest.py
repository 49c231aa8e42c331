"""Shared fixtures: robots and generated cores (helpers.py has the shared functions)."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest
from helpers import PANDA, UR5, example_robot
from tvude.codegen.model import Robot, load_robot


def pytest_configure(config):
    """The controlling process (or a run without workers) makes the run's shared folder for
    run_once.built_once; the xdist workers it starts inherit it through the environment."""
    if not hasattr(config, "workerinput"):
        from run_once import ENV

        config._tvude_shared = tempfile.mkdtemp(prefix="tvude-tests-")
        os.environ[ENV] = config._tvude_shared


def pytest_unconfigure(config):
    shared = getattr(config, "_tvude_shared", None)
    if shared:
        shutil.rmtree(shared, ignore_errors=True)


# The slowest files, slowest first (measured: docs/testing.md). `make test` hands whole files
# to its two workers in collection order (--dist loadfile --no-loadscope-reorder: xdist would
# otherwise put the files with the most tests first), so these start first and the short ones
# fill in at the end; only the order of files changes, never what a test runs.
SLOW_FIRST = ("test_faults.py",        # first: it builds the unix image most files need
              "test_firmware_m7.py", "test_run_sil.py", "test_faults_rates.py",
              "test_sweep.py", "test_experiments.py", "test_sil_firmware.py", "test_core.py",
              "test_rig.py", "test_m7.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable


@pytest.fixture(scope="session")
def default_arm() -> Robot:
    return load_robot()


@pytest.fixture(scope="session")
def ur5() -> Robot:
    return load_robot(example_robot(UR5), snap_angle=0)


@pytest.fixture(scope="session")
def panda() -> Robot:
    return load_robot(example_robot(PANDA))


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
