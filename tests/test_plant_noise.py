"""The plant FMU's sensor noise (fmu/templates/plant_model.c: splitmix64 and a 256-layer
ziggurat): its constants, its distribution, and that it is a deterministic function of the
seed alone."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import brentq
from scipy.special import erfc
from tvude.fmu.package import TEMPLATES, build_fmu
from tvude.host.plant import PlantFMU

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


@pytest.fixture(scope="module")
def variates(fmu, tmp_path_factory) -> np.ndarray:
    """Two million variates from the FMU's own model file, compiled with its flags."""
    import subprocess
    import zipfile

    from tvude.codegen.toolchain import find_compiler
    from tvude.fmu.package import PLANT_FLAGS, fmi_headers

    tmp = tmp_path_factory.mktemp("draw")
    with zipfile.ZipFile(fmu) as zf:
        for name in zf.namelist():
            if name.startswith("sources/"):
                (tmp / Path(name).name).write_bytes(zf.read(name))
    (tmp / "draw.c").write_text(DRAW)
    flags = [f for f in PLANT_FLAGS if f not in ("-shared", "-fPIC")]
    exe = tmp / "draw"
    subprocess.run([find_compiler("the noise test"), *flags, "-Wno-unused-function", "-I",
                    str(tmp), "-I", str(fmi_headers()), "-o", str(exe), str(tmp / "draw.c"),
                    str(tmp / "plant_gen.c"), "-lm"], check=True)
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
