"""``surrogate evaluate`` and ``surrogate rollout``: roll a checkpoint out, compare it with the
solver *and* with trivial baselines, time both sides under one protocol, write the rollouts in
the solver's trajectory format.

Where the ground truth comes from (:mod:`surrogate.truth`):

* ``--data DIR [--split test]``: the dataset's trajectories (container frame; written back in
  scene coordinates, stored + ``coordinate_offset``);
* ``--sweep SWEEP.yaml [--split test] [--num-scenes N]``: **fresh** solver rollouts of the
  sweep's scenes (datagen's scene builder, the solver re-run now, batched as datagen batches);
* ``surrogate rollout --scene SCENE.yaml`` (:mod:`surrogate.scene`): one scene of the user's.

This module predicts, scores each trajectory and times; :mod:`surrogate.report` aggregates, writes
``metrics.json``, the tables, the plots and the rollouts.

Predictors, each rolled out from the same input window (frames 0 … C, C = history):
``surrogate``; ``constant_velocity``; ``free_fall`` (g from the scene config); for α,
``alpha_unchanged``. Metrics per predictor (:mod:`surrogate.metrics` has the definitions):

* ours, fluid particles: ``mse_fluid5/20/full`` (|Δx|² summed over axes), ``sinkhorn_fluid20``,
  ``ekin_fluid_mse`` (½⟨|v|²⟩), ``volume_error`` (mean |φ − 1|, φ_i = Σ_j V0 W_ij);
* LagrangeBench's: ``mse_lb5/20`` (None where LagrangeBench reports none: horizon ≥ rollout),
  ``mse_lb_full``, ``ekin_lb_mse``, ``sinkhorn_lb`` (frames ``0::sinkhorn_stride``), over the
  trajectory's own rows (fluid and walls): a stored split's LagrangeBench padding is left out, so a
  trajectory has one value whether it comes from ``--data`` or ``--sweep``;
* α: ``alpha_mae20/full``, ``phase_volume_drift`` (max over the rollout of
  max_k |ΔΣ_i α_k| / N_fluid; the solver's own value on the same frames is reported as
  ``solver.phase_volume_drift``).

Skill = 1 − metric / the best baseline's metric, per group (``all``, ``in_distribution``,
``held_out``, ``family:<name>``, ``band:<held-out band>``), on group means, over 20 steps and the full
rollout: ``skill_mse20`` / ``skill_mse_full`` (ours), ``skill_mse_lb20`` / ``skill_mse_lb_full``
(LagrangeBench's), ``skill_alpha_mae20`` / ``skill_alpha_mae_full`` (against α unchanged).

Several checkpoints (``--ckpt A --ckpt B …``, training seeds of one model): the group means use the
per-trajectory metrics averaged over the seeds, and ``uncertainty`` (:mod:`surrogate.uncertainty`) gives
every headline figure with a 90 % bootstrap interval over scenes with the seeds nested: skills at horizons
1/5/20/full, the horizon at which the fluid RMS error reaches one particle spacing, the α skill on every
frame of the mixing scenes (chosen in advance: initial contrast ≥ ``alpha_contrast``, 0.3) and on the frames
where the solver's own |α(t) − α(t−1)| ≥ ``alpha_rate_threshold``. ``alpha_targets``: the per held-out scene
α checks of issue 22 item 3. ``counterfactual``: parameter swaps (:mod:`surrogate.counterfactual`).

Speed (``speed``): :mod:`surrogate.protocol` (solver re-run, same frames, same batching).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from . import metrics as M
from . import uncertainty as U
from .checkpoint import load_checkpoint_dict
from .errors import SurrogateError
from .model import FLUID, rollout
from .module import SurrogateModule
from .protocol import batch_size_of, resolve_scenes, solver_run, speed_entry, time_surrogate
from .counterfactual import counterfactual
from .report import (ALPHA_KEYS, METRIC_KEYS, POSITION_BASELINES, POSITION_KEYS, PREDICTORS,  # noqa: F401
                     alpha_targets, group_aggregates,
                     _json_default, _strip, aggregate, definitions, format_table, groups_of, make_plots,
                     speed_table, write_rollout)
from .truth import dataset_trajectories, n_frames_of, sweep_trajectories, trajectories_from_solver  # noqa: F401

__all__ = ["load_checkpoint", "dataset_trajectories", "sweep_trajectories", "predict",
           "trajectory_metrics", "aggregate", "evaluate", "write_rollout", "run_rollout", "speed_protocol",
           "PREDICTORS", "POSITION_BASELINES", "METRIC_KEYS", "MIXING_CONTRAST", "mean_rows"]

MIXING_CONTRAST = U.MIXING_CONTRAST


# ---------------------------------------------------------------------------- loading
def load_checkpoint(path, device="cpu") -> SurrogateModule:
    """A trained :class:`SurrogateModule` from a ``.ckpt``, loaded safely (``weights_only=True``,
    :func:`surrogate.checkpoint.load_checkpoint_dict`): a checkpoint never runs code."""
    ckpt = load_checkpoint_dict(path, map_location=device)
    hp = {k: v for k, v in dict(ckpt.get("hyper_parameters") or {}).items() if not k.startswith("_")}
    if not hp.get("dataset_info"):
        raise SurrogateError(f"checkpoint {str(path)!r} holds no dataset_info")
    if "alpha_flux" not in hp:   # trained before issue 22: the pair-flux head (surrogate.model)
        hp["alpha_flux"] = "pair_legacy"
    try:
        module = SurrogateModule(**hp)
        module.load_state_dict(ckpt["state_dict"])
    except SurrogateError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure here is a bad file for the user
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SurrogateError(f"cannot load checkpoint {str(path)!r}: {msg[:200]}") from None
    return module.eval().to(device)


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
        out["sinkhorn_lb"] = _mean(M.lagrangebench_sinkhorn(pp[c1:], tp[c1:], sinkhorn_stride))
    if with_volume:
        out["volume_error"] = _volume_error(pp[c1:], fl, traj)
    return out


def _volume_error(frames, fl, traj) -> float:
    dim = frames.shape[-1]
    v = [(M.volume_ratio(x[fl], x[~fl], traj["radius"], dim, traj["V0"]) - 1).abs().mean()
         for x in frames]
    return float(torch.stack(v).mean()) if v else float("nan")


def trajectory_metrics(traj: dict, pred: dict, sinkhorn_stride: int = 1,
                       alpha_contrast: float = MIXING_CONTRAST, reuse: Optional[dict] = None) -> dict:
    """Per-predictor metrics of one trajectory (module docstring). ``reuse``: a row of the same trajectory
    (another checkpoint's) whose baseline and solver entries are taken as they are."""
    c1, steps = pred["c1"], pred["steps"]
    fl = traj["particle_type"] == FLUID
    tp = traj["position"][:, :c1 + steps].transpose(0, 1)
    ta = traj["alpha"][:, :c1 + steps].transpose(0, 1)
    row = {"key": traj["key"], "family": traj["family"], "held_out": traj["held_out"],
           "band": traj.get("band") or None, "steps": steps, "num_fluid": int(fl.sum()),
           "num_rows": int(traj["num_rows"]), "padded_rows": int(traj.get("padded_rows", traj["num_rows"])),
           "dx": float(traj["dx"]), "frame_dt": float(traj["frame_dt"])}
    sp, sa = (x.transpose(0, 1) for x in pred["surrogate"])
    row["surrogate"] = _position_metrics(sp, tp, traj, c1, fl, sinkhorn_stride)
    mae = M.alpha_mae(sa[c1:, fl], ta[c1:, fl])
    row["surrogate"].update({"alpha_mae20": _mean(mae, 20), "alpha_mae_full": _mean(mae),
                             "phase_volume_drift": float(M.phase_volume_drift(sa[c1 - 1:, fl]).max()),
                             "alpha_mae_per_step": mae.tolist(),
                             "alpha_min": float(sa[c1:, fl].min()) if fl.any() else None,
                             "alpha_max": float(sa[c1:, fl].max()) if fl.any() else None})
    if reuse is not None:
        for k in POSITION_BASELINES + ("alpha_unchanged", "solver", "alpha_activity"):
            row[k] = reuse[k]
        return row
    for b in POSITION_BASELINES:
        row[b] = _position_metrics(pred[b].transpose(0, 1), tp, traj, c1, fl, sinkhorn_stride)
    ua = pred["alpha_unchanged"].transpose(0, 1)
    umae = M.alpha_mae(ua[c1:, fl], ta[c1:, fl])
    row["alpha_unchanged"] = {"alpha_mae20": _mean(umae, 20), "alpha_mae_full": _mean(umae),
                              "phase_volume_drift": float(M.phase_volume_drift(ua[c1 - 1:, fl]).max()),
                              "alpha_mae_per_step": umae.tolist()}
    row["solver"] = {"phase_volume_drift": float(M.phase_volume_drift(ta[c1 - 1:, fl]).max()),
                     "volume_error": _volume_error(tp[c1:], fl, traj),
                     "alpha_min": float(ta[c1:, fl].min()) if fl.any() else None}
    a0 = ta[0, fl]
    spread = float((a0.max(0).values - a0.min(0).values).max()) if fl.any() else 0.0
    act = M.alpha_activity(ta[c1 - 1:, fl])[1:]
    rate = (ta[c1:, fl] - ta[c1 - 1:-1, fl]).abs().mean(dim=(-1, -2)) if fl.any() else act
    row["alpha_activity"] = {"mixing": spread >= alpha_contrast, "initial_spread": spread,
                             "contrast": alpha_contrast, "per_step": act.tolist(),
                             "rate_per_step": rate.tolist(),
                             "max": float(act.max()) if act.numel() else 0.0,
                             "max20": float(act[:20].max()) if act.numel() else 0.0}
    return row


def mean_rows(rows_per_seed: list) -> list:
    """Per-trajectory rows with the surrogate's entries averaged over the checkpoints (seeds); every other
    entry is the first seed's (they do not depend on the checkpoint)."""
    if len(rows_per_seed) == 1:
        return rows_per_seed[0]
    out = []
    for rs in zip(*rows_per_seed):
        r = dict(rs[0])
        sur = {}
        for k, v in rs[0]["surrogate"].items():
            vals = [x["surrogate"][k] for x in rs]
            if isinstance(v, list):
                sur[k] = np.mean(np.asarray(vals, float), axis=0).tolist()
            elif isinstance(v, (int, float)) and all(isinstance(x, (int, float)) for x in vals):
                sur[k] = float(np.mean(vals))
            else:
                sur[k] = v
        for k in ("alpha_min",):
            if all(x["surrogate"].get(k) is not None for x in rs):
                sur[k] = min(x["surrogate"][k] for x in rs)
        for k in ("alpha_max",):
            if all(x["surrogate"].get(k) is not None for x in rs):
                sur[k] = max(x["surrogate"][k] for x in rs)
        r["surrogate"] = sur
        out.append(r)
    return out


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
                   device, warn=None, repeats: int = 5) -> dict:
    """The speed protocol (:mod:`surrogate.protocol`) on trajectories: ``single`` on the first
    ``speed_scenes`` (the solver re-run for each alone), ``batch`` on the first ``batch`` together
    (one solver batch, one graph); ``num_frames`` output frames after the input window. Each side is
    timed ``repeats`` times, interleaved (solver, surrogate, solver, …), and the entry reports the medians
    and every repeat (:func:`surrogate.protocol.speed_entry`)."""
    c1 = module.history + 1
    n = min(int(num_frames), min(t["position"].shape[1] for t in trajs) - c1)
    if n < 1:
        raise SurrogateError("trajectories too short to time any frame after the input window")
    R = max(int(repeats), 1)
    modes = {}
    single = trajs[:max(int(speed_scenes), 0)]
    if single:
        modes["single"] = single
    bt = trajs[:max(int(batch), 0)]
    if len(bt) > 1:
        modes["batch"] = bt
    elif warn is not None:
        warn(f"batch speed not measured: batch size {batch} with {len(trajs)} trajectories")
    times = {m: ([], []) for m in modes}
    for _ in range(R):
        for mode, ts in modes.items():
            if mode == "single":
                sol = sum(solver_run(_scenes_of([t]), c1 - 1, n, device=device, name=t["key"])["seconds"]
                          for t in ts)
            else:
                sol = solver_run(_scenes_of(ts), c1 - 1, n, device=device, name=f"the batch of {len(ts)}")["seconds"]
            times[mode][0].append(sol)
            times[mode][1].append(time_surrogate(module.model, ts, n, device, batched=mode == "batch"))
    return {mode: speed_entry(mode, [t["key"] for t in ts], [int((t["particle_type"] == FLUID).sum()) for t in ts],
                              n, c1 - 1, times[mode][0], times[mode][1], device)
            for mode, ts in modes.items()}


# ---------------------------------------------------------------------------- evaluate
def _load_all(ckpts: list, device) -> list:
    """The checkpoints (training seeds) of one evaluation; they must agree on what they read."""
    modules = [load_checkpoint(c, device) for c in ckpts]
    ref = modules[0].hparams["dataset_info"]
    for c, m in zip(ckpts[1:], modules[1:]):
        info = m.hparams["dataset_info"]
        for k in ("dim", "num_phases", "param_names", "history", "frame_dt", "particle_radius"):
            if info.get(k) != ref.get(k):
                raise SurrogateError(f"checkpoint {str(c)!r} differs from {str(ckpts[0])!r} in {k} "
                                     f"({info.get(k)!r} vs {ref.get(k)!r}): seeds of one model must share the data")
    return modules


def _progress(items, desc: str, quiet: bool):
    """A progress bar (stderr, one per stage) over ``items``, none with ``quiet``."""
    if quiet:
        return items
    from tqdm import tqdm
    return tqdm(items, desc=f"surrogate evaluate: {desc}", unit="traj", dynamic_ncols=True, file=sys.stderr,
                leave=False)


def _seed_rows(modules, trajs, num_steps, device, sinkhorn_stride, alpha_contrast, quiet):
    """Per checkpoint (seed): roll every trajectory out and score it. Returns (rows per seed, the first seed's
    predictions); the solver-side numbers of later seeds reuse the first's."""
    rows_per_seed, preds0 = [], None
    for n, mod in enumerate(modules):
        tag = f" (seed {n + 1}/{len(modules)})" if len(modules) > 1 else ""
        preds = [predict(mod, t, num_steps, device) for t in _progress(trajs, f"rollout{tag}", quiet)]
        first = rows_per_seed[0] if rows_per_seed else [None] * len(trajs)
        rows_per_seed.append([trajectory_metrics(t, p, sinkhorn_stride, alpha_contrast, reuse=f)
                              for t, p, f in _progress(list(zip(trajs, preds, first)), f"metrics{tag}", quiet)])
        preds0 = preds if preds0 is None else preds0
    return rows_per_seed, preds0


def evaluate(ckpt, data=None, out="metrics.json", split: str = "test", device="cpu",
             plots: Optional[str] = None, num_steps: Optional[int] = None,
             rollout_out: Optional[str] = None, quiet: bool = False, sweep=None,
             num_scenes: Optional[int] = None, speed_scenes: int = 2,
             speed_frames: int = 20, speed_batch: Optional[int] = None,
             sinkhorn_stride: int = 1, alpha_contrast: float = U.MIXING_CONTRAST,
             alpha_rate_threshold: float = U.RATE_THRESHOLD, resamples: int = U.RESAMPLES,
             speed_repeats: int = 5, counterfactuals: Optional[list] = None,
             counterfactual_scenes: int = 8) -> dict:
    """Roll out, compare with the solver and the baselines, time both sides, write ``out``.

    ``ckpt``: one checkpoint or a list (training seeds of one model: every metric is reported with its
    bootstrap interval over scenes with the seeds nested, :mod:`surrogate.uncertainty`).
    ``counterfactuals``: swap texts ``NAME=A:B[,…]`` (:mod:`surrogate.counterfactual`) run on the first
    ``counterfactual_scenes`` trajectories."""
    def warn(msg):
        print(f"surrogate evaluate: warning: {msg}", file=sys.stderr)

    if (data is None) == (sweep is None):
        raise SurrogateError("give one of --data DIR or --sweep SWEEP.yaml")
    ckpts = [ckpt] if isinstance(ckpt, (str, Path)) else list(ckpt)
    if not ckpts:
        raise SurrogateError("give at least one --ckpt")
    modules = _load_all(ckpts, device)
    module = modules[0]
    if data is not None:
        meta, trajs = dataset_trajectories(module, data, split)
        B = int(speed_batch or batch_size_of(data))
        source = {"data": str(data), "split": split}
        dim = int(meta["dim"])
    else:
        frames = None if num_steps is None else int(num_steps)
        trajs, unstable, B = sweep_trajectories(module, sweep, split, num_scenes, frames, device,
                                                speed_batch, warn=warn)
        source = {"sweep": str(sweep), "split": split, "fresh_solver_rollouts": True,
                  "unstable": unstable}
        dim = int(trajs[0]["position"].shape[-1])
    speed = speed_protocol(module, trajs, speed_frames, speed_scenes, B, device, warn, speed_repeats) \
        if speed_scenes else {}
    rows_per_seed, preds0 = _seed_rows(modules, trajs, num_steps, device, sinkhorn_stride, alpha_contrast, quiet)
    rows = mean_rows(rows_per_seed)
    gidx = groups_of(rows)
    groups = group_aggregates(rows, gidx)
    unc = {"resamples": int(resamples), "level": U.LEVEL, "unit": "scene, seeds nested",
           "checkpoints": [str(c) for c in ckpts], "contrast": alpha_contrast,
           "rate_threshold": alpha_rate_threshold,
           "groups": {g: U.uncertainty_of(rows_per_seed, idx, resamples, 0, alpha_contrast, alpha_rate_threshold)
                      for g, idx in gidx.items()}}
    cfs = [counterfactual(modules, trajs, c, counterfactual_scenes, device, num_steps, warn, predict=predict,
                          scenes_of=_scenes_of)
           for c in (counterfactuals or [])]
    report = {
        "checkpoint": str(ckpts[0]), "checkpoints": [str(c) for c in ckpts], **source, "device": str(device),
        "history": module.history, "frame_dt": trajs[0]["frame_dt"], "sinkhorn_stride": sinkhorn_stride,
        "predictors": list(PREDICTORS), "groups": groups, "speed": speed, "uncertainty": unc,
        "alpha_mixing": groups["all"]["alpha_mixing"],
        "alpha_targets": alpha_targets(rows, unc["groups"].get("held_out", {}).get("alpha_mixing"))
        if gidx.get("held_out") else None,
        "counterfactual": {"swaps": cfs} if cfs else None,
        "per_trajectory": _strip(rows),
        "per_seed": [_strip(r) for r in rows_per_seed] if len(rows_per_seed) > 1 else None,
        "definitions": definitions(),
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=_json_default))
    plot_dir = Path(plots) if plots else out.parent / (out.stem + "_plots")
    make_plots(trajs, preds0, rows, plot_dir)
    if rollout_out:
        write_rollout(rollout_out, trajs, preds0, str(ckpts[0]), dim)
    if not quiet:
        print(format_table(report))
        print(f"wrote {out} and plots in {plot_dir}")
    return report


def run_rollout(ckpt, data, out, split="test", device="cpu", num_steps=None, select=None):
    """``surrogate rollout --data``: write the predicted trajectories of ``split`` to ``out``."""
    module = load_checkpoint(ckpt, device)
    meta, trajs = dataset_trajectories(module, data, split, select)
    preds = [predict(module, t, num_steps, device) for t in trajs]
    write_rollout(out, trajs, preds, str(ckpt), int(meta["dim"]))
    frames = sum(p["steps"] for p in preds)
    print(f"wrote {out}: {len(trajs)} trajectories, {frames} predicted frames (scene coordinates)")
    return trajs, preds
