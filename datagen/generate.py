"""``datagen generate``: run a sweep in solver batches, crash-safe and resumable, optionally sharded.

How a run is organised (every step is a pure function of the sweep config, so an interrupted,
resumed or sharded run produces the same trajectories and arrays as one uninterrupted run):

* **Jobs** (:mod:`datagen.plan`, :mod:`datagen.jobs`). Per split, sweep indices are cut into batches of
  ``batch_size`` in order; batch ``k`` (counted over train, valid, test) belongs to shard ``k mod N``.
  Job ``<split>-<b>-d0`` runs batch ``b`` in one solver pass. Scenes found unstable (``res.status``, or
  more than ``unstable.max_capped_steps`` steps whose pressure solve hit ``solver.max_iterations``) are,
  with ``policy: redraw``, re-drawn (draw + 1: fresh sampler point and particle seed) and run
  together as job ``<split>-<b>-d1``, and so on up to ``max_redraws``; otherwise they are left
  out. Either way the manifest records every failed draw with its reason.
* **Parts** (:mod:`datagen.manifest`). A finished job writes its stable trajectories to
  ``parts/.<job>.h5.tmp``, fsyncs, renames it to ``parts/<job>.h5``, and only then records the job in
  ``manifest.json`` (written atomically by rename). A job without a manifest record is re-run from scratch.
* **Assembly** (:mod:`datagen.assemble`). When every job is recorded, the split files are rebuilt from
  the parts in sweep-index order (each written to a temporary name and renamed), then ``metadata.json``,
  then the manifest is marked complete and the parts are removed. Split files therefore only
  ever hold complete trajectories, and assembly is idempotent.
* **Shards** (:mod:`datagen.shards`, :mod:`datagen.merge`): with several shards, the last one to finish
  merges them into ``out``.

A run announces each of these steps to the observers of :mod:`datagen.events` (the progress bar is one).
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from .assemble import assemble
from .errors import DatagenError
from .events import emit, observing
from .jobs import Interrupted, run_job
from .lock import DirLock
from .manifest import (build_info, cleanup_parts, open_generate_manifest, part_ok, summary, traj_table,
                       write_manifest)
from .merge import maybe_merge_shards, merge
from .plan import final_entries, job_id, last_draw, plan_batches
from .shards import ensure_writable, parse_shard, shard_dir, shard_from_env
from .sweep import Sweep

__all__ = ["generate", "merge", "shard_from_env", "parse_shard", "Interrupted", "build_info", "plan_batches",
           "run_job"]


def _resolve_device(device: str, sharded: bool):
    import torch

    dev = device or "cpu"
    if dev.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DatagenError(f"--device {dev}: CUDA is not available on this machine")
        if dev == "cuda" and sharded and "LOCAL_RANK" in os.environ:
            dev = f"cuda:{int(os.environ['LOCAL_RANK'])}"
    elif dev != "cpu":
        raise DatagenError(f"--device {dev!r}: expected cpu, cuda or cuda:N")
    return dev


def generate(config, out, *, device="cpu", shard: tuple[int, int] | None = None, sweep_set=(), scene_set=(),
             progress=True, log=None) -> dict:
    """Run (or resume) a sweep into ``out``; returns a summary dict.

    The shard folder is locked for the whole run (:mod:`datagen.lock`): a second run into it stops with
    "in use by pid N". With several shards, the last one to finish merges them into ``out``.
    """
    from .sweep import load_sweep

    log = log or (lambda msg: print(msg, file=sys.stderr))
    raw, base_dir = _load_raw(config)
    raw = _apply_sets(raw, sweep_set, scene_set)
    sweep = load_sweep(raw, base_dir=base_dir)
    env_shard = shard_from_env()
    i, n = shard if shard is not None else (env_shard or (0, 1))
    out = Path(out)
    if isinstance(config, (str, Path)) and out.resolve() == Path(config).resolve():
        raise DatagenError(f"--out {out} is the sweep config itself; choose a dataset directory")
    d = shard_dir(out, i, n)
    dev = _resolve_device(device, n > 1)
    ensure_writable(d)
    build = build_info(dev, sweep.dtype)
    with DirLock(d, "generate"):
        result = _generate_locked(sweep, d, i, n, dev, build, progress, log)
    if n > 1:
        maybe_merge_shards(out, n, log)
    return result


def _generate_locked(sweep: Sweep, d: Path, i: int, n: int, dev: str, build: dict, progress: bool, log) -> dict:
    chash = sweep.config_hash(build)
    man = open_generate_manifest(d, sweep, chash, build, (i, n), dev)
    parts = d / "parts"
    parts.mkdir(exist_ok=True)
    for p in list(parts.glob(".*.tmp")) + list(d.glob(".*.tmp")):  # left by a killed run (we hold the lock)
        p.unlink(missing_ok=True)
    mine = [bt for k, bt in enumerate(plan_batches(sweep)) if k % n == i]
    total = sum(len(idx) for _, _, idx in mine)
    if man.get("complete"):
        cleanup_parts(parts)
        log(f"datagen: {d} is complete ({total} sweep points); nothing to do")
        return summary(man)
    bar = _Bar(total, f"datagen {sweep.name}" + (f" [{i}/{n}]" if n > 1 else "")) if progress else None
    with observing(bar):
        _Run(sweep, d, man, dev, log, bar).batches(mine)
    final = final_entries(sweep, man["jobs"], mine)
    man["timing"] = assemble(sweep, d, man["jobs"], final, chash, build)
    emit("meta")
    man["complete"] = True
    man["trajectories"] = traj_table(final, man["jobs"])
    write_manifest(d, man)
    cleanup_parts(parts)
    result = summary(man)
    left = result["left_out"]
    log(f"datagen: wrote {result['kept']} trajectories to {d}" + (f"; {len(left)} left out: " +
        "; ".join(f"{x['split']}/{x['index']:05d} ({x['status']})" for x in left[:5]) if left else ""))
    return result


@dataclass
class _Run:
    """The jobs of one shard run: each batch's draws, run now or taken from the manifest on resume."""

    sweep: Sweep
    d: Path
    man: dict
    dev: str
    log: Callable
    bar: Optional["_Bar"]

    def batches(self, mine: list):
        """Every batch of this shard; SIGINT/SIGTERM between batches stops after the recorded jobs."""
        from torchsph.simulate import SignalGuard

        try:
            signals = SignalGuard(True).__enter__()
            for split, b, idx in mine:
                self.batch(split, b, idx, signals)
            if signals.received:
                raise Interrupted(signals.received)
        finally:
            signals.__exit__(None, None, None)
            if self.bar is not None:
                self.bar.close()

    def batch(self, split: str, b: int, idx: list, signals):
        """Batch ``b`` of ``split``: draw 0 of every point, then the redraws of the failed ones."""
        entries = [(split, g, 0) for g in idx]
        r = 0
        while entries:
            jid = job_id(split, b, r)
            rec = self.man["jobs"].get(jid)
            if rec is not None and part_ok(self.d / "parts", jid, rec, self.log):
                records = rec["records"]
            else:
                records = self.job(jid, entries)
            if signals.received:
                raise Interrupted(signals.received)
            failed = [x for x in records if not x["ok"]]
            last = last_draw(self.sweep, records, r)
            emit("settled", job=jid, count=len(records) if last else len(records) - len(failed))
            if last:
                break
            r += 1
            entries = [(x["split"], x["index"], x["draw"] + 1) for x in failed]

    def job(self, jid: str, entries: list) -> list:
        """Run one job, then record it in the manifest (its part is in place first)."""
        on_frame = self.bar.frame_reporter(jid) if self.bar is not None else None
        records, st, part, digest = run_job(self.sweep, entries, self.dev, self.d / "parts" / f"{jid}.h5", on_frame)
        emit("part", job=jid)
        self.man["jobs"][jid] = {"records": records, "part": part, "sha256": digest, "seconds": st["seconds"],
                                 "steps": st["steps"]}
        write_manifest(self.d, self.man)
        emit("job", job=jid, records=records, stats=st)
        return records


class _Bar:
    """The progress bar (an observer of :mod:`datagen.events`): sweep points settled, each new record's
    status, and the solver's particle-steps per second."""

    def __init__(self, total: int, desc: str):
        from tqdm import tqdm

        self.tqdm = tqdm(total=total, unit="traj", desc=desc, dynamic_ncols=True, file=sys.stderr)
        self.t_run, self.psteps = 0.0, 0

    def __call__(self, event: str, **info):
        if event == "job":
            self.t_run += info["stats"]["seconds"]
            self.psteps += info["stats"]["particle_steps"]
            for x in info["records"]:
                self.tqdm.write(f"  {x['split']}/{x['index']:05d} draw {x['draw']}: {x['status']}", file=sys.stderr)
        elif event == "settled":
            self.tqdm.update(info["count"])
            if self.t_run > 0:
                self.tqdm.set_postfix_str(f"{self.psteps / self.t_run / 1e3:.0f}k particle-steps/s")

    def frame_reporter(self, jid: str) -> Callable:
        """The per-frame callback of job ``jid`` (:func:`datagen.jobs.run_job`'s ``on_frame``)."""
        done, spent = self.psteps, self.t_run

        def on_frame(k, nf, ps, el):
            if el > 0:
                self.tqdm.set_postfix_str(f"{jid} frame {k}/{nf - 1}, "
                                          f"{(done + ps) / (spent + el) / 1e3:.0f}k particle-steps/s")
        return on_frame

    def close(self):
        self.tqdm.close()


def _load_raw(config):
    if isinstance(config, dict):
        return config, None
    from .sweep import read_sweep_yaml

    return read_sweep_yaml(config), Path(config).parent


def _apply_sets(raw: dict, sweep_set, scene_set) -> dict:
    """``--set`` edits the sweep mapping; ``--scene-set`` is appended to every family's ``set``."""
    import copy

    from torchsph.config import ConfigError, apply_overrides

    raw = copy.deepcopy(raw)
    if sweep_set:
        try:
            raw = apply_overrides(raw, list(sweep_set))
        except ConfigError as e:
            raise DatagenError(str(e).replace("config error", "sweep error")) from None
    if scene_set:
        fams = raw.get("families")
        for fr in (fams if isinstance(fams, list) else [raw]):
            if isinstance(fr, dict):
                fr["set"] = list(fr.get("set") or []) + list(scene_set)
    return raw
