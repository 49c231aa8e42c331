"""Loop timing statistics, in integer microseconds (no float is made in the loop).

period: mean tick-to-tick interval over the last full window of WINDOW cycles (the running
mean until the first window ends); jitter: the largest |period - nominal| seen since start;
max_exec: the longest cycle (from tick() to done(): the tick to the commands sent, the
telemetry and the statistics; its clock, ticks_us, read by Stats itself) since start;
overruns: ticks missed. Stats is the firmware's C module's tvude.Stats: the arithmetic without
bytecode (two calls a cycle). Its Python twin, the tests' oracle, is tests/fw_stats_twin.py
(PyStats; compared by tests/test_firmware_frames.py).
"""

from micropython import const
from tvude import Stats as _CStats

WINDOW = const(256)


def Stats(period_us):
    return _CStats(period_us, WINDOW)
