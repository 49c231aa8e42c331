"""host/run/runlog.py: the tlog (read back by pymavlink's own reader, with the arm's dialect), the
tidy Parquet table, the metrics in the experiments' schema."""

from __future__ import annotations

import importlib.util
import io
import shutil
from pathlib import Path

import numpy as np
import pytest

pymavlink = pytest.importorskip("pymavlink", reason="pymavlink not installed")
pq = pytest.importorskip("pyarrow.parquet", reason="pyarrow not installed")

from tvude.host.report.metrics import markdown_table  # noqa: E402
from tvude.host.run.runlog import Samples, Tlog, read_tlog, run_metrics, write_parquet  # noqa: E402
from tvude.host.wire.link import ArmState  # noqa: E402

DIALECT = Path(__file__).resolve().parents[1] / "codegen" / "dialect" / "tvude_arm.xml"


@pytest.fixture(scope="module")
def dialect(tmp_path_factory):
    """The arm's dialect, generated here by mavgen from the repository's XML (an independent
    build of what host/wire/link.py uses)."""
    from pymavlink.generator import mavgen, mavparse

    tmp = tmp_path_factory.mktemp("dialect")
    v20 = Path(pymavlink.__file__).parent / "dialects" / "v20"
    for name in ("common.xml", "standard.xml", "minimal.xml"):
        shutil.copy(v20 / name, tmp / name)
    shutil.copy(DIALECT, tmp / "tvude_arm.xml")
    out = tmp / "tvude_arm.py"
    opts = mavgen.Opts(str(out), mavparse.PROTOCOL_2_0, language="Python3")
    assert mavgen.mavgen(opts, [str(tmp / "tvude_arm.xml")])
    spec = importlib.util.spec_from_file_location("tvude_arm", out)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tlog_reads_back_with_pymavlink(tmp_path, dialect):
    buf = io.BytesIO()
    mav = dialect.MAVLink(buf, srcSystem=1, srcComponent=1)
    log = Tlog(tmp_path / "run.tlog")
    t0 = 1_800_000_000.0
    for k in range(5):
        for msg in (mav.heartbeat_encode(0, 0, 0, 3, 4),
                    mav.arm_joint_state_encode(k * 1000, k, 6, k, 10 - k, [0.1 * k] * 9,
                                               [0.0] * 9, [1.5] * 9)):
            raw = msg.pack(mav)
            log.frame(raw, t0 + k * 1e-3)
    log.close()
    data = (tmp_path / "run.tlog").read_bytes()
    assert int.from_bytes(data[:8], "big") == int(t0 * 1e6)   # big-endian µs, then the frame
    assert data[8] == 0xFD   # a MAVLink 2 frame
    msgs = read_tlog(tmp_path / "run.tlog", dialect)
    types = [m.get_type() for m in msgs]
    assert types.count("HEARTBEAT") == 5 and types.count("ARM_JOINT_STATE") == 5
    js = [m for m in msgs if m.get_type() == "ARM_JOINT_STATE"]
    assert [m.cycle for m in js] == [0, 1, 2, 3, 4]
    assert js[3].q[0] == pytest.approx(0.3, rel=1e-6) and js[3].queued == 7
    assert js[4]._timestamp == pytest.approx(t0 + 4e-3, abs=1e-6)


def _samples(K=1000, n=3):
    s = Samples(n)
    t = np.arange(K) * 1e-3
    for k in range(K):
        e = np.array([1e-3 * np.sin(2 * np.pi * t[k]), 2e-3, 0.0])
        s.add(ArmState(cycle=k, time=t[k], state=3, controller=0, reason=0, core_status=1,
                       setpoint_seq=k, queued=10, q=np.full(n, t[k]), qd=np.zeros(n),
                       tau=np.array([1.0, -2.0, 0.5]), e=e, d_hat=np.zeros(n),
                       kappa=np.full(n, 5.0 + k % 3), drive_faults=np.zeros(n)),
              np.full(n, t[k]) - e, np.zeros(n))
    return s


def test_parquet_is_tidy(tmp_path):
    s = _samples()
    write_parquet(s, ["a", "b", "c"], tmp_path / "s.parquet")
    table = pq.read_table(tmp_path / "s.parquet").to_pydict()
    assert len(table["cycle"]) == 3000
    assert table["joint"][:3] == ["a", "b", "c"] and table["cycle"][:3] == [0, 0, 0]
    rows_b = [i for i, j in enumerate(table["joint"]) if j == "b"]
    assert all(table["tau"][i] == -2.0 for i in rows_b)
    assert table["q"][3 * 500 + 1] == pytest.approx(0.5)
    assert set(table) >= {"time", "qd", "e", "d_hat", "kappa", "q_des", "qd_des", "state",
                          "reason"}


def test_metrics_in_the_experiments_schema():
    s = _samples()
    m = run_metrics(s, ["a", "b", "c"], "line", "tvude", {"robot": "x"})
    j = m["scenarios"]["line"]["tvude"]["joints"]
    assert j["a"]["rms_e"] == pytest.approx(1e-3 / np.sqrt(2), rel=1e-3)
    assert j["b"]["peak_e"] == pytest.approx(2e-3) and j["b"]["ss_e"] == pytest.approx(2e-3)
    assert j["b"]["tau_rms"] == pytest.approx(2.0) and j["c"]["tau_chatter"] == 0.0
    assert m["scenarios"]["line"]["tvude"]["kappa_peak"] == [7.0, 7.0, 7.0]
    assert j["a"]["d_err_rms"] is None and j["a"]["recovery_s"] is None
    text = markdown_table(m, ["a", "b"])   # the experiments' table reads it
    assert "| tvude | 0.707 | 1.000 |" in text
