"""``datagen generate``: run a sweep in solver batches, crash-safe and resumable, optionally sharded.

How a run is organised (every step is a pure function of the sweep config, so an interrupted,
resumed or sharded run produces the same trajectories and arrays as one uninterrupted run):

* **Jobs.** Per split, sweep indices are cut into batches of ``batch_size`` in order; batch
  ``k`` (counted over train, valid, test) belongs to shard ``k mod N``. Job ``<split>-<b>-d0``
  runs batch ``b`` in one solver pass. Scenes found unstable (``res.status``, or more than
  ``unstable.max_capped_steps`` steps whose pressure solve hit ``solver.max_iterations``) are,
  with ``policy: redraw``, re-drawn (draw + 1: fresh sampler point and particle seed) and run
  together as job ``<split>-<b>-d1``, and so on up to ``max_redraws``; otherwise they are left
  out. Either way the manifest records every failed draw with its reason.
* **Parts.** A finished job writes its stable trajectories to ``parts/.<job>.h5.tmp``, fsyncs,
  renames it to ``parts/<job>.h5``, and only then records the job in ``manifest.json``
  (written atomically by rename). A job without a manifest record is re-run from scratch.
* **Assembly.** When every job is recorded, the split files are rebuilt from the parts in
  sweep-index order (each written to a temporary name and renamed), then ``metadata.json``,
  then the manifest is marked complete and the parts are removed. Split files therefore only
  ever hold complete trajectories, and assembly is idempotent.

``DATAGEN_CRASH_AT=<point>:<n>`` (testing only) SIGKILLs the process at the n-th pass through
a named point: ``part`` (part renamed, job not yet recorded), ``job`` (job recorded),
``split`` (a split file renamed), ``meta`` (metadata written, manifest not complete).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import signal
import sys
import time
import warnings
from pathlib import Path

import h5py
import numpy as np

from torchsph.schema import rest_volume, spacing, support_radius

from . import lagrangebench as lb
from .dataset import (SPLITS, atomic_write_text, compute_metadata, copy_trajectory, fsync_dir, fsync_file,
                      param_names_for, read_back, sha256_file)
from .errors import DatagenError
from .lock import LOCK_NAME, DirLock
from .sweep import Sweep

__all__ = ["generate", "merge", "shard_from_env", "parse_shard", "Interrupted"]

MANIFEST = "manifest.json"
MANIFEST_VERSION = 2  # 2: part checksums, the build in the config hash, wall-clock figures (timing)
_crash_counts: dict = {}


def _crash_point(name: str):
    spec = os.environ.get("DATAGEN_CRASH_AT")
    if not spec:
        return
    point, _, n = spec.partition(":")
    if point != name:
        return
    _crash_counts[name] = _crash_counts.get(name, 0) + 1
    if _crash_counts[name] == int(n or 1):
        os.kill(os.getpid(), signal.SIGKILL)


# ----------------------------------------------------------------------------- shards and dirs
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


def _ensure_writable(d: Path):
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


def _read_manifest(d: Path) -> dict | None:
    p = d / MANIFEST
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise DatagenError(f"{p}: unreadable manifest ({e}); remove the directory to start over") from None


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


# ----------------------------------------------------------------------------- jobs
def plan_batches(sweep: Sweep) -> list[tuple[str, int, list[int]]]:
    """All first-draw batches as (split, batch number, sweep indices), in global order."""
    out = []
    B = sweep.batch_size
    for split in SPLITS:
        n = sweep.totals[split]
        for b in range(math.ceil(n / B)):
            out.append((split, b, list(range(b * B, min(n, (b + 1) * B)))))
    return out


def _labels(sc, info: dict) -> dict:
    """datagen's own attributes of a trajectory group, beyond the scene's parameters
    (:func:`torchsph.schema.scene_attributes`): the sweep labels and the initial mixtures."""
    a = {f"alpha_init_{b}": [float(x) for x in fl.alpha] for b, fl in enumerate(sc.fluids)}
    a["held_out"] = int(info["held_out"])
    a["family"] = info["family"]
    a["draw"] = int(info["draw"])
    for k, v in info["values"].items():
        if k.startswith(("sweep:", "size_", "offset_", "radius_", "viscosity_")) and isinstance(v, (int, float)):
            a[k] = float(v)
    return a


def _isolate_invalid(scenes: list[dict]) -> dict:
    """Which scenes fail to build on their own (geometry errors found by the solver's sampler)."""
    import torch

    from torchsph.config import ConfigError
    from torchsph.scene import build_batch

    bad = {}
    for n, sc in enumerate(scenes):
        try:
            build_batch([sc], device="cpu", dtype=torch.float64)
        except ConfigError as e:
            bad[n] = f"invalid: {str(e)}"
    return bad


_WARNED: set = set()


class Interrupted(Exception):
    """SIGINT or SIGTERM ended a solver batch; the job is not recorded, so a resume redoes it."""


class _Capped:
    """Hook: per-scene count of steps whose incompressibility pass hit solver.max_iterations."""

    def __init__(self):
        self.count = None

    def on_step(self, sim, info):
        c = info.inc.capped.long()
        self.count = c if self.count is None else self.count + c


class _Progress:
    """Hook: ``report(k, n_frames, particle_steps, seconds)`` after every frame but the first."""

    def __init__(self, report, n_frames):
        self.report, self.n_frames, self.t0 = report, n_frames, time.perf_counter()

    def on_frame(self, sim, k):
        if k and self.report is not None:
            self.report(k, self.n_frames, sum(sim.layout.fluid_counts) * sim.steps, time.perf_counter() - self.t0)


def _make_simulator(scenes, device, dtype):
    from torchsph.api import Simulator

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sim = Simulator(scenes, device=device, dtype=dtype)
    for w in caught:  # material warnings (physics.md A5, §3.3b): once per kind and run, not once per batch
        kind = str(w.message).split(":")[0][:60]
        if kind not in _WARNED:
            _WARNED.add(kind)
            warnings.warn(f"{w.message} (first batch with it; later batches of this run are not reported)",
                          w.category, stacklevel=3)
    return sim


def run_job(sweep: Sweep, entries: list[tuple[str, int, int]], device: str, part_path: Path, on_frame=None):
    """Simulate one batch in one solver pass, streaming every trajectory to a temporary part file
    through the solver's own writer (:class:`torchsph.simulate.TrajectoryOutput`); the part is renamed
    into place only when the job is done and holds a stable trajectory.

    Returns (records, stats, part file name or None, its sha256 or None); one record
    {split, index, draw, status, ok[, solver_s_per_frame]} per entry (the wall time of the batch per
    simulated frame and trajectory, for the ok ones).
    """
    import torch

    from torchsph.api import ConfigError
    from torchsph.schema import n_frames as _n_frames
    from torchsph.simulate import TrajectoryOutput, run

    built = [sweep.scene(sp, g, d) for sp, g, d in entries]
    scenes = [s for s, _ in built]
    dtype = torch.float64 if sweep.dtype == "float64" else torch.float32
    invalid: dict = {}
    run_idx = list(range(len(scenes)))
    tmp = part_path.with_name(f".{part_path.name}.{os.getpid()}.tmp")
    res = capped = None
    for attempt in range(2):
        todo = [scenes[n] for n in run_idx]
        if not todo:
            break
        try:
            sim = _make_simulator(todo, device, dtype)
            out = TrajectoryOutput(tmp, sim, names=[f"{entries[n][0]}-{entries[n][1]:05d}" for n in run_idx],
                                   extra_attrs=[dict(_labels(*built[n]), split=entries[n][0],
                                                     sweep_index=int(entries[n][1])) for n in run_idx])
            capped = _Capped()
            progress = _Progress(on_frame, _n_frames(todo[0].t_end, todo[0].frame_dt))

            def final_attrs(sim_):
                """The stability verdict figures of each trajectory (wall-clock figures go to the manifest,
                so that two identical runs write identical files)."""
                return [{f"verdict_{k}": v for k, v in vd.items() if k != "status"} for vd in sim_.verdict()]
            out.final_attrs = final_attrs
            res = run(sim, hooks=[out, capped, progress])
            break
        except ConfigError as e:
            if attempt:
                raise DatagenError(f"solver refused the batch: {e}") from None
            invalid = _isolate_invalid(scenes)
            if not invalid:
                raise DatagenError(f"solver refused the batch: {e}") from None
            run_idx = [n for n in run_idx if n not in invalid]
        except ValueError as e:
            tmp.unlink(missing_ok=True)
            raise DatagenError(f"solver: {str(e).splitlines()[0]}") from None
    if res is not None and (res.interrupted or res.error):  # nothing of this job is kept: a resume redoes it
        tmp.unlink(missing_ok=True)
        if res.interrupted:
            raise Interrupted(res.interrupted)
        raise DatagenError(f"solver batch stopped: {res.error}")
    status = res.status if res is not None else []
    T = res.num_frames if res is not None else 0
    cap = capped.count.tolist() if capped is not None and capped.count is not None else [0] * len(run_idx)
    records, kept = [], []
    per_frame = (res.seconds / max(len(run_idx), 1) / max(T - 1, 1)) if res is not None else None
    for n, (sp, g, d) in enumerate(entries):
        rec = {"split": sp, "index": g, "draw": d}
        if n in invalid:
            rec.update(status=invalid[n], ok=False)
            records.append(rec)
            continue
        k = run_idx.index(n)
        st = status[k]
        if st == "ok" and cap[k] > sweep.max_capped_steps:
            st = (f"unstable: the pressure solve hit solver.max_iterations in {int(cap[k])} steps "
                  f"(allowed: unstable.max_capped_steps = {sweep.max_capped_steps})")
        expected = _n_frames(scenes[n].t_end, scenes[n].frame_dt)
        if st == "ok" and T != expected:
            st = f"unstable: only {T} of {expected} frames"
        rec.update(status=st, ok=st == "ok")
        if st == "ok":
            rec["solver_s_per_frame"] = per_frame
            kept.append(n)
        records.append(rec)
    seconds = res.seconds if res is not None else 0.0
    stats = {"seconds": seconds, "steps": res.steps if res is not None else 0,
             "particle_steps": (sum(sim.layout.fluid_counts) * res.steps) if res is not None else 0}
    part_name = digest = None
    if kept:
        fsync_file(tmp)
        digest = sha256_file(tmp)
        os.replace(tmp, part_path)
        fsync_dir(part_path.parent)
        part_name = part_path.name
    else:
        tmp.unlink(missing_ok=True)
    return records, stats, part_name, digest


# ----------------------------------------------------------------------------- generate
def _frame_scenes(sweep: Sweep) -> list[dict]:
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


def _base_metadata(sweep: Sweep, chash: str, build: dict) -> dict:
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
    base.update(lb.layout_metadata(lb.frame(_frame_scenes(sweep), R), R, sweep.particle_radius))
    return base


def _write_split(tmp: Path, split: str, items, fr: dict, R: float, n_max: int):
    """One split file in the LagrangeBench layout: ``items`` = [(source group, shift)] in order."""
    pad = lb.padding_positions(lb.padding_count([g for g, _ in items], n_max), fr["bounds"], fr["periodic"], R)
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = "torchsph-dataset"
        f.attrs["split"] = split
        f.attrs["version"] = lb.LAYOUT_VERSION
        for k, (g, shift) in enumerate(items):
            copy_trajectory(g, f, f"{k:05d}", shift, fr["offset"], n_max, pad)


def _particle_count(groups) -> int:
    """The one particle count of a dataset: the largest real count over all its trajectories."""
    return max((lb.real_count(g["particle_type"][()]) for g in groups), default=0)


def _final_entries(sweep: Sweep, jobs_done: dict, my_batches) -> dict:
    """(split, index) → the record that settles it (ok draw, or the last failed draw)."""
    out = {}
    for split, b, idx in my_batches:
        r = 0
        while True:
            jid = f"{split}-{b:05d}-d{r}"
            if jid not in jobs_done:
                return None
            for rec in jobs_done[jid]["records"]:
                out[(rec["split"], rec["index"])] = dict(rec, job=jid)
            retry = [rec for rec in jobs_done[jid]["records"] if not rec["ok"]]
            if not retry or sweep.policy != "redraw" or r >= sweep.max_redraws:
                break
            r += 1
    return out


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


def _build_diff(old: dict, new: dict):
    """The first (key, old, new) where two builds differ, or None."""
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            return k, old.get(k), new.get(k)
    return None


def _build_mismatch(what: str, old: dict | None, new: dict) -> str:
    """One line: which setting that changes bits differs from the one a run was started with."""
    if not old:
        return f"{what} was started by an older datagen that did not record its build (threads, versions); " \
               f"use a new --out"
    diff = _build_diff(old, new)
    if diff is None:
        return f"{what} has another config hash; use a new --out"
    k, a, b = diff
    how = _HOW.get(k, "use the same {k}").format(old=a, k=k)
    return f"{what} was started with {k} = {a!r} (this run: {b!r}); {how} so the arrays match, or use a new --out"


def _part_ok(parts: Path, jid: str, rec: dict, log) -> bool:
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
    _ensure_writable(d)
    build = build_info(dev, sweep.dtype)
    with DirLock(d, "generate"):
        summary = _generate_locked(sweep, d, i, n, dev, build, progress, log)
    if n > 1:
        _maybe_merge_shards(out, n, log)
    return summary


def _generate_locked(sweep: Sweep, d: Path, i: int, n: int, dev: str, build: dict, progress: bool, log) -> dict:
    chash = sweep.config_hash(build)
    man = _read_manifest(d)
    if man is None:
        stray = [p.name for p in d.iterdir() if not p.name.startswith(".")]
        if stray:
            raise DatagenError(f"output directory {d} is not empty and holds no datagen manifest ({stray[0]}, ...)")
        man = {"format": "torchsph-datagen-manifest", "version": MANIFEST_VERSION, "kind": "generate",
               "config_hash": chash, "sweep_hash": sweep.hash, "build": build,
               "sweep": sweep.canonical, "shard": [i, n], "device_type": dev.split(":")[0], "dtype": sweep.dtype,
               "jobs": {}, "complete": False}
        atomic_write_text(d / MANIFEST, json.dumps(man, indent=1))
    else:
        if man.get("kind") != "generate":
            raise DatagenError(f"{d} holds a {man.get('kind')!r} dataset, not a generate run; use a new --out")
        if man.get("sweep_hash", man.get("config_hash")) != sweep.hash:
            raise DatagenError(f"{d} was generated from a different sweep config (hash "
                               f"{man.get('sweep_hash', man.get('config_hash'))}, this one {sweep.hash}); "
                               f"use a new --out")
        if list(man.get("shard", [0, 1])) != [i, n]:
            raise DatagenError(f"{d} belongs to shard {man.get('shard')}, not {[i, n]}")
        if not man.get("complete") and man.get("config_hash") != chash:
            raise DatagenError(_build_mismatch(str(d), man.get("build"), build))
    parts = d / "parts"
    parts.mkdir(exist_ok=True)
    for p in list(parts.glob(".*.tmp")) + list(d.glob(".*.tmp")):  # left by a killed run (we hold the lock)
        p.unlink(missing_ok=True)
    all_batches = plan_batches(sweep)
    mine = [bt for k, bt in enumerate(all_batches) if k % n == i]
    total = sum(len(idx) for _, _, idx in mine)
    jobs = man["jobs"]
    if man.get("complete"):
        _cleanup_parts(parts)
        log(f"datagen: {d} is complete ({total} sweep points); nothing to do")
        return _summary(man)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="traj", desc=f"datagen {sweep.name}" + (f" [{i}/{n}]" if n > 1 else ""),
                   dynamic_ncols=True, file=sys.stderr)
    t_run, psteps = 0.0, 0

    def note(rec):
        if bar is not None:
            bar.write(f"  {rec['split']}/{rec['index']:05d} draw {rec['draw']}: {rec['status']}", file=sys.stderr)

    from torchsph.simulate import SignalGuard

    try:
        signals = SignalGuard(True).__enter__()  # SIGINT/SIGTERM between batches: stop after the recorded jobs
        for split, b, idx in mine:
            entries = [(split, g, 0) for g in idx]
            r = 0
            while entries:
                jid = f"{split}-{b:05d}-d{r}"
                rec = jobs.get(jid)
                if rec is not None and _part_ok(parts, jid, rec, log):
                    records = rec["records"]
                else:
                    def on_frame(k, nf, ps, el, done=psteps, spent=t_run):
                        if bar is not None and el > 0:
                            bar.set_postfix_str(f"{jid} frame {k}/{nf - 1}, "
                                                f"{(done + ps) / (spent + el) / 1e3:.0f}k particle-steps/s")
                    records, st, part, digest = run_job(sweep, entries, dev, parts / f"{jid}.h5", on_frame)
                    _crash_point("part")
                    jobs[jid] = {"records": records, "part": part, "sha256": digest, "seconds": st["seconds"],
                                 "steps": st["steps"]}
                    atomic_write_text(d / MANIFEST, json.dumps(man, indent=1))
                    _crash_point("job")
                    t_run += st["seconds"]
                    psteps += st["particle_steps"]
                    for x in records:
                        note(x)
                if signals.received:
                    raise Interrupted(signals.received)
                failed = [x for x in records if not x["ok"]]
                last = not failed or sweep.policy != "redraw" or r >= sweep.max_redraws
                settled = len(records) if last else len(records) - len(failed)
                if bar is not None:
                    bar.update(settled)
                    if t_run > 0:
                        bar.set_postfix_str(f"{psteps / t_run / 1e3:.0f}k particle-steps/s")
                if last:
                    break
                r += 1
                entries = [(x["split"], x["index"], x["draw"] + 1) for x in failed]
        if signals.received:
            raise Interrupted(signals.received)
    finally:
        signals.__exit__(None, None, None)
        if bar is not None:
            bar.close()
    final = _final_entries(sweep, jobs, mine)
    man["timing"] = _assemble(sweep, d, jobs, final, chash, build)
    _crash_point("meta")
    man["complete"] = True
    man["trajectories"] = _traj_table(final, jobs)
    atomic_write_text(d / MANIFEST, json.dumps(man, indent=1))
    _cleanup_parts(parts)
    summary = _summary(man)
    left = summary["left_out"]
    log(f"datagen: wrote {summary['kept']} trajectories to {d}" + (f"; {len(left)} left out: " +
        "; ".join(f"{x['split']}/{x['index']:05d} ({x['status']})" for x in left[:5]) if left else ""))
    return summary


def _cleanup_parts(parts: Path):
    if parts.is_dir():
        for p in parts.iterdir():
            p.unlink(missing_ok=True)
        try:
            parts.rmdir()
        except OSError:
            pass


def _traj_table(final: dict, jobs: dict) -> list:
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


def _summary(man: dict) -> dict:
    rows = man.get("trajectories", [])
    return {"kept": sum(1 for r in rows if r["ok"]), "left_out": [r for r in rows if not r["ok"]],
            "redrawn": sum(1 for r in rows if r["ok"] and r["draw"] > 0)}


def _assemble(sweep: Sweep, d: Path, jobs: dict, final: dict, chash: str, build: dict) -> dict:
    """Rebuild split files from the parts (sweep-index order, contiguous names), then metadata.

    Each split file is written under a temporary name of this process, read back chunk by chunk,
    then renamed into place. Returns the solver's wall time per frame of every group,
    {split: {group: seconds}}, for the manifest (never in the files: they stay bitwise reproducible).
    """
    parts = d / "parts"
    base = _base_metadata(sweep, chash, build)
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
        n_max = _particle_count([g for gs in groups.values() for g in gs])
        shift = [-x for x in fr["offset"]]  # parts hold scene coordinates
        for split in SPLITS:
            tmp = d / f".{split}.h5.{os.getpid()}.tmp"
            try:
                _write_split(tmp, split, [(g, shift) for g in groups[split]], fr, R, n_max)
                fsync_file(tmp)
                read_back(tmp, f"{split}.h5")
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            os.replace(tmp, d / f"{split}.h5")
            fsync_dir(d)
            _crash_point("split")
    finally:
        for h in handles.values():
            h.close()
    meta = compute_metadata(d, base)
    atomic_write_text(d / "metadata.json", json.dumps(meta, indent=2))
    return timing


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


# ----------------------------------------------------------------------------- merge
def _inputs_digest(dirs) -> str:
    """sha256 over the metadata and manifest of each input: a merge of the same finished inputs is the same."""
    h = hashlib.sha256()
    for p in dirs:
        h.update(str(Path(p).resolve()).encode())
        for name in ("metadata.json", MANIFEST):
            f = Path(p) / name
            h.update(f.read_bytes() if f.is_file() else b"-")
    return h.hexdigest()


def _maybe_merge_shards(out: Path, n: int, log):
    """The torchrun path: once every shard is complete, the shard that sees it merges them into ``out``.

    Two ranks that finish together both get here: the output's lock makes the second wait, and it then
    finds the merge of exactly these shards already in place and leaves it.
    """
    dirs = [shard_dir(out, k, n) for k in range(n)]
    for dd in dirs:
        m = _read_manifest(dd) if dd.is_dir() else None
        if m is None or not m.get("complete"):
            log(f"datagen: shard done; {out} is merged when all {n} shards have finished "
                f"(or run: datagen merge {out}/shard-*-of-{n:03d} --out {out})")
            return
    with DirLock(out, "merge", wait=True):
        m = _read_manifest(out)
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
    from .dataset import read_metadata

    log = log or (lambda msg: print(msg, file=sys.stderr))
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise DatagenError("merge: give at least one dataset directory")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatagenError(f"merge: --out {out} exists and is not a directory")
    metas = []
    for p in inputs:
        if not p.is_dir():
            raise DatagenError(f"merge: {p}: no such directory")
        if p.resolve() == out.resolve():
            raise DatagenError(f"merge: {p} is also the output")
        m = _read_manifest(p)
        if m is not None and not m.get("complete", True):
            raise DatagenError(f"merge: {p} is an unfinished {m.get('kind', 'datagen')} run; finish it first "
                               f"(rerun the same command)")
        metas.append(read_metadata(p))
    m0 = metas[0]
    for p, m in zip(inputs[1:], metas[1:]):
        for k in ("dim", "dt", "write_every", "num_phases", "phase_names", "param_names", "particle_radius",
                  "periodic_boundary_conditions", "default_connectivity_radius"):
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
                diff = _build_diff(m0.get("build") or {}, m.get("build") or {})
                k, a, b = diff if diff is not None else ("config_hash", m0.get("config_hash"), m.get("config_hash"))
                raise DatagenError(f"merge: {p} and {inputs[0]} hold the same sweep generated with {k} = {b!r} and "
                                   f"{a!r}: their trajectories would not match one run; regenerate one of them with "
                                   f"the same {k}")
    split_items = {}
    for split in SPLITS:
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
        split_items[split] = items
    created = not out.exists()
    _ensure_writable(out)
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


def _merge_locked(inputs, metas, frames, split_items, same_sweep, out: Path, tmps: dict, allow_shard_dirs,
                  overwrite) -> dict:
    existing = _read_manifest(out)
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
    m0 = metas[0]
    # one container frame holding every input's bounds; one particle count for every trajectory
    if all(fr == frames[0] for fr in frames):  # shards of one sweep: their frame, bit for bit
        fr_out = frames[0]
    else:
        lo = np.min([fr["offset"] for fr in frames], axis=0)
        hi = np.max([np.asarray(fr["offset"]) + np.asarray(fr["bounds"])[:, 1] for fr in frames], axis=0)
        fr_out = {"offset": [float(x) for x in lo], "bounds": [[0.0, float(h - l)] for l, h in zip(lo, hi)],
                  "periodic": frames[0]["periodic"]}
    R = float(m0["default_connectivity_radius"])
    timing_in = {}
    for p in inputs:
        m = _read_manifest(p) or {}
        timing_in[p] = m.get("timing") or {}
    timing = {}
    handles = {}
    try:
        for p in inputs:
            for split in SPLITS:
                if (p / f"{split}.h5").is_file():
                    handles[(p, split)] = h5py.File(p / f"{split}.h5", "r")
        try:
            n_max = _particle_count([handles[(p, split)][name] for split in SPLITS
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
                _write_split(tmp, split, [(handles[(p, split)][name], shift[p]) for _, p, name in items],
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
    base = {k: v for k, v in m0.items() if not k.startswith(("vel_", "acc_", "param_mean", "param_std", "alpha_",
                                                             "num_trajs", "sequence_length", "num_particles"))}
    base.update(lb.layout_metadata(fr_out, R, float(m0["particle_radius"])))
    if not same_sweep:
        base["config_hash"] = base["sweep_hash"] = None
        base["name"] = "+".join(str(m.get("name", "")) for m in metas)
    meta = compute_metadata(out, base, files=tmps)
    man = {"format": "torchsph-datagen-manifest", "version": MANIFEST_VERSION, "kind": "merge",
           "merged_from": [str(p) for p in inputs], "config_hash": base.get("config_hash"),
           "sweep_hash": base.get("sweep_hash"), "inputs_sha256": _inputs_digest(inputs), "complete": False}
    atomic_write_text(out / MANIFEST, json.dumps(man, indent=1))  # unfinished until every file is in place
    for split in SPLITS:
        os.replace(tmps.pop(split), out / f"{split}.h5")
    fsync_dir(out)
    atomic_write_text(out / "metadata.json", json.dumps(meta, indent=2))
    man.update(complete=True, timing=timing)
    atomic_write_text(out / MANIFEST, json.dumps(man, indent=1))
    return meta


def _find_unreadable(items) -> str | None:
    """'DIR/split.h5:GROUP/dataset' of the first input dataset that cannot be read back, or None."""
    for p, split, name in items:
        try:
            read_back(p / f"{split}.h5", f"{split}.h5", group=name)
        except DatagenError:
            return f"{p / f'{split}.h5'}:{name}"
    return None
