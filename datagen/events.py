"""What a ``datagen generate`` run announces while it runs: observers of its progress.

An observer is a callable ``observer(event, **info)``. The events, in the order a run reaches them:

* ``part`` (``job``): a job's part file is renamed into place; the job is not yet in the manifest;
* ``job`` (``job``, ``records``, ``stats``): the job is recorded in ``manifest.json``;
* ``settled`` (``job``, ``count``): a job, run now or found on resume, settled ``count`` sweep points;
* ``split`` (``split``): a split file is renamed into place;
* ``meta``: ``metadata.json`` is written; the manifest is not yet marked complete.

``part``, ``job``, ``split`` and ``meta`` are announced only once their step is on disk, so an observer
that stops the process there leaves exactly what a crash at that point leaves. The progress bar
(:func:`datagen.generate.generate`) is an observer; the crash tests subscribe another that SIGKILLs the
process at a chosen event (``tests/datagen/crashing.py``).
"""
from __future__ import annotations

import contextlib
from typing import Callable, Optional

__all__ = ["EVENTS", "subscribe", "observing", "emit"]

EVENTS = ("part", "job", "settled", "split", "meta")
_observers: list[Callable] = []


def subscribe(observer: Callable) -> Callable[[], None]:
    """Call ``observer(event, **info)`` at every event from now on; returns the function that unsubscribes it."""
    _observers.append(observer)
    return lambda: _observers.remove(observer)


@contextlib.contextmanager
def observing(observer: Optional[Callable]):
    """``observer`` subscribed for the ``with`` block (None: nothing)."""
    if observer is None:
        yield
        return
    unsubscribe = subscribe(observer)
    try:
        yield
    finally:
        unsubscribe()


def emit(event: str, **info) -> None:
    """Tell every observer that ``event`` happened."""
    assert event in EVENTS, event
    for observer in list(_observers):
        observer(event, **info)
