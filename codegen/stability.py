"""The sampled loop's stability limit: the critical γ_c of one mode of the discrete loop.

The continuous-time proof of eqs. (18)–(19) bounds no gain; the sampled loop bounds every
velocity gain. Linearised about a pose at rest with the nominal model equal to the plant, every
term of the controllers is either proportional to K (−K S, −K_d ė, −K_p e) or to M (M ż, and
the UDE's P = M q̇ of eq. 6), so the loop splits exactly into the modes of the generalised
eigenproblem K φ = μ M φ. Each mode is a unit inertia under a velocity gain μ, and the loop is
stable only while γ = T μ stays below γ_c. Over the arm the limit reads

    T · max_q λ_max(M(q)⁻¹ K) ≤ margin · γ_c(T, delay, filter, k, η)      (codegen/gains.py)

One mode's loop, sample by sample, exactly as the co-simulation and the firmware run it:
  sensor    q_m[j] = x(t_j); v_raw[j] = (q_m[j] − q_m[j−1]) / T (the drive's difference);
            v_f[j] = v_f[j−1] + α (v_raw[j] − v_f[j−1]), α = T / (t_f + T) (the drive's filter,
            `velocity_filter` of the plant); both delayed by `delay` whole samples;
  control   TvUDE/UDE, eqs. (9)–(11), (16), (17) with the discretisation of `ude.py`:
            S = v + η e, d̂ = (P − P_f)/k + H_f − τ_f, u = −μ S − d̂ + ż (per unit inertia), or
            PD: u = −μ_p e − μ v;
  plant     u held over the period (zero-order hold): x⁺ = x + T v + T²/2 u, v⁺ = v + T u.
The matrix of that linear map is built by running the step on unit vectors; the loop is stable
while its spectral radius is below one. Quantisation and friction are not linear and not in
the model: friction damps, quantisation adds a bounded limit cycle (docs/stability.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ModelError

LAWS = ("ude", "pd")  # TvUDE's loop at a gain κ is UDE's at that gain: κ_max bounds it
GAMMA_SEARCH_MAX = 4.0
# the search starts here: at γ → 0 the position mode's poles tend to 1 and round-off decides
GAMMA_MIN = 1e-2


@dataclass(frozen=True)
class Loop:
    """The settings that shape one mode's sampled loop."""

    T: float                 # s, sample time
    delay: int = 0           # whole samples between the sensor and the torque
    velocity_filter: float = 0.0  # s, the drive's velocity low-pass (0: plain difference)
    k: float = 0.05          # s, UDE filter time constant
    eta: float = 10.0        # 1/s, S = ė + η e
    law: str = "ude"         # "ude" (TvUDE, UDE) or "pd"
    kp_per_kd: float = 10.0  # 1/s, PD: K_p = kp_per_kd · K_d

    def __post_init__(self):
        check_loop(self)

    @property
    def alpha(self) -> float:
        return self.T / (self.velocity_filter + self.T)


def check_loop(loop: Loop) -> None:
    for name in ("T", "k"):
        v = getattr(loop, name)
        if not (math.isfinite(v) and v > 0):
            raise ModelError(f"stability: {name} = {v} must be positive")
    for name in ("velocity_filter", "eta", "kp_per_kd"):
        v = getattr(loop, name)
        if not (math.isfinite(v) and v >= 0):
            raise ModelError(f"stability: {name} = {v} must be finite and non-negative")
    if isinstance(loop.delay, bool) or not isinstance(loop.delay, int) or loop.delay < 0:
        raise ModelError(f"stability: delay = {loop.delay!r} must be a whole number of samples "
                         ">= 0")
    if loop.law not in LAWS:
        raise ModelError(f"stability: unknown law '{loop.law}' (known: {', '.join(LAWS)})")


def _size(loop: Loop) -> int:
    return 8 + 2 * loop.delay  # x, v, q_prev, v_f, P_f, P_prev, τ_f, τ_prev, history


def _step(loop: Loop, s: np.ndarray, gamma: float) -> np.ndarray:
    """One sample of the linear loop: state s → next state (the layout of `_size`)."""
    return _sample(loop, s, gamma)[0]


def _sample(loop: Loop, s: np.ndarray, gamma: float, noise: float = 0.0
            ) -> tuple[np.ndarray, float]:
    """One sample: (next state, the d̂ computed in it); `noise` is added to the measured
    position (the encoder's error), not to the plant's."""
    T, d = loop.T, loop.delay
    mu = gamma / T
    x, v, q_prev, v_f, P_f, P_prev, tau_f, tau_prev = s[:8]
    hist = s[8:].reshape(d, 2) if d else np.zeros((0, 2))
    q_m = x + noise
    v_f = v_f + loop.alpha * ((q_m - q_prev) / T - v_f)
    newest = np.array([q_m, v_f])
    seen = np.vstack([newest, hist])  # seen[i]: the measurement of i samples ago
    e, ed = seen[d]
    if loop.law == "pd":
        u = -loop.kp_per_kd * mu * e - mu * ed
        P_f_n = P_n = tau_f_n = d_hat = 0.0  # no estimator: its states stay at rest
    else:
        x_k = T / loop.k
        one_minus_a = -math.expm1(-x_k)
        a = 1.0 - one_minus_a
        b0 = 1.0 - one_minus_a / x_k
        b1 = one_minus_a / x_k - a
        P = ed  # P = M q̇ per unit inertia; H = 0 about a pose at rest (gravity cancels)
        P_f_n = a * P_f + b0 * P + b1 * P_prev
        tau_f_n = a * tau_f + one_minus_a * tau_prev
        d_hat = (P - P_f_n) / loop.k - tau_f_n
        u = -mu * (ed + loop.eta * e) - d_hat - loop.eta * ed  # −μS − d̂ + ż, z = −η e
        P_n = P
    out = np.empty_like(s)
    out[:8] = (x + T * v + 0.5 * T * T * u, v + T * u, q_m, v_f, P_f_n, P_n, tau_f_n, u)
    if d:
        out[8:] = seen[:d].ravel()
    return out, float(d_hat)


def measurement_step_response(loop: Loop, gamma: float, steps: int) -> np.ndarray:
    """The d̂ (per unit inertia, N·m per kg·m² and per rad) of the mode's loop at rest, over
    `steps` samples after its measured position steps by one unit and stays there: what one
    encoder count does to d̂ through the sensor, the controller and the UDE's filters, the
    plant moving as the torque it causes makes it (linear: scale by the count)."""
    s = np.zeros(_size(loop))
    out = np.empty(steps)
    for j in range(steps):
        s, out[j] = _sample(loop, s, gamma, 1.0)
    return out


def loop_matrix(loop: Loop, gamma: float) -> np.ndarray:
    """The matrix of one sample of the mode's loop at γ = T μ."""
    n = _size(loop)
    eye = np.eye(n)
    return np.column_stack([_step(loop, eye[:, i], gamma) for i in range(n)])


def spectral_radius(loop: Loop, gamma: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(loop_matrix(loop, gamma)))))


def critical_gamma(loop: Loop, tol: float = 1e-4) -> float:
    """The smallest γ > 0 at which the mode's loop stops being stable (spectral radius 1).

    A grid finds the first unstable γ, bisection refines it. A loop unstable already at
    `GAMMA_MIN` (the UDE filter alone too fast for the delay) gives 0."""
    lo = GAMMA_MIN
    if spectral_radius(loop, lo) >= 1.0:
        return 0.0
    grid = np.linspace(0.0, GAMMA_SEARCH_MAX, 81)[1:]
    for g in grid:
        if g > lo and spectral_radius(loop, g) >= 1.0:
            hi = g
            break
        lo = max(lo, g)
    else:
        return GAMMA_SEARCH_MAX
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spectral_radius(loop, mid) < 1.0 else (lo, mid)
    return lo


def critical_filter_gain(loop: Loop, gamma: float, tol: float = 1e-4) -> float:
    """The UDE's own limit: the largest T/k for which the loop at `gamma` stays stable
    (bisection on k; T/k ≥ 2 is reported as 2, far beyond any sane filter)."""
    from dataclasses import replace

    def stable(tk: float) -> bool:
        return spectral_radius(replace(loop, k=loop.T / tk), gamma) < 1.0

    lo, hi = 1e-6, 2.0
    if stable(hi):
        return hi
    if not stable(lo):
        return 0.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
