"""The polymer stress-form decision (issue 11): symmetric eq. 25 vs the difference form, measured.

``material.stress_form`` ∈ {symmetric, difference} (``torchsph.viscoelastic.stress_divergence``). Three
measurements per form:

1. **I5 Oldroyd-B Poiseuille with moving particles** — the channel of
   ``tests/torchsph/test_poiseuille_oldroyd_b.py`` (η_p = 0.95, η_f = 0.05, λ = 0.05 s, dt = 0.5 ms):
   profile rel-L2, max |v_y| / peak, C_xy and C_xx − 1 errors at t = 0.6, 0.8, 1.0, 1.2 s
   (tolerances 5 %, 1 %, 5 %, 10 %).
2. **Momentum of a free viscoelastic blob** — a 2D disc (radius 0.1 m, s = 0.01 m, ρ = 1000, pure
   polymer η_p = 1 Pa s, λ = 0.05 s, η_f = 0.01), no gravity, no walls, float64; the conformation is
   set to a random SPD field near I (±0.05, seed 0) and the velocity to a random field (0.01 m/s), so the
   polymer stress acts from the first step. Relative drift max_t |P(t) − P(0)| / max_t Σ m|v|
   (physics.md: ≤ 1e-6).
3. **A paper scene**: Fig. 6 (``configs/scenes/fig06_viscoelastic_2d_pas.yaml``, full length unless
   ``--t-end``) with each form: the V4 metrics of ``benchmarks/paper/paper_figures.py`` (spread R, rebound
   ratio) and the transverse asymmetry of the symmetric diamonds: max_t |x̄(t) − x̄(0)| and the net
   horizontal momentum max_t |Σ v_x| / Σ |v| (0 for a mirror-symmetric flow).

    python benchmarks/validation/stress_form.py [--json out.json] [--skip channel blob scene] [--t-end 2.4]
        [--runs runs/paper_figures] [--threads 1] [--set solver.stability.enabled=false]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import torch

from benchmarks.lib import ROOT, repo_tests

FORMS = ("symmetric", "difference")
SAMPLES = (0.6, 0.8, 1.0, 1.2)


def channel(form: str) -> dict:
    repo_tests()
    from tests.torchsph.scenes import channel_errors, oldroyd_channel, run_channel
    sim, snaps = run_channel(oldroyd_channel(0.95, 0.05, 0.05, stress_form=form), 5e-4, SAMPLES)
    return {"status": sim.status()[0], **{str(t): channel_errors(*snaps[t], t, 0.05) for t in SAMPLES}}


def blob(form: str, steps: int = 500, dt: float = 1e-3, material: dict | None = None) -> dict:
    """The free-blob momentum check; ``material`` adds keys (e.g. the artificial stress)."""
    repo_tests()
    from tests.torchsph.scenes import fluid, make_sim, momentum, momentum_scale, polymer_material, polymer_phases
    raw = {"dim": 2, "method": "ours", "particle_radius": 0.005, "dt": dt, "t_end": steps * dt,
           "frame_dt": steps * dt, "gravity": [0.0, 0.0], "domain": {"min": [-1.0, -1.0], "max": [1.0, 1.0]},
           "phases": polymer_phases(0.01, rho=1000.0),
           "material": polymer_material(1.0, 0.05, stress_form=form, **(material or {})),
           "solver": {"max_volume_error": 1e-4, "max_divergence_error": 1e-3},
           "fluids": [{"shape": "sphere", "center": [0.0, 0.0], "radius": 0.1, "alpha": [0.0, 1.0]}]}
    sim = make_sim(raw)
    f = fluid(sim)
    g = torch.Generator().manual_seed(0)
    N, D = f.x.shape
    dt_ = f.x.dtype
    v = 0.01 * torch.randn(N, D, generator=g, dtype=dt_)
    f.v_phase = v.unsqueeze(1).expand_as(f.v_phase).clone()
    A = 0.05 * torch.randn(N, D, D, generator=g, dtype=dt_)
    f.C = torch.eye(D, dtype=dt_) + 0.5 * (A + A.transpose(1, 2))
    P0 = momentum(sim).clone()
    drift, scale = 0.0, momentum_scale(sim)
    for _ in range(steps):
        sim.step(dt)
        drift = max(drift, float((momentum(sim) - P0).norm()))
        scale = max(scale, momentum_scale(sim))
    return {"particles": int(N), "steps": steps, "dt": dt, "status": sim.status()[0], "abs_drift": drift,
            "scale": scale, "rel_drift": drift / scale}


def scene(form: str, runs: Path, t_end, threads: int, extra: list) -> dict:
    from benchmarks.paper.paper_figures import _scenes, figure_metric, run_scene, scene_series
    cfg = ROOT / "configs" / "scenes" / "fig06_viscoelastic_2d_pas.yaml"
    out = runs / ("fig06_viscoelastic_2d.h5" if form == "symmetric" else f"fig06_viscoelastic_2d__{form}.h5")
    sets = list(extra) + ([] if form == "symmetric" else [f"material.stress_form={form}"])
    info = run_scene(cfg, out, t_end, sets, threads, True, "cpu")
    res = {"command": info["command"], "scenes": {}}
    with h5py.File(out, "r") as f:
        data = {n: scene_series(f[n], f) for n in _scenes(f)}
        for n in data:
            g = f[n]
            fl = g["particle_type"][:] == 0
            nfr = len(data[n]["t"])
            xc = np.array([g["position"][k][fl][:, 0].mean() for k in range(nfr)])
            px = []
            for k in range(1, nfr):
                v = g["velocity"][k][fl]
                px.append(abs(v[:, 0].sum()) / max(np.linalg.norm(v, axis=1).sum(), 1e-30))
            res["scenes"][n] = {"status": data[n]["status"], "max_dx_centroid": float(np.abs(xc - xc[0]).max()),
                                "max_net_px_ratio": float(max(px))}
    fres, _ = figure_metric("fig06", data, {}, info["t_end"], 0.01)
    for n, r in res["scenes"].items():
        r.update({k: fres[n][k] for k in ("R_1s", "R_2s", "R_end", "rebound_ratio")})
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--json")
    ap.add_argument("--skip", nargs="*", default=[], choices=("channel", "blob", "scene"))
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--runs", default=str(ROOT / "runs" / "paper_figures"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="config override of the Fig. 6 runs (e.g. solver.stability.enabled=false); the symmetric "
                         "run reuses --runs/fig06_viscoelastic_2d.h5 when it has the same length")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    res = {"command": "python benchmarks/validation/stress_form.py "
                      + " ".join(argv if argv is not None else sys.argv[1:])}
    if "channel" not in args.skip:
        res["channel"] = {}
        print("I5 Oldroyd-B channel, moving particles (tolerances: profile 5 %, |v_y| 1 %, C_xy 5 %, C_xx−1 10 %)")
        for form in FORMS:
            t0 = time.perf_counter()
            r = res["channel"][form] = channel(form)
            print(f"  {form:10s} status {r['status']}  ({time.perf_counter() - t0:.0f} s)")
            for t in SAMPLES:
                e = r[str(t)]
                print(f"    t={t:.1f}  profile {100 * e['profile']:5.2f} %  |v_y| {100 * e['vy']:5.2f} %  "
                      f"C_xy {100 * e['cxy']:5.1f} %  C_xx−1 {100 * e['cxx']:5.1f} %", flush=True)
    if "blob" not in args.skip:
        res["blob"] = {}
        print("free viscoelastic blob, float64: max_t |P(t) − P(0)| / max_t Σ m|v|  (physics.md ≤ 1e-6)")
        for form in FORMS:
            t0 = time.perf_counter()
            r = res["blob"][form] = blob(form)
            print(f"  {form:10s} {r['particles']} particles, {r['steps']} steps: rel drift {r['rel_drift']:.2e} "
                  f"(|ΔP| {r['abs_drift']:.2e}, scale {r['scale']:.2e}), status {r['status']} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if "scene" not in args.skip:
        res["scene"] = {}
        print("Fig. 6 (2D) per form: V4 metrics and transverse asymmetry")
        for form in FORMS:
            r = res["scene"][form] = scene(form, Path(args.runs), args.t_end, args.threads, args.sets)
            print(f"  {form}: {r['command']}")
            for n, s in r["scenes"].items():
                f = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
                print(f"    {n:12s} {s['status']:10s} R(1s) {f(s['R_1s'])} R(2s) {f(s['R_2s'])} R(end) {f(s['R_end'])} "
                      f"rebound {s['rebound_ratio']:.3f}  max|Δx̄| {1e3 * s['max_dx_centroid']:.2f} mm  "
                      f"max|Σv_x|/Σ|v| {s['max_net_px_ratio']:.2e}", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1, default=float))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
