"""The verdict on one fault × controller run: what was expected, what happened, and why."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tvude.host.run.supervisor import FW_TRACKING, LATCHED_REASONS, reason_text

from .fault_catalogue import TRACK_FRACTION, Fault
from .fault_injection import Injector


@dataclass
class Cell:
    """One fault × controller: what was expected, what happened."""

    fault: str
    controller: str
    expected: str
    reaction: str
    peak_e: float
    limit_crossed: list
    nan: bool
    samples_lost: int
    detail: str = ""
    baseline_peak_e: float | None = None

    @property
    def ok(self) -> bool:
        return (self.reaction == self.expected and not self.limit_crossed and not self.nan
                and self.samples_lost == 0)


def judge(robot, f: Fault, controller: str, run, inj: Injector, k0: int,
          baseline: float | None, e_max: float, base=None) -> Cell:
    """The cell of a run: its reaction against the fault's expectation, the peak error after
    the fault, the limits crossed, NaNs and lost cycles, and what the reaction was."""
    sig = run.signals
    q, q_des = sig["q"], sig["q_des"]
    end = inj.reaction_k if inj.reaction_k is not None else len(q)
    fw = np.asarray(inj.fw_states)
    left = np.flatnonzero(fw[k0:] != FW_TRACKING)   # the firmware left TRACKING
    if len(left):
        end = min(end, k0 + int(left[0]))
    window = slice(k0, max(end, k0 + 1))
    e = np.abs(q[window] - q_des[window])
    peak = float(np.nanmax(e)) if e.size else 0.0
    crossed = []
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    if ((q < lo) | (q > hi)).any():
        crossed.append("position")
    if (np.abs(sig["qd"]) > np.asarray(robot.qd_max)).any():
        crossed.append("velocity")
    if (np.abs(sig["tau"]) > np.asarray(robot.tau_max) * (1 + 1e-6)).any():
        crossed.append("torque")
    nan = not all(np.isfinite(sig[k]).all() for k in ("q", "qd", "tau_applied", "tau",
                                                       "tau_drive"))
    # what a stopped arm did after the reaction: how far it moved from where it was
    drift = 0.0
    if end < len(q):
        drift = float(np.abs(q[end:] - q[end]).max())
    reaction = inj.reaction()
    expected = f.expectation(controller, base, k0, e_max, inj.clip)
    if expected in ("track", "compliant") and reaction == "hold" and baseline is not None \
            and (1 - TRACK_FRACTION) * e_max < baseline <= e_max and inj.trip is not None \
            and inj.trip.watch == "tracking" and peak <= baseline + TRACK_FRACTION * e_max:
        # the fault-free run leaves less than the stated degradation below e_max: the
        # tracking watch holds within it, before the degradation (or the collision watch)
        expected = "hold"
        headroom = f"the fault-free peak {baseline * 1e3:.1f} mrad is within ½ e_max of e_max"
    else:
        headroom = ""
    if reaction == "track" and baseline is not None and \
            peak > baseline + TRACK_FRACTION * e_max:
        reaction = "degraded"
    detail = [headroom] if headroom else []
    if inj.pre_trip is not None:
        detail.append(f"supervisor {inj.pre_trip.watch} before the fault: {inj.pre_trip.cause}")
    if inj.trip is not None:
        detail.append(f"supervisor {inj.trip.watch}: {inj.trip.cause}")
    reasons = np.bitwise_or.reduce(np.asarray(inj.reasons[k0:], dtype=np.int64)
                                   & LATCHED_REASONS) if len(inj.reasons) > k0 else 0
    if reasons:
        detail.append(f"firmware {reason_text(int(reasons))}")
    if inj.rejected_after is not None:
        got = {k: inj.rejected_after.get(k, 0) - (inj.rejected_before or {}).get(k, 0)
               for k in inj.rejected_after}
        detail.append("rejected " + ", ".join(f"{k} {v}" for k, v in got.items() if v))
    if inj.dropped:
        detail.append(f"{inj.dropped} frames dropped")
    if inj.stuck_k is not None:
        j = f.bus["stuck_joint"]
        detail.append(f"joint {j + 1} stuck {inj.stuck_k - k0} cycles after the fault at "
                      f"{abs(sig['qd'][inj.stuck_k, j]):.3f} rad/s")
    if inj.clip is not None and base is not None:
        need = np.abs(np.asarray(base["tau"])[k0:]).max(axis=0)
        detail.append("clip " + "/".join(f"{c:.2f}" for c in inj.clip) + " N·m, needed "
                      + "/".join(f"{x:.2f}" for x in need))
    if end < len(q):
        when = (f"{end - k0} cycles after the fault" if end >= k0 else
                f"{k0 - end} cycles before FAULT_AT (a plant fault acts from the start)")
        detail.append(f"reacted {when}; then moved {drift * 1e3:.2f} mrad")
    lost = int(len(q) - len(inj.fw_states))
    return Cell(f.name, controller, expected, reaction, peak, crossed, nan, lost,
                "; ".join(detail), baseline)
