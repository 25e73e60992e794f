"""CPU threads of a run on a shared machine (issue 23, item 6).

Two defaults, measured on a 2-core machine that other processes load (docs/performance.md, "Threads"):

* ``OMP_WAIT_POLICY=PASSIVE`` (set by ``import torchsph`` unless the environment sets it; OpenMP reads it once,
  when torch loads, so it applies where ``torchsph`` is imported before ``torch``, as by the ``torchsph`` and
  ``datagen`` commands): OpenMP threads sleep between parallel regions instead of spinning. Spinning threads
  competing with another process made 2-thread steps 10-12x slower than 1 thread;
* :func:`default_threads` for ``torchsph run`` without ``--threads``: the cores of the process's affinity mask
  that the other processes leave idle (the 1-minute load average), at least 1. On a loaded machine that is 1
  thread, which was 1.3x faster than 2 passive threads there.
"""
from __future__ import annotations

import os

__all__ = ["default_threads", "affinity_cores"]


def affinity_cores() -> int:
    """CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where the platform has none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_threads(load: float | None = None) -> int:
    """Threads for a CPU run: the idle cores of the affinity mask, ``round(cores − load)``, within [1, cores].

    Args:
        load: the other processes' load (default: the 1-minute load average; 0 where it is unavailable).
    """
    cores = affinity_cores()
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            load = 0.0
    return int(min(cores, max(1, round(cores - load))))
