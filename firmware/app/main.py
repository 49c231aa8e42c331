"""The tvude firmware: picks the hardware layer for the board and runs the control loop.

Teensy 4.1: runs at boot (frozen main.py). Unix (the rig):
    micropython -m main --rig 127.0.0.1:PORT_BUS --link PORT [--key-file FILE]
"""

import sys

from fw_build import PERIOD_US


def main():
    if sys.platform == "mimxrt":
        from hw_teensy import Hardware

        hw = Hardware(PERIOD_US)
    else:
        from hw_rig import Hardware, parse_argv

        host, port, link, key_file = parse_argv(sys.argv)
        hw = Hardware(host, port, link, PERIOD_US, key_file)
    from fw_app import App

    app = App(hw)
    try:
        app.run()
    finally:
        print(app.summary())


if sys.platform != "qemu":   # on the emulated Cortex-M7 the tests import the modules
    main()
