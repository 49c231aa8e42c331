"""Loop timing statistics, in integer microseconds (no float is made in the loop).

period: mean tick-to-tick interval over the last full window of WINDOW cycles (the running
mean until the first window ends); jitter: the largest |period - nominal| seen since start;
max_exec: the longest cycle (from tick() to done(): the tick to the commands sent, the
telemetry and the statistics; its clock, ticks_us, read by Stats itself) since start;
overruns: ticks missed. With the firmware's C module, Stats is its tvude.Stats: the same
arithmetic without bytecode (two calls a cycle); the class here defines it, and runs without
the module.
"""

from time import ticks_diff, ticks_us

from micropython import const

WINDOW = const(256)


class PyStats:
    def __init__(self, period_us):
        self.nominal = period_us
        self.last = 0
        self.started = False
        self.sum = 0
        self.count = 0
        self.mean = 0
        self.jitter = 0
        self.max_exec = 0
        self.overruns = 0
        self.begun = 0

    def tick(self, t_us, missed):
        """At the start of a cycle: its tick time and how many ticks were missed before it;
        the cycle's own time starts now."""
        self.begun = ticks_us()
        if self.started:
            dt = ticks_diff(t_us, self.last)
            self.sum += dt
            self.count += 1
            dev = dt - self.nominal * (1 + missed)
            if dev < 0:
                dev = -dev
            if dev > self.jitter:
                self.jitter = dev
            if self.count >= WINDOW:
                self.mean = self.sum // self.count
                self.sum = 0
                self.count = 0
            elif self.mean == 0:
                self.mean = self.sum // self.count
        self.started = True
        self.last = t_us
        self.overruns += missed

    def done(self, exec_us=None):
        """At the end of a cycle: how long it took since tick() (or `exec_us`, given)."""
        if exec_us is None:
            exec_us = ticks_diff(ticks_us(), self.begun)
        if exec_us > self.max_exec:
            self.max_exec = exec_us


try:
    from tvude import Stats as _CStats

    def Stats(period_us):
        return _CStats(period_us, WINDOW)
except ImportError:
    Stats = PyStats
