"""Monte-Carlo and grid studies of one experiment over plant uncertainty and controller gains,
on Dask.

A study is a list of samples. Each sample draws every factor of `FACTORS`: the plant's (link
masses, friction, the payload, sensor noise, the measurement delay) and the controller's (k,
η, κ_min, κ_max, λ, σ, PD's K_d, the rate), each a multiplier on the nominal value or a value
itself. The controller's factors act on the gains `host/experiments.prepare` derives for the
sample's rate (`codegen/gains.py`), so factor 1 is the derived gain; the design delay and
margin are the config's. Before a sample runs, its gains are checked against the sampled
loop's stability bound (`codegen/gains.check_gains`): a controller whose gains break it is
recorded as refused, with the bound's one line, and not run.

Monte-Carlo design: gain sets × plants, crossed (sample i = gain set i // P, plant i % P), so
every gain set meets the same P plants (common random numbers: the comparison of gain sets,
and of the controllers, is paired). Gain set 0 is the derived gains, plant 0 the nominal
plant. Grid design: every combination of `levels` values of the factors varied, the others
nominal.

Reproducibility: the samples are drawn on the client from one generator seeded by `seed`; each
sample's sensor-noise seed comes from `SeedSequence(seed).spawn(N)`; results are sorted by
sample id and controller. Nothing depends on which worker ran what, so the same seed gives
the same table in this process, on a LocalCluster and on any cluster.

Task granularity: a task is a chunk of samples. A worker process builds the generated core,
the plant FMU and the IK once per rate (`_BENCHES`, and `experiments._BUILT` below it) and
reuses them for every sample it is given; the first task on a worker pays for the build.
"""

from __future__ import annotations

import atexit
import math
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tvude.codegen.errors import ModelError
from tvude.codegen.names import REPORT_ORDER
from tvude.host.report.metrics import metrics
from tvude.host.sim.bench import SCENARIOS, Bench, Settings, controller_params, prepare, run_one

from .experiments import Experiment

PLANT, GAIN = "plant", "gain"
CONNECT_TIMEOUT = "10s"  # to an existing scheduler


@dataclass(frozen=True)
class Factor:
    """One sampled input. Monte-Carlo: uniform in [low, high] (log-uniform with `log`), or one
    of `choices`. `nominal` is the value of plant 0 and gain set 0."""

    name: str
    kind: str
    doc: str
    nominal: float
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    choices: tuple[float, ...] = ()

    def draw(self, rng: np.random.Generator) -> float:
        if self.choices:
            return float(self.choices[rng.integers(len(self.choices))])
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def levels(self, count: int) -> list[float]:
        if self.choices:
            return [float(c) for c in self.choices]
        if count == 1:
            return [self.nominal]
        if self.log:
            return [float(v) for v in np.geomspace(self.low, self.high, count)]
        return [float(v) for v in np.linspace(self.low, self.high, count)]


FACTORS = (
    Factor("mass", PLANT, "link masses and inertias × (on the plant's default perturbation)",
           1.0, 0.8, 1.2),
    Factor("friction", PLANT, "Coulomb, Stribeck and viscous friction ×", 1.0, 0.5, 2.0,
           log=True),
    Factor("payload", PLANT, "the unmodelled payload, kg (released in the transient)", 1.0,
           0.0, 2.0),
    Factor("noise", PLANT, "sensor noise (position and velocity) ×", 1.0, 0.25, 4.0, log=True),
    Factor("delay", PLANT, "the plant's measurement delay, samples (the gains are designed for "
           "the config's)", 1.0, choices=(0.0, 1.0, 2.0)),
    Factor("k", GAIN, "UDE filter time constant k ×", 1.0, 0.5, 2.0, log=True),
    Factor("eta", GAIN, "error gain η ×", 1.0, 0.5, 2.0, log=True),
    Factor("kappa_min", GAIN, "κ_min (UDE: unused; it runs at κ_max) ×", 1.0, 0.3, 2.0,
           log=True),
    Factor("kappa_max", GAIN, "κ_max (TvUDE's cap, UDE's constant κ) ×", 1.0, 0.4, 1.2,
           log=True),
    Factor("lam", GAIN, "adaptation rate λ ×", 1.0, 0.2, 5.0, log=True),
    Factor("sigma", GAIN, "σ-modification ×", 1.0, 0.2, 5.0, log=True),
    Factor("kd", GAIN, "PD+FF's K_d × (K_p = η K_d follows)", 1.0, 0.4, 1.2, log=True),
    Factor("rate", GAIN, "control rate, Hz (gains derived for it)", 1000.0,
           choices=(500.0, 1000.0)),
)
FACTOR = {f.name: f for f in FACTORS}
# the per-controller summary of the experiment metrics: the worst joint
METRICS = ("rms_e", "peak_e", "ss_e", "recovery_s", "tau_rms", "tau_chatter", "d_err_rms")
# what each controller's gains are checked for (the gain's GainCheck name; the UDE filter)
CHECKED = {"pd": ("kd",), "ude": ("kappa_max", "filter"), "tvude": ("kappa_max", "kappa",
                                                                      "filter")}


@dataclass(frozen=True)
class Study:
    """What every sample shares; plain data, so it travels to any worker."""

    scenario: str
    urdf: str | None = None
    config: str | None = None
    base: str | None = None
    tip: str | None = None
    controllers: tuple[str, ...] = tuple(REPORT_ORDER)
    settings: Settings = field(default_factory=Settings)


def design(study: Study, samples: int, seed: int, plants: int = 10, kind: str = "mc",
           vary: Sequence[str] | None = None, levels: int = 3) -> list[dict]:
    """The samples: dicts of sample id, gain set, plant, noise seed and every factor."""
    if study.scenario not in SCENARIOS:
        raise ModelError(f"unknown scenario '{study.scenario}' (known: {', '.join(SCENARIOS)})")
    vary = [f.name for f in FACTORS] if vary is None else list(vary)
    for name in vary:
        if name not in FACTOR:
            raise ModelError(f"unknown factor '{name}' (known: {', '.join(FACTOR)})")
    if kind == "grid":
        if not levels >= 1:
            raise ModelError(f"--levels {levels}: must be at least 1")
        grids = [FACTOR[v].levels(levels) for v in vary]
        combos = [dict(zip(vary, c, strict=True)) for c in _product(grids)]
        rows = [{f.name: c.get(f.name, f.nominal) for f in FACTORS} for c in combos]
    elif kind == "mc":
        if not samples >= 1:
            raise ModelError(f"--samples {samples}: must be at least 1")
        plants = max(1, min(plants, samples))
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        n_gain = -(-samples // plants)
        gain_sets = [_draw(rng, GAIN, vary, nominal=g == 0) for g in range(n_gain)]
        plant_sets = [_draw(rng, PLANT, vary, nominal=p == 0) for p in range(plants)]
        rows = [{**gain_sets[i // plants], **plant_sets[i % plants]} for i in range(samples)]
    else:
        raise ModelError(f"unknown design '{kind}' (known: mc, grid)")
    children = np.random.SeedSequence(seed).spawn(len(rows))
    gain_ids: dict[tuple, int] = {}
    plant_ids: dict[tuple, int] = {}
    out = []
    for i, (row, child) in enumerate(zip(rows, children, strict=True)):
        g = tuple(row[f.name] for f in FACTORS if f.kind == GAIN)
        p = tuple(row[f.name] for f in FACTORS if f.kind == PLANT)
        out.append({"sample": i, "gain_set": gain_ids.setdefault(g, len(gain_ids)),
                    "plant": plant_ids.setdefault(p, len(plant_ids)),
                    "seed": int(child.generate_state(1)[0]), **row})
    return out


def _product(grids):
    import itertools

    return itertools.product(*grids)


def _draw(rng: np.random.Generator, kind: str, vary, nominal: bool) -> dict:
    # every factor of the kind is drawn, varied or not, so that the stream (and with it every
    # other factor) does not depend on which factors are varied
    values = {}
    for f in FACTORS:
        if f.kind == kind:
            v = f.draw(rng)
            values[f.name] = f.nominal if nominal or f.name not in vary else v
    return values


# -- a worker's side ------------------------------------------------------------------------

_BENCHES: dict[tuple, tuple] = {}
_LOCK = threading.Lock()
_WORK: list[Path] = []


def _work_dir() -> Path:
    """Where this process builds: a Dask worker's own directory (Dask removes it), else a
    temporary one removed at exit."""
    if not _WORK:
        try:
            from distributed import get_worker

            _WORK.append(Path(get_worker().local_directory) / "tvude-sweep")
        except (ImportError, ValueError):
            _WORK.append(Path(tempfile.mkdtemp(prefix=f"tvude-sweep-{os.getpid()}-")))
            atexit.register(shutil.rmtree, _WORK[0], True)
    return _WORK[0]


def rate_bench(study: Study, rate: float):
    """(bench, the plant's configured values, the stability workspace) for a rate: built once
    a process."""
    from tvude.codegen.gains import Workspace, stability_settings, workspace_poses
    from tvude.codegen.model import load_robot
    from tvude.fmu.plant import plant_values

    key = (study.urdf, study.config, study.base, study.tip, study.scenario, study.settings,
           rate)
    with _LOCK:
        if key not in _BENCHES:
            robot = load_robot(study.urdf, base_link=study.base, tip_link=study.tip,
                               config=study.config)
            bench = prepare(robot, [study.scenario], list(study.controllers),
                            replace(study.settings, rate=rate),
                            _work_dir() / f"{len(_BENCHES)}")
            bench.plan(study.scenario)
            values = plant_values(robot)
            s = bench.settings
            stab = stability_settings(robot, rate=rate, delay=s.delay_steps, margin=s.margin,
                                      velocity_filter=float(values["velocity_filter"]))
            ws = Workspace(robot, workspace_poses(robot), stab.payloads)
            _BENCHES[key] = (bench, values, stab, ws)
        return _BENCHES[key]


def sample_gains(base, sample: dict):
    """The derived gains `base` with the sample's controller factors applied."""
    p = base.copy()
    for name in ("k", "eta", "kappa_max", "lam", "sigma", "kd"):
        p[name] = p[name] * sample[name]
    p["kappa"] = p["kappa"] * sample["kappa_min"]
    p["kp"] = p["kp"] * sample["kd"] * sample["eta"]  # K_p = η K_d stays
    return p


def refusals(robot, p, stab, ws) -> dict[str, str | None]:
    """Per controller: the one line saying why its gains are refused, or None."""
    from tvude.codegen.gains import check_gains

    invalid = None
    try:
        p.validate("sampled gains")
    except ModelError as exc:  # κ_min above κ_max: TvUDE's bounds only (UDE runs at κ_max)
        invalid = str(exc)
    report = check_gains(robot, p, stab, ws)
    out = {}
    for c, gains in CHECKED.items():
        sub = replace(report, checks=tuple(k for k in report.checks if k.gain in gains),
                      filter_ratio=report.filter_ratio if "filter" in gains else 0.0)
        out[c] = invalid if c == "tvude" and invalid else sub.failure()
    return out


def evaluate(study: Study, sample: dict) -> list[dict]:
    """One sample, every controller: a row each (the sample's factors, the outcome, the
    metrics of the worst joint)."""
    bench, values, stab, ws = rate_bench(study, sample["rate"])
    robot = bench.robot
    p = sample_gains(bench.params, sample)
    refused = refusals(robot, p, stab, ws)
    s = replace(bench.settings, payload=sample["payload"], seed=sample["seed"] % 2**31)
    plant = dict(bench.plant_params, delay_steps=int(sample["delay"]))
    for key in ("mass_scale", "inertia_scale"):
        plant[key] = np.asarray(values[key]) * sample["mass"]
    for key in ("coulomb", "stribeck", "viscous"):
        plant[key] = np.asarray(values[key]) * sample["friction"]
    for key in ("noise_q", "noise_qd"):
        plant[key] = np.asarray(values[key]) * sample["noise"]
    run_bench: Bench = replace(bench, settings=s, params=p, plant_params=plant)
    rows = []
    for c in study.controllers:
        row = {**sample, "controller": c, "outcome": "refused", "reason": refused[c] or "",
               **{m: None for m in METRICS}, "kappa_peak": None, "faults": 0}
        if refused[c] is None:
            q = run_bench.params_for(c)
            if c == "pd":  # κ_min above κ_max refuses TvUDE only: PD's law has no κ
                q = q.copy()
                q["kappa"] = np.minimum(q["kappa"], q["kappa_max"])
            run = run_one(run_bench, study.scenario, c, params=q)
            exp = Experiment(s, robot, runs={study.scenario: {c: run}})
            row.update(summarise(metrics(exp)["scenarios"][study.scenario][c]))
        rows.append(row)
    return rows


def summarise(m: dict) -> dict:
    """The worst joint of each metric (None: not defined, e.g. PD's d̂ − d; recovery inf:
    never back in the band); the outcome: ok, fault (the core's safe state or a NaN), or
    no_recovery (the transient's error never back in the band)."""
    joints = m["joints"].values()
    out = {}
    for key in METRICS:
        vals = [v[key] for v in joints]
        if key == "recovery_s":
            vals = [math.inf if v is None else v for v in vals]
        out[key] = None if any(v is None for v in vals) else float(max(vals))
    out["kappa_peak"] = float(max(m["kappa_peak"]))
    out["faults"] = int(m["faults"])
    finite = all(math.isfinite(out[k]) for k in ("rms_e", "peak_e", "tau_rms"))  # NaN: fault
    if out["faults"] or not finite:
        out["outcome"] = "fault"
    elif out["recovery_s"] == math.inf:
        out["outcome"] = "no_recovery"
    else:
        out["outcome"] = "ok"
    return out


def evaluate_chunk(study: Study, samples: list[dict]) -> list[dict]:
    return [row for sample in samples for row in evaluate(study, sample)]


# -- the client's side ------------------------------------------------------------------------

@dataclass
class SweepResult:
    rows: list[dict]
    seconds: float
    workers: int
    where: str


def run_sweep(study: Study, samples: list[dict], scheduler: str | None = None,
              workers: int | None = None, chunk: int = 4, serial: bool = False,
              progress: Callable[[str, float], None] | None = None) -> SweepResult:
    """Every sample: in this process (`serial`), on a LocalCluster of `workers` processes
    (default: one a core) or on the Dask scheduler at `scheduler`. Rows sorted by sample id
    and controller."""
    chunks = [samples[i:i + chunk] for i in range(0, len(samples), max(1, chunk))]
    t0 = time.perf_counter()
    rows: list[dict] = []
    if progress:
        progress("sweep", 0.0)
    if serial:
        for i, c in enumerate(chunks):
            rows += evaluate_chunk(study, c)
            if progress:
                progress("sweep", (i + 1) / len(chunks))
        return SweepResult(sorted_rows(rows, study), time.perf_counter() - t0, 1, "this process")
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise ModelError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        with client:
            n_workers = len(client.scheduler_info()["workers"])
            futures = [client.submit(evaluate_chunk, study, c, pure=False) for c in chunks]
            for done, fut in enumerate(as_completed(futures), 1):
                rows += fut.result()
                if progress:
                    progress("sweep", done / len(chunks))
    finally:
        if cluster is not None:
            cluster.close()
    where = scheduler or f"LocalCluster of {n_workers}"
    return SweepResult(sorted_rows(rows, study), time.perf_counter() - t0, n_workers, where)


def sorted_rows(rows: list[dict], study: Study) -> list[dict]:
    order = {c: i for i, c in enumerate(study.controllers)}
    return sorted(rows, key=lambda r: (r["sample"], order[r["controller"]]))


def to_table(rows: list[dict]):
    """The rows as a pyarrow Table (one column a field, in the order of the first row; a
    value not defined is null, so that equal tables compare equal)."""
    import pyarrow as pa

    names = list(rows[0]) if rows else []
    return pa.table({n: [r[n] for r in rows] for n in names})


SHOWN_GAINS = {"pd": ("kp", "kd"), "ude": ("k", "eta", "kappa"),
               "tvude": ("k", "eta", "kappa", "kappa_max", "lam", "sigma")}


def gain_values(study: Study, sample: dict) -> dict[str, dict[str, list[float]]]:
    """controller → the gains a sample ran with (name → per joint), without building: the
    derivation `prepare` does (the same stability settings), then the sample's factors."""
    from tvude.codegen.gains import controller_gains, stability_settings
    from tvude.codegen.model import load_robot
    from tvude.fmu.plant import plant_values

    robot = load_robot(study.urdf, base_link=study.base, tip_link=study.tip,
                       config=study.config)
    s = study.settings
    stab = stability_settings(robot, rate=sample["rate"], delay=s.delay_steps, margin=s.margin,
                              velocity_filter=float(plant_values(robot)["velocity_filter"]))
    p = sample_gains(controller_gains(robot, stab), sample)
    out = {}
    for c in study.controllers:
        q = controller_params(p, c, s.ude_gain)
        out[c] = {name: q[name].tolist() for name in SHOWN_GAINS[c]}
    return out
