"""What a sweep shows: the distribution of each metric per controller, each metric's
sensitivity to each factor (Spearman's rank correlation), the recommended gains, and the
Markdown report and JSON summary that say so.

Recommended gains, per controller: among the gain sets that were not refused and ran every
one of their plants without a fault, the one that recovered into the band on the most plants
(transient) and then had the smallest worst case, over those plants, of the objective metric
(peak |e| for the transient, RMS |e| otherwise). The worst case, not the
mean: a gain set is picked for the arm it will meet, which the sweep does not know. With
one plant per gain set (a grid over gains alone) the worst case is that plant's value.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .sweep import FACTORS, GAIN, METRICS

OBJECTIVE = {"transient": "peak_e", "free": "rms_e", "static": "rms_e"}
UNITS = {"rms_e": "mrad", "peak_e": "mrad", "ss_e": "mrad", "recovery_s": "s",
         "tau_rms": "N·m", "tau_chatter": "N·m", "d_err_rms": "N·m"}
SCALE = {"rms_e": 1e3, "peak_e": 1e3, "ss_e": 1e3}


RAN = ("ok", "no_recovery")  # ran to the end with finite values and no fault


def _ok(rows, c):
    return [r for r in rows if r["controller"] == c and r["outcome"] in RAN]


def _per_metric(rows, controllers, of) -> dict:
    """controller → metric → of(runs without a fault, that metric's values)."""
    out = {}
    for c in controllers:
        ok = _ok(rows, c)
        out[c] = {m: of(ok, np.array([r[m] for r in ok], dtype=float)) for m in METRICS}
    return out


def varied(rows) -> list[str]:
    """The factors that take more than one value."""
    return [f.name for f in FACTORS if len({r[f.name] for r in rows}) > 1]


def sensitivity(rows, controllers) -> dict:
    """controller → metric → factor → Spearman ρ over that controller's runs without a fault
    (None where a metric or a factor is constant)."""
    from scipy.stats import spearmanr

    factors = varied(rows)

    def rhos(ok, y):
        good = np.isfinite(y)
        out = {}
        for f in factors:
            x = np.array([r[f] for r in ok], dtype=float)
            out[f] = None
            if good.sum() > 2 and np.ptp(x[good]) > 0 and np.ptp(y[good]) > 0:
                out[f] = float(spearmanr(x[good], y[good]).statistic)
        return out

    return _per_metric(rows, controllers, rhos)


def outcomes(rows, controllers) -> dict:
    out = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        out[c] = {k: sum(r["outcome"] == k for r in mine)
                  for k in ("ok", "refused", "fault", "no_recovery")}
    return out


def quantiles(rows, controllers) -> dict:
    """controller → metric → {p10, median, p90, max} over the runs without a fault."""

    def spread(_ok, y):
        y = y[np.isfinite(y)]
        return None if not len(y) else {
            "p10": float(np.quantile(y, 0.1)), "median": float(np.median(y)),
            "p90": float(np.quantile(y, 0.9)), "max": float(y.max())}

    return _per_metric(rows, controllers, spread)


def recommend(rows, controllers, scenario: str) -> dict:
    """controller → the recommended gain set (see the module docstring), or None."""
    objective = OBJECTIVE[scenario]
    gain_factors = [f.name for f in FACTORS if f.kind == GAIN]
    out = {}
    for c in controllers:
        by_set: dict[int, list[dict]] = {}
        for r in rows:
            if r["controller"] == c:
                by_set.setdefault(r["gain_set"], []).append(r)
        best = None
        nominal = None
        for g, rs in sorted(by_set.items()):
            if any(r["outcome"] not in RAN for r in rs):
                continue
            worst = max(r[objective] for r in rs)  # defined: every run here ran
            entry = {"unrecovered": sum(r["outcome"] != "ok" for r in rs), "gain_set": g,
                     "sample": rs[0]["sample"], "plants": len(rs),
                     "objective": objective,
                     "worst": worst, "median": float(np.median([r[objective] for r in rs])),
                     "factors": {f: rs[0][f] for f in gain_factors}}
            if g == 0:
                nominal = entry
            if best is None or (entry["unrecovered"], worst) < (best["unrecovered"],
                                                                best["worst"]):
                best = entry
        if best is not None:
            best = dict(best, nominal=nominal,
                        gain_sets_safe=sum(all(r["outcome"] in RAN for r in rs)
                                           for rs in by_set.values()),
                        gain_sets=len(by_set))
        out[c] = best
    return out


def summary(rows, controllers, scenario: str) -> dict:
    return {"outcomes": outcomes(rows, controllers), "quantiles": quantiles(rows, controllers),
            "sensitivity": sensitivity(rows, controllers),
            "recommended": recommend(rows, controllers, scenario), "varied": varied(rows)}


def figures(rows, controllers, summ: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.0 * len(METRICS), 3.2))
    for ax, m in zip(axes, METRICS, strict=True):
        data, labels = [], []
        for c in controllers:
            y = np.array([r[m] for r in _ok(rows, c)], dtype=float) * SCALE.get(m, 1.0)
            y = y[np.isfinite(y)]
            if len(y):
                data.append(y)
                labels.append(c)
        if data:
            ax.boxplot(data, tick_labels=labels, whis=(5, 95), showfliers=True)
            if min(d.min() for d in data) > 0:
                ax.set_yscale("log")
        ax.set_title(f"{m} ({UNITS[m]})", fontsize=9)
    fig.suptitle("distribution per controller (runs without a fault; whiskers 5–95 %)",
                 fontsize=10)
    fig.tight_layout()
    paths.append(out / "distributions.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    factors = summ["varied"]
    fig, axes = plt.subplots(len(controllers), 1, figsize=(0.5 * len(factors) + 4,
                                                            2.4 * len(controllers) + 0.8),
                             squeeze=False)
    for ax, c in zip(axes[:, 0], controllers, strict=True):
        grid = np.array([[np.nan if summ["sensitivity"][c][m].get(f) is None
                          else summ["sensitivity"][c][m][f] for f in factors]
                         for m in METRICS])
        im = ax.imshow(grid, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
        last = c == controllers[-1]  # the factors' names under the last panel only
        ax.set_xticks(range(len(factors)), factors if last else [], rotation=60, fontsize=8)
        ax.set_yticks(range(len(METRICS)), METRICS, fontsize=8)
        ax.set_title(c, fontsize=10)
    fig.colorbar(im, ax=axes[:, 0].tolist(), label="Spearman ρ")
    fig.suptitle("sensitivity of each metric to each factor", fontsize=10)
    paths.append(out / "sensitivity.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _fmt(m: str, v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v * SCALE.get(m, 1.0):.3g}"


def markdown(rows, controllers, scenario: str, summ: dict, header: str, gains: dict) -> str:
    """The report: outcomes, quantiles, the strongest sensitivities, the recommended gains.
    `gains`: controller → the recommended gain values (name → per-joint list)."""
    lines = [f"# Sweep: {scenario}", "", header, "", "## Outcomes", "",
             "| controller | ok | refused (unsafe gains) | fault | no recovery |",
             "|---|---|---|---|---|"]
    for c in controllers:
        o = summ["outcomes"][c]
        lines.append(f"| {c} | {o['ok']} | {o['refused']} | {o['fault']} | {o['no_recovery']} |")
    lines += ["", "## Metrics (worst joint; runs without a fault: median [p10, p90], max)", "",
              "| metric | " + " | ".join(controllers) + " |",
              "|---" * (len(controllers) + 1) + "|"]
    for m in METRICS:
        cells = []
        for c in controllers:
            q = summ["quantiles"][c][m]
            cells.append("—" if q is None else f"{_fmt(m, q['median'])} [{_fmt(m, q['p10'])}, "
                         f"{_fmt(m, q['p90'])}], {_fmt(m, q['max'])}")
        lines.append(f"| {m} ({UNITS[m]}) | " + " | ".join(cells) + " |")
    lines += ["", "## Sensitivity (Spearman ρ; the three strongest per controller and metric "
              "of the objective)", ""]
    objective = OBJECTIVE[scenario]
    for c in controllers:
        s = {f: v for f, v in summ["sensitivity"][c][objective].items() if v is not None}
        top = sorted(s.items(), key=lambda kv: -abs(kv[1]))[:3]
        lines.append(f"- {c}, {objective}: " + (", ".join(f"{f} {v:+.2f}" for f, v in top)
                                                 or "—"))
    lines += ["", f"## Recommended gains (smallest worst-case {objective} over the plants, "
              "among gain sets that ran every plant without a fault)", ""]
    for c in controllers:
        r = summ["recommended"][c]
        if r is None:
            lines.append(f"- {c}: no gain set ran every plant without a fault")
            continue
        nom = r["nominal"]
        nom_s = (f"; the derived gains (set 0): worst {_fmt(objective, nom['worst'])}"
                 if nom else "; the derived gains (set 0) did not meet every plant")
        lines.append(f"- {c}: gain set {r['gain_set']} ({r['gain_sets_safe']} of "
                     f"{r['gain_sets']} sets ran all their plants; this one recovered on "
                     f"{r['plants'] - r['unrecovered']} of {r['plants']}): worst {objective} "
                     f"{_fmt(objective, r['worst'])} {UNITS[objective]} over {r['plants']} "
                     f"plants, median {_fmt(objective, r['median'])}{nom_s}.")
        lines.append("  factors: " + ", ".join(f"{k} {v:.3g}" for k, v in r["factors"].items()))
        for name, v in gains.get(c, {}).items():
            vals = v if isinstance(v, list) else [v]
            lines.append(f"  {name} = [" + ", ".join(f"{x:.4g}" for x in vals) + "]")
    return "\n".join(lines) + "\n"
