"""Velocity gains against the sampled loop's stability limit: check and derive.

Every velocity gain G (PD's K_d, TvUDE's κ_max, UDE's κ) must satisfy, over the workspace and
the payload range (`codegen/stability.py` for γ_c),

    γ = T · max_{q, payload} λ_max(M(q)⁻¹ G) ≤ margin · γ_c(T, delay, velocity filter, k, η).

In the inertia gain form (`gain_form = "inertia"`, K = M̂(q) Λ) the matrix is M(q)⁻¹ M̂(q) Λ:
Λ with the nominal model, smaller with a payload the model lacks.

Derivation (`derive_gains`, what `tvude gains derive` writes and what the experiments use where
the config gives no gains):
- the UDE filter's k as short as the loop allows while the estimator takes at most half of the
  stability budget, γ_c(k) ≥ `K_BUDGET` · γ_c(k → ∞) (a faster filter follows friction and
  payload more closely, and lowers γ_c);
- per joint an inertia scale W_i, the smallest effective inertia the joint shows,
  min_q 1/(M(q)⁻¹)_ii (the coupling between joints lowers it below M_ii); in the inertia form
  W = 1;
- κ_max = c W with c the largest factor that meets the bound, κ_min = κ_max / 3;
- K_d = c_PD W at PD's own bound, K_p = η K_d (the paper's ratio: the same stiffness as −κ S);
- λ lets κ cross from κ_min to κ_max in `T_RISE` when |s| = η · `E_REF`, and σ = 1/(λ `T_RELAX`)
  brings it back to κ_min with time constant `T_RELAX` once |s| is small.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ModelError
from .model import Robot
from .params import ControllerParams, controller_params
from .stability import Loop, critical_filter_gain, critical_gamma

GAIN_FORMS = ("diagonal", "inertia")
DEFAULT_MARGIN = 0.5       # a gain margin of 2 (6 dB): the classical requirement
DEFAULT_PAYLOADS = (0.0, 1.0)  # kg at the tip, the paper's payload range
DEFAULT_DELAY = 1          # samples: what a CAN round trip costs
T_RISE = 0.1               # s, κ_min → κ_max at |s| = η E_REF
E_REF = 1e-3               # rad, the error the adaptation answers in T_RISE
T_RELAX = 0.2              # s, κ back to κ_min once |s| ≈ 0
KAPPA_MIN_FRACTION = 1 / 3
K_BUDGET = 0.5             # the UDE filter may lower γ_c to this fraction of its k → ∞ value
PAYLOAD_COM = (0.0, 0.0, 0.05)  # m, tip frame: the plant's default payload
RANDOM_POSES = 200


@dataclass(frozen=True)
class StabilitySettings:
    """What the bound is computed for: the rate, the delay, the drive's velocity filter, the
    margin and the payloads (config ``[stability]``; CLI options override)."""

    rate: float = 1000.0
    delay: int = DEFAULT_DELAY
    velocity_filter: float = 0.002
    margin: float = DEFAULT_MARGIN
    payloads: tuple[float, ...] = DEFAULT_PAYLOADS
    gain_form: str = "diagonal"

    def __post_init__(self):
        check_settings(self)

    @property
    def T(self) -> float:
        return 1.0 / self.rate


def check_settings(s: StabilitySettings) -> None:
    if not (isinstance(s.rate, int | float) and math.isfinite(s.rate) and s.rate > 0):
        raise ModelError(f"rate = {s.rate} Hz must be a positive number")
    if isinstance(s.delay, bool) or not isinstance(s.delay, int) or not 0 <= s.delay <= 16:
        raise ModelError(f"delay = {s.delay!r} steps must be a whole number in 0..16")
    if not (math.isfinite(s.velocity_filter) and s.velocity_filter >= 0):
        raise ModelError(f"velocity_filter = {s.velocity_filter} s must be non-negative")
    if not (isinstance(s.margin, int | float) and math.isfinite(s.margin)
            and 0 < s.margin <= 1):
        raise ModelError(f"margin = {s.margin} must be in (0, 1] (a fraction of γ_c)")
    if not s.payloads or not all(math.isfinite(m) and m >= 0 for m in s.payloads):
        raise ModelError(f"payloads = {list(s.payloads)} kg must be non-negative numbers")
    if s.gain_form not in GAIN_FORMS:
        raise ModelError(f"gain_form = '{s.gain_form}' (known: {', '.join(GAIN_FORMS)})")


def stability_settings(robot: Robot, rate: float | None = None, delay: int | None = None,
                       margin: float | None = None, velocity_filter: float | None = None
                       ) -> StabilitySettings:
    """The config's ``[stability]`` (margin, payloads, delay_steps), ``[controller]`` rate and
    gain_form, and ``[plant] velocity_filter``, overridden by what is given."""
    cfg = robot.config
    table, where = cfg.table("stability", ("margin", "payloads", "delay_steps"))
    table = dict(table)
    ctl = cfg.sections.get("controller", {})
    plant = cfg.sections.get("plant", {})
    source = f"{cfg.path}: " if cfg.path else ""
    given = {"rate": rate, "delay": delay, "margin": margin, "velocity_filter": velocity_filter}
    if rate is None and "rate" not in ctl and "T" in ctl:
        T = ctl["T"]
        if isinstance(T, bool) or not isinstance(T, int | float) or not T > 0:
            raise ModelError(f"{source}[controller]: T = {T!r} must be a positive number (s)")
        rate = 1.0 / T
    payloads = table.get("payloads", DEFAULT_PAYLOADS)
    if not isinstance(payloads, list | tuple) or not all(
            isinstance(m, int | float) and not isinstance(m, bool) for m in payloads):
        raise ModelError(f"{where}: payloads = {payloads!r} must be a list of masses (kg)")
    where_of = {"rate": "[controller] rate", "delay": "[stability] delay_steps",
                "margin": "[stability] margin", "velocity_filter": "[plant] velocity_filter",
                "payloads": "[stability] payloads", "gain_form": "[controller] gain_form"}
    flag_of = {"rate": "--rate", "delay": "--delay-steps", "margin": "--margin",
               "velocity_filter": "velocity_filter"}
    if rate is None:
        rate = ctl.get("rate", 1000.0)
    values = dict(
        rate=rate,
        delay=table.get("delay_steps", DEFAULT_DELAY) if delay is None else delay,
        velocity_filter=(plant.get("velocity_filter", 0.002) if velocity_filter is None
                         else velocity_filter),
        margin=table.get("margin", DEFAULT_MARGIN) if margin is None else margin,
        payloads=tuple(payloads),
        gain_form=ctl.get("gain_form", "diagonal"))
    try:
        return StabilitySettings(**values)
    except (TypeError, ModelError) as exc:
        field_ = str(exc).split(" ", 1)[0]
        if given.get(field_) is not None:
            raise ModelError(f"{flag_of[field_]}: {exc}") from None
        raise ModelError(f"{source}{where_of.get(field_, '[stability]')}: {exc}") from None


# -- the workspace -----------------------------------------------------------------------------

def workspace_poses(robot: Robot, seed: int = 0) -> np.ndarray:
    """Poses the bound is taken over (rows): every joint but the first (M never depends on it)
    at its lower limit, the middle and its upper limit — the stretched and folded extremes —
    for up to 7 joints, the config's stretched pose, q = 0, and `RANDOM_POSES` seeded samples."""
    n = robot.n
    lo = np.where(np.isfinite(robot.q_min), robot.q_min, -math.pi)
    hi = np.where(np.isfinite(robot.q_max), robot.q_max, math.pi)
    poses = [np.zeros(n)]
    stretched = robot.config.sections.get("robot", {}).get("stretched_pose")
    if stretched is not None and len(stretched) == n:
        poses.append(np.asarray(stretched, dtype=float))
    if n - 1 <= 6:
        levels = [(lo[i], 0.5 * (lo[i] + hi[i]), hi[i]) for i in range(1, n)]
        poses += [np.array((0.0, *c)) for c in itertools.product(*levels)]
    rng = np.random.default_rng(seed)
    poses += list(rng.uniform(lo, hi, size=(RANDOM_POSES, n)))
    Q = np.array(poses)
    Q[:, 0] = 0.0
    return np.clip(Q, lo, hi)


@dataclass
class Workspace:
    """M(q) of the true arm (with each payload) and of the nominal model, at every pose."""

    robot: Robot
    poses: np.ndarray
    payloads: tuple[float, ...]
    M_true: np.ndarray = field(init=False)   # (payloads × poses, n, n)
    M_nom: np.ndarray = field(init=False)    # (payloads × poses, n, n): M̂ at the same pose
    M_inv: np.ndarray = field(init=False)
    M_inv_M_nom: np.ndarray = field(init=False)
    M_nom_inv: np.ndarray = field(init=False)
    labels: list = field(init=False)         # (payload, pose index) of each row

    def __post_init__(self):
        Q = self.poses.T
        P = len(self.poses)
        nominal = _batched_M(self.robot, Q, P)
        trues, labels = [], []
        for m in self.payloads:
            arm = self.robot if m == 0 else self.robot.with_payload(m, com=PAYLOAD_COM)
            trues.append(nominal if m == 0 else _batched_M(arm, Q, P))
            labels += [(m, i) for i in range(P)]
        self.M_true = np.concatenate(trues)
        self.M_nom = np.concatenate([nominal] * len(self.payloads))
        self.labels = labels
        self.M_inv = np.linalg.inv(self.M_true)
        self.M_inv_M_nom = self.M_inv @ self.M_nom
        self.M_nom_inv = np.linalg.inv(nominal)  # one row a pose, no payload

    def effective_inertia(self) -> np.ndarray:
        """min over the workspace (no payload) of 1/(M⁻¹)_ii per joint."""
        return 1.0 / np.max(np.diagonal(self.M_nom_inv, axis1=1, axis2=2), axis=0)

    def gamma(self, T: float, G: np.ndarray, form: str) -> tuple[float, int, np.ndarray]:
        """(γ = T max λ_max(M⁻¹ G'), the row where it peaks, that mode's shape) with
        G' = diag(G) (diagonal form) or M̂ diag(G) (inertia form)."""
        G = np.asarray(G, dtype=float)
        if form == "diagonal":
            sq = np.sqrt(G)
            A = sq[None, :, None] * self.M_inv * sq[None, None, :]
            w, v = np.linalg.eigh(A)
            lam, vec = w[:, -1], v[:, :, -1]
        else:
            A = self.M_inv_M_nom * G[None, None, :]
            w, v = np.linalg.eig(A)
            idx = np.argmax(w.real, axis=1)
            lam = w.real[np.arange(len(w)), idx]
            vec = np.abs(v[np.arange(len(w)), :, idx])
        row = int(np.argmax(lam))
        return float(T * lam[row]), row, np.abs(vec[row])


def _batched_M(robot: Robot, Q: np.ndarray, count: int) -> np.ndarray:
    flat = np.asarray(robot.M.map(count)(Q), dtype=float)  # n × (n·count)
    n = robot.n
    return flat.reshape(n, count, n).transpose(1, 0, 2)


# -- the check -----------------------------------------------------------------------------

@dataclass(frozen=True)
class GainCheck:
    """One velocity gain against its bound."""

    gain: str            # "kd", "kappa_max", "kappa"
    law: str             # the loop it is checked in: "pd" or "ude"
    gamma: float         # T max λ_max(M⁻¹ G) over the workspace
    gamma_c: float       # the loop's critical γ
    limit: float         # margin · γ_c
    joint: int           # the joint that dominates the critical mode
    pose: tuple          # where γ peaks
    payload: float
    values: tuple        # the gains per joint
    safe: tuple          # per joint: the largest value, the others fixed (or scaled alike)

    @property
    def ok(self) -> bool:
        return self.gamma <= self.limit * (1 + 1e-9)


@dataclass(frozen=True)
class StabilityReport:
    settings: StabilitySettings
    checks: tuple[GainCheck, ...]
    filter_ratio: float   # T/k of the UDE
    filter_limit: float   # the largest T/k stable at κ_max's γ
    joint_names: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks) and self.filter_ratio <= self.filter_limit

    def failure(self) -> str | None:
        """The one line that names what is unsafe, or None."""
        for c in self.checks:
            if not c.ok:
                j = c.joint
                pose = "[" + ", ".join(f"{v:.2f}" for v in c.pose) + "]"
                return (f"unsafe gain {c.gain}[{self.joint_names[j]}] = {c.values[j]:.4g}: "
                        f"γ = {c.gamma:.3f} > {self.settings.margin:g} × γ_c {c.gamma_c:.3f} "
                        f"at q = {pose} rad, payload {c.payload:g} kg "
                        f"({self.settings.rate:g} Hz, {self.settings.delay} steps delay); "
                        f"largest safe {c.gain}[{self.joint_names[j]}] = "
                        f"{c.values[j] * c.limit / c.gamma:.4g} (all {c.gain} scaled alike)")
        if self.filter_ratio > self.filter_limit:
            return (f"unsafe UDE filter: T/k = {self.filter_ratio:.4f} > {self.filter_limit:.4f}"
                    f" ({self.settings.rate:g} Hz, {self.settings.delay} steps delay); raise k "
                    f"to at least {self.settings.T / self.filter_limit:.4g} s")
        return None


def sampled_loop(s: StabilitySettings, p: ControllerParams, law: str,
                 kp_per_kd: float | None = None) -> Loop:
    """The mode's loop for `p`; PD's K_p/K_d is the largest of `p`'s unless given."""
    if law == "pd" and kp_per_kd is None:
        kp_per_kd = float(np.max(p["kp"] / np.maximum(p["kd"], 1e-300)))
    return Loop(T=s.T, delay=s.delay, velocity_filter=s.velocity_filter,
                k=float(np.min(p["k"])), eta=float(np.max(p["eta"])), law=law,
                kp_per_kd=kp_per_kd if law == "pd" else 0.0)


def _largest_safe(ws: Workspace, T: float, G: np.ndarray, form: str, limit: float,
                  j: int) -> float:
    """The largest G_j meeting γ ≤ limit with the other gains fixed (γ grows with G_j)."""
    def gamma_at(x: float) -> float:
        H = G.copy()
        H[j] = x
        return ws.gamma(T, H, form)[0]

    others = G.copy()
    others[j] = 0.0
    if ws.gamma(T, others, form)[0] > limit:
        return 0.0
    lo, hi = 0.0, max(G[j], 1e-9)
    while gamma_at(hi) <= limit:
        lo, hi = hi, 2 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gamma_at(mid) <= limit else (lo, mid)
    return lo


def check_gains(robot: Robot, p: ControllerParams, s: StabilitySettings,
                ws: Workspace | None = None, per_joint: bool = False) -> StabilityReport:
    """Every velocity gain of `p` against the sampled loop's bound (module docstring).
    `per_joint`: also each joint's largest safe value with the others fixed (a bisection per
    joint and gain: for the report, not for the check)."""
    ws = ws or Workspace(robot, workspace_poses(robot), s.payloads)
    checks = []
    gamma_c = {law: critical_gamma(sampled_loop(s, p, law)) for law in ("pd", "ude")}
    for gain, law in (("kd", "pd"), ("kappa_max", "ude"), ("kappa", "ude")):
        form = "diagonal" if gain == "kd" else s.gain_form
        G = np.array(p[gain], dtype=float)
        gamma, row, shape = ws.gamma(s.T, G, form)
        limit = s.margin * gamma_c[law]
        share = shape**2 * np.maximum(G, 1e-300)
        joint = int(np.argmax(share))
        payload, pose = ws.labels[row]
        safe = tuple(_largest_safe(ws, s.T, G, form, limit, j) if per_joint
                     else G[j] * limit / gamma for j in range(robot.n))
        checks.append(GainCheck(gain, law, gamma, gamma_c[law], limit, joint,
                                tuple(float(v) for v in ws.poses[pose]), payload,
                                tuple(float(v) for v in G), safe))
    k_gamma = next(c.gamma for c in checks if c.gain == "kappa_max")
    loop = sampled_loop(s, p, "ude")
    return StabilityReport(s, tuple(checks), s.T / loop.k,
                           critical_filter_gain(loop, k_gamma), tuple(robot.joint_names))


def require_safe(robot: Robot, p: ControllerParams, s: StabilitySettings) -> StabilityReport:
    report = check_gains(robot, p, s)
    line = report.failure()
    if line:
        raise ModelError(line)
    return report


# -- derivation --------------------------------------------------------------------------------

VELOCITY_GAINS = ("k", "kappa", "kappa_max", "lam", "sigma", "kp", "kd")


def derive_k(s: StabilitySettings, eta: float) -> float:
    """The shortest UDE filter time constant with γ_c(k) ≥ K_BUDGET · γ_c(k → ∞)."""
    base = Loop(T=s.T, delay=s.delay, velocity_filter=s.velocity_filter, k=1e6, eta=eta)
    target = K_BUDGET * critical_gamma(base)
    lo, hi = 0.5 * s.T, 10.0
    for _ in range(40):  # geometric bisection: k spans decades
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if critical_gamma(replace(base, k=mid), tol=1e-3) >= target \
            else (mid, hi)
    return hi


def derive_gains(robot: Robot, s: StabilitySettings, base: ControllerParams | None = None,
                 ws: Workspace | None = None) -> ControllerParams:
    """Safe gains for the rate, delay and margin of `s` (module docstring); the other
    parameters (k, η, f_c, …) from `base` (default: the config's)."""
    p = (base or controller_params(robot)).copy()
    p["T"] = s.T
    if not _given(robot, "k"):
        p["k"] = derive_k(s, float(np.max(p["eta"])))
    ws = ws or Workspace(robot, workspace_poses(robot), s.payloads)
    W = ws.effective_inertia() if s.gain_form == "diagonal" else np.ones(robot.n)
    W_pd = ws.effective_inertia()
    unit = ws.gamma(s.T, W, s.gain_form)[0]
    unit_pd = ws.gamma(s.T, W_pd, "diagonal")[0]
    c = s.margin * critical_gamma(sampled_loop(s, p, "ude")) / unit
    eta = np.asarray(p["eta"])
    # PD's K_p = η K_d, joint by joint: the loop's shape is the largest ratio, η
    c_pd = s.margin * critical_gamma(sampled_loop(s, p, "pd", float(np.max(eta)))) / unit_pd
    kappa_max = c * W
    kappa = KAPPA_MIN_FRACTION * kappa_max
    s_ref = eta * E_REF
    lam = (kappa_max - kappa) / (T_RISE * s_ref)
    p["kappa_max"] = kappa_max
    p["kappa"] = kappa
    p["lam"] = lam
    p["sigma"] = 1.0 / (lam * T_RELAX)
    p["kd"] = c_pd * W_pd
    p["kp"] = eta * p["kd"]
    p.validate("derived gains")
    return p


@dataclass(frozen=True)
class PDStiffness:
    """PD's stiffest design at the margins of `s` (`stiffest_pd`): K_p/K_d = `ratio`, the
    mode's velocity gain γ = T K_d/M and the stiffness T² K_p/M = ratio · T · γ; against
    the derivation's K_p = η K_d (`eta_gamma` at the ratio η): `gain` times stiffer."""

    ratio: float
    gamma: float
    eta: float
    eta_gamma: float

    @property
    def stiffness(self) -> float:
        return self.ratio * self.gamma

    @property
    def gain(self) -> float:
        return self.stiffness / (self.eta * self.eta_gamma)


def _pd_gamma(s: StabilitySettings, ratio: float) -> float:
    """The largest PD γ at K_p/K_d = ratio within both margins, 0 if none: the gain margin
    (γ ≤ margin · γ_c at the delay) and a step of delay more (stable for every γ' ≤ γ: a
    lighter mode, a payload, is at a lower γ, and a high ratio is unstable at low gains
    with delay)."""
    from .stability import spectral_radius

    loop = Loop(T=s.T, delay=s.delay, velocity_filter=s.velocity_filter, law="pd",
                kp_per_kd=ratio)
    later = replace(loop, delay=s.delay + 1)
    g = min(s.margin * critical_gamma(loop, tol=1e-4), critical_gamma(later, tol=1e-4))
    if g <= 0 or any(spectral_radius(later, x) >= 1.0 for x in np.geomspace(1e-3, g, 24)):
        return 0.0
    return g


def stiffest_pd(s: StabilitySettings, eta: float) -> PDStiffness:
    """The ratio K_p/K_d that makes PD stiffest (T² K_p/M largest: the error Δg/K_p of a
    load the model lacks is smallest) within the gain margin and a step of delay margin, by
    a geometric grid then golden-section refinement on ratio · γ(ratio)."""
    ratios = np.geomspace(1.0, 0.5 / s.T, 48)   # to 1/(2T): the PD zero at the Nyquist rate
    stiff = [r * _pd_gamma(s, r) for r in ratios]
    i = int(np.argmax(stiff))
    lo, hi = ratios[max(i - 1, 0)], ratios[min(i + 1, len(ratios) - 1)]
    phi = (math.sqrt(5) - 1) / 2
    for _ in range(30):
        a, b = hi - phi * (hi - lo), lo + phi * (hi - lo)
        if a * _pd_gamma(s, a) >= b * _pd_gamma(s, b):
            hi = b
        else:
            lo = a
    r = 0.5 * (lo + hi)
    eta_loop = Loop(T=s.T, delay=s.delay, velocity_filter=s.velocity_filter, law="pd",
                    kp_per_kd=eta)
    return PDStiffness(float(r), _pd_gamma(s, r), eta, s.margin * critical_gamma(eta_loop))


def _given(robot: Robot, key: str) -> bool:
    return key in robot.config.sections.get("controller", {})


def controller_gains(robot: Robot, s: StabilitySettings) -> ControllerParams:
    """The controller's parameters at the rate of `s`: the config's ``[controller]`` values,
    with every velocity gain it does not give derived for `s`; checked against the bound."""
    table = robot.config.sections.get("controller", {})
    given = {k for k in table if k in VELOCITY_GAINS}
    p = controller_params(robot)
    p["T"] = s.T
    if len(given) < len(VELOCITY_GAINS):
        derived = derive_gains(robot, s, p)
        for key in VELOCITY_GAINS:
            if key not in given:
                p[key] = derived[key]
    where = f"{robot.config.path}: [controller]" if robot.config.path else "[controller]"
    p.validate(where)
    require_safe(robot, p, s)
    return p
