"""The artificial-stress decision (issue 20 item 3): ``material.artificial_stress`` off and on, measured.

The artificial stress of Gray, Monaghan & Swift (2001) (``torchsph.viscoelastic.artificial_stress``,
docs/physics.md §1.2) adds V0 (R_i + R_j) f_ij^n · ∇W_ij to the symmetric polymer-stress divergence, with
R_i = −ε σ₊,i. Measurements, each with the option off and on:

1. **I5 Oldroyd-B Poiseuille with moving particles** — the channel of
   ``tests/torchsph/test_poiseuille_oldroyd_b.py`` (η_p = 0.95, η_f = 0.05, λ = 0.05 s, dt = 0.5 ms):
   profile rel-L2, max |v_y| / peak, C_xy and C_xx − 1 errors at t = 0.6, 0.8, 1.0, 1.2 s (tolerances 5 %,
   1 %, 5 %, 10 %), for each ε of ``--eps`` (n = 4), walls mirroring R; ``--fluid-only-walls`` adds the
   variant without the wall term of R at ε = 0.3 (the wall-treatment decision). The same errors are also
   given against the steady flow with the extra stress −ε k σ₊ that R amounts to on a smooth field
   (``tests/torchsph/scenes.py``'s ``biased_channel``, k = 0.674 the 2D lattice weight of f^n): what is left is not the bias.
2. **Momentum of a free viscoelastic blob** — the float64 check of ``benchmarks/validation/stress_form.py``
   (276 particles, random C near I, 500 steps): relative drift max_t |P(t) − P(0)| / max_t Σ m|v|.
3. **Colliding rubber rings** (Gray et al. 2001, their section 6, set-up scaled to SI): two 2D rings of inner radius
   3 cm and outer radius 4 cm, 2 mm apart, head on at ±0.126 c with c = sqrt(G/ρ) the shear-wave speed
   (their 0.059 bulk sound speed at Poisson ratio 0.3975); Oldroyd-B at λ = 1 s ≫ the collision, G = 1e4 Pa,
   ρ = 100 kg/m³ (c = 10 m/s, v = ±1.26 m/s), η_f = 0.05 Pa s, s = 1 mm (10 particles across a ring),
   no gravity, no walls, ``dt: cfl``, split_exact conformation update. Their metric: the rings bounce apart
   without fracture or clumping. Reported: the smallest inter-particle distance over the run (/s), the
   rings' integrity (the fraction of particles whose nearest neighbour stays within 1.5 s at every frame),
   the cohesion (the smallest, over frames and rings, fraction of a ring in its largest piece, pieces linked
   by distances < 1.5 s: below 1 the ring fractured), the rebound speed ratio (the rings' final relative
   x-velocity over the initial one, positive when they move apart) and the run status. The speed criterion's
   bound is 1 + 4|v0| (the free parts of the rings swing past the 'auto' 1 + 2|v0|). ``--figure`` renders the off/on picture pair.
4. **The paper scenes take the switch**: ``configs/scenes/fig06_viscoelastic_2d.yaml`` and
   ``fig09_buckling_2d.yaml`` run for ``--scene-t-end`` with ``--set material.artificial_stress=true``
   (their status; the figures' metrics are the lead's).

    python benchmarks/validation/artificial_stress.py [--json out.json] [--skip channel blob rings scenes]
        [--eps 0.1 0.3 0.5] [--fluid-only-walls] [--rings-t-end 0.05] [--rings-mach 0.126] [--rings-dt-max 2e-5]
        [--figure docs/figures/x.png]
        [--threads 1]
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.lib import ROOT, repo_tests

SAMPLES = (0.6, 0.8, 1.0, 1.2)
LAM_CH = 0.05


def _on(eps: float | None, n: float = 4.0) -> dict:
    """The material keys of the artificial stress: off (``eps`` None) or on with ε and n."""
    if eps is None:
        return {"artificial_stress": False}
    return {"artificial_stress": True, "artificial_stress_epsilon": float(eps), "artificial_stress_n": float(n)}


class _FluidOnlyWalls:
    """Context: the artificial stress without its wall term (R on fluid–fluid pairs only), for the comparison."""

    def __enter__(self):
        from torchsph import viscoelastic as ve
        self._orig = ve.artificial_stress

        def fluid_only(pairs_ff, pairs_fb, *a, **k):
            return self._orig(pairs_ff, None, *a, **k)
        ve.artificial_stress = fluid_only
        return self

    def __exit__(self, *exc):
        from torchsph import viscoelastic as ve
        ve.artificial_stress = self._orig


def _biased_errors(y, u, C, eps, k) -> dict:
    """Profile, C_xy and C_xx − 1 errors against the steady flow with the bias −ε k σ₊ (same norms as I5's)."""
    from tests.torchsph.scenes import biased_channel_errors
    return biased_channel_errors(y, u, C, eps, k, LAM_CH)


def channel(eps: float | None, fluid_only_walls: bool = False) -> dict:
    repo_tests()
    from tests.torchsph.scenes import channel_errors, oldroyd_channel, run_channel
    raw = oldroyd_channel(0.95, 0.05, LAM_CH)
    raw["material"].update(_on(eps))
    t0 = time.perf_counter()
    if fluid_only_walls:
        with _FluidOnlyWalls():
            sim, snaps = run_channel(raw, 5e-4, SAMPLES)
    else:
        sim, snaps = run_channel(raw, 5e-4, SAMPLES)
    from tests.torchsph.scenes import artificial_stress_weight
    k = artificial_stress_weight()
    out = {"status": sim.status()[0], "seconds": time.perf_counter() - t0, "k": k}
    for t in SAMPLES:
        y, u, vy, C = snaps[t]
        out[str(t)] = {**channel_errors(y, u, vy, C, t, LAM_CH), **_biased_errors(y, u, C, eps or 0.0, k)}
    return out


def blob(eps: float | None) -> dict:
    from benchmarks.validation.stress_form import blob as sf_blob
    return sf_blob("symmetric", material=_on(eps))


# ------------------------------------------------------------------ rings
RING = {"ri": 0.03, "ro": 0.04, "gap": 0.002, "G": 1.0e4, "lam": 1.0, "rho": 100.0, "eta_f": 0.16, "mach": 0.126,
        "s": 0.001}


def _ring(cx: float, ri: float, ro: float, vx: float, m: int = 128, a0: float = 0.1234) -> dict:
    """A 2D annulus as one 'keyhole' polygon: the outer circle anticlockwise, a slit at angle a0 (off the
    lattice lines), the inner circle clockwise; lattice points inside it are the ring."""
    out = [[cx + ro * math.cos(a0 + 2 * math.pi * k / m), ro * math.sin(a0 + 2 * math.pi * k / m)] for k in range(m + 1)]
    out += [[cx + ri * math.cos(a0 + 2 * math.pi * k / m), ri * math.sin(a0 + 2 * math.pi * k / m)]
            for k in range(m, -1, -1)]
    return {"shape": "polygon", "vertices": out, "alpha": [0.0, 1.0], "velocity": [vx, 0.0]}


def rings_scene(eps: float | None, t_end: float, p: dict = RING) -> dict:
    repo_tests()
    from tests.torchsph.scenes import polymer_material, polymer_phases
    c = math.sqrt(p["G"] / p["rho"])
    v = p["mach"] * c
    cx = p["ro"] + p["gap"] / 2
    mat = polymer_material(p["G"] * p["lam"], p["lam"], ct_integrator="split_exact", **_on(eps))
    return {"dim": 2, "method": "ours", "particle_radius": p["s"] / 2, "dt": "cfl", "t_end": t_end, "frame_dt": t_end,
            "gravity": [0.0, 0.0], "domain": {"min": [-0.25, -0.1], "max": [0.25, 0.1]},
            "phases": polymer_phases(p["eta_f"], rho=p["rho"]), "material": mat,
            # the collision flings the rings' free parts beyond the 'auto' bound 1 + 2|v0| (3.5 m/s): 1 + 4|v0|
            "solver": {"stability": {"max_speed": 1.0 + 4.0 * v}}, **({"dt_max": p["dt_max"]} if p.get("dt_max") else {}),
            "fluids": [_ring(-cx, p["ri"], p["ro"], v), _ring(cx, p["ri"], p["ro"], -v)]}


def _largest_cluster(x: np.ndarray, link: float) -> float:
    """Fraction of the points in the largest cluster of the graph 'closer than ``link``' (1: one piece)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(link, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(x), len(x)))
    _, lab = connected_components(g, directed=False)
    return float(np.bincount(lab).max() / len(x))


def _nn(x: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """(N,) nearest-neighbour distance of every particle (chunked brute force)."""
    out = []
    for a in range(0, x.shape[0], chunk):
        d = torch.cdist(x[a:a + chunk], x)
        d[torch.arange(d.shape[0]), torch.arange(a, a + d.shape[0])] = math.inf
        out.append(d.min(1).values)
    return torch.cat(out)


def rings(eps: float | None, t_end: float, snap_times=(), p: dict = RING) -> dict:
    repo_tests()
    from tests.torchsph.scenes import fluid, make_sim
    sim = make_sim(rings_scene(eps, t_end, p))
    f = fluid(sim)
    s = p["s"]
    left = (f.x[:, 0] < 0).clone()
    v0 = float(f.v[~left, 0].mean() - f.v[left, 0].mean())  # < 0: approaching
    stays = torch.ones(f.x.shape[0], dtype=torch.bool)
    dmin, t, steps, series, snaps, cohesion = math.inf, 0.0, 0, [], {}, 1.0
    marks = sorted(snap_times)
    t0 = time.perf_counter()
    frame_dt, next_frame = t_end / 80, 0.0
    while t < t_end - 1e-12:
        dt = min(sim.stable_dt(), t_end - t)
        sim.step(dt)
        t += dt
        steps += 1
        if sim.status()[0] != "ok":
            break
        if t >= next_frame - 1e-12 or t >= t_end - 1e-12:
            next_frame += frame_dt
            nn = _nn(f.x)
            dmin = min(dmin, float(nn.min()))
            stays &= nn < 1.5 * s
            vrel = float(f.v[~left, 0].mean() - f.v[left, 0].mean())
            gap = float(f.x[~left, 0].min() - f.x[left, 0].max())
            xn = f.x.numpy()
            piece = min(_largest_cluster(xn[left.numpy()], 1.5 * s), _largest_cluster(xn[~left.numpy()], 1.5 * s))
            cohesion = min(cohesion, piece)
            series.append({"t": t, "v_rel": vrel, "gap": gap, "dmin_over_s": float(nn.min()) / s,
                           "broken": int((nn >= 1.5 * s).sum()), "largest_piece": piece})
        while marks and t >= marks[0] - 1e-12:
            snaps[marks.pop(0)] = (f.x.numpy().copy(), left.numpy().copy())
    snaps[t] = (f.x.numpy().copy(), left.numpy().copy())  # the last state (where the run stopped)
    last = series[-1] if series else {"v_rel": float("nan"), "gap": float("nan")}
    return {"status": sim.status()[0], "particles": int(f.x.shape[0]), "steps": steps, "t_reached": t,
            "seconds": time.perf_counter() - t0, "v_rel_initial": v0,
            "min_distance_over_s": dmin / s, "integrity": float(stays.float().mean()), "cohesion": cohesion,
            "rebound_ratio": -last["v_rel"] / v0, "final_gap": last["gap"],
            "separated": bool(last["gap"] > 2 * s and last["v_rel"] > 0),
            "series": series}, snaps


def figure(path: Path, snaps_off: dict, snaps_on: dict, res_off: dict, res_on: dict, eps: float,
           p: dict = RING) -> None:
    """The off/on picture pair: each row its snapshots (the last one where the run stopped, with its status)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = max(len(snaps_off), len(snaps_on))
    fig, axes = plt.subplots(2, cols, figsize=(2.3 * cols, 3.4), squeeze=False)
    for row, (snaps, res, label) in enumerate(((snaps_off, res_off, "off"), (snaps_on, res_on, f"on, ε = {eps:g}"))):
        times = sorted(snaps)
        for col in range(cols):
            ax = axes[row][col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col >= len(times):
                ax.axis("off")
                continue
            t = times[col]
            x, left = snaps[t]
            ax.scatter(x[left, 0], x[left, 1], s=0.25, c="tab:blue", lw=0)
            ax.scatter(x[~left, 0], x[~left, 1], s=0.25, c="tab:red", lw=0)
            ax.set_xlim(-0.1, 0.1)
            ax.set_ylim(-0.06, 0.06)
            ax.set_aspect("equal")
            last = col == len(times) - 1
            title = f"t = {1e3 * t:.1f} ms" + (f"\n{res['status'].split(' at ')[0]}" if last and res["status"] != "ok" else "")
            ax.set_title(title, fontsize=6)
            if col == 0:
                ax.set_ylabel(f"artificial stress {label}", fontsize=7)
    fig.suptitle(f"Colliding rings (Gray, Monaghan & Swift 2001 set-up): Oldroyd-B λ = {p['lam']:g} s, "
                 f"G = {p['G']:g} Pa, ρ = {p['rho']:g} kg/m³, v = ±{p['mach']:g} sqrt(G/ρ), s = {1e3 * p['s']:g} mm",
                 fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def scenes(t_end: float, threads: int, out_dir: Path) -> dict:
    out = {}
    for name in ("fig06_viscoelastic_2d", "fig09_buckling_2d"):
        cfg = ROOT / "configs" / "scenes" / f"{name}.yaml"
        h5 = out_dir / f"{name}__artificial_stress.h5"
        cmd = [sys.executable, "-m", "torchsph", "run", str(cfg), "--out", str(h5), "--overwrite", "--quiet",
               "--threads", str(threads), "--set", f"t_end={t_end}", "--set", "material.artificial_stress=true"]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        st = {"rc": r.returncode, "seconds": time.perf_counter() - t0, "stderr_tail": r.stderr[-400:]}
        if r.returncode == 0:
            import h5py
            with h5py.File(h5, "r") as f:
                st["status"] = {n: str(f[n].attrs.get("status", "?")) for n in f if isinstance(f[n], h5py.Group)}
        out[name] = st
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--json")
    ap.add_argument("--skip", nargs="*", default=[], choices=("channel", "blob", "rings", "scenes"))
    ap.add_argument("--eps", type=float, nargs="*", default=[0.1, 0.3, 0.5], help="ε values of the 'on' runs (n = 4)")
    ap.add_argument("--fluid-only-walls", action="store_true", help="also the channel at ε = 0.3 without R's wall term")
    ap.add_argument("--rings-eps", type=float, default=0.3)
    ap.add_argument("--rings-t-end", type=float, default=0.05)
    ap.add_argument("--rings-mach", type=float, default=RING["mach"], help="impact speed / sqrt(G/ρ) of each ring")
    ap.add_argument("--rings-dt-max", type=float, default=None,
                    help="cap of the rings' adaptive step (the limits of physics.md §B do not cover the artificial "
                         "stress's close-range stiffness)")
    ap.add_argument("--figure", default=None, help="png of the rings, off and on (e.g. docs/figures/...png)")
    ap.add_argument("--scene-t-end", type=float, default=0.05)
    ap.add_argument("--runs", default=str(ROOT / "runs" / "artificial_stress"))
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    res = {"command": "python benchmarks/validation/artificial_stress.py "
                      + " ".join(argv if argv is not None else sys.argv[1:])}
    if "channel" not in args.skip:
        res["channel"] = {}
        print("I5 Oldroyd-B channel, moving particles (tolerances: profile 5 %, |v_y| 1 %, C_xy 5 %, C_xx−1 10 %)")
        runs = [("off", None, False)] + [(f"eps={e:g}", e, False) for e in args.eps]
        if args.fluid_only_walls:
            runs.append(("eps=0.3 fluid-only walls", 0.3, True))
        for label, e, fo in runs:
            r = res["channel"][label] = channel(e, fo)
            print(f"  {label:26s} status {r['status']}  ({r['seconds']:.0f} s)")
            for t in SAMPLES:
                q = r[str(t)]
                print(f"    t={t:.1f}  profile {100 * q['profile']:5.2f} %  |v_y| {100 * q['vy']:5.2f} %  "
                      f"C_xy {100 * q['cxy']:5.1f} %  C_xx−1 {100 * q['cxx']:5.1f} %   against the biased steady "
                      f"flow: profile {100 * q['profile_biased']:5.2f} %  C_xy {100 * q['cxy_biased']:5.1f} %  "
                      f"C_xx−1 {100 * q['cxx_biased']:5.1f} %", flush=True)
    if "blob" not in args.skip:
        res["blob"] = {}
        print("free viscoelastic blob, float64: max_t |P(t) − P(0)| / max_t Σ m|v|  (physics.md ≤ 1e-6)")
        for label, e in [("off", None)] + [(f"eps={e:g}", e) for e in args.eps]:
            r = res["blob"][label] = blob(e)
            print(f"  {label:10s} rel drift {r['rel_drift']:.2e} (|ΔP| {r['abs_drift']:.2e}), status {r['status']}",
                  flush=True)
    if "rings" not in args.skip:
        c = math.sqrt(RING["G"] / RING["rho"])
        res["rings"] = {"parameters": dict(RING, mach=args.rings_mach, dt_max=args.rings_dt_max, c=c,
                                           v=args.rings_mach * c), "runs": {}}
        T = args.rings_t_end
        ring_p = dict(RING, mach=args.rings_mach, dt_max=args.rings_dt_max)
        snap_t = tuple(round(T * k / 10, 6) for k in (0, 1, 2, 4, 6, 8))
        print(f"colliding rings to t = {T} s: min distance/s, integrity (nn < 1.5 s), rebound ratio")
        out = {}
        for label, e in (("off", None), (f"eps={args.rings_eps:g}", args.rings_eps)):
            r, snaps = rings(e, T, snap_t, ring_p)
            out[label] = (r, snaps)
            res["rings"]["runs"][label] = r
            print(f"  {label:9s} {r['particles']} particles, {r['steps']} steps to t = {r['t_reached']:.4f} s "
                  f"({r['seconds']:.0f} s): status {r['status']}; min d/s {r['min_distance_over_s']:.3f}, integrity "
                  f"{r['integrity']:.4f}, cohesion {r['cohesion']:.3f}, rebound {r['rebound_ratio']:+.3f}, separated {r['separated']}", flush=True)
        if args.figure:
            (ro, so), (rn, sn) = out["off"], out[f"eps={args.rings_eps:g}"]
            figure(Path(args.figure), so, sn, ro, rn, args.rings_eps, ring_p)
            print(f"wrote {args.figure}")
    if "scenes" not in args.skip:
        print(f"paper scenes with --set material.artificial_stress=true, t_end = {args.scene_t_end} s")
        res["scenes"] = scenes(args.scene_t_end, args.threads, Path(args.runs))
        for n, r in res["scenes"].items():
            print(f"  {n}: rc {r['rc']}, {r['seconds']:.0f} s, status {r.get('status')}", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1, default=float))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
