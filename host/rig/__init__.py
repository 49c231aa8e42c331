"""Rig: the real firmware in the loop. The lockstep rig (the firmware's datagrams, the drive
emulator on the CAN frames, the plant FMU), the SIL service behind a MAVLink address, and the
python-can plugin that watches the rig's bus. Above sim."""
