"""The project's bad-input error: a config, spec, cache, checkpoint or log that cannot be used.

Every module raises a subclass of ``QsneError`` for input a user can fix (its message names the
file or key and the problem); ``qsne`` prints it as one line, ``qsne: <command>: <message>``,
and exits 2. Anything else that escapes is a bug and keeps its traceback.
"""


class QsneError(ValueError):
    """Bad input a user can fix; the message says what and why."""
