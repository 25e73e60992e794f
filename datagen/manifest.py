"""``manifest.json``: what a run has done, so that a killed run resumes where it stopped.

A generate run's manifest records the sweep, the build (:func:`build_info`, in the config hash), and every
finished job with its records and its part file's sha256 (written atomically by rename, after the part is
in place). A job without a record, or whose part is missing or does not match its checksum, is redone.
When assembly is done the manifest gets ``complete: true``, the per-trajectory table and the wall-clock
figures (``timing``), which never go into the dataset's files.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .dataset import SPLITS, atomic_write_text, sha256_file
from .errors import DatagenError

__all__ = ["MANIFEST", "MANIFEST_VERSION", "read_manifest", "write_manifest", "open_generate_manifest",
           "build_info", "build_diff", "build_mismatch", "part_ok", "traj_table", "summary", "cleanup_parts"]

MANIFEST = "manifest.json"
MANIFEST_VERSION = 2  # 2: part checksums, the build in the config hash, wall-clock figures (timing)


def read_manifest(d: Path) -> dict | None:
    p = d / MANIFEST
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise DatagenError(f"{p}: unreadable manifest ({e}); remove the directory to start over") from None


def write_manifest(d: Path, man: dict):
    """Write ``man`` as ``d/manifest.json``, atomically (a temporary file renamed into place)."""
    atomic_write_text(d / MANIFEST, json.dumps(man, indent=1))


def open_generate_manifest(d: Path, sweep, chash: str, build: dict, shard: tuple[int, int], dev: str) -> dict:
    """The manifest of a generate run into ``d``: a new one (``d`` must hold nothing else), or the one of
    the run this one resumes, refused where that run was of another kind, sweep, shard or build."""
    i, n = shard
    man = read_manifest(d)
    if man is None:
        stray = [p.name for p in d.iterdir() if not p.name.startswith(".")]
        if stray:
            raise DatagenError(f"output directory {d} is not empty and holds no datagen manifest ({stray[0]}, ...)")
        man = {"format": "torchsph-datagen-manifest", "version": MANIFEST_VERSION, "kind": "generate",
               "config_hash": chash, "sweep_hash": sweep.hash, "build": build,
               "sweep": sweep.canonical, "shard": [i, n], "device_type": dev.split(":")[0], "dtype": sweep.dtype,
               "jobs": {}, "complete": False}
        write_manifest(d, man)
        return man
    if man.get("kind") != "generate":
        raise DatagenError(f"{d} holds a {man.get('kind')!r} dataset, not a generate run; use a new --out")
    if man.get("sweep_hash", man.get("config_hash")) != sweep.hash:
        raise DatagenError(f"{d} was generated from a different sweep config (hash "
                           f"{man.get('sweep_hash', man.get('config_hash'))}, this one {sweep.hash}); "
                           f"use a new --out")
    if list(man.get("shard", [0, 1])) != [i, n]:
        raise DatagenError(f"{d} belongs to shard {man.get('shard')}, not {[i, n]}")
    if not man.get("complete") and man.get("config_hash") != chash:
        raise DatagenError(build_mismatch(str(d), man.get("build"), build))
    return man


def build_info(device: str, dtype: str) -> dict:
    """What besides the sweep config changes the bits of a trajectory, for the config hash.

    The solver precision, the device type (and on CUDA the GPU model), the versions of torch, numpy
    (the samplers and the part files' arrays) and torchsph, and on CPU torch's intra-op thread count
    (parallel reductions sum in another order with another count: trajectories drift apart by
    millimetres within a second of simulated time).
    """
    import torch

    import torchsph

    kind = device.split(":")[0]
    b = {"dtype": dtype, "device_type": kind, "torch": torch.__version__, "numpy": np.__version__,
         "torchsph": getattr(torchsph, "__version__", "?")}
    if kind == "cpu":
        b["threads"] = int(torch.get_num_threads())
    else:
        b["device_name"] = torch.cuda.get_device_name(torch.device(device))
    return b


_HOW = {"threads": "resume with --threads {old}", "device_type": "resume with --device {old}",
        "dtype": "resume with dtype {old}", "device_name": "resume on a {old}"}


def build_diff(old: dict, new: dict):
    """The first (key, old, new) where two builds differ, or None."""
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            return k, old.get(k), new.get(k)
    return None


def build_mismatch(what: str, old: dict | None, new: dict) -> str:
    """One line: which setting that changes bits differs from the one a run was started with."""
    if not old:
        return f"{what} was started by an older datagen that did not record its build (threads, versions); " \
               f"use a new --out"
    diff = build_diff(old, new)
    if diff is None:
        return f"{what} has another config hash; use a new --out"
    k, a, b = diff
    how = _HOW.get(k, "use the same {k}").format(old=a, k=k)
    return f"{what} was started with {k} = {a!r} (this run: {b!r}); {how} so the arrays match, or use a new --out"


def part_ok(parts: Path, jid: str, rec: dict, log) -> bool:
    """Whether a recorded job's part is on disk with the checksum the manifest recorded (else it is redone)."""
    if rec.get("part") is None:
        return True
    path = parts / rec["part"]
    if not path.is_file():
        log(f"datagen: {path} is missing; redoing job {jid}")
        return False
    want = rec.get("sha256")
    got = sha256_file(path)
    if want != got:
        log(f"datagen: {path} does not match its checksum in the manifest (corrupt or foreign part); "
            f"redoing job {jid}")
        path.unlink(missing_ok=True)
        return False
    return True


def cleanup_parts(parts: Path):
    if parts.is_dir():
        for p in parts.iterdir():
            p.unlink(missing_ok=True)
        try:
            parts.rmdir()
        except OSError:
            pass


def traj_table(final: dict, jobs: dict) -> list:
    rows = []
    for (split, g), rec in sorted(final.items(), key=lambda kv: (SPLITS.index(kv[0][0]), kv[0][1])):
        fails = []
        for jid, j in jobs.items():
            for x in j["records"]:
                if x["split"] == split and x["index"] == g and not x["ok"]:
                    fails.append({"draw": x["draw"], "status": x["status"]})
        rows.append({"split": split, "index": g, "draw": rec["draw"], "ok": rec["ok"], "status": rec["status"],
                     "failed_draws": sorted(fails, key=lambda f: f["draw"]),
                     "solver_s_per_frame": rec.get("solver_s_per_frame")})
    return rows


def summary(man: dict) -> dict:
    rows = man.get("trajectories", [])
    return {"kept": sum(1 for r in rows if r["ok"]), "left_out": [r for r in rows if not r["ok"]],
            "redrawn": sum(1 for r in rows if r["ok"] and r["draw"] > 0)}
