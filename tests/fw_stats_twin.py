"""tvude.Stats (firmware/usermod/modtvude.c; what it measures: firmware/app/fw_stats.py) in
Python: the tests' oracle of it (tests/test_firmware_frames.py compares the two in the unix
firmware), and its stand-in under the plain MicroPython interpreter, where the tests put this
file in place of the application's fw_stats.py (fw_fixtures.plain_app): `Stats` is PyStats
here. The firmware never imports it: every image has the C module.
"""

from time import ticks_diff, ticks_us

from micropython import const

WINDOW = const(256)   # as fw_stats.WINDOW, the window the firmware gives tvude.Stats


class PyStats:
    """PyStats(period_us, window): as tvude.Stats(period_us, window)."""

    def __init__(self, period_us, window=WINDOW):
        self.nominal = period_us
        self.window = window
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
            if self.count >= self.window:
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


def Stats(period_us):
    """As the application's fw_stats.Stats (the C module's, with WINDOW)."""
    return PyStats(period_us, WINDOW)
