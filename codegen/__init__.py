"""tvude.codegen: the CasADi model of the arm, the controllers, and the code generators.

Everything that is generated (the firmware's C core, the plant FMU's C, the MicroPython step)
is produced from the symbolic model built here. Nothing in this package imports `tvude.host`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tvude")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
