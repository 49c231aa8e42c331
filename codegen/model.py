"""The robot model: a serial chain and its CasADi functions, the single source of truth.

```python
from tvude.codegen.model import load_robot
robot = load_robot()                       # the default arm, or load_robot("arm.urdf", ...)
robot.M(q); robot.C_times(q, qd, z); robot.P(q, qd); robot.H(q, qd)
```

Every function is a `casadi.Function` over SX, built once on first use, callable with numpy
arrays (it returns `casadi.DM`; `np.asarray` turns that into an array). The mass matrix includes
``diag(armature)`` (reflected rotor inertia), as Pinocchio's ``model.armature`` does. Friction is
not part of these functions: it belongs to the disturbance the UDE estimates and to the plant.
"""

from __future__ import annotations

from functools import cached_property, partial
from pathlib import Path

import casadi as ca
import numpy as np

from .aba import aba
from .chain import Chain, build_chain
from .config import RobotConfig, config_beside, read_config
from .coriolis import coriolis_matrix
from .crba import crba
from .energy import kinetic_energy, potential_energy
from .errors import ModelError
from .kinematics import fk, jacobian_body, jacobian_space
from .momentum import momentum_terms
from .ops import OpCount, count_ops
from .rnea import gravity_torque, rnea, rnea_bilinear, rnea_slotine_li
from .spatial import Inertia

ROBOTS = Path(__file__).parent / "robots"
DEFAULT_URDF = ROBOTS / "default_arm.urdf"
FN_OPTS = {"cse": True}


class Robot:
    """A serial arm: limits, drive parameters and the CasADi functions of its dynamics."""

    def __init__(self, chain: Chain, config: RobotConfig | None = None):
        self.chain = chain
        self.config = config or RobotConfig()

    # -- description -----------------------------------------------------------------------
    n = property(lambda self: self.chain.n)
    joint_names = property(lambda self: list(self.chain.joint_names))
    q_min = property(lambda self: self.chain.q_min.copy())
    q_max = property(lambda self: self.chain.q_max.copy())
    qd_max = property(lambda self: self.chain.qd_max.copy())
    tau_max = property(lambda self: self.chain.tau_max.copy())
    urdf_path = property(lambda self: self.chain.urdf_path)
    base_link = property(lambda self: self.chain.base_link)
    tip_link = property(lambda self: self.chain.tip_link)
    name = property(lambda self: self.chain.name)
    S = property(lambda self: self.chain.S)
    N = property(lambda self: self.chain.N)

    @property
    def armature(self) -> np.ndarray:
        return self.chain.armature

    def _param(self, key: str) -> np.ndarray:
        return np.array([getattr(p, key) or 0.0 for p in self.chain.params])

    gear_ratio = property(lambda self: self._param("gear_ratio"))
    coulomb = property(lambda self: self._param("coulomb"))
    viscous = property(lambda self: self._param("viscous"))
    stribeck = property(lambda self: self._param("stribeck"))
    stribeck_velocity = property(lambda self: self._param("stribeck_velocity"))

    @property
    def masses(self) -> np.ndarray:
        return np.array([b.m for b in self.chain.bodies])

    def __repr__(self) -> str:
        return (f"Robot({self.name!r}, n={self.n}, {self.base_link!r} → {self.tip_link!r}, "
                f"{self.masses.sum():.3g} kg)")

    def with_payload(self, mass: float, com=(0.0, 0.0, 0.0), inertia=None) -> Robot:
        """The same arm with a rigid payload fixed to the tip: `com` in the tip frame (m),
        `inertia` (3x3, about the payload's centre of mass, kg·m²; default: a point mass)."""
        if not np.isfinite(mass) or mass < 0:
            raise ModelError(f"payload mass {mass} must be finite and non-negative")
        inertia = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float)
        payload = Inertia.from_com(mass, np.asarray(com, dtype=float), inertia)
        return Robot(self.chain.with_tip_body(payload), self.config)

    # -- symbols -------------------------------------------------------------------------------
    def _sym(self, *names: str) -> list[ca.SX]:
        return [ca.SX.sym(name, self.n) for name in names]

    def _function(self, name: str, args: str, outs: str, build) -> ca.Function:
        """The CasADi function `name` of n-vectors named `args` ("q qd"): `build(*symbols)`
        gives its output (or a tuple of them), named `outs`."""
        syms = self._sym(*args.split())
        out = build(*syms)
        return ca.Function(name, syms, list(out) if isinstance(out, tuple) else [out],
                           args.split(), outs.split(), FN_OPTS)

    # -- kinematics ------------------------------------------------------------------------
    @cached_property
    def fk(self) -> ca.Function:
        """4x4 pose of the tip link in the base frame, eq. (1)."""
        return self._function("fk", "q", "T", lambda q: fk(self.chain, q))

    @cached_property
    def jacobian(self) -> ca.Function:
        """6xn space Jacobian, rows (ω, v): V_s = J q̇."""
        return self._function("jacobian", "q", "J", lambda q: jacobian_space(self.chain, q))

    @cached_property
    def jacobian_body(self) -> ca.Function:
        """6xn body Jacobian of the tip, rows (ω, v), in the tip frame."""
        return self._function("jacobian_body", "q", "Jb", lambda q: jacobian_body(self.chain, q))

    # -- dynamics --------------------------------------------------------------------------
    @cached_property
    def rnea(self) -> ca.Function:
        """τ = M(q) q̈ + C(q, q̇) q̇ + g(q), eq. (3)."""
        return self._function("rnea", "q qd qdd", "tau", partial(rnea, self.chain))

    @cached_property
    def rnea_bilinear(self) -> ca.Function:
        """M(q) ż + C(q, q̇) z + g(q) with the Christoffel C (eq. 17 with `--coriolis
        christoffel`)."""
        return self._function("rnea_bilinear", "q qd z zd", "tau",
                              partial(rnea_bilinear, self.chain))

    @cached_property
    def rnea_slotine_li(self) -> ca.Function:
        """M(q) ż + C_SL(q, q̇) z + g(q), the Slotine–Li C (Ṁ = C_SL + C_SLᵀ): the model part of
        the core's torque law, eq. (17)."""
        return self._function("rnea_slotine_li", "q qd z zd", "tau",
                              partial(rnea_slotine_li, self.chain))

    @cached_property
    def M(self) -> ca.Function:
        """Mass matrix M(q), armature included (CRBA)."""
        return self._function("M", "q", "M", partial(crba, self.chain))

    @cached_property
    def g(self) -> ca.Function:
        """Gravity torque g(q)."""
        return self._function("g", "q", "g", partial(gravity_torque, self.chain))

    @cached_property
    def C_times(self) -> ca.Function:
        """C(q, q̇) z with the Christoffel-consistent C, O(n)."""
        zero = ca.SX.zeros(self.n, 1)
        return self._function("C_times", "q qd z", "Cz", lambda q, qd, z: rnea_bilinear(
            self.chain, q, qd, z, zero, gravity=None))

    @cached_property
    def C(self) -> ca.Function:
        """The Christoffel-consistent Coriolis matrix C(q, q̇): Ṁ = C + Cᵀ."""
        return self._function("C", "q qd", "C", partial(coriolis_matrix, self.chain))

    @cached_property
    def P(self) -> ca.Function:
        """P = M(q) q̇, eq. (6)."""
        return self._function("P", "q qd", "P", lambda q, qd: momentum_terms(self.chain, q, qd)[0])

    @cached_property
    def H(self) -> ca.Function:
        """H = −C(q, q̇)ᵀ q̇ + g(q), eq. (7)."""
        return self._function("H", "q qd", "H", lambda q, qd: momentum_terms(self.chain, q, qd)[1])

    @cached_property
    def forward_dynamics(self) -> ca.Function:
        """q̈ = M⁻¹ (τ − C q̇ − g), by the articulated-body algorithm."""
        return self._function("forward_dynamics", "q qd tau", "qdd", partial(aba, self.chain))

    @cached_property
    def kinetic_energy(self) -> ca.Function:
        return self._function("kinetic_energy", "q qd", "T", partial(kinetic_energy, self.chain))

    @cached_property
    def potential_energy(self) -> ca.Function:
        return self._function("potential_energy", "q", "U", partial(potential_energy, self.chain))

    @cached_property
    def control_terms(self) -> ca.Function:
        """What one control step needs from the model: M ż + C z + g (the core's Slotine–Li
        C), P and H, in one function (so common subexpressions — sin/cos, rotations, link
        twists — are computed once)."""
        return self._function("control_terms", "q qd z zd", "tau_model P H", lambda q, qd, z, zd: (
            rnea_slotine_li(self.chain, q, qd, z, zd), *momentum_terms(self.chain, q, qd)))

    FUNCTIONS = ("fk", "jacobian", "jacobian_body", "rnea", "rnea_bilinear", "rnea_slotine_li",
                 "M", "g", "C",
                 "C_times", "P", "H", "forward_dynamics", "kinetic_energy", "potential_energy",
                 "control_terms")

    def op_counts(self) -> dict[str, OpCount]:
        return {name: count_ops(getattr(self, name)) for name in self.FUNCTIONS}


def load_robot(urdf: str | Path | None = None, base_link: str | None = None,
               tip_link: str | None = None, config: str | Path | None = None,
               snap_angle: float = 1e-8) -> Robot:
    """Load a serial arm from a URDF (default: the shipped 6-DOF arm).

    ``config``: the TOML with drive parameters; by default ``<urdf stem>.toml`` beside the URDF
    if it exists. ``base_link`` / ``tip_link`` default to the config's ``[robot]`` values, then
    to the URDF's root and the link reached through the most revolute joints.
    ``snap_angle``: see `tvude.codegen.urdf.read_urdf`.
    """
    from .urdf import read_urdf  # local: keeps `import tvude.codegen.model` light

    path = Path(urdf) if urdf is not None else DEFAULT_URDF
    cfg_path = Path(config) if config is not None else config_beside(path)
    cfg = read_config(cfg_path)
    parsed = read_urdf(path, snap_angle=snap_angle)
    chain = build_chain(parsed, base_link or cfg.base_link, tip_link or cfg.tip_link, cfg)
    return Robot(chain, cfg)
