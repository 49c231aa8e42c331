"""Differential IK as the QP of eq. (2), and the clamping baseline, for the host's motion.

```python
planner = CartesianIK(robot, rate_hz=1000.0)                 # the QP of eq. (2), generated C
plan = planner.run(Trajectory([CartesianLine.from_robot(robot, q0, p1), Hold(0.5)]), q0)
plan.t, plan.q_des, plan.qd_des, plan.qdd_des, plan.status, plan.messages, plan.ok

planner.reset(q0)                                             # or step by step (co-simulation)
q_des, qd_des, qdd_des, status = planner.step(T_ref, V_ref, A_ref)
```

Each step solves min ‖J q̇ − V_des‖² + λ²‖q̇‖² subject to the velocity limits and the position
limits (as a damper, q + q̇Δt never past them) — and, with lower priority, an acceleration
limit (`qdd_max`, default q̇_max / 0.1 s; `np.inf` gives eq. (2) alone) —, V_des = the path's
twist + feedback on the pose error (log map); q̈_des is the QP solution's time derivative along
the path (see `tvude.codegen.ik`). `ClampingIK` is the baseline the paper compares against: the
same damped pseudo-inverse, then the velocity and the position clipped. Both run as one
generated C function through ctypes (`host/motion/ik_library.py`): about 6 400 instructions a
step in C, 3 µs through `step` from Python; `run` loops in C (and over a hold, `tvude_ik_hold`
stops at the IK's fixed point, whose results it copies: the same bits). Setpoints: docs/ik.md.

Degraded cases never give NaN and never pass a limit; they are reported in `Plan.messages`
(and the per-step status bits `STATUS`): an unreachable target (best effort, `TRACKING`), a
singularity (damping, `SINGULAR`), joints held by their limits, a start outside the limits
(the joint is driven back inside, `OUTSIDE`). Bad input raises ModelError (one line).
"""

from __future__ import annotations

from dataclasses import dataclass, field, make_dataclass
from pathlib import Path

import numpy as np
from tvude.codegen.errors import ModelError
from tvude.codegen.ik import BIT, PAR, STATUS, STOP_TIME, default_par
from tvude.codegen.ik import PARAMS as IK_PARAMS
from tvude.codegen.model import Robot

from .ik_library import IKLibrary
from .trajectory import (
    CartesianSamples,
    Hold,
    JointMove,
    JointSamples,
    Trajectory,
    as_vector,
    pose_distance,
    positive,
)

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray, int]  # q_des, qd_des, qdd_des, status
_ZERO6 = np.zeros(6)  # a held reference's twist and twist rate


class ToolPose:
    """`robot.fk` at a numeric q, as a 4x4 array: the same CasADi function evaluated through
    its buffer interface (its values, bit for bit), without the DM conversions that make a
    call ≈ 20× slower. One evaluation at a time (one buffer)."""

    def __init__(self, robot: Robot):
        fk = robot.fk
        sparsity = fk.sparsity_out(0)
        self._buffer, self._evaluate = fk.buffer()
        self._q, self._nz = np.zeros(robot.n), np.zeros(sparsity.nnz())
        self._where = np.array(sparsity.find(), dtype=np.intp)  # column-major positions
        self._buffer.set_arg(0, memoryview(self._q))
        self._buffer.set_res(0, memoryview(self._nz))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        self._q[:] = q
        self._evaluate()
        T = np.zeros(16)  # structural zeros: 0.0, as DM's full() gives them
        T[self._where] = self._nz
        return T.reshape(4, 4).T.copy()


def _constant_tail(s: CartesianSamples) -> int:
    """The first row of the samples' tail of references equal to their last one. Searched
    from the end in blocks doubling in size: a line's tail is a row or two, a hold's all."""
    K = len(s.T)
    refs = (s.T.reshape(K, 16), s.V, s.A)
    end, size = K - 1, 1
    while end > 0:
        lo = max(0, end - size)
        same = np.logical_and.reduce([(x[lo:end] == x[-1]).all(axis=1) for x in refs])
        if not same.all():
            return lo + int(np.flatnonzero(~same)[-1]) + 1
        end, size = lo, 2 * size
    return 0


# the tuning a planner takes: every IK parameter but the period and the mode it sets itself
_OPTION_PARAMS = [p for p in IK_PARAMS if p.name not in ("dt", "mode")]
IKOptions = make_dataclass(
    "IKOptions", [(p.name, int if p.kind == "int" else float, field(default=p.default))
                  for p in _OPTION_PARAMS], frozen=True)
IKOptions.__module__ = __name__
IKOptions.__doc__ = ("Tuning of the IK step (SI units), one field a parameter of "
                     "`tvude.codegen.ik.PARAMS` (its unit, range and role are there).")


def _option_vector(options, dt: float, mode: int) -> np.ndarray:
    """The parameter vector of `options` at period `dt`, checked: a one-line error names the
    option."""
    v = default_par(dt)
    for p in _OPTION_PARAMS:
        value = getattr(options, p.name)
        try:
            v[PAR[p.name]] = float(value)
        except (TypeError, ValueError):
            raise ModelError(f"IK option {p.name} = {value!r}: not a number") from None
    v[PAR["mode"]] = mode
    IK_PARAMS.validate(dict(zip(IK_PARAMS.names, v, strict=True)), "IK option")
    if v[PAR["damping"]] == 0 and v[PAR["lm_damping"]] == 0:
        raise ModelError("IK options: damping and lm_damping are both 0: the QP needs one "
                         "(a 7-joint arm's Hessian is singular without)")
    for name in ("k_pos", "k_rot"):
        if v[PAR[name]] * dt > 1:
            raise ModelError(f"IK option {name} = {v[PAR[name]]:g}/s is above the rate "
                             f"({1 / dt:g} Hz): the feedback would overshoot")
    if v[PAR["limit_tau"]] < dt:
        raise ModelError(f"IK option limit_tau = {v[PAR['limit_tau']]:g} s is below the "
                         f"period {dt:g} s: the position limits could be passed")
    return v


@dataclass
class Plan:
    """The setpoints of a run, one row per control step (t = k/rate)."""

    t: np.ndarray
    q_des: np.ndarray
    qd_des: np.ndarray
    qdd_des: np.ndarray
    status: np.ndarray          # uint32 bits, see STATUS
    err: np.ndarray             # pose error (rot, pos) at q_des, base axes; 0 on joint moves
    sigma: np.ndarray           # smallest singular value estimate (nan on joint moves)
    segment: np.ndarray         # index of the trajectory segment of each step
    messages: list[str] = field(default_factory=list)
    final_error: tuple[float, float] = (0.0, 0.0)   # (m, rad) against the end of the path

    @property
    def ok(self) -> bool:
        """The path's end was reached within tolerance and no step failed."""
        bad = BIT["BAD_INPUT"] | BIT["BAD_OUTPUT"]
        return not (np.bitwise_or.reduce(self.status) & bad) and not any(
            m.startswith("target not reached") for m in self.messages)

    def flags(self) -> list[str]:
        """The status bits that were set at some step."""
        all_ = int(np.bitwise_or.reduce(self.status)) if self.status.size else 0
        return [name for name, bit, _ in STATUS if all_ & bit]


class CartesianIK:
    """The QP IK of eq. (2) at `rate_hz`, with the robot's limits or tighter ones."""

    MODE = 0

    def __init__(self, robot: Robot, rate_hz: float, *, q_min=None, q_max=None, qd_min=None,
                 qd_max=None, qdd_max=None, frame: str | None = None,
                 options: IKOptions | None = None, build_dir=None):
        _check_frame(robot, frame)
        rate = positive(rate_hz, "rate_hz")
        self.robot, self.n, self.rate, self.dt = robot, robot.n, rate, 1.0 / rate
        self.options = options or IKOptions()
        self.q_min, self.q_max, self.qd_min, self.qd_max = self._limits(q_min, q_max, qd_min,
                                                                        qd_max)
        self.qdd_max = self._accel_limit(qdd_max)
        par = _option_vector(self.options, self.dt, self.MODE)
        span = self.q_max - self.q_min
        tight = span <= 2 * par[PAR["limit_margin"]]
        if tight.any():
            j = int(np.argmax(tight))
            raise ModelError(f"joint {robot.joint_names[j]}: position range {span[j]:.3g} rad "
                             f"is not wider than twice the margin {par[PAR['limit_margin']]:g}")
        self.fk = ToolPose(robot)  # the tool's pose at q (eq. 1), numeric
        self.lib = IKLibrary.build(robot, build_dir)
        self.ctx = self.lib.context(np.zeros(self.n))
        self.ctx.par[:] = par
        self.ctx.lim[:] = np.concatenate([self.q_min, self.q_max, self.qd_min, self.qd_max,
                                          self.qdd_max])

    def _accel_limit(self, qdd_max) -> np.ndarray:
        if qdd_max is None:
            return np.maximum(-self.qd_min, self.qd_max) / STOP_TIME
        a = np.asarray(qdd_max, dtype=float).reshape(-1)
        a = np.full(self.n, float(a[0])) if a.size == 1 else a
        if a.size != self.n or np.isnan(a).any() or (a <= 0).any():
            raise ModelError(f"qdd_max: expected {self.n} positive values (inf: no limit)")
        return a

    def _limits(self, q_min, q_max, qd_min, qd_max):
        r, names = self.robot, self.robot.joint_names

        def vec(x, default, what):
            if x is None:
                return np.asarray(default, dtype=float).copy()
            a = np.asarray(x, dtype=float).reshape(-1)
            if a.size == 1:
                a = np.full(self.n, float(a[0]))
            if a.size != self.n:
                raise ModelError(f"{what}: expected {self.n} values, got {a.size}")
            if np.isnan(a).any():
                raise ModelError(f"{what}: NaN for joint {names[int(np.argmax(np.isnan(a)))]}")
            return a

        lo, hi = vec(q_min, r.q_min, "q_min"), vec(q_max, r.q_max, "q_max")
        vhi = vec(qd_max, r.qd_max, "qd_max")
        vlo = vec(qd_min, -vhi, "qd_min")
        for a, b, what in ((lo, hi, "position"), (vlo, vhi, "velocity")):
            bad = a > b
            if bad.any():
                j = int(np.argmax(bad))
                raise ModelError(f"joint {names[j]}: {what} limits min {a[j]:g} > max {b[j]:g}")
        if (vlo > 0).any() or (vhi < 0).any() or not np.isfinite(np.r_[vlo, vhi]).all():
            j = int(np.argmax((vlo > 0) | (vhi < 0) | ~np.isfinite(vlo) | ~np.isfinite(vhi)))
            raise ModelError(f"joint {names[j]}: velocity limits [{vlo[j]:g}, {vhi[j]:g}] must "
                             "be finite and contain 0")
        return lo, hi, vlo, vhi

    # -- step by step ----------------------------------------------------------------------
    def reset(self, q0) -> None:
        """Start (again) at joint position q0, at rest."""
        self.ctx.reset(as_vector(q0, self.n, "q0"))

    @property
    def q(self) -> np.ndarray:
        """The joint position the next step starts from."""
        return self.ctx.q.copy()

    def step(self, pose, twist=None, accel=None) -> StepResult:
        """One control step towards the reference pose (4x4) moving with space twist `twist`
        (ω, v) and twist rate `accel` (default 0). Returns (q_des, qd_des, qdd_des, status):
        views valid until the next step. q advances by the step."""
        c = self.ctx
        try:
            c.pose[...] = pose
            c.twist[...] = 0.0 if twist is None else twist
            c.accel[...] = 0.0 if accel is None else accel
        except (ValueError, TypeError):
            raise ModelError(f"IK step: pose must be 4x4 (got {np.shape(pose)}), twist and accel "
                             "6 values") from None
        status = c.step()
        if status & BIT["BAD_INPUT"]:
            raise ModelError("IK step: NaN or infinite value in the joint position or the "
                             "reference (the arm is held still)")
        return c.q_des, c.qd_des, c.qdd_des, status

    def follow(self, sample: CartesianSamples | JointSamples) -> StepResult:
        """One step on one row of a trajectory sample: `step` for a CartesianSamples; a
        JointSamples row passes through as the setpoint (and the IK continues from it)."""
        if isinstance(sample, JointSamples):
            c = self.ctx
            q = as_vector(sample.q[0], self.n, "joint sample")
            c.q[:], c.q_des[:], c.qd_des[:], c.qdd_des[:] = q, q, sample.qd[0], sample.qdd[0]
            c.act[:] = 0
            return c.q_des, c.qd_des, c.qdd_des, 0
        return self.step(sample.T[0], sample.V[0], sample.A[0])

    # -- whole trajectories ----------------------------------------------------------------
    def run(self, trajectory: Trajectory | list, q0) -> Plan:
        """The setpoints for a whole trajectory from joint position q0, at the control rate."""
        traj = trajectory if isinstance(trajectory, Trajectory) else Trajectory(trajectory)
        q0 = as_vector(q0, self.n, "q0")
        t, seg = traj.grid(self.rate)
        K, n = t.size, self.n
        # every row is written: by the C over a Cartesian segment, below over a joint one
        out = {"q_des": np.empty((K, n)), "qd_des": np.empty((K, n)),
               "qdd_des": np.empty((K, n)), "err": np.empty((K, 6)), "sigma": np.empty(K),
               "status": np.empty(K, dtype=np.uint32)}
        self.reset(q0)
        bounds = np.searchsorted(seg, np.arange(len(traj.segments) + 1))  # seg: sorted
        for i, s in enumerate(traj.segments):
            a, b = int(bounds[i]), int(bounds[i + 1])  # the segment's rows
            if a == b:
                continue
            first = i == 0 or traj.segments[i - 1].kind != "cartesian"
            if isinstance(s, Hold) and s.kind == "cartesian":  # one reference, held
                if first:
                    self._check_start(s.pose, i)
                self.ctx.hold(s.pose, _ZERO6, _ZERO6, b - a, out, a)
                continue
            samples = traj.sample_segment(i, t[a:b])
            if isinstance(samples, CartesianSamples):
                if first:
                    self._check_start(samples.T[0], i)
                self._run_cartesian(samples, out, a)
            else:
                if (isinstance(s, JointMove) and i > 0 and s.start.size == n
                        and traj.segments[i - 1].kind == "cartesian"):
                    s = s.with_start(self.ctx.q)  # from where the IK arrived (no jump)
                    got = s.sample(np.clip(t[a:b] - traj.starts[i], 0.0, s.duration))
                    samples = JointSamples(t[a:b], got.q, got.qd, got.qdd)
                self._joint_segment(samples, i, s)
                out["q_des"][a:b], out["qd_des"][a:b] = samples.q, samples.qd
                out["qdd_des"][a:b] = samples.qdd
                out["err"][a:b], out["sigma"][a:b], out["status"][a:b] = 0.0, np.nan, 0
                nxt = s.end if b < K else samples.q[-1]
                self.ctx.reset(nxt)
        end = traj.segments[-1].end
        plan = Plan(t, out["q_des"], out["qd_des"], out["qdd_des"], out["status"], out["err"],
                    out["sigma"], seg)
        plan.final_error = self._final_error(plan.q_des[-1], end, traj.segments[-1].kind)
        plan.messages = describe(self, plan, q0)
        return plan

    def _run_cartesian(self, s: CartesianSamples, out: dict, start: int) -> None:
        """ctx.run over the samples, into `out`'s rows from `start` on. Over their tail of
        identical references (a hold) ctx.hold, which stops at the first step that leaves the
        IK's state (`IKContext.state`) as it was and copies its results: each later step
        would repeat that one exactly."""
        K = len(s.T)
        tail = _constant_tail(s)
        if tail:
            self.ctx.run(s.T[:tail], s.V[:tail], s.A[:tail], out, start)
        self.ctx.hold(s.T[-1], s.V[-1], s.A[-1], K - tail, out, start + tail)

    def _check_start(self, T: np.ndarray, i: int) -> None:
        gap, turn = pose_distance(self.fk(self.ctx.q), T)
        o = self.options
        if gap > o.tol_pos or turn > o.tol_rot:
            raise ModelError(f"trajectory segment {i + 1} starts {gap * 1e3:.3g} mm / "
                             f"{turn * 1e3:.3g} mrad away from the tool's pose (FK of q): build "
                             "it from there (CartesianLine.from_robot)")

    def _joint_segment(self, s: JointSamples, i: int, seg) -> None:
        if s.q.shape[1] != self.n:
            raise ModelError(f"trajectory segment {i + 1}: {s.q.shape[1]} joints, the robot "
                             f"has {self.n}")
        gap = np.abs(s.q[0] - self.ctx.q).max()
        if gap > 1e-6:
            raise ModelError(f"trajectory segment {i + 1} (joint move) starts {gap:.3g} rad "
                             "away from where the arm is")
        names = self.robot.joint_names
        for j in range(self.n):
            for value, lo, hi, what in (
                    (s.q[:, j], self.q_min[j], self.q_max[j], "position"),
                    (s.qd[:, j], self.qd_min[j], self.qd_max[j], "velocity")):
                if value.min() < lo - 1e-12 or value.max() > hi + 1e-12:
                    extreme = value.max() if value.max() > hi else value.min()
                    raise ModelError(f"trajectory segment {i + 1} (joint move): joint "
                                     f"{names[j]} reaches {what} {extreme:.4g}, outside "
                                     f"[{lo:.4g}, {hi:.4g}]")

    def _final_error(self, q, end, kind) -> tuple[float, float]:
        return pose_distance(self.fk(q), self.fk(end) if kind == "joint" else end)


def _check_frame(robot: Robot, frame: str | None) -> None:
    """The IK moves the robot's tip link; another frame is an error that says what to do."""
    if frame is None or frame == robot.tip_link:
        return
    from tvude.codegen.urdf import read_urdf

    links = list(read_urdf(robot.urdf_path).links)
    where = Path(robot.urdf_path).name
    if frame not in links:
        raise ModelError(f"{where}: unknown frame {frame!r} (links: {', '.join(links)})")
    raise ModelError(f"{where}: frame {frame!r} is not the robot's tip link "
                     f"{robot.tip_link!r}: load the robot with tip_link={frame!r}")


class ClampingIK(CartesianIK):
    """The baseline: the same damped pseudo-inverse with the same feedback, then q̇ clipped to
    its limits and q to its range — from outside it, to no further out — ("common numerical IK
    which simply clamps the result", section II); q̈_des is the backward difference of q̇_des,
    q_des integrates by Euler."""

    MODE = 1


# -- messages ------------------------------------------------------------------------------------
def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) row ranges where mask is true."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _joints(names: list[str]) -> str:
    return ("joint " if len(names) == 1 else "joints ") + ", ".join(names)


def _span(t: np.ndarray, a: int, b: int) -> str:
    return f"t = {t[a]:.3f}–{t[b - 1]:.3f} s"


def describe(ik: CartesianIK, plan: Plan, q0: np.ndarray) -> list[str]:
    """Plain-language report of what the status bits say, one line each."""
    msgs: list[str] = []
    names, t, st = ik.robot.joint_names, plan.t, plan.status
    seen = int(np.bitwise_or.reduce(st)) if st.size else 0  # the bits set at some step

    def runs(bit: str) -> list[tuple[int, int]]:
        """The row ranges where `bit` is set (not looked for when it never is)."""
        return _intervals((st & BIT[bit]).astype(bool)) if seen & BIT[bit] else []

    margin = ik.options.limit_margin
    outside = (q0 < ik.q_min) | (q0 > ik.q_max)
    if outside.any():
        j = int(np.argmax(outside))
        back = np.flatnonzero(~(st & BIT["OUTSIDE"]).astype(bool))
        when = f"back inside at t = {t[back[0]]:.3f} s" if back.size else "still outside at the end"
        msgs.append(f"start outside the position limits: joint {names[j]} at {q0[j]:.4g} rad, "
                    f"limits [{ik.q_min[j]:.4g}, {ik.q_max[j]:.4g}]; driven back at most at its "
                    f"velocity limit, {when}")
    for a, b in runs("POS_LIMIT"):
        q = plan.q_des[a:b]
        near = np.minimum(q - ik.q_min, ik.q_max - q).min(0)
        joints = [names[j] for j in np.flatnonzero(near < 0.2 + margin)] or ["?"]
        msgs.append(f"{_span(t, a, b)}: {_joints(joints)} slowed by the position limit")
    for a, b in runs("VEL_LIMIT"):
        qd = plan.qd_des[a:b]
        at = ((qd >= ik.qd_max * (1 - 1e-9)) | (qd <= ik.qd_min * (1 - 1e-9))).any(0)
        joints = [names[j] for j in np.flatnonzero(at)] or ["?"]
        msgs.append(f"{_span(t, a, b)}: {_joints(joints)} at the velocity limit")
    for a, b in runs("SINGULAR"):
        msgs.append(f"{_span(t, a, b)}: near a singularity (smallest singular value down to "
                    f"{np.nanmin(plan.sigma[a:b]):.2g}); damped")
    for a, b in runs("TRACKING"):
        e = plan.err[a:b]
        msgs.append(f"{_span(t, a, b)}: path not followed, pose error up to "
                    f"{np.linalg.norm(e[:, 3:], axis=1).max() * 1e3:.3g} mm / "
                    f"{np.linalg.norm(e[:, :3], axis=1).max() * 1e3:.3g} mrad")
    for bit, text in (("MAXITER", "the QP hit its iteration cap (best feasible point used)"),
                      ("BAD_OUTPUT", "the IK step failed numerically (the arm was held still)")):
        if not seen & BIT[bit]:
            continue
        rows = np.flatnonzero(st & BIT[bit])
        if rows.size:
            msgs.append(f"{text} at {rows.size} steps, first at t = {t[rows[0]]:.3f} s")
    ep, er = plan.final_error
    if ep > ik.options.tol_pos or er > ik.options.tol_rot:
        why = ("a joint limit blocks it" if st[-1] & BIT["POS_LIMIT"] else
               "it may be outside the workspace" if st[-1] & BIT["SINGULAR"] else
               "the path was too fast or blocked")
        msgs.append(f"target not reached: {ep * 1e3:.3g} mm / {er * 1e3:.3g} mrad away at the "
                    f"end ({why}); best effort")
    return msgs
