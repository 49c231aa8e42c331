"""The maintained tools of tools/, each run as a user runs it (a subprocess) at its smallest
settings.

A benchmark (tools/bench_*.py) measures this project and its peer side by side in one run and,
with `--json FILE`, writes one object: `ratio` = ours / the peer's (lower is better), `peer`
(what it is measured against) and the raw figures the ratio is made of. Each benchmark is
checked for that schema and for its arithmetic: the ratio recomputed from the two figures in
the same JSON, both positive and finite. The other tools run on a minimal input and one
property of their output is checked.

Not here: tools/bench_step.py (the Pinocchio side's C++ templates alone took 4 min to compile
on the loaded 2-core host, whatever --reps); tools/mutants.py runs the suite on scratch copies
for minutes (its table: tests/test_mutant_table.py). check_usermod.py,
param_docs.py and fuzz_atheris.py have their own tests (test_usermod, test_spec,
test_fuzz_atheris). Every test here is in the slow tier (tests/conftest.py).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT / "tools"


def run_tool(name: str, *args, ok=(0,), timeout: float = 900) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, str(TOOLS / name), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode in ok, (f"{name} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n"
                                   f"{proc.stderr[-3000:]}")
    return proc


def needs(*commands: str) -> None:
    missing = [c for c in commands if shutil.which(c) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed")


# -- the benchmarks ---------------------------------------------------------------------------
# tool: (its smallest settings, our figure, the peer's). The figures are the medians (times, or
# counts where the measure is exact) the ratio is computed from; the ratio is ours / peer in
# full precision, except where said.
BENCHMARKS = {
    "bench_ops.py": ((), lambda j: j["ours_ops"], lambda j: j["peer_ops"]),
    "bench_cosim.py": (("--reps", 1), lambda j: j["medians_s"]["total"],
                       lambda j: j["medians_s"]["peer"]),
    "bench_plant.py": (("--reps", 1), lambda j: j["ours_us_per_ms"]["model"],
                       lambda j: j["peer_us_per_ms"]["model"]),
    "bench_ik.py": (("--quick",), lambda j: j["ours_us_median"], lambda j: j["peer_us_median"]),
    "bench_sweep.py": (("--samples", 2, "--workers", 2), lambda j: j["cluster"]["total_s"],
                       lambda j: j["serial"]["total_s"]),
    # the peer is a budget: one 1 kHz period's instructions at the assumed clock and IPC
    "bench_firmware.py": (("--cycles", 20, "--reps", 20), lambda j: j["m7_loop_instructions"],
                          lambda j: j["clock_hz"] * j["assumed_ipc"] * 1e-3),
}


def _tolerance(tool: str, peer: float) -> dict:
    if tool == "bench_firmware.py":   # the ratio rounded to 4 places, the count to 1
        return {"rel": 0, "abs": 5e-5 + 0.5 / peer}
    return {"rel": 1e-12, "abs": 0}


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """tool -> (its JSON, its stdout), each benchmark run once for the tests that read it."""
    done: dict[str, tuple[dict, str]] = {}

    def run(tool: str) -> tuple[dict, str]:
        if tool not in done:
            _skip_unless_runnable(tool)
            out = tmp_path_factory.mktemp(tool.removesuffix(".py")) / "bench.json"
            proc = run_tool(tool, *BENCHMARKS[tool][0], "--json", out)
            done[tool] = json.loads(out.read_text()), proc.stdout
        return done[tool]

    return run


def _skip_unless_runnable(tool: str) -> None:
    if tool == "bench_firmware.py":
        from fw_fixtures import skip_unless

        skip_unless("qemu")   # a MicroPython tree, make, gcc, arm-none-eabi-gcc, qemu
    elif tool == "bench_plant.py":
        pytest.importorskip("mujoco", reason="mujoco (the peer) is not installed")
    elif tool == "bench_ik.py":
        pytest.importorskip("pink", reason="pink (the peer) is not installed")
        pytest.importorskip("pinocchio", reason="pinocchio (the path oracle) is not installed")
    elif tool == "bench_sweep.py":
        pytest.importorskip("distributed", reason="dask[distributed] is not installed")


@pytest.mark.parametrize("tool", list(BENCHMARKS))
def test_benchmark_writes_its_ratio_against_a_named_peer(tool, bench_run):
    _, ours_of, peer_of = BENCHMARKS[tool]
    j, stdout = bench_run(tool)
    assert isinstance(j, dict)
    assert isinstance(j.get("peer"), str) and j["peer"].strip(), "the peer is not named"
    ours, peer = float(ours_of(j)), float(peer_of(j))
    for what, v in (("ours", ours), ("peer", peer)):
        assert math.isfinite(v) and v > 0, f"{what}: {v}"
    ratio = j["ratio"]
    assert isinstance(ratio, float) and math.isfinite(ratio) and ratio > 0
    assert ratio == pytest.approx(ours / peer, **_tolerance(tool, peer))
    assert "ratio" in stdout or "% of a 1 kHz period" in stdout   # the table's summary line


def test_bench_sweep_gives_the_same_table_on_the_cluster(bench_run):
    """The speed-up is only a speed-up if both sides computed the same table; its serial time
    is the build plus the samples."""
    j, _ = bench_run("bench_sweep.py")
    assert j["tables_identical"] is True and j["samples"] == 2
    s = j["serial"]
    assert s["total_s"] == pytest.approx(s["build_s"] + 2 * s["per_sample_s"], rel=1e-12)
    assert j["speedup"] == pytest.approx(1 / j["ratio"], rel=1e-12)


# -- the other tools --------------------------------------------------------------------------
def test_chatter_seeds_applies_the_seeds_rule(tmp_path):
    """Per setting, the mean and standard error of the paired (TvUDE − UDE)/UDE recomputed from
    the per-seed figures it writes, the claim's rule (host/study/seeds.py: mean + 2 s.e. < 0)
    and its exit status (1 where a setting fails the rule)."""
    out = tmp_path / "chatter.json"
    proc = run_tool("chatter_seeds.py", "--seeds", "1-3", "--rates", 1000, "--delays", 1,
                    "--json", out, ok=(0, 1))
    j = json.loads(out.read_text())
    assert list(j) == ["1000Hz-delay1"]
    r = j["1000Hz-delay1"]
    a, b = np.array(r["tvude"]), np.array(r["ude"])
    assert r["seeds"] == [1, 2, 3] and a.shape == b.shape == (3,) and (a > 0).all()
    d = (a - b) / b
    assert r["mean"] == pytest.approx(d.mean(), rel=1e-12)
    assert r["standard_error"] == pytest.approx(d.std(ddof=1) / np.sqrt(3), rel=1e-12)
    assert r["wins"] == int((a < b).sum())
    assert r["holds"] == (d.mean() + 2 * d.std(ddof=1) / np.sqrt(3) < 0)
    assert proc.returncode == (0 if r["holds"] else 1)


@pytest.fixture(scope="module")
def count_plant(tmp_path_factory) -> dict:
    needs("valgrind", "callgrind_annotate")
    out = tmp_path_factory.mktemp("count_plant") / "count.json"
    run_tool("count_plant.py", "--json", out)
    return json.loads(out.read_text())


def test_count_plant_splits_the_plant_step(count_plant):
    """The free run replayed is the bench's (5 s at 1 kHz), and every part it reports is
    counted inside fmi2DoStep (inclusive counts: none exceeds the step's)."""
    j = count_plant
    assert j["steps"] == 5000
    per = j["instructions_per_step"]
    step = per["fmi2DoStep"]
    assert step > 1000
    for name, value in per.items():
        assert 0 <= value <= step, name
    assert per["plant_gen_mass"] > 0 and per["sense"] > 0
    assert per["terms (angles, mass, bias, terms)"] == pytest.approx(
        sum(per[k] for k in ("plant_gen_angles", "plant_gen_mass", "plant_gen_bias",
                             "plant_gen_terms")))


def test_count_cosim_adds_up_and_agrees_with_count_plant(count_plant, tmp_path):
    """The bench run counted in one process (count_cosim.py, its own reader of callgrind's
    dumps) against its parts and against count_plant.py (the same free run's torques replayed
    through the FMU's binary from C, read by callgrind_annotate): the whole is the sum of the
    parts, each part's C lies inside it, and both tools count the same fmi2DoStep per step to
    1 % (0.3 % apart when measured: the replay starts the FMU its own way)."""
    needs("valgrind", "callgrind_annotate")
    out = tmp_path / "count.json"
    run_tool("count_cosim.py", "--reps", 1, "--json", out)
    m = json.loads(out.read_text())["instructions"]
    parts = ("plan", "instantiate", "loop", "free")
    assert m["whole"] == sum(m[p] for p in parts)
    assert m["shared plan"] == m["whole"] - m["plan"]
    assert 0 < m["loop: fmi2DoStep"] <= m["loop: the plant FMU (its fmi2 calls)"]
    assert 0 < m["loop: the plant FMU (its fmi2 calls)"] + m["loop: the core (tvude_step)"] \
        <= m["loop"]
    assert 0 < m["plan: ik_step_kin"] + m["plan: ik_step_rate_aux"] \
        <= m["plan: the IK's C (libik.so)"] <= m["plan"]
    per_step = m["loop: fmi2DoStep"] / 5000
    assert per_step == pytest.approx(count_plant["instructions_per_step"]["fmi2DoStep"], rel=0.01)


def test_m7_count_orders_the_controllers_by_their_work(tmp_path):
    """Exact Cortex-M7 counts of one API step: PD+FF's law, UDE adds the estimator, TvUDE the
    adaptive gain on top, so each costs more than the one before; the core keeps no static
    state (no .data, no .bss)."""
    from m7 import harness

    if harness.available():
        pytest.skip(harness.available())
    out = tmp_path / "m7.json"
    proc = run_tool("m7_count.py", "--json", out)
    j = json.loads(out.read_text())
    c = j["instructions_per_step"]
    assert set(c) == {"pd", "ude", "tvude"}
    assert 0 < c["pd"] < c["ude"] < c["tvude"]
    assert j["sections"]["data"] == 0 and j["sections"]["bss"] == 0
    assert j["sections"]["text"] > 0
    for name, count in c.items():
        assert f"{name:<10}{count:>22}" in proc.stdout


def test_plan_bits_finds_a_changed_plan_and_only_it(tmp_path):
    """Two runs plan bit for bit alike (nothing but the altered digest is reported), and an
    altered digest is reported by its name with exit status 1."""
    before = tmp_path / "before.json"
    proc = run_tool("plan_bits.py", "--write", before)
    digests = json.loads(before.read_text())
    assert len(digests) > 500 and f"{len(digests)} digests written" in proc.stdout
    key = "default/free line/CartesianIK/q_des"
    assert key in digests
    digests[key] = "0" * 64
    before.write_text(json.dumps(digests))
    proc = run_tool("plan_bits.py", "--compare", before, ok=(1,))
    assert proc.stdout.splitlines()[:-1] == [f"differs: {key}"]
    assert proc.stdout.splitlines()[-1].endswith(": 1 differ")


def test_study_quick_writes_every_section(tmp_path):
    """`--quick` (1 kHz, one step of delay, 3 seeds): the document and both figures; its
    variants' first row (the derived gains, 1 kHz with a step of delay, built again from a
    copy of the arm's files) repeats section 2's runs at that setting, figure for figure."""
    run_tool("study.py", "--quick", "--out", tmp_path)
    for png in ("study_stability.png", "study_transient.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "study.md").read_text()
    for head in ("## 1.", "## 2.", "## 3.", "### Chatter over", "## 4."):
        assert head in md
    rows = [line.split(" | ") for line in md.splitlines() if line.startswith("| ")]
    matrix = next(r for r in rows if r[:2] == ["| 1000", "1"] and len(r) == 13)
    derived = next(r for r in rows if r[0].startswith("| derived"))
    # matrix: free PD UDE TvUDE, payload PD UDE TvUDE, release peak UDE TvUDE, ...
    # variants: free UDE TvUDE, payload UDE TvUDE, release peak UDE TvUDE
    assert [c.rstrip(" |") for c in derived[1:7]] == [matrix[i] for i in (3, 4, 6, 7, 8, 9)]
