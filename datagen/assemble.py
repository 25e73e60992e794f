"""Assembly: the dataset's split files and ``metadata.json``, built from the finished jobs' parts.

When every job is recorded, the split files are rebuilt from the parts in sweep-index order (each
written to a temporary name, read back chunk by chunk and renamed), then ``metadata.json``. Split files
therefore only ever hold complete trajectories, and assembly is idempotent. The container frame and
the one particle count of the dataset are :mod:`datagen.lagrangebench`'s; :func:`write_split` is shared
with :func:`datagen.merge.merge`.
"""
from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import h5py

from torchsph.schema import rest_volume, spacing, support_radius

from . import lagrangebench as lb
from .dataset import (SPLITS, atomic_write_text, compute_metadata, copy_trajectory, fsync_dir, fsync_file,
                      param_names_for, read_back)
from .events import emit
from .sweep import Sweep

__all__ = ["assemble", "base_metadata", "container_frame", "frame_scenes", "write_split", "particle_count"]

_FRAMES: dict = {}


def frame_scenes(sweep: Sweep) -> list[dict]:
    """The scenes that fix the dataset's container frame: each family's template, or, where a family
    sweeps a boundary, the domain or the periodicity, every scene it may draw (redraws too)."""
    out = []
    for f in sweep.families:
        geometric = any(v.name.startswith(("boundaries.", "domain.", "periodic."))
                        for v in f.vars)
        if not geometric:
            out.append(f.template)
            continue
        for split in SPLITS:
            for g, (fi, _) in enumerate(sweep.slots(split)):
                if fi == f.index:
                    out += [sweep.scene(split, g, d)[0] for d in range(sweep.max_redraws + 1)]
    return out


def container_frame(sweep: Sweep) -> dict:
    """The dataset's container frame (:func:`datagen.lagrangebench.frame` of :func:`frame_scenes`), once per
    sweep and process: the jobs check their particles against it while they run, and ``metadata.json``
    records it."""
    if sweep.hash not in _FRAMES:
        _FRAMES[sweep.hash] = lb.frame(frame_scenes(sweep), sweep.connectivity_factor * sweep.particle_radius)
    return copy.deepcopy(_FRAMES[sweep.hash])


def base_metadata(sweep: Sweep, chash: str, build: dict) -> dict:
    R = sweep.connectivity_factor * sweep.particle_radius
    base = {
        "format": "torchsph-dataset", "version": lb.LAYOUT_VERSION,
        "name": sweep.name, "config_hash": chash, "sweep_hash": sweep.hash, "build": build,
        "dim": sweep.dim, "dt": sweep.dt, "write_every": sweep.write_every, "frame_dt": sweep.frame_dt,
        "default_connectivity_radius": R,
        "particle_radius": sweep.particle_radius,
        "spacing": spacing(sweep.particle_radius), "support_radius": support_radius(sweep.particle_radius),
        "V0": rest_volume(sweep.particle_radius, sweep.dim, sweep.families[0].template["calibrate_V0"]),
        "method": sweep.families[0].template["method"],
        "num_phases": sweep.num_phases, "phase_names": sweep.phase_names,
        "param_names": param_names_for(sweep.num_phases),
    }
    base.update(lb.layout_metadata(container_frame(sweep), R, sweep.particle_radius))
    return base


def write_split(tmp: Path, split: str, items, fr: dict, R: float, n_max: int):
    """One split file in the LagrangeBench layout: ``items`` = [(source group, shift)] in order."""
    pad = lb.padding_positions(lb.padding_count([g for g, _ in items], n_max), fr["bounds"], fr["periodic"], R)
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = "torchsph-dataset"
        f.attrs["split"] = split
        f.attrs["version"] = lb.LAYOUT_VERSION
        for k, (g, shift) in enumerate(items):
            copy_trajectory(g, f, f"{k:05d}", shift, fr["offset"], n_max, pad)


def particle_count(groups) -> int:
    """The one particle count of a dataset: the largest real count over all its trajectories."""
    return max((lb.real_count(g["particle_type"][()]) for g in groups), default=0)


def assemble(sweep: Sweep, d: Path, jobs: dict, final: dict, chash: str, build: dict) -> dict:
    """Rebuild split files from the parts (sweep-index order, contiguous names), then metadata.

    Each split file is written under a temporary name of this process, read back chunk by chunk,
    then renamed into place. Returns the solver's wall time per frame of every group,
    {split: {group: seconds}}, for the manifest (never in the files: they stay bitwise reproducible).
    """
    parts = d / "parts"
    base = base_metadata(sweep, chash, build)
    fr = lb.frame_of_metadata(base)
    R = float(base["default_connectivity_radius"])
    handles = {}
    timing = {}
    try:
        groups = {}
        for split in SPLITS:
            keys = sorted(g for (sp, g), rec in final.items() if sp == split and rec["ok"])
            for g in keys:
                part = jobs[final[(split, g)]["job"]]["part"]
                if part not in handles:
                    handles[part] = h5py.File(parts / part, "r")
            groups[split] = [handles[jobs[final[(split, g)]["job"]]["part"]][f"{split}-{g:05d}"] for g in keys]
            timing[split] = {f"{k:05d}": final[(split, g)].get("solver_s_per_frame") for k, g in enumerate(keys)}
        n_max = particle_count([g for gs in groups.values() for g in gs])
        shift = [-x for x in fr["offset"]]  # parts hold scene coordinates
        for split in SPLITS:
            tmp = d / f".{split}.h5.{os.getpid()}.tmp"
            try:
                write_split(tmp, split, [(g, shift) for g in groups[split]], fr, R, n_max)
                fsync_file(tmp)
                read_back(tmp, f"{split}.h5")
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            os.replace(tmp, d / f"{split}.h5")
            fsync_dir(d)
            emit("split", split=split)
    finally:
        for h in handles.values():
            h.close()
    meta = compute_metadata(d, base)
    atomic_write_text(d / "metadata.json", json.dumps(meta, indent=2))
    return timing
