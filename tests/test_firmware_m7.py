"""The firmware on the emulated Cortex-M7 (MicroPython's qemu port, board MPS2_AN500, the
C module and the application frozen in), and the flashable Teensy 4.1 image."""

from __future__ import annotations

import struct
import subprocess

import pytest
from fw_fixtures import firmware, skip_unless
from fw_names import State
from fw_qemu import run_on_m7, sim_script

N = 6
Q = [0.1, 0.3, -0.2, 0.4, 0.0, 0.5]
Q_DES = [0.12, 0.28, -0.2, 0.41, 0.02, 0.5]
CYCLES = 200


def _fields(out: str) -> dict[str, str]:
    line = next(x for x in out.splitlines() if x.startswith("tvude-fw:"))
    return dict(kv.split("=", 1) for kv in line.split()[1:])


@pytest.fixture(scope="module")
def m7_elf():
    skip_unless("qemu")
    return firmware("qemu") / "firmware.elf"


def test_the_control_cycle_runs_on_the_emulated_cortex_m7(m7_elf):
    """200 cycles (IDLE, ARM at cycle 2, TRACKING) with the heap locked, on the M7; the
    same cycles under the unix interpreter give the same torques, bit for bit."""
    script = sim_script(N, CYCLES, Q, Q_DES)
    out = run_on_m7(m7_elf, script)
    states = bytes.fromhex(next(x for x in out.splitlines() if x.startswith("STATES")).split()[1])
    assert list(states) == [State.IDLE] * 2 + [State.TRACKING] * (CYCLES - 2)
    s = _fields(out)
    assert s["native"] == "1" and s["heap_locked"] == "1" and s["allocated"] == "0"
    assert int(s["reason"], 16) == 0 and s["cycles"] == str(CYCLES)
    assert f"SENT {CYCLES * N + N}" in out    # a command per joint per cycle + the enables
    tau_m7 = next(x for x in out.splitlines() if x.startswith("TAU"))   # the doubles, hex
    tau = struct.unpack(f"<{N}d", bytes.fromhex(tau_m7.split()[1]))
    assert max(map(abs, tau)) > 0.5
    skip_unless("unix")
    host = subprocess.run([str(firmware("unix") / "micropython"), "-c", script],
                          capture_output=True, text=True, timeout=60)
    assert host.returncode == 0, host.stdout + host.stderr
    assert next(x for x in host.stdout.splitlines() if x.startswith("TAU")) == tau_m7


def test_the_teensy41_image_builds():
    """The flashable image: an Intel HEX for teensy_loader_cli and its ELF, for the i.MX RT1062
    (its flash starts at 0x60000000)."""
    skip_unless("teensy41")
    out = firmware("teensy41")
    hexfile = (out / "firmware.hex").read_text().splitlines()
    assert hexfile[0].startswith(":") and hexfile[-1] == ":00000001FF"
    assert any(line[7:9] == "04" and line[9:13] == "6000" for line in hexfile)
    elf = (out / "firmware.elf").read_bytes()
    assert elf[:4] == b"\x7fELF" and elf[18] == 40      # e_machine EM_ARM
    assert b"tvude_bus" in elf and b"hw_teensy" in elf   # the application is frozen in
