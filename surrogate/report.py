"""What ``surrogate evaluate`` reports: group means, skills and the α goal (:func:`aggregate`,
:func:`groups_of`), the metric definitions, the Markdown tables, the plots, and the rollouts in the
solver's trajectory format (:func:`write_rollout`). The metrics themselves are :mod:`surrogate.metrics`'s,
computed per trajectory by :func:`surrogate.evaluate.trajectory_metrics`.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from . import metrics as M
from .model import FLUID

__all__ = ["aggregate", "groups_of", "group_aggregates", "alpha_targets", "ALPHA_TARGETS", "definitions",
           "format_table", "uncertainty_table", "alpha_targets_table", "counterfactual_table", "speed_table",
           "unstable_line", "make_plots", "write_rollout",
           "PREDICTORS", "POSITION_BASELINES", "POSITION_KEYS", "ALPHA_KEYS", "METRIC_KEYS"]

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


def _group_mean(rows, pred, key):
    vals = [r[pred].get(key) for r in rows if r.get(pred) is not None]
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def _alpha_mixing(rows: list) -> dict:
    """α skill over every predicted frame of the mixing scenes (initial contrast ≥ the rows' threshold),
    chosen before looking at any error (:mod:`surrogate.uncertainty` has the interval)."""
    mixing = [r for r in rows if r["alpha_activity"]["mixing"]]
    s_mod = sum(float(np.sum(r["surrogate"]["alpha_mae_per_step"])) for r in mixing)
    s_base = sum(float(np.sum(r["alpha_unchanged"]["alpha_mae_per_step"])) for r in mixing)
    frames = sum(len(r["surrogate"]["alpha_mae_per_step"]) for r in mixing)
    return {"mixing_trajectories": len(mixing), "frames": frames,
            "contrast": rows[0]["alpha_activity"]["contrast"] if rows else None,
            "max_activity": max((r["alpha_activity"]["max"] for r in mixing), default=0.0),
            "alpha_mae_surrogate": s_mod / frames if frames else None,
            "alpha_mae_unchanged": s_base / frames if frames else None,
            "skill": (1.0 - s_mod / s_base) if frames and s_base > 0 else None}


def aggregate(rows: list) -> Optional[dict]:
    """Group means per predictor, skills and the α skill on mixing scenes of a list of trajectory rows."""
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
    out["alpha_mixing"] = _alpha_mixing(rows)
    return out


def groups_of(rows: list) -> dict:
    """Row indices per group: ``all``, ``in_distribution``, ``held_out``, ``family:<f>``, ``band:<b>``."""
    g = {"all": list(range(len(rows))),
         "in_distribution": [i for i, r in enumerate(rows) if not r["held_out"]],
         "held_out": [i for i, r in enumerate(rows) if r["held_out"]]}
    for fam in sorted({r["family"] for r in rows}):
        g[f"family:{fam}"] = [i for i, r in enumerate(rows) if r["family"] == fam]
    for band in sorted({r.get("band") for r in rows if r.get("band")}):
        g[f"band:{band}"] = [i for i, r in enumerate(rows) if r.get("band") == band]
    return {k: v for k, v in g.items() if v}


def group_aggregates(rows: list, groups: dict) -> dict:
    return {k: aggregate([rows[i] for i in idx]) for k, idx in groups.items()}


#: The α targets of issue 22 item 3 on the held-out scenes.
ALPHA_TARGETS = {"active": 0.02, "min_skill20": 0.0, "max_mae20_quiet": 1e-3, "pooled_mixing_skill": 0.7}


def alpha_targets(rows: list, pooled: Optional[dict]) -> dict:
    """Per held-out scene: α skill over 20 frames ≥ 0 where the solver's α activity (max over the first 20
    predicted frames of mean |α(t) − α(C)|) is ≥ 0.02, else α-MAE20 ≤ 1e-3; and the α skill pooled over
    the held-out mixing scenes (``pooled``: :mod:`surrogate.uncertainty`'s ``alpha_mixing``) ≥ 0.7."""
    t = ALPHA_TARGETS
    per = []
    for r in rows:
        if not r["held_out"]:
            continue
        act = r["alpha_activity"]["max20"]
        s20 = M.skill(r["surrogate"]["alpha_mae20"], [r["alpha_unchanged"]["alpha_mae20"]])
        if act >= t["active"]:
            ok = s20 is not None and s20 >= t["min_skill20"]
            rule = f"skill20 >= {t['min_skill20']:g}"
        else:
            ok = r["surrogate"]["alpha_mae20"] <= t["max_mae20_quiet"]
            rule = f"alpha_mae20 <= {t['max_mae20_quiet']:g}"
        per.append({"key": r["key"], "band": r.get("band"), "activity20": act, "skill20": s20,
                    "alpha_mae20": r["surrogate"]["alpha_mae20"], "rule": rule, "ok": bool(ok)})
    pv = (pooled or {}).get("value")
    pooled_ok = pv is not None and pv >= t["pooled_mixing_skill"]
    return {"targets": dict(t), "per_scene": per, "pooled_mixing": pooled,
            "pooled_ok": bool(pooled_ok), "met": bool(per) and all(p["ok"] for p in per) and pooled_ok}


# ---------------------------------------------------------------------------- writing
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
        "mse_lb*": "LagrangeBench: mean over the trajectory's rows (fluid and walls; never the "
                   "dataset's padding rows) and axes of dx^2; "
                   "mse_lb5/20 absent (null) where the rollout is not longer than the horizon",
        "sinkhorn_fluid20": "ours: debiased Sinkhorn divergence of the fluid clouds, first 20 steps",
        "sinkhorn_lb": "LagrangeBench: ott-jax Sinkhorn divergence of the trajectory's rows, frames 0::stride",
        "ekin_fluid_mse": "ours: MSE of 0.5 mean |v|^2 of the fluid (m^2/s^2)^2",
        "ekin_lb_mse": "LagrangeBench: MSE of dx^D sum_rows |v|^2 over predicted frames",
        "alpha_mae*": "mean |alpha_pred - alpha_true| over fluid particles and phases",
        "phase_volume_drift": "max over the rollout of max_k |sum_i alpha_k(t) - sum_i alpha_k(C)| / N_fluid",
        "skill_*": "1 - surrogate / best baseline (group means); positions vs constant_velocity and "
                   "free_fall, alpha vs alpha_unchanged",
        "alpha_mixing": "mixing scenes chosen in advance (initial alpha contrast, max - min over the fluid at "
                        "frame 0, >= contrast): skill = 1 - sum MAE / sum MAE_unchanged over all their frames",
        "uncertainty": "surrogate.uncertainty: bootstrap over scenes with the seeds nested, 90 % intervals; "
                       "skills at horizons 1/5/20/full, the horizon at which the fluid RMS error reaches one "
                       "spacing, alpha skill on mixing scenes and on frames where the solver's own "
                       "|alpha(t) - alpha(t-1)| >= rate threshold",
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
                 "best baseline (20) | skill_alpha_mae20 | skill_alpha_mae_full | α skill, mixing scenes "
                 "(scenes) | solver phase drift |")
    lines.append("|" + " --- |" * 10)
    for g, agg in report["groups"].items():
        s, aa = agg["skill"], agg["alpha_mixing"]
        lines.append(f"| {g} | {_f(s['skill_mse20'])} | {_f(s['skill_mse_full'])} | "
                     f"{_f(s['skill_mse_lb20'])} | {_f(s['skill_mse_lb_full'])} | "
                     f"{s['best_baseline_mse20']} | {_f(s['skill_alpha_mae20'])} | "
                     f"{_f(s['skill_alpha_mae_full'])} | {_f(aa['skill'])} ({aa['mixing_trajectories']}) | "
                     f"{_f(agg['solver']['phase_volume_drift'])} |")
    if report.get("uncertainty"):
        lines.append("")
        lines.append(uncertainty_table(report["uncertainty"]))
    if report.get("alpha_targets"):
        lines.append("")
        lines.append(alpha_targets_table(report["alpha_targets"]))
    if report.get("counterfactual"):
        lines.append("")
        lines.append(counterfactual_table(report["counterfactual"]))
    if report.get("speed"):
        lines.append("")
        lines.append(speed_table(report["speed"]))
    if report.get("unstable"):
        lines.append("")
        lines.append(unstable_line(report["unstable"]))
    return "\n".join(lines)


def uncertainty_table(unc: dict) -> str:
    """Skills with their 90 % intervals (bootstrap over scenes, seeds nested) per group."""
    from .uncertainty import interval_text

    first = next(iter(unc["groups"].values()))
    lines = [f"Mean [90 % interval], bootstrap over scenes with {first['n_seeds']} seed(s) nested "
             f"({unc['resamples']} resamples); horizon: first predicted frame at which the fluid RMS error "
             f"reaches one particle spacing.", "",
             "| group | scenes | skill mse1 | skill mse5 | skill mse20 | skill mse full | horizon 1 spacing "
             "[frames] | α skill, mixing, all frames (scenes) | α skill, mixing, 20 | α skill, active frames "
             "(frames) |", "|" + " --- |" * 10]
    for g, u in unc["groups"].items():
        am, ar = u.get("alpha_mixing") or {}, u.get("alpha_rate_active") or {}
        lines.append(f"| {g} | {u['n_scenes']} | {interval_text(u.get('skill_mse1'))} | "
                     f"{interval_text(u.get('skill_mse5'))} | {interval_text(u.get('skill_mse20'))} | "
                     f"{interval_text(u.get('skill_mse_full'))} | "
                     f"{interval_text(u.get('horizon_one_spacing'), '{:.1f}')} | "
                     f"{interval_text(am)} ({am.get('n_scenes', 0)}) | "
                     f"{interval_text(u.get('alpha_mixing20'))} | {interval_text(ar)} ({ar.get('frames', 0)}) |")
    per = first.get("skill_mse20", {}).get("per_seed") or []
    if len(per) > 1:
        lines += ["", "Per seed, all scenes: skill mse20 " + ", ".join(f"{x:.3g}" for x in
                                                                       unc["groups"]["all"]["skill_mse20"]["per_seed"])
                  + "; skill mse full " + ", ".join(f"{x:.3g}" for x in
                                                   unc["groups"]["all"]["skill_mse_full"]["per_seed"])]
    return "\n".join(lines)


def alpha_targets_table(t: dict) -> str:
    """The per held-out scene α checks of issue 22 item 3 and the pooled mixing skill."""
    from .uncertainty import interval_text

    lines = ["| held-out scene | band | solver α activity (20) | rule | α skill 20 | α-MAE20 | ok |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for p in t["per_scene"]:
        lines.append(f"| {p['key']} | {p['band'] or '–'} | {_f(p['activity20'])} | {p['rule']} | {_f(p['skill20'])} | "
                     f"{_f(p['alpha_mae20'])} | {'yes' if p['ok'] else 'NO'} |")
    lines.append("")
    lines.append(f"Pooled over the held-out mixing scenes: α skill {interval_text(t['pooled_mixing'])} "
                 f"(target ≥ {t['targets']['pooled_mixing_skill']:g}: {'met' if t['pooled_ok'] else 'not met'}); "
                 f"all α targets {'met' if t['met'] else 'NOT met'}.")
    return "\n".join(lines)


def counterfactual_table(cf: dict) -> str:
    """The counterfactual swaps (:mod:`surrogate.counterfactual`)."""
    lines = ["| swap | scenes | solver RMS response [m] (median) | surrogate RMS response [m] (median) | "
             "response ratio (median [min, max]) | surrogate RMS error [m] (median) | shift / error (median) | "
             "solver ignores it | target | met |",
             "|" + " --- |" * 10]
    for sw in cf["swaps"]:
        lines.append(f"| {sw['label']} | {sw['n_scenes']} | {_f(sw['solver_response'])} | "
                     f"{_f(sw['surrogate_response'])} | {_f(sw['ratio'])} [{_f(sw['ratio_min'])}, "
                     f"{_f(sw['ratio_max'])}] | {_f(sw['model_error'])} | {_f(sw['shift_over_error'])} | "
                     f"{'yes' if sw['ignored'] else 'no'} | {sw['target']} | {'yes' if sw['met'] else 'NO'} |")
    return "\n".join(lines)


def unstable_line(u: dict) -> str:
    """One line on the scenes the sweep's ``unstable`` policy re-drew or skipped (``--sweep``)."""
    red = "; ".join(f"{e['key']} draw {e['draw']} ({e['status']})" for e in u["redrawn"]) or "none"
    sk = "; ".join(f"{e['key']} after {e['draws']} draw(s) ({e['status']})" for e in u["skipped"]) or "none"
    return (f"Unstable scenes (sweep policy {u['policy']}, at most {u['max_redraws']} re-draws, as datagen): "
            f"re-drawn: {red}. Skipped: {sk}.")


def speed_table(speed: dict) -> str:
    """Medians over interleaved repeats, with the range of the paired speedups."""
    lines = ["| mode | device | scenes | fluid particles | frames | repeats | solver s/frame (median) | "
             "surrogate s/frame (median) | solver particle-frames/s | surrogate particle-frames/s | "
             "speedup (median [min, max]) |",
             "|" + " --- |" * 11]
    for mode, e in speed.items():
        lines.append(f"| {mode} | {e['device']} | {e['num_scenes']} | {e['fluid_particles']} | {e['frames']} | "
                     f"{e.get('repeats', 1)} | {_f(e['solver']['s_per_frame'])} | {_f(e['surrogate']['s_per_frame'])} | "
                     f"{_f(e['solver']['particle_frames_per_s'])} | "
                     f"{_f(e['surrogate']['particle_frames_per_s'])} | {_f(e['speedup'])} "
                     f"[{_f(e.get('speedup_min'))}, {_f(e.get('speedup_max'))}] |")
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
