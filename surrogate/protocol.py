"""The one speed protocol of the surrogate against the solver (``surrogate evaluate``,
``surrogate rollout --scene --compare``, ``benchmarks/surrogate_speed.py``).

Both sides produce the **same output frames of the same scenes on the same device**:

* start frame ``c = history`` (the last frame of the surrogate's input window); the timed work
  is the ``num_frames`` frames c+1 … c+num_frames;
* **solver**: the scenes' resolved YAML (a dataset group's ``config`` attribute, a sweep's scene,
  or the user's scene), re-run now through :mod:`torchsph.api` (``Simulator`` + ``run``) from
  t = 0; the clock is read at frame c and at frame c + num_frames (device synchronised), so the
  set-up, the settle block and the first c frames are its warm-up and are excluded; copying
  frames to the host for the comparison (when asked for) is excluded too. Recorded run times
  (datagen's ``solver_s_per_frame``) are never used;
* **surrogate**: the same scenes from the same input window (frames 0 … c), one untimed
  warm-up step, then ``num_frames`` autoregressive steps timed with the device synchronised;
  each step includes its neighbour search (radius graph and nearest-wall search);
* **batching** is the same on both sides and reported twice: ``single`` (every scene alone,
  one solver batch and one graph per scene) and ``batch`` (B scenes together, as datagen runs
  them: one solver batch of B scenes, one graph of B scenes with a batch vector);
* figures: seconds per output frame (of the whole batch), seconds per scene-frame and
  particle-frames per second, counting fluid particles (the particles both sides move; walls
  are kinematic on both), and speedup = solver seconds / surrogate seconds.
"""
from __future__ import annotations

import time
import warnings

import numpy as np
import torch

from .errors import SurrogateError
from .model import rollout

__all__ = ["solver_run", "time_surrogate", "speed_entry", "params_of_scene", "resolve_scenes"]


_WARNED: set = set()


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def resolve_scenes(config_yaml_or_scenes, name: str = "") -> list:
    """Resolved torchsph scenes from YAML text, a mapping, a path or already resolved scenes;
    one-line SurrogateError on a scene the solver refuses."""
    from torchsph.api import ConfigError, load_config

    if isinstance(config_yaml_or_scenes, list) and config_yaml_or_scenes and \
            hasattr(config_yaml_or_scenes[0], "to_dict"):
        return config_yaml_or_scenes
    src = config_yaml_or_scenes
    if isinstance(src, str) and "\n" in src:
        import yaml

        src = yaml.safe_load(src)
    try:
        return load_config(src)
    except ConfigError as exc:
        raise SurrogateError(f"{name + ': ' if name else ''}{str(exc).splitlines()[0]}") from None


def solver_run(scenes: list, start_frame: int, num_frames: int, device="cpu",
               dtype=torch.float32, collect: bool = False, name: str = "",
               keep_going: bool = False, frame: dict | None = None) -> dict:
    """Run the solver on one batch of resolved scenes for frames 0 … start_frame + num_frames.

    Returns ``{"seconds": wall time of frames start_frame+1 … start_frame+num_frames (host copies
    excluded; None if the run stopped before), "frames": [per frame: [per scene (position (N, D),
    alpha (N, K)) numpy]] if collect, "particle_type": [per scene (N,)], "fluid_counts": [...],
    "walls": the Simulator's walls, "boundary_counts": [...], "frame_dt": ..., "status": [...],
    "num_frames": frames run, "capped_steps": [per scene: steps whose pressure solve hit
    solver.max_iterations] (with ``keep_going``), "left": [per scene: why its fluid left the container
    ``frame`` (a dataset's, :func:`datagen.assemble.container_frame`), or None] (with ``frame``)}``.
    Raises a one-line SurrogateError if a scene fails before the last frame, unless ``keep_going``:
    then a failed scene is frozen by the solver while the others run on, and the caller judges the
    statuses (:func:`surrogate.truth.sweep_trajectories` applies the sweep's ``unstable`` policy).
    """
    from torchsph.api import Simulator, run

    if not scenes:
        raise SurrogateError("no scene to run")
    frame_dt = float(scenes[0].frame_dt)
    end = int(start_frame) + int(num_frames)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sim = Simulator(scenes, device=device, dtype=dtype)
        for w in caught:  # material warnings (physics.md A5): once per kind and process, not once per run
            kind = str(w.message).split(":")[0][:60]
            if kind not in _WARNED:
                _WARNED.add(kind)
                warnings.warn(f"{w.message} (first run with it; later runs are not reported)", w.category,
                              stacklevel=2)
    except Exception as exc:  # noqa: BLE001 - a scene the solver cannot build is bad input here
        raise SurrogateError(f"solver cannot start {name or 'the scene'}: "
                             f"{(str(exc).splitlines() or [type(exc).__name__])[0][:200]}") from None
    stamps: dict = {}
    frames: list = []
    excluded = 0.0

    def on_frame(k, s):
        nonlocal excluded
        _sync(device)
        now = time.perf_counter()
        stamps[k] = now
        if collect:
            arrs = s.frame_arrays()
            frames.append([(a["position"], a["alpha"]) for a in arrs])
            if start_frame <= k < end:
                excluded += time.perf_counter() - now

    hooks = []
    if keep_going:
        from datagen.jobs import CappedSteps

        hooks.append(CappedSteps())
    bounds = None
    if frame is not None:
        from datagen.jobs import FrameBounds

        bounds = FrameBounds(frame, sim.num_scenes)
        hooks.append(bounds)
    res = run(sim, t_end=end * frame_dt, frame_dt=frame_dt, on_frame=on_frame, hooks=hooks)
    bad = [st for st in res.status if st != "ok"]
    if not keep_going and (res.num_frames < end + 1 or bad):
        why = bad[0] if bad else f"stopped after {res.num_frames} of {end + 1} frames"
        raise SurrogateError(f"solver run of {name or 'the scene'} failed: {why}")
    lay = sim.layout
    capped = hooks[0].count if keep_going else None
    seconds = stamps[end] - stamps[start_frame] - excluded if end in stamps and start_frame in stamps else None
    return {"seconds": seconds, "frames": frames, "num_frames": res.num_frames,
            "capped_steps": capped.tolist() if capped is not None else [0] * sim.num_scenes,
            "particle_type": [np.asarray(p, np.int64) for p in sim.particle_types()],
            "fluid_counts": list(lay.fluid_counts), "boundary_counts": list(lay.boundary_counts),
            "walls": sim.walls, "frame_dt": frame_dt, "status": list(res.status),
            "num_scenes": sim.num_scenes, "left": bounds.left if bounds is not None else [None] * sim.num_scenes}


def kinematic_positions(walls, boundary_counts, frame_dt: float, num_frames: int) -> list:
    """Per scene (T, N_b, D) prescribed wall positions at frames 0 … num_frames−1 (the solver's
    own wall motion, ``Walls.state_at``): the kinematic particles of a surrogate rollout that has
    no solver frames beyond its input window."""
    xs = [walls.state_at(k * frame_dt).x.detach().cpu().float().numpy() for k in range(num_frames)]
    out, bo = [], 0
    for nb in boundary_counts:
        out.append(np.stack([x[bo:bo + nb] for x in xs]))
        bo += nb
    return out


def params_of_scene(scene, param_names: list) -> list:
    """The dataset parameter vector of a resolved scene (:func:`torchsph.schema.scene_attributes`)."""
    from torchsph.schema import scene_attributes

    a = scene_attributes(scene)
    missing = [p for p in param_names if p not in a]
    if missing:
        raise SurrogateError(f"scene {scene.name!r} has no parameter {missing[0]!r} the checkpoint "
                             f"conditions on")
    return [float(a[p]) for p in param_names]


def time_surrogate(model, trajs: list[dict], num_frames: int, device="cpu",
                   batched: bool = False) -> float:
    """Seconds of ``num_frames`` surrogate steps on ``trajs`` (dicts with ``position (N, T, D)``,
    ``alpha (N, T, K)``, ``particle_type (N,)``, ``params (P,)`` tensors, T ≥ history + 1 +
    num_frames for the kinematic rows), after one untimed warm-up step; all scenes in one graph
    when ``batched``, else each alone (the sum)."""
    c1 = model.history + 1

    def one(items):
        pos = torch.cat([t["position"][:, :c1 + num_frames] for t in items]).to(device)
        al = torch.cat([t["alpha"][:, :c1 + num_frames] for t in items]).to(device)
        pt = torch.cat([t["particle_type"] for t in items]).to(device)
        par = torch.stack([t["params"] for t in items]).to(device)
        batch = None
        if len(items) > 1:
            batch = torch.cat([torch.full((t["position"].shape[0],), b, dtype=torch.long)
                               for b, t in enumerate(items)]).to(device)
        with torch.no_grad():
            model.step(pos[:, :c1], al[:, c1 - 1], pt, batch, par)
        _sync(device)
        t0 = time.perf_counter()
        rollout(model, pos, al, pt, batch, par, num_frames)
        _sync(device)
        return time.perf_counter() - t0

    return one(trajs) if batched else sum(one([t]) for t in trajs)


def speed_entry(mode: str, keys: list, fluid: list, num_frames: int, start_frame: int,
                solver_s, surrogate_s, device) -> dict:
    """One row of the speed table (module docstring). ``solver_s`` / ``surrogate_s``: the seconds of one
    timing or of several interleaved repeats (lists, repeat r of both sides paired): the figures are the
    medians, ``speedup`` the median of the paired ratios, with their range over the repeats."""
    S = len(keys)
    pf = float(sum(fluid)) * num_frames
    sol = [float(x) for x in (solver_s if isinstance(solver_s, (list, tuple)) else [solver_s])]
    sur = [float(x) for x in (surrogate_s if isinstance(surrogate_s, (list, tuple)) else [surrogate_s])]
    if len(sol) != len(sur):
        raise ValueError(f"{len(sol)} solver timings for {len(sur)} surrogate timings")
    ratios = [a / b for a, b in zip(sol, sur) if b > 0]

    def side(xs):
        sec = float(np.median(xs))
        return {"seconds": sec, "seconds_min": min(xs), "seconds_max": max(xs), "seconds_repeats": xs,
                "s_per_frame": sec / num_frames / (S if mode == "single" else 1),
                "s_per_scene_frame": sec / (num_frames * S),
                "particle_frames_per_s": pf / sec if sec > 0 else None}
    return {"mode": mode, "scenes": list(keys), "num_scenes": S, "start_frame": int(start_frame),
            "frames": int(num_frames), "fluid_particles": int(sum(fluid)), "device": str(device),
            "repeats": len(sol), "solver": side(sol), "surrogate": side(sur),
            "speedup": float(np.median(ratios)) if ratios else None,
            "speedup_min": min(ratios) if ratios else None, "speedup_max": max(ratios) if ratios else None,
            "speedup_repeats": ratios}


def batch_size_of(data_root, default: int = 4) -> int:
    """The datagen batch size a dataset was generated with (its manifest's sweep), else ``default``."""
    import json
    from pathlib import Path

    p = Path(data_root) / "manifest.json"
    try:
        return int(json.loads(p.read_text())["sweep"]["batch_size"])
    except Exception:  # noqa: BLE001 - a dataset without manifest: the caller's default
        return int(default)
