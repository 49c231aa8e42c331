"""What `tvude run` leaves in its --out folder (docs/run.md, "Outputs"):

  run.tlog          every MAVLink frame either way, as mavutil writes a telemetry log: an 8-byte
                    big-endian µs timestamp (Unix time), then the raw frame. `mavlogdump.py`,
                    MAVExplorer and `mavutil.mavlink_connection(path, dialect=...)` read it
                    (the arm's messages need the tvude_arm dialect: `read_tlog` registers it).
  samples.parquet   a tidy table, one row per cycle and joint: cycle, time, joint, q, qd, tau,
                    e, d_hat, kappa, q_des, qd_des, state, reason
  transitions.json  the supervisor's state changes, each with its cause
  run.png           the run: e, τ, d̂, κ per joint
  metrics.json      the tracking metrics in the experiments' schema (host/report/metrics.py)
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np
from tvude.host.report.metrics import rms, tau_chatter

STAMP = struct.Struct(">Q")
SIGNALS = ("q", "qd", "tau", "e", "d_hat", "kappa")


class Tlog:
    """A telemetry log writer: `frame(raw, t)` for each MAVLink frame (t: Unix seconds)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.f = open(self.path, "wb")  # noqa: SIM115 - open for the run, closed by close()
        self.frames = 0

    def frame(self, raw: bytes, t: float | None = None) -> None:
        t = time.time() if t is None else t
        self.f.write(STAMP.pack(int(t * 1e6)) + bytes(raw))
        self.frames += 1

    def close(self) -> None:
        if not self.f.closed:
            self.f.close()


def read_tlog(path: Path, dialect_module=None) -> list:
    """Every message of a tlog, through pymavlink's own reader; with the arm's dialect module
    (host/wire/link.py's), registered so that ``dialect="tvude_arm"`` finds it."""
    import sys

    from pymavlink import mavutil

    kwargs = {}
    if dialect_module is not None:
        import importlib

        name = dialect_module.__name__.rsplit(".", 1)[-1]
        for wire in ("v10", "v20"):   # mavutil picks v20 only with MAVLINK20 set
            package = importlib.import_module(f"pymavlink.dialects.{wire}")
            sys.modules.setdefault(f"pymavlink.dialects.{wire}.{name}", dialect_module)
            setattr(package, name, dialect_module)
        kwargs["dialect"] = name
    conn = mavutil.mavlink_connection(str(path), **kwargs)
    out = []
    try:
        while True:
            m = conn.recv_match()
            if m is None:
                break
            out.append(m)
    finally:
        conn.close()
    return out


class Samples:
    """The run's samples, one a cycle (the ArmStates as received, turned into arrays when
    asked: nothing per cycle but a list append), and the setpoints they were measured against."""

    ROWS = ("cycle", "time", "state", "reason", "controller", "core_status", "setpoint_seq",
            "queued")

    def __init__(self, n: int):
        self.n = n
        self.states: list = []
        self.q_des: list = []
        self.qd_des: list = []
        self._cache: dict = {}

    def add(self, s, q_des, qd_des) -> None:
        self.add_batch([s], [q_des], [qd_des])

    def add_batch(self, states, q_des, qd_des) -> None:
        self.states.extend(states)
        self.q_des.extend(q_des)
        self.qd_des.extend(qd_des)
        self._cache.clear()

    def __len__(self) -> int:
        return len(self.states)

    def last(self, name: str):
        return getattr(self.states[-1], name)

    def array(self, name: str) -> np.ndarray:
        if name not in self._cache:
            if name in ("q_des", "qd_des"):
                rows = getattr(self, name)
                v = np.array(rows, dtype=float) if rows else np.zeros((0, self.n))
            elif name in SIGNALS:
                v = np.array([np.asarray(getattr(s, name), float)[:self.n]
                              for s in self.states]) if self.states else np.zeros((0, self.n))
            else:
                v = np.array([getattr(s, name) for s in self.states])
            self._cache[name] = v
        return self._cache[name]


def write_parquet(samples: Samples, names, path: Path) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    K, n = len(samples), samples.n
    cols = {"cycle": np.repeat(samples.array("cycle").astype(np.int64), n),
            "time": np.repeat(samples.array("time").astype(float), n),
            "joint": np.tile(np.asarray(names, dtype=object), K)}
    for k in SIGNALS + ("q_des", "qd_des"):
        cols[k] = samples.array(k).reshape(-1) if K else np.zeros(0)
    for k in ("state", "reason"):
        cols[k] = np.repeat(samples.array(k).astype(np.int64), n)
    pq.write_table(pa.table(cols), path)
    return path


def run_metrics(samples: Samples, names, task: str, controller: str, settings: dict) -> dict:
    """The experiments' schema (host/report/metrics.py): one scenario (the task), one controller;
    what the link cannot know (the true d, a release) is None."""
    t = samples.array("time")
    e = samples.array("e")
    tau = samples.array("tau")
    joints = {}
    if len(samples):
        tail = t >= t[-1] - 0.5
        chatter = tau_chatter(tau)
        for i, name in enumerate(names):
            joints[name] = {"rms_e": float(rms(e[:, i])), "peak_e": float(np.abs(e[:, i]).max()),
                            "ss_e": float(np.abs(e[tail, i]).mean()), "recovery_s": None,
                            "tau_rms": float(rms(tau[:, i])),
                            "tau_chatter": float(chatter[i]), "d_err_rms": None,
                            "d_rms": None}
    kappa = samples.array("kappa")
    status = samples.array("core_status").astype(np.uint32)
    return {"scenarios": {task: {controller: {
        "joints": joints,
        "kappa_peak": [float(v) for v in kappa.max(axis=0)] if len(samples) else [],
        "faults": int(np.bitwise_or.reduce(status) & ~np.uint32(1)) if len(samples) else 0}}},
        "settings": settings}


def write_json(obj, path: Path) -> Path:
    Path(path).write_text(json.dumps(obj, indent=2, default=_plain) + "\n")
    return Path(path)


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON: {type(x).__name__}")


def run_figure(samples: Samples, names, path: Path, title: str, events=()) -> Path:
    from tvude.host.report.plotting import pyplot

    plt = pyplot()
    t = samples.array("time")
    t = t - t[0] if len(t) else t
    rows = (("e (mrad)", 1e3 * samples.array("e")), ("τ (N·m)", samples.array("tau")),
            ("d̂ (N·m)", samples.array("d_hat")), ("κ", samples.array("kappa")))
    n = len(names)
    fig, axes = plt.subplots(len(rows), n, figsize=(2.6 * n, 7.0), sharex=True, squeeze=False)
    for col, name in enumerate(names):
        axes[0, col].set_title(name, fontsize=9)
        for r, (label, v) in enumerate(rows):
            ax = axes[r, col]
            if len(t):
                ax.plot(t, v[:, col], lw=0.8, color="tab:red")
            for when, what in events:
                ax.axvline(when, color="k", ls=":", lw=0.8)
                if r == 0:
                    ax.text(when, ax.get_ylim()[1], what, fontsize=6, va="top")
            if col == 0:
                ax.set_ylabel(label)
        axes[-1, col].set_xlabel("t (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
