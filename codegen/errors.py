"""The one error type a user of the model sees: a message that says where and what."""


class ModelError(ValueError):
    """Bad robot description or configuration.

    The message is one line: ``FILE[:LINE]: <element name='...'>: what is wrong``.
    Command-line tools print it as it is and exit non-zero, without a traceback.
    """
