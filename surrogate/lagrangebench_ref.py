"""LagrangeBench's own GNS beside ours on the same data (issue 22 item 5).

    python -m surrogate.lagrangebench_ref --data DATA --rollouts LB_OUT --ckpt C [--ckpt C2 …] --out CMP.json

``LB_OUT`` is what ``benchmarks/validation/lagrangebench_roundtrip.sh`` keeps with ``LB_OUT`` set: its GNS's
test rollouts (``rollouts/rollout_<i>.npz``, positions of every row, the first frames its input window) and
its own metrics (``lb_metrics.json``). Both models are scored **by the same code** (:mod:`surrogate.metrics`)
on the same trajectories (the stored test split of ``DATA``) and the same predicted frames: LagrangeBench's
definitions (``mse_lb5/20/full``, ``sinkhorn_lb``, ``ekin_lb_mse``; the trajectory's own rows, no padding)
and ours (``mse_fluid20/full``), each with the skill over constant velocity. LagrangeBench's GNS sees
positions (and the particle type) only: no phase fractions and no material parameters, so it predicts no
α and cannot tell two materials apart; ours conditions on both. Its own printed figures (on the padded
rows LagrangeBench divides by) are copied under ``lagrangebench_own``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from . import metrics as M
from .errors import SurrogateError

__all__ = ["compare", "score_rollouts", "main"]

KEYS = ("mse_lb5", "mse_lb20", "mse_lb_full", "sinkhorn_lb", "ekin_lb_mse", "mse_fluid20", "mse_fluid_full")


def _score(pred: torch.Tensor, true: torch.Tensor, pt: torch.Tensor, c1: int, frame_dt: float, dx: float,
           stride: int) -> dict:
    """LagrangeBench's and our metrics of one rollout (T, N, D) of the real rows, frames c1… predicted."""
    fl = pt == 0
    mse = M.position_mse(pred[c1:, fl], true[c1:, fl])
    lb = M.lagrangebench_mse(pred[c1:], true[c1:])
    out = {"mse_lb5": M.lagrangebench_horizon(lb, 5), "mse_lb20": M.lagrangebench_horizon(lb, 20),
           "mse_lb_full": float(lb.double().mean()), "mse_fluid20": float(mse[:20].double().mean()),
           "mse_fluid_full": float(mse.double().mean()),
           "ekin_lb_mse": M.lagrangebench_ekin(pred[c1:], true[c1:], frame_dt, dx, pred.shape[-1])["mse"],
           "sinkhorn_lb": float(M.lagrangebench_sinkhorn(pred[c1:], true[c1:], stride).double().mean())
           if stride else None}
    return out


def score_rollouts(data, rollouts, split: str = "test", stride: int = 1) -> dict:
    """LagrangeBench-GNS rollouts (``rollouts/rollout_<i>.npz``) against the stored split, and the constant-
    velocity baseline on the same frames."""
    from .data import TrajectoryFile, load_metadata

    meta = load_metadata(data)
    tf = TrajectoryFile(Path(data) / f"{split}.h5", meta["param_names"])
    files = sorted(Path(rollouts).glob("rollouts/rollout_*.npz"), key=lambda p: int(p.stem.split("_")[1]))
    if not files:
        raise SurrogateError(f"{rollouts}: no rollouts/rollout_<i>.npz (run the roundtrip script with LB_OUT)")
    lbm = json.loads((Path(rollouts) / "lb_metrics.json").read_text())
    c1 = int(lbm["input_seq_length"])
    frame_dt = float(meta["dt"]) * float(meta["write_every"])
    dx = float(meta.get("dx") or 2 * float(meta["particle_radius"]))
    rows = []
    for f in files:
        i = int(f.stem.split("_")[1])
        if i >= len(tf):
            continue
        z = np.load(f)
        n = tf.num_particles[i]
        g = tf.file()[tf.keys[i]]
        T = min(z["predicted"].shape[0], g["position"].shape[0])
        true = torch.from_numpy(np.asarray(g["position"][:T, :n], np.float32))
        pred = torch.from_numpy(np.asarray(z["predicted"][:T, :n], np.float32))
        if not np.allclose(np.asarray(z["true"][:T, :n]), true.numpy(), atol=1e-5):
            raise SurrogateError(f"{f}: its ground truth is not trajectory {tf.keys[i]} of {split}.h5")
        pt = torch.from_numpy(np.asarray(g["particle_type"][:n], np.int64))
        cv = M.baseline_positions(true.transpose(0, 1), pt, c1, T - c1).transpose(0, 1)
        rows.append({"key": tf.keys[i], "held_out": int(tf.attrs[i].get("held_out", 0)),
                     "band": str(tf.attrs[i].get("held_out_band") or "") or None, "frames": T - c1,
                     "lagrangebench_gns": _score(pred, true, pt, c1, frame_dt, dx, stride),
                     "constant_velocity": _score(cv, true, pt, c1, frame_dt, dx, stride)})
    own = {}
    for r in lbm["per_rollout"].values():
        for k, v in r.items():
            if isinstance(v, dict):
                v = v.get("mse")
            if v is not None:
                own.setdefault(k, []).append(float(np.mean(v)))
    return {"rows": rows, "input_seq_length": c1, "lagrangebench_own": {k: float(np.mean(v)) for k, v in own.items()},
            "lb_run": {k: lbm.get(k) for k in ("lagrangebench", "steps", "model", "train", "n_rollout_steps")}}


def _means(rows: list, pred: str) -> dict:
    out = {}
    for k in KEYS:
        vals = [r[pred][k] for r in rows if r[pred].get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out


def compare(data, rollouts, ckpts: list, out, stride: int = 1, device="cpu") -> dict:
    """Both models on the stored test split of ``data``, scored alike (module docstring)."""
    from .evaluate import evaluate

    lb = score_rollouts(data, rollouts, "test", stride)
    c1 = lb["input_seq_length"]
    ours = evaluate(ckpts, data=str(data), out=Path(out).with_name(Path(out).stem + "_ours.json"), split="test",
                    device=device, speed_scenes=0, sinkhorn_stride=stride, quiet=True, resamples=200)
    if ours["history"] + 1 != c1:
        raise SurrogateError(f"LagrangeBench's input window is {c1} frames, ours {ours['history'] + 1}")
    keys = [r["key"] for r in lb["rows"]]
    mine = {r["key"]: r for r in ours["per_trajectory"]}
    missing = [k for k in keys if k not in mine]
    if missing:
        raise SurrogateError(f"trajectory {missing[0]} scored for LagrangeBench but not for ours")
    sel = [mine[k] for k in keys]
    res = {"data": str(data), "rollouts": str(rollouts), "checkpoints": [str(c) for c in ckpts],
           "trajectories": len(keys), "sinkhorn_stride": stride, "lb_run": lb["lb_run"],
           "inputs": {"lagrangebench_gns": "positions and particle type only (no alpha, no material parameters)",
                      "ours": "positions, particle type, alpha, material parameters (and the issue-22 features)"},
           "groups": {}}
    for g, pick in (("all", lambda r: True), ("held_out", lambda r: r["held_out"]),
                    ("in_distribution", lambda r: not r["held_out"])):
        idx = [i for i, r in enumerate(lb["rows"]) if pick(r)]
        if not idx:
            continue
        lbr = [lb["rows"][i] for i in idx]
        our = [sel[i] for i in idx]
        cv = _means(lbr, "constant_velocity")
        gl = _means(lbr, "lagrangebench_gns")
        go = {k: float(np.mean([r["surrogate"][k] for r in our if r["surrogate"].get(k) is not None]))
              if any(r["surrogate"].get(k) is not None for r in our) else None for k in KEYS}
        res["groups"][g] = {"n": len(idx), "lagrangebench_gns": gl, "ours": go, "constant_velocity": cv,
                            "skill_lagrangebench_gns": {k: M.skill(gl[k], [cv[k]]) for k in KEYS},
                            "skill_ours": {k: M.skill(go[k], [cv[k]]) for k in KEYS}}
    res["lagrangebench_own"] = lb["lagrangebench_own"]
    res["per_trajectory"] = [{"key": k, "lagrangebench_gns": r["lagrangebench_gns"],
                              "ours": {x: mine[k]["surrogate"].get(x) for x in KEYS}} for k, r in zip(keys, lb["rows"])]
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(res, indent=2))
    return res


def table(res: dict) -> str:
    """Markdown: both models on LagrangeBench's and our metrics, with skills over constant velocity."""
    def f(v):
        return "–" if v is None else f"{v:.3g}"
    lines = ["| group | model | " + " | ".join(KEYS) + " | skill mse_lb20 | skill mse_lb_full |",
             "|" + " --- |" * (4 + len(KEYS))]
    for g, d in res["groups"].items():
        for name, key in (("LagrangeBench GNS", "lagrangebench_gns"), ("ours", "ours"),
                          ("constant velocity", "constant_velocity")):
            sk = d.get(f"skill_{key}", {})
            lines.append(f"| {g} ({d['n']}) | {name} | " + " | ".join(f(d[key][k]) for k in KEYS) +
                         f" | {f(sk.get('mse_lb20'))} | {f(sk.get('mse_lb_full'))} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m surrogate.lagrangebench_ref", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--rollouts", required=True, help="LB_OUT of the roundtrip script")
    p.add_argument("--ckpt", required=True, action="append")
    p.add_argument("--out", required=True)
    p.add_argument("--sinkhorn-stride", type=int, default=1)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    try:
        res = compare(a.data, a.rollouts, a.ckpt, a.out, a.sinkhorn_stride, a.device)
    except SurrogateError as exc:
        print(f"surrogate: error: {exc}", file=sys.stderr)
        return 2
    print(table(res))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
