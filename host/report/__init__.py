"""Report: how a run is measured and drawn. The metrics of a run (RMS errors, recovery, torque
chatter) and the figures' common style, shared by the rig, the control script and the study.
A lowest layer: it imports nothing of host/ outside itself."""
