"""The `tvude` command: the top layer, the only one that knows every folder."""

from .commands import main

__all__ = ["main"]
