"""The plant: the *true* arm, as CasADi functions for the FMU's C code.

The true arm is the nominal model perturbed (link masses, centres of mass, inertias, armature),
plus what the controller's model lacks: joint friction (Coulomb, Stribeck, viscous, with real
stiction), a payload attached or removed at run time, an external wrench at the tip, torque
saturation and sensor effects (those last two live in the C model, `templates/plant_model.c`).

Generated functions (all inputs and outputs flat vectors):

  bodies(pert, payload) -> (B, Bp, arm)
      B: the 10 inertial parameters (m, m·c, I about the joint-frame origin) of each perturbed
      body; Bp: the payload's, at the last joint frame; arm: the armature. Evaluated once,
      when the parameters are fixed.
  terms(q, qd, wrench, Bt, arm) -> (M, bias, tau_ext)
      the rigid-body terms of M(q) q̈ = τ + J_sᵀ F + f − C q̇ − g at one state: M (full,
      row-major) by CRBA and C q̇ + g by RNEA on the symbolic bodies Bt (B with the payload
      added to the last while attached: the model file adds it), J_sᵀ F the tip wrench's
      joint torques; `mass(c, s, Bt, arm) -> M` and `bias(c, s, qd, Bt, arm) -> bias` the
      same without a wrench (the FMU picks them while the wrench is zero: J_sᵀ·0 is exactly
      0), from the cosines and sines of the joint angles, `angles(q) -> (c, s)`, which
      `disturbance` shares at the same state (the joints none of them reads get 1 and 0,
      uncomputed). The torque,
      friction and the stick–slip masking are not in them: the model file
      (`templates/plant_model.c`) solves the masked system for each torque and set of stuck
      joints by an LDLᵀ factorisation of the free joints' block (positive definite, no
      pivoting), so one evaluation serves every solve at that state (docs/plant.md).
  disturbance(c, s, qd, qdd, tau) -> d
      the true lumped disturbance of eq. (5) with respect to the *nominal* model,
      d = M̂ q̈ + Ĉ q̇ + ĝ − τ: exactly what the UDE estimates (eq. 8, Ṗ + H = τ + d).
  readouts(q, qd, att, B, Bp, arm) -> (T, U, pose)
      kinetic and potential energy of the true arm, the tip pose (position, rotation row by
      row): evaluated by the FMU only when one of them is read (a run logs d, not these).
  ldl(M) -> (L, D), ldl_solve(L, D, rhs) -> x
      M = L D Lᵀ (unit lower L, strictly lower part row by row; no pivoting: M is positive
      definite) and the two triangular solves, straight-line for the full n × n; the model
      file gives them the free joints' block in the leading rows, padded with the identity
      (which leaves every operation on the block as it was and gives exact zeros elsewhere).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from tvude.codegen.chain import Chain
from tvude.codegen.crba import crba
from tvude.codegen.energy import potential_energy
from tvude.codegen.kinematics import JointAngles, fk, jacobian_space
from tvude.codegen.model import Robot
from tvude.codegen.momentum import momentum_terms
from tvude.codegen.rnea import rnea
from tvude.codegen.spatial import Inertia
from tvude.codegen.spec import Check, Param, ParamTable

N_BODY = 10  # m, h (3), I (xx, xy, xz, yy, yz, zz)


def _sym_inertia(v) -> Inertia:
    I = ca.vertcat(ca.horzcat(v[4], v[5], v[6]), ca.horzcat(v[5], v[7], v[8]),
                   ca.horzcat(v[6], v[8], v[9]))
    return Inertia(v[0], v[1:4], I)


def _flat(body: Inertia) -> ca.SX:
    I = ca.SX(body.I)
    return ca.vertcat(body.m, ca.SX(body.h), I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2],
                      I[2, 2])


def _perturbed(body: Inertia, scale_m, scale_I, shift) -> Inertia:
    """The body with mass ×scale_m, rotational inertia about its centre ×scale_I and centre
    shifted by `shift` (frame axes). Bodies without mass stay massless."""
    m = float(body.m)
    if m == 0.0:
        return Inertia(ca.SX(0), ca.SX.zeros(3), ca.SX.zeros(3, 3))
    c = np.asarray(body.h) / m
    return Inertia.from_com(m * scale_m, ca.DM(c) + shift, scale_I * ca.DM(body.about_com()))


@dataclass(frozen=True)
class PlantFunctions:
    bodies: ca.Function
    angles: ca.Function
    terms: ca.Function
    mass: ca.Function
    bias: ca.Function
    disturbance: ca.Function
    readouts: ca.Function
    ldl: ca.Function
    ldl_solve: ca.Function


def ldl_functions(n: int) -> tuple[ca.Function, ca.Function]:
    """(ldl, ldl_solve) of the module docstring: the operations, in their order, of the
    loops they replace (d -= L_bc L_bc D_c; s -= L_ac L_bc D_c; L_ab = s / d; then
    y_a = r_a - Σ L_ac y_c, x_a = y_a / D_a - Σ_{c>a} L_ca x_c), so the bits are theirs."""
    M = ca.SX.sym("M", n * n)  # row-major; only the lower triangle is read
    L = [[None] * n for _ in range(n)]
    D = [None] * n
    for b in range(n):
        d = M[b * n + b]
        for c in range(b):
            d = d - L[b][c] * L[b][c] * D[c]
        D[b] = d
        for a in range(b + 1, n):
            s = M[a * n + b]
            for c in range(b):
                s = s - L[a][c] * L[b][c] * D[c]
            L[a][b] = s / d
    strict = [L[a][c] for a in range(n) for c in range(a)]
    Ls, Ds, r = ca.SX.sym("L", len(strict)), ca.SX.sym("D", n), ca.SX.sym("rhs", n)
    ldl = ca.Function("ldl", [M], [ca.vertcat(*strict), ca.vertcat(*D)], ["M"], ["L", "D"],
                      {"cse": True})
    Lsym = {}
    for a in range(n):
        for c in range(a):
            Lsym[a, c] = Ls[len(Lsym)]
    y = [None] * n
    for a in range(n):
        s = r[a]
        for c in range(a):
            s = s - Lsym[a, c] * y[c]
        y[a] = s
    x = [None] * n
    for a in reversed(range(n)):
        s = y[a] / Ds[a]
        for c in range(a + 1, n):
            s = s - Lsym[c, a] * x[c]
        x[a] = s
    solve = ca.Function("ldl_solve", [Ls, Ds, r], [ca.vertcat(*x)], ["L", "D", "rhs"], ["x"],
                        {"cse": True})
    return ldl, solve
def build_plant(robot: Robot) -> PlantFunctions:
    chain: Chain = robot.chain
    n = robot.n
    opts = {"cse": True}
    # -- bodies ----------------------------------------------------------------------------
    pert = ca.SX.sym("pert", 6 * n)  # mass_scale, inertia_scale, com shift (3), armature
    pay = ca.SX.sym("payload", 10)  # mass, com (3, tip frame), Ixx Iyy Izz Ixy Ixz Iyz
    B = []
    for i, body in enumerate(chain.bodies):
        shift = pert[2 * n + 3 * i: 2 * n + 3 * i + 3]
        B.append(_flat(_perturbed(body, pert[i], pert[n + i], shift)))
    Ic = ca.vertcat(ca.horzcat(pay[4], pay[7], pay[8]), ca.horzcat(pay[7], pay[5], pay[9]),
                    ca.horzcat(pay[8], pay[9], pay[6]))
    payload_tip = Inertia.from_com(pay[0], pay[1:4], Ic)
    from tvude.codegen.spatial import Transform
    X_tip = Transform(ca.SX(ca.DM(chain.X_tip[:3, :3])), ca.SX(ca.DM(chain.X_tip[:3, 3])))
    Bp = _flat(payload_tip.in_parent(X_tip))
    arm = pert[5 * n: 6 * n]
    bodies_fn = ca.Function("bodies", [pert, pay], [ca.vertcat(*B), Bp, arm],
                            ["pert", "payload"], ["B", "Bp", "arm"], opts)

    # -- the rigid-body terms ------------------------------------------------------------
    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    att = ca.SX.sym("att")
    wrench = ca.SX.sym("wrench", 6)  # force (3), moment (3), base frame, at the tip point
    Bs = ca.SX.sym("B", N_BODY * n)
    Bps = ca.SX.sym("Bp", N_BODY)
    arms = ca.SX.sym("arm", n)
    bodies = [_sym_inertia(Bs[N_BODY * i: N_BODY * (i + 1)]) for i in range(n)]
    pay_body = _sym_inertia(Bps)
    bodies[-1] = bodies[-1] + Inertia(att * pay_body.m, att * pay_body.h, att * pay_body.I)
    # the terms see the bodies with the payload added while it is attached (the model file
    # adds it when the input changes: the same two operations a parameter as here)
    Bt = ca.SX.sym("Bt", N_BODY * n)
    carried = [_sym_inertia(Bt[N_BODY * i: N_BODY * (i + 1)]) for i in range(n)]
    M = ca.reshape(crba(chain, q, bodies=carried, armature=arms).T, n * n, 1)  # row-major
    bias = rnea(chain, q, qd, ca.SX.zeros(n), bodies=carried, armature=arms)
    p_tip = fk(chain, q)[:3, 3]
    force, moment = wrench[:3], wrench[3:]
    F_s = ca.vertcat(moment + ca.cross(p_tip, force), force)  # the wrench at the base origin
    tau_ext = ca.mtimes(jacobian_space(chain, q).T, F_s)
    terms_fn = ca.Function("terms", [q, qd, wrench, Bt, arms], [M, bias, tau_ext],
                           ["q", "qd", "wrench", "Bt", "arm"], ["M", "bias", "tau_ext"], opts)
    # -- the same without the wrench, and d, from the joint angles' cosines and sines, M and
    # the bias apart (two shorter functions spill less than one) ---------------------------
    cs, sn = ca.SX.sym("c", n), ca.SX.sym("s", n)
    angles = JointAngles(cs, sn)
    M_cs = ca.reshape(crba(chain, angles, bodies=carried, armature=arms).T, n * n, 1)
    bias_cs = rnea(chain, angles, qd, ca.SX.zeros(n), bodies=carried, armature=arms)
    mass_fn = ca.Function("mass", [cs, sn, Bt, arms], [M_cs], ["c", "s", "Bt", "arm"], ["M"],
                          opts)
    bias_fn = ca.Function("bias", [cs, sn, qd, Bt, arms], [bias_cs],
                          ["c", "s", "qd", "Bt", "arm"], ["bias"], opts)

    # -- outputs ---------------------------------------------------------------------------
    qdd_in, tau = ca.SX.sym("qdd", n), ca.SX.sym("tau", n)
    P, _ = momentum_terms(chain, q, qd, bodies=bodies, armature=arms)
    T = 0.5 * ca.dot(qd, P)
    U = potential_energy(chain, q, bodies=bodies)
    pose = fk(chain, q)
    pose_flat = ca.vertcat(pose[:3, 3], ca.reshape(pose[:3, :3].T, 9, 1))  # R row by row
    d = rnea(chain, angles, qd, qdd_in) - tau  # nominal model: eq. (5) as the UDE sees it
    d_fn = ca.Function("disturbance", [cs, sn, qd, qdd_in, tau], [d],
                       ["c", "s", "qd", "qdd", "tau"], ["d"], opts)
    used = [i for i in range(n) if any(ca.depends_on(e, ca.vertcat(cs[i], sn[i]))
                                       for e in (M_cs, bias_cs, d))]
    angles_fn = ca.Function("angles", [q], [ca.vertcat(*(ca.cos(q[i]) if i in used else 1
                                                         for i in range(n))),
                                            ca.vertcat(*(ca.sin(q[i]) if i in used else 0
                                                         for i in range(n)))],
                            ["q"], ["c", "s"], opts)
    read_fn = ca.Function("readouts", [q, qd, att, Bs, Bps, arms], [T, U, pose_flat],
                          ["q", "qd", "att", "B", "Bp", "arm"], ["T", "U", "pose"], opts)
    return PlantFunctions(bodies_fn, angles_fn, terms_fn, mass_fn, bias_fn, d_fn, read_fn,
                          *ldl_functions(n))


# -- the plant's parameters ------------------------------------------------------------------

MAX_DELAY = 16
BRAKE_FRACTION = 1.5  # a holding brake is rated above the drive's peak torque (docs/plant.md)
ENCODER_BITS = 19  # absolute encoders
# Default perturbation of the true arm against the nominal model (docs/plant.md): a few to
# tens of per cent, as a CAD model and a rough friction identification would miss it; cycled
# over the joints of a longer arm.
DEFAULT_PERTURBATION = {
    "mass_scale": [1.06, 1.10, 0.92, 1.08, 1.12, 0.95],
    "inertia_scale": [1.10, 0.90, 1.15, 0.85, 1.10, 1.20],
    "com_shift_x": [0.002, 0.004, -0.003, 0.002, 0.001, 0.0],
    "com_shift_y": [0.0, -0.003, 0.002, 0.0, 0.002, 0.001],
    "com_shift_z": [0.003, 0.008, 0.005, -0.004, 0.003, 0.002],
    "armature_scale": [1.15, 1.20, 0.85, 1.10, 1.25, 0.90],
    "coulomb_scale": [1.20, 1.15, 0.80, 1.25, 1.20, 0.85],
    "viscous_scale": [1.30, 1.25, 1.40, 1.20, 1.30, 1.10],
}


FRICTION = ("coulomb", "stribeck", "stribeck_velocity", "viscous")


def _robot_value(robot: Robot, attr: str) -> np.ndarray:
    """The robot's `attr`; friction with the assumptions for joints that have none."""
    return assumed_friction(robot)[0][attr] if attr in FRICTION else getattr(robot, attr) * 1.0


def _cycled(key: str, scale: str | None = None):
    """A default: the perturbation `key` cycled over the joints (times the robot's `scale`)."""
    def value(robot: Robot) -> np.ndarray:
        d = DEFAULT_PERTURBATION[key]
        v = np.array([d[i % len(d)] for i in range(robot.n)], dtype=float)
        return _robot_value(robot, scale) * v if scale else v
    return value


def _nominal(attr: str):
    return lambda robot: _robot_value(robot, attr)


_J = {"per_joint": True}
_FIXED = {"live": False}  # the FMU's parameters are fixed at instantiation
PLANT_PARAMS = ParamTable((
    Param("mass_scale", "1", Check.POS, "link mass relative to the nominal",
          _cycled("mass_scale"), **_J, **_FIXED),
    Param("inertia_scale", "1", Check.POS,
          "rotational inertia about the centre of mass, relative to the nominal",
          _cycled("inertia_scale"), **_J, **_FIXED, mav_id="inertia_sc"),
    *(Param(f"com_shift_{a}", "m", Check.ANY, f"centre-of-mass shift, joint frame {a}",
            _cycled(f"com_shift_{a}"), **_J, **_FIXED) for a in "xyz"),
    Param("armature", "kg.m2", Check.NONNEG, "reflected rotor inertia",
          _cycled("armature_scale", "armature"), **_J, **_FIXED),
    Param("coulomb", "N.m", Check.NONNEG, "Coulomb friction", _cycled("coulomb_scale", "coulomb"),
          **_J, **_FIXED),
    Param("stribeck", "N.m", Check.NONNEG,
          "static friction above Coulomb (breakaway = coulomb + stribeck)", _nominal("stribeck"),
          **_J, **_FIXED),
    Param("stribeck_velocity", "rad/s", Check.POS, "Stribeck velocity",
          _nominal("stribeck_velocity"), **_J, **_FIXED, mav_id="stribeck_v"),
    Param("viscous", "N.m.s/rad", Check.NONNEG, "viscous friction",
          _cycled("viscous_scale", "viscous"), **_J, **_FIXED),
    Param("tau_max", "N.m", Check.POS, "drive torque limit (saturation)", _nominal("tau_max"),
          **_J, **_FIXED),
    Param("brake_torque", "N.m", Check.NONNEG, "holding brake's torque while the `brake` input "
          "is on (0: no brake)", lambda robot: BRAKE_FRACTION * _robot_value(robot, "tau_max"),
          **_J, **_FIXED, mav_id="brake_tau"),
    Param("encoder_resolution", "rad", Check.NONNEG, "position quantum of the encoder (0: none)",
          2 * np.pi / 2**ENCODER_BITS, **_J, **_FIXED, mav_id="encoder_res"),
    Param("noise_q", "rad", Check.NONNEG, "position noise, standard deviation", 2e-6, **_J,
          **_FIXED),
    Param("noise_qd", "rad/s", Check.NONNEG, "velocity noise, standard deviation", 1e-3, **_J,
          **_FIXED),
    Param("q0", "rad", Check.ANY, "initial joint position", 0.0, **_J, **_FIXED),
    Param("qd0", "rad/s", Check.ANY, "initial joint velocity", 0.0, **_J, **_FIXED),
    Param("payload_mass", "kg", Check.NONNEG, "payload mass", 1.0, **_FIXED),
    *(Param(f"payload_com_{a}", "m", Check.ANY, f"payload centre of mass, tip frame {a}", c,
            **_FIXED) for a, c in zip("xyz", (0.0, 0.0, 0.05), strict=True)),
    *(Param(f"payload_i{a}", "kg.m2", Check.NONNEG, "payload inertia about its centre", 4e-4,
            **_FIXED) for a in ("xx", "yy", "zz")),
    *(Param(f"payload_i{a}", "kg.m2", Check.ANY, "payload product of inertia", 0.0, **_FIXED)
      for a in ("xy", "xz", "yz")),
    Param("velocity_filter", "s", Check.NONNEG,
          "time constant of the drive's velocity filter (0: plain difference)", 0.002, **_FIXED,
          mav_id="vel_filter"),
    Param("internal_step", "s", Check.POS, "RK4 step inside fmi2DoStep", 1e-3, **_FIXED,
          mav_id="internal_dt"),
    Param("friction", "", Check.FLAG, "joint friction on", True, kind="bool", **_FIXED),
    Param("seed", "", Check.NONNEG, "seed of the sensor noise", 1, kind="int", **_FIXED),
    Param("delay_steps", "", Check.NONNEG,
          f"measurement delay in whole communication steps (0 to {MAX_DELAY})", 0, kind="int",
          high=MAX_DELAY, **_FIXED),
), sep=": ", first_joint=1)


# Friction of a joint whose URDF and config give none (an arm without drive data, e.g. UR5 or
# Panda from example-robot-data), as fractions of its torque limit: what a geared drive of
# that size typically loses (docs/your-arm.md).
ASSUMED_FRICTION = {"coulomb": 0.02, "stribeck": 0.01, "viscous": 0.005}
ASSUMED_STRIBECK_VELOCITY = 0.05  # rad/s


def assumed_friction(robot: Robot) -> tuple[dict[str, np.ndarray], list[str]]:
    """The arm's nominal friction (coulomb, stribeck, viscous, stribeck_velocity), with the
    `ASSUMED_FRICTION` fractions of τ_max on the joints that have no friction data at all;
    and a line for each assumption taken."""
    nominal = {"coulomb": robot.coulomb * 1.0, "stribeck": robot.stribeck * 1.0,
               "viscous": robot.viscous * 1.0,
               "stribeck_velocity": robot.stribeck_velocity * 1.0}
    # a friction term that is missing or zero (a URDF's placeholder <dynamics friction="0">):
    # a real drive has some. Coulomb and its Stribeck excess go together; viscous on its own.
    assumed: dict[str, list[int]] = {"coulomb": [], "viscous": []}
    for i, p in enumerate(robot.chain.params):
        if not (p.coulomb or p.stribeck):
            assumed["coulomb"].append(i)
            for key in ("coulomb", "stribeck"):
                nominal[key][i] = ASSUMED_FRICTION[key] * robot.tau_max[i]
            nominal["stribeck_velocity"][i] = ASSUMED_STRIBECK_VELOCITY
        if not p.viscous:
            assumed["viscous"].append(i)
            nominal["viscous"][i] = ASSUMED_FRICTION["viscous"] * robot.tau_max[i]
    notes = []
    if assumed["coulomb"]:
        names = ", ".join(robot.joint_names[i] for i in assumed["coulomb"])
        notes.append(f"no (or zero) Coulomb friction for {names}: assumed "
                     f"{100 * ASSUMED_FRICTION['coulomb']:g} % of tau_max, Stribeck excess "
                     f"{100 * ASSUMED_FRICTION['stribeck']:g} %, Stribeck velocity "
                     f"{ASSUMED_STRIBECK_VELOCITY:g} rad/s")
    if assumed["viscous"]:
        names = ", ".join(robot.joint_names[i] for i in assumed["viscous"])
        notes.append(f"no (or zero) viscous friction for {names}: assumed "
                     f"{100 * ASSUMED_FRICTION['viscous']:g} % of tau_max per rad/s")
    if not np.any(robot.armature):
        notes.append("no armature (rotor inertia) data: rigid-body inertia only")
    return nominal, notes


def default_plant_values(robot: Robot) -> dict[str, np.ndarray | float | int | bool]:
    return PLANT_PARAMS.defaults(robot)


def plant_values(robot: Robot, table: dict | None = None) -> dict:
    """Defaults, overridden by the robot config's ``[plant]`` table (or `table`), checked."""
    values = default_plant_values(robot)
    where = "[plant]"
    if table is None:
        table = robot.config.sections.get("plant", {})
        if robot.config.path:
            where = f"{robot.config.path}: [plant]"
    PLANT_PARAMS.read_table(table, robot.n, values, where)
    check_plant_values(values, where, robot.n)
    return values


def check_plant_values(values: dict, where: str, n: int) -> None:
    PLANT_PARAMS.validate(values, where)


def perturbation_vector(values: dict, n: int) -> np.ndarray:
    """The `pert` input of `bodies`: mass_scale, inertia_scale, com shifts, armature."""
    shifts = np.stack([values["com_shift_x"], values["com_shift_y"], values["com_shift_z"]],
                      axis=1).ravel()
    return np.concatenate([values["mass_scale"], values["inertia_scale"], shifts,
                           values["armature"]]).astype(float)


def payload_vector(values: dict) -> np.ndarray:
    """The `payload` input of `bodies`, in PLANT_PARAMS's order (the C model reads the same
    ten parameters in a row)."""
    return np.array([float(values[p.name]) for p in PLANT_PARAMS
                     if p.name.startswith("payload_")])


def true_robot(robot: Robot, values: dict, payload: bool = False) -> Robot:
    """The plant's rigid-body part as a `Robot` (numbers): for analysis and as an independent
    check of the FMU (its forward dynamics use ABA, the FMU's CRBA and LDLᵀ)."""
    from dataclasses import replace

    fns = build_plant(robot)
    B, Bp, arm = (np.asarray(v, dtype=float).ravel()
                  for v in fns.bodies(perturbation_vector(values, robot.n),
                                      payload_vector(values)))

    def inertia(v):
        I = np.array([[v[4], v[5], v[6]], [v[5], v[7], v[8]], [v[6], v[8], v[9]]])
        return Inertia(float(v[0]), np.array(v[1:4]), I)

    bodies = [inertia(B[N_BODY * i: N_BODY * (i + 1)]) for i in range(robot.n)]
    if payload:
        bodies[-1] = bodies[-1] + inertia(Bp)
    params = tuple(replace(p, armature=float(a)) for p, a in zip(robot.chain.params, arm,
                                                                   strict=True))
    return Robot(replace(robot.chain, bodies=tuple(bodies), params=params), robot.config)
