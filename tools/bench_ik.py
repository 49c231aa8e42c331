#!/usr/bin/env python3
"""µs per IK step: tvude's QP IK (eq. 2, generated C through ctypes) against pink, one run.

Same robot, same task — a straight line of the tool (orientation held) and a hold, sampled at
the control rate — for both: tvude's `CartesianIK.step` (Jacobian, pose error, the box QP and
q̈_des in one C call) against pink's FrameTask + solve_ik + integrate (Pinocchio kinematics,
qpsolvers) with its fastest available solver, picked by measurement in the same run. Both are
timed step by step, alternating runs; medians. Path error (Pinocchio's FK of each step's q
against the reference pose at that time, and the distance of the tool from the line) and limit
violations are counted for both. Further tables: the box-QP solver against CasADi's conic
solvers and qpsolvers' on the same QPs (with active bounds), and the QP against the clamping
baseline (the paper's smoothness claim) on moves where limits bind.

    python tools/bench_ik.py [--robot default|ur5|panda|URDF] [--rate 1000] [--reps 5]
                             [--json FILE] [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import statistics
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np

# the Pinocchio FK and the line geometry are the tests' oracles (tests/oracles.py): the
# benchmark scores both IKs' paths with the same independent reading the tests use
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from oracles import PinFK, line_metrics  # noqa: E402

ERD = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data/robots"
ROBOTS = {  # name: (URDF or None for the default arm, load options, start q, line offset)
    "default": (None, {}, [0.3, 0.6, 0.9, 0.2, 0.7, 0.1], [0.10, -0.15, -0.10]),
    "ur5": (ERD / "ur_description/urdf/ur5_robot.urdf", {"snap_angle": 0},
            [0.0, -1.2, 1.5, -1.9, -1.57, 0.0], [0.10, 0.15, -0.10]),
    "panda": (ERD / "panda_description/urdf/panda.urdf", {},
              [0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8], [0.10, 0.15, -0.10]),
}


def load(name: str):
    from tvude.codegen.model import load_robot

    if name in ROBOTS:
        urdf, kw, q0, delta = ROBOTS[name]
        return load_robot(urdf, **kw), np.array(q0), np.array(delta)
    robot = load_robot(name)
    return robot, np.clip(np.zeros(robot.n), robot.q_min, robot.q_max), np.array([0.05, 0, 0])


def path_metrics(pin_, Q, ref_T, line, q_min, q_max, qd, qd_max) -> dict:
    from tvude.host.motion.trajectory import so3_log

    T = pin_.many(Q)
    geometry = line_metrics(T, line.start, line.end)
    rot = [np.linalg.norm(so3_log(R.T @ Rr)) for R, Rr in zip(T[:, :3, :3], ref_T[:, :3, :3],
                                                                strict=True)]
    tol = 1e-9 * np.maximum(qd_max, 1)
    return {"track_mm": float(np.linalg.norm(T[:, :3, 3] - ref_T[:, :3, 3], axis=1).max() * 1e3),
            "line_mm": geometry["dev"] * 1e3,
            "rot_mrad": float(max(rot) * 1e3),
            "final_mm": geometry["end_pos"] * 1e3,
            "pos_violations": int(((Q < q_min) | (Q > q_max)).any(1).sum()),
            "vel_violations": int((np.abs(qd) > qd_max + tol).any(1).sum())}


# -- the two IKs, step by step ---------------------------------------------------------------
def run_ours(planner, q0, S):
    n, K = planner.n, S.t.size
    Q, QD, times = np.empty((K, n)), np.empty((K, n)), np.empty(K)
    planner.reset(q0)
    step, clock = planner.step, time.perf_counter_ns
    for k in range(K):
        T, V, A = S.T[k], S.V[k], S.A[k]
        t0 = clock()
        q, qd, _, _ = step(T, V, A)
        times[k] = clock() - t0
        Q[k], QD[k] = q, qd
    return Q, QD, times


def run_pink(pin_, robot, q0, targets, dt, solver):
    import pink
    from pink.tasks import FrameTask

    conf = pink.Configuration(pin_.model, pin_.data, pin_.to_pin(q0))
    task = FrameTask(robot.tip_link, position_cost=1.0, orientation_cost=1.0)
    K = len(targets)
    Q, QD, times = np.empty((K, robot.n)), np.empty((K, robot.n)), np.empty(K)
    clock = time.perf_counter_ns
    for k in range(K):
        Q[k] = pin_.from_pin(conf.q)
        t0 = clock()
        task.set_target(targets[k])  # dead-beat on the next sample: pink's way to track
        v = pink.solve_ik(conf, [task], dt, solver=solver)
        conf.integrate_inplace(v, dt)
        times[k] = clock() - t0
        QD[k] = v
    return Q, QD, times


def compare_with_pink(robot, q0, delta, rate, reps, quick) -> dict:
    import pinocchio as pin
    import qpsolvers
    from tvude.host.motion.cartesian_ik import CartesianIK
    from tvude.host.motion.trajectory import CartesianLine, CartesianSamples, Hold, Trajectory

    planner = CartesianIK(robot, rate)
    pin_ = PinFK(robot)
    T0 = pin_(q0)
    line = CartesianLine(T0, T0[:3, 3] + delta)
    traj = Trajectory([line, Hold(0.3)])
    t, seg = traj.grid(rate)
    parts = [traj.sample_segment(i, t[seg == i]) for i in range(len(traj.segments))]
    S = CartesianSamples(t, *(np.concatenate([getattr(p, f) for p in parts])
                              for f in ("T", "V", "A")))
    targets = [pin.SE3(S.T[min(k + 1, t.size - 1)]) for k in range(t.size)]
    dt = 1.0 / rate
    # pink's fastest available solver, by measurement (a quarter of the task each)
    solvers = {}
    for name in qpsolvers.available_solvers:
        try:
            _, _, tm = run_pink(pin_, robot, q0, targets[: t.size // 4], dt, name)
            solvers[name] = float(np.median(tm) / 1e3)
        except Exception as exc:  # a solver that fails here is not the fastest
            solvers[name] = f"failed: {type(exc).__name__}"
    timed = {k: v for k, v in solvers.items() if isinstance(v, float)}
    best = min(timed, key=timed.get)
    ours_t, pink_t = [], []
    for _ in range(1 if quick else reps):
        Qo, QDo, tm = run_ours(planner, q0, S)
        ours_t.append(tm)
        Qp, QDp, tm = run_pink(pin_, robot, q0, targets, dt, best)
        pink_t.append(tm)
    batch = []
    for _ in range(1 if quick else reps):
        t0 = time.perf_counter()
        planner.run(traj, q0)
        batch.append((time.perf_counter() - t0) / t.size * 1e6)
    args = (line, planner.q_min, planner.q_max)
    return {
        "ours_us": float(np.median(np.concatenate(ours_t)) / 1e3),
        "ours_batch_us": float(statistics.median(batch)),
        "pink_us": float(np.median(np.concatenate(pink_t)) / 1e3),
        "pink_solver": best, "pink_solvers_us": solvers, "steps": int(t.size),
        "ours": path_metrics(pin_, Qo, S.T, *args, QDo, planner.qd_max),
        "pink": path_metrics(pin_, Qp, S.T, *args, QDp, planner.qd_max),
    }


# -- the box-QP solver against CasADi's and qpsolvers' --------------------------------------
@contextlib.contextmanager
def quiet():
    """C-level stdout to /dev/null (solvers that print from C)."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(null)
        os.close(saved)


def qp_instances(robot, q0, delta, rate, count):
    """QPs of eq. (2) along a move where a joint limit binds (so bounds are active)."""
    from tvude.codegen.ik import build_ik_terms
    from tvude.host.motion.cartesian_ik import CartesianIK
    from tvude.host.motion.trajectory import CartesianLine, Trajectory

    T0 = np.asarray(robot.fk(q0))
    probe = CartesianIK(robot, rate).run(Trajectory([CartesianLine(T0, T0[:3, 3] + delta)]), q0)
    q_max = np.maximum(probe.q_des.max(0) - 0.5 * np.ptp(probe.q_des, 0), q0 + 0.01)
    planner = CartesianIK(robot, rate, q_max=np.minimum(q_max, robot.q_max))
    traj = Trajectory([CartesianLine(T0, T0[:3, 3] + delta)])
    plan = planner.run(traj, q0)
    terms = build_ik_terms(robot)
    n, par, lim = robot.n, planner.ctx.par.copy(), planner.ctx.lim.copy()
    out = []
    for k in np.linspace(0, plan.t.size - 1, count).astype(int):
        s = traj.sample(plan.t[k])
        H, f, lb, ub, _, _ = (np.asarray(a, dtype=float).ravel() for a in
                              terms(plan.q_des[k], s.T[0].ravel(), s.V[0], par, lim))
        out.append((H.reshape(n, n), f, lb, ub))
    return out


HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "boxqp.h"
static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}
int main(int argc, char **argv) {
    FILE *fp = fopen(argv[1], "rb");
    int n, count, reps = atoi(argv[2]), r, k, i, warm;
    double *d, x[BOXQP_NMAX];
    signed char act[BOXQP_NMAX];
    size_t m;
    if (!fp || fread(&n, sizeof n, 1, fp) != 1 || fread(&count, sizeof count, 1, fp) != 1)
        return 1;
    m = (size_t)count * (n * n + 3 * n);
    d = malloc(m * sizeof *d);
    if (fread(d, sizeof *d, m, fp) != m) return 1;
    for (warm = 0; warm < 2; warm++) {
        for (r = 0; r < 7; r++) {
            double t0 = now(), sink = 0;
            for (i = 0; i < n; i++) { x[i] = 0; act[i] = 0; }
            for (k = 0; k < reps * count; k++) {
                double *q = d + (size_t)(k % count) * (n * n + 3 * n);
                if (!warm)
                    for (i = 0; i < n; i++) { x[i] = 0; act[i] = 0; }
                boxqp_solve(n, q, q + n * n, q + n * n + n, q + n * n + 2 * n, 50, x, act);
                sink += x[0];
            }
            printf("%d %.3f %g\n", warm, (now() - t0) / (reps * count), sink);
        }
    }
    return 0;
}
"""


def time_boxqp_in_c(lib_dir: Path, qps, reps: int) -> dict:
    """ns per solve of the C box QP on the same instances, timed in C (cold and warm start,
    the instances in path order, as the IK meets them): median of 7 runs."""
    import subprocess
    import tempfile

    from tvude.codegen.errors import ToolchainError
    from tvude.codegen.toolchain import find_compiler

    try:
        gcc = find_compiler("the box-QP timing harness")
    except ToolchainError:
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        n = qps[0][1].size
        blob = np.concatenate([np.r_[H.ravel(), f, lb, ub] for H, f, lb, ub in qps])
        (work / "qps.bin").write_bytes(np.array([n, len(qps)], np.int32).tobytes()
                                       + blob.astype(np.float64).tobytes())
        (work / "h.c").write_text(HARNESS)
        exe = work / "h"
        subprocess.run([gcc, "-std=c99", "-D_POSIX_C_SOURCE=199309L", "-O2", "-ffp-contract=off",
                        f"-I{lib_dir}", str(work / "h.c"), str(lib_dir / "boxqp.c"), "-o",
                        str(exe), "-lm"], check=True)
        out = subprocess.run([str(exe), str(work / "qps.bin"), str(reps)], check=True,
                             capture_output=True, text=True).stdout.split("\n")
    rows = [line.split() for line in out if line.strip()]
    cold = [float(r[1]) for r in rows if r[0] == "0"]
    warm = [float(r[1]) for r in rows if r[0] == "1"]
    return {"cold_ns": statistics.median(cold), "warm_ns": statistics.median(warm)}


def bench_solvers(robot, q0, delta, rate, quick) -> dict:
    import casadi as ca
    import qpsolvers
    from tvude.host.motion.ik_library import IKLibrary

    qps = qp_instances(robot, q0, delta, rate, 40 if quick else 200)
    n = robot.n
    lib = IKLibrary.build(robot)
    fn = lib.dll.boxqp_solve
    fn.argtypes = [ctypes.c_int, *[ctypes.c_void_p] * 4, ctypes.c_int, ctypes.c_void_p,
                   ctypes.c_void_p]
    x, act = np.zeros(n), np.zeros(n, dtype=np.int8)
    ref, results = [], {}

    ptrs = [tuple(ctypes.c_void_p(a.ctypes.data) for a in qp) for qp in qps]
    xp, ap = ctypes.c_void_p(x.ctypes.data), ctypes.c_void_p(act.ctypes.data)
    index = {id(qp[1]): i for i, qp in enumerate(qps)}

    def ours(H, f, lb, ub):
        x[:] = 0
        act[:] = 0  # cold: no warm start (the IK warm-starts, which is faster still)
        fn(n, *ptrs[index[id(f)]], 50, xp, ap)
        return x

    solvers = {"tvude boxqp (C, ctypes)": ours}
    for name in ("qpoases", "osqp", "daqp", "proxqp", "qrqp", "hpipm"):
        if not ca.has_conic(name):
            continue
        opts = {"qpoases": {"printLevel": "none"}, "osqp": {"osqp": {"verbose": False,
                "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": False, "max_iter": 20000}},
                "qrqp": {"print_iter": False, "print_header": False},
                "hpipm": {"hpipm": {"print_level": 0}},
                "proxqp": {"proxqp": {"eps_abs": 1e-9, "max_iter": 10000}}, "daqp": {}}[name]
        try:
            with quiet():  # qpOASES prints its licence banner
                solver = ca.conic("s", name, {"h": ca.Sparsity.dense(n, n),
                                              "a": ca.Sparsity(0, n)},
                                  {"error_on_fail": False, **opts})
        except Exception:  # noqa: BLE001 (a plugin that does not load is skipped)
            continue
        solvers[f"casadi.conic {name}"] = (lambda s: lambda H, f, lb, ub: np.asarray(
            s(h=H, g=f, lbx=lb, ubx=ub)["x"]).ravel())(solver)
    G = np.vstack([np.eye(n), -np.eye(n)])
    for name in qpsolvers.available_solvers:
        solvers[f"qpsolvers {name} (pink's path)"] = (lambda nm: lambda H, f, lb, ub: qpsolvers
                                                      .solve_qp(H, f, G, np.r_[ub, -lb],
                                                                solver=nm))(name)
    for H, f, lb, ub in qps:  # the reference: the exact KKT point, by our solver then checked
        xr = ours(H, f, lb, ub).copy()
        g = H @ xr + f
        free = (xr > lb + 1e-12) & (xr < ub - 1e-12)
        assert np.abs(g[free]).max(initial=0) < 1e-9 and (g[xr <= lb + 1e-12] >= -1e-9).all()
        ref.append(xr)
    active = int(sum(((r <= lb + 1e-12) | (r >= ub - 1e-12)).any() for r, (_, _, lb, ub)
                     in zip(ref, qps, strict=True)))
    for label, solve in solvers.items():
        times, err = [], 0.0
        with quiet():
            solve(*qps[0])  # first call: plugin loading and set-up, not timed
        for _ in range(1 if quick else 3):
            for (H, f, lb, ub), xr in zip(qps, ref, strict=True):
                t0 = time.perf_counter_ns()
                xs = solve(H, f, lb, ub)
                times.append(time.perf_counter_ns() - t0)
                err = max(err, float(np.abs(np.asarray(xs) - xr).max()) if xs is not None
                          else float("inf"))
        results[label] = {"us": float(np.median(times) / 1e3), "max_err": err}
    in_c = time_boxqp_in_c(lib.path.parent, qps, 20 if quick else 200)
    return {"qps": len(qps), "with_active_bounds": active, "solvers": results,
            "boxqp_in_c": in_c}


# -- the QP against the clamping baseline ------------------------------------------------------
def smoothness(rate) -> dict:
    from tvude.host.motion.cartesian_ik import CartesianIK, ClampingIK
    from tvude.host.motion.trajectory import CartesianLine, Hold, Trajectory

    arm, _, _ = load("default")
    panda, qp0, _ = load("panda")
    q0 = np.array(ROBOTS["default"][2])
    elbow = arm.q_max.copy()
    elbow[2] = 1.6
    j1 = panda.q_max.copy()
    j1[0] = 0.05
    cases = {
        "elbow position limit (6 joints)": (arm, q0, {"q_max": elbow}, [-0.2, 0.05, -0.1], {}),
        "joint-1 position limit (panda, 7)": (panda, qp0, {"q_max": j1}, [0.0, 0.2, 0.0], {}),
        "wrist singularity, velocity limit": (arm, q0, {}, [-0.15, -0.05, -0.2], {}),
        "fast line, no limit binds": (arm, q0, {}, [0.1, -0.2, -0.15], {"v_max": 1.0,
                                                                         "a_max": 10.0}),
    }
    out = {}
    for label, (robot, qs, lim, delta, kw) in cases.items():
        pin_ = PinFK(robot)
        T0 = pin_(qs)
        line = CartesianLine(T0, T0[:3, 3] + delta, **kw)
        row = {}
        for name, cls, extra in (("qp", CartesianIK, {}), ("qp_eq2_only", CartesianIK,
                                                           {"qdd_max": np.inf}),
                                 ("clamp", ClampingIK, {})):
            ik = cls(robot, rate, **lim, **extra)
            plan = ik.run(Trajectory([line, Hold(0.3)]), qs)
            q, dt = plan.q_des, ik.dt
            m = path_metrics(pin_, q, np.array([line.end] * len(q)), line, ik.q_min, ik.q_max,
                             np.diff(q, axis=0) / dt, ik.qd_max)
            rot = line_metrics(pin_.many(q[::5]), line.start, line.end)["rot"]
            row[name] = {"jerk_rms": float(np.sqrt(np.mean((np.diff(q, 3, axis=0) / dt**3)**2))),
                         "acc_peak": float(np.abs(np.diff(q, 2, axis=0)).max() / dt**2),
                         "line_mm": m["line_mm"], "rot_mrad": float(rot * 1e3),
                         "final_mm": m["final_mm"],
                         "violations": m["pos_violations"] + m["vel_violations"]}
        out[label] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="default")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--json", default=None)
    ap.add_argument("--quick", action="store_true", help="one repetition, fewer QPs")
    args = ap.parse_args(argv)
    from tvude.codegen.errors import TvudeError

    try:
        robot, q0, delta = load(args.robot)
        res = compare_with_pink(robot, q0, delta, args.rate, args.reps, args.quick)
        solv = bench_solvers(robot, q0, delta, args.rate, args.quick)
        smooth = smoothness(args.rate)
    except TvudeError as exc:
        print(f"bench_ik: {exc}", file=sys.stderr)
        return 2
    ratio = res["ours_us"] / res["pink_us"]
    print(f"{robot.name}, {robot.n} joints, {args.rate:g} Hz; a {np.linalg.norm(delta):.3f} m "
          f"line + hold, {res['steps']} steps; medians over {1 if args.quick else args.reps} "
          "alternating runs")
    head = f"{'':<44}{'µs/step':>9}{'track µm':>10}{'line µm':>9}{'rot µrad':>10}" \
           f"{'final µm':>10}{'viol.':>7}"
    print(head)
    for label, us, m in (("tvude CartesianIK.step (C via ctypes)", res["ours_us"], res["ours"]),
                         (f"pink {res['pink_solver']} (FrameTask, solve_ik)", res["pink_us"],
                          res["pink"])):
        print(f"{label:<44}{us:>9.2f}{m['track_mm'] * 1e3:>10.3f}{m['line_mm'] * 1e3:>9.3f}"
              f"{m['rot_mrad'] * 1e3:>10.3f}{m['final_mm'] * 1e3:>10.3f}"
              f"{m['pos_violations'] + m['vel_violations']:>7d}")
    print(f"{'tvude CartesianIK.run (sampling + C loop)':<44}{res['ours_batch_us']:>9.2f}")
    print(f"ratio {ratio:.4f} (ours / pink, per step; target <= 0.1); pink's solvers: "
          + ", ".join(f"{k} {v:.1f} µs" if isinstance(v, float) else f"{k} {v}"
                      for k, v in res["pink_solvers_us"].items()))
    print(f"\nbox QP of eq. (2), {solv['qps']} instances ({solv['with_active_bounds']} with "
          "active bounds), cold start, called from Python:")
    for label, r in solv["solvers"].items():
        print(f"  {label:<40}{r['us']:>9.2f} µs   max |x - x*| {r['max_err']:.1e}")
    if solv["boxqp_in_c"]:
        c = solv["boxqp_in_c"]
        print(f"  tvude boxqp timed in C: {c['cold_ns']:.0f} ns cold, {c['warm_ns']:.0f} ns "
              "warm-started along the path")
    print("\nQP (eq. 2) against pseudo-inverse + clamping, same moves (rate "
          f"{args.rate:g} Hz): jerk RMS rad/s³, peak |q̈| rad/s², deviation from the line, "
          "orientation drift, violations")
    for label, row in smooth.items():
        print(f"  {label}")
        for name, m in row.items():
            print(f"    {name:<12} jerk {m['jerk_rms']:>9.1f}  q̈ {m['acc_peak']:>7.1f}  line "
                  f"{m['line_mm']:>8.3f} mm  rot {m['rot_mrad']:>8.3f} mrad  final "
                  f"{m['final_mm']:>8.3f} mm  viol {m['violations']}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "ratio": ratio,
            "peer": f"pink {res['pink_solver']} (FrameTask + solve_ik + integrate_inplace)",
            "robot": robot.name, "rate_hz": args.rate, "steps": res["steps"],
            "ours_us_median": res["ours_us"], "ours_batch_us_median": res["ours_batch_us"],
            "peer_us_median": res["pink_us"], "peer_solvers_us": res["pink_solvers_us"],
            "ours_path": res["ours"], "peer_path": res["pink"],
            "qp_solvers": solv, "qp_vs_clamping": smooth}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
