#!/usr/bin/env python3
"""Coverage-guided fuzzing (atheris, libFuzzer) of the loaders of outside input: what the
hypothesis fuzzers of tests/test_fuzz_*.py do with mutations of the shipped files, here with
libFuzzer's mutations steered by the coverage of the tvude modules.

    python tools/fuzz_atheris.py {urdf,toml,drives,tasks} [libFuzzer options, e.g. -runs=20000
                                  -max_total_time=60 CORPUS_DIR]

Any exception other than a ModelError of one line is a crash: atheris prints it and exits
non-zero (the input is written as crash-<hash> in a temporary folder it names, or under
-artifact_prefix; minimised with -minimize_crash=1). The
shipped URDF and TOML are the seeds when no corpus is given.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports(include=["tvude"]):
    import cantools
    from tvude.codegen.bus import bus_definition, write_bus
    from tvude.codegen.errors import ModelError
    from tvude.codegen.gains import stability_settings
    from tvude.codegen.model import load_robot
    from tvude.codegen.params import controller_params
    from tvude.fmu.plant import plant_values
    from tvude.host.rig.drives import DriveEmulator
    from tvude.host.run.tasks import parse_task
    from tvude.host.sim.bench import Settings, experiment_defaults

ROBOTS = Path(__file__).resolve().parents[1] / "codegen" / "robots"
WORK = Path(tempfile.mkdtemp(prefix="tvude-atheris-"))


def _expect_clean(fn) -> None:
    try:
        fn()
    except ModelError as exc:
        if "\n" in str(exc) or not str(exc).strip():
            raise AssertionError(f"a ModelError not of one line: {str(exc)!r}") from None


def fuzz_urdf(data: bytes) -> None:
    path = WORK / "arm.urdf"
    path.write_bytes(data)
    _expect_clean(lambda: load_robot(path, config=ROBOTS / "default_arm.toml"))


def fuzz_toml(data: bytes) -> None:
    path = WORK / "arm.toml"
    path.write_bytes(data)

    def use():
        robot = load_robot(ROBOTS / "default_arm.urdf", config=path)
        stab = stability_settings(robot)
        controller_params(robot)
        plant_values(robot)
        bus_definition(robot, stab.rate)
        experiment_defaults(robot, Settings())

    _expect_clean(use)


_DRIVES = []


def fuzz_drives(data: bytes) -> None:
    """A byte stream cut into frames: bus (1 byte), id (2 bytes), length (1), data."""
    if not _DRIVES:
        robot = load_robot()
        defn = bus_definition(robot, 1000.0)
        write_bus(defn, WORK / "bus")
        db = cantools.database.load_file(str(WORK / "bus" / "bus" / "tvude_bus.dbc"))
        _DRIVES.append(lambda: DriveEmulator(defn, db))
    drives = _DRIVES[0]()
    fdp = atheris.FuzzedDataProvider(data)
    while fdp.remaining_bytes() > 4:
        bus = fdp.ConsumeIntInRange(0, 3)
        can_id = fdp.ConsumeIntInRange(0, 0x7FF)
        drives.receive(bus, can_id, fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 9)))
    drives.apply(1e-3)


_ROBOT = []


def fuzz_tasks(data: bytes) -> None:
    """A task file (the first byte 0: the bytes after it as a `--task` string instead)."""
    if not _ROBOT:
        _ROBOT.append(load_robot())
    if data[:1] == b"\0":
        spec = data[1:].decode("utf-8", "replace")
    else:
        path = WORK / "task.toml"
        path.write_bytes(data)
        spec = str(path)
    _expect_clean(lambda: parse_task(spec, _ROBOT[0]))


TASK_SEED = b"""hold = 1.0
[[waypoint]]
q = [0.0, 0.5, 1.1, 0.0, 0.9, 0.0]
duration = 2.0
[[waypoint]]
position = [0.35, 0.10, 0.40]
"""
TARGETS = {"urdf": (fuzz_urdf, "default_arm.urdf"), "toml": (fuzz_toml, "default_arm.toml"),
           "drives": (fuzz_drives, None), "tasks": (fuzz_tasks, "task.toml")}


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in TARGETS:
        sys.exit(f"usage: {sys.argv[0]} {{{','.join(TARGETS)}}} [libFuzzer options]")
    fn, seed = TARGETS[sys.argv[1]]
    args = [sys.argv[0], *sys.argv[2:]]
    if seed and not any(not a.startswith("-") for a in args[1:]):
        corpus = WORK / "corpus"
        corpus.mkdir(exist_ok=True)
        (corpus / seed).write_bytes(TASK_SEED if seed == "task.toml" else
                                    (ROBOTS / seed).read_bytes())
        if seed == "task.toml":
            (corpus / "joint").write_bytes(b"\0joint:elbow_pitch=1.2,5=30deg,duration=2")
        args.append(str(corpus))
    if not any(a.startswith("-artifact_prefix=") for a in args):
        args.append(f"-artifact_prefix={WORK}/")  # a crash's input, not in the caller's tree
    atheris.Setup(args, fn)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
