"""Ground truth for ``surrogate evaluate`` and ``surrogate rollout``: trajectories as the dicts
:func:`surrogate.evaluate.predict` takes, from one of

* a dataset split (``--data DIR [--split test]``, :func:`dataset_trajectories`): the stored
  trajectories (container frame; written back in scene coordinates, stored + ``coordinate_offset``);
* a sweep (``--sweep SWEEP.yaml``, :func:`sweep_trajectories`): **fresh** solver rollouts of the
  sweep's scenes (datagen's scene builder, the solver re-run now, batched as datagen batches), made
  into trajectories by :func:`trajectories_from_solver`;
* one scene of the user's (``surrogate rollout --scene``): :mod:`surrogate.scene`.

A trajectory dict holds ``key``, ``family``, ``held_out``, ``attrs``, ``config`` (or ``scene``),
``position`` (N, T, D), ``alpha`` (N, T, K), ``particle_type``, ``params``, ``gravity``, ``num_rows``
(the row count LagrangeBench's metrics divide by), ``padding``, ``offset``, ``frame_dt``, ``radius``,
``V0`` and ``dx``.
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
        n = tf.num_particles[i]
        pad = np.asarray(tf.file()[tf.keys[i]]["position"][0, n:], np.float32)
        off = np.asarray(attrs.get("coordinate_offset", np.zeros(dim)), np.float64).reshape(-1)
        out.append({
            "key": tf.keys[i], "family": str(attrs.get("family", "") or "all"),
            "held_out": int(attrs.get("held_out", 0)), "attrs": attrs,
            "config": attrs.get("config"), "position": d["position"], "alpha": d["alpha"],
            "particle_type": d["particle_type"], "params": d["params"],
            "gravity": _gravity(attrs, attrs.get("config"), dim), "num_rows": tf.num_rows[i],
            "padding": torch.from_numpy(pad), "offset": off, "frame_dt": frame_dt,
            "radius": disc["particle_radius"], "V0": disc["V0"], "dx": float(meta.get("dx", 2 * disc["particle_radius"])),
        })
    return meta, out


def trajectories_from_solver(run: dict, scenes: list, param_names: list, labels: list) -> list:
    """Trajectory dicts from :func:`surrogate.protocol.solver_run` frames (scene coordinates, no
    padding)."""
    from torchsph.schema import rest_volume

    out = []
    for s, sc in enumerate(scenes):
        pos = np.stack([f[s][0] for f in run["frames"]], axis=1)      # (N, T, D)
        al = np.stack([f[s][1] for f in run["frames"]], axis=1)
        r = float(sc.particle_radius)
        lab = labels[s]
        out.append({
            "key": lab.get("key", sc.name or f"{s:05d}"), "family": lab.get("family", "all"),
            "held_out": int(lab.get("held_out", 0)), "attrs": lab.get("attrs", {}),
            "config": None, "scene": sc, "position": torch.from_numpy(pos),
            "alpha": torch.from_numpy(al),
            "particle_type": torch.from_numpy(run["particle_type"][s]),
            "params": torch.tensor(params_of_scene(sc, param_names), dtype=torch.float32),
            "gravity": np.asarray(sc.gravity, np.float64), "num_rows": pos.shape[0],
            "padding": None, "offset": np.zeros(sc.dim), "frame_dt": float(sc.frame_dt),
            "radius": r, "V0": rest_volume(r, sc.dim, bool(sc.calibrate_V0)), "dx": 2 * r,
        })
    return out


def sweep_trajectories(module, sweep_path, split: str = "test", num_scenes: Optional[int] = None,
                       num_frames: Optional[int] = None, device="cpu", batch_size=None,
                       start_frame: Optional[int] = None, indices: Optional[list] = None):
    """Fresh solver rollouts of a sweep's ``split`` scenes (datagen's scene builder; the first
    ``num_scenes``, or the sweep indices ``indices``), batched as datagen batches them, for
    ``num_frames`` frames after the input window (None: to the scenes' t_end).
    Returns (trajectories, [solver_run results per batch], batch size)."""
    from datagen.errors import DatagenError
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
    pairs = [sw.scene(split, i) for i in idx]
    n = len(idx)
    scenes = [p[0] for p in pairs]
    labels = [{"key": f"{split}/{i:05d}", "family": p[1]["family"], "held_out": p[1]["held_out"],
               "attrs": {"family": p[1]["family"], **{k: v for k, v in p[1]["values"].items()}}}
              for i, p in zip(idx, pairs)]
    c1 = module.history + 1
    frames = n_frames_of(scenes[0]) if num_frames is None else min(int(num_frames) + c1, n_frames_of(scenes[0]))
    B = int(batch_size or sw.batch_size)
    trajs, runs = [], []
    for b in range(0, n, B):
        chunk = scenes[b:b + B]
        run = solver_run(chunk, c1 - 1 if start_frame is None else start_frame,
                         frames - c1, device=device, collect=True,
                         name=f"{split} scenes {b}–{b + len(chunk) - 1} of {sweep_path}")
        run["keys"] = [lab["key"] for lab in labels[b:b + B]]
        runs.append(run)
        trajs += trajectories_from_solver(run, chunk, info["param_names"], labels[b:b + B])
    return trajs, runs, B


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
