"""PD's stiffest design within the margins (codegen/gains.stiffest_pd), against the loop's
characteristic polynomial written by hand (tests/test_stability.py): the derivation's
K_p = η K_d sits at the gain margin but leaves stiffness the sampled loop allows."""

from __future__ import annotations

import numpy as np
import pytest
from test_stability import _pd_poly_radius, _poly_critical
from tvude.codegen.gains import StabilitySettings, _pd_gamma, stiffest_pd

ETA = 10.0


@pytest.fixture(scope="module", params=[250.0, 1000.0])
def design(request):
    s = StabilitySettings(rate=request.param)
    return s, stiffest_pd(s, ETA)


def test_the_stiffest_design_keeps_both_margins(design):
    """At the design's γ the loop doubled in gain is at its limit (gain margin 2: stable just
    below 2γ, unstable just above), and with a step more of delay it is stable at every
    γ' ≤ γ — the lighter modes, the payload's, included."""
    s, d = design
    alpha = s.T / (s.velocity_filter + s.T)
    radius = [_pd_poly_radius(s.T, g, alpha, s.delay, d.ratio) for g in
              (0.99 * d.gamma / s.margin, 1.01 * d.gamma / s.margin)]
    later = [_pd_poly_radius(s.T, g, alpha, s.delay + 1, d.ratio)
             for g in np.geomspace(1e-3, d.gamma, 60)]
    assert max(later) < 1.0
    # the binding margin is either: the gain margin at the limit, or the delay's at its own
    at_gain_limit = radius[0] < 1.0 <= radius[1]
    at_delay_limit = _pd_poly_radius(s.T, 1.01 * d.gamma, alpha, s.delay + 1, d.ratio) >= 1.0
    assert at_gain_limit or at_delay_limit


def test_no_other_ratio_is_stiffer(design):
    """Ratio · γ(ratio), the stiffness T² K_p/M, is largest at the design: 15 % either way
    is less stiff (or outside a margin)."""
    s, d = design
    for r in (d.ratio / 1.15, d.ratio * 1.15):
        assert r * _pd_gamma(s, r) < d.stiffness


def test_the_papers_ratio_leaves_stiffness(design):
    """K_p = η K_d, at its gain margin, is 3 (250 Hz) to 8 (1 kHz) times softer than the
    loop allows: an overdamped loop, its stiffness spent on damping."""
    s, d = design
    alpha = s.T / (s.velocity_filter + s.T)
    assert d.eta_gamma == pytest.approx(s.margin * _poly_critical(s.T, alpha, s.delay, ETA),
                                        abs=2e-4)
    assert d.gain > (3.0 if s.rate == 250 else 7.0)


def test_even_the_stiffest_pd_cannot_hold_the_payload_at_250_hz(default_arm, tmp_path):
    """The fault matrix's static scenario (the 1 kg payload PD+FF does not model) at 250 Hz,
    the generated core against the plant FMU, with PD at its stiffest within the margins:
    still past the supervisor's e_max (50 mrad) — a limit of PD+FF at that rate, not of the
    gain derivation (docs/faults.md, "At other rates")."""
    from tvude.host.run.supervisor import SupervisorConfig
    from tvude.host.sim.bench import Settings, prepare, run_one

    s = StabilitySettings(rate=250.0)
    d = stiffest_pd(s, ETA)
    bench = prepare(default_arm, ["static"], ["pd"], Settings(rate=250.0), tmp_path)
    p = bench.params.copy()
    p["kd"] = np.asarray(p["kd"]) * d.gamma / d.eta_gamma   # same shape, the stiffest γ
    p["kp"] = d.ratio * p["kd"]
    run = run_one(bench, "static", "pd", params=p)
    peak = float(np.abs(run.signals["q"] - run.signals["q_des"]).max())
    print(f"stiffest PD at 250 Hz: K_p/K_d {d.ratio:.1f}, ×{d.gain:.2f} the stiffness; "
          f"peak {peak * 1e3:.1f} mrad")
    assert peak > SupervisorConfig().e_max
