"""``surrogate rollout`` and ``surrogate evaluate``: roll a checkpoint out on a split, write it
in the solver's trajectory format, compare it with the solver.

Metrics (JSON, fluid particles, mean over trajectories):

* ``mse5``, ``mse20``, ``mse_full`` — position MSE (|Δx|² summed over axes, mean over particles)
  averaged over the first 5 / 20 / all predicted frames (LagrangeBench's MSE5/MSE20);
* ``alpha_mae20`` — mean |α_pred − α_true| over the first 20 predicted frames;
* ``sinkhorn20`` — debiased Sinkhorn divergence (:func:`metrics.sinkhorn_divergence`) between
  predicted and solver fluid clouds, averaged over the first 20 predicted frames;
* ``ekin_mse`` — MSE over predicted frames of the specific kinetic energy ½⟨|v|²⟩ (m²/s²);
* ``volume_error`` — mean |φ − 1| of the predicted fluid states (φ_i = Σ_j V0 W_ij, h = 4r,
  V0 = (2r)^D, boundary V_b = V0); ``volume_error_solver`` is the same on the solver frames
  (free-surface particles have φ < 1 in both, so compare the two);
* ``surrogate_s_per_frame`` (wall time of the rollout loop / predicted frames, after one
  warm-up step), ``solver_s_per_frame`` (see :func:`time_solver`), ``speedup``.

The same keys are reported for the held-out-mixture scenes (trajectory attr ``held_out = 1``)
under ``"held_out"`` and for the others under ``"in_distribution"``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import yaml

from . import metrics as M
from .data import TrajectoryFile, load_metadata
from .checkpoint import load_checkpoint_dict
from .errors import SurrogateError
from .model import FLUID, rollout
from .module import SurrogateModule, check_compatible

__all__ = ["load_checkpoint", "rollout_split", "write_rollout", "evaluate", "time_solver",
           "METRIC_KEYS"]

METRIC_KEYS = ("mse5", "mse20", "mse_full", "alpha_mae20", "sinkhorn20", "ekin_mse",
               "volume_error", "volume_error_solver", "surrogate_s_per_frame",
               "solver_s_per_frame", "speedup")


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


def _open_split(module, data, split):
    meta = load_metadata(data)
    info = {"dim": int(meta["dim"]), "num_phases": int(meta["num_phases"]),
            "param_names": list(meta["param_names"])}
    check_compatible(module.hparams["dataset_info"], info)
    tf = TrajectoryFile(Path(data) / f"{split}.h5", meta["param_names"])
    if len(tf) == 0:
        raise SurrogateError(f"split {split!r} of {str(data)!r} holds no trajectories")
    short = [k for k, t in zip(tf.keys, tf.lengths) if t < module.history + 2]
    if short:
        raise SurrogateError(f"trajectory {short[0]} of {split}.h5 is shorter than "
                             f"history + 2 = {module.history + 2} frames")
    return meta, tf


def _sync(device):
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def rollout_split(module: SurrogateModule, data, split: str = "test", device="cpu",
                  num_steps: Optional[int] = None, select: Optional[list[int]] = None):
    """Roll out every trajectory of a split; yields dicts with prediction and ground truth."""
    meta, tf = _open_split(module, data, split)
    model = module.model
    idx = range(len(tf)) if select is None else select
    for i in idx:
        if not 0 <= i < len(tf):
            raise SurrogateError(f"trajectory index {i} out of range (split has {len(tf)})")
        d = tf.read(i)
        pos, al = d["position"].to(device), d["alpha"].to(device)
        ptype, params = d["particle_type"].to(device), d["params"].to(device)[None]
        steps = pos.shape[1] - model.history - 1
        steps = steps if num_steps is None else min(int(num_steps), steps)
        c1 = model.history + 1
        with torch.no_grad():  # warm-up: graph cap and allocator
            model.step(pos[:, :c1], al[:, c1 - 1], ptype, None, params)
        _sync(device)
        t0 = time.perf_counter()
        p_pos, p_al = rollout(model, pos, al, ptype, None, params, steps)
        _sync(device)
        secs = time.perf_counter() - t0
        yield {"index": i, "key": tf.keys[i], "attrs": tf.attrs[i], "particle_type": ptype,
               "pred_position": p_pos, "pred_alpha": p_al, "true_position": pos[:, : c1 + steps],
               "true_alpha": al[:, : c1 + steps], "seconds": secs, "steps": steps,
               "history": model.history, "meta": meta}


# ---------------------------------------------------------------------------- writing
def write_rollout(path, results: list[dict], frame_dt: float, dim: int, dt, ckpt: str) -> None:
    """Write rollouts in the solver's trajectory format (``torchsph render`` reads it) with the
    solver's own writer (:class:`torchsph.io.TrajectoryWriter`)."""
    scenes = []
    for r in results:
        pos = r["pred_position"].transpose(0, 1).cpu().numpy()          # (T, N, D)
        al = r["pred_alpha"].transpose(0, 1).cpu().numpy()
        vel = np.zeros_like(pos)
        vel[1:] = (pos[1:] - pos[:-1]) / frame_dt
        vel[0] = vel[1] if len(vel) > 1 else 0.0
        attrs = {k: v for k, v in r["attrs"].items() if isinstance(v, (int, float, str))}
        attrs.update(source="surrogate", checkpoint=str(ckpt), dataset_group=r["key"])
        scenes.append(dict(name=r["key"], position=pos, velocity=vel, alpha=al,
                           particle_type=r["particle_type"].cpu().numpy(), attrs=attrs))
    from torchsph.io import SceneInfo, TrajectoryWriter

    cfg = yaml.safe_dump({"surrogate_checkpoint": str(ckpt)})
    infos = [SceneInfo(name=s["name"], particle_type=s["particle_type"],
                       num_phases=s["alpha"].shape[-1], attrs=s["attrs"]) for s in scenes]
    t_max = max(len(s["position"]) for s in scenes)
    with TrajectoryWriter(path, dim=dim, dt=dt, frame_dt=frame_dt, method="surrogate",
                          config_yaml=cfg, seed=0, scenes=infos) as w:
        for t in range(t_max):
            frames, diags = [], []
            for s in scenes:
                if t < len(s["position"]):
                    frames.append({k: s[k][t] for k in ("position", "velocity", "alpha")})
                    fl = s["particle_type"] == FLUID
                    ek = 0.5 * float((s["velocity"][t][fl] ** 2).sum(-1).mean()) if fl.any() else 0.0
                    diags.append({"time": t * frame_dt, "kinetic_energy": ek})
                else:
                    frames.append(None)
                    diags.append(None)
            w.write_frame(frames, diags)


# ---------------------------------------------------------------------------- solver timing
def time_solver(config_yaml: str, device="cpu", dtype="float32",
                t_end: Optional[float] = None) -> Optional[float]:
    """Seconds per frame of the solver on one scene, re-run through ``torchsph.api.simulate``.

    The scene is the trajectory's ``config`` attr (resolved scene YAML), validated again by
    ``torchsph.api.load_config``; ``t_end`` shortens the run (None: the scene's own t_end).
    ``simulate`` reports ``num_frames`` including the initial frame at t = 0, so the time is
    divided by ``num_frames − 1`` simulated frames.

    Returns None if ``torchsph.api`` is not importable (then the caller falls back to the
    trajectory attr ``solver_s_per_frame`` of older datasets; datagen now keeps wall-clock figures
    in the dataset's manifest, so the attr is usually absent and the figure is then None). Raises
    whatever the solver raises on a bad scene.
    """
    try:
        from torchsph.api import load_config, simulate
    except ImportError:
        return None
    cfg = yaml.safe_load(config_yaml) if isinstance(config_yaml, str) else dict(config_yaml)
    scenes = load_config(cfg)[:1]
    tdt = getattr(torch, dtype) if isinstance(dtype, str) else dtype
    res = simulate(scenes, device=device, dtype=tdt, t_end=t_end)
    return float(res.seconds) / max(int(res.num_frames) - 1, 1)


def _solver_seconds(r: dict, mode: str, device, t_end, warn) -> tuple[Optional[float], str]:
    attr = (r.get("attrs") or {}).get("solver_s_per_frame")  # absent in datasets of datagen >= issue 10
    try:
        attr = float(attr) if attr is not None else None
    except (TypeError, ValueError):
        attr = None
    if mode in ("auto", "api") and r["attrs"].get("config"):
        try:
            s = time_solver(r["attrs"]["config"], device=device, t_end=t_end)
            if s is not None:
                return s, "api"
            if mode == "api":
                warn("torchsph.api is not importable; using the recorded solver_s_per_frame")
        except Exception as exc:  # noqa: BLE001 - timing is auxiliary: fall back, say why
            warn(f"solver timing of {r['key']} failed ({type(exc).__name__}: "
                 f"{str(exc).splitlines()[0] if str(exc) else ''}); using the recorded value")
    if mode == "none":
        return None, "none"
    return attr, ("attr" if attr is not None else "none")


# ---------------------------------------------------------------------------- metrics
def _discretisation(r: dict, meta: dict) -> dict:
    """r and V0 of a trajectory from its attributes or the dataset metadata (torchsph.schema)."""
    from torchsph.schema import read_discretisation

    try:
        return read_discretisation(r["attrs"], meta)
    except ValueError:
        raise SurrogateError(f"trajectory {r['key']} has no particle_radius attr") from None


def trajectory_metrics(r: dict, frame_dt: float, sinkhorn_steps: int = 20) -> dict:
    c1 = r["history"] + 1
    fl = r["particle_type"] == FLUID
    pp, tp = r["pred_position"].transpose(0, 1), r["true_position"].transpose(0, 1)
    pa, ta = r["pred_alpha"].transpose(0, 1), r["true_alpha"].transpose(0, 1)
    mse = M.position_mse(pp[c1:, fl], tp[c1:, fl])
    amae = M.alpha_mae(pa[c1:, fl], ta[c1:, fl])
    n_sk = min(sinkhorn_steps, len(mse))
    sk = torch.stack([M.sinkhorn_divergence(pp[c1 + t, fl], tp[c1 + t, fl]) for t in range(n_sk)])
    ek_p = M.kinetic_energy(pp[c1 - 1:, fl], frame_dt)
    ek_t = M.kinetic_energy(tp[c1 - 1:, fl], frame_dt)
    rad, V0, dim = r["radius"], r.get("V0"), pp.shape[-1]
    vol_p = torch.stack([(M.volume_ratio(pp[t, fl], pp[t, ~fl], rad, dim, V0) - 1).abs().mean()
                         for t in range(c1, len(pp))])
    vol_t = torch.stack([(M.volume_ratio(tp[t, fl], tp[t, ~fl], rad, dim, V0) - 1).abs().mean()
                         for t in range(c1, len(tp))])
    return {
        "key": r["key"], "held_out": int(r["attrs"].get("held_out", 0)), "steps": len(mse),
        "mse_per_step": mse.tolist(), "alpha_mae_per_step": amae.tolist(),
        "mse5": float(mse[:5].mean()), "mse20": float(mse[:20].mean()),
        "mse_full": float(mse.mean()), "alpha_mae20": float(amae[:20].mean()),
        "sinkhorn20": float(sk.mean()), "ekin_mse": float(((ek_p - ek_t) ** 2).mean()),
        "volume_error": float(vol_p.mean()), "volume_error_solver": float(vol_t.mean()),
        "surrogate_s_per_frame": r["seconds"] / max(len(mse), 1),
    }


def _aggregate(rows: list[dict]) -> Optional[dict]:
    if not rows:
        return None
    out = {}
    for k in ("mse5", "mse20", "mse_full", "alpha_mae20", "sinkhorn20", "ekin_mse",
              "volume_error", "volume_error_solver", "surrogate_s_per_frame"):
        out[k] = float(np.mean([r[k] for r in rows]))
    sol = [r["solver_s_per_frame"] for r in rows if r.get("solver_s_per_frame") is not None]
    out["solver_s_per_frame"] = float(np.mean(sol)) if sol else None
    s = out["surrogate_s_per_frame"]
    out["speedup"] = (out["solver_s_per_frame"] / s if out["solver_s_per_frame"] and s > 0
                      else None)
    out["num_trajectories"] = len(rows)
    return out


def evaluate(ckpt, data, out, split: str = "test", device="cpu", plots: Optional[str] = None,
             solver_timing: str = "auto", solver_t_end: Optional[float] = None,
             solver_scenes: int = 2, num_steps: Optional[int] = None,
             rollout_out: Optional[str] = None, quiet: bool = False) -> dict:
    """Roll out ``split``, compute the metrics, write ``out`` (JSON) and the plots."""
    def warn(msg):
        print(f"surrogate evaluate: warning: {msg}", file=sys.stderr)

    module = load_checkpoint(ckpt, device)
    results = list(rollout_split(module, data, split, device, num_steps))
    meta = results[0]["meta"]
    frame_dt = float(meta["dt"]) * float(meta["write_every"])
    rows, sources = [], set()
    for k, r in enumerate(results):
        disc = _discretisation(r, meta)
        r["radius"], r["V0"] = disc["particle_radius"], disc["V0"]
        row = trajectory_metrics(r, frame_dt)
        mode = solver_timing if k < solver_scenes or solver_timing in ("attr", "none") else "attr"
        t_end = solver_t_end if solver_t_end is not None else 20 * frame_dt
        row["solver_s_per_frame"], src = _solver_seconds(r, mode, device, t_end, warn)
        sources.add(src)
        rows.append(row)
    report = _aggregate(rows)
    report.update({
        "split": split, "checkpoint": str(ckpt), "data": str(data), "device": str(device),
        "solver_timing_source": "+".join(sorted(sources)),
        "in_distribution": _aggregate([r for r in rows if not r["held_out"]]),
        "held_out": _aggregate([r for r in rows if r["held_out"]]),
        "per_trajectory": rows,
    })
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    plot_dir = Path(plots) if plots else out.parent / (out.stem + "_plots")
    make_plots(results, rows, plot_dir)
    if rollout_out:
        write_rollout(rollout_out, results, frame_dt, int(meta["dim"]), meta["dt"], str(ckpt))
    if not quiet:
        keys = ("mse5", "mse20", "mse_full", "alpha_mae20", "sinkhorn20", "ekin_mse",
                "volume_error", "surrogate_s_per_frame", "solver_s_per_frame", "speedup")
        print("  ".join(f"{k}={_fmt(report[k])}" for k in keys))
        print(f"wrote {out} and plots in {plot_dir}")
    return report


def _fmt(v):
    return "n/a" if v is None else f"{v:.4g}"


# ---------------------------------------------------------------------------- plots
def make_plots(results: list[dict], rows: list[dict], out_dir: Path) -> list[Path]:
    """error_vs_step.png, alpha_error_vs_step.png, frames.png (surrogate vs solver, by α)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, fname, ylabel, logy in (("mse_per_step", "error_vs_step.png", "position MSE", True),
                                     ("alpha_mae_per_step", "alpha_error_vs_step.png",
                                      "α MAE", False)):
        fig, ax = plt.subplots(figsize=(6, 4))
        for label, sel in (("in-distribution", 0), ("held-out mixture", 1)):
            curves = [np.asarray(r[key]) for r in rows if r["held_out"] == sel]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            mean = np.mean([c[:n] for c in curves], axis=0)
            ax.plot(np.arange(1, n + 1), mean, label=f"{label} ({len(curves)})")
        if logy:
            ax.set_yscale("log")
        ax.set_xlabel("rollout step")
        ax.set_ylabel(ylabel)
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=100)
        plt.close(fig)
        paths.append(out_dir / fname)

    r = results[0]
    fl = (r["particle_type"] == FLUID).cpu().numpy()
    pp = r["pred_position"].transpose(0, 1).cpu().numpy()
    tp = r["true_position"].transpose(0, 1).cpu().numpy()
    pa = r["pred_alpha"].transpose(0, 1).cpu().numpy()
    ta = r["true_alpha"].transpose(0, 1).cpu().numpy()
    c1 = r["history"] + 1
    times = sorted(set(np.linspace(c1, len(pp) - 1, 4).round().astype(int).tolist()))
    ax_y = pp.shape[-1] - 1
    fig, axes = plt.subplots(2, len(times), figsize=(3 * len(times), 6), squeeze=False)
    for col, t in enumerate(times):
        for row, (pos, al, name) in enumerate(((pp, pa, "surrogate"), (tp, ta, "solver"))):
            ax = axes[row, col]
            ax.scatter(pos[t, ~fl, 0], pos[t, ~fl, ax_y], s=2, c="0.6")
            sc = ax.scatter(pos[t, fl, 0], pos[t, fl, ax_y], s=4, c=al[t, fl, -1], cmap="viridis",
                            vmin=0, vmax=1)
            ax.set_aspect("equal")
            ax.set_title(f"{name}, frame {t}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.colorbar(sc, ax=axes.ravel().tolist(), shrink=0.6, label="α (last phase)")
    fig.savefig(out_dir / "frames.png", dpi=100)
    plt.close(fig)
    paths.append(out_dir / "frames.png")
    return paths


def run_rollout(ckpt, data, out, split="test", device="cpu", num_steps=None, select=None):
    """``surrogate rollout``: write the predicted trajectories of ``split`` to ``out``."""
    module = load_checkpoint(ckpt, device)
    results = list(rollout_split(module, data, split, device, num_steps, select))
    meta = results[0]["meta"]
    frame_dt = float(meta["dt"]) * float(meta["write_every"])
    write_rollout(out, results, frame_dt, int(meta["dim"]), meta["dt"], str(ckpt))
    secs = sum(r["seconds"] for r in results)
    frames = sum(r["steps"] for r in results)
    print(f"wrote {out}: {len(results)} trajectories, {frames} predicted frames, "
          f"{secs / max(frames, 1):.4g} s/frame")
    return results

