"""Exclusive locks on dataset folders: one process at a time writes a folder.

``datagen generate`` holds the lock of its shard folder for the whole run, ``datagen merge`` (and the
last torchrun rank, which merges the shards) the lock of its output folder. The lock is an
``flock`` on ``DIR/.datagen.lock``, which also names the holder's pid; the kernel releases it when the
holder exits, however it exits (kill -9 included), so a stale lock file never blocks a resume. A
second run into a held folder stops at once with one line: ``DIR is in use by pid N (datagen …)``.

``flock`` is advisory and local: it does not protect a folder on a network file system shared by
several machines (give each machine its own shard folder there).
"""
from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from .errors import DatagenError

__all__ = ["DirLock", "LOCK_NAME"]

LOCK_NAME = ".datagen.lock"


class DirLock:
    """``with DirLock(d, "generate"):`` — hold ``d``'s lock (``wait``: block until it is free)."""

    def __init__(self, d: Path, what: str, wait: bool = False):
        self.path = Path(d) / LOCK_NAME
        self.what = what
        self.wait = wait
        self.fd = None

    def __enter__(self) -> "DirLock":
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise DatagenError(f"cannot create the lock file {self.path}: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if self.wait else fcntl.LOCK_NB))
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise DatagenError(f"{self.path.parent} is in use by {holder}; wait for it to finish, "
                               f"or choose another --out") from None
        except OSError as e:
            os.close(fd)
            raise DatagenError(f"cannot lock {self.path}: {e.strerror or e}") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} datagen {self.what}\n".encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc):
        self.release()
        return False

    def release(self):
        if self.fd is not None:
            fd, self.fd = self.fd, None
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def _holder(fd: int) -> str:
    """'pid N (datagen generate)' from the lock file; the holder writes it right after locking."""
    for _ in range(50):
        try:
            text = os.pread(fd, 200, 0).decode(errors="replace").split()
        except OSError:
            text = []
        if text and text[0].isdigit():
            return f"pid {text[0]} ({' '.join(text[1:3])})" if len(text) >= 3 else f"pid {text[0]}"
        time.sleep(0.01)
    return "another process (pid not recorded)"
