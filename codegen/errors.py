"""The one error type a user of the model sees: a message that says where and what."""

import re

# control characters (a newline in a TOML key, &#10; in a URDF name) shown escaped, so that
# a message quoting what the user wrote stays one line
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class ModelError(ValueError):
    """Bad robot description or configuration.

    The message is one line: ``FILE[:LINE]: <element name='...'>: what is wrong``.
    Command-line tools print it as it is and exit non-zero, without a traceback.
    """

    def __init__(self, message: object = "", *args):
        text = _CONTROL.sub(lambda m: repr(m.group())[1:-1], str(message))
        super().__init__(text, *args)
