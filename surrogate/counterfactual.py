"""Faithful conditioning: counterfactual swaps of one material parameter (issue 22 item 4).

A swap ``NAME=A:B[,NAME2=C:D]`` sets the parameter(s) to A (and C) in a scene, then to B (and D), everything
else kept (the scene's particles, seed, geometry and mixtures); the solver runs both versions from t = 0.
The surrogate rolls out from version A's solver input window twice, once with A's parameters and once with
B's: only its conditioning can tell the two apart (from their own windows, a model blind to the parameters
would still "respond" through the windows, which the solver already made differ; that figure is kept as
``surrogate_response_own_windows``). On the predicted frames, for every scene:

* solver response R_solver = RMS over fluid particles and frames of |x_B − x_A| (solver),
* surrogate response R_sur = RMS of x̂(window A, parameters B) − x̂(window A, parameters A) (mean over the
  checkpoints),
* surrogate error E = RMS of x̂(window A, parameters A) − x_A (mean over the checkpoints).

Reported as medians over the scenes: the **response ratio** R_sur / R_solver, and the shift R_sur / E. A
swap the solver **ignores** (median R_solver ≤ ``ignore_fraction`` · median E: its effect is below what
the surrogate can resolve) must not move the surrogate by more than ``max_shift`` of its own error; any
other swap's ratio must lie in ``ratio_band`` (0.75–1.25).
"""
from __future__ import annotations

import copy
import math
from typing import Optional

import numpy as np
import torch

from .errors import SurrogateError
from .model import FLUID

__all__ = ["parse_swap", "counterfactual", "RATIO_BAND", "MAX_SHIFT", "IGNORE_FRACTION"]

RATIO_BAND = (0.75, 1.25)
MAX_SHIFT = 0.10
IGNORE_FRACTION = 0.1


def parse_swap(text: str) -> dict:
    """``"eta0=2:8,C_f=0.01:0.04"`` → {"eta0": (2.0, 8.0), "C_f": (0.01, 0.04)}; one-line error otherwise."""
    out = {}
    for part in str(text).split(","):
        name, sep, rng = part.strip().partition("=")
        a, sep2, b = rng.partition(":")
        try:
            if not (sep and sep2 and name):
                raise ValueError
            out[name.strip()] = (float(a), float(b))
        except ValueError:
            raise SurrogateError(f"--counterfactual {text!r}: expected NAME=A:B[,NAME=A:B], e.g. eta0=2:8") from None
    return out


def _with(scene, values: dict):
    """The resolved scene with parameters set: material numbers by name, ``rho_k``/``viscosity_k`` on phase k."""
    from torchsph.config import Material, scene_numbers

    from .protocol import resolve_scenes

    raw = copy.deepcopy(scene.to_dict())
    for name, v in values.items():
        pre, _, k = name.rpartition("_")
        if name in scene_numbers(Material):
            raw["material"][name] = v
        elif pre in ("rho", "viscosity") and k.isdigit() and int(k) < len(raw["phases"]):
            raw["phases"][int(k)]["density" if pre == "rho" else "viscosity"] = v
        else:
            raise SurrogateError(f"--counterfactual: unknown parameter {name!r} (a material number, rho_K or "
                                 f"viscosity_K)")
    return resolve_scenes(raw, scene.name or "")[0]


def _rms(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(((a - b) ** 2).sum(-1).double().mean().sqrt())


def counterfactual(modules: list, trajs: list, swap_text: str, num_scenes: int, device="cpu",
                   num_steps: Optional[int] = None, warn=None, ignore_fraction: float = IGNORE_FRACTION,
                   max_shift: float = MAX_SHIFT, ratio_band: tuple = RATIO_BAND, *, predict, scenes_of) -> dict:
    """One swap on the first ``num_scenes`` trajectories (module docstring). ``predict(module, traj, steps,
    device)`` and ``scenes_of(trajs)`` are :mod:`surrogate.evaluate`'s (passed in, so that this module does not
    import the one that imports it)."""
    from .truth import trajectories_from_solver
    from .protocol import solver_run

    swap = parse_swap(swap_text)
    module = modules[0]
    c1 = module.history + 1
    pick = trajs[:max(int(num_scenes), 0)]
    if not pick:
        raise SurrogateError("--counterfactual needs at least one scene (--counterfactual-scenes)")
    base = scenes_of(pick)
    info = module.hparams["dataset_info"]
    versions = []
    for side in (0, 1):
        scenes = [_with(sc, {k: v[side] for k, v in swap.items()}) for sc in base]
        T = min(t["position"].shape[1] for t in pick)
        if num_steps is not None:
            T = min(T, c1 + int(num_steps))
        run = solver_run(scenes, c1 - 1, T - c1, device=device, collect=True, keep_going=True,
                         name=f"counterfactual {swap_text} ({'AB'[side]})")
        labels = [{"key": t["key"], "family": t["family"], "held_out": t["held_out"], "band": t.get("band")}
                  for t in pick]
        ok = [k for k, st in enumerate(run["status"]) if st == "ok"] if run["num_frames"] == T else []
        versions.append(({k: t for k, t in zip(ok, trajectories_from_solver(run, scenes, info["param_names"],
                                                                                labels, ok))}))
    both = [k for k in range(len(pick)) if k in versions[0] and k in versions[1]]
    if warn is not None and len(both) < len(pick):
        warn(f"counterfactual {swap_text}: {len(pick) - len(both)} scene(s) failed in the solver and are left out")
    per = []
    for k in both:
        ta, tb = versions[0][k], versions[1][k]
        fl = ta["particle_type"] == FLUID
        steps = min(ta["position"].shape[1], tb["position"].shape[1]) - c1
        xa, xb = ta["position"][fl, c1:c1 + steps], tb["position"][fl, c1:c1 + steps]
        r_sol = _rms(xb, xa)
        r_sur, r_own, err = [], [], []
        ta_b = dict(ta, params=tb["params"])          # A's window, B's parameters
        for mod in modules:
            pa = predict(mod, ta, steps, device)["surrogate"][0][fl, c1:]
            pab = predict(mod, ta_b, steps, device)["surrogate"][0][fl, c1:]
            pb = predict(mod, tb, steps, device)["surrogate"][0][fl, c1:]
            r_sur.append(_rms(pab, pa))
            r_own.append(_rms(pb, pa))
            err.append(_rms(pa, xa))
        rs, e = float(np.mean(r_sur)), float(np.mean(err))
        per.append({"key": ta["key"], "solver_response": r_sol, "surrogate_response": rs, "model_error": e,
                    "surrogate_response_own_windows": float(np.mean(r_own)),
                    "ratio": rs / r_sol if r_sol > 0 else math.inf, "shift_over_error": rs / e if e > 0 else None,
                    "values": {n: list(v) for n, v in swap.items()}})
    if not per:
        raise SurrogateError(f"counterfactual {swap_text}: every scene failed in the solver")
    med = lambda key: float(np.median([p[key] for p in per]))  # noqa: E731
    out = {"label": swap_text, "swap": {n: list(v) for n, v in swap.items()}, "n_scenes": len(per),
           "solver_response": med("solver_response"), "surrogate_response": med("surrogate_response"),
           "model_error": med("model_error"), "ratio": med("ratio"),
           "surrogate_response_own_windows": med("surrogate_response_own_windows"),
           "ratio_min": min(p["ratio"] for p in per), "ratio_max": max(p["ratio"] for p in per),
           "shift_over_error": med("shift_over_error"), "per_scene": per, "n_seeds": len(modules)}
    out["ignored"] = out["solver_response"] <= ignore_fraction * out["model_error"]
    if out["ignored"]:
        out["target"] = f"shift ≤ {max_shift:g} × error"
        out["met"] = out["shift_over_error"] <= max_shift
    else:
        out["target"] = f"ratio in [{ratio_band[0]:g}, {ratio_band[1]:g}]"
        out["met"] = ratio_band[0] <= out["ratio"] <= ratio_band[1]
    return out
