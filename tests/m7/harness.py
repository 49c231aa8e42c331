"""Cortex-M7 harness: build a bare-metal program around a generated core, run it under QEMU.

QEMU's mps2-an500 is a Cortex-M7 board (double-precision FPU); semihosting carries printf
and main's exit code back. Instructions are counted exactly by single-stepping with the
execution log (`-singlestep -d exec,nochain`): one log line per executed instruction, counted
between the first entry to `m7_mark_begin` and the first entry to `m7_mark_end`.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from tvude.codegen.toolchain import C_FLAGS, CORE_SOURCES, M7_FLAGS, compile_m7, find_compiler

HERE = Path(__file__).parent
CFLAGS = M7_FLAGS
MARKERS_C = """
#include "m7_markers.h"
void m7_mark_begin(void) { __asm volatile("" ::: "memory"); }
void m7_mark_end(void) { __asm volatile("" ::: "memory"); }
"""
MARKERS_H = """#ifndef M7_MARKERS_H
#define M7_MARKERS_H
void m7_mark_begin(void) __attribute__((noinline));
void m7_mark_end(void) __attribute__((noinline));
#endif
"""
_TRACE = re.compile(r"^Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/")


def available() -> str | None:
    """None if the toolchain and QEMU are there, else what is missing."""
    missing = [t for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm",
                           "qemu-system-arm") if shutil.which(t) is None]
    return ", ".join(missing) + " not installed" if missing else None


@dataclass
class Run:
    stdout: str
    returncode: int
    instructions: int | None = None


def _sources(core_dir: Path, main_c: str, out_dir: Path,
             extra_sources: tuple[Path, ...]) -> list[str]:
    """Write the program and the markers; the C files to build, core included."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "main.c").write_text(main_c)
    (out_dir / "m7_markers.c").write_text(MARKERS_C)
    (out_dir / "m7_markers.h").write_text(MARKERS_H)
    return [str(out_dir / "m7_markers.c"), str(out_dir / "main.c"),
            *(str(core_dir / s) for s in CORE_SOURCES), *map(str, extra_sources)]


def build(core_dir: Path, main_c: str, out_dir: Path, defines: tuple[str, ...] = (),
          extra_sources: tuple[Path, ...] = ()) -> Path:
    sources = _sources(core_dir, main_c, out_dir, extra_sources)
    elf = out_dir / "test.elf"
    # the start-up's vector table casts the stack address to a handler: not ISO C, so it is
    # the one file built without -pedantic
    startup = out_dir / "startup.o"
    proc = subprocess.run(["arm-none-eabi-gcc", *[f for f in CFLAGS if f != "-pedantic"], "-c",
                           str(HERE / "startup.c"), "-o", str(startup)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"arm-none-eabi-gcc failed on startup.c:\n{proc.stderr}")
    cmd = ["arm-none-eabi-gcc", *CFLAGS, *defines, "--specs=rdimon.specs",
           "-T", str(HERE / "mps2_an500.ld"), "-I", str(core_dir), "-I", str(out_dir),
           str(startup), *sources, "-lm", "-o", str(elf)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"arm-none-eabi-gcc failed:\n{proc.stderr}")
    return elf


def build_host(core_dir: Path, main_c: str, out_dir: Path, defines: tuple[str, ...] = (),
               extra_sources: tuple[Path, ...] = ()) -> Path:
    """The same program for the host (gcc), for bit-for-bit comparison."""
    sources = _sources(core_dir, main_c, out_dir, extra_sources)
    exe = out_dir / "test_host"
    cmd = [find_compiler("the host twin of the M7 program"), *C_FLAGS, *defines, "-I",
           str(core_dir), "-I", str(out_dir), *sources, "-lm", "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"gcc failed:\n{proc.stderr}")
    return exe


def symbol(elf: Path, name: str) -> int:
    out = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] == name:
            return int(parts[0], 16) & ~1
    raise KeyError(name)


def run(elf: Path, count: bool = False, timeout: float = 120.0) -> Run:
    cmd = ["qemu-system-arm", "-M", "mps2-an500", "-nographic", "-monitor", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "exec.log"
        if count:
            cmd += ["-singlestep", "-d", "exec,nochain", "-D", str(log)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        result = Run(proc.stdout, proc.returncode)
        if count:
            result.instructions = _count(log, symbol(elf, "m7_mark_begin"),
                                         symbol(elf, "m7_mark_end"))
    return result


def _count(log: Path, begin: int, end: int) -> int:
    counting, n = False, 0
    with log.open() as fh:
        for line in fh:
            m = _TRACE.match(line)
            if not m:
                continue
            pc = int(m.group(1), 16)
            if not counting:
                counting = pc == begin
                continue
            if pc == end:
                return n - 1  # the marker's own return (bx lr) is not the step's
            n += 1
    raise RuntimeError("markers not found in the execution log")


def sizes(elf: Path) -> dict[str, int]:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True,
                         text=True, check=True).stdout
    result = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            result[parts[0]] = int(parts[1])
    return result


def object_sizes(core_dir: Path) -> dict[str, int]:
    """.text/.data/.bss of the core alone (tvude_gen.c + tvude.c) for the Cortex-M7."""
    with tempfile.TemporaryDirectory() as tmp:
        objs = compile_m7(core_dir, Path(tmp))
        out = subprocess.run(["arm-none-eabi-size", "-t", *map(str, objs)], capture_output=True,
                             text=True, check=True).stdout
    total = out.strip().splitlines()[-1].split()
    return {"text": int(total[0]), "data": int(total[1]), "bss": int(total[2])}


def _c_array(name: str, rows: list[list[float]]) -> str:
    body = ",\n".join("  {" + ", ".join(float(v).hex() for v in row) + "}" for row in rows)
    return f"static const tvude_real {name}[{len(rows)}][{len(rows[0])}] = {{\n{body}\n}};\n"


def equivalence_program(cases: list[tuple], names: tuple[str, ...]) -> str:
    """A program that runs `tvude_gen_<name>` on each case (q, qd, q_des, qd_des, qdd_des, x,
    p, d) and prints every output as the bits of its double, one line per case."""
    cols = list(zip(*cases, strict=True))
    arrays = "".join(_c_array(f"IN{i}", [list(v) for v in col]) for i, col in enumerate(cols))
    calls = "\n".join(
        f"    if (k % {len(names)} == {j}) tvude_gen_{name}(IN0[k], IN1[k], IN2[k], IN3[k], "
        "IN4[k], IN5[k], IN6[k], IN7[k], tau, xn, dg);" for j, name in enumerate(names))
    return f"""#include <stdio.h>
#include <stdint.h>
#include <string.h>
#include "tvude.h"
{arrays}
static void put(const tvude_real *v, int n) {{
    int i;
    for (i = 0; i < n; ++i) {{
        double d = (double)v[i];
        uint64_t u;
        memcpy(&u, &d, sizeof u);
        printf("%016llx", (unsigned long long)u);
    }}
    printf(" ");
}}

int main(void) {{
    static tvude_real tau[TVUDE_N], xn[TVUDE_NX], dg[TVUDE_NDIAG];
    int k;
    for (k = 0; k < {len(cases)}; ++k) {{
{calls}
        put(tau, TVUDE_N); put(xn, TVUDE_NX); put(dg, TVUDE_NDIAG);
        printf("\\n");
    }}
    return 0;
}}
"""


def count_program(mode: int, warmup: int = 20) -> str:
    """A program that runs the full API step (guards included) `warmup` times on a moving
    setpoint, then once between the markers."""
    return f"""#include <math.h>
#include "tvude.h"
#include "m7_markers.h"

static tvude_ctx ctl;
static tvude_real q[TVUDE_N], qd[TVUDE_N], qr[TVUDE_N], qdr[TVUDE_N], qddr[TVUDE_N];
static tvude_real tau[TVUDE_N];

static void setpoint(int k) {{
    int i;
    for (i = 0; i < TVUDE_N; ++i) {{
        qr[i] = (tvude_real)(0.3 * sin(0.01 * k + i));
        qdr[i] = (tvude_real)(0.003 * cos(0.01 * k + i));
        qddr[i] = 0;
        q[i] = qr[i] + (tvude_real)0.01;
        qd[i] = qdr[i];
    }}
}}

int main(void) {{
    int k;
    tvude_init(&ctl);
    tvude_set_mode(&ctl, {mode});
    for (k = 0; k < {warmup}; ++k) {{
        setpoint(k);
        tvude_step(&ctl, q, qd, qr, qdr, qddr, tau);
    }}
    setpoint({warmup});
    m7_mark_begin();
    tvude_step(&ctl, q, qd, qr, qdr, qddr, tau);
    m7_mark_end();
    return (int)(ctl.status & 0xff);
}}
"""
