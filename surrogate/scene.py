"""``surrogate rollout --scene SCENE.yaml --ckpt CKPT --out r.h5 [--compare]``: the surrogate on
a scene of your own.

1. The solver builds the input window: frames 0 … C (C = the checkpoint's history) of the scene,
   at the checkpoint's frame interval (the scene's ``frame_dt`` is set to it, with a note, when it
   differs; a different particle radius is refused: the network's radius and statistics are in
   the training data's units).
2. The surrogate rolls out the remaining frames up to the scene's ``t_end``; walls follow the
   scene's prescribed motion (``Walls.state_at``), fluid is predicted.
3. The trajectory is written in the solver's format, in scene coordinates (``torchsph render``
   and ``torchsph export`` read it).
4. A plausibility verdict, each check with its value and bound (:data:`CHECKS`): α bounds
   (every α_k in [−1e-6, 1 + 1e-6], |Σ_k α_k − 1| ≤ 1e-5), phase-volume drift (max_k |ΔΣ_i α_k| /
   N_fluid ≤ 1e-4), volume error (mean |φ − 1| of the predicted frames ≤ 3 × the solver's on the
   input window + 0.02) and particles leaving the scene's domain (0 allowed); non-finite values
   fail every check.
5. ``--compare``: the solver also runs the whole scene; the metrics against it and the trivial
   baselines (:mod:`surrogate.evaluate`) and the speed under the protocol of
   :mod:`surrogate.protocol` (one scene; ``--speed-batch B`` adds B copies of the scene run as
   one batch on both sides) are printed and, with ``--metrics-out``, written as JSON.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from . import metrics as M
from .errors import SurrogateError
from .evaluate import load_checkpoint, predict, trajectory_metrics
from .report import _json_default, aggregate, format_table, write_rollout
from .truth import _check_frame, _info, n_frames_of
from .model import FLUID
from .protocol import (kinematic_positions, params_of_scene, resolve_scenes, solver_run,
                       speed_entry, time_surrogate)

__all__ = ["rollout_scene", "verdict", "CHECKS"]

CHECKS = {"alpha_tolerance": 1e-6, "alpha_sum_tolerance": 1e-5, "max_phase_volume_drift": 1e-4,
          "volume_error_factor": 3.0, "volume_error_slack": 0.02, "max_leaving": 0}


def _load_scene(module, path, overrides):
    from torchsph.api import ConfigError, load_config

    info = _info(module)
    try:
        scenes = load_config(path, list(overrides or []))
    except ConfigError as exc:
        raise SurrogateError(str(exc).splitlines()[0]) from None
    if len(scenes) != 1:
        raise SurrogateError(f"{path}: holds {len(scenes)} scenes; give one scene")
    sc = scenes[0]
    if sc.dim != info["dim"] or len(sc.phases) != info["num_phases"]:
        raise SurrogateError(f"checkpoint was trained on dimension {info['dim']} with "
                             f"{info['num_phases']} phases, {path} has {sc.dim} and {len(sc.phases)}")
    fdt = float(info["frame_dt"])
    if abs(float(sc.frame_dt) - fdt) > 1e-9 * fdt:
        print(f"surrogate rollout: note: frame_dt set to the checkpoint's {fdt:g} s "
              f"(the scene has {sc.frame_dt:g} s)", file=sys.stderr)
        sc = resolve_scenes(_with(path, list(overrides or []) + [f"frame_dt={fdt!r}"]))[0]
    _check_frame(module, float(sc.frame_dt), float(sc.particle_radius), str(path))
    return sc


def _with(path, overrides):
    from torchsph.api import ConfigError, load_config

    try:
        return load_config(path, overrides)
    except ConfigError as exc:
        raise SurrogateError(str(exc).splitlines()[0]) from None


def _traj(module, sc, run, T: int, truth: bool) -> dict:
    """A trajectory dict (:mod:`surrogate.evaluate`) from the solver's frames: the ground truth for
    every frame (``truth``) or the input window plus the prescribed wall motion."""
    from torchsph.schema import rest_volume

    pt = torch.from_numpy(run["particle_type"][0])
    n = pt.shape[0]
    D, K = sc.dim, len(sc.phases)
    pos = np.zeros((n, T, D), np.float32)
    al = np.zeros((n, T, K), np.float32)
    got = len(run["frames"])
    for k in range(got):
        pos[:, k], al[:, k] = run["frames"][k][0]
    if not truth:
        kin = (pt != FLUID).numpy()
        pos[kin] = kinematic_positions(run["walls"], run["boundary_counts"], float(sc.frame_dt),
                                       T)[0].transpose(1, 0, 2)
    r = float(sc.particle_radius)
    return {"key": sc.name or "scene", "family": "scene",
            "held_out": 0, "attrs": {"domain_min": list(sc.domain.min), "domain_max": list(sc.domain.max)},
            "config": None, "scene": sc, "position": torch.from_numpy(pos), "alpha": torch.from_numpy(al),
            "particle_type": pt,
            "params": torch.tensor(params_of_scene(sc, _info(module)["param_names"]), dtype=torch.float32),
            "gravity": np.asarray(sc.gravity, np.float64), "num_rows": n, "padded_rows": n,
            "offset": np.zeros(D), "frame_dt": float(sc.frame_dt), "radius": r,
            "V0": rest_volume(r, D, bool(sc.calibrate_V0)), "dx": 2 * r}


def verdict(traj: dict, pred: dict) -> dict:
    """The plausibility checks of the module docstring on a surrogate rollout."""
    c1 = pred["c1"]
    fl = traj["particle_type"] == FLUID
    pos = pred["surrogate"][0].transpose(0, 1)[c1:, fl]
    al = pred["surrogate"][1].transpose(0, 1)[c1:, fl]
    win = traj["position"].transpose(0, 1)[c1 - 1]
    sc = traj["scene"]
    finite = bool(torch.isfinite(pos).all() and torch.isfinite(al).all())
    checks = []
    a_lo, a_hi = (float(al.min()), float(al.max())) if al.numel() else (0.0, 1.0)
    s_err = float((al.sum(-1) - 1).abs().max()) if al.numel() else 0.0
    tol = CHECKS["alpha_tolerance"]
    checks.append(("alpha_bounds", f"α in [{a_lo:.3g}, {a_hi:.3g}], max |Σα − 1| {s_err:.2g}",
                   f"[−{tol:g}, 1 + {tol:g}], {CHECKS['alpha_sum_tolerance']:g}",
                   finite and a_lo >= -tol and a_hi <= 1 + tol and s_err <= CHECKS["alpha_sum_tolerance"]))
    drift = float(M.phase_volume_drift(torch.cat([traj["alpha"][fl, c1 - 1][None], al])).max())
    checks.append(("phase_volume_drift", f"{drift:.3g}", f"≤ {CHECKS['max_phase_volume_drift']:g}",
                   finite and drift <= CHECKS["max_phase_volume_drift"]))
    dim = pos.shape[-1]
    kin = traj["position"].transpose(0, 1)[c1:, ~fl]
    vol = float(np.mean([float((M.volume_ratio(x, xb, traj["radius"], dim, traj["V0"]) - 1).abs().mean())
                         for x, xb in zip(pos, kin)])) if finite and len(pos) else float("nan")
    ref = float((M.volume_ratio(win[fl], win[~fl], traj["radius"], dim, traj["V0"]) - 1).abs().mean())
    bound = CHECKS["volume_error_factor"] * ref + CHECKS["volume_error_slack"]
    checks.append(("volume_error", f"{vol:.3g} (solver on the input window: {ref:.3g})", f"≤ {bound:.3g}",
                   finite and vol <= bound))
    lo = torch.tensor(sc.domain.min, dtype=pos.dtype)
    hi = torch.tensor(sc.domain.max, dtype=pos.dtype)
    out = ~((pos >= lo) & (pos <= hi)).all(-1)                     # (T, N_fluid)
    leaving = int(out.any(0).sum()) if finite else int(fl.sum())
    checks.append(("leaving_domain", f"{leaving} fluid particles", f"≤ {CHECKS['max_leaving']}",
                   finite and leaving <= CHECKS["max_leaving"]))
    ok = all(c[3] for c in checks)
    return {"plausible": ok, "finite": finite,
            "checks": [{"name": n, "value": v, "bound": b, "ok": bool(g)} for n, v, b, g in checks]}


def rollout_scene(ckpt, scene_path, out, compare: bool = False, device="cpu",
                  overrides: Optional[list] = None, speed_batch: int = 1,
                  metrics_out: Optional[str] = None, sinkhorn_stride: int = 1,
                  quiet: bool = False) -> dict:
    """The command of the module docstring; returns {"verdict", "metrics", "speed", "seconds"}."""
    module = load_checkpoint(ckpt, device)
    sc = _load_scene(module, scene_path, overrides)
    c1 = module.history + 1
    T = n_frames_of(sc)
    if T < c1 + 1:
        raise SurrogateError(f"{scene_path}: t_end = {sc.t_end:g} s gives {T} frames; the surrogate "
                             f"needs more than its {c1}-frame input window (t_end > "
                             f"{(c1) * float(sc.frame_dt):g} s)")
    steps = T - c1
    name = str(scene_path)
    run = solver_run([sc], c1 - 1, steps if compare else 0, device=device, collect=True, name=name)
    traj = _traj(module, sc, run, T, truth=compare)
    t0 = time.perf_counter()
    pred = predict(module, traj, steps, device)
    wall = time.perf_counter() - t0
    traj["key"] = Path(name).stem
    write_rollout(out, [traj], [pred], str(ckpt), sc.dim)
    v = verdict(traj, pred)
    result = {"scene": name, "out": str(out), "steps": steps, "input_frames": c1, "verdict": v,
              "rollout_seconds_incl_baselines": wall}
    lines = [f"wrote {out}: {T} frames ({c1} from the solver, {steps} predicted), scene coordinates",
             f"verdict: {'plausible' if v['plausible'] else 'IMPLAUSIBLE'}"]
    for c in v["checks"]:
        lines.append(f"  {'ok ' if c['ok'] else 'BAD'} {c['name']}: {c['value']} (bound {c['bound']})")
    if compare:
        row = trajectory_metrics(traj, pred, sinkhorn_stride)
        agg = aggregate([row])
        fluid = [int((traj["particle_type"] == FLUID).sum())]
        sur = time_surrogate(module.model, [traj], steps, device, batched=False)
        speed = {"single": speed_entry("single", [traj["key"]], fluid, steps, c1 - 1,
                                       run["seconds"], sur, device)}
        if speed_batch and int(speed_batch) > 1:
            B = int(speed_batch)
            sol = solver_run([sc] * B, c1 - 1, steps, device=device, name=f"{B} copies of {name}")
            sur_b = time_surrogate(module.model, [traj] * B, steps, device, batched=True)
            speed["batch"] = speed_entry("batch", [traj["key"]] * B, fluid * B, steps, c1 - 1,
                                         sol["seconds"], sur_b, device)
        report = {"groups": {"scene": agg}, "speed": speed}
        lines.append(format_table(report))
        result.update(metrics=agg, speed=speed, per_trajectory=row)
    if metrics_out:
        Path(metrics_out).parent.mkdir(parents=True, exist_ok=True)
        Path(metrics_out).write_text(json.dumps(result, indent=2, default=_json_default))
    if not quiet:
        print("\n".join(lines))
    return result

