"""Trajectories: Cartesian straight lines, joint-space moves and holds, with smooth time scaling.

```python
line = CartesianLine.from_robot(robot, q0, p_target)          # orientation held
line = CartesianLine(T0, T1, orientation="interpolate", v_max=0.2, profile="trapezoidal")
traj = Trajectory([line, Hold(1.0)])                          # a hold keeps where it arrived
s = traj.sample(0.3)            # CartesianSample: T (4x4), V, A (space twist and its rate)
t, segs = traj.grid(1000.0)     # the control-rate time grid and each step's segment
```

Each segment runs along a path parameter s(t) ∈ [0, 1] with a time scaling: the minimum-jerk
quintic (zero velocity and acceleration at both ends) or a trapezoidal velocity profile. A
Cartesian line moves the tool point on the segment p0 → p1 and the orientation on the SO(3)
geodesic R0 e^{[φ] s}, φ = log(R0ᵀR1), or holds R0. Twists are space twists V = (ω, v) with
[V] = Ṫ T⁻¹, as `robot.jacobian` gives them (v is the velocity of the point at the base
origin: the tool point moves at ṗ = v + ω × p); A = V̇. Units SI. Bad input raises ModelError
with a one-line message.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np
from tvude.codegen.errors import ModelError

PROFILES = ("minimum_jerk", "trapezoidal")
_EYE3 = np.eye(3)
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])  # of a homogeneous pose
MJ_PEAK_VEL, MJ_PEAK_ACC = 1.875, 10 / math.sqrt(3)  # of the quintic, for unit length and time


# -- SO(3) -------------------------------------------------------------------------------------
def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """e^{[φ]} by Rodrigues' formula, with its series near 0."""
    theta = float(np.linalg.norm(phi))
    K = skew(phi)
    if theta < 1e-8:
        return np.eye(3) + K + K @ K / 2
    return np.eye(3) + math.sin(theta) / theta * K + (1 - math.cos(theta)) / theta**2 * K @ K


def _rotations_into(T: np.ndarray, R0: np.ndarray, phi: np.ndarray, s: np.ndarray) -> None:
    """T[:, :3, :3] = R0 e^{[φ s_k]} for every s_k, by Rodrigues' formula with R0 folded into
    its two constant matrices (R0 K, R0 K²): entry by entry, (R0 + sin(θs) R0K) + (1 −
    cos(θs)) R0K², each operation along the samples (no batched 3x3 product). With φ = 0,
    T's entries are left as they are (R0)."""
    theta = float(np.linalg.norm(phi))
    if theta < 1e-12:
        return
    K = skew(phi / theta)
    RK = R0 @ K
    RKK = RK @ K
    a = theta * s
    sa, ca = np.sin(a), 1 - np.cos(a)
    x, y = np.empty_like(sa), np.empty_like(sa)
    for i in range(3):
        for j in range(3):
            np.multiply(sa, RK[i, j], out=x)
            np.add(x, R0[i, j], out=x)
            np.multiply(ca, RKK[i, j], out=y)
            np.add(x, y, out=T[:, i, j])


def _cross(a: list, b: list) -> list:
    """a × b for lists of three component arrays along the samples (contiguous: the
    products run in SIMD), by `_cross`'s formula: (a1 b2 − a2 b1, a2 b0 − a0 b2, a0 b1 −
    a1 b0)."""
    return [a[(k + 1) % 3] * b[(k + 2) % 3] - a[(k + 2) % 3] * b[(k + 1) % 3]
            for k in range(3)]


def so3_log(R: np.ndarray) -> np.ndarray:
    """φ with e^{[φ]} = R, |φ| ≤ π; robust near 0 and π. Not the IK's `codegen.ik.so3_log`
    evaluated in numbers on purpose: that one is branch-free for CasADi's derivatives and
    takes θ = π when sin θ < 1e-6 (an error up to 1e-6 rad); this one is exact there, for
    building paths (tests/test_ik.py checks that the two agree)."""
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = (np.trace(R) - 1) / 2
    s = np.linalg.norm(v) / 2
    theta = math.atan2(s, c)
    if s > 1e-6:
        return theta / (2 * s) * v
    if c > 0:
        return (0.5 + theta**2 / 12) * v
    B = ((R + R.T) / 2 - c * np.eye(3)) / (1 - c)
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / math.sqrt(B[k, k])
    return theta * (axis if axis @ v >= 0 else -axis)


def rotation_angle(R: np.ndarray) -> float:
    return float(np.linalg.norm(so3_log(R)))


def pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(|p_B − p_A|, the angle of R_Aᵀ R_B): how far pose B lies from pose A. Equal poses give
    (0, 0) without the log: R_Aᵀ R_A is exactly symmetric, so its log is exactly 0 anyway."""
    if np.array_equal(A, B):
        return 0.0, 0.0
    return (float(np.linalg.norm(B[:3, 3] - A[:3, 3])),
            rotation_angle(A[:3, :3].T @ B[:3, :3]))


# -- input checks --------------------------------------------------------------------------------
def positive(value: float, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ModelError(f"{what} = {value!r}: not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise ModelError(f"{what} = {value!r}: must be positive and finite")
    return v


def as_pose(T, what: str) -> np.ndarray:
    """A 4x4 homogeneous pose, checked: finite, rotation orthonormal with det +1."""
    a = np.asarray(T, dtype=float)
    if a.shape != (4, 4):
        raise ModelError(f"{what}: a pose is a 4x4 matrix, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ModelError(f"{what}: the pose has NaN or infinite entries")
    R = a[:3, :3]
    if (np.abs(R.T @ R - _EYE3).max() > 1e-6 or _det3(R) < 0
            or np.abs(a[3] - _LAST_ROW).max() > 1e-12):
        raise ModelError(f"{what}: not a rigid transform (rotation not orthonormal, or last row "
                         "not 0 0 0 1)")
    out = a.copy()
    out[3] = _LAST_ROW
    return out


def _det3(R: np.ndarray) -> float:
    """det R of a 3x3 matrix by the triple product (its sign is what `as_pose` asks, and with
    RᵀR within 1e-6 of I, det R is within 1e-5 of ±1: no formula's round-off flips it)."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def as_vector(x, n: int | None, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if n is not None and a.size != n:
        raise ModelError(f"{what}: expected {n} values, got {a.size}")
    if not np.isfinite(a).all():
        raise ModelError(f"{what}: NaN or infinite values")
    return a


# -- time scaling -------------------------------------------------------------------------------
@dataclass(frozen=True)
class MinimumJerk:
    """s(t) = 10τ³ − 15τ⁴ + 6τ⁵, τ = t/T: zero velocity and acceleration at both ends.
    Peak ṡ = 1.875/T, peak |s̈| = 5.77/T²."""

    duration: float

    def __post_init__(self):
        positive(self.duration, "duration")

    @staticmethod
    def fit(sd_max: float, sdd_max: float) -> MinimumJerk:
        """The shortest quintic with ṡ ≤ sd_max and |s̈| ≤ sdd_max (for s ∈ [0, 1])."""
        return MinimumJerk(max(MJ_PEAK_VEL / sd_max, math.sqrt(MJ_PEAK_ACC / sdd_max)))

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T = self.duration
        tau = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        sd = 30 * tau**2 * (1 - tau) ** 2 / T
        sdd = 60 * tau * (1 - tau) * (1 - 2 * tau) / T**2
        return s, sd, sdd


@dataclass(frozen=True)
class Trapezoidal:
    """Constant acceleration sdd_max up to sd_max, cruise, symmetric braking (a triangle when
    the cruise speed is not reached). Acceleration is discontinuous (a jerk impulse)."""

    sd_max: float
    sdd_max: float

    def __post_init__(self):
        positive(self.sd_max, "velocity limit")
        positive(self.sdd_max, "acceleration limit")

    @staticmethod
    def with_duration(duration: float) -> Trapezoidal:
        """The one-third rule: accelerate, cruise and brake for a third of `duration` each."""
        T = positive(duration, "duration")
        return Trapezoidal(1.5 / T, 4.5 / T**2)

    @property
    def _peak(self) -> float:
        return min(self.sd_max, math.sqrt(self.sdd_max))  # a triangle peaks at sqrt(a)

    @property
    def duration(self) -> float:
        v = self._peak
        return 1 / v + v / self.sdd_max

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v, a = self._peak, self.sdd_max
        ta, T = v / a, self.duration
        t = np.clip(np.asarray(t, dtype=float), 0.0, T)
        up, down = t < ta, t > T - ta
        rest = T - t
        s = np.where(up, a * t**2 / 2, np.where(down, 1 - a * rest**2 / 2, v * (t - ta / 2)))
        sd = np.where(up, a * t, np.where(down, a * rest, v))
        sdd = np.where(up, a, np.where(down, -a, 0.0))
        return s, sd, sdd


def time_scaling(profile: str, duration: float | None, lengths, v_max, a_max, what: str):
    """A scaling for a segment: `duration` if given, else the fastest one that keeps every
    length i within its limits v_max[i], a_max[i]."""
    if profile not in PROFILES:
        raise ModelError(f"{what}: profile {profile!r}: choose one of {', '.join(PROFILES)}")
    if duration is not None:
        d = positive(duration, f"{what}: duration")
        return MinimumJerk(d) if profile == "minimum_jerk" else Trapezoidal.with_duration(d)
    L = np.abs(np.asarray(lengths, dtype=float))
    v = np.broadcast_to(np.asarray(v_max, dtype=float), L.shape)
    a = np.broadcast_to(np.asarray(a_max, dtype=float), L.shape)
    for vi in np.concatenate([v, a]):
        positive(vi, f"{what}: a velocity or acceleration limit")
    moving = L > 1e-12
    if not moving.any():
        raise ModelError(f"{what}: start and end coincide: give a duration, or use Hold")
    sd_max = float(np.min(v[moving] / L[moving]))
    sdd_max = float(np.min(a[moving] / L[moving]))
    return MinimumJerk.fit(sd_max, sdd_max) if profile == "minimum_jerk" \
        else Trapezoidal(sd_max, sdd_max)


# -- samples -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CartesianSamples:
    """At times t (N,): poses T (N, 4, 4), space twists V (N, 6) = (ω, v), their rates A."""

    t: np.ndarray
    T: np.ndarray
    V: np.ndarray
    A: np.ndarray

    @property
    def p(self) -> np.ndarray:
        return self.T[:, :3, 3]

    @property
    def pd(self) -> np.ndarray:
        """The tool point's velocity, ṗ = v + ω × p."""
        return self.V[:, 3:] + np.cross(self.V[:, :3], self.p)


@dataclass(frozen=True)
class JointSamples:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


# -- segments ------------------------------------------------------------------------------------
class CartesianLine:
    """A straight line of the tool point from `start` (4x4) to `end` (4x4, or a position:
    orientation held), the orientation interpolated on SO(3) or held.

    Without `duration`, the fastest scaling within v_max [m/s], w_max [rad/s], a_max [m/s²],
    alpha_max [rad/s²] is used."""

    kind = "cartesian"

    def __init__(self, start, end, *, orientation: str = "interpolate",
                 duration: float | None = None, v_max: float = 0.25, w_max: float = 1.0,
                 a_max: float = 1.0, alpha_max: float = 2.0, profile: str = "minimum_jerk"):
        self.start = as_pose(start, "line start")
        end_a = np.asarray(end, dtype=float)
        same_rotation = end_a.shape == (3,)  # a position: the start's rotation, bit for bit
        if same_rotation:
            end_T = self.start.copy()
            end_T[:3, 3] = as_vector(end_a, 3, "line end")
            orientation = "hold" if orientation == "interpolate" else orientation
        else:
            end_T = as_pose(end_a, "line end")
        if orientation not in ("interpolate", "hold"):
            raise ModelError(f"line: orientation {orientation!r}: choose interpolate or hold")
        # body-frame rotation (RᵀR's log is 0 exactly: RᵀR is symmetric, its vee part 0)
        self.phi = np.zeros(3) if same_rotation else so3_log(self.start[:3, :3].T
                                                             @ end_T[:3, :3])
        if orientation == "hold":
            if np.linalg.norm(self.phi) > 1e-9:
                raise ModelError(f"line: orientation='hold' but the end pose is turned by "
                                 f"{np.linalg.norm(self.phi):.3g} rad; give a position or "
                                 "orientation='interpolate'")
            self.phi = np.zeros(3)
        end_T[:3, :3] = self.start[:3, :3] @ so3_exp(self.phi)
        self.end = end_T
        self.orientation = orientation
        self.delta = end_T[:3, 3] - self.start[:3, 3]
        lengths = None if duration is not None else [np.linalg.norm(self.delta),
                                                     np.linalg.norm(self.phi)]
        self.scaling = time_scaling(profile, duration, lengths, [v_max, w_max],
                                    [a_max, alpha_max], "line")

    @staticmethod
    def from_robot(robot, q0, end, **kw) -> CartesianLine:
        """A line from the tool's pose at joint position q0 (the robot's FK, eq. 1)."""
        q = as_vector(q0, robot.n, "q0")
        return CartesianLine(np.asarray(robot.fk(q), dtype=float), end, **kw)

    @property
    def duration(self) -> float:
        return self.scaling.duration

    def sample(self, t) -> CartesianSamples:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s, sd, sdd = self.scaling(t)
        N = t.size
        R0, p0 = self.start[:3, :3], self.start[:3, 3]
        axis = R0 @ self.phi  # the space-frame rotation axis times the angle: constant
        T = np.empty((N, 4, 4))  # every entry is set below (zeros cost a pass more)
        T.reshape(N, 16)[:] = self.start.reshape(16)  # R0 and the last row 0 0 0 1
        _rotations_into(T, R0, self.phi, s)
        # component by component along the samples, into T, V, A's columns: p = p0 + s δ,
        # ω = ṡ axis, α = s̈ axis, ṗ = ṡ δ, p̈ = s̈ δ, V = (ω, ṗ − ω × p), A = (α, p̈ − α × p −
        # ω × ṗ): the operations of the same sums on (3, N) blocks, the same bits, without
        # the blocks' transposed copies into the rows
        V, A = np.empty((N, 6)), np.empty((N, 6))
        p, w, alpha, pd, pdd = [], [], [], [], []
        for i in range(3):  # contiguous (the products below run in SIMD), then copied
            p.append(p0[i] + s * self.delta[i])
            w.append(sd * axis[i])
            alpha.append(sdd * axis[i])
            pd.append(sd * self.delta[i])
            pdd.append(sdd * self.delta[i])
            T[:, i, 3], V[:, i], A[:, i] = p[i], w[i], alpha[i]
        w_p, alpha_p, w_pd = _cross(w, p), _cross(alpha, p), _cross(w, pd)
        for k in range(3):
            V[:, 3 + k] = pd[k] - w_p[k]
            A[:, 3 + k] = pdd[k] - alpha_p[k] - w_pd[k]
        return CartesianSamples(t, T, V, A)


class JointMove:
    """A straight line in joint space from `start` to `end` (rad); without `duration`, the
    fastest scaling within qd_max [rad/s] and qdd_max [rad/s²] (scalars or per joint)."""

    kind = "joint"

    def __init__(self, start, end, *, duration: float | None = None, qd_max=1.0, qdd_max=5.0,
                 profile: str = "minimum_jerk"):
        self.start = as_vector(start, None, "joint move start")
        self.end = as_vector(end, self.start.size, "joint move end")
        self.delta = self.end - self.start
        self.scaling = time_scaling(profile, duration, self.delta, qd_max, qdd_max,
                                    "joint move")

    @property
    def duration(self) -> float:
        return self.scaling.duration

    def with_start(self, start) -> JointMove:
        """The same move (end, time scaling) from another start."""
        out = copy.copy(self)
        out.start = as_vector(start, self.end.size, "joint move start")
        out.delta = self.end - out.start
        return out

    def sample(self, t) -> JointSamples:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s, sd, sdd = self.scaling(t)
        return JointSamples(t, self.start + s[:, None] * self.delta, sd[:, None] * self.delta,
                            sdd[:, None] * self.delta)


class Hold:
    """Stay still for `duration`: at `pose` (4x4), at joint position `q`, or — with neither —
    where the segment before it ends (resolved by `Trajectory`)."""

    def __init__(self, duration: float, *, pose=None, q=None):
        self._duration = positive(duration, "hold: duration")
        if pose is not None and q is not None:
            raise ModelError("hold: give a pose or a joint position, not both")
        self.pose = None if pose is None else as_pose(pose, "hold pose")
        self.q = None if q is None else as_vector(q, None, "hold q")

    @property
    def kind(self) -> str | None:
        return "cartesian" if self.pose is not None else "joint" if self.q is not None else None

    @property
    def duration(self) -> float:
        return self._duration

    @property
    def start(self):
        return self.pose if self.pose is not None else self.q

    end = start

    def resolve(self, previous) -> Hold:
        if self.kind is not None:
            return self
        if previous is None:
            raise ModelError("hold: the first segment must say where to hold (pose= or q=)")
        if previous.kind == "cartesian":  # a pose checked already: copied, not checked again
            out = copy.copy(self)
            out.pose = previous.end.copy()
            return out
        return Hold(self._duration, q=previous.end)

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        z6 = np.zeros((t.size, 6))
        if self.pose is not None:
            return CartesianSamples(t, np.tile(self.pose, (t.size, 1, 1)), z6, z6.copy())
        zq = np.zeros((t.size, self.q.size))
        return JointSamples(t, np.tile(self.q, (t.size, 1)), zq, zq.copy())


Segment = CartesianLine | JointMove | Hold


class Trajectory:
    """Segments one after the other. Neighbours of the same kind must meet (within 1 µm /
    1 µrad); where a joint segment meets a Cartesian one the IK checks it against the FK."""

    def __init__(self, segments):
        segs = list(segments) if not isinstance(segments, CartesianLine | JointMove | Hold) \
            else [segments]
        if not segs:
            raise ModelError("trajectory: no segments")
        out: list = []
        for i, seg in enumerate(segs):
            if not isinstance(seg, CartesianLine | JointMove | Hold):
                raise ModelError(f"trajectory: segment {i + 1} is a {type(seg).__name__}, not "
                                 "a CartesianLine, JointMove or Hold")
            seg = seg.resolve(out[-1] if out else None) if isinstance(seg, Hold) else seg
            if out and out[-1].kind == seg.kind:
                _check_meet(out[-1], seg, i)
            out.append(seg)
        self.segments: tuple = tuple(out)
        self.starts = np.concatenate([[0.0], np.cumsum([s.duration for s in out])])

    @property
    def duration(self) -> float:
        return float(self.starts[-1])

    def segment_at(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0,
                           len(self.segments) - 1))

    def sample(self, t: float):
        """The sample (CartesianSamples or JointSamples, one row) at time t (clipped)."""
        if not math.isfinite(t):
            raise ModelError(f"trajectory: time {t!r} is not finite")
        i = self.segment_at(t)
        local = min(max(t - self.starts[i], 0.0), self.segments[i].duration)
        out = self.segments[i].sample(local)
        return replace(out, t=np.array([t]))

    def grid(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """The control-rate times k/rate, k = 0 … ceil(duration·rate), and each one's segment."""
        rate = positive(rate_hz, "rate_hz")
        count = int(math.ceil(self.duration * rate - 1e-9)) + 1
        t = np.arange(count) / rate
        # step k's segment: #{j: starts[j] ≤ t_k + 1e-12} − 1, counted from the other side
        # (both sorted): the steps before start j are the first `first[j]`, so the count is
        # j + 1 on rows first[j] .. first[j + 1] − 1 (starts[0] = 0: first[0] = 0)
        first = np.searchsorted(t + 1e-12, self.starts, side="left")
        seg = np.repeat(np.arange(first.size), np.diff(first, append=count))
        return t, np.minimum(seg, len(self.segments) - 1, out=seg)

    def sample_segment(self, i: int, t: np.ndarray):
        """Segment i's samples at global times t."""
        seg = self.segments[i]
        out = seg.sample(np.clip(t - self.starts[i], 0.0, seg.duration))
        return replace(out, t=np.asarray(t, dtype=float))


def _check_meet(a, b, i: int) -> None:
    if a.kind == "cartesian":
        gap, turn = pose_distance(a.end, b.start)
        if gap > 1e-6 or turn > 1e-6:
            raise ModelError(f"trajectory: segment {i + 1} starts {gap * 1e3:.3g} mm / "
                             f"{turn * 1e3:.3g} mrad away from where segment {i} ends")
    else:
        if a.end.size != b.start.size:
            raise ModelError(f"trajectory: segment {i + 1} has {b.start.size} joints, segment "
                             f"{i} has {a.end.size}")
        gap = np.abs(a.end - b.start).max()
        if gap > 1e-6:
            raise ModelError(f"trajectory: segment {i + 1} starts {gap:.3g} rad away from where "
                             f"segment {i} ends")
