"""Numerics of the plant FMU's model file (fmu/templates/plant_model.c), compiled from the
FMU's own sources: the sensor noise (splitmix64 and a 256-layer ziggurat: its constants, its
distribution, a deterministic function of the seed alone) and the RK4 stages' joint angles
(by the angle sum from the step's start)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import brentq
from scipy.special import erfc
from tvude.fmu.package import TEMPLATES, build_fmu
from tvude.host.sim.plant_fmu import PlantFMU

# friction off, no encoder grid, no velocity noise: q_meas = q + noise_q · n exactly (q is
# ~1 rad, the noise 1 rad: the sum rounds at 1e-16)
LOUD = {"friction": False, "encoder_resolution": 0.0, "noise_q": 1.0, "noise_qd": 0.0}


def _constant(name: str) -> float:
    text = (TEMPLATES / "plant_model.c").read_text()
    return float(re.search(rf"#define {name} (\S+)", text).group(1))


def _density(x):
    return np.exp(-0.5 * x * x)


def _top_layer_mismatch(r: float, layers: int = 256) -> float:
    """Build the layers of equal area from a tail starting at r: 0 when the top one closes."""
    v = r * _density(r) + np.sqrt(np.pi / 2) * erfc(r / np.sqrt(2))
    x = r
    for _ in range(2, layers):
        y = v / x + _density(x)
        if y >= 1:
            return 1.0
        x = np.sqrt(-2 * np.log(y))
    return v / x + _density(x) - 1


def test_the_ziggurat_constants_close_the_top_layer():
    r = brentq(_top_layer_mismatch, 3.0, 4.0, xtol=1e-15)
    v = r * _density(r) + np.sqrt(np.pi / 2) * erfc(r / np.sqrt(2))
    assert _constant("ZIG_C") == 256
    assert abs(_constant("ZIG_R") - r) < 1e-14 * r
    assert abs(_constant("ZIG_V") - v) < 1e-14 * v


@pytest.fixture(scope="module")
def fmu(tmp_path_factory, default_arm) -> Path:
    return build_fmu(default_arm, tmp_path_factory.mktemp("noise") / "plant.fmu")


def _noise(fmu: Path, seed: int, steps: int) -> np.ndarray:
    out = np.empty((steps, 6))
    with PlantFMU(fmu, dict(LOUD, seed=seed)) as p:
        for k in range(steps):
            p.step()
            out[k] = p.get("q_meas") - p.get("q")
    return out


DRAW = """
#include "plant_model.c"
#include <stdio.h>
#include <stdlib.h>
int main(int argc, char **argv) {  /* COUNT variates of seed 0's stream, as doubles */
    static double x[ZIG_C + 1], ratio[ZIG_C], out[4096];
    uint64_t s = 1u;
    long k, count = atol(argv[1]);
    (void)argc;
    ziggurat_tables(x, ratio);
    for (k = 0; k < count; ++k) {
        out[k % 4096] = gauss(&s, x, ratio);
        if (k % 4096 == 4095 || k == count - 1) fwrite(out, sizeof(double), k % 4096 + 1, stdout);
    }
    return 0;
}
"""


def _harness(fmu: Path, folder: Path, main: str) -> Path:
    """An executable of `main` with the model file included (its static functions in
    reach), built from the FMU's sources with the FMU's flags."""
    import subprocess
    import zipfile

    from tvude.codegen.toolchain import find_compiler
    from tvude.fmu.package import PLANT_FLAGS, fmi_headers

    with zipfile.ZipFile(fmu) as zf:
        for name in zf.namelist():
            if name.startswith("sources/"):
                (folder / Path(name).name).write_bytes(zf.read(name))
    (folder / "main.c").write_text(main)
    flags = [f for f in PLANT_FLAGS if f not in ("-shared", "-fPIC")]
    exe = folder / "main"
    subprocess.run([find_compiler("the test"), *flags, "-Wno-unused-function", "-I",
                    str(folder), "-I", str(fmi_headers()), "-o", str(exe),
                    str(folder / "main.c"), str(folder / "plant_gen.c"), "-lm"], check=True)
    return exe


@pytest.fixture(scope="module")
def variates(fmu, tmp_path_factory) -> np.ndarray:
    """Two million variates from the FMU's own model file."""
    import subprocess

    exe = _harness(fmu, tmp_path_factory.mktemp("draw"), DRAW)
    out = subprocess.run([str(exe), "2000000"], capture_output=True, check=True).stdout
    return np.frombuffer(out, dtype=float)


def test_the_variates_are_standard_normal(variates):
    n = variates
    assert n.size == 2_000_000 and np.all(np.isfinite(n))
    assert abs(n.mean()) < 4 / np.sqrt(n.size)
    assert abs(n.var() - 1) < 4 * np.sqrt(2 / n.size)
    assert stats.kstest(n, "norm").pvalue > 1e-3
    # equiprobable bins catch a wrong layer, wedge or tail that the KS statistic may not
    edges = stats.norm.ppf(np.linspace(0, 1, 1001))
    counts, _ = np.histogram(n, edges)
    assert stats.chisquare(counts).pvalue > 1e-3
    # the tail beyond the base layer (the ziggurat's separate branch): Poisson about its
    # mean, on either side, and its own shape
    r = _constant("ZIG_R")
    for side in (n[n > r], -n[n < -r]):
        expected = n.size * stats.norm.sf(r)
        assert stats.poisson.cdf(len(side), expected) > 1e-4
        assert stats.poisson.sf(len(side) - 1, expected) > 1e-4
        assert stats.kstest(side, lambda x: 1 - stats.norm.sf(x) / stats.norm.sf(r)).pvalue \
            > 1e-3
    # successive variates uncorrelated, also in their size
    assert abs(np.corrcoef(n[:-1], n[1:])[0, 1]) < 4 / np.sqrt(n.size)
    assert abs(np.corrcoef(np.abs(n[:-1]), np.abs(n[1:]))[0, 1]) < 4 / np.sqrt(n.size)


def test_the_fmu_adds_the_noise_it_draws(fmu, variates):
    """q_meas - q over a run is noise_q times standard normal variates."""
    n = _noise(fmu, seed=3, steps=2000).ravel()
    assert abs(n.mean()) < 4 / np.sqrt(n.size)
    assert abs(n.var() - 1) < 4 * np.sqrt(2 / n.size)
    assert stats.kstest(n, "norm").pvalue > 1e-3


def test_the_noise_depends_on_the_seed_only(fmu):
    a = _noise(fmu, seed=5, steps=200)
    # two instances stepped in turn share nothing: each gives the sequence it gives alone
    with PlantFMU(fmu, dict(LOUD, seed=5)) as p, PlantFMU(fmu, dict(LOUD, seed=6)) as other:
        b = np.empty_like(a)
        for k in range(len(a)):
            other.step()
            p.step()
            b[k] = p.get("q_meas") - p.get("q")
    assert np.array_equal(a, b)
    c = _noise(fmu, seed=6, steps=200)
    assert not np.any(a == c)


ANGLES = """
#include "plant_model.c"
#include <stdio.h>
int main(void) {  /* stdin: q0 q rows (N each); stdout: ok, c, s (N each) */
    double q0[N], q[N], c0[N], s0[N], c[N], s[N];
    int k;
    for (;;) {
        for (k = 0; k < N; ++k) if (scanf("%lf", &q0[k]) != 1) return 0;
        for (k = 0; k < N; ++k) if (scanf("%lf", &q[k]) != 1) return 0;
        for (k = 0; k < N; ++k) { c0[k] = cos(q0[k]); s0[k] = sin(q0[k]); }
        printf("%d", angles_near(q0, c0, s0, q, c, s));
        for (k = 0; k < N; ++k) printf(" %.17g", c[k]);
        for (k = 0; k < N; ++k) printf(" %.17g", s[k]);
        printf("\\n");
    }
}
"""


def test_stage_angles_by_the_angle_sum(fmu, tmp_path):
    """cos and sin of a stage's angles from the step start's: within 4e-16 of the C
    library's, for differences up to 1/32 rad; a larger one is refused (the generated
    angles are used then)."""
    import subprocess

    exe = _harness(fmu, tmp_path, ANGLES)
    rng = np.random.default_rng(11)
    q0 = rng.uniform(-7, 7, (2000, 6))
    d = rng.uniform(-1 / 32, 1 / 32, (2000, 6)) * rng.choice([1e-6, 1e-3, 1], (2000, 1))
    q = q0 + d
    q[-1, 3] = q0[-1, 3] + 0.04  # beyond the polynomials' range
    lines = "\n".join(" ".join(repr(float(v)) for v in np.concatenate([a, b]))
                      for a, b in zip(q0, q, strict=True))
    out = subprocess.run([str(exe)], input=lines + "\n", capture_output=True, text=True,
                         check=True).stdout.split("\n")
    rows = np.array([[float(v) for v in line.split()] for line in out if line])
    assert rows.shape == (2000, 13)
    assert np.all(rows[:-1, 0] == 1) and rows[-1, 0] == 0
    c, s = rows[:-1, 1:7], rows[:-1, 7:]
    assert np.abs(c - np.cos(q[:-1])).max() < 4e-16
    assert np.abs(s - np.sin(q[:-1])).max() < 4e-16
