"""Each drive's feedback, supervised: how old it is (the watchdog's ages) and whether its
encoder has stuck. Integers only (bus quanta, cycles, torque bits): the loop allocates nothing.

Ages: a drive's feedback is 0 cycles old in a cycle its FB frame arrived, else one more than
in the last cycle; `oldest` is the watchdog's age (fw_app: HOLD at FEEDBACK_CYCLES). So a
frame up to FEEDBACK_CYCLES - 1 cycles late, on any drive, any cycle, keeps tracking; a drive
silent for FEEDBACK_CYCLES cycles running holds the arm.

Stuck encoder (constants from the arm: codegen/stuck_encoder.py, in tvude_params): when joint
j's position bits change, the step less a quantum (the position is known to a quantum) over
the cycles it took gives its speed, less what the allowed deceleration can have taken off
since (the speed bound v). From then on, cycle by cycle, the distance it must at least have
travelled is integrated at the largest deceleration it can have: the braking the firmware
commands (its torque bits against those of the cycle of the change, the direction of motion
counted) times max (M⁻¹)_jj, plus a budget for what the firmware does not command (ENC_A).
When a fresh frame still has the same bits and that distance is two encoder quanta (the
quantum: the smallest step seen on the joint), the encoder is stuck. A step faster than the
joint's velocity limit is a glitch: no speed is inferred from it. A joint slower than the
detectable speed when its encoder sticks (codegen/stuck_encoder.speed_detected) is not
caught here.

The firmware runs both as one class of its C module, tvude.Feedback: the same integer
arithmetic in one call a cycle without bytecode (the Python loops were some 22 000 M7
instructions a cycle). Its Python twin, the tests' oracle, is tests/fw_feedback_twin.py
(PyFeedback: FeedbackAges, then StuckEncoder); the two are compared cycle by cycle, their whole
state (state(out)) included, by tests/test_firmware_feedback.py.
"""

from tvude import Feedback  # noqa: F401  (the application's: fw_app)
