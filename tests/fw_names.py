"""The firmware's states and reason bits as the tests use them: the generated definitions
(tvude.codegen.mavlink.firmware_names: the dialect's ARM_STATE and ARM_REASON under the names
of the firmware's tvude_states.py), never numbers copied by hand.

    State.TRACKING == 3; State(3).name == "TRACKING"; tel.reason & Reason.R_STOP
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

from tvude.codegen.mavlink import firmware_names

_NAMES = firmware_names()
State = IntEnum("State", _NAMES["ARM_STATE"])
State.__doc__ = "ARM_STATE: the telemetry's `state` (tvude_states.py: BOOT .. FAULT)."
Reason = IntFlag("Reason", _NAMES["ARM_REASON"])
Reason.__doc__ = "ARM_REASON: the telemetry's `reason` bits (tvude_states.py: R_*)."
