"""`tvude sweep`: the same seed gives the same table in this process, on a LocalCluster and on
a separately started `dask scheduler` + `dask worker` on loopback; another seed gives another
table; a sample whose gains break the stability bound is refused, not run."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("distributed", reason="dask[distributed] is not installed")

from tvude.codegen.gains import Workspace, check_gains, workspace_poses  # noqa: E402
from tvude.host.study.sweep import (  # noqa: E402
    FACTORS,
    Study,
    design,
    evaluate,
    rate_bench,
    run_sweep,
    to_table,
)

N, PLANTS = 4, 2
STUDY = Study("transient")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def serial_table():
    samples = design(STUDY, N, seed=7, plants=PLANTS)
    return to_table(run_sweep(STUDY, samples, serial=True).rows)


@pytest.fixture(scope="module")
def dask_cli_cluster():
    """`dask scheduler` and one `dask worker` on loopback ports; stopped afterwards."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                               "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
             "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from dask.distributed import Client

        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout="5s") as c:
                    c.wait_for_workers(1, timeout=60)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_same_seed_same_table_in_process_local_cluster_and_cli_cluster(serial_table,
                                                                       dask_cli_cluster):
    samples = design(STUDY, N, seed=7, plants=PLANTS)
    local = run_sweep(STUDY, samples, workers=2, chunk=1)
    remote = run_sweep(STUDY, samples, scheduler=dask_cli_cluster, chunk=1)
    assert local.workers == 2 and remote.workers == 1
    assert remote.where == dask_cli_cluster
    assert to_table(local.rows).equals(serial_table)
    assert to_table(remote.rows).equals(serial_table)
    rows = serial_table.to_pylist()
    assert [r["sample"] for r in rows] == sorted(r["sample"] for r in rows)
    assert len(rows) == N * 3
    ran = [r for r in rows if r["outcome"] != "refused"]
    assert ran and all(math.isfinite(r["peak_e"]) and r["peak_e"] > 0 for r in ran)


def test_another_seed_another_table(serial_table):
    other = design(STUDY, N, seed=8, plants=PLANTS)
    table = to_table(run_sweep(STUDY, other, serial=True).rows)
    assert not table.equals(serial_table)
    a, b = serial_table.column("peak_e").to_pylist(), table.column("peak_e").to_pylist()
    assert any(x is not None and y is not None and x != y for x, y in zip(a, b, strict=True))


def test_design_crossed_and_reproducible():
    samples = design(STUDY, 6, seed=3, plants=3)
    assert samples == design(STUDY, 6, seed=3, plants=3)
    assert [s["gain_set"] for s in samples] == [0, 0, 0, 1, 1, 1]
    assert [s["plant"] for s in samples] == [0, 1, 2, 0, 1, 2]
    nominal = {f.name: f.nominal for f in FACTORS}
    assert {k: samples[0][k] for k in nominal} == nominal  # gain set 0 × plant 0
    assert samples[3]["mass"] == samples[0]["mass"]      # plant 0 again: the same plant
    assert samples[3]["kappa_max"] != samples[0]["kappa_max"]
    assert len({s["seed"] for s in samples}) == 6
    grid = design(STUDY, 0, seed=0, kind="grid", vary=["kappa_max", "payload"], levels=3)
    assert len(grid) == 9 and len({(g["kappa_max"], g["payload"]) for g in grid}) == 9
    assert all(g["mass"] == 1.0 for g in grid)


def test_unsafe_gains_refused_not_run():
    """κ_max three times the derived one (which sits on the bound): UDE and TvUDE refused with
    the bound's line, and the bound's own check agrees; PD, whose K_d is unchanged, runs."""
    sample = {**design(STUDY, 1, seed=0)[0], "kappa_max": 3.0, "kappa_min": 1.0}
    rows = {r["controller"]: r for r in evaluate(STUDY, sample)}
    for c in ("ude", "tvude"):
        assert rows[c]["outcome"] == "refused"
        assert rows[c]["reason"].startswith("unsafe gain kappa_max")
        assert rows[c]["peak_e"] is None
    assert rows["pd"]["outcome"] != "refused" and math.isfinite(rows["pd"]["peak_e"])
    bench, _, stab, _ = rate_bench(STUDY, sample["rate"])
    p = bench.params.copy()
    p["kappa_max"] = 3.0 * p["kappa_max"]
    robot = bench.robot
    report = check_gains(robot, p, stab, Workspace(robot, workspace_poses(robot),
                                                   stab.payloads))
    kmax = next(c for c in report.checks if c.gain == "kappa_max")
    assert kmax.gamma > kmax.limit


def test_kappa_min_above_kappa_max_refuses_tvude_only():
    sample = {**design(STUDY, 1, seed=0)[0], "kappa_max": 0.5, "kappa_min": 2.0}
    rows = {r["controller"]: r for r in evaluate(STUDY, sample)}
    assert rows["tvude"]["outcome"] == "refused" and "below kappa" in rows["tvude"]["reason"]
    assert rows["ude"]["outcome"] != "refused" and rows["pd"]["outcome"] != "refused"


def test_cli_writes_table_figures_report(tmp_path):
    out = tmp_path / "sw"
    r = subprocess.run([sys.executable, "-m", "tvude.host.cli", "sweep", "transient",
                        "--samples", "2", "--plants", "1", "--serial", "--controller", "tvude",
                        "--out", str(out), "--json", str(tmp_path / "s.json")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    import pyarrow.parquet as pq

    table = pq.read_table(out / "sweep.parquet")
    assert table.num_rows == 2 and set(table.column("controller").to_pylist()) == {"tvude"}
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["samples"] == 2 and "tvude" in doc["outcomes"]
    for name in ("distributions.png", "sensitivity.png", "report.md"):
        assert (out / name).stat().st_size > 0
    assert "## Recommended gains" in (out / "report.md").read_text()


@pytest.mark.parametrize("argv, message", [
    (["--vary", "mass,nope"], "unknown factor 'nope'"),
    (["--controller", "lqr"], "unknown controller 'lqr'"),
    (["--samples", "0"], "--samples 0"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: cannot connect"),
])
def test_cli_bad_input_one_line(tmp_path, argv, message):
    r = subprocess.run([sys.executable, "-m", "tvude.host.cli", "sweep", "transient",
                        "--out", str(tmp_path / "o"), *argv],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("tvude: error:")]
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr
