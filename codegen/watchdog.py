"""The firmware's watchdog bounds, in cycles of the control rate, from the robot config's
``[watchdog]`` table (every key optional):

```toml
[watchdog]
setpoint = 0.005               # s without a new setpoint in ARMED/TRACKING: HOLD
setpoint_min_cycles = 3
feedback = 0.003               # s a drive's feedback may be missing in ARMED/TRACKING: HOLD
feedback_min_cycles = 2
feedback_lost = 0.05           # s a drive's feedback may be missing in HOLD: FAULT
feedback_lost_min_cycles = 10
host_lost = 1.5                # s without a host HEARTBEAT in ARMED/TRACKING: HOLD
host_lost_min_cycles = 10
```

Each bound is its time or its least number of cycles, whichever is longer:
``cycles = max(min_cycles, ceil(time × rate))``. A time alone rounds to nothing at a low rate
(3 ms is 0.75 of a 250 Hz cycle); cycles alone would make the bound shrink in time at a high
one. The least counts say why they are what they are: a frame one cycle late must not hold
(feedback ≥ 2), nor a setpoint two cycles late (setpoint ≥ 3, the host's link jitter).

The drives' command timeout (``[bus] command_timeout``, codegen/bus.py) is derived from the
feedback bound the same way, at least ``feedback + COMMAND_MARGIN_CYCLES`` cycles: a bus gap
the firmware's feedback watchdog holds on (feedback cycles) must be shorter than the drives'
timeout, so that there is a gap (feedback + 1 cycles) that HOLDs and recovers without the
drives latching TIMEOUT — with a cycle to spare on either side.

The values reach the firmware in the generated bus codec (tvude_bus.py: SETPOINT_CYCLES,
FEEDBACK_CYCLES, FEEDBACK_LOST_CYCLES, HOST_LOST_CYCLES, TIMEOUT_CYCLES) and the DBC
(TvudeFeedbackCycles, TvudeTimeoutCycles); the host (the drive emulator, the fault matrix)
reads them from the same `BusDefinition`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ModelError

# name: (seconds, least cycles, what it bounds)
BOUNDS: dict[str, tuple[float, int, str]] = {
    "setpoint": (0.005, 3, "no new setpoint in ARMED/TRACKING: HOLD"),
    "feedback": (0.003, 2, "a drive's feedback missing in ARMED/TRACKING: HOLD"),
    "feedback_lost": (0.05, 10, "a drive's feedback missing in HOLD: FAULT"),
    "host_lost": (1.5, 10, "no host HEARTBEAT in ARMED/TRACKING: HOLD"),
}
KEYS = tuple(k for name in BOUNDS for k in (name, f"{name}_min_cycles"))
COMMAND_MARGIN_CYCLES = 2   # the drives' command timeout ≥ the feedback bound + this
EPS = 1e-9                  # 3 ms × 1 kHz is 3.0000000000000004: not 4 cycles


def cycles(seconds: float, least: int, rate: float) -> int:
    """The bound in cycles at `rate`: `seconds` or `least` cycles, whichever is longer."""
    return max(int(least), math.ceil(seconds * rate - EPS))


@dataclass(frozen=True)
class Watchdog:
    """The bounds in cycles at `rate`."""

    rate: float
    setpoint: int
    feedback: int
    feedback_lost: int
    host_lost: int

    def command_timeout(self, seconds: float) -> int:
        """The drives' command timeout in cycles: `seconds`, or the feedback bound plus
        COMMAND_MARGIN_CYCLES, whichever is longer."""
        return cycles(seconds, self.feedback + COMMAND_MARGIN_CYCLES, self.rate)

    def constants(self) -> dict[str, int]:
        """The firmware's names for them (tvude_bus.py)."""
        return {f"{name.upper()}_CYCLES": getattr(self, name) for name in BOUNDS}


MAX_SECONDS = 3600.0        # a bound in cycles must stay a small int in the firmware


def _value(where: str, key: str, value, integer: bool):
    bad = isinstance(value, bool) or not isinstance(value, int if integer else int | float)
    if bad or not math.isfinite(value) or value <= 0 or value > (1_000_000 if integer
                                                                 else MAX_SECONDS):
        kind = "an integer in 1..1000000" if integer else \
            f"a positive number of seconds, at most {MAX_SECONDS:g}"
        raise ModelError(f"{where}: {key} = {value!r} must be {kind}")
    return value


def watchdog(config, rate: float) -> Watchdog:
    """The bounds of `config` (a RobotConfig: its ``[watchdog]`` table) at `rate` Hz, checked:
    errors are one line (ModelError)."""
    table, where = config.table("watchdog", KEYS)
    out = {}
    for name, (seconds, least, _) in BOUNDS.items():
        s = _value(where, name, table.get(name, seconds), integer=False)
        n = _value(where, f"{name}_min_cycles", table.get(f"{name}_min_cycles", least), True)
        out[name] = cycles(s, n, rate)
    if out["feedback_lost"] <= out["feedback"]:
        raise ModelError(f"{where}: feedback_lost ({out['feedback_lost']} cycles at {rate:g} "
                         f"Hz) must be longer than feedback ({out['feedback']} cycles): the "
                         "FAULT bound follows the HOLD one")
    return Watchdog(rate=float(rate), **out)
