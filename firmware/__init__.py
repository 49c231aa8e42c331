"""tvude.firmware: the MicroPython application and the C user module around the generated core."""
