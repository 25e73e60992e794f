"""``datagen merge``: join finished datasets (shards of one sweep, or compatible datasets) into one.

Shards of one sweep (same sweep hash) are ordered by sweep index, so merging the shards of a sweep
gives the same files as one unsharded run; other datasets are concatenated in the order given. Every
check runs before anything is written; the split files are written under temporary names, read back
and only then renamed into place. A sharded ``generate`` merges its shards here once all are complete.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
from pathlib import Path

import h5py
import numpy as np

from . import lagrangebench as lb
from .assemble import particle_count, write_split
from .dataset import SPLITS, atomic_write_text, compute_metadata, fsync_dir, fsync_file, read_back
from .errors import DatagenError
from .lock import LOCK_NAME, DirLock
from .manifest import MANIFEST, MANIFEST_VERSION, build_diff, read_manifest, write_manifest
from .shards import ensure_writable, shard_dir

__all__ = ["merge", "maybe_merge_shards"]

#: The metadata keys every input must share.
SHARED_KEYS = ("dim", "dt", "write_every", "num_phases", "phase_names", "param_names", "particle_radius",
               "periodic_boundary_conditions", "default_connectivity_radius")
#: The metadata keys a merge recomputes (statistics, counts) instead of copying from the first input.
RECOMPUTED = ("vel_", "acc_", "param_mean", "param_std", "alpha_", "num_trajs", "sequence_length", "num_particles")


def _inputs_digest(dirs) -> str:
    """sha256 over the metadata and manifest of each input: a merge of the same finished inputs is the same."""
    h = hashlib.sha256()
    for p in dirs:
        h.update(str(Path(p).resolve()).encode())
        for name in ("metadata.json", MANIFEST):
            f = Path(p) / name
            h.update(f.read_bytes() if f.is_file() else b"-")
    return h.hexdigest()


def maybe_merge_shards(out: Path, n: int, log):
    """The torchrun path: once every shard is complete, the shard that sees it merges them into ``out``.

    Two ranks that finish together both get here: the output's lock makes the second wait, and it then
    finds the merge of exactly these shards already in place and leaves it.
    """
    dirs = [shard_dir(out, k, n) for k in range(n)]
    for dd in dirs:
        m = read_manifest(dd) if dd.is_dir() else None
        if m is None or not m.get("complete"):
            log(f"datagen: shard done; {out} is merged when all {n} shards have finished "
                f"(or run: datagen merge {out}/shard-*-of-{n:03d} --out {out})")
            return
    with DirLock(out, "merge", wait=True):
        m = read_manifest(out)
        if m is not None and m.get("kind") == "merge" and m.get("complete") \
                and m.get("inputs_sha256") == _inputs_digest(dirs):
            log(f"datagen: {out} already holds the merge of its {n} shards")
            return
        merge(dirs, out, log=log, allow_shard_dirs=True, overwrite=True, _locked=True)


def _same_sweep(metas: list) -> bool:
    keys = [m.get("sweep_hash", m.get("config_hash")) for m in metas]
    return keys[0] is not None and len(set(keys)) == 1


def merge(inputs, out, *, log=None, allow_shard_dirs=False, overwrite=False, _locked=False) -> dict:
    """Join finished datasets (shards of one sweep, or compatible datasets) into ``out``.

    Shards of one sweep (same sweep hash) are ordered by sweep index, so merging the shards
    of a sweep gives the same files as one unsharded run; they must share the build too (the
    config hash: threads, device type, versions), else the merge is refused. Other datasets are
    concatenated in the order given. Statistics are recomputed from the merged training split. The
    output is in one container frame covering every input's bounds, every trajectory padded to the
    largest particle count (:mod:`datagen.lagrangebench`); inputs of layout version 1 are refused.

    Integrity: the output folder is locked (:mod:`datagen.lock`); every check runs before anything
    is written; each split file is written under a temporary name of this process and read back
    chunk by chunk; only then are the files renamed into place (an unreadable input chunk refuses
    the merge and leaves the output as it was). ``out`` may be the folder that holds the inputs (the
    shard folders of a sharded run). An output that already holds a merged dataset is replaced only
    with ``overwrite``.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise DatagenError("merge: give at least one dataset directory")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatagenError(f"merge: --out {out} exists and is not a directory")
    metas = _read_inputs(inputs, out)
    frames, same_sweep = _check_compatible(inputs, metas)
    split_items = {split: _split_items(inputs, split, same_sweep) for split in SPLITS}
    created = not out.exists()
    ensure_writable(out)
    lock = contextlib.nullcontext() if _locked else DirLock(out, "merge")
    tmps: dict = {}
    try:
        with lock:
            meta = _merge_locked(inputs, metas, frames, split_items, same_sweep, out, tmps, allow_shard_dirs,
                                 overwrite)
    except BaseException:
        for t in tmps.values():
            t.unlink(missing_ok=True)
        if created:
            _remove_if_empty(out)
        raise
    log(f"datagen: merged {len(inputs)} datasets into {out}: " +
        ", ".join(f"{s} {meta[f'num_trajs_{s}']}" for s in SPLITS))
    return meta


def _read_inputs(inputs: list[Path], out: Path) -> list[dict]:
    """The metadata of every input: an existing folder, not the output, holding a finished run."""
    from .dataset import read_metadata

    metas = []
    for p in inputs:
        if not p.is_dir():
            raise DatagenError(f"merge: {p}: no such directory")
        if p.resolve() == out.resolve():
            raise DatagenError(f"merge: {p} is also the output")
        m = read_manifest(p)
        if m is not None and not m.get("complete", True):
            raise DatagenError(f"merge: {p} is an unfinished {m.get('kind', 'datagen')} run; finish it first "
                               f"(rerun the same command)")
        metas.append(read_metadata(p))
    return metas


def _check_compatible(inputs: list[Path], metas: list[dict]):
    """(container frame of every input, whether they are shards of one sweep); refuses inputs that
    disagree on a shared key, or shards of one sweep generated with another build."""
    m0 = metas[0]
    for p, m in zip(inputs[1:], metas[1:]):
        for k in SHARED_KEYS:
            if m.get(k) != m0.get(k):
                raise DatagenError(f"merge: {p} has {k} = {m.get(k)!r} but {inputs[0]} has {m0.get(k)!r}")
    frames = []
    for p, m in zip(inputs, metas):
        try:
            frames.append(lb.frame_of_metadata(m))
        except DatagenError as e:
            raise DatagenError(f"merge: {p}: {e}") from None
    same_sweep = _same_sweep(metas)
    if same_sweep:
        for p, m in zip(inputs[1:], metas[1:]):
            if m.get("config_hash") != m0.get("config_hash"):
                diff = build_diff(m0.get("build") or {}, m.get("build") or {})
                k, a, b = diff if diff is not None else ("config_hash", m0.get("config_hash"), m.get("config_hash"))
                raise DatagenError(f"merge: {p} and {inputs[0]} hold the same sweep generated with {k} = {b!r} and "
                                   f"{a!r}: their trajectories would not match one run; regenerate one of them with "
                                   f"the same {k}")
    return frames, same_sweep


def _split_items(inputs: list[Path], split: str, same_sweep: bool) -> list:
    """The groups of one split over every input as (order key, input, group name), in output order."""
    items = []
    for p in inputs:
        sp = p / f"{split}.h5"
        if not sp.is_file():
            continue
        try:
            with h5py.File(sp, "r") as f:
                for name in sorted(k for k in f.keys() if isinstance(f[k], h5py.Group)):
                    key = int(f[name].attrs.get("sweep_index", -1)) if same_sweep else len(items)
                    items.append((key, p, name))
        except (OSError, KeyError, RuntimeError) as e:
            raise DatagenError(f"merge: {sp}: unreadable ({_first_line(e)}); the output is unchanged") from None
    if same_sweep:
        items.sort(key=lambda t: t[0])
        seen = {}
        for key, p, name in items:
            if key in seen:
                raise DatagenError(f"merge: {split} sweep index {key} is in both {seen[key]} and {p} "
                                   f"(the same shard twice?)")
            seen[key] = p
    return items


def _first_line(e: BaseException) -> str:
    return (str(e).splitlines() or [type(e).__name__])[0]


def _remove_if_empty(d: Path):
    """Remove a folder this merge created, if it holds nothing but the lock (a refused merge leaves nothing)."""
    try:
        if all(p.name == LOCK_NAME for p in d.iterdir()):
            (d / LOCK_NAME).unlink(missing_ok=True)
            d.rmdir()
    except OSError:
        pass


def _check_output(out: Path, inputs: list[Path], allow_shard_dirs: bool, overwrite: bool):
    """Refuse an output that holds a generate run, other files, or (without ``overwrite``) a merge."""
    existing = read_manifest(out)
    if existing is not None and existing.get("kind") != "merge":
        raise DatagenError(f"merge: {out} holds a generate run; choose a new --out")
    inside = {p.resolve() for p in inputs if p.resolve().parent == out.resolve()}
    if existing is None:
        stray = [p.name for p in out.iterdir() if not p.name.startswith(".") and p.resolve() not in inside
                 and not (allow_shard_dirs and p.is_dir() and p.name.startswith("shard-"))]
        if stray:
            raise DatagenError(f"merge: output directory {out} is not empty ({stray[0]}, ...)")
    elif existing.get("complete", True) and not overwrite:
        raise DatagenError(f"merge: {out} already holds a merged dataset; pass --overwrite to replace it")


def _union_frame(frames: list[dict]) -> dict:
    """One container frame holding every input's bounds (shards of one sweep: their frame, bit for bit)."""
    if all(fr == frames[0] for fr in frames):
        return frames[0]
    lo = np.min([fr["offset"] for fr in frames], axis=0)
    hi = np.max([np.asarray(fr["offset"]) + np.asarray(fr["bounds"])[:, 1] for fr in frames], axis=0)
    return {"offset": [float(x) for x in lo], "bounds": [[0.0, float(h - l)] for l, h in zip(lo, hi)],
            "periodic": frames[0]["periodic"]}


def _merge_locked(inputs, metas, frames, split_items, same_sweep, out: Path, tmps: dict, allow_shard_dirs,
                  overwrite) -> dict:
    _check_output(out, inputs, allow_shard_dirs, overwrite)
    m0 = metas[0]
    fr_out = _union_frame(frames)
    R = float(m0["default_connectivity_radius"])
    timing = _write_merged_splits(inputs, frames, split_items, fr_out, R, out, tmps)
    base = {k: v for k, v in m0.items() if not k.startswith(RECOMPUTED)}
    base.update(lb.layout_metadata(fr_out, R, float(m0["particle_radius"])))
    if not same_sweep:
        base["config_hash"] = base["sweep_hash"] = None
        base["name"] = "+".join(str(m.get("name", "")) for m in metas)
    meta = compute_metadata(out, base, files=tmps)
    man = {"format": "torchsph-datagen-manifest", "version": MANIFEST_VERSION, "kind": "merge",
           "merged_from": [str(p) for p in inputs], "config_hash": base.get("config_hash"),
           "sweep_hash": base.get("sweep_hash"), "inputs_sha256": _inputs_digest(inputs), "complete": False}
    write_manifest(out, man)  # unfinished until every file is in place
    for split in SPLITS:
        os.replace(tmps.pop(split), out / f"{split}.h5")
    fsync_dir(out)
    atomic_write_text(out / "metadata.json", json.dumps(meta, indent=2))
    man.update(complete=True, timing=timing)
    write_manifest(out, man)
    return meta


def _write_merged_splits(inputs, frames, split_items, fr_out: dict, R: float, out: Path, tmps: dict) -> dict:
    """Every split file of the merge under a temporary name (``tmps[split]``), read back chunk by chunk;
    returns the inputs' wall-clock figures per output group, {split: {group: seconds}}."""
    timing_in = {}
    for p in inputs:
        m = read_manifest(p) or {}
        timing_in[p] = m.get("timing") or {}
    timing = {}
    handles = {}
    try:
        for p in inputs:
            for split in SPLITS:
                if (p / f"{split}.h5").is_file():
                    handles[(p, split)] = h5py.File(p / f"{split}.h5", "r")
        try:
            n_max = particle_count([handles[(p, split)][name] for split in SPLITS
                                    for _, p, name in split_items[split]])
        except (OSError, KeyError, RuntimeError) as e:
            raise DatagenError(f"merge: an input particle_type is unreadable ({_first_line(e)}); "
                               f"the output is unchanged") from None
        shift = {p: [float(a - b) for a, b in zip(fr["offset"], fr_out["offset"])] for p, fr in zip(inputs, frames)}
        for split in SPLITS:
            tmp = out / f".{split}.h5.{os.getpid()}.tmp"
            tmps[split] = tmp
            items = split_items[split]
            try:
                write_split(tmp, split, [(handles[(p, split)][name], shift[p]) for _, p, name in items],
                            fr_out, R, n_max)
            except (OSError, KeyError, RuntimeError) as e:
                where = _find_unreadable([(p, split, name) for _, p, name in items])
                raise DatagenError(f"merge: {where or split}: unreadable ({_first_line(e)}); "
                                   f"the output is unchanged") from None
            fsync_file(tmp)
            read_back(tmp, f"{split}.h5 (merged)")
            timing[split] = {f"{k:05d}": timing_in[p].get(split, {}).get(name) for k, (_, p, name) in enumerate(items)}
    finally:
        for h in handles.values():
            h.close()
    return timing


def _find_unreadable(items) -> str | None:
    """'DIR/split.h5:GROUP/dataset' of the first input dataset that cannot be read back, or None."""
    for p, split, name in items:
        try:
            read_back(p / f"{split}.h5", f"{split}.h5", group=name)
        except DatagenError:
            return f"{p / f'{split}.h5'}:{name}"
    return None
