"""Ground truth for ``surrogate evaluate`` and ``surrogate rollout``: trajectories as the dicts
:func:`surrogate.evaluate.predict` takes, from one of

* a dataset split (``--data DIR [--split test]``, :func:`dataset_trajectories`): the stored
  trajectories (container frame; written back in scene coordinates, stored + ``coordinate_offset``);
* a sweep (``--sweep SWEEP.yaml``, :func:`sweep_trajectories`): **fresh** solver rollouts of the
  sweep's scenes (datagen's scene builder, the solver re-run now, batched as datagen batches), made
  into trajectories by :func:`trajectories_from_solver`;
* one scene of the user's (``surrogate rollout --scene``): :mod:`surrogate.scene`.

A trajectory dict holds ``key``, ``family``, ``held_out``, ``band`` (the held-out band's name or None),
``attrs``, ``config`` (or ``scene``),
``position`` (N, T, D), ``alpha`` (N, T, K), ``particle_type``, ``params``, ``gravity``, ``num_rows``
(the row count LagrangeBench's metrics divide by), ``padded_rows``, ``offset``, ``frame_dt``, ``radius``,
``V0`` and ``dx``. ``num_rows`` is the trajectory's own rows (fluid and walls) whichever the source: a
stored split's trailing LagrangeBench padding (type −1 rows that make every trajectory of a dataset one
size) is a property of the dataset, not of the trajectory, and never enters a metric, so one trajectory
gets one ``mse_lb`` through ``--data`` and ``--sweep`` (``padded_rows`` records the stored row count).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import torch

from .data import TrajectoryFile, load_metadata
from .errors import SurrogateError
from .module import check_compatible
from .protocol import params_of_scene, solver_run

__all__ = ["dataset_trajectories", "sweep_trajectories", "trajectories_from_solver", "n_frames_of"]


def _info(module) -> dict:
    return module.hparams["dataset_info"]


def _gravity(attrs: dict, config: Optional[str], dim: int) -> np.ndarray:
    g = attrs.get("gravity")
    if g is None and config:
        import yaml

        g = (yaml.safe_load(config) or {}).get("gravity")
    g = np.zeros(dim) if g is None else np.asarray(g, np.float64).reshape(-1)
    if g.shape != (dim,):
        raise SurrogateError(f"gravity {g.tolist()} does not have {dim} components")
    return g


def dataset_trajectories(module, data, split: str = "test", select=None) -> tuple[dict, list]:
    """(metadata, trajectories) of a dataset split, as the dicts :func:`predict` takes."""
    meta = load_metadata(data)
    info = {"dim": int(meta["dim"]), "num_phases": int(meta["num_phases"]),
            "param_names": list(meta["param_names"])}
    check_compatible(_info(module), info)
    tf = TrajectoryFile(Path(data) / f"{split}.h5", meta["param_names"])
    if len(tf) == 0:
        raise SurrogateError(f"split {split!r} of {str(data)!r} holds no trajectories")
    c1 = module.history + 1
    short = [k for k, t in zip(tf.keys, tf.lengths) if t < c1 + 1]
    if short:
        raise SurrogateError(f"trajectory {short[0]} of {split}.h5 is shorter than "
                             f"history + 2 = {c1 + 1} frames")
    from torchsph.schema import read_discretisation

    frame_dt = float(meta["dt"]) * float(meta["write_every"])
    dim = int(meta["dim"])
    out = []
    for i in (range(len(tf)) if select is None else select):
        if not 0 <= i < len(tf):
            raise SurrogateError(f"trajectory index {i} out of range (split has {len(tf)})")
        d = tf.read(i)
        attrs = tf.attrs[i]
        try:
            disc = read_discretisation(attrs, meta)
        except ValueError:
            raise SurrogateError(f"trajectory {tf.keys[i]} has no particle_radius attr") from None
        off = np.asarray(attrs.get("coordinate_offset", np.zeros(dim)), np.float64).reshape(-1)
        out.append({
            "key": tf.keys[i], "family": str(attrs.get("family", "") or "all"),
            "held_out": int(attrs.get("held_out", 0)), "band": str(attrs.get("held_out_band") or "") or None,
            "attrs": attrs,
            "config": attrs.get("config"), "position": d["position"], "alpha": d["alpha"],
            "particle_type": d["particle_type"], "params": d["params"],
            "gravity": _gravity(attrs, attrs.get("config"), dim), "num_rows": tf.num_particles[i],
            "padded_rows": tf.num_rows[i], "offset": off, "frame_dt": frame_dt,
            "radius": disc["particle_radius"], "V0": disc["V0"], "dx": float(meta.get("dx", 2 * disc["particle_radius"])),
        })
    return meta, out


def trajectories_from_solver(run: dict, scenes: list, param_names: list, labels: list,
                             which: Optional[list] = None) -> list:
    """Trajectory dicts from :func:`surrogate.protocol.solver_run` frames (scene coordinates), for the
    scenes ``which`` of the run (default: all)."""
    from torchsph.schema import rest_volume

    out = []
    for s in (range(len(scenes)) if which is None else which):
        sc = scenes[s]
        pos = np.stack([f[s][0] for f in run["frames"]], axis=1)      # (N, T, D)
        al = np.stack([f[s][1] for f in run["frames"]], axis=1)
        r = float(sc.particle_radius)
        lab = labels[s]
        out.append({
            "key": lab.get("key", sc.name or f"{s:05d}"), "family": lab.get("family", "all"),
            "held_out": int(lab.get("held_out", 0)), "band": lab.get("band"), "attrs": lab.get("attrs", {}),
            "config": None, "scene": sc, "position": torch.from_numpy(pos),
            "alpha": torch.from_numpy(al),
            "particle_type": torch.from_numpy(run["particle_type"][s]),
            "params": torch.tensor(params_of_scene(sc, param_names), dtype=torch.float32),
            "gravity": np.asarray(sc.gravity, np.float64), "num_rows": pos.shape[0],
            "padded_rows": pos.shape[0], "offset": np.zeros(sc.dim), "frame_dt": float(sc.frame_dt),
            "radius": r, "V0": rest_volume(r, sc.dim, bool(sc.calibrate_V0)), "dx": 2 * r,
        })
    return out


def _label(split: str, i: int, info: dict) -> dict:
    return {"key": f"{split}/{i:05d}", "family": info["family"], "held_out": info["held_out"],
            "draw": int(info["draw"]), "band": info.get("band"),
            "attrs": {"family": info["family"], "draw": int(info["draw"]),
                      **{k: v for k, v in info["values"].items()}}}


def sweep_trajectories(module, sweep_path, split: str = "test", num_scenes: Optional[int] = None,
                       num_frames: Optional[int] = None, device="cpu", batch_size=None,
                       start_frame: Optional[int] = None, indices: Optional[list] = None, warn=None):
    """Fresh solver rollouts of a sweep's ``split`` scenes (datagen's scene builder; the first
    ``num_scenes``, or the sweep indices ``indices``), batched as datagen batches them, for
    ``num_frames`` frames after the input window (None: to the scenes' t_end).

    The sweep's ``unstable`` policy is applied as ``datagen generate`` applies it
    (:func:`datagen.jobs.scene_verdict`: the solver's status, ``unstable.max_capped_steps``, a run
    stopped short, fluid outside the dataset's container frame; in the sweep's precision): a failed
    scene does not stop its batch; with ``policy: redraw`` it is re-drawn (draw + 1, the point datagen
    would have stored) up to ``max_redraws`` times, the re-draws of a batch run together; a scene that still fails, or any failed scene with ``policy: drop``, is
    skipped. One failed scene never ends the evaluation (only a split with no scene left does). With
    ``num_frames`` shorter than the trajectories the verdict covers the frames run only, so a scene that
    fails later (datagen would have redrawn it) is kept.

    Returns (trajectories in sweep-index order, {"policy", "max_redraws", "redrawn": [{key, draw,
    status}], "skipped": [{key, draws, status}]}, batch size); ``warn`` gets one line per event.
    """
    from datagen.assemble import container_frame
    from datagen.errors import DatagenError
    from datagen.jobs import scene_verdict
    from datagen.sweep import load_sweep

    try:
        sw = load_sweep(sweep_path)
    except DatagenError as exc:
        raise SurrogateError(str(exc)) from None
    n = sw.totals[split] if num_scenes is None else min(int(num_scenes), sw.totals[split])
    if n <= 0:
        raise SurrogateError(f"sweep {str(sweep_path)!r} has no {split} scenes")
    info = _info(module)
    _check_frame(module, sw.frame_dt, sw.particle_radius, str(sweep_path))
    idx = list(range(n)) if indices is None else [int(i) for i in indices]
    bad = [i for i in idx if not 0 <= i < sw.totals[split]]
    if bad:
        raise SurrogateError(f"sweep {str(sweep_path)!r}: no {split} scene {bad[0]}")
    c1 = module.history + 1
    first = sw.scene(split, idx[0])[0]
    frames = n_frames_of(first) if num_frames is None else min(int(num_frames) + c1, n_frames_of(first))
    start = c1 - 1 if start_frame is None else int(start_frame)
    B = int(batch_size or sw.batch_size)
    report = {"policy": sw.policy, "max_redraws": sw.max_redraws, "redrawn": [], "skipped": []}
    got = {}
    for b in range(0, len(idx), B):
        todo = [(i, 0) for i in idx[b:b + B]]
        while todo:
            pairs = [sw.scene(split, i, d) for i, d in todo]
            scenes = [p[0] for p in pairs]
            labels = [_label(split, i, p[1]) for (i, _), p in zip(todo, pairs)]
            run = solver_run(scenes, start, frames - 1 - start, device=device, collect=True, keep_going=True,
                             name=f"{split} scenes {labels[0]['key']}–{labels[-1]['key']} of {sweep_path}",
                             frame=container_frame(sw), dtype=sw.torch_dtype)
            verdicts = [scene_verdict(sw, st, cap, run["num_frames"], frames, left)
                        for st, cap, left in zip(run["status"], run["capped_steps"], run["left"])]
            ok = [k for k, v in enumerate(verdicts) if v == "ok"]
            for k, t in zip(ok, trajectories_from_solver(run, scenes, info["param_names"], labels, ok)):
                got[todo[k][0]] = t
            retry = []
            for k, v in enumerate(verdicts):
                if v == "ok":
                    continue
                (i, d), key = todo[k], labels[k]["key"]
                if sw.policy == "redraw" and d < sw.max_redraws:
                    report["redrawn"].append({"key": key, "draw": d, "status": v})
                    retry.append((i, d + 1))
                    what = f"re-drawn (draw {d + 1})"
                else:
                    report["skipped"].append({"key": key, "draws": d + 1, "status": v})
                    what = "skipped" + (f" after {d + 1} draws" if sw.policy == "redraw" else " (policy drop)")
                if warn is not None:
                    warn(f"{key} draw {d}: {v}; {what}")
            todo = retry
    if not got:
        raise SurrogateError(f"every {split} scene of {str(sweep_path)!r} failed under the sweep's "
                             f"unstable policy (first: {report['skipped'][0]['status']})")
    return [got[i] for i in idx if i in got], report, B


def n_frames_of(scene) -> int:
    from torchsph.schema import n_frames

    return int(n_frames(scene.t_end, scene.frame_dt))


def _check_frame(module, frame_dt: float, radius: float, what: str):
    info = _info(module)
    fdt = float(info.get("frame_dt", frame_dt))
    if abs(fdt - frame_dt) > 1e-9 * fdt:
        raise SurrogateError(f"checkpoint was trained on frames every {fdt:g} s, {what} writes "
                             f"every {frame_dt:g} s")
    R = float(info["connectivity_radius"])
    pr = info.get("particle_radius")
    if pr is not None and abs(float(pr) - radius) > 1e-9 * radius:
        raise SurrogateError(f"checkpoint was trained on particle radius {float(pr):g}, {what} "
                             f"has {radius:g} (connectivity radius {R:g})")
