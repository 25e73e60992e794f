"""Concurrent and failed runs cannot damage a dataset (issue 10 items 2 and 6).

Measured before: two ``datagen generate`` into one folder, 6 trials: 3 clean, 1 corrupt gzip chunk with
the manifest saying ``complete: true`` and rc 0, 1 wedged for good (a corrupt part recorded in the
manifest, every resume failing); ``merge`` copied corrupt chunks and returned 0, and a refused merge
left partial output; ``--threads`` was not in the config hash; ``solver_s_per_frame`` made two identical
runs differ by bytes. Repeated race trials are in ``benchmarks/datagen_race.py``, not here.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import time
from pathlib import Path

import h5py
import pytest
import torch

from datagen.cli import main
from datagen.errors import DatagenError
from datagen.generate import build_info, generate, merge
from datagen.lock import LOCK_NAME, DirLock
from datagen.sweep import load_sweep

from .conftest import SMOKE, crash_args, flip_chunk, gen, gen_args, kill, popen, same_dataset

ONE = ["splits.train=2", "splits.valid=1", "splits.test=1", "held_out.num_test=0", "held_out.alpha=[]"]


def _small(out, **kw):
    """A 4-trajectory sweep of 6 frames: fast enough to run twice in a test."""
    return generate(SMOKE, out, sweep_set=ONE, scene_set=["t_end=0.1"], progress=False, log=lambda m: None, **kw)


# ----------------------------------------------------------------------------- locks
def test_a_held_folder_refuses_a_second_generate_and_merge(smoke_reference, tmp_path, capsys):
    """Deterministic: the folder's lock is held (here by this process, through its own file description),
    so generate and merge stop at once with one line naming the holder's pid, and write nothing."""
    d = tmp_path / "held"
    d.mkdir()
    with DirLock(d, "generate"):
        assert main(["generate", str(SMOKE), "--out", str(d), "--quiet"]) == 1
        assert main(["merge", str(smoke_reference), "--out", str(d)]) == 1
        with pytest.raises(DatagenError, match=f"in use by pid {os.getpid()}"):
            gen(d)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(f"is in use by pid {os.getpid()} (datagen generate)" in e for e in err), err
    assert sorted(p.name for p in d.iterdir()) == [LOCK_NAME]  # nothing written
    with DirLock(d, "generate"):  # released on exit: the folder is usable again
        pass


def test_the_sweep_config_as_out_is_refused(tmp_path, capsys):
    cfg = tmp_path / "smoke.yaml"
    cfg.write_text(SMOKE.read_text())
    assert main(["generate", str(cfg), "--out", str(cfg), "--quiet"]) == 1
    assert "is the sweep config itself" in capsys.readouterr().err
    assert cfg.read_text() == SMOKE.read_text()


def test_two_generations_into_one_folder_end_clean_or_refused(smoke_reference, tmp_path):
    """One bounded race: two runs started together into one folder. Each ends 0 or with the one-line
    refusal; at least one finishes; the folder is the reference dataset, byte for byte."""
    d = tmp_path / "race"
    procs = [popen(gen_args(d)), popen(gen_args(d))]
    try:
        outs = [p.communicate(timeout=240) for p in procs]
    finally:
        for p in procs:
            kill(p)
    rcs = [p.returncode for p in procs]
    for rc, (_, err) in zip(rcs, outs):
        assert rc == 0 or (rc == 1 and "is in use by pid" in err and len(err.strip().splitlines()) == 1), (rc, err)
    assert 0 in rcs, (rcs, outs)
    same_dataset(smoke_reference, d)
    assert main(["validate", str(d)]) == 0
    assert json.loads((d / "manifest.json").read_text())["complete"] is True


def test_the_torchrun_merge_waits_for_the_output_lock_and_is_done_once(smoke_reference, tmp_path):
    """The last rank to finish merges the shards into the folder that holds them; a rank finishing at the
    same time waits for the output's lock (it does not fail), then finds the merge done and leaves it."""
    out = tmp_path / "sh"
    gen(out, shard=(1, 2))
    assert not (out / "train.h5").exists()
    out.mkdir(exist_ok=True)
    lock = DirLock(out, "merge").__enter__()  # another rank merging
    p = popen(gen_args(out) + ["--shard", "0/2"])
    try:
        deadline = time.monotonic() + 120
        while not _waits_for_a_lock(p.pid):  # /proc/locks lists a blocked flock as "-> FLOCK ... <pid>"
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert not (out / "train.h5").exists()
        lock.release()
        _, err = p.communicate(timeout=120)
    finally:
        lock.release()
        kill(p)
    assert p.returncode == 0, err
    same_dataset(smoke_reference, out)
    before = {n: (out / n).stat().st_mtime_ns for n in ("train.h5", "metadata.json")}
    msgs = []
    gen(out, shard=(0, 2), log=msgs.append)  # a rank that finishes after the merge
    assert any("already holds the merge of its 2 shards" in m for m in msgs), msgs
    assert {n: (out / n).stat().st_mtime_ns for n in before} == before
    # datagen merge into the folder that holds the shards: refused over a merge without --overwrite, identical
    # with it, and into that folder before any merge
    shards = [str(out / "shard-000-of-002"), str(out / "shard-001-of-002")]
    assert main(["merge", *shards, "--out", str(out)]) == 1
    assert main(["merge", *shards, "--out", str(out), "--overwrite"]) == 0
    same_dataset(smoke_reference, out)
    for name in ("train.h5", "valid.h5", "test.h5", "metadata.json", "manifest.json"):
        (out / name).unlink()
    assert main(["merge", *shards, "--out", str(out)]) == 0
    same_dataset(smoke_reference, out)
    assert main(["validate", str(out)]) == 0


def _waits_for_a_lock(pid: int) -> bool:
    try:
        text = Path("/proc/locks").read_text()
    except OSError:
        pytest.skip("no /proc/locks")
    return any("->" in line and "FLOCK" in line and f" {pid} " in line for line in text.splitlines())


# ----------------------------------------------------------------------------- parts and temporary files
def test_a_corrupt_part_is_redone_on_resume(smoke_reference, tmp_path):
    """The wedge of the issue: a part recorded in the manifest but damaged. Its checksum no longer matches,
    so the resume redoes that job instead of failing for good."""
    d = tmp_path / "ds"
    p = popen(crash_args(d, "job:2"))
    try:
        p.communicate(timeout=240)
    finally:
        kill(p)
    assert p.returncode == -9
    man = json.loads((d / "manifest.json").read_text())
    assert len(man["jobs"]) == 2 and all(len(j["sha256"]) == 64 for j in man["jobs"].values())
    part = d / "parts" / man["jobs"]["train-00000-d0"]["part"]
    flip_chunk(part, "train-00001", "position")
    msgs = []
    s = gen(d, log=msgs.append)
    assert s["kept"] == 7
    assert any("does not match its checksum" in m and "train-00000-d0" in m for m in msgs), msgs
    same_dataset(smoke_reference, d)


def test_a_killed_run_leaves_temporary_files_named_by_its_pid(smoke_reference, tmp_path):
    """Temporary names carry the writer's pid (two writers never share one); the resume clears them."""
    d = tmp_path / "ds"
    p = popen(gen_args(d))
    try:
        deadline = time.monotonic() + 120
        while True:  # stop the child while a part is being written, then look
            if list(d.glob("parts/.*.tmp")):
                os.killpg(p.pid, signal.SIGSTOP)
                tmps = [t.name for t in d.glob("parts/.*.tmp")]
                if tmps:
                    break
                os.killpg(p.pid, signal.SIGCONT)  # the part was renamed in between: wait for the next
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        kill(p)
    assert all(t.endswith(f".{p.pid}.tmp") for t in tmps), tmps
    gen(d)  # the resume (holding the lock) clears them
    assert not (d / "parts").exists()
    same_dataset(smoke_reference, d)


# ----------------------------------------------------------------------------- merge
def test_merge_refuses_a_corrupt_input_and_leaves_the_output_unchanged(smoke_reference, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(smoke_reference, bad)
    flip_chunk(bad / "test.h5", "00001", "position")
    out = tmp_path / "m"
    with pytest.raises(DatagenError) as e:
        merge([bad], out, log=lambda m: None)
    msg = str(e.value)
    assert "\n" not in msg and "test.h5:00001" in msg and "unreadable" in msg and "unchanged" in msg, msg
    assert not out.exists()  # a refused merge leaves nothing
    # over an earlier merge (with --overwrite): the earlier output stays as it was, no temporary files
    merge([smoke_reference], out, log=lambda m: None)
    before = {n: (out / n).read_bytes() for n in ("train.h5", "valid.h5", "test.h5", "metadata.json",
                                                   "manifest.json")}
    with pytest.raises(DatagenError, match="--overwrite"):
        merge([smoke_reference], out, log=lambda m: None)
    with pytest.raises(DatagenError, match="test.h5:00001"):
        merge([bad], out, log=lambda m: None, overwrite=True)
    assert {n: (out / n).read_bytes() for n in before} == before
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    assert main(["validate", str(out)]) == 0


def test_a_refused_merge_creates_no_output(smoke_reference, tmp_path):
    out = tmp_path / "m2"
    with pytest.raises(DatagenError, match="in both"):
        merge([smoke_reference, smoke_reference], out, log=lambda m: None)
    assert not out.exists()


# ----------------------------------------------------------------------------- reproducibility
def test_two_identical_runs_give_identical_bytes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _small(a)
    _small(b)
    same_dataset(a, b)
    man = json.loads((a / "manifest.json").read_text())
    for split, n in (("train", 2), ("valid", 1), ("test", 1)):  # the wall clock is in the manifest only
        assert sorted(man["timing"][split]) == [f"{k:05d}" for k in range(n)]
        assert all(v > 0 for v in man["timing"][split].values())
        with h5py.File(a / f"{split}.h5", "r") as f:
            assert not [k for k in f["00000"].attrs if "s_per_frame" in k or "seconds" in k]
    assert all("solver_s_per_frame" in row for row in man["trajectories"])


def test_the_thread_count_is_in_the_config_hash_and_a_resume_with_others_is_refused(smoke_reference, tmp_path):
    sweep = load_sweep(SMOKE)
    b1 = build_info("cpu", "float32")
    assert b1["threads"] == torch.get_num_threads() and b1["torch"] == torch.__version__
    for k, v in (("threads", b1["threads"] + 1), ("dtype", "float64"), ("device_type", "cuda"), ("torch", "0")):
        assert sweep.config_hash(dict(b1, **{k: v})) != sweep.config_hash(b1), k
    meta = json.loads((smoke_reference / "metadata.json").read_text())
    assert meta["build"]["threads"] == torch.get_num_threads() and meta["sweep_hash"] != meta["config_hash"]
    d = tmp_path / "ds"  # an unfinished run started with this thread count ...
    shutil.copytree(smoke_reference, d)
    man = json.loads((d / "manifest.json").read_text())
    man["complete"] = False
    (d / "manifest.json").write_text(json.dumps(man))
    n = torch.get_num_threads()
    torch.set_num_threads(n + 1)
    try:  # ... is not resumed with another
        with pytest.raises(DatagenError) as e:
            gen(d)
    finally:
        torch.set_num_threads(n)
    assert f"threads = {n} (this run: {n + 1}); resume with --threads {n}" in str(e.value)


def test_shards_of_another_build_are_not_merged(smoke_reference, tmp_path):
    """Datasets of one sweep computed with different thread counts would mix trajectories that differ."""
    other = tmp_path / "other"
    shutil.copytree(smoke_reference, other)
    meta = json.loads((other / "metadata.json").read_text())
    meta["build"]["threads"] += 1
    meta["config_hash"] = "0" * 16
    (other / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatagenError, match="threads") as e:
        merge([smoke_reference, other], tmp_path / "m", log=lambda m: None)
    assert "\n" not in str(e.value) and "generated with threads = 2 and 1" in str(e.value)
    assert not (tmp_path / "m").exists()
