"""A comparison made over the plant's noise seeds instead of one realisation of the noise.

The same bench (core, FMU, gains) and the same plan for every seed: only the FMU's `seed`
parameter (its sensor noise) changes. Two controllers are run in pairs, seed by seed, and
the claim "a is lower than b" holds where the mean over the seeds of the paired relative
difference (a − b)/b lies below zero by more than `STANDARD_ERRORS` standard errors of that
mean (one-sided, p ≈ 0.025 for many seeds): a statement about the measure expected over the
noise, not about one realisation of it. How often a is lower (and the sign test's count at
5 %, distribution-free) is reported beside it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from math import comb

import numpy as np
from tvude.host.report.metrics import tau_chatter
from tvude.host.sim.bench import Bench, run_one
from tvude.host.sim.cosim import Run

STANDARD_ERRORS = 2.0
# the seeds of the chatter claim: 100, so that the smallest effect measured (TvUDE's chatter
# 0.7 % below UDE's at 250 Hz with a delay, with a standard deviation of 1.7-2 % from seed to
# seed; docs/study.md) passes the rule with a chance of 93 % or more for any other realisation
CHATTER_SEEDS = range(1, 101)


def with_seed(bench: Bench, seed: int) -> Bench:
    """The bench with another noise seed; the plans are shared (computed once)."""
    return replace(bench, settings=replace(bench.settings, seed=seed))


def sign_test_wins(n: int, alpha: float = 0.05) -> int:
    """The fewest wins in n paired trials with P(wins ≥ k | p = 1/2) ≤ alpha; n + 1 when
    even n of n is not enough."""
    tail = 0
    for k in range(n, -1, -1):
        tail += comb(n, k)
        if tail / 2 ** n > alpha:
            return k + 1
    return 0


@dataclass(frozen=True)
class Paired:
    """Per seed, the measure of controller a and of controller b."""

    seeds: tuple[int, ...]
    a: np.ndarray
    b: np.ndarray
    alpha: float = 0.05

    @property
    def diff(self) -> np.ndarray:
        """(a − b) / b per seed: negative where a is lower."""
        return (self.a - self.b) / self.b

    @property
    def mean(self) -> float:
        return float(self.diff.mean())

    @property
    def standard_error(self) -> float:
        d = self.diff
        return float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("inf")

    @property
    def holds(self) -> bool:
        """a lower than b: the mean difference below zero by STANDARD_ERRORS of it."""
        return self.mean + STANDARD_ERRORS * self.standard_error < 0

    @property
    def wins(self) -> int:
        return int(np.sum(self.a < self.b))

    def summary(self) -> str:
        d = 100 * self.diff
        return (f"(a − b)/b mean {100 * self.mean:+.2f} % ± {100 * self.standard_error:.2f} % "
                f"(s.e.), range {d.min():+.2f} … {d.max():+.2f} %; a lower in {self.wins} of "
                f"{len(d)} seeds (the sign test at {self.alpha:g} needs "
                f"{sign_test_wins(len(d), self.alpha)})")


def paired_over_seeds(bench: Bench, scenario: str, a: str, b: str, seeds: Sequence[int],
                      measure: Callable[[Run], float],
                      runner: Callable[..., Run] = run_one) -> Paired:
    """`measure` of controllers a and b on `scenario`, one run of each per seed."""
    va, vb = [], []
    for seed in seeds:
        seeded = with_seed(bench, seed)
        va.append(measure(runner(seeded, scenario, a)))
        vb.append(measure(runner(seeded, scenario, b)))
    return Paired(tuple(seeds), np.asarray(va), np.asarray(vb))


def chatter_over_seeds(bench: Bench, joints: Sequence[int],
                       seeds: Sequence[int] = CHATTER_SEEDS) -> Paired:
    """TvUDE's free-motion torque chatter (host/metrics.tau_chatter) summed over `joints`
    (0-based) against UDE's, paired over `seeds`: the claim that adaptation chatters less than
    UDE at its constant gain (tests/test_experiments.py, docs/study.md)."""
    idx = list(joints)

    def summed(run: Run) -> float:
        return float(tau_chatter(run.signals["tau"])[idx].sum())

    return paired_over_seeds(bench, "free", "tvude", "ude", seeds, summed)
