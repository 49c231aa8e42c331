"""Real firmware images: the generated core and its C module, the application frozen in, built
with MicroPython's own makefiles.

    build_firmware(robot, params, "teensy41", out, bus=bus)   # DIR/firmware.hex + .elf

Boards and outputs: unix → DIR/micropython, qemu (MPS2_AN500, an emulated Cortex-M7) →
DIR/firmware.elf, teensy41 (mimxrt TEENSY41) → DIR/firmware.hex + DIR/firmware.elf. The
application (firmware/app/) and the codegen's MicroPython modules are frozen into every image,
unix included: the interpreter then runs the very bytecode the Teensy runs, and needs nothing
beside it (`micropython -m main --rig HOST:PORT --link PORT`).

The MicroPython tree: $MICROPYTHON_DIR, else an unpacked copy of the archive in
../shared/micropython/ (beside the project), cached in build/micropython/<archive name>/.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from tvude.codegen import params as prm
from tvude.codegen.core import generate_core
from tvude.codegen.errors import FirmwareError, ModelError, ToolchainError
from tvude.codegen.firmware_modules import write_firmware_modules
from tvude.codegen.model import Robot
from tvude.codegen.outputs import atomic_folder

from .usermod import install_usermod

HERE = Path(__file__).resolve().parent
APP = HERE / "app"
PROJECT = HERE.parent
ARCHIVES = PROJECT.parent / "shared" / "micropython"
CACHE = PROJECT / "build" / "micropython"
COMMIT = "1c3c201149"
GET_TREE = (f"set MICROPYTHON_DIR to a MicroPython checkout at commit {COMMIT} "
            "(git clone https://github.com/micropython/micropython; git checkout "
            f"{COMMIT}; make -C ports/mimxrt BOARD=TEENSY41 submodules)")
# the portable core is only for interpreters without the C module; every image has the module
PORTABLE_ONLY = ("tvude_gen.py", "tvude_controller.py")
# per board: port folder, make arguments, {output name: file in the build folder}
BOARDS = {
    "unix": ("unix", ["VARIANT=standard", "MICROPY_PY_BTREE=0", "MICROPY_PY_SSL=0",
                      "MICROPY_SSL_AXTLS=0", "MICROPY_PY_FFI=0"],
             {"micropython": "micropython"}),
    "qemu": ("qemu", ["BOARD=MPS2_AN500"], {"firmware.elf": "firmware.elf"}),
    "teensy41": ("mimxrt", ["BOARD=TEENSY41", "MICROPY_PY_SSL=0", "MICROPY_SSL_MBEDTLS=0"],
                 {"firmware.hex": "firmware.hex", "firmware.elf": "firmware.elf"}),
}
# telemetry every cycle in the rig (lockstep, the host logs every step), at 100 Hz on hardware
TELEMETRY_DECIMATION = {"unix": 1, "qemu": 1, "teensy41": 10}

Progress = Callable[[str], None]


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@contextmanager
def _locked(name: str):
    """An exclusive lock on CACHE/name between processes (two `tvude firmware build`, or test
    workers, share the unpacked tree, mpy-cross and the per-model build folders)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / name, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def micropython_tree(progress: Progress = _say) -> Path:
    """The MicroPython source tree to build in (writable): $MICROPYTHON_DIR, or the shared
    archive unpacked once into build/micropython/<archive name>/micropython."""
    env = os.environ.get("MICROPYTHON_DIR")
    if env:
        tree = Path(env)
        if not (tree / "py" / "mpconfig.h").is_file():
            raise FirmwareError(f"MICROPYTHON_DIR={env} is not a MicroPython tree (no "
                                f"py/mpconfig.h): {GET_TREE}")
        return tree
    archives = sorted(ARCHIVES.glob("micropython-*.tar.xz"))
    if not archives:
        raise FirmwareError(f"no MicroPython source tree: {GET_TREE}, or put "
                            f"micropython-{COMMIT}.tar.xz in {ARCHIVES}")
    archive = archives[-1]
    home = CACHE / archive.name.removesuffix(".tar.xz")
    tree = home / "micropython"
    with _locked(".unpack.lock"):
        if not (home / ".unpacked").is_file():
            _unpack(archive, home, tree, progress)
    return tree


def _unpack(archive: Path, home: Path, tree: Path, progress: Progress) -> None:
    progress(f"unpacking {archive.name} into {home}")
    shutil.rmtree(home, ignore_errors=True)
    home.mkdir(parents=True)
    with tarfile.open(archive) as tar:
        tar.extractall(home, filter="tar")
    if not (tree / "py" / "mpconfig.h").is_file():
        raise FirmwareError(f"{archive}: no micropython/py/mpconfig.h inside")
    (home / ".unpacked").touch()


def freeze_folder(core: Path, board: str, telemetry_decimation: int | None = None) -> Path:
    """The modules frozen into the image, gathered in core/frozen/: the application, the
    codegen's MicroPython modules (the bus codec; the portable core is left out, the C module
    is built in) and fw_build.py (the image's constants)."""
    frozen = core / "frozen"
    frozen.mkdir(exist_ok=True)
    for src in sorted(APP.glob("*.py")):
        shutil.copyfile(src, frozen / src.name)
    for src in sorted((core / "micropython").glob("*.py")):
        if src.name not in PORTABLE_ONLY:
            shutil.copyfile(src, frozen / src.name)
    if not (frozen / "tvude_bus.py").is_file():
        raise FirmwareError(f"{core}/micropython/tvude_bus.py missing: the bus codec that "
                            "`tvude codegen` writes")
    (frozen / "fw_build.py").write_text(render_build_constants(core, board,
                                                               telemetry_decimation))
    return frozen


def render_build_constants(core: Path, board: str, telemetry_decimation: int | None = None
                           ) -> str:
    import json

    manifest = json.loads((core / "manifest.json").read_text())
    t = manifest["sample_time_s"]
    rate = round(1.0 / t)
    decimation = telemetry_decimation or TELEMETRY_DECIMATION[board]
    return (f"# fw_build.py: generated by {manifest['generator']} (tvude.firmware.build) from "
            f"model {manifest['model']['name']} sha256 {manifest['model']['sha256'][:16]}\n"
            "from micropython import const\n\n"
            f"BOARD = {board!r}\n"
            f"N = const({manifest['n']})\n"
            f"RATE_HZ = const({rate})\n"
            f"PERIOD_US = const({round(t * 1e6)})\n"
            f"TELEMETRY_DECIMATION = const({decimation})\n"
            f"MODEL_SHA256 = {manifest['model']['sha256']!r}\n")


def _manifest(frozen: Path, port_dir: Path, board: str) -> Path:
    """A frozen manifest: the application; on the Teensy also the board's own (networking).
    The unix and qemu images freeze nothing else (the unix variant's own list needs
    micropython-lib's ssl and ffi, which this build leaves out)."""
    lines = []
    if board == "teensy41":
        lines.append(f"include({str(port_dir / 'boards' / 'TEENSY41' / 'manifest.py')!r})")
    lines.append(f"freeze({str(frozen)!r})")
    path = frozen.parent / "frozen_manifest.py"
    text = "\n".join(lines) + "\n"
    if not path.is_file() or path.read_text() != text:   # unchanged: make has nothing to do
        path.write_text(text)
    return path


def _model_key(core: Path) -> str:
    h = hashlib.sha256()
    for name in ("tvude_gen.h", "tvude_gen.c"):
        h.update((core / name).read_bytes())
    return h.hexdigest()[:16]


KEEP = "frozen_manifest.py"


def _sync(src: Path, dest: Path) -> None:
    """Make dest a copy of src, touching only the files whose content differs."""
    want = {f.relative_to(src) for f in src.rglob("*") if f.is_file()}
    if dest.is_dir():
        for f in dest.rglob("*"):
            if f.is_file() and f.relative_to(dest) not in want and f.name != KEEP:
                f.unlink()
    for rel in sorted(want):
        data = (src / rel).read_bytes()
        target = dest / rel
        if not target.is_file() or target.read_bytes() != data:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)


def _make(cmd: list[str], log: Path, progress: Progress, what: str) -> None:
    """Run make with its output in `log`; a line of progress every few seconds."""
    start = time.monotonic()
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        last = start
        while proc.poll() is None:
            time.sleep(0.5)
            now = time.monotonic()
            if now - last >= 5:
                progress(f"  {what}: {now - start:.0f} s ...")
                last = now
    if proc.returncode != 0:
        tail = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
        err = next((line for line in reversed(tail) if "error" in line.lower()),
                   tail[-1] if tail else "failed")
        raise FirmwareError(f"{what} failed ({log}): {err.strip()}")


def build_firmware(robot: Robot, params: prm.ControllerParams, board: str, out: str | Path,
                   progress: Progress = _say, jobs: int | None = None,
                   telemetry_decimation: int | None = None, bus=None,
                   gain_form: str = "diagonal", stability=None) -> dict[str, Path]:
    """Generate the core and module, freeze the application, build MicroPython for `board`;
    the outputs land in `out` (created; must not exist or be empty). Returns {name: path}.
    Telemetry goes out every `telemetry_decimation` cycles (default: TELEMETRY_DECIMATION of
    the board). `bus`: the joint bus (`codegen.bus.BusDefinition`) whose generated codec is
    frozen in (required: the application needs it); `gain_form` the torque law's (`tvude
    firmware build` passes both); `stability` the settings the PARAM table's stability ceilings
    are computed for (default: the config's at the params' rate)."""
    if board not in BOARDS:
        raise ModelError(f"board '{board}': choose {', '.join(BOARDS)}")
    with _locked(".build.lock"):   # one build at a time
        return _build(robot, params, board, out, progress, jobs, telemetry_decimation, bus,
                      gain_form, stability)


def _build(robot, params, board, out, progress, jobs, telemetry_decimation, bus, gain_form,
           stability) -> dict[str, Path]:
    port, args, outputs = BOARDS[board]
    tree = micropython_tree(progress)
    port_dir = tree / "ports" / port
    if board != "unix" and shutil.which("arm-none-eabi-gcc") is None:
        raise ToolchainError("arm-none-eabi-gcc not found: apt-get install gcc-arm-none-eabi "
                             "libnewlib-arm-none-eabi")
    with atomic_folder(out) as tmp, tempfile.TemporaryDirectory() as work:
        core = Path(work) / "core"
        generate_core(robot, params, core, extra=install_usermod, footprint=False, bus=bus,
                      gain_form=gain_form)
        if stability is None:
            from tvude.codegen.gains import stability_settings

            stability = stability_settings(robot, rate=1.0 / float(params["T"][0]))
        write_firmware_modules(robot, params, stability, core / "micropython")
        freeze_folder(core, board, telemetry_decimation)
        # one build folder per board and model, reused: files are copied in only where their
        # content changed, so make rebuilds what changed (a new application: the frozen
        # modules; a new module: its objects) and not all of MicroPython
        keep = CACHE / "builds" / f"{board}-{_model_key(core)}"
        src = keep / "src"
        _sync(core, src)
        manifest = _manifest(src / "frozen", port_dir, board)
        build_dir = keep / "build"
        cmd = ["make", "-C", str(port_dir), *args, f"BUILD={build_dir}",
               f"USER_C_MODULES={src / 'usermod'}", f"FROZEN_MANIFEST={manifest}",
               f"-j{jobs or os.cpu_count() or 2}"]
        if not (tree / "mpy-cross" / "build" / "mpy-cross").is_file():
            progress("building mpy-cross")
            _make(["make", "-C", str(tree / "mpy-cross"), f"-j{jobs or os.cpu_count() or 2}"],
                  keep / "mpy-cross.log", progress, "mpy-cross")
        progress(f"building MicroPython for {board} ({robot.name}, {robot.n} joints) in "
                 f"{build_dir}")
        start = time.monotonic()
        _make(cmd, keep / "make.log", progress, f"make {port}")
        result = {}
        for name, built in outputs.items():
            shutil.copyfile(build_dir / built, tmp / name)
            result[name] = Path(out) / name
        if board == "unix":
            (tmp / "micropython").chmod(0o755)
        progress(f"built {board} in {time.monotonic() - start:.0f} s")
    return result

