"""The generated C core on the host: compiled with gcc, called through ctypes.

    lib = CoreLibrary.build(core_dir)           # compiles once (codegen/toolchain.py's cache)
    ctl = lib.controller()                      # a tvude_ctx of its own
    status = ctl.step(q, qd, q_des, qd_des, qdd_des)   # -> ctl.tau (numpy view)

Arrays are preallocated and their pointers computed once, so a step costs one ctypes call.
"""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

import numpy as np
from tvude.codegen.names import Mode
from tvude.codegen.toolchain import CORE_SOURCES, HOST_FLAGS, build_shared, core_files, load

_P = ctypes.c_void_p


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


class CoreLibrary:
    def __init__(self, path: Path, n: int, single: bool, sizes: dict[str, int]):
        self.path = path
        self.n = n
        self.single = single
        self.dtype = np.float32 if single else np.float64
        self.sizes = sizes
        self.dll = load(path)
        for name in ("tvude_init", "tvude_reset"):
            getattr(self.dll, name).argtypes = [_P]
            getattr(self.dll, name).restype = None
        self.dll.tvude_set_params.argtypes = [_P, _P]
        self.dll.tvude_set_params.restype = ctypes.c_int32
        self.dll.tvude_set_mode.argtypes = [_P, ctypes.c_int32]
        self.dll.tvude_set_mode.restype = ctypes.c_int32
        self.dll.tvude_step.argtypes = [_P] * 7
        self.dll.tvude_step.restype = ctypes.c_uint32
        self.dll.tvude_ctx_size.restype = ctypes.c_uint32
        self.ctx_size = int(self.dll.tvude_ctx_size())

    @staticmethod
    def build(core_dir: str | Path, extra_flags: tuple[str, ...] = ()) -> CoreLibrary:
        """The core in `core_dir` as a host library (built once per content, in the cache)."""
        core = Path(core_dir)
        manifest = json.loads((core / "manifest.json").read_text())
        lib = build_shared(core_files(core), CORE_SOURCES, "core", f"{core}: the core",
                           flags=(*HOST_FLAGS, *extra_flags))
        return CoreLibrary(lib, manifest["n"], manifest["precision"] == "single",
                           manifest["sizes"])

    def raw(self, name: str):
        """A generated function `tvude_gen_<name>` taking numpy arrays of the working dtype."""
        fn = getattr(self.dll, f"tvude_gen_{name}")
        fn.restype = None

        def call(*arrays: np.ndarray) -> None:
            for a in arrays:
                assert a.dtype == self.dtype and a.flags.c_contiguous
            fn(*[_ptr(a) for a in arrays])

        return call

    def controller(self) -> Controller:
        return Controller(self)


class Controller:
    """One tvude_ctx, with preallocated input and output arrays; `ctx` is its address (for
    loops that call the library directly)."""

    MODES = {m.name.lower(): m for m in Mode}

    def __init__(self, lib: CoreLibrary):
        self.lib = lib
        n, dt = lib.n, lib.dtype
        self._ctx = (ctypes.c_uint8 * lib.ctx_size)()
        self._ctx_p = ctypes.cast(self._ctx, _P)
        self.ctx: int = self._ctx_p.value
        self.q, self.qd, self.q_des, self.qd_des, self.qdd_des, self.tau = (
            np.zeros(n, dtype=dt) for _ in range(6))
        self._args = [self._ctx_p] + [_ptr(a) for a in (self.q, self.qd, self.q_des,
                                                         self.qd_des, self.qdd_des, self.tau)]
        self._step = lib.dll.tvude_step
        lib.dll.tvude_init(self._ctx_p)
        real = ctypes.c_float if lib.single else ctypes.c_double
        ndiag = lib.sizes["NDIAG"]
        lib.dll.tvude_diagnostics.restype = ctypes.POINTER(real * ndiag)
        lib.dll.tvude_diagnostics.argtypes = [_P]
        self.diag = np.ctypeslib.as_array(lib.dll.tvude_diagnostics(self._ctx_p).contents)

    def reset(self) -> None:
        self.lib.dll.tvude_reset(self._ctx_p)

    def set_mode(self, mode: str) -> None:
        if self.lib.dll.tvude_set_mode(self._ctx_p, self.MODES[mode]) != 0:
            raise ValueError(f"mode {mode!r} refused")

    def set_params(self, vector: np.ndarray) -> int:
        v = np.ascontiguousarray(vector, dtype=self.lib.dtype)
        assert v.size == self.lib.sizes["NP"]
        return int(self.lib.dll.tvude_set_params(self._ctx_p, _ptr(v)))

    def step(self, q=None, qd=None, q_des=None, qd_des=None, qdd_des=None) -> int:
        """Copies the given arrays in (or leaves the preallocated ones as set); returns the
        status word; the torque is in `self.tau`."""
        for src, dst in ((q, self.q), (qd, self.qd), (q_des, self.q_des),
                         (qd_des, self.qd_des), (qdd_des, self.qdd_des)):
            if src is not None:
                dst[:] = src
        return int(self._step(*self._args))
