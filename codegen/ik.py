"""The IK step of eq. (2) as CasADi SX, and its C (generated terms + hand-written box QP).

Eq. (2): min ‖J q̇ − V_des‖² + λ²‖q̇‖² subject to q̇_min ≤ q̇ ≤ q̇_max and
q_min ≤ q + q̇ Δt ≤ q_max. Both constraint sets are bounds on q̇, so the QP is a box-constrained
least-squares problem, min ½ q̇ᵀH q̇ + fᵀq̇, lb ≤ q̇ ≤ ub, with

    H = (WJ)ᵀ(WJ) + λ² I,     f = −(WJ)ᵀ W V_des,     λ² = λ₀² + μ ‖W e‖²  (Levenberg–Marquardt)
    ub = clip((q_max − m − q)/τ, q̇_min, q̇_max),   lb = clip((q_min + m − q)/τ, q̇_min, q̇_max)

Frame: J and V_des are both taken at the tool point, in base-frame axes (Pinocchio's
LOCAL_WORLD_ALIGNED): J = [J_ω; J_v − [p] J_ω] from the space Jacobian, V = (ω, ṗ). The cost
then weighs the tool's own linear velocity (not that of the base origin), and the position error
drives the tool point along a straight line. Pose error e = (log(R_des Rᵀ), p_des − p): the SO(3)
log map in the base frame and the position difference. V_des = V_ff + diag(k_rot, k_pos) e.

Position limits: the velocity damper of pink and mink (their ``gain`` g per step is τ = Δt/g
here): with τ ≥ Δt, q + q̇ Δt stays within [q_min + m, q_max − m] once inside, and the joint
slows down exponentially, with time constant τ, as it nears the limit. From outside the limits
the same bound drives the joint back inside, no faster than its velocity limit.

Acceleration limit (not in eq. 2; `lim`'s fifth block, inf to disable): the box is narrowed to
q̇_prev ± q̈_max Δt where that meets it; where it does not, the position and velocity bounds win.

q_des integrates to second order, q⁺ = q + (q̇ + q̈ Δt/2) Δt, with that mean velocity clipped to
the position and velocity bounds (so the limits hold for the realised step too); then the
discrete loop has no first-order lag and q̈_des matches the setpoint sequence.

q̈_des: the time derivative of the QP's solution along the path, at its active set (the
constrained, damped generalisation of J q̈ = V̇ − J̇ q̇): with r = d/dt (H x + f) at x = q̇,
q̈_A = d/dt of the active bounds and H_FF q̈_F = −r_F − H_FA q̈_A on the free joints
(`boxqp_rate`). r, dlb and dub come from forward-mode AD here (`build_ik_rate`); the step
runs its twin `build_ik_step_rate`, the same chain rule from the kinematics the terms already
computed (`build_ik_step_terms`: no FK and no sin/cos a second time), equal to round-off;
split (`build_ik_step_split`) so that its values that do not depend on x (J, V, λ², so3_log's
terms) are computed with the terms, once, and the rate does only the rest: the same bits.

`generate_ik(robot, out_dir)` writes tvude_ik_gen.h/.c (generated), tvude_ik.h/.c and
boxqp.h/.c (hand-written, templates/): C99, no malloc. `tvude codegen` writes them into ik/.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import casadi as ca
import numpy as np

from . import __version__
from .emit import C_MIN_MAX, c_literal, emit_c_function, program
from .kinematics import fk, jacobian_space
from .model import Robot
from .names import IK_STATUS_BITS, c_ik_status
from .outputs import atomic_folder
from .spec import Check, Param, ParamTable
from .split import split_early

TEMPLATES = Path(__file__).parent / "templates"
PREFIX = "tvude_ik_gen_"
TEMPLATE_FILES = ("tvude_ik.h", "tvude_ik.c", "boxqp.h", "boxqp.c")  # hand-written
SOURCES = ("tvude_ik_gen.c", "tvude_ik.c", "boxqp.c")  # what a build compiles

# the parameter vector (SI); `dt` and `mode` are set by the planner, the rest are IKOptions
PARAMS = ParamTable((
    Param("dt", "s", Check.POS, "control period Δt", 1e-3, live=False),
    Param("k_pos", "1/s", Check.POS, "feedback gain on the position error", 50.0),
    Param("k_rot", "1/s", Check.POS, "feedback gain on the orientation error", 50.0),
    Param("w_rot", "m/rad", Check.NONNEG, "weight of the angular rows against the linear ones",
          1.0),
    Param("damping", "", Check.NONNEG, "λ₀ of eq. (2), constant damping", 1e-4),
    Param("lm_damping", "", Check.NONNEG, "μ: λ² = λ₀² + μ‖W e‖² (Levenberg–Marquardt)", 1.0),
    Param("limit_tau", "s", Check.POS,
          "time constant τ (≥ Δt) of the position-limit damper (pink: Δt/gain)", 0.05),
    Param("limit_margin", "rad", Check.NONNEG,
          "the damper stops this far inside the position limits", 5e-3),
    Param("mode", "", Check.FLAG, "0: QP (eq. 2); 1: pseudo-inverse then clamp (the baseline)",
          0.0, live=False),
    Param("tol_pos", "m", Check.NONNEG, "TRACKING flag above this position error", 1e-3),
    Param("tol_rot", "rad", Check.NONNEG, "TRACKING flag above this orientation error", 1e-2),
    Param("singular", "", Check.NONNEG,
          "SINGULAR flag when the smallest singular value estimate is below", 1e-2),
    Param("max_iter", "", Check.POS, "iteration cap of the box QP", 50, kind="int"),
), sep=" ")
PAR = {name: i for i, name in enumerate(PARAMS.names)}
NPAR = len(PARAMS)

STATUS = IK_STATUS_BITS  # the status bits of tvude_ik_step (codegen/names.py)
BIT = {name: bit for name, bit, _ in STATUS}


def so3_log(R: ca.SX) -> ca.SX:
    """φ with R = e^[φ] (the SO(3) log map), NaN-free for every rotation, derivatives included:
    a series near 0, the axis from the symmetric part and θ = π when sin θ < 1e-6 near π (an
    error below 1e-6 rad), θ/(2 sin θ) vee(R − Rᵀ) between."""
    v = ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])  # 2 sin θ a
    v2 = ca.dot(v, v)
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1) / 2
    big = v2 > 4e-12  # sin θ > 1e-6
    s = ca.sqrt(ca.if_else(big, v2, 1)) / 2
    theta = ca.atan2(s, c)
    general = theta / (2 * s) * v
    small = (0.5 + v2 / 48) * v  # θ/(2 sin θ) ≈ 1/2 + θ²/12
    # θ ≈ π: a aᵀ = ((R + Rᵀ)/2 − c I)/(1 − c); the largest diagonal entry gives a's column
    B = ((R + R.T) / 2 - c * ca.SX.eye(3)) / ca.fmax(1 - c, 1)
    d = [B[k, k] for k in range(3)]
    pick0 = ca.logic_and(d[0] >= d[1], d[0] >= d[2])
    pick1 = ca.logic_and(ca.logic_not(pick0), d[1] >= d[2])
    col = ca.if_else(pick0, B[:, 0], ca.if_else(pick1, B[:, 1], B[:, 2]))
    dk = ca.if_else(pick0, d[0], ca.if_else(pick1, d[1], d[2]))
    axis = col / ca.sqrt(ca.fmax(dk, 1e-12))
    axis = ca.if_else(ca.dot(axis, v) < 0, -axis, axis)
    near_pi = np.pi * axis  # θ = π within 1e-6 rad here (sin θ < 1e-6)
    return ca.if_else(big, general, ca.if_else(c > 0, small, near_pi))


def _unpack(robot: Robot, pose: ca.SX, twist: ca.SX, par: ca.SX, lim: ca.SX):
    n = robot.n
    T_des = ca.reshape(pose, 4, 4).T  # the 4x4 pose, row-major in the vector
    p_des, R_des = T_des[:3, 3], T_des[:3, :3]
    w_ff, v_s = twist[:3], twist[3:]
    lim_ = {k: lim[i * n:(i + 1) * n] for i, k in enumerate(("q_min", "q_max", "qd_min",
                                                               "qd_max", "qdd_max"))}
    par_ = {k: par[i] for k, i in PAR.items()}
    return p_des, R_des, w_ff, v_s, lim_, par_


def ik_expressions(robot: Robot, q: ca.SX, pose: ca.SX, twist: ca.SX, par: ca.SX,
                   lim: ca.SX) -> dict[str, ca.SX]:
    """H, f, lb, ub of the box QP, the pose error e = (rot, pos) and the weighted Jacobian."""
    T = fk(robot.chain, q)
    return qp_expressions(robot, q, T[:3, :3], T[:3, 3], jacobian_space(robot.chain, q), pose,
                          twist, par, lim)


def qp_expressions(robot: Robot, q: ca.SX, R: ca.SX, p: ca.SX, Js: ca.SX, pose: ca.SX,
                   twist: ca.SX, par: ca.SX, lim: ca.SX) -> dict[str, ca.SX]:
    """`ik_expressions` from the tool's pose (R, p) and the space Jacobian Js at q."""
    n = robot.n
    p_des, R_des, w_ff, v_s, L, P = _unpack(robot, pose, twist, par, lim)
    Jw, Jv = Js[:3, :], Js[3:, :] - ca.mtimes(ca.skew(p), Js[:3, :])
    e_rot = so3_log(ca.mtimes(R_des, R.T))
    e_pos = p_des - p
    pd_ff = v_s + ca.cross(w_ff, p_des)  # the reference tool point's velocity
    w = P["w_rot"]
    J = ca.vertcat(w * Jw, Jv)
    V = ca.vertcat(w * (w_ff + P["k_rot"] * e_rot), pd_ff + P["k_pos"] * e_pos)
    ew = ca.vertcat(w * e_rot, e_pos)
    lam2 = P["damping"] ** 2 + P["lm_damping"] * ca.dot(ew, ew)
    JtJ = ca.mtimes(J.T, J)  # symmetric: its upper half is the lower one (not computed again)
    H = ca.densify(ca.tril(JtJ) + ca.tril(JtJ, False).T + lam2 * ca.SX.eye(n))
    f = -ca.mtimes(J.T, V)
    tau, m = P["limit_tau"], P["limit_margin"]
    hi = (L["q_max"] - m - q) / tau
    lo = (L["q_min"] + m - q) / tau
    ub = ca.fmin(L["qd_max"], ca.fmax(L["qd_min"], hi))
    lb = ca.fmax(L["qd_min"], ca.fmin(L["qd_max"], lo))
    return {"H": ca.vec(H), "f": f, "lb": lb, "ub": ub, "err": ca.vertcat(e_rot, e_pos),
            "J": ca.vec(J), "Jm": J, "V": V, "lam2": lam2}


def _symbols(robot: Robot):
    n = robot.n
    return (ca.SX.sym("q", n), ca.SX.sym("pose", 16), ca.SX.sym("twist", 6),
            ca.SX.sym("par", NPAR), ca.SX.sym("lim", 5 * n))


def build_ik_terms(robot: Robot) -> ca.Function:
    """(q, pose, twist, par, lim) → (H, f, lb, ub, err, J): everything one QP needs.
    pose = the reference's 4x4 pose, row-major; twist = its space twist (ω, v) [rad/s, m/s]."""
    q, pose, twist, par, lim = _symbols(robot)
    ex = ik_expressions(robot, q, pose, twist, par, lim)
    names = ["H", "f", "lb", "ub", "err", "J"]
    return ca.Function("ik_terms", [q, pose, twist, par, lim], [ex[k] for k in names],
                       ["q", "pose", "twist", "par", "lim"], names, {"cse": True})


def build_ik_rate(robot: Robot) -> ca.Function:
    """(q, x, pose, twist, accel, par, lim) → (r, dlb, dub): the time derivatives of H x + f
    (x held) and of the bounds, along q̇ = x and the reference's motion (its space twist and
    twist rate `accel`), by forward-mode AD of `ik_expressions`."""
    q, pose, twist, par, lim = _symbols(robot)
    x = ca.SX.sym("x", robot.n)
    accel = ca.SX.sym("accel", 6)
    ex = ik_expressions(robot, q, pose, twist, par, lim)
    n = robot.n
    # H x + f = Jᵀ(J x − V) + λ² x: the same, with no n x n product to differentiate
    J = ex["Jm"]
    g = ca.mtimes(J.T, ca.mtimes(J, x) - ex["V"]) + ex["lam2"] * x
    w, v = twist[:3], twist[3:]
    T_des = ca.reshape(pose, 4, 4).T
    Td = ca.SX.zeros(4, 4)  # Ṫ = [V] T, V = (ω, v) the space twist
    Td[:3, :3] = ca.mtimes(ca.skew(w), T_des[:3, :3])
    Td[:3, 3] = ca.mtimes(ca.skew(w), T_des[:3, 3]) + v
    pose_dot = ca.vec(Td.T)
    z = ca.vertcat(q, pose, twist)
    dz = ca.vertcat(x, pose_dot, accel)
    out = ca.jtimes(ca.vertcat(g, ex["lb"], ex["ub"]), z, dz)
    return ca.Function("ik_rate", [q, x, pose, twist, accel, par, lim],
                       [out[:n], out[n:2 * n], out[2 * n:]],
                       ["q", "x", "pose", "twist", "accel", "par", "lim"],
                       ["r", "dlb", "dub"], {"cse": True})


def _bracket(a: ca.SX, b: ca.SX) -> ca.SX:
    """The Lie bracket [a, b] = ad_a b of space twists (ω, v)."""
    return ca.vertcat(ca.cross(a[:3], b[:3]), ca.cross(a[:3], b[3:]) + ca.cross(a[3:], b[:3]))


def build_ik_step_terms(robot: Robot) -> ca.Function:
    """`build_ik_terms`'s outputs and the kinematics the rate needs: Js (the space Jacobian,
    column-major) and tool = (vec R, p), the tool's pose at q."""
    q, pose, twist, par, lim = _symbols(robot)
    T = fk(robot.chain, q)
    R, p, Js = T[:3, :3], T[:3, 3], jacobian_space(robot.chain, q)
    ex = qp_expressions(robot, q, R, p, Js, pose, twist, par, lim)
    names = ["H", "f", "lb", "ub", "err", "J"]
    return ca.Function("ik_step_terms", [q, pose, twist, par, lim],
                       [ex[k] for k in names] + [ca.vec(Js), ca.vertcat(ca.vec(R), p)],
                       ["q", "pose", "twist", "par", "lim"], names + ["Js", "tool"],
                       {"cse": True})


def build_ik_step_rate(robot: Robot) -> ca.Function:
    """`build_ik_rate` from the kinematics at q (`build_ik_step_terms`' Js and tool) instead
    of q's FK: the same derivative by the chain rule, with Ṙ = [ω]R, ṗ = v + ω × p
    (V = Js q̇) and, the columns being S_i = Ad_{e^[S1]q1…e^[S_{i-1}]q_{i-1}} S_i, dS_i/dt =
    [Σ_{k<i} S_k q̇_k, S_i] (the product of exponentials' derivative): no trigonometry, no
    forward kinematics again. Equal to `build_ik_rate` to round-off (tests/test_ik_fast.py)."""
    q, pose, twist, par, lim = _symbols(robot)
    n = robot.n
    x = ca.SX.sym("x", n)
    accel = ca.SX.sym("accel", 6)
    Js_v, tool = ca.SX.sym("Js", 6 * n), ca.SX.sym("tool", 12)
    Js, R, p = ca.reshape(Js_v, 6, n), ca.reshape(tool[:9], 3, 3), tool[9:]
    ex = qp_expressions(robot, q, R, p, Js, pose, twist, par, lim)
    J = ex["Jm"]
    g = ca.mtimes(J.T, ca.mtimes(J, x) - ex["V"]) + ex["lam2"] * x
    Vs = ca.mtimes(Js, x)
    cols, before = [], ca.SX.zeros(6)
    for i in range(n):
        cols.append(_bracket(before, Js[:, i]))
        before = before + Js[:, i] * x[i]
    Js_dot = ca.horzcat(*cols)
    R_dot = ca.mtimes(ca.skew(Vs[:3]), R)
    p_dot = Vs[3:] + ca.cross(Vs[:3], p)
    w, v = twist[:3], twist[3:]
    T_des = ca.reshape(pose, 4, 4).T
    Td = ca.SX.zeros(4, 4)  # Ṫ = [V] T, V = (ω, v) the space twist
    Td[:3, :3] = ca.mtimes(ca.skew(w), T_des[:3, :3])
    Td[:3, 3] = ca.mtimes(ca.skew(w), T_des[:3, 3]) + v
    z = ca.vertcat(Js_v, tool, q, pose, twist)
    dz = ca.vertcat(ca.vec(Js_dot), ca.vec(R_dot), p_dot, x, ca.vec(Td.T), accel)
    out = ca.jtimes(ca.vertcat(g, ex["lb"], ex["ub"]), z, dz)
    return ca.Function("ik_step_rate", [q, x, pose, twist, accel, par, lim, Js_v, tool],
                       [out[:n], out[n:2 * n], out[2 * n:]],
                       ["q", "x", "pose", "twist", "accel", "par", "lim", "Js", "tool"],
                       ["r", "dlb", "dub"], {"cse": True})


def build_ik_step_split(robot: Robot) -> tuple[ca.Function, ca.Function]:
    """(ik_step_kin, ik_step_rate_aux): what the step runs. `build_ik_step_rate`'s values
    that do not depend on x or accel (J, V, λ², so3_log's terms, …) are computed once, with
    the terms (`ik_step_kin`: `build_ik_step_terms`' outputs and "aux"); the rate does the
    rest from aux (`split_early`: the same instructions on the same values, the same bits)."""
    early, rate = split_early(build_ik_step_rate(robot), {"x", "accel"})
    terms = build_ik_step_terms(robot)
    q, pose, twist, par, lim = terms.sx_in()
    outs = terms.call([q, pose, twist, par, lim])
    aux = early(q, pose, twist, par, lim, outs[6], outs[7])
    kin = ca.Function("ik_step_kin", [q, pose, twist, par, lim], outs + [aux],
                      terms.name_in(), terms.name_out() + ["aux"], {"cse": True})
    return kin, ca.Function("ik_step_rate_aux", rate.sx_in(), rate.call(rate.sx_in()),
                            rate.name_in(), rate.name_out(), {"cse": True})


def default_par(dt: float) -> np.ndarray:
    v = np.array([p.default for p in PARAMS], dtype=float)
    v[PAR["dt"]] = dt
    return v


STOP_TIME = 0.1  # s: the default acceleration limit stops a joint from full speed in this


def default_lim(robot: Robot) -> np.ndarray:
    """q_min, q_max, qd_min, qd_max, qdd_max (the last: qd_max / STOP_TIME)."""
    return np.concatenate([robot.q_min, robot.q_max, -robot.qd_max, robot.qd_max,
                           robot.qd_max / STOP_TIME])


def _lit(v: float) -> str:
    if np.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return c_literal(float(v), False)


# the fields of tvude_ik_ctx (templates/tvude_ik.h), for bindings
CTX_FIELDS = ("par", "lim", "q", "q_des", "qd_des", "qdd_des", "err", "sigma", "act",
              "iterations", "steps", "status")


def render(robot: Robot, dt: float = 1e-3, *, oracles: bool = False) -> dict[str, str]:
    """The IK's files: tvude_ik_gen.h/.c generated (sizes, parameter indices, status bits,
    defaults, the terms), tvude_ik.h/.c and boxqp.h/.c hand-written (templates/). `oracles`:
    the C of ik_terms, ik_rate, ik_step_terms and ik_step_rate too, which the step does not
    call (the tests compare the step's functions with them; generating them costs time)."""
    n = robot.n
    kin, rate_aux = build_ik_step_split(robot)
    progs = [program(kin), program(rate_aux)]
    if oracles:
        progs += [program(build_ik_terms(robot)), program(build_ik_rate(robot)),
                  program(build_ik_step_terms(robot)), program(build_ik_step_rate(robot))]
    head = (f"Generated by tvude {__version__} (CasADi {ca.__version__}) from "
            f"{Path(robot.urdf_path).name} ({robot.base_link} -> {robot.tip_link}): the IK "
            "step of eq. (2). Do not edit.")
    h = [f"/* {head} */", "#ifndef TVUDE_IK_GEN_H", "#define TVUDE_IK_GEN_H", "",
         "#include <stdint.h>", "", "typedef double tvude_real;", f"#define TVUDE_IK_N {n}",
         f"#define TVUDE_IK_NPAR {NPAR}", f"#define TVUDE_IK_NAUX {max(1, kin.nnz_out(8))}",
         f"#define TVUDE_IK_GRAM {6 if n >= 6 else n}", ""]
    h += PARAMS.c_index_macros("TVUDE_IK_P", n, docs=True)
    h += [""] + c_ik_status()
    h += ["", "extern const tvude_real tvude_ik_default_par[TVUDE_IK_NPAR];",
          "extern const tvude_real tvude_ik_default_lim[5 * TVUDE_IK_N];", ""]
    for prog in progs:
        h += [f"/* {prog.n_ops} operations */", emit_c_function(prog, PREFIX, False)[0]]
    h += ["", "#endif /* TVUDE_IK_GEN_H */", ""]
    par = default_par(dt)
    c = [f"/* {head} */", '#include "tvude_ik_gen.h"', "",
         "#include <math.h>", "#include <string.h>", "", "#define FN(name) name",
         "#define ZERO ((tvude_real)0)", "#define ONE ((tvude_real)1)",
         "#define TVUDE_SIN(x) sin(x)", "#define TVUDE_COS(x) cos(x)",
         "#define tvude_sincos(x, s, c) (*(s) = sin(x), *(c) = cos(x))", "", *C_MIN_MAX,
         "const tvude_real tvude_ik_default_par[TVUDE_IK_NPAR] = {"
         + ", ".join(_lit(v) for v in par) + "};",
         "const tvude_real tvude_ik_default_lim[5 * TVUDE_IK_N] = {"
         + ", ".join(_lit(v) for v in default_lim(robot)) + "};", ""]
    for prog in progs:
        c += [emit_c_function(prog, PREFIX, False)[1], ""]
    files = {"tvude_ik_gen.h": "\n".join(h), "tvude_ik_gen.c": "\n".join(c)}
    for name in TEMPLATE_FILES:
        files[name] = (TEMPLATES / name).read_text()
    return files


def write_ik(robot: Robot, folder: Path) -> dict:
    """Write the IK step's C and its manifest (sizes, parameters, sha256 of every file) into
    an existing, empty `folder`; returns the manifest."""
    files = render(robot)
    for name, text in files.items():
        (folder / name).write_text(text)
    manifest = {"generator": f"tvude {__version__}", "n": robot.n, "npar": NPAR,
                "params": list(PARAMS.names),
                "files": {k: hashlib.sha256(v.encode()).hexdigest() for k, v in files.items()}}
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def generate_ik(robot: Robot, out_dir: str | Path) -> dict:
    """Write the IK step's C into `out_dir` (created, must not exist or be empty), atomically;
    returns its manifest."""
    with atomic_folder(out_dir) as tmp:
        return write_ik(robot, tmp)
