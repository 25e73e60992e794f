"""``python -m tests.datagen.crashing POINT[:N] ARGS...``: ``datagen ARGS...`` that SIGKILLs itself at the
N-th (default first) ``POINT`` event of :mod:`datagen.events`: ``part`` (a part renamed, its job not yet
recorded), ``job`` (a job recorded), ``split`` (a split file renamed) or ``meta`` (metadata written, the
manifest not complete). The crash tests run it as a child, so production code holds no test hook.
"""
from __future__ import annotations

import os
import signal
import sys

from datagen import events
from datagen.cli import main

POINTS = ("part", "job", "split", "meta")


def kill_at(spec: str):
    """An observer that SIGKILLs this process at the event ``spec`` = ``POINT[:N]`` names."""
    point, _, n = spec.partition(":")
    if point not in POINTS:
        raise SystemExit(f"crashing: unknown point {point!r}; one of {', '.join(POINTS)}")
    want, seen = int(n or 1), 0

    def observer(event, **info):
        nonlocal seen
        if event == point:
            seen += 1
            if seen == want:
                os.kill(os.getpid(), signal.SIGKILL)
    return observer


if __name__ == "__main__":
    events.subscribe(kill_at(sys.argv[1]))
    sys.exit(main(sys.argv[2:]))
