"""One parameter spec (codegen/spec.py): a parameter added to the core's table appears in the
generated C (struct, index, default, check) and Python, is read from TOML and checked, and
shows in the docs; the committed docs page is what the tables give."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tvude.codegen import params as prm
from tvude.codegen.errors import ModelError
from tvude.codegen.ik import PARAMS as IK_PARAMS
from tvude.codegen.spec import MAVLINK_ID_LEN, Check, Param, ParamTable
from tvude.fmu.plant import PLANT_PARAMS
from tvude.host.sim.core_library import CoreLibrary

ROOT = Path(__file__).resolve().parents[1]
NEW = Param("test_gain", "N·m", Check.POS, "a gain only this test knows", 3.5, per_joint=True)


@pytest.fixture
def extended(monkeypatch):
    """The core's table with NEW appended (everything that reads the table follows)."""
    table = ParamTable((*prm.PARAMS, NEW))
    monkeypatch.setattr(prm, "PARAMS", table)
    monkeypatch.setattr(prm, "NAMES", table.names)
    return table


def test_an_added_parameter_reaches_c_python_toml_and_docs(extended, default_arm, tmp_path):
    from tvude.codegen.core import generate_core

    n = default_arm.n
    start = extended.layout(n)["test_gain"].start
    # TOML: read, broadcast, checked with the place named
    p = prm.controller_params(default_arm, {"test_gain": [1, 2, 3, 4, 5, 6]})
    assert p["test_gain"].tolist() == [1, 2, 3, 4, 5, 6] and p.vector.size == start + n
    with pytest.raises(ModelError, match=r"\[controller\]\.test_gain\[2\] = -1 must be positive"):
        prm.controller_params(default_arm, {"test_gain": [1, 1, -1, 1, 1, 1]})
    defaults = prm.controller_params(default_arm, {})
    assert np.all(defaults["test_gain"] == 3.5)
    # C and portable Python: the struct field, its index, its default and its check code
    out = tmp_path / "core"
    manifest = generate_core(default_arm, defaults, out, footprint=False)
    header = (out / "tvude_gen.h").read_text()
    assert f"#define TVUDE_P_TEST_GAIN {start}" in header
    assert f"tvude_real test_gain[{n}]; /* a gain only this test knows [N·m] */" in header
    assert f"#define TVUDE_NP {start + n}" in header and manifest["sizes"]["NP"] == start + n
    source = (out / "tvude_gen.c").read_text()
    assert "{3.5, 3.5, 3.5, 3.5, 3.5, 3.5}, /* test_gain */" in source
    checks = source.split("tvude_param_check[TVUDE_NP] = {")[1].split("}")[0].split(", ")
    assert checks[start:] == [str(int(Check.POS))] * n
    gen_py = (out / "micropython" / "tvude_gen.py").read_text()
    assert f"('test_gain', {n}, {int(Check.POS)})" in gen_py
    # the compiled core refuses a bad value of it, and names its index
    ctl = CoreLibrary.build(out).controller()
    bad = defaults.vector.copy()
    bad[start + 4] = 0.0
    assert ctl.set_params(bad) == -(1 + start + 4)
    assert ctl.set_params(defaults.vector) == 0
    # docs
    assert "| `test_gain` | `TEST_GAIN_<j>` | N·m | > 0 | yes | yes |" in extended.markdown()


def test_committed_parameter_docs_are_what_the_tables_give():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "param_docs.py"), "--out",
                           "/dev/stdout"], capture_output=True, text=True, check=True)
    assert proc.stdout == (ROOT / "docs" / "parameters.md").read_text(), \
        "docs/parameters.md is stale: run python tools/param_docs.py"


@pytest.mark.parametrize("table", [prm.PARAMS, PLANT_PARAMS, IK_PARAMS],
                         ids=["core", "plant", "ik"])
def test_every_parameter_can_go_over_mavlink(table):
    """Ids fit PARAM_VALUE's 16 characters with the joint suffix, and are unique."""
    ids = [p.param_id(8 if p.per_joint else None) for p in table]
    assert all(len(i) <= MAVLINK_ID_LEN for i in ids) and len(set(ids)) == len(ids)
    assert all(p.unit is not None and p.doc for p in table)


def test_a_long_name_without_a_short_id_is_refused():
    with pytest.raises(ValueError, match="longer than 14"):
        Param("a_name_far_too_long", "", Check.ANY, "x", 0.0, per_joint=True)


def test_range_and_kind_are_checked():
    table = ParamTable((Param("steps", "", Check.NONNEG, "x", 0, kind="int", high=16),),
                       sep=": ")
    table.validate({"steps": 16}, "[t]")
    for value, message in ((17, "at most 16"), (2.5, "whole number"), (-1, "non-negative")):
        with pytest.raises(ModelError, match=message):
            table.validate({"steps": value}, "[t]")
    with pytest.raises(ModelError, match="unknown key 'stepz'"):
        table.read_table({"stepz": 1}, 6, {}, "[t]")


def test_the_ik_default_is_the_planner_default():
    """One value of limit_tau (it had drifted: 0.05 s in the planner, 0.1 s in the C)."""
    from tvude.codegen.ik import PAR, default_par
    from tvude.host.motion.cartesian_ik import IKOptions

    options = IKOptions()
    for p in IK_PARAMS:
        if p.name not in ("dt", "mode"):
            assert getattr(options, p.name) == default_par(1e-3)[PAR[p.name]], p.name
    assert json.dumps(options.limit_tau) == "0.05"
