"""One job: a batch of sweep points simulated in one solver pass, written to a part file.

The job streams every trajectory to a temporary part file through the solver's own writer
(:class:`torchsph.simulate.TrajectoryOutput`). A scene is unstable when ``res.status`` says so, when
more than ``unstable.max_capped_steps`` steps hit ``solver.max_iterations`` in the pressure solve, or
when its run stops short. A scene whose fluid leaves the dataset's container frame (a splash over a tank
wall: the bounds of ``metadata.json``, which LagrangeBench's neighbour search and ``datagen validate``
need every particle inside) is left out as well, and redrawn under ``policy: redraw``, like an unstable
one. Scenes that fail to build alone are recorded as invalid. When the job holds
a stable trajectory, the part is fsynced and renamed into place; nothing of an interrupted job is kept.
"""
from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

from .assemble import container_frame
from .dataset import fsync_dir, fsync_file, sha256_file
from .errors import DatagenError
from .sweep import Sweep

__all__ = ["Interrupted", "run_job", "CappedSteps", "FrameBounds", "scene_verdict"]

_WARNED: set = set()


class Interrupted(Exception):
    """SIGINT or SIGTERM ended a solver batch; the job is not recorded, so a resume redoes it."""


def _labels(sc, info: dict) -> dict:
    """datagen's own attributes of a trajectory group, beyond the scene's parameters
    (:func:`torchsph.schema.scene_attributes`): the sweep labels and the initial mixtures."""
    a = {f"alpha_init_{b}": [float(x) for x in fl.alpha] for b, fl in enumerate(sc.fluids)}
    a["held_out"] = int(info["held_out"])
    a["held_out_band"] = str(info.get("band") or "")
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


class CappedSteps:
    """Hook: per-scene count of steps whose incompressibility pass hit solver.max_iterations."""

    def __init__(self):
        self.count = None

    def on_step(self, sim, info):
        c = info.inc.capped.long()
        self.count = c if self.count is None else self.count + c


class FrameBounds:
    """Hook: per scene, the first written frame with a fluid particle outside the container frame
    ``[offset, offset + bounds]`` (:func:`datagen.assemble.container_frame`), as a one-line reason, or None.

    Only the frames are checked (what the dataset stores), one host read per frame, on the fluid rows that
    hold fluid (an emitter's parked rows do not count) and on the axes the frame does not wrap. The margin
    is half of ``datagen validate``'s tolerance (1e-5 of the extent). Not checked: wall particles (the
    static boxes make the frame; a moving wall that leaves it still fails ``validate``)."""

    def __init__(self, frame: dict, num_scenes: int):
        import torch

        lo = torch.tensor(frame["offset"], dtype=torch.float64)
        ext = torch.tensor([b[1] for b in frame["bounds"]], dtype=torch.float64)
        self.lo, self.hi, self.tol = lo, lo + ext, 0.5e-5 * ext
        self.periodic = torch.tensor(frame["periodic"], dtype=torch.bool)
        self.left = [None] * num_scenes

    def on_frame(self, sim, k):
        import torch

        f = sim.state.fluid
        x = f.x.detach().to("cpu", torch.float64)
        out = ((x < self.lo - self.tol) | (x > self.hi + self.tol)) & ~self.periodic
        if f.active is not None:
            out &= f.active.to("cpu").unsqueeze(1)
        if not bool(out.any()):
            return
        scene = f.scene.to("cpu")
        for n, a in out.nonzero().tolist():
            s = int(scene[n])
            if self.left[s] is None:
                self.left[s] = (f"a fluid particle left the dataset's bounds at frame {k}: {'xyz'[a]} = "
                                f"{float(x[n, a]):.4g} m, container frame [{float(self.lo[a]):.4g}, "
                                f"{float(self.hi[a]):.4g}] m")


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
                          w.category, stacklevel=4)
    return sim


def _final_attrs(sim):
    """The stability verdict figures of each trajectory (wall-clock figures go to the manifest, so that
    two identical runs write identical files)."""
    return [{f"verdict_{k}": v for k, v in vd.items() if k != "status"} for vd in sim.verdict()]


def run_job(sweep: Sweep, entries: list[tuple[str, int, int]], device: str, part_path: Path, on_frame=None):
    """Simulate one batch in one solver pass, streaming every trajectory to a temporary part file
    through the solver's own writer (:class:`torchsph.simulate.TrajectoryOutput`); the part is renamed
    into place only when the job is done and holds a stable trajectory.

    Returns (records, stats, part file name or None, its sha256 or None); one record
    {split, index, draw, status, ok[, solver_s_per_frame]} per entry (the wall time of the batch per
    simulated frame and trajectory, for the ok ones).
    """
    built = [sweep.scene(sp, g, d) for sp, g, d in entries]
    tmp = part_path.with_name(f".{part_path.name}.{os.getpid()}.tmp")
    res, sim, checks, invalid, run_idx = _simulate(sweep, entries, built, device, tmp, on_frame)
    if res is not None and (res.interrupted or res.error):  # nothing of this job is kept: a resume redoes it
        tmp.unlink(missing_ok=True)
        if res.interrupted:
            raise Interrupted(res.interrupted)
        raise DatagenError(f"solver batch stopped: {res.error}")
    records, kept = _records(sweep, entries, [s for s, _ in built], res, checks, invalid, run_idx)
    seconds = res.seconds if res is not None else 0.0
    stats = {"seconds": seconds, "steps": res.steps if res is not None else 0,
             "particle_steps": (sum(sim.layout.fluid_counts) * res.steps) if res is not None else 0}
    if not kept:
        tmp.unlink(missing_ok=True)
        return records, stats, None, None
    fsync_file(tmp)
    digest = sha256_file(tmp)
    os.replace(tmp, part_path)
    fsync_dir(part_path.parent)
    return records, stats, part_path.name, digest


def _simulate(sweep: Sweep, entries, built, device: str, tmp: Path, on_frame):
    """One solver pass over the batch, into ``tmp``; a batch the solver refuses is run again without the
    scenes that fail to build alone. Returns (result or None, simulator, (capped-step hook, frame-bounds hook)
    or (None, None), {entry: invalid status}, the entries that ran)."""
    from torchsph.api import ConfigError
    from torchsph.schema import n_frames as _n_frames
    from torchsph.simulate import TrajectoryOutput, run

    scenes = [s for s, _ in built]
    dtype = sweep.torch_dtype
    invalid: dict = {}
    run_idx = list(range(len(scenes)))
    res = capped = bounds = sim = None
    for attempt in range(2):
        todo = [scenes[n] for n in run_idx]
        if not todo:
            break
        try:
            sim = _make_simulator(todo, device, dtype)
            out = TrajectoryOutput(tmp, sim, names=[f"{entries[n][0]}-{entries[n][1]:05d}" for n in run_idx],
                                   extra_attrs=[dict(_labels(*built[n]), split=entries[n][0],
                                                     sweep_index=int(entries[n][1])) for n in run_idx])
            capped = CappedSteps()
            bounds = FrameBounds(container_frame(sweep), len(todo))
            progress = _Progress(on_frame, _n_frames(todo[0].t_end, todo[0].frame_dt))
            out.final_attrs = _final_attrs
            res = run(sim, hooks=[out, capped, bounds, progress])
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
    return res, sim, (capped, bounds), invalid, run_idx


def _records(sweep: Sweep, entries, scenes, res, checks, invalid: dict, run_idx: list):
    """One record per entry (its status: invalid, unstable or ok) and the entries kept (the ok ones)."""
    from torchsph.schema import n_frames as _n_frames

    status = res.status if res is not None else []
    T = res.num_frames if res is not None else 0
    capped, bounds = checks
    cap = capped.count.tolist() if capped is not None and capped.count is not None else [0] * len(run_idx)
    left = bounds.left if bounds is not None else [None] * len(run_idx)
    records, kept = [], []
    per_frame = (res.seconds / max(len(run_idx), 1) / max(T - 1, 1)) if res is not None else None
    for n, (sp, g, d) in enumerate(entries):
        rec = {"split": sp, "index": g, "draw": d}
        if n in invalid:
            rec.update(status=invalid[n], ok=False)
            records.append(rec)
            continue
        k = run_idx.index(n)
        st = scene_verdict(sweep, status[k], cap[k], T, _n_frames(scenes[n].t_end, scenes[n].frame_dt), left[k])
        rec.update(status=st, ok=st == "ok")
        if st == "ok":
            rec["solver_s_per_frame"] = per_frame
            kept.append(n)
        records.append(rec)
    return records, kept


def scene_verdict(sweep: Sweep, status: str, capped_steps: int, frames: int, expected: int,
                  left: str | None = None) -> str:
    """A scene's status: the solver's, unless too many steps hit solver.max_iterations, it stopped short, or
    (``left``, :class:`FrameBounds`' reason) its fluid left the container frame (datagen's rule; ``surrogate
    evaluate --sweep`` applies it to its fresh runs too)."""
    if status == "ok" and capped_steps > sweep.max_capped_steps:
        status = (f"unstable: the pressure solve hit solver.max_iterations in {int(capped_steps)} steps "
                  f"(allowed: unstable.max_capped_steps = {sweep.max_capped_steps})")
    if status == "ok" and frames != expected:
        status = f"unstable: only {frames} of {expected} frames"
    if status == "ok" and left:
        status = f"left out: {left}"
    return status
