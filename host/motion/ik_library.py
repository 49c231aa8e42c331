"""The generated IK step (codegen/ik.py) on the host: compiled with gcc, called through ctypes.

    lib = IKLibrary.build(robot)        # generates and compiles once, cached by content hash
    ctx = lib.context(q0)               # one tvude_ik_ctx, its fields as numpy views
    status = ctx.step()                 # reads ctx.pose, ctx.twist, ctx.accel (preallocated)

The library is built by codegen/toolchain.py into its cache (subfolder ik/<hash>/), with the
generated sources beside it, so they can be read.
"""

from __future__ import annotations

import ctypes
import functools
import platform
import subprocess
from pathlib import Path

import numpy as np
from tvude.codegen.errors import ToolchainError
from tvude.codegen.model import Robot
from tvude.codegen.toolchain import HOST_FLAGS, build_shared, content_key, find_compiler, load

_P = ctypes.c_void_p
_D = ctypes.c_double
_LIBS: dict[str, IKLibrary] = {}
_OUT_DTYPES = (("q_des", np.float64), ("qd_des", np.float64), ("qdd_des", np.float64),
               ("err", np.float64), ("sigma", np.float64), ("status", np.uint32))
# the extensions of x86-64-v3 as /proc/cpuinfo names them (lzcnt: abm)
_X86_64_V3 = {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"}


@functools.cache
def ik_flags() -> tuple[str, ...]:
    """The IK library's flags. Loops unrolled: the step's fixed-size loops (the Gram matrix,
    the checks, the box QP's triangular solves) take ~13 % fewer instructions, no
    reassociation, the same bits. -march=x86-64-v3 where this CPU has all of it and the
    compiler knows it: the step's straight-line terms in AVX's three-operand forms take ≈ 10 %
    fewer instructions, the same bits: each operation is the same IEEE one (no fused
    multiply-add: -ffp-contract=off, and none is written; tools/plan_bits.py compares the
    plans). Probed once a process, when a library is first built, not at import."""
    return (*HOST_FLAGS, "-funroll-loops", *_march())


def _march() -> tuple[str, ...]:
    if platform.machine() not in ("x86_64", "AMD64"):
        return ()
    try:
        info = Path("/proc/cpuinfo").read_text()
        gcc = find_compiler("the IK step")
    except (OSError, ToolchainError):  # no compiler: the build says so itself
        return ()
    flags = next((set(line.partition(":")[2].split()) for line in info.splitlines()
                  if line.startswith("flags")), set())
    if not _X86_64_V3 <= flags:
        return ()
    probe = subprocess.run([gcc, "-march=x86-64-v3", "-E", "-x", "c", "-"], input="",
                           capture_output=True, text=True)
    return ("-march=x86-64-v3",) if probe.returncode == 0 else ()


def _address(a: np.ndarray) -> int:
    """The address of a C-contiguous array's first element: by ctypes' buffer export (a third
    of the time of `a.ctypes.data`), or `a.ctypes.data` for a read-only array."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError):  # read-only, or no element to point at
        return a.ctypes.data


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


def ctx_type(n: int, npar: int) -> type[ctypes.Structure]:
    """The ctypes twin of tvude_ik_ctx (same field order and types as codegen/ik.py)."""
    fields = [("par", _D * npar), ("lim", _D * (5 * n)), ("q", _D * n), ("q_des", _D * n),
              ("qd_des", _D * n), ("qdd_des", _D * n), ("err", _D * 6), ("sigma", _D),
              ("act", ctypes.c_int8 * n), ("iterations", ctypes.c_int32),
              ("steps", ctypes.c_uint32), ("status", ctypes.c_uint32)]
    return type(f"tvude_ik_ctx_{n}", (ctypes.Structure,), {"_fields_": fields})


class IKLibrary:
    def __init__(self, path: Path, n: int, npar: int):
        from tvude.codegen.ik import CTX_FIELDS

        self.path, self.n, self.npar = path, n, npar
        self.dll = load(path)
        self.Ctx = ctx_type(n, npar)
        assert tuple(f for f, _ in self.Ctx._fields_) == CTX_FIELDS
        self.dll.tvude_ik_ctx_size.restype = ctypes.c_uint32
        if ctypes.sizeof(self.Ctx) != self.dll.tvude_ik_ctx_size():
            raise ToolchainError(f"{path}: tvude_ik_ctx layout differs from its ctypes twin")
        self.dll.tvude_ik_init.argtypes = [_P, _P]
        self.dll.tvude_ik_init.restype = None
        self.dll.tvude_ik_step.argtypes = [_P] * 4
        self.dll.tvude_ik_step.restype = ctypes.c_uint32
        self.dll.tvude_ik_run.argtypes = [_P, ctypes.c_int32] + [_P] * 9
        self.dll.tvude_ik_run.restype = ctypes.c_uint32
        self.dll.tvude_ik_hold.argtypes = [_P, ctypes.c_int32] + [_P] * 9
        self.dll.tvude_ik_hold.restype = ctypes.c_int32

    @staticmethod
    def build(robot: Robot, build_dir: str | Path | None = None, *,
              oracles: bool = False) -> IKLibrary:
        """The library of `robot`'s IK step; `oracles`: with the C functions the tests
        compare the step's with (codegen.ik.render)."""
        from tvude.codegen.chain import model_hash
        from tvude.codegen.ik import NPAR, SOURCES, default_lim, render

        model = (model_hash(robot.chain) + default_lim(robot).tobytes().hex()
                 + ("+oracles" if oracles else ""))
        if model in _LIBS:  # this process built it already: skip generating it again
            return _LIBS[model]
        files = render(robot, oracles=oracles)
        key = content_key(files, ik_flags())
        if key in _LIBS:
            return _LIBS[key]
        lib = build_shared(files, SOURCES, "ik", "the generated IK step", ik_flags(),
                           folder=None if build_dir is None else Path(build_dir))
        _LIBS[key] = _LIBS[model] = IKLibrary(lib, robot.n, NPAR)
        return _LIBS[key]

    def context(self, q0: np.ndarray | None = None) -> IKContext:
        return IKContext(self, q0)


class IKContext:
    """One tvude_ik_ctx; `par`, `lim`, `q`, `q_des`, `qd_des`, `qdd_des`, `err`, `act` are
    numpy views of its fields; `pose` (4x4), `twist` (6), `accel` (6) are the step's inputs."""

    def __init__(self, lib: IKLibrary, q0: np.ndarray | None = None):
        self.lib = lib
        self.ctx = lib.Ctx()
        self._p = ctypes.cast(ctypes.pointer(self.ctx), _P)
        q = None if q0 is None else np.ascontiguousarray(q0, dtype=float)
        lib.dll.tvude_ik_init(self._p, None if q is None else _ptr(q))
        for name in ("par", "lim", "q", "q_des", "qd_des", "qdd_des", "err", "act"):
            setattr(self, name, np.ctypeslib.as_array(getattr(self.ctx, name)))
        self.pose, self.twist, self.accel = np.zeros((4, 4)), np.zeros(6), np.zeros(6)
        self._args = (self._p, _ptr(self.pose), _ptr(self.twist), _ptr(self.accel))
        self._step = lib.dll.tvude_ik_step
        self.held_steps = 0  # steps the last `hold` computed (the rest: copies)

    @property
    def status(self) -> int:
        return int(self.ctx.status)

    @property
    def sigma(self) -> float:
        return float(self.ctx.sigma)

    @property
    def iterations(self) -> int:
        return int(self.ctx.iterations)

    def reset(self, q0: np.ndarray) -> None:
        """Back to q0 with a cold QP (the parameters and limits stay)."""
        self.q[:] = q0
        self.qd_des[:] = 0.0
        self.qdd_des[:] = 0.0
        self.act[:] = 0
        self.ctx.steps = 0
        self.ctx.status = 0

    def step(self) -> int:
        return int(self._step(*self._args))

    def run(self, pose: np.ndarray, twist: np.ndarray, accel: np.ndarray,
            out: dict | None = None, start: int = 0) -> dict:
        """Steps over arrays of references (N x 4 x 4, N x 6, N x 6), all in C; the results
        into `out`'s rows start .. start+N-1 (arrays of `outputs(rows)`, or new ones)."""
        k = pose.shape[0]
        refs = [np.ascontiguousarray(a, dtype=float) for a in (pose, twist, accel)]
        out = self.outputs(k) if out is None else out
        self.lib.dll.tvude_ik_run(self._p, k, *self._rows(refs, out, start, k))
        return out

    def hold(self, pose: np.ndarray, twist: np.ndarray, accel: np.ndarray, steps: int,
             out: dict | None = None, start: int = 0) -> dict:
        """`steps` steps towards one reference (4 x 4, 6, 6) held still, in C, stopping at
        the IK's fixed point (`state` unchanged by a step: every later step repeats it, its
        results are copied): the same bits as `run` over `steps` copies of it. How many it
        computed is left in `held_steps`."""
        refs = [np.ascontiguousarray(a, dtype=float) for a in (pose, twist, accel)]
        if [a.shape for a in refs] != [(4, 4), (6,), (6,)]:
            raise ValueError("IK hold: one pose (4x4), twist (6) and accel (6)")
        out = self.outputs(steps) if out is None else out
        self.held_steps = int(self.lib.dll.tvude_ik_hold(self._p, steps,
                                                         *self._rows(refs, out, start, steps)))
        return out

    @staticmethod
    def _rows(refs: list, out: dict, start: int, k: int) -> list:
        """The C arguments (addresses): the references, then the output rows
        start .. start+k-1."""
        if start < 0 or start + k > len(out["status"]):
            raise ValueError(f"IK run: rows {start}..{start + k} outside the output arrays")
        rows = [_address(r) for r in refs]
        for f, dtype in _OUT_DTYPES:
            a = out[f]
            if not (a.flags.c_contiguous and a.dtype == dtype):
                raise ValueError(f"IK run: output {f} must be a C-contiguous "
                                 f"{np.dtype(dtype).name} array")
            rows.append(_address(a) + start * a.strides[0])
        return rows

    def outputs(self, k: int) -> dict:
        """Output arrays of `run` for k steps."""
        n = self.lib.n
        return {"q_des": np.empty((k, n)), "qd_des": np.empty((k, n)),
                "qdd_des": np.empty((k, n)), "err": np.empty((k, 6)), "sigma": np.empty(k),
                "status": np.empty(k, dtype=np.uint32)}

    def state(self) -> tuple[bytes, bytes, bytes]:
        """What the next step depends on besides the references and the settings: q, the
        last q̇_des (the acceleration limit, the warm start) and the active set."""
        return self.q.tobytes(), self.qd_des.tobytes(), self.act.tobytes()
