"""The project's bad-input error: a config, spec, cache, checkpoint or log that cannot be used.

Every module raises a subclass of ``QsneError`` for input a user can fix (its message names the
file or key and the problem); ``qsne`` prints it as one line, ``qsne: <command>: <message>``,
and exits 2. Anything else that escapes is a bug and keeps its traceback.
"""

import importlib


class QsneError(ValueError):
    """Bad input a user can fix; the message says what and why."""


class MissingExtra(QsneError):
    """An optional dependency is not installed; the message names the extra that brings it."""


def import_extra(module: str, extra: str, what: str):
    """``module``, imported, or ``MissingExtra`` naming ``pip install -e '.[extra]'``."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingExtra(f"{what} needs the optional extra {extra!r}: pip install -e '.[{extra}]'") from e
