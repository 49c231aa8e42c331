"""`python -m tvude.host.cli`: the `tvude` command."""

import sys

from .commands import main

sys.exit(main())
