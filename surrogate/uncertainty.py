"""How sure the evaluation is: a bootstrap over scenes with the training seeds nested in them (issue 22
item 1), for the skills at fixed horizons, the horizon at which the fluid RMS error reaches one particle
spacing, and the α skill on mixing scenes.

Inputs are the per-trajectory rows of :func:`surrogate.evaluate.trajectory_metrics`, one list per training
seed (checkpoint), the same trajectories in the same order in every list.

* **Unit.** A resample draws the scenes with replacement and, inside every drawn scene, the seeds with
  replacement (a nested, two-stage bootstrap: scene-to-scene spread and seed-to-seed spread both enter).
  ``resamples`` (2000) resamples from a fixed generator seed, so a report is reproducible; the interval is
  the 5th–95th percentile (90 %). The point value is the statistic on the full sample (every scene, every
  seed), not the bootstrap mean.
* **Skills at horizons 1, 5, 20 and the full rollout** (``skill_mse1/5/20/full``): 1 − Σ_i mean_s M_is /
  min_b Σ_i B_bi with M_is the surrogate's position MSE (ours, fluid) of scene i, seed s, over the first h
  predicted frames, and B_bi the same for trivial baseline b (constant velocity, free fall); the best
  baseline is chosen inside every resample.
* **Horizon to one spacing** (``horizon_one_spacing``): the first predicted frame at which the fluid RMS
  error, sqrt of the mean over scenes and seeds of MSE(t) / dx², reaches 1 (one particle spacing dx),
  interpolated linearly between frames; in frames and seconds. Not reached within the rollout: ``None``
  with ``censored`` (a resample that never reaches it counts as +∞, so an upper bound may be "beyond").
* **α on mixing scenes** (``alpha_mixing``): the scenes chosen in advance by their initial contrast (max
  over phases of max − min of α over the fluid at frame 0 ≥ ``contrast``, 0.3; for body-wise uniform
  starts this is the largest contrast between bodies); skill = 1 − Σ MAE_surrogate / Σ MAE_unchanged over
  **all** their predicted frames (and over the first 20: ``alpha_mixing20``). It never selects frames by the
  "α unchanged" baseline's own error |α(t) − α(C)|.
* **α on active frames** (``alpha_rate_active``): every scene's predicted frames where the solver's own
  frame-to-frame change mean_i,k |α(t) − α(t−1)| ≥ ``rate_threshold``, the same skill on them.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

__all__ = ["HORIZONS", "bootstrap", "uncertainty_of", "horizon_one_spacing", "interval_text", "MIXING_CONTRAST",
           "RATE_THRESHOLD", "RESAMPLES", "LEVEL"]

HORIZONS = {"skill_mse1": 1, "skill_mse5": 5, "skill_mse20": 20, "skill_mse_full": None}
MIXING_CONTRAST = 0.3
RATE_THRESHOLD = 1e-3
RESAMPLES = 2000
LEVEL = 0.9
POSITION_BASELINES = ("constant_velocity", "free_fall")


def _draws(n: int, m: int, resamples: int, seed: int):
    """(scene indices (R, n), seed indices (R, n, m)) of the nested bootstrap."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, n, size=(resamples, n)), rng.integers(0, m, size=(resamples, n, m))


def bootstrap(stat, n: int, m: int, resamples: int = RESAMPLES, seed: int = 0, level: float = LEVEL) -> dict:
    """Point value and ``level`` interval of ``stat(scene_idx (n,), seed_idx (n, m)) -> float`` under the
    nested bootstrap; ``stat`` is also evaluated on the full sample (every scene, every seed once)."""
    full = stat(np.arange(n), np.tile(np.arange(m), (n, 1)))
    if n == 0:
        return {"value": None, "lo": None, "hi": None, "n_scenes": 0, "n_seeds": m}
    si, ki = _draws(n, m, resamples, seed)
    vals = np.array([stat(si[r], ki[r]) for r in range(resamples)], dtype=float)
    q = (1 - level) / 2
    lo, hi = (np.percentile(vals, [100 * q, 100 * (1 - q)]) if np.isfinite(vals).any() else (None, None))
    fin = lambda x: None if x is None or not math.isfinite(x) else float(x)  # noqa: E731
    return {"value": fin(full), "lo": fin(lo), "hi": fin(hi), "n_scenes": n, "n_seeds": m,
            "beyond": bool(np.isinf(vals).any())}


def _ratio_stat(X: np.ndarray, Ys: list):
    """1 − Σ_i mean_s X[i, s] / min_b Σ_i Y_b[i] on a resample (X: (n, m), Y_b: (n,))."""
    def stat(si, ki):
        num = X[si[:, None], ki].mean(-1).sum()
        den = min(float(Y[si].sum()) for Y in Ys)
        return 1.0 - num / den if den > 0 else float("nan")
    return stat


def horizon_one_spacing(e: np.ndarray) -> float:
    """First (fractional) predicted frame, counted from 1, at which sqrt(e(t)) ≥ 1 for a mean curve
    e (T,) of MSE / dx²; +∞ if it is never reached."""
    r = np.sqrt(np.maximum(e, 0.0))
    hit = np.nonzero(r >= 1.0)[0]
    if hit.size == 0:
        return math.inf
    t = int(hit[0])
    if t == 0:  # reached at the first predicted frame: interpolate from 0 error at frame 0
        return float(1.0 / r[0])
    # linear interpolation between frames t (value r[t-1]) and t + 1 (value r[t])
    return float(t + (1.0 - r[t - 1]) / (r[t] - r[t - 1]))


def _per_step(rows_per_seed: list, pred: str, key: str, T: int) -> np.ndarray:
    """(n, m, T) per-step values of predictor ``pred`` (surrogate: one per seed; baselines: seed-free)."""
    return np.stack([np.stack([np.asarray(r[pred][key][:T], float) for r in rows]) for rows in rows_per_seed],
                    axis=1)


def uncertainty_of(rows_per_seed: list, idx: list, resamples: int = RESAMPLES, seed: int = 0,
                   contrast: float = MIXING_CONTRAST, rate_threshold: float = RATE_THRESHOLD) -> dict:
    """The statistics of the module docstring for the scenes ``idx`` (indices into every seed's rows)."""
    rows_per_seed = [[rows[i] for i in idx] for rows in rows_per_seed]
    n, m = len(idx), len(rows_per_seed)
    out = {"n_scenes": n, "n_seeds": m}
    if n == 0:
        return out
    base_rows = rows_per_seed[0]
    T = min(len(r["surrogate"]["mse_fluid_per_step"]) for r in base_rows)
    S = _per_step(rows_per_seed, "surrogate", "mse_fluid_per_step", T)                   # (n, m, T)
    Bs = {b: np.stack([np.asarray(r[b]["mse_fluid_per_step"][:T], float) for r in base_rows])
          for b in POSITION_BASELINES}
    for name, h in HORIZONS.items():
        k = T if h is None else min(h, T)
        X = S[..., :k].mean(-1)
        out[name] = bootstrap(_ratio_stat(X, [B[:, :k].mean(-1) for B in Bs.values()]), n, m, resamples, seed)
        out[name]["frames"] = k
        out[name]["per_seed"] = [float(_ratio_stat(X[:, [s]], [B[:, :k].mean(-1) for B in Bs.values()])(
            np.arange(n), np.zeros((n, 1), int))) for s in range(m)]
    dx2 = np.array([float(r.get("dx") or 1.0) ** 2 for r in base_rows])
    E = S / dx2[:, None, None]

    def hstat(si, ki):
        return horizon_one_spacing(E[si[:, None], ki].mean(axis=(0, 1)))
    h = bootstrap(hstat, n, m, resamples, seed)
    fdt = float(base_rows[0].get("frame_dt") or 0.0)
    h.update(frames=T, censored=h["value"] is None, frame_dt=fdt,
             seconds=None if h["value"] is None else h["value"] * fdt,
             seconds_lo=None if h["lo"] is None else h["lo"] * fdt,
             seconds_hi=None if h["hi"] is None else h["hi"] * fdt,
             rms_spacings_per_step=np.sqrt(E.mean(axis=(0, 1))).tolist())
    out["horizon_one_spacing"] = h
    out["alpha_mixing"], out["alpha_mixing20"] = _alpha_mixing(rows_per_seed, contrast, resamples, seed)
    out["alpha_rate_active"] = _alpha_rate_active(rows_per_seed, rate_threshold, resamples, seed)
    return out


def _alpha_arrays(rows_per_seed: list, sel: list):
    base = rows_per_seed[0]
    T = min(len(base[i]["surrogate"]["alpha_mae_per_step"]) for i in sel)
    A = np.stack([np.stack([np.asarray(rows[i]["surrogate"]["alpha_mae_per_step"][:T], float) for i in sel])
                  for rows in rows_per_seed], axis=1)                                    # (n', m, T)
    U = np.stack([np.asarray(base[i]["alpha_unchanged"]["alpha_mae_per_step"][:T], float) for i in sel])
    return A, U


def _alpha_mixing(rows_per_seed: list, contrast: float, resamples: int, seed: int):
    base = rows_per_seed[0]
    sel = [i for i, r in enumerate(base) if r["alpha_activity"]["initial_spread"] >= contrast]
    info = {"contrast": contrast, "scenes": [base[i]["key"] for i in sel]}
    if not sel:
        return ({**info, "value": None, "lo": None, "hi": None, "n_scenes": 0},
                {**info, "value": None, "lo": None, "hi": None, "n_scenes": 0})
    A, U = _alpha_arrays(rows_per_seed, sel)
    m = len(rows_per_seed)
    out = []
    for k in (A.shape[-1], min(20, A.shape[-1])):
        res = bootstrap(_ratio_stat(A[..., :k].sum(-1), [U[:, :k].sum(-1)]), len(sel), m, resamples, seed)
        res.update(info, frames=k * len(sel), alpha_mae_surrogate=float(A[..., :k].mean()),
                   alpha_mae_unchanged=float(U[:, :k].mean()))
        out.append(res)
    return out[0], out[1]


def _alpha_rate_active(rows_per_seed: list, threshold: float, resamples: int, seed: int) -> dict:
    base = rows_per_seed[0]
    masks = [np.asarray(r["alpha_activity"]["rate_per_step"], float) >= threshold for r in base]
    sel = [i for i, mk in enumerate(masks) if mk.any()]
    info = {"threshold": threshold, "frames": int(sum(int(mk.sum()) for mk in masks)),
            "scenes": [base[i]["key"] for i in sel]}
    if not sel:
        return {**info, "value": None, "lo": None, "hi": None, "n_scenes": 0}
    A, U = _alpha_arrays(rows_per_seed, sel)
    Mk = np.stack([masks[i][:A.shape[-1]] for i in sel]).astype(float)                 # (n', T)
    res = bootstrap(_ratio_stat((A * Mk[:, None]).sum(-1), [(U * Mk).sum(-1)]), len(sel), len(rows_per_seed),
                    resamples, seed)
    res.update(info)
    return res


def interval_text(d: Optional[dict], fmt: str = "{:.3g}") -> str:
    """``value [lo, hi]`` (– where undefined; ``> frames`` for a censored horizon)."""
    if not d or d.get("value") is None:
        if d and d.get("censored"):
            return f"> {d['frames']}"
        return "–"
    hi = "beyond" if d.get("hi") is None and d.get("beyond") else (fmt.format(d["hi"]) if d.get("hi") is not None
                                                                    else "–")
    lo = fmt.format(d["lo"]) if d.get("lo") is not None else "–"
    return f"{fmt.format(d['value'])} [{lo}, {hi}]"
