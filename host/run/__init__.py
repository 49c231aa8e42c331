"""Run: the host control script, `tvude run`. Tasks and their plans, the supervisor and its
limits, the collision calibration, and the run log (tlog, signals, figure). Above rig."""
