"""tools/count_cosim.py's reading of callgrind's dumps, on a small real program whose cost is
known: a library function looping n times, called from a program, against
callgrind_annotate's inclusive count (an independent reading of the same file) and against
the loop's own scaling."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "tools"))
from count_cosim import read_dump  # noqa: E402

LIB = """
double work(int n) {
    volatile double s = 0;
    int i;
    for (i = 0; i < n; i++) s += i * 0.5;
    return s;
}
"""
MAIN = """
#include <stdlib.h>
double work(int n);
int main(int argc, char **argv) { return work(atoi(argv[1])) < 0; }
"""


def _annotated(dump: Path, name: str) -> int:
    out = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(dump)],
                         capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        if line.rstrip().endswith(f":{name} [{dump.parent / 'libwork.so'}]"):
            return int(line.split()[0].replace(",", ""))
    raise AssertionError(f"{name} not in callgrind_annotate's report")


@pytest.mark.skipif(not shutil.which("valgrind"), reason="valgrind is not installed")
def test_read_dump_counts_a_library_as_callgrind_annotate_does(tmp_path):
    (tmp_path / "work.c").write_text(LIB)
    (tmp_path / "main.c").write_text(MAIN)
    subprocess.run(["gcc", "-O1", "-shared", "-fPIC", "-o", str(tmp_path / "libwork.so"),
                    str(tmp_path / "work.c")], check=True)
    subprocess.run(["gcc", "-O1", "-o", str(tmp_path / "main"), str(tmp_path / "main.c"),
                    f"-L{tmp_path}", "-lwork", f"-Wl,-rpath,{tmp_path}"], check=True)
    counts = {}
    for n in (1000, 3000):
        dump = tmp_path / f"cg.{n}"
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={dump}",
                        str(tmp_path / "main"), str(n)], check=True, capture_output=True)
        total, inc, into = read_dump(dump)
        assert inc["work"] == _annotated(dump, "work")
        assert inc["work"] <= into["libwork.so"] < total  # and the library's loading (_init)
        counts[n] = (inc["work"], into["libwork.so"])
    (w1, i1), (w3, i3) = counts[1000], counts[3000]
    assert i3 - i1 == w3 - w1  # the calls into the library: work's, and a constant rest
    per_iteration = (w3 - w1) / 2000
    assert per_iteration == int(per_iteration) and 3 <= per_iteration <= 20  # the loop's body
