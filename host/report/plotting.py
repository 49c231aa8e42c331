"""The figures' common style: one colour and one label per controller (the paper's: PD blue,
UDE green, TvUDE red), and pyplot without a display."""

from __future__ import annotations

COLOURS = {"pd": "tab:blue", "ude": "tab:green", "tvude": "tab:red"}
LABELS = {"pd": "PD+FF", "ude": "UDE", "tvude": "TvUDE"}


def pyplot():
    """matplotlib.pyplot on the Agg backend: figures are written to files, never shown (no
    display on a bench or in CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
