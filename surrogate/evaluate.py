"""``surrogate evaluate`` and ``surrogate rollout``: roll a checkpoint out, compare it with the
solver *and* with trivial baselines, time both sides under one protocol, write the rollouts in
the solver's trajectory format.

Where the ground truth comes from:

* ``--data DIR [--split test]``: the dataset's trajectories (container frame; written back in
  scene coordinates, stored + ``coordinate_offset``);
* ``--sweep SWEEP.yaml [--split test] [--num-scenes N]``: **fresh** solver rollouts of the
  sweep's scenes (datagen's scene builder, the solver re-run now, batched as datagen batches);
* ``surrogate rollout --scene SCENE.yaml`` (:mod:`surrogate.scene`): one scene of the user's.

Predictors, each rolled out from the same input window (frames 0 … C, C = history):
``surrogate``; ``constant_velocity``; ``free_fall`` (g from the scene config); for α,
``alpha_unchanged``. Metrics per predictor (:mod:`surrogate.metrics` has the definitions):

* ours, fluid particles: ``mse_fluid5/20/full`` (|Δx|² summed over axes), ``sinkhorn_fluid20``,
  ``ekin_fluid_mse`` (½⟨|v|²⟩), ``volume_error`` (mean |φ − 1|, φ_i = Σ_j V0 W_ij);
* LagrangeBench's: ``mse_lb5/20`` (None where LagrangeBench reports none: horizon ≥ rollout),
  ``mse_lb_full``, ``ekin_lb_mse``, ``sinkhorn_lb`` (frames ``0::sinkhorn_stride``);
* α: ``alpha_mae20/full``, ``phase_volume_drift`` (max over the rollout of
  max_k |ΔΣ_i α_k| / N_fluid; the solver's own value on the same frames is reported as
  ``solver.phase_volume_drift``).

Skill = 1 − metric / the best baseline's metric, per group (``all``, ``in_distribution``,
``held_out``, ``family:<name>``), on group means, over 20 steps and the full rollout:
``skill_mse20`` / ``skill_mse_full`` (ours), ``skill_mse_lb20`` / ``skill_mse_lb_full``
(LagrangeBench's), ``skill_alpha_mae20`` / ``skill_alpha_mae_full`` (against α unchanged).

The α goal (``alpha_active``): on *mixing* scenes (initial α not uniform: max − min over the fluid
of some phase > 0.05 at frame 0) and on the predicted frames where the true α has changed by
mean_i,k |α(t) − α(C)| ≥ ``alpha_threshold`` (default 0.05) since the last input frame:
α-MAE skill = 1 − Σ MAE_surrogate / Σ MAE_unchanged over those frames.

Speed (``speed``): :mod:`surrogate.protocol` (solver re-run, same frames, same batching).
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from . import metrics as M
from .checkpoint import load_checkpoint_dict
from .data import TrajectoryFile, load_metadata
from .errors import SurrogateError
from .model import FLUID, rollout
from .module import SurrogateModule, check_compatible
from .protocol import (batch_size_of, params_of_scene, resolve_scenes, solver_run,
                       speed_entry, time_surrogate)

__all__ = ["load_checkpoint", "dataset_trajectories", "sweep_trajectories", "predict",
           "trajectory_metrics", "aggregate", "evaluate", "write_rollout", "run_rollout", "speed_protocol",
           "PREDICTORS", "POSITION_BASELINES", "METRIC_KEYS", "MIXING_SPREAD"]

PREDICTORS = ("surrogate", "constant_velocity", "free_fall", "alpha_unchanged")
POSITION_BASELINES = ("constant_velocity", "free_fall")
POSITION_KEYS = ("mse_fluid5", "mse_fluid20", "mse_fluid_full", "mse_lb5", "mse_lb20",
                 "mse_lb_full", "sinkhorn_fluid20", "sinkhorn_lb", "ekin_fluid_mse",
                 "ekin_lb_mse", "volume_error")
ALPHA_KEYS = ("alpha_mae20", "alpha_mae_full", "phase_volume_drift")
METRIC_KEYS = POSITION_KEYS + ALPHA_KEYS
SKILLS = {"skill_mse20": "mse_fluid20", "skill_mse_full": "mse_fluid_full",
          "skill_mse_lb20": "mse_lb20", "skill_mse_lb_full": "mse_lb_full"}
ALPHA_SKILLS = {"skill_alpha_mae20": "alpha_mae20", "skill_alpha_mae_full": "alpha_mae_full"}
MIXING_SPREAD = 0.05


# ---------------------------------------------------------------------------- loading
def load_checkpoint(path, device="cpu") -> SurrogateModule:
    """A trained :class:`SurrogateModule` from a ``.ckpt``, loaded safely (``weights_only=True``,
    :func:`surrogate.checkpoint.load_checkpoint_dict`): a checkpoint never runs code."""
    ckpt = load_checkpoint_dict(path, map_location=device)
    hp = {k: v for k, v in dict(ckpt.get("hyper_parameters") or {}).items() if not k.startswith("_")}
    if not hp.get("dataset_info"):
        raise SurrogateError(f"checkpoint {str(path)!r} holds no dataset_info")
    try:
        module = SurrogateModule(**hp)
        module.load_state_dict(ckpt["state_dict"])
    except SurrogateError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure here is a bad file for the user
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SurrogateError(f"cannot load checkpoint {str(path)!r}: {msg[:200]}") from None
    return module.eval().to(device)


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


# ---------------------------------------------------------------------------- predicting
def predict(module, traj: dict, num_steps: Optional[int] = None, device="cpu") -> dict:
    """Rollouts of every predictor from the trajectory's input window.

    Returns {"steps", "c1", "surrogate": (pos (N, T', D), alpha (N, T', K)), "constant_velocity":
    pos, "free_fall": pos, "alpha_unchanged": alpha} with T' = c1 + steps, frames 0 … c1−1 the
    ground truth.
    """
    model = module.model
    c1 = model.history + 1
    pos, al = traj["position"].to(device), traj["alpha"].to(device)
    pt = traj["particle_type"].to(device)
    steps = pos.shape[1] - c1 if num_steps is None else min(int(num_steps), pos.shape[1] - c1)
    if steps < 1:
        raise SurrogateError(f"trajectory {traj['key']} has {pos.shape[1]} frames, fewer than "
                             f"history + 2 = {c1 + 1}")
    p_pos, p_al = rollout(model, pos, al, pt, None, traj["params"].to(device)[None], steps)
    g = torch.as_tensor(traj["gravity"] * traj["frame_dt"] ** 2, dtype=pos.dtype, device=device)
    fl = (pt == FLUID).unsqueeze(-1)
    a_keep = torch.where(fl.unsqueeze(1), al[:, c1 - 1:c1].expand(-1, c1 + steps, -1),
                         al[:, :c1 + steps])
    a_keep[:, :c1] = al[:, :c1]
    return {"steps": steps, "c1": c1, "surrogate": (p_pos.cpu(), p_al.cpu()),
            "constant_velocity": M.baseline_positions(pos, pt, c1, steps).cpu(),
            "free_fall": M.baseline_positions(pos, pt, c1, steps, g).cpu(),
            "alpha_unchanged": a_keep.cpu()}


# ---------------------------------------------------------------------------- metrics
def _mean(x: torch.Tensor, k: Optional[int] = None) -> float:
    x = x if k is None else x[:k]
    return float(x.double().mean()) if x.numel() else float("nan")


def _position_metrics(pp, tp, traj, c1, fl, sinkhorn_stride, with_volume=True) -> dict:
    """pp, tp: (T', N, D) frames first (seed frames included)."""
    mse = M.position_mse(pp[c1:, fl], tp[c1:, fl])
    lb = M.lagrangebench_mse(pp[c1:], tp[c1:], traj["num_rows"])
    n_sk = min(20, len(mse))
    sk = torch.stack([M.sinkhorn_divergence(pp[c1 + t, fl], tp[c1 + t, fl]) for t in range(n_sk)])
    ek_p = M.kinetic_energy(pp[c1 - 1:, fl], traj["frame_dt"])
    ek_t = M.kinetic_energy(tp[c1 - 1:, fl], traj["frame_dt"])
    dim = pp.shape[-1]
    ek_lb = M.lagrangebench_ekin(pp[c1:], tp[c1:], traj["frame_dt"], traj["dx"], dim)
    out = {"mse_fluid5": _mean(mse, 5), "mse_fluid20": _mean(mse, 20), "mse_fluid_full": _mean(mse),
           "mse_lb5": M.lagrangebench_horizon(lb, 5), "mse_lb20": M.lagrangebench_horizon(lb, 20),
           "mse_lb_full": _mean(lb), "sinkhorn_fluid20": _mean(sk),
           "ekin_fluid_mse": float(((ek_p - ek_t) ** 2).double().mean()),
           "ekin_lb_mse": ek_lb["mse"], "sinkhorn_lb": None, "volume_error": None,
           "mse_fluid_per_step": mse.tolist(), "mse_lb_per_step": lb.tolist()}
    if sinkhorn_stride:
        def cloud(x):
            pad = traj.get("padding")
            if pad is None or pad.numel() == 0:
                return x
            return torch.cat([x, pad.to(x.dtype)[None].expand(x.shape[0], -1, -1)], dim=1)
        out["sinkhorn_lb"] = _mean(M.lagrangebench_sinkhorn(cloud(pp[c1:]), cloud(tp[c1:]),
                                                            sinkhorn_stride))
    if with_volume:
        out["volume_error"] = _volume_error(pp[c1:], fl, traj)
    return out


def _volume_error(frames, fl, traj) -> float:
    dim = frames.shape[-1]
    v = [(M.volume_ratio(x[fl], x[~fl], traj["radius"], dim, traj["V0"]) - 1).abs().mean()
         for x in frames]
    return float(torch.stack(v).mean()) if v else float("nan")


def trajectory_metrics(traj: dict, pred: dict, sinkhorn_stride: int = 1,
                       alpha_threshold: float = 0.05) -> dict:
    """Per-predictor metrics of one trajectory (module docstring)."""
    c1, steps = pred["c1"], pred["steps"]
    fl = traj["particle_type"] == FLUID
    tp = traj["position"][:, :c1 + steps].transpose(0, 1)
    ta = traj["alpha"][:, :c1 + steps].transpose(0, 1)
    row = {"key": traj["key"], "family": traj["family"], "held_out": traj["held_out"],
           "steps": steps, "num_fluid": int(fl.sum()), "num_rows": int(traj["num_rows"])}
    sp, sa = (x.transpose(0, 1) for x in pred["surrogate"])
    row["surrogate"] = _position_metrics(sp, tp, traj, c1, fl, sinkhorn_stride)
    for b in POSITION_BASELINES:
        row[b] = _position_metrics(pred[b].transpose(0, 1), tp, traj, c1, fl, sinkhorn_stride)
    ua = pred["alpha_unchanged"].transpose(0, 1)
    for name, a in (("surrogate", sa), ("alpha_unchanged", ua)):
        mae = M.alpha_mae(a[c1:, fl], ta[c1:, fl])
        d = row.setdefault(name, {})
        d.update({"alpha_mae20": _mean(mae, 20), "alpha_mae_full": _mean(mae),
                  "phase_volume_drift": float(M.phase_volume_drift(a[c1 - 1:, fl]).max()),
                  "alpha_mae_per_step": mae.tolist()})
    row["solver"] = {"phase_volume_drift": float(M.phase_volume_drift(ta[c1 - 1:, fl]).max()),
                     "volume_error": _volume_error(tp[c1:], fl, traj),
                     "alpha_min": float(ta[c1:, fl].min()) if fl.any() else None}
    a0 = ta[0, fl]
    spread = float((a0.max(0).values - a0.min(0).values).max()) if fl.any() else 0.0
    act = M.alpha_activity(ta[c1 - 1:, fl])[1:]
    row["alpha_activity"] = {"mixing": spread > MIXING_SPREAD, "initial_spread": spread,
                             "threshold": alpha_threshold, "per_step": act.tolist(),
                             "max": float(act.max()) if act.numel() else 0.0}
    row["surrogate"]["alpha_min"] = float(sa[c1:, fl].min()) if fl.any() else None
    row["surrogate"]["alpha_max"] = float(sa[c1:, fl].max()) if fl.any() else None
    return row


def _group_mean(rows, pred, key):
    vals = [r[pred].get(key) for r in rows if r.get(pred) is not None]
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def _alpha_active(rows: list) -> dict:
    s_mod = s_base = 0.0
    frames = 0
    mixing = [r for r in rows if r["alpha_activity"]["mixing"]]
    for r in mixing:
        act = np.asarray(r["alpha_activity"]["per_step"])
        sel = act >= r["alpha_activity"]["threshold"]
        frames += int(sel.sum())
        s_mod += float(np.asarray(r["surrogate"]["alpha_mae_per_step"])[sel].sum())
        s_base += float(np.asarray(r["alpha_unchanged"]["alpha_mae_per_step"])[sel].sum())
    return {"mixing_trajectories": len(mixing), "frames": frames,
            "threshold": rows[0]["alpha_activity"]["threshold"] if rows else None,
            "max_activity": max((r["alpha_activity"]["max"] for r in mixing), default=0.0),
            "alpha_mae_surrogate": s_mod / frames if frames else None,
            "alpha_mae_unchanged": s_base / frames if frames else None,
            "skill": (1.0 - s_mod / s_base) if frames and s_base > 0 else None}


def aggregate(rows: list) -> Optional[dict]:
    """Group means per predictor, skills and the α goal of a list of trajectory rows."""
    if not rows:
        return None
    out = {"num_trajectories": len(rows)}
    for p in ("surrogate",) + POSITION_BASELINES:
        out[p] = {k: _group_mean(rows, p, k) for k in POSITION_KEYS}
    for p in ("surrogate", "alpha_unchanged"):
        out.setdefault(p, {}).update({k: _group_mean(rows, p, k) for k in ALPHA_KEYS})
    out["solver"] = {k: _group_mean(rows, "solver", k) for k in ("phase_volume_drift", "volume_error")}
    sk = {}
    for name, key in SKILLS.items():
        base = {b: out[b][key] for b in POSITION_BASELINES}
        sk[name] = M.skill(out["surrogate"][key], list(base.values()))
        valid = {b: v for b, v in base.items() if v is not None}
        sk[name.replace("skill_", "best_baseline_")] = min(valid, key=valid.get) if valid else None
    for name, key in ALPHA_SKILLS.items():
        sk[name] = M.skill(out["surrogate"][key], [out["alpha_unchanged"][key]])
    out["skill"] = sk
    out["alpha_active"] = _alpha_active(rows)
    return out


def groups_of(rows: list) -> dict:
    g = {"all": aggregate(rows),
         "in_distribution": aggregate([r for r in rows if not r["held_out"]]),
         "held_out": aggregate([r for r in rows if r["held_out"]])}
    for fam in sorted({r["family"] for r in rows}):
        g[f"family:{fam}"] = aggregate([r for r in rows if r["family"] == fam])
    return {k: v for k, v in g.items() if v is not None}


# ---------------------------------------------------------------------------- speed
def _scenes_of(ts: list) -> list:
    """The resolved scenes of trajectories: their own (fresh runs) or their ``config`` attr."""
    sc = []
    for t in ts:
        if t.get("scene") is not None:
            sc.append(t["scene"])
            continue
        if not t.get("config"):
            raise SurrogateError(f"trajectory {t['key']} has no config attr: the solver cannot "
                                 f"be re-run for the speed protocol (use --speed-scenes 0)")
        s = resolve_scenes(t["config"], t["key"])
        if len(s) != 1:
            raise SurrogateError(f"trajectory {t['key']}: its config holds {len(s)} scenes")
        if abs(float(s[0].frame_dt) - t["frame_dt"]) > 1e-9:
            raise SurrogateError(f"trajectory {t['key']}: its config writes frames every "
                                 f"{s[0].frame_dt:g} s, the dataset every {t['frame_dt']:g} s")
        sc += s
    return sc


def speed_protocol(module, trajs: list, num_frames: int, speed_scenes: int, batch: int,
                   device, warn=None) -> dict:
    """The speed protocol (:mod:`surrogate.protocol`) on trajectories: ``single`` on the first
    ``speed_scenes`` (the solver re-run for each alone), ``batch`` on the first ``batch`` together
    (one solver batch, one graph); ``num_frames`` output frames after the input window."""
    c1 = module.history + 1
    n = min(int(num_frames), min(t["position"].shape[1] for t in trajs) - c1)
    if n < 1:
        raise SurrogateError("trajectories too short to time any frame after the input window")
    out = {}

    def entry(mode, ts, solver_s):
        return speed_entry(mode, [t["key"] for t in ts],
                           [int((t["particle_type"] == FLUID).sum()) for t in ts], n, c1 - 1,
                           solver_s, time_surrogate(module.model, ts, n, device,
                                                    batched=mode == "batch"), device)
    single = trajs[:max(int(speed_scenes), 0)]
    if single:
        sol = sum(solver_run(_scenes_of([t]), c1 - 1, n, device=device, name=t["key"])["seconds"]
                  for t in single)
        out["single"] = entry("single", single, sol)
    bt = trajs[:max(int(batch), 0)]
    if len(bt) > 1:
        sol = solver_run(_scenes_of(bt), c1 - 1, n, device=device,
                         name=f"the batch of {len(bt)}")["seconds"]
        out["batch"] = entry("batch", bt, sol)
    elif warn is not None:
        warn(f"batch speed not measured: batch size {batch} with {len(trajs)} trajectories")
    return out


# ---------------------------------------------------------------------------- writing
def write_rollout(path, trajs: list, preds: list, ckpt: str, dim: int) -> None:
    """Write the surrogate's rollouts in the solver's trajectory format (``torchsph render`` and
    ``export`` read it), in scene coordinates (stored + ``coordinate_offset``)."""
    from torchsph.io import SceneInfo, TrajectoryWriter
    from torchsph.schema import spacing, support_radius
    import yaml

    scenes = []
    for t, p in zip(trajs, preds):
        off = np.asarray(t["offset"], np.float32).reshape(1, 1, -1)
        pos = p["surrogate"][0].transpose(0, 1).numpy() + off            # (T, N, D)
        al = p["surrogate"][1].transpose(0, 1).numpy()
        vel = np.zeros_like(pos)
        vel[1:] = (pos[1:] - pos[:-1]) / t["frame_dt"]
        vel[0] = vel[1] if len(vel) > 1 else 0.0
        keep = ("domain_min", "domain_max", "gravity", "family", "held_out", "particle_radius",
                "method", "name")
        attrs = {k: v for k, v in t["attrs"].items()
                 if k in keep or (isinstance(v, (int, float)) and not isinstance(v, bool))}
        if t.get("scene") is not None:
            sc = t["scene"]
            attrs.update(domain_min=list(sc.domain.min), domain_max=list(sc.domain.max),
                         particle_radius=float(sc.particle_radius))
        attrs = {k: (list(v) if isinstance(v, np.ndarray) else v) for k, v in attrs.items()}
        attrs.update(source="surrogate", checkpoint=str(ckpt), dataset_group=t["key"],
                     input_frames=int(p["c1"]))
        scenes.append(dict(name=t["key"].replace("/", "_"), position=pos, velocity=vel, alpha=al,
                           particle_type=t["particle_type"].numpy(), attrs=attrs,
                           frame_dt=t["frame_dt"]))
    r = float(trajs[0]["radius"])
    root = {"particle_radius": r, "spacing": spacing(r), "support_radius": support_radius(r)}
    if trajs[0].get("V0") is not None:
        root["V0"] = float(trajs[0]["V0"])
    cfg = yaml.safe_dump({"surrogate_checkpoint": str(ckpt)})
    infos = [SceneInfo(name=s["name"], particle_type=s["particle_type"],
                       num_phases=s["alpha"].shape[-1], attrs=s["attrs"]) for s in scenes]
    t_max = max(len(s["position"]) for s in scenes)
    frame_dt = scenes[0]["frame_dt"]
    with TrajectoryWriter(path, dim=dim, dt=-1.0, frame_dt=frame_dt, method="surrogate",
                          config_yaml=cfg, seed=0, scenes=infos, root_attrs=root,
                          dataset_attrs={"diagnostics/kinetic_energy": {"units": "m^2/s^2"}}) as w:
        for k in range(t_max):
            frames, diags = [], []
            for s in scenes:
                if k < len(s["position"]):
                    frames.append({f: s[f][k] for f in ("position", "velocity", "alpha")})
                    fl = s["particle_type"] == FLUID
                    ek = 0.5 * float((s["velocity"][k][fl] ** 2).sum(-1).mean()) if fl.any() else 0.0
                    diags.append({"time": k * frame_dt, "kinetic_energy": ek})
                else:
                    frames.append(None)
                    diags.append(None)
            w.write_frame(frames, diags)
        for n in range(len(scenes)):
            w.set_status(n, "ok")


# ---------------------------------------------------------------------------- evaluate
def _strip(rows):
    """Per-trajectory rows without the long per-step lists (kept for the plots only)."""
    out = []
    for r in rows:
        d = {}
        for k, v in r.items():
            if isinstance(v, dict):
                d[k] = {kk: vv for kk, vv in v.items() if not kk.endswith("per_step")}
            else:
                d[k] = v
        out.append(d)
    return out


def evaluate(ckpt, data=None, out="metrics.json", split: str = "test", device="cpu",
             plots: Optional[str] = None, num_steps: Optional[int] = None,
             rollout_out: Optional[str] = None, quiet: bool = False, sweep=None,
             num_scenes: Optional[int] = None, speed_scenes: int = 2,
             speed_frames: int = 20, speed_batch: Optional[int] = None,
             sinkhorn_stride: int = 1, alpha_threshold: float = 0.05) -> dict:
    """Roll out, compare with the solver and the baselines, time both sides, write ``out``."""
    def warn(msg):
        print(f"surrogate evaluate: warning: {msg}", file=sys.stderr)

    if (data is None) == (sweep is None):
        raise SurrogateError("give one of --data DIR or --sweep SWEEP.yaml")
    module = load_checkpoint(ckpt, device)
    c1 = module.history + 1
    if data is not None:
        meta, trajs = dataset_trajectories(module, data, split)
        B = int(speed_batch or batch_size_of(data))
        source = {"data": str(data), "split": split}
        dim = int(meta["dim"])
    else:
        frames = None if num_steps is None else int(num_steps)
        trajs, runs, B = sweep_trajectories(module, sweep, split, num_scenes, frames, device,
                                            speed_batch)
        source = {"sweep": str(sweep), "split": split, "fresh_solver_rollouts": True}
        dim = int(trajs[0]["position"].shape[-1])
    speed = speed_protocol(module, trajs, speed_frames, speed_scenes, B, device, warn) \
        if speed_scenes else {}
    preds = [predict(module, t, num_steps, device) for t in trajs]
    rows = [trajectory_metrics(t, p, sinkhorn_stride, alpha_threshold) for t, p in zip(trajs, preds)]
    groups = groups_of(rows)
    report = {
        "checkpoint": str(ckpt), **source, "device": str(device), "history": module.history,
        "frame_dt": trajs[0]["frame_dt"], "sinkhorn_stride": sinkhorn_stride,
        "predictors": list(PREDICTORS), "groups": groups, "speed": speed,
        "alpha_active": groups["all"]["alpha_active"],
        "per_trajectory": _strip(rows),
        "definitions": definitions(),
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=_json_default))
    plot_dir = Path(plots) if plots else out.parent / (out.stem + "_plots")
    make_plots(trajs, preds, rows, plot_dir)
    if rollout_out:
        write_rollout(rollout_out, trajs, preds, str(ckpt), dim)
    if not quiet:
        print(format_table(report))
        print(f"wrote {out} and plots in {plot_dir}")
    return report


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return str(o)


def definitions() -> dict:
    return {
        "mse_fluid*": "ours: mean over fluid particles of |dx|^2 summed over axes; 5/20/full steps",
        "mse_lb*": "LagrangeBench: mean over all rows (incl. walls, padding) and axes of dx^2; "
                   "mse_lb5/20 absent (null) where the rollout is not longer than the horizon",
        "sinkhorn_fluid20": "ours: debiased Sinkhorn divergence of the fluid clouds, first 20 steps",
        "sinkhorn_lb": "LagrangeBench: ott-jax Sinkhorn divergence of all rows, frames 0::stride",
        "ekin_fluid_mse": "ours: MSE of 0.5 mean |v|^2 of the fluid (m^2/s^2)^2",
        "ekin_lb_mse": "LagrangeBench: MSE of dx^D sum_rows |v|^2 over predicted frames",
        "alpha_mae*": "mean |alpha_pred - alpha_true| over fluid particles and phases",
        "phase_volume_drift": "max over the rollout of max_k |sum_i alpha_k(t) - sum_i alpha_k(C)| / N_fluid",
        "skill_*": "1 - surrogate / best baseline (group means); positions vs constant_velocity and "
                   "free_fall, alpha vs alpha_unchanged",
        "alpha_active": "mixing scenes (initial alpha spread > 0.05), predicted frames with mean "
                        "|alpha(t) - alpha(C)| >= threshold: skill = 1 - sum MAE / sum MAE_unchanged",
        "speed": "surrogate.protocol: solver re-run, same scenes, frames C+1..C+n, warm-up excluded, "
                 "single scenes and one batch, fluid particle-frames per second",
    }


def _f(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int,)) and not isinstance(v, bool):
        return str(v)
    return f"{v:.3g}"


def format_table(report: dict) -> str:
    """A Markdown metric table: per group, the surrogate next to the baselines, skills, speed."""
    lines = []
    keys = ("mse_fluid20", "mse_fluid_full", "mse_lb20", "mse_lb_full", "sinkhorn_lb",
            "ekin_lb_mse", "alpha_mae20", "alpha_mae_full", "phase_volume_drift")
    lines.append("| group | n | predictor | " + " | ".join(keys) + " |")
    lines.append("|" + " --- |" * (3 + len(keys)))
    for g, agg in report["groups"].items():
        for p in ("surrogate",) + POSITION_BASELINES + ("alpha_unchanged",):
            d = agg.get(p) or {}
            lines.append(f"| {g} | {agg['num_trajectories']} | {p} | "
                         + " | ".join(_f(d.get(k)) for k in keys) + " |")
    lines.append("")
    lines.append("| group | skill_mse20 | skill_mse_full | skill_mse_lb20 | skill_mse_lb_full | "
                 "best baseline (20) | skill_alpha_mae20 | skill_alpha_mae_full | α-active skill "
                 "(frames) | solver phase drift |")
    lines.append("|" + " --- |" * 10)
    for g, agg in report["groups"].items():
        s, aa = agg["skill"], agg["alpha_active"]
        lines.append(f"| {g} | {_f(s['skill_mse20'])} | {_f(s['skill_mse_full'])} | "
                     f"{_f(s['skill_mse_lb20'])} | {_f(s['skill_mse_lb_full'])} | "
                     f"{s['best_baseline_mse20']} | {_f(s['skill_alpha_mae20'])} | "
                     f"{_f(s['skill_alpha_mae_full'])} | {_f(aa['skill'])} ({aa['frames']}; max "
                     f"activity {_f(aa['max_activity'])}) | {_f(agg['solver']['phase_volume_drift'])} |")
    if report.get("speed"):
        lines.append("")
        lines.append(speed_table(report["speed"]))
    return "\n".join(lines)


def speed_table(speed: dict) -> str:
    lines = ["| mode | scenes | fluid particles | frames | solver s/frame | surrogate s/frame | "
             "solver particle-frames/s | surrogate particle-frames/s | speedup |",
             "|" + " --- |" * 9]
    for mode, e in speed.items():
        lines.append(f"| {mode} | {e['num_scenes']} | {e['fluid_particles']} | {e['frames']} | "
                     f"{_f(e['solver']['s_per_frame'])} | {_f(e['surrogate']['s_per_frame'])} | "
                     f"{_f(e['solver']['particle_frames_per_s'])} | "
                     f"{_f(e['surrogate']['particle_frames_per_s'])} | {_f(e['speedup'])} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- plots
def make_plots(trajs: list, preds: list, rows: list, out_dir: Path) -> list[Path]:
    """error_vs_step.png (surrogate and baselines), alpha_error_vs_step.png, frames.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fname, key, ylabel, preds_ in (
            ("error_vs_step.png", "mse_fluid_per_step", "position MSE (fluid, Σ axes) [m²]",
             ("surrogate",) + POSITION_BASELINES),
            ("alpha_error_vs_step.png", "alpha_mae_per_step", "α MAE", ("surrogate", "alpha_unchanged"))):
        fig, ax = plt.subplots(figsize=(6, 4))
        for p in preds_:
            curves = [np.asarray(r[p][key]) for r in rows]
            n = min(len(c) for c in curves)
            ax.plot(np.arange(1, n + 1), np.mean([c[:n] for c in curves], axis=0), label=p)
        if key.startswith("mse"):
            ax.set_yscale("log")
        ax.set_xlabel("rollout step")
        ax.set_ylabel(ylabel)
        ax.set_title(f"mean over {len(rows)} trajectories")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=100)
        plt.close(fig)
        paths.append(out_dir / fname)

    t, p = trajs[0], preds[0]
    fl = (t["particle_type"] == FLUID).numpy()
    pp = p["surrogate"][0].transpose(0, 1).numpy()
    pa = p["surrogate"][1].transpose(0, 1).numpy()
    tp = t["position"].transpose(0, 1).numpy()
    ta = t["alpha"].transpose(0, 1).numpy()
    c1 = p["c1"]
    times = sorted(set(np.linspace(c1, len(pp) - 1, 4).round().astype(int).tolist()))
    ax_y = pp.shape[-1] - 1
    fig, axes = plt.subplots(2, len(times), figsize=(3 * len(times), 6), squeeze=False)
    sc = None
    for col, k in enumerate(times):
        for r_, (pos, al, name) in enumerate(((pp, pa, "surrogate"), (tp, ta, "solver"))):
            ax = axes[r_, col]
            ax.scatter(pos[k, ~fl, 0], pos[k, ~fl, ax_y], s=2, c="0.6")
            sc = ax.scatter(pos[k, fl, 0], pos[k, fl, ax_y], s=4, c=al[k, fl, -1], cmap="viridis",
                            vmin=0, vmax=1)
            ax.set_aspect("equal")
            ax.set_title(f"{name}, frame {k}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    if sc is not None:
        fig.colorbar(sc, ax=axes.ravel().tolist(), shrink=0.6, label="α (last phase)")
    fig.savefig(out_dir / "frames.png", dpi=100)
    plt.close(fig)
    paths.append(out_dir / "frames.png")
    return paths


def run_rollout(ckpt, data, out, split="test", device="cpu", num_steps=None, select=None):
    """``surrogate rollout --data``: write the predicted trajectories of ``split`` to ``out``."""
    module = load_checkpoint(ckpt, device)
    meta, trajs = dataset_trajectories(module, data, split, select)
    preds = [predict(module, t, num_steps, device) for t in trajs]
    write_rollout(out, trajs, preds, str(ckpt), int(meta["dim"]))
    frames = sum(p["steps"] for p in preds)
    print(f"wrote {out}: {len(trajs)} trajectories, {frames} predicted frames (scene coordinates)")
    return trajs, preds
