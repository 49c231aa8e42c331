"""The QP IK of eq. (2): its solver, its generated C, and what it does on real moves.

Oracles: scipy's bounded least squares (BVLS) for the box QP, CasADi's own evaluation of the SX
for the generated C, scipy's rotation vectors for the SO(3) log, Pinocchio's FK for where the
tool really is, and plain geometry (distance to the line) for path accuracy.
"""

from __future__ import annotations

import ctypes

import casadi as ca
import numpy as np
import pytest
from oracles import PinFK
from oracles import line_metrics as oracle_line_metrics
from scipy.optimize import lsq_linear
from scipy.spatial.transform import Rotation
from tvude.codegen.errors import ModelError
from tvude.codegen.ik import BIT, PAR, build_ik_rate, build_ik_terms, default_par, so3_log
from tvude.host.motion.cartesian_ik import CartesianIK, ClampingIK, IKOptions
from tvude.host.motion.ik_library import IKLibrary
from tvude.host.motion.trajectory import CartesianLine, Hold, JointMove, Trajectory
from tvude.host.motion.trajectory import so3_log as np_log

RATE = 1000.0
Q0 = np.array([0.3, 0.6, 0.9, 0.2, 0.7, 0.1])  # default arm, a bent, well-conditioned pose
QP0 = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8])  # panda, likewise
QU0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])  # ur5


@pytest.fixture(scope="module")
def ik(default_arm):
    return CartesianIK(default_arm, RATE)


@pytest.fixture(scope="module")
def lib(default_arm):
    return IKLibrary.build(default_arm, oracles=True)  # with the C of the unsplit functions


def pin_fk(robot) -> PinFK:
    pytest.importorskip("pinocchio", reason="Pinocchio (pip: pin) is not installed: no FK oracle")
    return PinFK(robot)


def line_metrics(fk: PinFK, plan, line) -> dict:
    return oracle_line_metrics(fk.many(plan.q_des), line.start, line.end)


def limit_violations(ik_, plan) -> tuple[int, int]:
    """Steps with a joint past its position limit; steps with a velocity past its limit (the
    commanded one or the one the positions imply)."""
    q, qd = plan.q_des, plan.qd_des
    pos = ((q < ik_.q_min) | (q > ik_.q_max)).any(1).sum()
    moved = np.diff(q, axis=0) * ik_.rate
    tol = 1e-9 * np.maximum(ik_.qd_max, 1)
    vel = ((qd > ik_.qd_max + tol) | (qd < ik_.qd_min - tol)).any(1).sum()
    vel += ((moved > ik_.qd_max + tol) | (moved < ik_.qd_min - tol)).any(1).sum()
    return int(pos), int(vel)


def jerk_rms(plan, dt) -> float:
    return float(np.sqrt(np.mean((np.diff(plan.q_des, 3, axis=0) / dt**3) ** 2)))


# -- the box-QP solver ----------------------------------------------------------------------
def _boxqp(lib):
    fn = lib.dll.boxqp_solve
    fn.argtypes = [ctypes.c_int, *[ctypes.c_void_p] * 4, ctypes.c_int, ctypes.c_void_p,
                   ctypes.c_void_p]
    fn.restype = ctypes.c_int

    def solve(H, f, lb, ub, x0=None, act=None):
        n = f.size
        H, f, lb, ub = (np.ascontiguousarray(a, dtype=float) for a in (H, f, lb, ub))
        x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
        a = np.zeros(n, dtype=np.int8) if act is None else np.array(act, dtype=np.int8)
        it = fn(n, *(v.ctypes.data for v in (H, f, lb, ub)), 100, x.ctypes.data, a.ctypes.data)
        return x, a, it

    return solve


def test_boxqp_matches_bounded_least_squares(lib):
    """Random SPD box QPs (H = AᵀA + λ²I, some bounds infinite, some fixed, random warm
    starts): the solution equals scipy's BVLS on [A; λI] x ≈ [b; 0]."""
    solve = _boxqp(lib)
    rng = np.random.default_rng(7)
    worst = 0.0
    for case in range(600):
        n = int(rng.integers(1, 8))
        A = rng.normal(size=(6, n)) * rng.choice([1e-3, 0.1, 1.0], size=n)
        lam = rng.choice([1e-3, 1e-2, 0.3])
        b = rng.normal(size=6)
        lb, ub = -rng.uniform(0, 2, n), rng.uniform(0, 2, n)
        lb[rng.random(n) < 0.15] = -np.inf
        ub[rng.random(n) < 0.15] = np.inf
        if case % 5 == 0:
            ub[0] = lb[0] = rng.uniform(-1, 1)  # a fixed variable
        H, f = A.T @ A + lam**2 * np.eye(n), -A.T @ b
        x0 = rng.uniform(-3, 3, n) if case % 2 else None
        act0 = rng.integers(-1, 2, n) if case % 3 else None
        x, act, it = solve(H, f, lb, ub, x0, act0)
        assert it > 0
        ref = lb.copy()  # fixed variables are substituted; BVLS solves for the others
        m = lb < ub
        if m.any():
            rhs = np.r_[b - A[:, ~m] @ lb[~m], np.zeros(m.sum())]
            ref[m] = lsq_linear(np.vstack([A[:, m], lam * np.eye(m.sum())]), rhs,
                                bounds=(lb[m], ub[m]), method="bvls", tol=1e-14).x
        assert ((x >= lb) & (x <= ub)).all()
        worst = max(worst, np.abs(x - ref).max() / max(1, np.abs(ref).max()))
        g = H @ x + f  # KKT: the gradient vanishes on free variables and points outwards
        free, low, high = act == 0, act == -1, act == 1
        assert np.abs(g[free]).max(initial=0) < 1e-9 * max(1, np.abs(f).max())
        assert (g[low] >= -1e-9).all() and (g[high] <= 1e-9).all()
    assert worst < 1e-8


def test_boxqp_rate_is_the_solutions_derivative(lib):
    """boxqp_rate against a finite difference of the solver along a random motion of H, f
    and the bounds, where the active set does not change."""
    solve = _boxqp(lib)
    rate = lib.dll.boxqp_rate
    rate.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 6
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(200):
        n = 6
        A, dA = rng.normal(size=(6, n)), rng.normal(size=(6, n))
        b, db = rng.normal(size=6), rng.normal(size=6)
        lb, ub, dl, du = -rng.uniform(0, 0.5, n), rng.uniform(0, 0.5, n), *rng.normal(size=(2, n))

        def qp(e, A=A, dA=dA, b=b, db=db, lb=lb, ub=ub, dl=dl, du=du):
            Ae, be = A + e * dA, b + e * db
            return Ae.T @ Ae + 1e-2 * np.eye(A.shape[1]), -Ae.T @ be, lb + e * dl, ub + e * du

        x0, act0, _ = solve(*qp(0.0))
        eps = 1e-6
        xp, actp, _ = solve(*qp(eps), x0, act0)
        xm, actm, _ = solve(*qp(-eps), x0, act0)
        if not (np.array_equal(actp, act0) and np.array_equal(actm, act0)):
            continue
        H, _, _, _ = qp(0.0)
        dH = dA.T @ A + A.T @ dA
        df = -(dA.T @ b + A.T @ db)
        r = dH @ x0 + df
        y = np.zeros(n)
        act = np.ascontiguousarray(act0)
        rate(n, *(np.ascontiguousarray(v).ctypes.data for v in (H, act, r, dl, du)),
             y.ctypes.data)
        assert np.abs(y - (xp - xm) / (2 * eps)).max() < 1e-6 * max(1, np.abs(y).max())
        checked += 1
    assert checked > 50


# -- the generated C and the SX ---------------------------------------------------------------
def test_generated_c_equals_casadi(default_arm, lib):
    """tvude_ik_gen_ik_terms / _ik_rate (our emitter's C) against CasADi's evaluation."""
    n = default_arm.n
    terms, rate_f = build_ik_terms(default_arm), build_ik_rate(default_arm)
    cf = [getattr(lib.dll, f"tvude_ik_gen_{k}") for k in ("ik_terms", "ik_rate")]
    rng = np.random.default_rng(5)
    lim = np.concatenate([default_arm.q_min, default_arm.q_max, -default_arm.qd_max,
                          default_arm.qd_max, 10 * default_arm.qd_max])
    par = default_par(1e-3)
    worst = 0.0
    for _ in range(200):
        q, x = rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
        tw, acc = rng.normal(size=6), rng.normal(size=6)
        ins = [q, T.ravel(), tw, par, lim]
        sizes = [n * n, n, n, n, 6, 6 * n]
        outs = [np.zeros(s) for s in sizes]
        cf[0](*(ctypes.c_void_p(np.ascontiguousarray(a).ctypes.data) for a in ins + outs))
        for ours, ref in zip(outs, terms(*ins), strict=True):
            ref = np.asarray(ref).ravel()
            worst = max(worst, np.abs(ours - ref).max() / max(1, np.abs(ref).max()))
        ins2 = [q, x, T.ravel(), tw, acc, par, lim]
        outs2 = [np.zeros(n) for _ in range(3)]
        cf[1](*(ctypes.c_void_p(np.ascontiguousarray(a).ctypes.data) for a in ins2 + outs2))
        for ours, ref in zip(outs2, rate_f(*ins2), strict=True):
            ref = np.asarray(ref).ravel()
            worst = max(worst, np.abs(ours - ref).max() / max(1, np.abs(ref).max()))
    assert worst < 1e-12


def test_so3_log_sx_against_scipy_and_nan_free():
    R = ca.SX.sym("R", 3, 3)
    phi = so3_log(R)
    f = ca.Function("log", [R], [phi, ca.jacobian(phi, ca.vec(R))])
    rng = np.random.default_rng(2)
    vecs = [rng.normal(size=3) * s for s in (0, 1e-8, 1e-3, 1.0, 2.5)]
    vecs += [np.array([np.pi, 0, 0]), np.array([0, np.pi - 1e-7, 0]),
             np.pi * np.ones(3) / np.sqrt(3)]
    for v in vecs:
        M = Rotation.from_rotvec(v).as_matrix()
        out, jac = (np.asarray(a) for a in f(M))
        assert np.isfinite(jac).all()
        back = Rotation.from_rotvec(out.ravel()).as_matrix()
        assert np.abs(back - M).max() < (1e-9 if np.linalg.norm(v) < 3.0 else 2e-6)
        if np.linalg.norm(v) < 3.0:
            assert np.abs(out.ravel() - v).max() < 1e-9
        # the path builder's numeric log (exact near π) agrees within the documented 1e-6
        assert np.abs(out.ravel() - np_log(M)).max() < 1e-6


# -- moves ---------------------------------------------------------------------------------------
LINES = [([0.10, -0.15, -0.10], None), ([-0.12, 0.0, 0.15], None),
         ([-0.08, 0.12, 0.05], (0.3, -0.2, 0.25)), ([0.0, 0.0, -0.2], (0.0, 0.4, 0.0))]


@pytest.mark.parametrize("delta, turn", LINES)
def test_straight_lines_reach_the_target_and_stay_on_the_line(default_arm, ik, delta, turn):
    fk = pin_fk(default_arm)
    T0 = fk(Q0)
    T1 = T0.copy()
    T1[:3, 3] += delta
    if turn is not None:
        T1[:3, :3] = T0[:3, :3] @ Rotation.from_rotvec(turn).as_matrix()
    line = CartesianLine(T0, T1, orientation="interpolate" if turn else "hold")
    plan = ik.run(Trajectory([line]), Q0)
    m = line_metrics(fk, plan, line)
    assert m["end_pos"] < 1e-4 and m["end_rot"] < 1e-3
    assert m["dev"] < 5e-4
    if turn is None:
        assert m["rot"] < 1e-3
    assert limit_violations(ik, plan) == (0, 0)
    assert plan.ok and not plan.messages and plan.flags() == []


def test_qdd_des_is_the_derivative_of_qd_des(default_arm, ik):
    """q̈_des is the time derivative of the QP's solution along the path: against a central
    difference of the step itself along (q + h q̇, t + h), and against the setpoint sequence."""
    line = CartesianLine.from_robot(default_arm, Q0, np.asarray(default_arm.fk(Q0))[:3, 3]
                                    + [0.1, -0.15, -0.1])
    traj = Trajectory([line])
    plan = ik.run(traj, Q0)
    c, h = ik.ctx, 1e-6
    for k in range(20, plan.t.size - 20, 97):
        got = []
        for sign in (1, -1):
            c.reset(plan.q_des[k] + sign * h * plan.qd_des[k])
            c.qd_des[:] = plan.qd_des[k]  # the acceleration window around the same q̇
            s = traj.sample(plan.t[k] + sign * h)
            c.pose[...], c.twist[:], c.accel[:] = s.T[0], s.V[0], s.A[0]
            c.step()
            got.append(c.qd_des.copy())
        fd = (got[0] - got[1]) / (2 * h)
        assert np.abs(fd - plan.qdd_des[k]).max() < 1e-6 * max(1, np.abs(fd).max())
    # the sequence: equal but for the discrete loop's feedback on its own O(Δt²) residual
    # (q̈ sees K²e, with e ~ 1e-7 m here), 0.2 % of the peak at most
    fd = (plan.qd_des[2:] - plan.qd_des[:-2]) * (RATE / 2)
    assert np.abs(fd - plan.qdd_des[1:-1]).max() < 2e-3 * np.abs(plan.qdd_des).max()
    # and q_des integrates q̇_des (second order, the IK's own Taylor step)
    step = plan.q_des[1:] - plan.q_des[:-1]
    taylor = plan.qd_des[:-1] / RATE + plan.qdd_des[:-1] / (2 * RATE**2)
    assert np.abs(step - taylor).max() < 1e-12


@pytest.mark.parametrize("which", ["panda", "ur5"])
def test_other_arms(request, which):
    robot = request.getfixturevalue(which)
    q0 = QP0 if which == "panda" else QU0
    ik_ = CartesianIK(robot, RATE)
    fk = pin_fk(robot)
    T0 = fk(q0)
    T1 = T0.copy()
    T1[:3, 3] += [0.1, 0.15, -0.1]
    T1[:3, :3] = T0[:3, :3] @ Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    line = CartesianLine(T0, T1)
    plan = ik_.run(Trajectory([line, Hold(0.2)]), q0)
    m = line_metrics(fk, plan, line)
    assert m["end_pos"] < 1e-4 and m["end_rot"] < 1e-3 and m["dev"] < 5e-4
    assert limit_violations(ik_, plan) == (0, 0) and plan.ok


def test_step_api_gives_the_same_setpoints_as_run(default_arm, ik):
    line = CartesianLine.from_robot(default_arm, Q0, np.asarray(default_arm.fk(Q0))[:3, 3]
                                    + [0.05, 0.05, -0.05], duration=0.5)
    traj = Trajectory([line])
    plan = ik.run(traj, Q0)
    ik.reset(Q0)
    for k, t in enumerate(plan.t):
        q, qd, qdd, status = ik.follow(traj.sample(t))
        assert np.array_equal(q, plan.q_des[k]) and np.array_equal(qd, plan.qd_des[k])
        assert np.array_equal(qdd, plan.qdd_des[k]) and status == plan.status[k]


@pytest.mark.parametrize("cls", [CartesianIK, ClampingIK])
def test_a_hold_stops_stepping_at_the_fixed_point_with_the_same_bits(default_arm, cls,
                                                                     monkeypatch):
    """`run` over a line and a long hold: every setpoint equals that of the C stepping every
    row, and fewer rows were stepped (the hold reached the IK's fixed point)."""
    from tvude.host.motion import ik_library as ik_lib

    planner = cls(default_arm, RATE)
    line = CartesianLine.from_robot(default_arm, Q0, np.asarray(default_arm.fk(Q0))[:3, 3]
                                    + [0.05, 0.05, -0.05], duration=0.5)
    traj = Trajectory([line, Hold(1.5)])
    stepped = []
    run = ik_lib.IKContext.run

    def counting(self, pose, *args, **kw):
        stepped.append(len(pose))
        return run(self, pose, *args, **kw)

    monkeypatch.setattr(ik_lib.IKContext, "run", counting)
    plan = planner.run(traj, Q0)
    monkeypatch.setattr(ik_lib.IKContext, "run", run)
    assert sum(stepped) < 0.8 * len(plan.t)
    assert planner.ctx.ctx.steps == len(plan.t)  # the steps copied count as steps
    t, seg = traj.grid(RATE)
    planner.reset(Q0)
    every = [planner.ctx.run(*(lambda s: (s.T, s.V, s.A))(traj.sample_segment(i, t[seg == i])))
             for i in range(2)]
    for name in ("q_des", "qd_des", "qdd_des", "err", "sigma", "status"):
        ref = np.concatenate([e[name] for e in every])
        assert np.array_equal(ref, getattr(plan, name)), name


@pytest.mark.parametrize("cls", [CartesianIK, ClampingIK])
def test_the_c_hold_computes_fewer_steps_with_the_bits_of_every_step(default_arm, cls):
    """tvude_ik_hold after a line: it computes fewer steps than it fills (the fixed point is
    reached), and every row, the context's state and its step count equal those of stepping
    every row (tvude_ik_run over as many copies of the reference)."""
    planner = cls(default_arm, RATE)
    line = CartesianLine.from_robot(default_arm, Q0, np.asarray(default_arm.fk(Q0))[:3, 3]
                                    + [0.05, 0.05, -0.05], duration=0.5)
    s = line.sample(np.arange(501) / RATE)
    k = 1500
    pose = np.broadcast_to(line.end, (k, 4, 4))
    z = np.zeros((k, 6))
    results = []
    for held in (True, False):
        ctx = planner.ctx
        planner.reset(Q0)
        ctx.run(s.T, s.V, s.A)
        out = ctx.hold(line.end, z[0], z[0], k) if held else ctx.run(pose, z, z)
        results.append((out, ctx.state(), int(ctx.ctx.steps), ctx.held_steps))
    (held, state_h, steps_h, computed), (every, state_e, steps_e, _) = results
    assert 0 < computed < k // 2
    for name in ("q_des", "qd_des", "qdd_des", "err", "sigma", "status"):
        assert np.array_equal(held[name], every[name]), name
    assert state_h == state_e and steps_h == steps_e == 501 + k


# -- edges: limits, singularities, the unreachable, outside the limits ---------------------------
def _edge_cases(default_arm, panda):
    T0 = np.asarray(default_arm.fk(Q0))
    elbow = default_arm.q_max.copy()
    elbow[2] = 1.6
    Tp = np.asarray(panda.fk(QP0))
    j1 = panda.q_max.copy()
    j1[0] = 0.05
    out = {
        # the line needs the elbow past 1.6 rad: a 6-joint arm cannot follow, best effort
        "elbow limit": (default_arm, Q0, {"q_max": elbow}, [-0.2, 0.05, -0.1], {}),
        # past the wrist singularity (q5 near 0): the forearm roll hits its velocity limit
        "wrist singularity": (default_arm, Q0, {}, [-0.15, -0.05, -0.2], {}),
        # far outside the workspace: stretches towards it and stays
        "unreachable": (default_arm, Q0, {}, [0.5, 0.3, 0.2], {"v_max": 0.3}),
        # a redundant arm keeps the line with a joint held at its limit
        "panda joint limit": (panda, QP0, {"q_max": j1}, [0.0, 0.2, 0.0], {}),
    }
    return {k: (r, q, lim, CartesianLine(np.asarray(r.fk(q)), np.asarray(r.fk(q))[:3, 3]
                                         + d, **kw))
            for k, (r, q, lim, d, kw) in out.items()} | {"_T0": T0, "_Tp": Tp}


@pytest.mark.parametrize("case", ["elbow limit", "wrist singularity", "unreachable",
                                  "panda joint limit"])
def test_limits_are_never_exceeded_at_the_edges(default_arm, panda, case):
    robot, q0, lim, line = _edge_cases(default_arm, panda)[case]
    plans = {}
    for cls in (CartesianIK, ClampingIK):
        ik_ = cls(robot, RATE, **lim)
        plans[cls] = plan = ik_.run(Trajectory([line, Hold(0.5)]), q0)
        for a in (plan.q_des, plan.qd_des, plan.qdd_des, plan.err):
            assert np.isfinite(a).all()
        assert limit_violations(ik_, plan) == (0, 0)
        assert plan.messages and all("\n" not in m for m in plan.messages)
    if case == "panda joint limit":  # the redundant arm keeps the path, joint 1 at its limit
        m = line_metrics(pin_fk(robot), plans[CartesianIK], line)
        assert m["dev"] < 5e-4 and m["end_pos"] < 1e-4


def test_unreachable_target_best_effort(default_arm, ik):
    T0 = np.asarray(default_arm.fk(Q0))
    target = T0[:3, 3] + [0.5, 0.3, 0.2]
    line = CartesianLine(T0, target, v_max=0.3)
    plan = ik.run(Trajectory([line, Hold(1.0)]), Q0)
    assert not plan.ok
    assert any(m.startswith("target not reached") for m in plan.messages)
    assert plan.final_error[0] > 0.3  # really unreachable: the arm reaches 0.6 m
    fk = pin_fk(default_arm)
    p_end = fk(plan.q_des[-1])[:3, 3]
    shoulder = np.array([0.0, 0.0, 0.10])
    # best effort: the arm is stretched out (its reach is 0.6 m) and points at the target
    assert np.linalg.norm(p_end - shoulder) > 0.55
    to_target = (target - shoulder) / np.linalg.norm(target - shoulder)
    to_tool = (p_end - shoulder) / np.linalg.norm(p_end - shoulder)
    assert to_target @ to_tool > 0.98
    assert np.abs(plan.qd_des[-100:]).max() < 1e-3  # and it has come to rest


def test_path_through_a_shoulder_singularity(default_arm, ik):
    """The wrist centre crosses the base axis (where joint 1's column and the others' become
    dependent): the line is still followed and the singularity is reported."""
    L1, L2 = 0.26, 0.24  # shoulder to elbow, elbow to wrist centre (docs/default-arm.md)
    wx, wz, pitch = -0.06, 0.30, np.pi / 2  # wrist centre relative to the shoulder; tool along x
    q3 = np.arccos((wx * wx + wz * wz - L1 * L1 - L2 * L2) / (2 * L1 * L2))
    q2 = np.arctan2(wx, wz) - np.arctan2(L2 * np.sin(q3), L1 + L2 * np.cos(q3))
    q0 = np.array([0.0, q2, q3, 0.0, pitch - q2 - q3, 0.0])
    fk = pin_fk(default_arm)
    T0 = fk(q0)
    wrist = T0[:3, 3] - 0.10 * T0[:3, 2]
    assert np.abs(wrist - [wx, 0, wz + 0.10]).max() < 1e-9  # the geometry is as intended
    line = CartesianLine(T0, T0[:3, 3] + [-2 * wx, 0.0, 0.0])  # wrist x: -0.06 → +0.06
    plan = ik.run(Trajectory([line]), q0)
    m = line_metrics(fk, plan, line)
    assert "SINGULAR" in plan.flags() and any("singularity" in s for s in plan.messages)
    assert m["dev"] < 5e-4 and m["end_pos"] < 1e-4 and m["end_rot"] < 1e-3 and m["rot"] < 1e-3
    assert limit_violations(ik, plan) == (0, 0)


def test_start_outside_the_limits(default_arm, ik):
    q0 = Q0.copy()
    q0[2] = default_arm.q_max[2] + 0.05  # the elbow 50 mrad past its limit
    line = CartesianLine.from_robot(default_arm, q0, np.asarray(default_arm.fk(q0))[:3, 3]
                                    + [0.1, 0.0, 0.0])
    plan = ik.run(Trajectory([line, Hold(0.5)]), q0)
    over = np.maximum(plan.q_des - ik.q_max, ik.q_min - plan.q_des).max(1)
    assert (np.diff(over[over > 0]) < 0).all()  # only ever back towards the range
    inside = np.flatnonzero(over <= 0)
    assert inside.size and (over[inside[0]:] <= 0).all()  # and once inside, stays
    assert np.isfinite(plan.qd_des).all() and limit_violations(ik, plan)[1] == 0
    assert any(m.startswith("start outside") for m in plan.messages)


def test_qp_output_satisfies_its_constraints(panda):
    """Per step of a move held by a joint limit: q̇ within the QP's box (rebuilt with CasADi
    from q_des and the reference) and the KKT conditions."""
    q_max = panda.q_max.copy()
    q_max[0] = 0.05
    ik_ = CartesianIK(panda, RATE, q_max=q_max)
    line = CartesianLine.from_robot(panda, QP0, np.asarray(panda.fk(QP0))[:3, 3] + [0, 0.2, 0])
    traj = Trajectory([line])
    plan = ik_.run(traj, QP0)
    assert plan.flags() == ["POS_LIMIT"]
    terms = build_ik_terms(panda)
    par = ik_.ctx.par.copy()
    lim = ik_.ctx.lim.copy()
    n, worst, active = panda.n, 0.0, 0
    for k in range(1, plan.t.size, 7):
        s = traj.sample(plan.t[k])
        H, f, lb, ub, _, _ = (np.asarray(a).ravel() for a in
                              terms(plan.q_des[k], s.T[0].ravel(), s.V[0], par, lim))
        H = H.reshape(n, n)
        a = lim[4 * n:] / RATE  # the acceleration box around the last step's q̇
        lo = np.maximum(lb, np.minimum(plan.qd_des[k - 1] - a, ub))
        hi = np.minimum(ub, np.maximum(plan.qd_des[k - 1] + a, lb))
        x = plan.qd_des[k]
        assert ((x >= lo - 1e-12) & (x <= hi + 1e-12)).all()
        g = H @ x + f
        scale = max(1.0, np.abs(f).max())
        at_lo, at_hi = np.abs(x - lo) < 1e-12, np.abs(x - hi) < 1e-12
        free = ~(at_lo | at_hi)
        worst = max(worst, np.abs(g[free]).max(initial=0) / scale)
        assert (g[at_lo & ~at_hi] >= -1e-9 * scale).all()
        assert (g[at_hi & ~at_lo] <= 1e-9 * scale).all()
        active += int((~free).any())
    assert worst < 1e-9 and active > 10


def test_qp_is_smoother_than_clamping_at_position_limits(default_arm, panda):
    """The paper's claim (section II): where a position limit binds, the QP's joint path is
    smoother and follows the line at least as well; neither passes a limit. (Where only a
    velocity limit binds, near the wrist singularity, the QP is not smoother: docs/ik.md.)"""
    cases = _edge_cases(default_arm, panda)
    for case in ("elbow limit", "panda joint limit"):
        robot, q0, lim, line = cases[case]
        fk = pin_fk(robot)
        got = {}
        for cls in (CartesianIK, ClampingIK):
            ik_ = cls(robot, RATE, **lim)
            plan = ik_.run(Trajectory([line, Hold(0.3)]), q0)
            got[cls] = (jerk_rms(plan, ik_.dt), line_metrics(fk, plan, line),
                        limit_violations(ik_, plan))
        (jq, mq, vq), (jc, mc, vc) = got[CartesianIK], got[ClampingIK]
        assert vq == vc == (0, 0)
        assert jq < jc / 10, (case, jq, jc)
        assert mq["dev"] <= mc["dev"] and mq["rot"] <= mc["rot"]


# -- bad input ----------------------------------------------------------------------------------
def test_bad_input_is_a_one_line_model_error(default_arm, ik):
    n = default_arm.n
    lo = default_arm.q_min.copy()
    lo[1] = 3.0
    bad = [
        (lambda: CartesianIK(default_arm, RATE, frame="no_such_link"), "unknown frame"),
        (lambda: CartesianIK(default_arm, RATE, frame="wrist_link"), "tip link"),
        (lambda: CartesianIK(default_arm, 0.0), "positive"),
        (lambda: CartesianIK(default_arm, RATE, q_min=lo), "min 3 > max"),
        (lambda: CartesianIK(default_arm, RATE, qd_max=[1.0] * (n - 1)), "expected"),
        (lambda: CartesianIK(default_arm, RATE, qd_min=np.full(n, 0.5)), "contain 0"),
        (lambda: CartesianIK(default_arm, RATE, options=IKOptions(k_pos=2000.0)), "rate"),
        (lambda: CartesianIK(default_arm, RATE, options=IKOptions(limit_tau=1e-4)), "period"),
        (lambda: CartesianIK(default_arm, RATE, options=IKOptions(damping=np.nan)), "finite"),
        (lambda: ik.step(np.full((4, 4), np.nan)), "NaN"),
        (lambda: ik.step(np.eye(3)), "4x4"),
        (lambda: ik.run(Trajectory([Hold(1.0, pose=np.eye(4))]), Q0), "away from the tool"),
        (lambda: ik.run(Trajectory([JointMove(Q0, Q0 + 3.0, duration=0.5)]), Q0), "outside"),
        (lambda: ik.run(Trajectory([JointMove(Q0 + 0.1, Q0, duration=1.0)]), Q0), "away"),
        (lambda: ik.run(Trajectory([Hold(1.0, q=Q0)]), np.full(n, np.nan)), "NaN"),
        (lambda: CartesianLine.from_robot(default_arm, Q0, [0, 0, 1], duration=0.0), "positive"),
        (lambda: CartesianLine.from_robot(default_arm, Q0, [0, 0, 1], duration=-2), "positive"),
    ]
    for make, words in bad:
        with pytest.raises(ModelError) as info:
            make()
        assert "\n" not in str(info.value) and words in str(info.value), str(info.value)


def test_c_step_holds_still_on_nan_and_never_outputs_nan(default_arm, lib):
    ctx = lib.context(Q0)
    ctx.par[:] = default_par(1e-3)
    ctx.pose[...] = np.asarray(default_arm.fk(Q0))
    ctx.pose[0, 3] = np.nan
    status = ctx.step()
    assert status & BIT["BAD_INPUT"]
    assert np.array_equal(ctx.q, Q0) and (ctx.qd_des == 0).all() and (ctx.qdd_des == 0).all()
    ctx.pose[...] = np.asarray(default_arm.fk(Q0))
    ctx.par[PAR["damping"]] = ctx.par[PAR["lm_damping"]] = 0.0  # a singular Hessian
    ctx.q[:] = 0.0  # the stretched pose: J loses rank
    ctx.pose[...] = np.asarray(default_arm.fk(np.zeros(6)))
    ctx.pose[2, 3] += 0.5
    for _ in range(5):
        ctx.step()
        assert np.isfinite(ctx.qd_des).all() and np.isfinite(ctx.q).all()


def test_mixed_trajectory_line_hold_joint_move_line(default_arm, ik):
    """Segments of both kinds in one run: a joint move after a line starts where the IK
    arrived; a line after a joint move starts at the FK of its end."""
    q1 = Q0 + np.array([0.2, -0.1, 0.1, 0.0, 0.1, 0.2])
    T1 = np.asarray(default_arm.fk(q1))
    traj = Trajectory([
        CartesianLine.from_robot(default_arm, Q0, np.asarray(default_arm.fk(Q0))[:3, 3]
                                 + [0.0, 0.05, 0.0]),
        Hold(0.2),
        JointMove(Q0, q1, duration=1.0),  # its start is re-based on where the IK arrived
        CartesianLine(T1, T1[:3, 3] + [0.0, 0.0, -0.05]),
        Hold(0.2),
    ])
    plan = ik.run(traj, Q0)
    assert plan.ok and limit_violations(ik, plan) == (0, 0)
    joint = plan.segment == 2  # the joint move's rows: no pose error, no σ, no status
    assert joint.any() and (plan.err[joint] == 0).all() and np.isnan(plan.sigma[joint]).all()
    assert (plan.status[joint] == 0).all() and np.isfinite(plan.sigma[~joint]).all()
    step = np.abs(np.diff(plan.q_des, axis=0)).max()
    assert step < 3.0 / RATE  # no jump anywhere, at the segment changes either
    fk = pin_fk(default_arm)
    assert np.linalg.norm(fk(plan.q_des[-1])[:3, 3] - (T1[:3, 3] + [0, 0, -0.05])) < 1e-4


SHORT_ARM = """<robot name="three">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="2" effort="5"/>
  </joint>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01"
    iyz="0" izz="0.01"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="2" effort="5"/>
  </joint>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01"
    iyz="0" izz="0.01"/></inertial></link>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="2" effort="5"/>
  </joint>
  <link name="l3"><inertial><origin xyz="0 0 0.15"/><mass value="1"/><inertia ixx="0.01"
    ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
</robot>
"""


def test_an_arm_with_fewer_joints_than_task_dimensions(tmp_path):
    """3 joints for a 6-D task: the position is followed as well as 3 joints allow, the
    orientation cannot be: best effort, reported, nothing NaN, no limit passed."""
    from tvude.codegen.model import load_robot

    urdf = tmp_path / "three.urdf"
    urdf.write_text(SHORT_ARM)
    robot = load_robot(urdf)
    ik3 = CartesianIK(robot, RATE)
    q0 = np.array([0.2, 0.4, 0.8])
    line = CartesianLine.from_robot(robot, q0, np.asarray(robot.fk(q0))[:3, 3] + [0.05, 0, 0])
    plan = ik3.run(Trajectory([line, Hold(0.3)]), q0)
    assert np.isfinite(plan.q_des).all() and np.isfinite(plan.qdd_des).all()
    assert limit_violations(ik3, plan) == (0, 0)
    assert plan.messages and not plan.ok
