"""Mutation check: does the test suite catch the bugs that matter?

    python tools/mutants.py                 # every mutant, in parallel; exit 1 if one survives
    python tools/mutants.py --check         # only: does every mutant's old text still match?
    python tools/mutants.py --list
    python tools/mutants.py --only NAME [--only NAME ...] [--jobs N] [--json FILE]
    python tools/mutants.py --blind-spots --no-stop   # issue 15's, every test of each file

Each mutant (`MUTANTS`, one data table) is one small source edit, named by what it breaks:
a file, an exact old text that must occur in it exactly once, and the new text; plus the fast
tests that should catch it, the one meant to catch it first. A mutant is applied to a scratch
copy of the tree (the tracked files and the new untracked ones; never the working tree), and
pytest runs those tests there with `-x` (`--no-stop`: all of them, to see which fail): a
failing test kills it, a pass lets it survive.
`tvude.*` resolves to the scratch copy through a PYTHONPATH folder of symlinks named as the
package (`tvude/codegen` → `codegen/`, as pyproject's package-dir maps them), which Python's
path finder consults before the editable install's finder; every scratch copy is checked to
import from itself before any mutant runs.

First, every mutant's old text is checked against the current sources: one that no longer
occurs exactly once stops the run with its name (update the table when the code moves). Then
the selected tests run once on the unmutated copy: they must pass there, or a kill would mean
nothing. Mutants marked `blind_spot` are issue 15's: each runs only the test written for it.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"codegen": "codegen", "host": "host", "fmu": "fmu", "firmware": "firmware"}
TIMEOUT = 300  # s per mutant run: beyond it the mutant counts as killed (by the timeout)


@dataclass(frozen=True)
class Mutant:
    name: str  # what it breaks
    file: str  # relative to the repository root
    old: str  # must occur exactly once in `file`
    new: str
    tests: tuple[str, ...]  # pytest node ids, the fastest expected killer first
    blind_spot: bool = False  # one of issue 15's blind spots: `tests` is the test made for it


M = Mutant
PINOCCHIO = "tests/test_model_pinocchio.py::test_kinematics_and_dynamics_match_pinocchio"
CORE = "tests/test_core.py::test_host_c_equals_casadi"
UDE_EXACT = "tests/test_controllers.py::test_constant_disturbance_is_estimated_as_exp"

MUTANTS: tuple[Mutant, ...] = (
    # -- issue 15's blind spots, each with the test written for it -------------------------
    M("pd-ff-without-coulomb-compensation", "codegen/torque_law.py",
      "            + fc * ca.tanh(qd_des / eps))", "            )",
      ("tests/test_pd_ff_law.py",), True),
    M("torque-law-coriolis-sign", "codegen/torque_law.py",
      "return -kappa * S - d_hat + CORIOLIS[coriolis](chain, q, qd, z, zd)",
      "return (-kappa * S - d_hat + 2 * CORIOLIS[coriolis](chain, q, 0 * qd, z, zd)\n"
      "            - CORIOLIS[coriolis](chain, q, qd, z, zd))  # M ż − C z + g",
      ("tests/test_torque_law_closed_loop.py",), True),
    M("cosim-measurement-one-step-late", "host/sim/cosim.py",
      "step_fn(ctx, row + off_q, row + off_qd,",
      "step_fn(ctx, row - (k > 0) * row_plant + off_q, row - (k > 0) * row_plant + off_qd,",
      ("tests/test_cosim_engines.py",), True),   # the Python loop: the C loop's oracle
    M("plant-friction-without-stribeck", "fmu/templates/plant_model.c",
      "t->slide[k] = m->fric[k] + (x == 0 ? m->fric[N + k] : m->fric[N + k] * exp(-(x * x)));",
      "t->slide[k] = m->fric[k];",
      ("tests/test_plant_friction_law.py",), True),
    M("plant-payload-half-mass", "fmu/plant.py",
      "payload_tip = Inertia.from_com(pay[0], pay[1:4], Ic)",
      "payload_tip = Inertia.from_com(0.5 * pay[0], pay[1:4], Ic)",
      ("tests/test_plant_payload_pinocchio.py",), True),
    M("ik-upper-position-bound-loose", "codegen/ik.py",
      'hi = (L["q_max"] - m - q) / tau', 'hi = (L["q_max"] + 0.05 - m - q) / tau',
      ("tests/test_ik_position_bound.py",), True),
    # -- model -------------------------------------------------------------------------------
    M("rnea-gravity-upwards", "codegen/rnea.py",
      "av = ca.SX(-gravity) if gravity", "av = ca.SX(gravity) if gravity", (PINOCCHIO,)),
    M("rnea-velocity-product-dropped", "codegen/rnea.py",
      "bw, bv = cross(wV * z[i], A), cross(vV * z[i], A)", "bw, bv = zero, zero",
      (PINOCCHIO,)),
    M("rnea-armature-dropped", "codegen/rnea.py",
      "tau[i] = ca.dot(ca.DM(chain.axes[i]), m) + armature[i] * zd[i]",
      "tau[i] = ca.dot(ca.DM(chain.axes[i]), m)", (PINOCCHIO,)),
    M("christoffel-not-polarised", "codegen/rnea.py",
      "bw = cross(wV * z[i] + wW * qd[i], A)", "bw = cross(2 * wV * z[i], A)", (PINOCCHIO,)),
    M("crba-armature-dropped", "codegen/crba.py",
      "M[i, i] = ca.dot(A, m) + armature[i]", "M[i, i] = ca.dot(A, m)", (PINOCCHIO,)),
    M("crba-coupling-on-wrong-axis", "codegen/crba.py",
      "M[j, i] = M[i, j] = ca.dot(ca.DM(chain.axes[j]), m)",
      "M[j, i] = M[i, j] = ca.dot(ca.DM(chain.axes[i]), m)", (PINOCCHIO,)),
    M("momentum-H-coriolis-sign", "codegen/momentum.py",
      "H[i] = ca.dot(A, cross(hc, ag)) - ca.dot(A,", "H[i] = ca.dot(A, cross(hc, ag)) + ca.dot(A,",
      (PINOCCHIO,)),
    M("momentum-first-moment-without-the-mass-after", "codegen/momentum.py",
      "+ float(mass) * np.asarray(p).ravel())", ")", (PINOCCHIO,)),
    M("jacobian-linear-part-sign", "codegen/kinematics.py",
      "cols.append(ca.vertcat(w, cross(T.p, w)))", "cols.append(ca.vertcat(w, cross(w, T.p)))",
      (PINOCCHIO,)),
    # -- control laws ------------------------------------------------------------------------
    M("pd-ff-derivative-on-position-error", "codegen/torque_law.py",
      "-kp * e - kd * ed", "-kp * e - kd * e", ("tests/test_pd_ff_law.py",)),
    M("sliding-variable-sign", "codegen/torque_law.py",
      "S = ed + eta * e  # eq. (16)", "S = ed - eta * e  # eq. (16)",
      ("tests/test_torque_law_closed_loop.py",
       "tests/test_controllers.py::test_sliding_variable_decays_with_a_perfect_model")),
    M("ude-estimate-tau-filter-sign", "codegen/ude.py",
      "return a * D_f + b1 * Y - one_minus_a * tau", "return a * D_f + b1 * Y + one_minus_a * tau",
      (UDE_EXACT,)),
    M("ude-warm-start-sign", "codegen/ude.py",
      "D_f = ca.if_else(first, -(warm * P_k),", "D_f = ca.if_else(first, warm * P_k,",
      ("tests/test_controllers.py::test_start_from_motion_cold_and_warm",)),
    M("ude-first-order-hold-coefficient", "codegen/ude.py",
      "b1 = one_minus_a / x - a", "b1 = one_minus_a / x", (UDE_EXACT,)),
    M("ude-filter-sees-unsaturated-torque", "codegen/controller.py",
      "ude_carry(D_f, Y, tau, a,", "ude_carry(D_f, Y, tau_cmd, a,",
      ("tests/test_ude_sees_applied_torque.py",)),
    M("gain-without-upper-bound", "codegen/adaptive_gain.py",
      "return ca.fmin(ca.fmax(kappa_next, kappa_min), kappa_max)",
      "return ca.fmax(kappa_next, kappa_min)",
      ("tests/test_controllers.py::test_gain_rises_under_persistent_s_and_returns_without_freezing",)),
    M("gain-phi-abs-ignored", "codegen/adaptive_gain.py",
      "phi = ca.if_else(phi_abs, ca.fabs(s), s)", "phi = s",
      ("tests/test_controllers.py::test_gain_with_abs_phi_rises_for_either_sign",)),
    M("torque-not-saturated", "codegen/torque_law.py",
      "return ca.fmin(ca.fmax(tau, -tau_max), tau_max), ca.fabs(tau) > tau_max",
      "return tau, ca.fabs(tau) > tau_max",
      ("tests/test_core.py::test_saturation_is_applied_and_flagged",)),
    # -- core emission -----------------------------------------------------------------------
    M("emit-c-negation-dropped", "codegen/emit.py",
      'ca.OP_NEG: ("-{0}",', 'ca.OP_NEG: ("{0}",', (CORE,)),
    M("emit-c-literals-to-6-digits", "codegen/emit.py",
      "else repr(float(value))", 'else f"{float(value):.6g}"', (CORE,)),
    # the core has no x² node (CasADi writes x*x); the plant's Stribeck term e^{−(v/v_s)²} has
    M("emit-c-square-as-double", "codegen/emit.py",
      'ca.OP_SQ: ("{0} * {0}",', 'ca.OP_SQ: ("{0} + {0}",',
      ("tests/test_plant_friction_law.py",)),
    M("emit-python-min-as-max", "codegen/emit.py",
      '"tvude_min({0}, {1})", "_fmin({0}, {1})"', '"tvude_min({0}, {1})", "_fmax({0}, {1})"',
      ("tests/test_core.py::test_micropython_step_equals_casadi",)),
    M("core-sincos-quadrant-1-cos-sign", "codegen/emit.py",
      '"        kc = -x2;",', '"        kc = x2;",',
      ("tests/test_core.py::test_core_trigonometry_is_accurate", CORE)),
    M("core-nan-guard-off", "codegen/templates/tvude.c",
      "if (acc != 0 || !c->have_good) c->status", "if (!c->have_good) c->status",
      ("tests/test_core.py::test_nan_input_gives_safe_latched_output",)),
    M("core-safe-state-damping-sign", "codegen/templates/tvude.c",
      "g[i] - c->params.kd[i] * qds[i]", "g[i] + c->params.kd[i] * qds[i]",
      ("tests/test_core.py::test_nan_input_gives_safe_latched_output",)),
    # -- plant -------------------------------------------------------------------------------
    M("plant-stribeck-not-wired", "fmu/templates/plant_model.c",
      "m->fric[N + k] = on ? m->r[R_STRIBECK + k] : 0;", "m->fric[N + k] = 0;",
      ("tests/test_plant_friction_law.py",)),
    M("plant-mass-scale-ignored", "fmu/plant.py", "Inertia.from_com(m * scale_m, ",
      "Inertia.from_com(m, ",
      ("tests/test_plant_payload_pinocchio.py",)),
    M("plant-com-shift-ignored", "fmu/plant.py",
      "ca.DM(c) + shift, scale_I", "ca.DM(c) + 0 * shift, scale_I",
      ("tests/test_plant_payload_pinocchio.py",)),
    M("plant-rk4-weights", "fmu/templates/plant_model.c",
      "(k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])", "(k1[k] + 2.0 * k2[k] + k3[k] + 2.0 * k4[k])",
      ("tests/test_fmu.py::test_matches_independent_integration",)),
    M("plant-measurement-one-step-stale", "fmu/templates/plant_model.c",
      "slot = delay < m->filled ? delay : m->filled - 1;",
      "slot = delay + 1 < m->filled ? delay + 1 : m->filled - 1;",
      ("tests/test_fmu.py::test_sensors", "tests/test_cosim_timing.py")),
    M("plant-disturbance-sign", "fmu/plant.py",
      "d = rnea(chain, angles, qd, qdd_in) - tau", "d = tau - rnea(chain, angles, qd, qdd_in)",
      ("tests/test_fmu.py::test_payload_release_steps_d",)),
    M("pose-distance-shortcut-on-position-only", "host/motion/trajectory.py",
      "    if np.array_equal(A, B):\n        return 0.0, 0.0",
      "    if np.array_equal(A[:3, 3], B[:3, 3]):\n        return 0.0, 0.0",
      ("tests/test_plan_glue.py::test_pose_distance_of_equal_poses_is_the_formulas_zero",)),
    # the noise's ziggurat: the box (most variates), the tail's sign, the wedge's test, the
    # layer's bits apart from the uniform's (its low bits shared are invisible: 2^-45 of u)
    M("plant-noise-half-variance", "fmu/templates/plant_model.c",
      "if (fabs(u) < ratio[i]) return u * x[i];",
      "if (fabs(u) < ratio[i]) return u * x[i] * 0.7071067811865476;",
      ("tests/test_plant_model_c.py::test_the_variates_are_standard_normal",)),
    M("plant-noise-tail-one-sided", "fmu/templates/plant_model.c",
      "return negative ? x - ZIG_R : ZIG_R - x;", "return ZIG_R - x;",
      ("tests/test_plant_model_c.py::test_the_variates_are_standard_normal",)),
    M("plant-noise-wedge-always-accepted", "fmu/templates/plant_model.c",
      "if (f1 + uniform01(s) * (f0 - f1) < 1.0) return xu;", "return xu;",
      ("tests/test_plant_model_c.py::test_the_variates_are_standard_normal",)),
    M("plant-noise-layer-from-the-uniforms-top-bits", "fmu/templates/plant_model.c",
      "const int i = (int)(z & (ZIG_C - 1));", "const int i = (int)(z >> 56);",
      ("tests/test_plant_model_c.py::test_the_variates_are_standard_normal",)),
    M("plant-stage-sine-polynomial-short", "fmu/templates/plant_model.c",
      "sd = d + d * z * (-1.0 / 6 + z * (1.0 / 120 + z * (-1.0 / 5040)));",
      "sd = d + d * z * (-1.0 / 6 + z * (1.0 / 120));",
      ("tests/test_plant_model_c.py::test_stage_angles_by_the_angle_sum",)),
    M("plant-stuck-block-gathered-unmapped", "fmu/templates/plant_model.c",
      "t->M[t->idx[a] * N + t->idx[b]]", "t->M[a * N + b]",
      ("tests/test_plant_brake.py",)),
    # -- IK ----------------------------------------------------------------------------------
    M("ik-split-mixed-operation-taken-early", "codegen/split.py",
      "lt = any(is_late[w] for w in a)", "lt = all(is_late[w] for w in a)",
      ("tests/test_ik_split.py::test_split_early_moves_only_the_early_work",)),
    M("ik-lower-position-bound-loose", "codegen/ik.py",
      'lo = (L["q_min"] + m - q) / tau', 'lo = (L["q_min"] - 0.05 + m - q) / tau',
      ("tests/test_ik_position_bound.py",)),
    M("ik-velocity-limit-ignored", "codegen/ik.py",
      'ub = ca.fmin(L["qd_max"], ca.fmax(L["qd_min"], hi))', 'ub = ca.fmax(L["qd_min"], hi)',
      ("tests/test_ik.py::test_limits_are_never_exceeded_at_the_edges",)),
    M("ik-position-error-sign", "codegen/ik.py", "e_pos = p_des - p", "e_pos = p - p_des",
      ("tests/test_ik.py::test_straight_lines_reach_the_target_and_stay_on_the_line",)),
    # -- co-simulation -----------------------------------------------------------------------
    M("cosim-setpoint-one-step-late", "host/sim/cosim.py",
      "b_sp_q + k * row_sp,", "b_sp_q + max(k - 1, 0) * row_sp,",
      ("tests/test_cosim_engines.py",)),   # the Python loop: the C loop's oracle
    # the C loop, the default engine
    M("cosim-c-setpoint-one-step-late", "host/sim/templates/tvude_cosim.c",
      "const size_t sp = (size_t)k * n;", "const size_t sp = (size_t)(k > 0 ? k - 1 : 0) * n;",
      ("tests/test_cosim_timing.py",)),
    M("cosim-c-measurement-one-step-late", "host/sim/templates/tvude_cosim.c",
      "s->status[k] = s->step(s->ctx, row + s->off_q, row + s->off_qd, s->sp_q + sp,",
      "s->status[k] = s->step(s->ctx, row - (k > 0) * nl + s->off_q,\n"
      "                               row - (k > 0) * nl + s->off_qd, s->sp_q + sp,",
      ("tests/test_cosim_timing.py",)),
    # -- stability bound and gains -------------------------------------------------------------
    M("stability-delay-ignored", "codegen/stability.py", "e, ed = seen[d]", "e, ed = seen[0]",
      ("tests/test_stability.py::test_critical_gamma_falls_with_delay_and_filter",
       "tests/test_stability.py::test_pd_loop_matches_its_transfer_function")),
    M("stability-velocity-filter-ignored", "codegen/stability.py",
      "v_f = v_f + loop.alpha * ((q_m - q_prev) / T - v_f)", "v_f = (q_m - q_prev) / T",
      ("tests/test_stability.py::test_pd_loop_matches_its_transfer_function",)),
    M("stability-zoh-position-term", "codegen/stability.py",
      "x + T * v + 0.5 * T * T * u", "x + T * v + T * T * u",
      ("tests/test_stability.py::test_pd_loop_matches_its_transfer_function",)),
    M("gains-diagonal-of-m-not-inverse", "codegen/gains.py",
      "A = sq[None, :, None] * self.M_inv * sq[None, None, :]",
      "A = sq[None, :, None] * np.linalg.inv(np.eye(self.M_inv.shape[1]) * np.diagonal("
      "self.M_true, axis1=1, axis2=2)[:, None, :]) * sq[None, None, :]",
      ("tests/test_stability.py::test_workspace_gamma_is_the_largest_eigenvalue_over_the_poses",
       )),
    M("gains-margin-ignored", "codegen/gains.py", "limit = s.margin * gamma_c[law]",
      "limit = gamma_c[law]",
      ("tests/test_stability.py::test_derived_gains_meet_the_bound_exactly",)),
    M("experiment-delay-not-applied", "host/sim/bench.py",
      'per_run = {"delay_steps": s.delay_steps,', 'per_run = {"delay_steps": 0,',
      ("tests/test_experiments.py::test_measurement_is_delay_steps_late",)),
    M("chatter-metric-absolute-torque", "host/report/metrics.py",
      "return rms(np.diff(tau, axis=0)) if len(tau) > 1", "return rms(tau[1:]) if len(tau) > 1",
      ("tests/test_experiments.py::test_chatter_metric_is_the_rms_of_the_torque_step",)),
    M("inertia-gain-form-ignored", "codegen/torque_law.py",
      "chain, q, qd, z, zd - kappa * S)", "chain, q, qd, z, zd) - kappa * S",
      ("tests/test_gain_form.py::test_inertia_form_is_the_diagonal_form_with_k_equal_m_kappa",)),
    # -- joint bus and drives (the firmware's own behaviour needs a MicroPython build per
    # mutant: tests/test_firmware_rig.py covers it, outside this fast list) ---------------------
    M("bus-stuffing-ignored", "codegen/bus.py",
      "return 8 * length + 47 + (34 + 8 * length - 1) // 4", "return 8 * length + 47",
      ("tests/test_bus.py::test_frame_bits_worst_case_stuffing",
       "tests/test_bus.py::test_default_arm_three_buses_at_1khz")),
    M("bus-load-limit-loosened", "codegen/bus.py", "if b.utilisation > limit:",
      "if b.utilisation > limit + 0.1:",
      ("tests/test_bus.py::test_rate_override_refuses_what_cannot_fit",
       "tests/test_bus.py::test_bad_bus_config_is_one_line")),
    M("drive-command-timeout-ignored", "host/rig/drives.py",
      "self.faults[self.enabled & (self.missed >= self.defn.timeout_cycles)] |= TIMEOUT",
      "self.faults[self.enabled & (self.missed >= 10 * self.defn.timeout_cycles)] |= TIMEOUT",
      ("tests/test_drives.py::test_applies_quantised_command_holds_it_then_times_out",)),
    # -- issue 13: the host's supervisor, tasks and keys --------------------------------------
    M("supervisor-position-margin-ignored", "host/run/supervisor.py",
      "lo = self.lim.q_min + self.cfg.q_margin\n        hi = self.lim.q_max - self.cfg.q_margin",
      "lo = self.lim.q_min\n        hi = self.lim.q_max",
      ("tests/test_supervisor.py::test_position_trips_before_the_limit_and_the_stop_ends_short_of_it",)),
    M("supervisor-stopping-distance-without-latency", "host/run/supervisor.py",
      "return v * (self.cfg.latency_cycles + 1) * self.T + v * v / (2 * self.decel)",
      "return v * v / (2 * self.decel)",
      ("tests/test_supervisor.py::test_position_trips_before_the_limit_and_the_stop_ends_short_of_it",)),
    M("supervisor-tracking-bound-ignored", "host/run/supervisor.py",
      "(np.abs(rows[\"e\"]) > self.cfg.e_max)", "(np.abs(rows[\"e\"]) > 10 * self.cfg.e_max)",
      ("tests/test_supervisor.py::test_velocity_torque_tracking_and_drive_watches",)),
    M("collision-sigma-raised-by-the-collision", "host/run/supervisor.py",
      "self.sigma = ewma(np.minimum(R[quiet], thr), b, self.sigma)[-1].copy()",
      "self.sigma = ewma(R, b, self.sigma)[-1].copy()",
      ("tests/test_supervisor.py::test_a_collision_does_not_raise_its_own_bar",)),
    M("collision-no-confirmation", "host/run/supervisor.py",
      "alarm = np.flatnonzero(runs >= self.confirm)", "alarm = np.flatnonzero(runs >= 1)",
      ("tests/test_supervisor.py::test_a_one_sample_spike_is_no_collision_and_confirm_samples_are",)),
    M("task-waypoint-nan-accepted", "host/run/tasks.py",
      "    bad = ~np.isfinite(a)", "    bad = np.zeros(a.shape, bool)",
      ("tests/test_run_tasks.py",)),
    M("key-file-length-unchecked", "host/wire/link.py",
      "    if len(body) != KEY_HEX:", "    if len(body) < 2:",
      ("tests/test_sil_service.py::test_a_key_file_of_the_wrong_length_is_one_line",)),
    # -- issues 12–13: the firmware's link and watchdog (each rebuilds the unix firmware) -----
    M("fw-unsigned-heartbeat-feeds-host-watchdog", "firmware/mavmod/modtvmav.c",
      "|| (kind == kinds[K_HEARTBEAT] && !(rx[at + 2] & IFLAG_SIGNED))) {", ") {",
      ("tests/test_firmware_rig.py::test_only_a_signed_heartbeat_feeds_the_host_watchdog",)),
    M("tvmav-replay-of-the-same-timestamp-accepted", "firmware/mavmod/modtvmav.c",
      "if (slot != NULL && ts <= get48(slot + 4)) {", "if (slot != NULL && ts < get48(slot + 4)) {",
      ("tests/test_firmware_mavlink.py::"
       "test_firmware_frames_are_pymavlinks_and_it_reads_pymavlinks",)),
    M("tvmav-signature-not-compared", "firmware/mavmod/modtvmav.c",
      "if (memcmp(mine, sig + 7, 6) != 0) {", "if (0) {",
      ("tests/test_firmware_mavlink.py::"
       "test_firmware_frames_are_pymavlinks_and_it_reads_pymavlinks",)),
    M("tvmav-unsigned-setpoint-taken", "firmware/mavmod/modtvmav.c",
      "if (m[5] && verdict != OK_SIGNED) {", "if (0) {",
      ("tests/test_firmware_mavlink.py::"
       "test_firmware_frames_are_pymavlinks_and_it_reads_pymavlinks",)),
    M("fw-setpoint-watchdog-ten-times-late", "codegen/watchdog.py",
      '"setpoint": (0.005, 3,', '"setpoint": (0.05, 3,',
      ("tests/test_firmware_rig.py::test_setpoint_stream_stopped_holds_within_the_bound",)),
    M("drive-timeout-no-margin-over-the-feedback-bound", "codegen/watchdog.py",
      "COMMAND_MARGIN_CYCLES = 2 ", "COMMAND_MARGIN_CYCLES = 0 ",
      ("tests/test_watchdog.py::"
       "test_each_bound_is_its_time_or_its_least_cycles_whichever_is_longer",)),
    M("watchdog-bound-rounded-not-ceiled", "codegen/watchdog.py",
      "return max(int(least), math.ceil(seconds * rate - EPS))",
      "return max(int(least), round(seconds * rate))",
      ("tests/test_watchdog.py::test_the_values_at_250_1000_and_2000_hz",)),
    # -- issue 12: the cycle's cuts (float32 setpoints, the bound step, pop's context, the
    # statistics' own clock); the firmware ones rebuild the unix firmware
    M("setpoint-not-rounded-as-the-wire-carries-it", "host/wire/link.py",
      "return np.asarray(values, dtype=float).astype(SETPOINT_WIRE).astype(float)",
      "return np.asarray(values, dtype=float)",
      ("tests/test_link_setpoint_wire.py::"
       "test_send_setpoint_puts_on_the_wire_what_setpoint_on_wire_says",)),
    M("bound-step-reads-tau-as-the-velocity-setpoint", "firmware/usermod/tvude_controller.c",
      "memcpy(self->buf, args + 1, sizeof self->buf);",
      "memcpy(self->buf, args + 1, sizeof self->buf);\n    self->buf[3] = args[6];",
      ("tests/test_firmware_bound_step.py::"
       "test_the_bound_step_gives_the_unbound_steps_torques_bit_for_bit",)),
    M("portable-bound-step-drops-the-position-setpoint", "firmware/app/fw_control.py",
      "return ctl.step(q, qd, q_des, qd_des, qdd_des, tau)",
      "return ctl.step(q, qd, qd_des, qd_des, qdd_des, tau)",
      ("tests/test_firmware_rig.py::"
       "test_without_the_c_module_the_portable_step_runs_the_same_loop",)),
    M("pop-context-never-checks-the-joint-limits", "firmware/mavmod/modtvmav.c",
      "if (!mp_obj_is_true(args[1])) {", "if (1) {",
      ("tests/test_firmware_frames.py::"
       "test_pop_from_a_bound_context_is_pop_with_six_arguments",)),
    M("python-pop-context-bounds-inverted", "tests/fw_tvmav.py",
      "        if not bounded:\n            lo = None",
      "        if bounded:\n            lo = None",
      ("tests/test_firmware_frames.py::"
       "test_pop_from_a_bound_context_is_pop_with_six_arguments",)),
    M("stats-done-times-nothing", "firmware/usermod/tvude_stats.c",
      ": tvude_ticks_diff(mp_hal_ticks_us(), self->begun);", ": 0;",
      ("tests/test_firmware_frames.py::"
       "test_statistics_time_the_cycle_from_tick_to_done_themselves",)),
    M("python-stats-done-times-nothing", "tests/fw_stats_twin.py",
      "exec_us = ticks_diff(ticks_us(), self.begun)", "exec_us = 0",
      ("tests/test_firmware_frames.py::"
       "test_statistics_time_the_cycle_from_tick_to_done_themselves",)),
    # -- issue 23's boundaries and error kinds ------------------------------------------------
    M("rig-datagram-version-unchecked", "codegen/rig_protocol.py",
      "if magic != MAGIC or version != VERSION or length > MAX_DATA",
      "if magic != MAGIC or length > MAX_DATA",
      ("tests/test_rig_protocol.py::test_unpack_refuses_every_malformed_datagram",)),
    M("supervisor-latches-the-cycle-reasons", "host/run/supervisor.py",
      "if k not in CYCLE_REASONS)", "if k in CYCLE_REASONS)",
      ("tests/test_boundaries.py::test_every_side_has_every_name_with_its_value",)),
    M("error-message-keeps-control-characters", "codegen/errors.py",
      "text = _CONTROL.sub(lambda m: repr(m.group())[1:-1], str(message))",
      "text = str(message)",
      ("tests/test_errors.py::test_every_kind_is_one_line_with_control_characters_escaped",)),
    M("cli-one-line-for-model-errors-only", "host/cli/commands.py",
      "    except TvudeError as exc:\n        print(f\"tvude: error: {exc}\"",
      "    except ModelError as exc:\n        print(f\"tvude: error: {exc}\"",
      ("tests/test_errors.py::test_the_cli_turns_each_kind_into_one_line",)),
)


# -- the table against the sources ------------------------------------------------------------
def check(mutants: tuple[Mutant, ...] = MUTANTS, root: Path = ROOT) -> list[str]:
    """Problems with the table: an old text that does not occur exactly once, a test file or
    test function that is not there, a name used twice. Empty when all is well."""
    problems, seen = [], set()
    for m in mutants:
        if m.name in seen:
            problems.append(f"{m.name}: name used twice")
        seen.add(m.name)
        path = root / m.file
        if not path.is_file():
            problems.append(f"{m.name}: {m.file} does not exist")
            continue
        count = path.read_text().count(m.old)
        if count != 1:
            problems.append(f"{m.name}: its old text occurs {count} times in {m.file} "
                            f"(must be once): {m.old!r}")
        if m.old == m.new:
            problems.append(f"{m.name}: old and new text are the same")
        if not m.tests:
            problems.append(f"{m.name}: no test named to kill it")
        for t in m.tests:
            file, _, func = t.partition("::")
            test = root / file
            if not test.is_file():
                problems.append(f"{m.name}: test file {file} does not exist")
            elif func and not re.search(rf"^def {re.escape(func.split('[')[0])}\(",
                                        test.read_text(), re.M):
                problems.append(f"{m.name}: no test function {func} in {file}")
    return problems


# -- scratch copies -------------------------------------------------------------------------------
def tracked_files(root: Path) -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                         cwd=root, check=True, capture_output=True).stdout.decode()
    return [f for f in out.split("\0") if f and (root / f).is_file()]


def make_scratch(root: Path, parent: Path, name: str) -> Path:
    """A copy of the tree, and the symlink folder that makes `tvude.*` import from it."""
    dest = parent / name
    for f in tracked_files(root):
        target = dest / f
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / f, target)
    pkg = dest / ".mutant_path" / "tvude"
    pkg.mkdir(parents=True)
    for sub, folder in PACKAGES.items():
        (pkg / sub).symlink_to(dest / folder, target_is_directory=True)
    return dest


def scratch_env(scratch: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(scratch / ".mutant_path"),
                                         *filter(None, [os.environ.get("PYTHONPATH")])])
    env["TVUDE_CACHE"] = str(scratch / ".cache")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.pop("PYTEST_ADDOPTS", None)
    if "MICROPYTHON_DIR" not in env and MICROPYTHON_TREE is not None:
        # the scratch copy has no ../shared beside it: the firmware tests would skip
        env["MICROPYTHON_DIR"] = str(MICROPYTHON_TREE)
    return env


def _micropython_tree() -> Path | None:
    """This checkout's MicroPython tree (unpacked on first use), or None without one."""
    from tvude.codegen.errors import FirmwareError
    from tvude.firmware.build import micropython_tree

    try:
        return micropython_tree(lambda _msg: None)
    except FirmwareError:
        return None


MICROPYTHON_TREE: Path | None = None


def check_imports(scratch: Path) -> None:
    code = ("import tvude.codegen, tvude.host, tvude.fmu, tvude.firmware, pathlib; "
            "print('\\n'.join(str(pathlib.Path(m.__file__).resolve()) for m in "
            "(tvude.codegen, tvude.host, tvude.fmu, tvude.firmware)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=scratch, env=scratch_env(scratch),
                         capture_output=True, text=True)
    paths = out.stdout.split()
    if out.returncode != 0 or len(paths) != 4 or not all(
            Path(p).is_relative_to(scratch.resolve()) for p in paths):
        sys.exit(f"mutants: the scratch copy {scratch} does not import itself "
                 f"({out.stdout.strip()} {out.stderr.strip()})")


# -- running ----------------------------------------------------------------------------------
@dataclass
class Result:
    name: str
    killed: bool
    killer: str  # the test that failed first, or why it counts as killed
    failed: list[str]  # every test that failed (one with -x; all with --no-stop)
    seconds: float
    blind_spot: bool
    tests: tuple[str, ...]


_FAILED = re.compile(r"^(?:FAILED|ERROR) (.+?)(?: - .*)?$", re.M)


STOP = ["-x"]  # stop at the first failure; --no-stop runs every selected test


def run_pytest(scratch: Path, tests: tuple[str, ...], tag: str,
               timeout: float = TIMEOUT) -> tuple[int | None, str, float]:
    base = scratch / ".tmp" / tag
    base.parent.mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", "pytest", *STOP, "-q", "-rfE", "-p", "no:cacheprovider",
           "--no-header", f"--basetemp={base}", *tests]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(cmd, cwd=scratch, env=scratch_env(scratch), capture_output=True,
                              text=True, timeout=timeout)
        code, out = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired:
        code, out = None, ""
    shutil.rmtree(base, ignore_errors=True)
    return code, out, time.monotonic() - t0


def run_mutant(scratch: Path, m: Mutant) -> Result:
    path = scratch / m.file
    original = path.read_text()
    assert original.count(m.old) == 1, m.name
    path.write_text(original.replace(m.old, m.new))
    try:
        code, out, seconds = run_pytest(scratch, m.tests, m.name)
    finally:
        path.write_text(original)
    if code is None:
        return Result(m.name, True, f"timeout after {TIMEOUT} s", [], seconds, m.blind_spot,
                      m.tests)
    if code == 0:
        return Result(m.name, False, "", [], seconds, m.blind_spot, m.tests)
    if code in (1, 2):
        failed = _FAILED.findall(out)
        killer = failed[0] if failed else f"pytest exit {code}"
        return Result(m.name, True, killer, failed, seconds, m.blind_spot, m.tests)
    raise SystemExit(f"mutants: {m.name}: pytest exit {code} (bad selection?)\n{out[-2000:]}")


def baseline(scratches: list[Path], mutants: tuple[Mutant, ...]) -> float:
    """The selected tests pass on the unmutated copies (split over the workers)."""
    tests = sorted({t for m in mutants for t in m.tests})
    # a whole file covers its functions; drop node ids inside a selected file
    files = {t for t in tests if "::" not in t}
    tests = [t for t in tests if t in files or t.split("::")[0] not in files]
    parts = [tests[i::len(scratches)] for i in range(len(scratches))]
    t0 = time.monotonic()
    results: list[tuple[int | None, str]] = [(0, "")] * len(scratches)

    def work(i):
        if parts[i]:
            code, out, _ = run_pytest(scratches[i], tuple(parts[i]), f"baseline{i}", 2 * TIMEOUT)
            results[i] = (code, out)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(scratches))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for code, out in results:
        if code != 0:
            sys.exit("mutants: the selected tests fail without any mutant; fix that first:\n"
                     + out[-3000:])
        if re.search(r"\d+ skipped", out):   # a skipped killer would let every mutant live
            sys.exit("mutants: some selected tests skip without any mutant (what they need is "
                     "missing here):\n" + out[-3000:])
    return time.monotonic() - t0


def run_all(mutants: tuple[Mutant, ...], jobs: int, keep: bool = False) -> tuple[list[Result],
                                                                                 dict]:
    parent = Path(tempfile.mkdtemp(prefix="tvude-mutants-"))
    try:
        t0 = time.monotonic()
        scratches = [make_scratch(ROOT, parent, f"tree{i}") for i in range(jobs)]
        for s in scratches:
            check_imports(s)
        setup = time.monotonic() - t0
        base = baseline(scratches, mutants)
        print(f"scratch copies {setup:.1f} s, baseline (selected tests pass unmutated) "
              f"{base:.1f} s", flush=True)
        free: queue.Queue[Path] = queue.Queue()
        for s in scratches:
            free.put(s)
        todo: queue.Queue[Mutant] = queue.Queue()
        for m in mutants:
            todo.put(m)
        results: list[Result] = []
        lock = threading.Lock()

        def worker():
            scratch = free.get()
            while True:
                try:
                    m = todo.get_nowait()
                except queue.Empty:
                    return
                r = run_mutant(scratch, m)
                with lock:
                    results.append(r)
                    mark = "killed " if r.killed else "SURVIVED"
                    print(f"{mark} {r.name:42s} {r.seconds:5.1f} s  {r.killer}", flush=True)
                    for other in r.failed[1:]:
                        print(f"{'':58s}  {other}", flush=True)

        threads = [threading.Thread(target=worker) for _ in scratches]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        order = {m.name: i for i, m in enumerate(mutants)}
        results.sort(key=lambda r: order[r.name])
        timing = {"setup_s": round(setup, 1), "baseline_s": round(base, 1),
                  "total_s": round(time.monotonic() - t0, 1), "jobs": jobs}
        return results, timing
    finally:
        if not keep:
            shutil.rmtree(parent, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only check the table")
    ap.add_argument("--list", action="store_true", help="list the mutants")
    ap.add_argument("--only", action="append", default=[], metavar="NAME")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--json", metavar="FILE", help="write the results as JSON")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copies")
    ap.add_argument("--blind-spots", action="store_true", help="only issue 15's mutants")
    ap.add_argument("--no-stop", action="store_true",
                    help="run every selected test of a mutant (not only up to the first kill)")
    args = ap.parse_args(argv)
    if args.no_stop:
        STOP.clear()
    problems = check()
    if problems:
        print("mutants: the table no longer matches the sources:", file=sys.stderr)
        for p in problems:
            print("  " + p, file=sys.stderr)
        return 2
    if args.check:
        print(f"{len(MUTANTS)} mutants, every old text found exactly once")
        return 0
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:42s} {m.file:32s} {' '.join(m.tests)}")
        return 0
    mutants = MUTANTS
    if args.only:
        unknown = set(args.only) - {m.name for m in MUTANTS}
        if unknown:
            print(f"mutants: unknown mutant(s): {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        mutants = tuple(m for m in MUTANTS if m.name in args.only)
    if args.blind_spots:
        mutants = tuple(m for m in mutants if m.blind_spot)
    global MICROPYTHON_TREE
    # the firmware's mutants, and its twins' (tests/fw_*.py: their tests run the firmware)
    if any(m.file.startswith(("firmware/", "tests/fw_")) for m in mutants):
        MICROPYTHON_TREE = _micropython_tree()
    results, timing = run_all(mutants, max(1, args.jobs), args.keep)
    killed = sum(r.killed for r in results)
    survivors = [r.name for r in results if not r.killed]
    rate = killed / len(results)
    print(f"\n{killed}/{len(results)} mutants killed ({100 * rate:.0f} %) in "
          f"{timing['total_s']:.0f} s on {timing['jobs']} jobs")
    if survivors:
        print("survivors: " + ", ".join(survivors))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"killed": killed, "total": len(results), "kill_rate": rate,
             "survivors": survivors, **timing,
             "mutants": [asdict(r) for r in results]}, indent=2) + "\n")
    return 0 if not survivors else 1


if __name__ == "__main__":
    sys.exit(main())
