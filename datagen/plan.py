"""The jobs of a sweep: which sweep points run together, in which order, and which draw settles each.

Per split, sweep indices are cut into batches of ``batch_size`` in order; batch ``k`` (counted over
train, valid, test) belongs to shard ``k mod N``. Job ``<split>-<b>-d0`` runs batch ``b``; with
``unstable.policy: redraw`` the points it found unstable are re-drawn (draw + 1) and run together as
job ``<split>-<b>-d1``, and so on up to ``unstable.max_redraws``. Everything here is a pure function of
the sweep, so a resumed or sharded run plans the same jobs.
"""
from __future__ import annotations

import math

from .dataset import SPLITS
from .sweep import Sweep

__all__ = ["plan_batches", "job_id", "last_draw", "final_entries"]


def plan_batches(sweep: Sweep) -> list[tuple[str, int, list[int]]]:
    """All first-draw batches as (split, batch number, sweep indices), in global order."""
    out = []
    B = sweep.batch_size
    for split in SPLITS:
        n = sweep.totals[split]
        for b in range(math.ceil(n / B)):
            out.append((split, b, list(range(b * B, min(n, (b + 1) * B)))))
    return out


def job_id(split: str, batch: int, draw: int) -> str:
    """The name of the job that runs draw ``draw`` of batch ``batch`` (its manifest key and part file)."""
    return f"{split}-{batch:05d}-d{draw}"


def last_draw(sweep: Sweep, records: list, draw: int) -> bool:
    """Whether the job of draw ``draw`` with these records is its batch's last: nothing failed, or no
    redraw is left (policy ``drop``, or ``max_redraws`` reached)."""
    failed = [rec for rec in records if not rec["ok"]]
    return not failed or sweep.policy != "redraw" or draw >= sweep.max_redraws


def final_entries(sweep: Sweep, jobs_done: dict, my_batches) -> dict:
    """(split, index) → the record that settles it (ok draw, or the last failed draw)."""
    out = {}
    for split, b, idx in my_batches:
        r = 0
        while True:
            jid = job_id(split, b, r)
            if jid not in jobs_done:
                return None
            for rec in jobs_done[jid]["records"]:
                out[(rec["split"], rec["index"])] = dict(rec, job=jid)
            if last_draw(sweep, jobs_done[jid]["records"], r):
                break
            r += 1
    return out
