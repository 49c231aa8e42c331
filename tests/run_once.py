"""Artefacts built once per test run, whichever process asks first (not a test file).

`make test` runs the suite on two pytest-xdist workers; each worker is its own process, so a
functools.cache or a session fixture alone would build a firmware image or an FMU once per
worker. `built_once(name, build)` builds into a folder shared by the run's processes, under an
exclusive file lock: the first caller builds, the others wait for it and reuse the result. The
run's folder is made by the controlling process (conftest.py: `TVUDE_TEST_SHARED`) and removed
when the run ends; a process outside pytest gets a private one.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

ENV = "TVUDE_TEST_SHARED"
_DONE = ".built"


def shared_root() -> Path:
    """The run's shared folder (made if this process is alone)."""
    root = os.environ.get(ENV)
    if not root:
        root = tempfile.mkdtemp(prefix="tvude-tests-")
        os.environ[ENV] = root
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def built_once(name: str, build: Callable[[Path], object]) -> Path:
    """SHARED/name, made by `build(folder)` (folder exists, empty) in the first process that
    asks; the others block on the lock until it is done. A build that raised leaves nothing
    behind, so the next caller tries again and sees the same error."""
    if not re.fullmatch(r"[\w.+-]+", name):
        raise ValueError(f"built_once: {name!r} is not a plain folder name")
    root = shared_root()
    out = root / name
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if (out / _DONE).is_file():
                return out
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            try:
                build(out)
            except BaseException:
                shutil.rmtree(out, ignore_errors=True)
                raise
            (out / _DONE).touch()
            return out
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
