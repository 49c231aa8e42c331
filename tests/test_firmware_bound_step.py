"""The core's step bound to the loop's buffers once (`tvude.Controller.bind`, firmware/usermod
tvude_controller.c; the loop's TRACKING and HOLD steps, fw_app): calling the bound Step is
`Controller.step` on those six buffers, read in place at each call. Oracle: a second
Controller stepped the unbound way on the same inputs, in the unix firmware's interpreter."""

from __future__ import annotations

import subprocess

from fw_fixtures import firmware, skip_unless

SCRIPT = """
import tvude, micropython
from array import array
N = tvude.N
def buf(): return array('d', [0.0] * N)
bound, plain = tvude.Controller(), tvude.Controller()
q, qd, qdes, qddes, qdddes, tau = buf(), buf(), buf(), buf(), buf(), buf()
tau_ref = buf()
step = bound.bind(q, qd, qdes, qddes, qdddes, tau)
same = 0
for mode in (tvude.MODE_TVUDE, tvude.MODE_PD):
    bound.set_mode(mode); plain.set_mode(mode)
    for k in range(60):
        for j in range(N):     # every input moves, written into the bound buffers in place
            q[j] = 0.01 * k * (j + 1) - 0.2; qd[j] = 0.03 - 0.001 * k * j
            qdes[j] = 0.2 - 0.002 * k * j; qddes[j] = 0.05 * j - 0.001 * k
            qdddes[j] = 0.1 - 0.01 * j + 0.002 * k
        micropython.heap_lock()
        s = step()
        micropython.heap_unlock()
        r = plain.step(q, qd, qdes, qddes, qdddes, tau_ref)
        same += s == r and bytes(tau) == bytes(tau_ref)
print('SAME', same, 'OF', 120, 'TAU0', tau[0])
try:
    step(q)
except TypeError:
    print('ARGS refused')
try:
    bound.bind(q, qd, qdes, qddes, qdddes, array('d', [0.0] * (N + 1)))
except ValueError:
    print('SHORT refused')
try:
    bound.bind(q, qd, array('f', [0.0] * N), qddes, qdddes, tau)
except ValueError:
    print('TYPE refused')
"""


def test_the_bound_step_gives_the_unbound_steps_torques_bit_for_bit(tmp_path):
    skip_unless("unix")
    script = tmp_path / "bound.py"
    script.write_text(SCRIPT)
    out = subprocess.run([str(firmware("unix") / "micropython"), str(script)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    same = lines["SAME"].split()
    assert same[0] == same[2] == "120", out.stdout
    assert float(lines["SAME"].split("TAU0")[1]) != 0.0   # the torques were written
    assert lines["ARGS"] == "refused" and lines["SHORT"] == "refused", out.stdout
    assert lines["TYPE"] == "refused", out.stdout
