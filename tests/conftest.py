"""Shared fixtures: robots and generated cores (helpers.py has the shared functions)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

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
              "test_sweep.py", "test_experiments.py", "test_sil_firmware.py", "test_tools.py",
              "test_core.py", "test_rig.py", "test_m7.py")


# The slow tier: `make test` runs every test, `make check` (`pytest -m "not slow"`) all but
# these. A whole file by its name, or one test (all its parameters) as "file::name"; a test is
# fast unless it is named here. Times: the tests' own (setup + call) on the loaded 2-core host,
# from the baseline `make test` run, or as a range over it and the `make check` runs
# (docs/testing.md, "Two tiers"). A fresh clone has no build/: every test that needs a
# firmware image pays its build (the unix image ≈ 3 min) before it runs.
UNIX_IMAGE = "needs the unix firmware image: ≈ 3 min to build in a fresh clone"
SLOW = {
    # the firmware, built and run
    "test_faults.py": UNIX_IMAGE + "; the fault matrix's runs (64 s)",
    "test_faults_rates.py": "fault runs at 250 / 500 / 2000 Hz, each rate its own unix "
                            "image (358 s)",
    "test_firmware_m7.py": "builds the qemu and the Teensy 4.1 images, runs the first "
                           "under QEMU (107 s + 100 s)",
    "test_m7.py": "builds the core for the Cortex-M7 and runs it under QEMU, single-stepped "
                  "to count (32-57 s in `make check`)",
    "test_usermod.py": "unpacks the MicroPython tree, compiles the user C module for the "
                       "Cortex-M7 and the host (21 s)",
    "test_firmware_bound_step.py": UNIX_IMAGE,
    "test_firmware_codec.py": UNIX_IMAGE,
    "test_firmware_feedback.py": UNIX_IMAGE,
    "test_firmware_frames.py": UNIX_IMAGE,
    "test_firmware_mavlink.py": UNIX_IMAGE,
    "test_firmware_rig.py": UNIX_IMAGE,
    "test_fuzz_firmware.py": UNIX_IMAGE,
    "test_fuzz_firmware_params.py": UNIX_IMAGE,
    "test_sil_service.py": UNIX_IMAGE,
    "test_run_can.py": UNIX_IMAGE + "; the rig over CAN (13 s)",
    "test_run_sil.py": UNIX_IMAGE + "; `tvude run --sil` paced by the firmware, 25-120 s "
                       "a test (607 s)",
    "test_sil_firmware.py": UNIX_IMAGE + "; the rig against the co-simulation (215 s)",
    # co-simulation at length
    "test_experiments.py": "the paper's experiments at every rate and delay, on three arms, "
                           "and through the CLI (331 s)",
    "test_rig.py::test_can_logger_attaches_to_a_running_rig": "a paced rig run with a "
                                                              "logger attached (122 s)",
    "test_rig.py::test_sil_tracks_the_direct_cosimulation": "a rig run and its co-simulation "
                                                            "(16 s)",
    "test_rig.py::test_experiment_via_sil_writes_the_cosim_schema": "the experiment through "
                                                                   "the rig (14 s)",
    "test_stability.py::test_gains_derive_writes_a_config_that_passes_the_check":
        "derives and checks gains over the workspace through the CLI (30 s)",
    "test_supervisor.py::test_no_false_alarm_over_the_experiments": "every experiment's "
                                                                    "runs (8 s)",
    "test_stability_pd_stiffness.py::test_even_the_stiffest_pd_cannot_hold_the_payload_at_250_hz":
        "the payload run at the stiffest PD gains (7-12 s)",
    # the sweep on clusters
    "test_sweep.py::test_same_seed_same_table_in_process_local_cluster_and_cli_cluster":
        "a LocalCluster and a `dask scheduler` + `dask worker` pair (29 s)",
    "test_sweep.py::test_cli_bad_input_one_line": "one case waits for a scheduler that is "
                                                  "not there (22 s)",
    "test_sweep.py::test_cli_writes_table_figures_report": "a sweep on a LocalCluster (18 s)",
    "test_sweep.py::test_another_seed_another_table": "two serial sweeps (11-15 s)",
    # generation run again for its determinism, through the CLI: a core or FMU build each
    "test_core.py::test_generation_is_deterministic": "two core generations (3-9 s)",
    "test_bus.py::test_codegen_writes_bus_and_is_deterministic": "`tvude codegen` with the "
                                                                 "bus, twice (12-20 s)",
    "test_bus.py::test_rate_override_refuses_what_cannot_fit": "codegen at several rates "
                                                               "(7-9 s)",
    "test_gain_form.py::test_codegen_with_inertia_form_names_it": "`tvude codegen` with the "
                                                                  "inertia form (7-11 s)",
    "test_fmu.py::test_deterministic_and_content_guid": "two more FMU builds (8-10 s)",
    "test_firmware_build.py::test_the_build_constants_follow_the_core": "generates the core "
                                                                        "and its modules (5-8 s)",
    # bit-for-bit plans and builds
    "test_ik_shortcut.py": "plans every move twice, with and without the shortcut (32 s)",
    "test_ik_simd.py": "builds the IK for each of the host's instruction sets (15 s)",
    "test_fuzz_atheris.py": "four libFuzzer runs of 5 s, each in its own process (27 s)",
    "test_tools.py": "every tool of tools/ at its smallest, as a subprocess (127 s)",
}


def _slow_reason(item) -> str | None:
    name = item.path.name
    test = item.nodeid.split("::", 1)[1].split("[")[0] if "::" in item.nodeid else ""
    return SLOW.get(name) or SLOW.get(f"{name}::{test}")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable
    modules = {}
    for item in items:
        reason = _slow_reason(item)
        if reason:
            item.add_marker(pytest.mark.slow(reason=reason))
        modules[item.path.name] = getattr(item, "module", None)
    here = Path(__file__).parent
    for key in SLOW:   # a renamed test or file would silently move into the fast tier
        name, _, test = key.partition("::")
        if not (here / name).is_file() or (
                test and modules.get(name) is not None and not hasattr(modules[name], test)):
            raise pytest.UsageError(f"tests/conftest.py SLOW names no such test: {key}")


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



@pytest.fixture(scope="module")
def fw_cmd():
    """The unix firmware's command line (built once for the run: fw_fixtures), or a skip that
    names what is missing."""
    from fw_fixtures import firmware, skip_unless

    skip_unless("unix")
    return [str(firmware("unix") / "micropython"), "-m", "main"]

# CI runs are reproducible: hypothesis explores a fixed sequence there, fresh ones locally.
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("ci", derandomize=True, print_blob=True)
if __import__("os").environ.get("CI"):
    _hyp_settings.load_profile("ci")
