"""The C toolchains: the host build (a shared library, cached by content) and the Cortex-M7 one.

One helper for every C build of the project (the core and the IK on the host, the plant
FMU's binary, the tools): find the compiler, the flags, a cache keyed by the hash of every
source and flag, and loading the library. It lives in codegen/ so that fmu/, host/ and tools/
can all import it. The cache folder is $TVUDE_CACHE, else $XDG_CACHE_HOME/tvude, else
~/.cache/tvude (one subfolder per kind of build); each build keeps its sources beside the
library, so they can be read.

The Cortex-M7 side: `compile_m7` builds the core's objects with M7_FLAGS, and `footprint`
measures flash and stack from them.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

from .errors import OutputError, ToolchainError

# every host build: C99, warnings as errors, no fused multiply-add (the same bits as the M7)
C_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off")
HOST_FLAGS = (*C_FLAGS, "-fPIC", "-shared")  # a shared library for ctypes
M7_FLAGS = ("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb", "-O2",
            "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-pedantic")
CORE_SOURCES = ("tvude_gen.c", "tvude.c")


def find_compiler(what: str) -> str:
    """The host C compiler (gcc, else cc); a one-line error naming what needed it."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise ToolchainError(f"no C compiler (gcc) found to build {what}")
    return gcc


def cache_dir(kind: str) -> Path:
    root = os.environ.get("TVUDE_CACHE") or (
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tvude")
    return Path(root) / kind


def content_key(files: dict[str, str | bytes], flags: Sequence[str]) -> str:
    """The hash of every file (name and text) and flag: a build's cache key."""
    h = hashlib.sha256()
    for name in sorted(files):
        text = files[name]
        h.update(name.encode() + b"\0" + (text.encode() if isinstance(text, str) else text)
                 + b"\0")
    h.update(" ".join(flags).encode())
    return h.hexdigest()[:16]


def compile_files(files: dict[str, str | bytes], sources: Sequence[str], out: Path,
                  flags: Sequence[str], what: str, include: Sequence[Path] = ()) -> None:
    """Write `files` into a fresh folder and compile `sources` (names among them) into the
    library `out`; a failure is one line naming `what`."""
    gcc = find_compiler(what)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp)
        for name, text in files.items():
            (src / name).write_bytes(text.encode() if isinstance(text, str) else text)
        cmd = [gcc, *flags, "-I", str(src), *(a for d in include for a in ("-I", str(d))),
               "-o", str(out), *(str(src / s) for s in sources), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no message)"])[0]
        raise ToolchainError(f"{what} does not compile: {first}")


def build_shared(files: dict[str, str | bytes], sources: Sequence[str], kind: str, what: str,
                 flags: Sequence[str] = HOST_FLAGS, folder: Path | None = None) -> Path:
    """The shared library of `sources` (with the other `files` beside them), built once per
    content in `folder` (default: the cache's `kind` subfolder) and reused after."""
    key = content_key(files, flags)
    folder = Path(folder) if folder is not None else cache_dir(kind)
    out = folder / key
    lib = out / f"lib{kind}.so"
    if lib.exists():
        return lib
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=folder))
    except OSError as exc:
        raise OutputError(f"{folder}: cannot write the build of {what} here: "
                          f"{exc.strerror or exc}") from None
    try:
        compile_files(files, sources, tmp / lib.name, flags, what)
        for name, text in files.items():  # the sources stay beside the library
            (tmp / name).write_bytes(text.encode() if isinstance(text, str) else text)
        tmp.rename(out)
    except OSError:  # built meanwhile by another process: use theirs
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return lib


def load(path: Path) -> ctypes.CDLL:
    return ctypes.CDLL(str(path))


def core_files(core_dir: Path) -> dict[str, bytes]:
    """The C core's sources and headers in a generated folder."""
    return {name: (Path(core_dir) / name).read_bytes()
            for name in (*CORE_SOURCES, "tvude.h", "tvude_gen.h")}


def ctx_size(core_dir: Path) -> int:
    """sizeof(tvude_ctx), the core's static RAM, from the compiled `tvude_ctx_size()` (the
    host's layout: the Cortex-M7's EABI aligns double, float and int32 the same way)."""
    lib = build_shared(core_files(core_dir), CORE_SOURCES, "core", "the core")
    fn = load(lib).tvude_ctx_size
    fn.restype = ctypes.c_uint32
    return int(fn())


# -- Cortex-M7 ---------------------------------------------------------------------------

def compile_m7(core_dir: Path, work: Path, extra: tuple[str, ...] = ()) -> list[Path]:
    """The core's objects for the Cortex-M7 (arm-none-eabi-gcc, M7_FLAGS), built in `work`."""
    objs = []
    for src in CORE_SOURCES:
        obj = work / (src + ".o")
        subprocess.run(["arm-none-eabi-gcc", *M7_FLAGS, *extra, "-c", str(core_dir / src),
                        "-o", str(obj)], check=True, capture_output=True, cwd=work)
        objs.append(obj)
    return objs


def footprint(core_dir: Path) -> dict:
    """Flash and the largest stack frame of the core for the Cortex-M7, if the cross compiler
    is installed."""
    gcc = shutil.which("arm-none-eabi-gcc")
    size = shutil.which("arm-none-eabi-size")
    if not gcc or not size:
        return {"flash_bytes": None, "note": "arm-none-eabi-gcc not found"}
    with tempfile.TemporaryDirectory() as tmp:
        objs = compile_m7(core_dir, Path(tmp), ("-fstack-usage",))
        text = subprocess.run([size, "-A", *map(str, objs)], check=True, capture_output=True,
                              text=True).stdout
        stack = 0
        for su in Path(tmp).glob("*.su"):
            for line in su.read_text().splitlines():
                stack = max(stack, int(line.split("\t")[1]))
    flash = 0
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] in (".text", ".rodata") and parts[1].isdigit():
            flash += int(parts[1])
    return {"flash_bytes": flash, "max_stack_frame_bytes": stack,
            "compiler": "arm-none-eabi-gcc " + " ".join(M7_FLAGS)}
