"""host/study/seeds.py: the rule a claim over noise seeds is judged by, and the seeded bench."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from tvude.host.sim.bench import Bench, Settings
from tvude.host.study.seeds import STANDARD_ERRORS, Paired, sign_test_wins, with_seed


@pytest.mark.parametrize("n", [1, 5, 8, 20, 64, 100])
def test_sign_test_wins_is_the_binomial_tail(n):
    k = sign_test_wins(n)
    if k <= n:
        assert stats.binom.sf(k - 1, n, 0.5) <= 0.05
    else:
        assert 0.5 ** n > 0.05  # not even n of n
    assert stats.binom.sf(k - 2, n, 0.5) > 0.05  # one win fewer is not enough


def test_the_rule_is_the_mean_below_zero_by_two_standard_errors():
    rng = np.random.default_rng(3)
    b = np.full(100, 2.0)
    noise = rng.normal(0, 1, 100)
    noise = (noise - noise.mean()) / noise.std(ddof=1)  # mean 0, sd 1: the s.e. is 0.1
    for mean, holds in ((-0.0021, True), (-0.0019, False), (0.005, False)):
        p = Paired(tuple(range(100)), b * (1 + 0.01 * noise + mean), b)
        assert p.standard_error == pytest.approx(0.001)
        assert p.mean == pytest.approx(mean)
        assert p.holds is holds, mean
    assert STANDARD_ERRORS == 2.0
    assert not Paired((1,), np.array([1.0]), np.array([2.0])).holds  # one seed proves nothing


def test_a_seeded_bench_changes_the_seed_only(default_arm):
    bench = Bench(default_arm, Settings(rate=500.0), lib=None, fmu=None, params=None,
                  plans={"free": object()}, plant_params={"delay_steps": 1})
    seeded = with_seed(bench, 7)
    assert seeded.settings == Settings(rate=500.0, seed=7) and bench.settings.seed == 1
    assert seeded.plans is bench.plans and seeded.plant_params is bench.plant_params
