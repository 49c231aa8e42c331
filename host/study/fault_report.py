"""The fault matrix as a reader sees it: a Markdown table, a heatmap, and the JSON, each
written whole or not at all."""

from __future__ import annotations

import numpy as np

from .fault_verdict import Cell


def markdown(cells: list[Cell], settings: dict) -> str:
    """The matrix as a Markdown table: a row per fault, a column per controller."""
    faults = list(dict.fromkeys(c.fault for c in cells))
    controllers = list(dict.fromkeys(c.controller for c in cells))
    by = {(c.fault, c.controller): c for c in cells}
    head = "| fault | " + " | ".join(controllers) + " |"
    rows = [head, "|" + "---|" * (len(controllers) + 1)]
    for f in faults:
        out = []
        for c in controllers:
            cell = by.get((f, c))
            if cell is None:
                out.append("–")
                continue
            mark = "✓" if cell.ok else "✗"
            text = f"{mark} {cell.reaction}"
            if cell.reaction != cell.expected:
                text += f" (expected {cell.expected})"
            text += f", peak {cell.peak_e * 1e3:.2f} mrad"
            if cell.baseline_peak_e:
                text += f" (×{cell.peak_e / cell.baseline_peak_e:.1f})"
            if cell.limit_crossed:
                text += ", crossed " + "/".join(cell.limit_crossed)
            if cell.nan:
                text += ", NaN"
            if cell.samples_lost:
                text += f", {cell.samples_lost} lost"
            out.append(text)
        rows.append(f"| {f} | " + " | ".join(out) + " |")
    ok = sum(c.ok for c in cells)
    unjudged = [c for c in cells if c.reaction == "no reference"]
    why = (f" ({len(unjudged)} of the others not judged: no reference, "
           f"{', '.join(dict.fromkeys(c.controller for c in unjudged))})" if unjudged else "")
    lines = [f"{ok} of {len(cells)} cells as expected{why}; "
             + ", ".join(f"{k} {v}" for k, v in settings.items() if not isinstance(v, dict)),
             "", *rows]
    return "\n".join(lines) + "\n"


def heatmap(cells: list[Cell], path) -> None:
    """peak |e| per cell, log colour scale, ✓/✗ written in each."""
    from tvude.host.report.plotting import LABELS, pyplot

    plt = pyplot()
    faults = list(dict.fromkeys(c.fault for c in cells))
    controllers = list(dict.fromkeys(c.controller for c in cells))
    by = {(c.fault, c.controller): c for c in cells}
    grid = np.full((len(faults), len(controllers)), np.nan)
    for i, f in enumerate(faults):
        for k, c in enumerate(controllers):
            if (f, c) in by:
                grid[i, k] = max(by[(f, c)].peak_e, 1e-6) * 1e3
    fig, ax = plt.subplots(figsize=(2.2 + 1.6 * len(controllers), 0.9 + 0.42 * len(faults)))
    from matplotlib.colors import LogNorm

    im = ax.imshow(grid, cmap="viridis", norm=LogNorm(), aspect="auto")
    for i, f in enumerate(faults):
        for k, c in enumerate(controllers):
            cell = by.get((f, c))
            if cell is not None:
                ax.text(k, i, ("✓ " if cell.ok else "✗ ") + cell.reaction, ha="center",
                        va="center", fontsize=7, color="w" if cell.ok else "r")
    ax.set_xticks(range(len(controllers)), [LABELS.get(c, c) for c in controllers])
    ax.set_yticks(range(len(faults)), faults, fontsize=8)
    fig.colorbar(im, ax=ax, label="peak |e| after the fault (mrad)")
    ax.set_title("fault matrix: reaction (✓ as expected) and peak error", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")   # `path` may be a temporary name
    plt.close(fig)


def write_outputs(cells: list[Cell], meta: dict, out, json_path=None) -> list:
    """faults.json, faults.md and faults.png in `out` (and the JSON at `json_path`): each
    written whole to a temporary name, then renamed (`codegen.outputs.atomic_file`)."""
    import json
    from dataclasses import asdict
    from pathlib import Path

    from tvude.codegen.outputs import atomic_file

    out = Path(out)
    doc = {"cells": [dict(asdict(c), ok=c.ok) for c in cells], "settings": meta}
    text = json.dumps(doc, indent=2) + "\n"
    written = []
    for path, body in ((out / "faults.json", text), (out / "faults.md", markdown(cells, meta))):
        with atomic_file(path) as tmp:
            tmp.write_text(body)
        written.append(path)
    with atomic_file(out / "faults.png") as tmp:
        heatmap(cells, tmp)
    written.append(out / "faults.png")
    if json_path:
        with atomic_file(json_path) as tmp:
            tmp.write_text(text)
        written.append(Path(json_path))
    return written
