"""Shards and output folders of a run: ``--shard I/N`` or torchrun's RANK/WORLD_SIZE, one folder per shard."""
from __future__ import annotations

import os
from pathlib import Path

from .errors import DatagenError

__all__ = ["parse_shard", "shard_from_env", "shard_dir", "ensure_writable"]


def parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise DatagenError(f"--shard {text!r}: expected I/N, e.g. 0/4") from None
    if n < 1 or not 0 <= i < n:
        raise DatagenError(f"--shard {text!r}: need 0 <= I < N")
    return i, n


def shard_from_env() -> tuple[int, int] | None:
    """(RANK, WORLD_SIZE) from torchrun's environment, or None."""
    if "WORLD_SIZE" not in os.environ:
        return None
    try:
        n = int(os.environ["WORLD_SIZE"])
        i = int(os.environ.get("RANK", "0"))
    except ValueError:
        raise DatagenError("RANK/WORLD_SIZE in the environment are not integers") from None
    if n < 1 or not 0 <= i < n:
        raise DatagenError(f"RANK={i} WORLD_SIZE={n}: need 0 <= RANK < WORLD_SIZE")
    return i, n


def shard_dir(out: Path, i: int, n: int) -> Path:
    return out if n == 1 else out / f"shard-{i:03d}-of-{n:03d}"


def ensure_writable(d: Path):
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatagenError(f"cannot create output directory {d}: {e.strerror or e}") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise DatagenError(f"output directory {d} is not writable")
    probe = d / f".write-probe-{os.getpid()}"
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise DatagenError(f"output directory {d} is not writable: {e.strerror or e}") from None
