"""Shared fixtures of the datagen tests: one smoke dataset per session, and helpers that break copies."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from datagen.generate import generate
from torchsph import methods as _m  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "datagen" / "smoke.yaml"
METHOD = "ours" if "ours" in _m.METHODS else "dfsph_ev"
SCENE_SET = [f"method={METHOD}", "t_end=0.2"]  # the shipped smoke sweep, short trajectories (11 frames)
DATASET_FILES = ("train.h5", "valid.h5", "test.h5", "metadata.json")


def gen(out, log=None, **kw):
    return generate(SMOKE, out, scene_set=SCENE_SET, progress=False, log=log or (lambda m: None), **kw)


def gen_args(out) -> list[str]:
    a = [sys.executable, "-m", "datagen", "generate", str(SMOKE), "--out", str(out), "--quiet"]
    for s in SCENE_SET:
        a += ["--scene-set", s]
    return a


def crash_args(out, point: str) -> list[str]:
    """:func:`gen_args` run by ``tests/datagen/crashing.py``: SIGKILLed at event ``point`` (POINT:N)."""
    return [sys.executable, "-m", "tests.datagen.crashing", point] + gen_args(out)[3:]


def popen(args, env=None) -> subprocess.Popen:
    """A datagen child in its own session (killed by the caller's ``finally``)."""
    e = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", **(env or {}))
    return subprocess.Popen(args, cwd=ROOT, env=e, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def kill(p: subprocess.Popen):
    if p.poll() is None:
        os.killpg(p.pid, 9)
        p.wait(timeout=30)


def same_dataset(a: Path, b: Path):
    """Byte-identical split files and metadata.json."""
    for name in DATASET_FILES:
        assert (Path(a) / name).read_bytes() == (Path(b) / name).read_bytes(), name


def flip_chunk(path: Path, group: str, dataset: str, index: int = 3):
    """Flip 16 bytes in the middle of chunk ``index`` of ``group/dataset`` (a compressed chunk that no
    longer inflates: what a bad sector or a concurrent writer leaves)."""
    with h5py.File(path, "r") as f:
        info = f[group][dataset].id.get_chunk_info(index)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        raw = fh.read(16)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes(b ^ 0xFF for b in raw))


@pytest.fixture(scope="session")
def smoke_reference(tmp_path_factory) -> Path:
    """The smoke dataset, generated once (7 trajectories: train 4, valid 1, test 2)."""
    d = tmp_path_factory.mktemp("smoke-ref") / "ds"
    s = gen(d)
    assert s["kept"] == 7 and not s["left_out"]
    return d
