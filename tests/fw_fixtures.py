"""Firmware builds for the tests, made once per test run (run_once.built_once: one build
shared by the pytest-xdist workers) and reused across runs through the builder's own cache
under build/micropython/builds/ (make rebuilds only what changed): each is what
`tvude firmware build --board BOARD` makes for the default arm (its gains for the configured
rate and delay, the generated bus codec frozen in)."""

from __future__ import annotations

import functools
import os
import shutil
from pathlib import Path

import pytest
from run_once import built_once

ROOT = Path(__file__).resolve().parents[1]
ARCHIVES = ROOT.parent / "shared" / "micropython"


def tree_missing() -> str | None:
    """Why no MicroPython tree is at hand, or None."""
    if os.environ.get("MICROPYTHON_DIR") or list(ARCHIVES.glob("micropython-*.tar.xz")):
        return None
    return ("no MicroPython source tree: set MICROPYTHON_DIR or put "
            "micropython-1c3c201149.tar.xz in ../shared/micropython/")


def skip_unless(board: str) -> None:
    why = tree_missing()
    if why:
        pytest.skip(why)
    tools = ["make", "gcc"] + ([] if board == "unix" else ["arm-none-eabi-gcc"]) \
        + (["qemu-system-arm"] if board == "qemu" else [])
    for tool in tools:
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not installed (needed for the {board} firmware)")


@functools.cache
def robot_and_params():
    """The default arm and the gains `tvude firmware build` bakes into its firmware."""
    from tvude.codegen.gains import controller_gains, stability_settings
    from tvude.codegen.model import load_robot

    robot = load_robot()
    return robot, controller_gains(robot, stability_settings(robot))


@functools.cache
def firmware(board: str) -> Path:
    """The default arm's firmware for `board`, built by `tvude firmware build` once per test
    run (whichever worker asks first); {micropython | firmware.elf | firmware.hex} inside."""
    skip_unless(board)
    return built_once(f"fw-{board}", lambda d: cli_build(d / "out", ["--board", board])) / "out"


def cli_build(out: Path, args: list[str]) -> Path:
    """`tvude firmware build ARGS --out OUT`, its output kept for the error if it fails."""
    import contextlib
    import io

    from tvude.host.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["firmware", "build", *args, "--out", str(out)])
    if code != 0:
        raise RuntimeError(f"tvude firmware build {' '.join(args)}: {err.getvalue()[-2000:]}")
    return out
