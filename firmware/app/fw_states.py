"""States and reason bits of the firmware (the telemetry's `state` and `reason` fields)."""

from micropython import const

BOOT = const(0)
IDLE = const(1)
ARMED = const(2)
TRACKING = const(3)
HOLD = const(4)
FAULT = const(5)

# why the firmware is in HOLD or FAULT (latched until RESET / re-ARM): the low byte
R_SETPOINT_TIMEOUT = const(0x01)   # no fresh setpoint within the bound
R_FEEDBACK_TIMEOUT = const(0x02)   # some drive's feedback missing within the bound
R_DRIVE_FAULT = const(0x04)        # a drive reported fault bits
R_NONFINITE = const(0x08)          # NaN/Inf in a setpoint, or the core flagged one
R_STOP = const(0x10)               # a STOP frame on a bus
R_FEEDBACK_LOST = const(0x20)      # feedback missing for the longer FAULT bound while in HOLD
R_ALLOC = const(0x40)              # the loop tried to allocate (heap locked): a firmware bug
R_HOST_LOST = const(0x80)          # no host HEARTBEAT within HOST_LOST_MS (ARMED/TRACKING)
# what happened this cycle (not latched): the high byte
EV_BAD_FRAME = const(0x100)        # a malformed bus datagram was dropped
EV_UNKNOWN_FRAME = const(0x200)    # a frame that is not this arm's was ignored
EV_BAD_LINK = const(0x400)         # a malformed host-link datagram was dropped
EV_OVERRUN = const(0x800)          # a tick was missed
R_LIMIT = const(0x1000)            # the firmware's joint-limit guard acted (latched)
R_SUPERVISOR = const(0x2000)       # the host's supervisor asked for HOLD (latched)
R_ENCODER_STUCK = const(0x4000)    # a joint's encoder stuck: FAULT, drives off (latched)
EV_LATCH_MASK = const(0xFF)
