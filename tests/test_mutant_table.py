"""The mutation check's table (tools/mutants.py) still matches the sources.

Every mutant's old text must occur exactly once in its file, and every test named to kill it
must exist: when code moves, this fails with the mutant's name, and the table is updated
with the change (`make mutants` runs the mutants themselves; docs/testing.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"
sys.path.insert(0, str(TOOLS))
import mutants  # noqa: E402


def test_every_mutant_still_applies():
    assert mutants.check() == []


def test_the_table_covers_every_part_and_issue_15s_blind_spots():
    table = mutants.MUTANTS
    assert len(table) >= 25
    parts = {m.file.split("/")[0] for m in table}
    assert {"codegen", "fmu", "host"} <= parts
    files = {m.file for m in table}
    for f in ("codegen/torque_law.py", "codegen/rnea.py", "codegen/emit.py", "codegen/ik.py",
              "fmu/plant.py", "fmu/templates/plant_model.c", "host/sim/cosim.py"):
        assert f in files, f
    blind = [m for m in table if m.blind_spot]
    assert len(blind) == 6 and all(len(m.tests) == 1 for m in blind)


def test_check_reports_a_stale_mutant(tmp_path):
    """The check itself: an old text that is gone, or there twice, is named."""
    (tmp_path / "a.py").write_text("x = 1\nx = 1\n")
    (tmp_path / "t.py").write_text("def test_a():\n    pass\n")
    gone = mutants.Mutant("gone", "a.py", "y = 2", "y = 3", ("t.py::test_a",))
    twice = mutants.Mutant("twice", "a.py", "x = 1", "x = 2", ("t.py::test_b",))
    problems = mutants.check((gone, twice), tmp_path)
    assert any(p.startswith("gone: its old text occurs 0 times") for p in problems)
    assert any(p.startswith("twice: its old text occurs 2 times") for p in problems)
    assert any(p == "twice: no test function test_b in t.py" for p in problems)
