"""The one exception type of :mod:`datagen`: a one-line message for the user, no traceback."""
from __future__ import annotations

__all__ = ["DatagenError"]


class DatagenError(Exception):
    """Bad input (sweep config, dataset directory, command line); ``str(e)`` is one line."""
