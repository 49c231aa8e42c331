"""The inertia gain form of eq. (17): K = M̂(q) diag(κ), folded into the RNEA pass."""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.controller import DERIVED, STATE, build_derive, build_step, state_size
from tvude.codegen.params import controller_params


@pytest.mark.parametrize("controller", ["ude", "tvude"])
def test_inertia_form_is_the_diagonal_form_with_k_equal_m_kappa(default_arm, controller):
    """Same state, same inputs: τ_inertia − τ_diagonal = −M(q)(κ ⊙ S) + κ ⊙ S, with M from
    CRBA (a different algorithm from the RNEA pass the law folds the gain into)."""
    n = default_arm.n
    p = controller_params(default_arm)
    p["tau_max"] = 1e6  # no saturation: compare the laws themselves
    p["lam"] = 0.0      # TvUDE's gain stays κ: the same gain in both forms
    d = np.asarray(build_derive(default_arm)(p.vector)).ravel()
    assert d.size == len(DERIVED) * n
    steps = {form: build_step(default_arm, controller, first=False, gain_form=form)
             for form in ("diagonal", "inertia")}
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, qd, q_des, qd_des, qdd_des = (rng.uniform(-1, 1, n) for _ in range(5))
        x = rng.uniform(-1, 1, state_size(n))
        x[-1] = 1.0  # started
        at = STATE.index("kappa") * n
        x[at:at + n] = p["kappa"]
        out = {f: [np.asarray(v).ravel() for v in steps[f](q, qd, q_des, qd_des, qdd_des, x,
                                                           p.vector, d)]
               for f in steps}
        S = out["diagonal"][2][n:2 * n]
        assert np.allclose(out["inertia"][2], out["diagonal"][2])  # e, S, d̂, κ the same
        kS = p["kappa"] * S
        M = np.asarray(default_arm.M(q), dtype=float)
        expected = out["diagonal"][0] + kS - M @ kS
        assert np.allclose(out["inertia"][0], expected, rtol=1e-10, atol=1e-10)
        assert not np.allclose(out["inertia"][0], out["diagonal"][0], atol=1e-6)


def test_inertia_form_costs_no_operation_more(default_arm):
    for c in ("ude", "tvude"):
        ops = {f: build_step(default_arm, c, first=False, gain_form=f).n_instructions()
               for f in ("diagonal", "inertia")}
        assert ops["inertia"] <= ops["diagonal"]


def test_codegen_with_inertia_form_names_it(tmp_path):
    import subprocess
    import sys

    urdf = tmp_path / "arm.urdf"
    from tvude.codegen.model import load_robot

    robot = load_robot()
    urdf.write_text(open(robot.urdf_path).read())
    (tmp_path / "arm.toml").write_text(open(robot.config.path).read().replace(
        "[controller]\n", '[controller]\ngain_form = "inertia"\n'))
    proc = subprocess.run([sys.executable, "-m", "tvude.host.cli", "codegen", "--robot",
                           str(urdf), "--out", str(tmp_path / "core")], text=True,
                          capture_output=True)
    assert proc.returncode == 0, proc.stderr
    assert "inertia gain" in proc.stdout
    head = (tmp_path / "core" / "tvude_gen.c").read_text().splitlines()[0]
    assert "K = M(q) diag(kappa)" in head
