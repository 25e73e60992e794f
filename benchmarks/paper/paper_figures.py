"""The paper's 2D figure scenes, run, measured and pictured (issue 11).

For each figure of ``--only`` (default all: fig01 fig06 fig07 fig09 fig10 fig11 fig12) it

1. runs ``configs/scenes/<fig>_2d.yaml`` with ``python -m torchsph run`` (one process at a time,
   ``--threads``), optionally shortened by ``--t-end`` (rounded up to a whole number of frames);
   variants a figure's V-item compares against (Fig. 10: the IMM, ``--set method=imm``; Fig. 11: the IMM
   at the paper's 0.1 ms and at ours' 1 ms) run too
   unless ``--no-variants``;
2. computes the :mod:`benchmarks.lib.scene_metrics` figures (width, height, y_c, x_f, S, dy, speed, visc) per scene
   (per body for Fig. 1) at a few times, and the figure's own metric of physics.md §D.7:

   * Fig. 1 (V6): final footprint (width per glyph, side view; bounding area p98−p2 in x times y in the
     top view) against the glyph's median viscosity; ordered iff the Spearman rank correlation is −1;
   * Fig. 6 (V4): spread R = width/2 at t = 1 and 2 s per scene; rebound ratio =
     (max y_c after the first impact − y_c at impact) / (y_c(0) − y_c at impact), impact = the first
     local minimum of the centroid height;
   * Fig. 7 (V1): front x_f (p95 of the along-slope coordinate, 30°) per block at 0.5, 1, 1.5, 2.5, 3.5 s
     and claim 1 (t ≤ 1.5 s: x_f,thin > x_f,newt > x_f,thick). The mandatory ablation (Δx_f) is
     ``benchmarks/paper/fig07_ablation.py``;
   * Fig. 9 (V5): coiling: lateral offset of the lowest still-falling particles after the foot reaches
     the floor, its FFT; coiling iff the peak is > 3× the median of the spectrum; the frequency;
   * Fig. 10 (V2): S(t) ours vs IMM; pass iff S_ours < S_IMM for all t > 0.2 s and
     S_ours(2 s) ≤ 0.5 S_IMM(2 s);
   * Fig. 11 (V3) and Fig. 12 (V6): the run's stability status and the mixing index M(t) = 1 − S(t)
     (Fig. 12: whether S falls after the paddle starts);

3. renders every figure by α and by viscosity at ``--frames`` (fractions of the run, default 0, ⅓,
   ⅔, 1) with :func:`torchsph.render.render` (all scenes of a figure tiled), and writes
   ``OUT/index.md`` (the pictures with the metric tables next to them) and ``OUT/paper_figures.json``.

Trajectories go to ``--runs`` (default ``runs/paper_figures``, git-ignored); an existing trajectory of
the same length is reused with ``--reuse`` (the ``--set`` overrides are not compared: give each set of
overrides its own ``--runs`` folder).

    python benchmarks/paper/paper_figures.py --out docs/paper_figures [--only fig07 fig10] [--t-end 0.3]
        [--threads 1] [--runs runs/paper_figures] [--reuse] [--no-variants] [--dpi 60] [--set fig07:dt=cfl]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import yaml

from benchmarks.lib import ROOT
from benchmarks.lib.scene_metrics import _frame_times, metrics
from benchmarks.lib import figure_verdicts as fv

FIGS = ("fig01", "fig06", "fig07", "fig09", "fig10", "fig11", "fig12")
CONFIG = {"fig01": "fig01_sca2024_2d", "fig06": "fig06_viscoelastic_2d", "fig07": "fig07_incline_2d",
          "fig09": "fig09_buckling_2d", "fig10": "fig10_bonding_2d", "fig11": "fig11_stirring_2d",
          "fig12": "fig12_cement_2d"}
TITLE = {"fig01": "Fig. 1 — seven non-Newtonian glyphs (V6)", "fig06": "Fig. 6 — viscoelastic capacity (V4)",
         "fig07": "Fig. 7 — inclined plate, Newtonian / thinning / thickening (V1)",
         "fig09": "Fig. 9 — buckling jet (V5)", "fig10": "Fig. 10 — blocking of phase separation (V2)",
         "fig11": "Fig. 11 — high-viscosity-ratio stirring (V3)", "fig12": "Fig. 12 — mix into cement (V6)"}
VARIANTS = {"fig10": {"imm": ["method=imm"],
                      # ours with the network's interphase drag (docs/physics.md Step 1.3b; not in the paper)
                      "ours_bonded": ["material.bonded_drag=true"],
                      # the IMM at ours' drift drag: phase viscosities η_f for both phases (ours' drift sees
                      # only η_f, physics.md §3.3b; the IMM's μ_polymer = 1 Pa s drags its drift 100× harder)
                      "imm_eta_f": ["method=imm", "phases.1.viscosity=0.01"]},
            # V3: the paper runs the IMM at 0.1 ms against ours at 1 ms; the IMM at ours' 1 ms too
            "fig11": {"imm_0.1ms": ["method=imm", "dt=0.0001"], "imm_1ms": ["method=imm"]}}
#: a figure's body run at its own size, in its own config (figure, reading) → config stem; its scenes replace
#: the batch's of the same name in the verdict (Fig. 6's ball: docs/physics_decisions.md §10)
COMPANION = {("fig06", "paper"): "fig06_ball_2d", ("fig09", "paper"): "fig09_jet_2d"}
#: what the page calls a companion run
COMPANION_LABEL = {"fig06_ball_2d": "The ball at its own size",
                   "fig09_jet_2d": "Fig. 9 as a poured jet at its own size (20 particles across at s = 2 cm)"}
SLOPE = {"fig07": 30.0}
#: render window (view-plane lo, hi) where the domain is much larger than the flow
VIEW = {"fig07": ((-0.5, -3.0), (12.0, 6.0))}
V1_TIMES = (0.5, 1.0, 1.5, 2.5, 3.5)


# ------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------

def _config_frame_dt_t_end(path: Path) -> tuple[float, float]:
    cfg = yaml.safe_load(path.read_text())
    sc = cfg["scenes"][0] if "scenes" in cfg else cfg
    return float(sc["frame_dt"]), float(sc["t_end"])


class NotRun(Exception):
    """``--no-run``: a trajectory the page needs is not there (or not finished)."""


def _stale(f, config: Path, sets: list[str]) -> str | None:
    """What differs between the scenes a trajectory was run with and ``config`` with ``sets`` (t_end aside), or
    None: a finished file of the same length is reused only for the same physics."""
    from torchsph.config import load_config
    from torchsph.restart import config_difference
    if "config" not in f.attrs:
        return "no config in the file"
    return config_difference(load_config(yaml.safe_load(str(f.attrs["config"]))),
                             load_config(config, [x for x in sets if x.split("=", 1)[0] != "t_end"]))


def run_scene(config: Path, out: Path, t_end: float | None, sets: list[str], threads: int, reuse: bool,
              device: str, no_run: bool = False) -> dict:
    frame_dt, t_cfg = _config_frame_dt_t_end(config)
    for x in sets:  # a figure's own shorter run (--set FIG:t_end=...)
        if x.split("=", 1)[0] == "t_end":
            t_cfg = float(x.split("=", 1)[1])
    T = t_cfg if t_end is None else frame_dt * math.ceil(t_end / frame_dt - 1e-9)
    sets = list(sets) + ([f"t_end={T:g}"] if t_end is not None else [])
    cmd = [sys.executable, "-m", "torchsph", "run", str(config), "--out", str(out), "--overwrite", "--quiet",
           "--threads", str(threads), "--device", device] + [a for s in sets for a in ("--set", s)]
    def rel(c):
        try:
            return str(Path(os.path.abspath(c)).relative_to(ROOT)) if os.sep in str(c) else str(c)
        except ValueError:
            return str(c)
    shown = "python -m torchsph run " + " ".join(rel(c) for c in cmd[4:])
    f = None
    if reuse and out.exists():
        try:
            f = h5py.File(out, "r")
        except OSError:  # still being written (or left unrepaired by a killed run): not finished
            f = None
    if f is not None:
        with f:
            # finished: every scene at T, or frozen earlier by a stability criterion (its file ends there)
            done = all(abs(float(_frame_times(f[k], f)[-1]) - T) < 0.5 * frame_dt or _status(f[k]) != "ok"
                       for k in f.keys() if isinstance(f[k], h5py.Group) and "position" in f[k])
            stale = _stale(f, config, sets) if done else None
        if stale:
            print(f"  {out.name} is stale ({stale}): not reused", flush=True)
        elif done:
            print(f"  reuse {out}", flush=True)
            return {"command": shown, "t_end": T, "seconds": None, "rc": 0, "reused": True}
    if no_run:
        raise NotRun(shown)
    out.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS=str(threads))
    print(f"  {shown}", flush=True)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    sec = time.perf_counter() - t0
    tail = (p.stdout + p.stderr).strip().splitlines()[-3:]
    print(f"  rc={p.returncode} in {sec:.0f} s: {' | '.join(tail)}", flush=True)
    # rc 1 = a scene went unstable: the file is still written and its status says why
    if p.returncode not in (0, 1):
        raise RuntimeError(f"{shown} failed (rc {p.returncode}): {p.stderr[-2000:]}")
    return {"command": shown, "t_end": T, "seconds": sec, "rc": p.returncode, "reused": False}


# ------------------------------------------------------------------------------------------
# metrics
# ------------------------------------------------------------------------------------------

def _scenes(f):
    return [k for k in f.keys() if isinstance(f[k], h5py.Group) and "position" in f[k]]


def _status(g) -> str:
    st = g["status"][()]
    return st.decode() if isinstance(st, bytes) else str(st)


def scene_series(g, f, slope=None, by_body=False):
    """Per frame k: scene_metrics.metrics of all fluid (and of each body by initial α2)."""
    pt = g["particle_type"][:]
    fl = pt == 0
    tt = _frame_times(g, f)
    xb = g["position"][0][~fl]
    y_floor = float(xb[:, 1].min()) if len(xb) else 0.0
    a2_0 = g["alpha"][0][fl][:, 1]
    groups = {"all": np.ones(fl.sum(), bool)}
    if by_body:
        for val in np.unique(np.round(a2_0, 6)):
            groups[f"a2={val:g}"] = np.abs(a2_0 - val) < 1e-5
    n = min(len(tt), g["position"].shape[0])
    rows = {gname: [] for gname in groups}
    for k in range(n):
        x = g["position"][k][fl]
        v = g["velocity"][k][fl]
        a2 = g["alpha"][k][fl][:, 1]
        visc = g["viscosity"][k][fl] if "viscosity" in g else None
        live = np.isfinite(x[:, 0])  # an emitter's inactive slots are NaN padding
        for gname, sel0 in groups.items():
            sel = sel0 & live
            m = metrics(x[sel], v[sel], a2[sel], None if visc is None else visc[sel], y_floor, slope)
            m["t"] = float(tt[k])
            if sel.any():
                m.update(y_min=float(x[sel][:, 1].min()), x_min=float(x[sel][:, 0].min()),
                         x_max=float(x[sel][:, 0].max()))
            if gname != "all":
                xs = x[sel]
                m["area"] = float(np.ptp(np.percentile(xs[:, 0], [2, 98])) * np.ptp(np.percentile(xs[:, 1], [2, 98])))
            rows[gname].append(m)
    return {"t": tt[:n], "groups": rows, "y_floor": y_floor, "status": _status(g), "fluid": int(fl.sum()),
            "walls": wall_geometry(g, slope)}


def wall_geometry(g, slope=None) -> dict:
    """The static walls of a scene at frame 0, as the verdicts need them (spacing s from the file): the
    floor's surface under the fluid (top layer + s/2), the inner surfaces of the side walls above it, and
    for a slope the along-slope extent of the walls (the plate)."""
    s = float(g.file.attrs.get("spacing", 2 * float(g.file.attrs.get("particle_radius", 0.005))))
    pt = g["particle_type"][:]
    x0 = g["position"][0]
    fl, wall = x0[pt == 0], x0[pt == 1]
    out = {"s": s, "floor_surface": None, "left_surface": None, "right_surface": None, "plate": None}
    if len(wall) == 0 or len(fl) == 0:
        return out
    lo, hi = fl[:, 0].min(), fl[:, 0].max()
    below = wall[(wall[:, 0] >= lo) & (wall[:, 0] <= hi) & (wall[:, 1] < fl[:, 1].min())]
    if len(below):
        out["floor_surface"] = float(below[:, 1].max() + s / 2)
        side = wall[wall[:, 1] > out["floor_surface"]]
        xc = 0.5 * (lo + hi)
        left, right = side[side[:, 0] < xc], side[side[:, 0] > xc]
        out["left_surface"] = float(left[:, 0].max() + s / 2) if len(left) else None
        out["right_surface"] = float(right[:, 0].min() - s / 2) if len(right) else None
    if slope is not None:
        c, sn = math.cos(math.radians(slope)), math.sin(math.radians(slope))
        along = wall[:, 0] * c - wall[:, 1] * sn
        out["plate"] = (float(along.min()), float(along.max()))
        out["block_width"] = float(hi - lo + s)
    return out


def _at(series_rows, t):
    ts = np.array([r["t"] for r in series_rows])
    return series_rows[int(np.argmin(np.abs(ts - t)))]


_spearman = fv.spearman  # Spearman's rank correlation (NaN for fewer than 2 values or constant ranks)


def rebound_ratio(yc):
    yc = np.asarray(yc)
    k = next((i for i in range(1, len(yc) - 1) if yc[i] <= yc[i - 1] and yc[i] < yc[i + 1]), None)
    if k is None or yc[0] - yc[k] <= 0:
        return 0.0, None
    return float(max(0.0, (yc[k + 1:].max() - yc[k]) / (yc[0] - yc[k]))), k


def _nozzle(cfg_path: Path) -> tuple[float, float] | None:
    """(axis x, width) of the first emitter of a scene config, or None."""
    cfg = yaml.safe_load(Path(cfg_path).read_text())
    sc = cfg["scenes"][0] if "scenes" in cfg else cfg
    em = next((b for b in sc.get("boundaries", []) if b.get("shape") == "emitter"), None)
    return None if em is None else (float(em["position"][0]), float(em["width"]))


def coiling(g, f, y_floor, s, nozzle=None):
    """V5: lateral offset of the foot of the falling jet after it reaches the floor, and its FFT.

    The foot is the lowest 5 % of the still-falling particles (v_y < −0.1 m/s); its offset from the jet's
    initial axis is sampled per frame. Coiling (or, in 2D, folding) needs a periodic offset (the FFT peak
    above 3× the median of the spectrum) of *one* foot: the median per-frame lateral width (p98 − p2) of
    those particles must stay within the jet's initial width w (p98 − p2 + s). A jet that heaps up instead has its lowest
    falling particles in strands down both flanks of the heap: their mean swings from side to side, which
    is periodic enough to give a peak, but their spread is the heap's width (the first version of this
    metric, without the spread test, called such a heap coiling). A poured jet (``nozzle`` = (axis x, width) of
    its emitter) takes the nozzle's axis and width instead of the initial column's."""
    fl = g["particle_type"][:] == 0
    tt = _frame_times(g, f)
    if nozzle is None:
        x0 = g["position"][0][fl]
        xc = float(np.median(x0[:, 0]))
        w = float(np.percentile(x0[:, 0], 98) - np.percentile(x0[:, 0], 2)) + s
    else:
        xc, w = float(nozzle[0]), float(nozzle[1])
    sig, spread, ts = [], [], []
    for k in range(min(len(tt), g["position"].shape[0])):
        x = g["position"][k][fl]
        v = g["velocity"][k][fl]
        live = np.isfinite(x[:, 0])
        x, v = x[live], v[live]
        if (not len(x) or x[:, 1].min() > y_floor + 3 * s) and not sig:
            continue
        falling = v[:, 1] < -0.1
        if falling.sum() < 10:
            break
        xf = x[falling]
        low = xf[:, 1] <= np.percentile(xf[:, 1], 5)
        sig.append(float(xf[low, 0].mean() - xc))
        spread.append(float(np.percentile(xf[low, 0], 98) - np.percentile(xf[low, 0], 2)))
        ts.append(float(tt[k]))
    out = {"samples": len(sig), "t_from": ts[0] if ts else None, "t_to": ts[-1] if ts else None,
           "jet_width_m": w, "foot_spread_m": float(np.median(spread)) if spread else None}
    if len(sig) < 8:
        out.update(coiling=False, periodic=False, frequency_hz=None, peak_over_median=None, lateral_rms_m=None)
        return out
    y = np.asarray(sig) - np.mean(sig)
    dt = float(np.median(np.diff(ts)))
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y)))) ** 2
    fr = np.fft.rfftfreq(len(y), dt)
    spec, fr = spec[1:], fr[1:]
    i = int(np.argmax(spec))
    ratio = float(spec[i] / max(np.median(spec), 1e-30))
    periodic = ratio > 3
    out.update(coiling=bool(periodic and out["foot_spread_m"] <= w), periodic=bool(periodic),
               frequency_hz=float(fr[i]), peak_over_median=ratio, lateral_rms_m=float(np.sqrt(np.mean(y ** 2))))
    return out


def _fig10_metric(data, variants, T, res, md):
    """V2 (Fig. 10): S(t) of ours, its bonded-drag variant and the IMM variants, and the V2 criteria; fills
    ``res`` and ``md``."""
    ts = [t for t in (0.25, 0.5, 1.0, 2.0, 3.0, 5.0) if t <= T + 1e-9]
    md.append("| ρ (water, polymer) | run | " + " | ".join(f"S({t:g} s)" for t in ts) + " |")
    md.append("|---|---|" + "---|" * len(ts))
    for name, d in data.items():
        so = [_at(d["groups"]["all"], t)["S"] for t in ts]
        res[name] = {"S_ours": dict(zip(map(str, ts), so))}
        md.append(f"| {name} | ours | " + " | ".join(f"{x:.3f}" for x in so) + " |")
        all_t = [r["t"] for r in d["groups"]["all"] if r["t"] > 0.2]
        for vname, suffix, label in (("imm", "", "IMM (C_d = 0.3)"),
                                     ("imm_eta_f", "_eta_f", "IMM (C_d = 0.3), μ = η_f for both phases")):
            v = variants.get(vname, {}).get(name)
            if v is None:
                continue
            sv = [_at(v["groups"]["all"], t)["S"] for t in ts]
            res[name]["S_" + vname] = dict(zip(map(str, ts), sv))
            res[name]["pass_below" + suffix] = all(
                _at(d["groups"]["all"], t)["S"] < _at(v["groups"]["all"], t)["S"] for t in all_t) if all_t else None
            res[name]["pass_half_at_2s" + suffix] = (_at(d["groups"]["all"], 2.0)["S"]
                                                     <= 0.5 * _at(v["groups"]["all"], 2.0)["S"]) if T >= 2.0 else None
            md.append(f"| {name} | {label} | " + " | ".join(f"{x:.3f}" for x in sv) + " |")
        vb, vi = variants.get("ours_bonded", {}).get(name), variants.get("imm", {}).get(name)
        if vb is not None:
            sb = [_at(vb["groups"]["all"], t)["S"] for t in ts]
            res[name]["S_ours_bonded"] = dict(zip(map(str, ts), sb))
            md.append(f"| {name} | ours, bonded drag (Step 1.3b) | " + " | ".join(f"{x:.3f}" for x in sb) + " |")
            if vi is not None and T >= 2.0:
                bt = [r["t"] for r in vb["groups"]["all"] if r["t"] > 0.2]
                res[name]["bonded_v2"] = {
                    "below": all(_at(vb["groups"]["all"], t)["S"] < _at(vi["groups"]["all"], t)["S"] for t in bt),
                    "half_at_2s": _at(vb["groups"]["all"], 2.0)["S"] <= 0.5 * _at(vi["groups"]["all"], 2.0)["S"],
                    "imm_separates": _at(vi["groups"]["all"], 2.0)["S"] >= 0.3}
    for name in data:
        if "bonded_v2" in res[name]:
            b = res[name]["bonded_v2"]
            md.append(f"* V2 {name}, ours with the bonded drag: S < S_IMM for all t > 0.2 s: **{b['below']}**; "
                      f"S(2 s) ≤ 0.5 S_IMM(2 s): **{b['half_at_2s']}**; the IMM separates (S_IMM(2 s) ≥ 0.3): "
                      f"**{b['imm_separates']}**")
        if "pass_below" in res[name]:
            md.append(f"* V2 {name}: S_ours < S_IMM for all t > 0.2 s: **{res[name]['pass_below']}**; "
                      f"S_ours(2 s) ≤ 0.5 S_IMM(2 s): **{res[name]['pass_half_at_2s']}**"
                      + (f"; at equal drift drag (IMM μ = η_f), S_ours < S_IMM for all t > 0.2 s: "
                         f"**{res[name]['pass_below_eta_f']}**, S_ours(2 s) ≤ 0.5 S_IMM(2 s): "
                         f"**{res[name]['pass_half_at_2s_eta_f']}**" if "pass_below_eta_f" in res[name] else ""))


def figure_metric(fig, data, variants, T, spacing):
    """The figure's own physics.md §D.7 metric: a dict and markdown lines."""
    md, res = [], {}
    if fig == "fig01":
        for name, d in data.items():
            bodies = {k: v for k, v in d["groups"].items() if k != "all"}
            key = "area" if name == "top" else "width"
            fin = {k: v[-1] for k, v in bodies.items()}
            # effective viscosity: median over the run of the body's median viscosity
            eff = {k: float(np.nanmedian([r["visc"] for r in v])) for k, v in bodies.items()}
            rho = _spearman([fin[k][key] for k in fin], [eff[k] for k in fin])
            # the glyphs differ in shape and size, so the footprint relative to the glyph's own start too
            grow = {k: fin[k][key] / max(v[0][key], 1e-12) for k, v in bodies.items()}
            rho_g = _spearman([grow[k] for k in fin], [eff[k] for k in fin])
            res[name] = {"footprint": key, "final": {k: fin[k][key] for k in fin}, "eff_visc": eff, "spearman": rho,
                         "ordered": bool(rho <= -0.999), "growth": grow, "spearman_growth": rho_g,
                         "ordered_growth": bool(rho_g <= -0.999)}
            md.append(f"* V6 {name}: final footprint ({key}) vs median viscosity over the run, per glyph "
                      f"(initial α2): " + ", ".join(f"{k}: {fin[k][key]:.3g} / {eff[k]:.3g} Pa s" for k in fin)
                      + f"; Spearman ρ = {rho:+.2f} (ordered iff −1) → **{'ordered' if rho <= -0.999 else 'not ordered'}**"
                      + f". Relative to each glyph's initial {key} (final/initial: "
                      + ", ".join(f"{k}: {grow[k]:.2f}" for k in fin)
                      + f"): ρ = {rho_g:+.2f} → **{'ordered' if rho_g <= -0.999 else 'not ordered'}**")
    elif fig == "fig06":
        for name, d in data.items():
            rows = d["groups"]["all"]
            rr, k = rebound_ratio([r["y_c"] for r in rows])
            res[name] = {"R_1s": _at(rows, 1.0)["width"] / 2 if T >= 1.0 else None,
                         "R_2s": _at(rows, 2.0)["width"] / 2 if T >= 2.0 else None,
                         "R_end": rows[-1]["width"] / 2, "rebound_ratio": rr,
                         "impact_t": float(d["t"][k]) if k is not None else None}
        md.append("| scene | R(1 s) [m] | R(2 s) [m] | R(end) [m] | rebound ratio | first impact [s] |")
        md.append("|---|---|---|---|---|---|")
        for name, r in res.items():
            f = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
            md.append(f"| {name} | {f(r['R_1s'])} | {f(r['R_2s'])} | {f(r['R_end'])} | {r['rebound_ratio']:.3f} | "
                      f"{f(r['impact_t'])} |")
        eta = [n for n in ("eta1", "eta5", "eta15") if n in res]
        tR = "R_2s" if T >= 2.0 else ("R_1s" if T >= 1.0 else "R_end")
        Rs = [res[n][tR] for n in eta]
        res["R_decreases_with_eta"] = bool(all(a > b for a, b in zip(Rs, Rs[1:])))
        lam = [n for n in ("lambda0.005", "lambda0.05", "lambda0.3") if n in res]
        rb = [res[n]["rebound_ratio"] for n in lam]
        res["rebound_increases_with_lambda"] = bool(all(a < b for a, b in zip(rb, rb[1:])))
        md.append(f"* V4: R({tR[2:]}) decreases with η: **{res['R_decreases_with_eta']}**; rebound ratio increases "
                  f"with λ (diamonds): **{res['rebound_increases_with_lambda']}**")
    elif fig == "fig07":
        times = [t for t in V1_TIMES if t <= T + 1e-9] or [T]
        xf = {name: [_at(d["groups"]["all"], t)["x_f"] for t in times] for name, d in data.items()}
        res["times"] = times
        res["x_f"] = xf
        md.append("| block | " + " | ".join(f"x_f({t:g} s) [m]" for t in times) + " |")
        md.append("|---|" + "---|" * len(times))
        for name, v in xf.items():
            md.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in v) + " |")
        if all(n in xf for n in ("newtonian", "thinning", "thickening")):
            early = [i for i, t in enumerate(times) if t <= 1.5]
            ok = [xf["thinning"][i] > xf["newtonian"][i] > xf["thickening"][i] for i in early]
            res["claim1"] = ok
            md.append("* V1 claim 1 (t ≤ 1.5 s: x_f,thin > x_f,newt > x_f,thick): "
                      + ", ".join(f"{times[i]:g} s {'✓' if o else '✗'}" for i, o in zip(early, ok))
                      + ". This ordering mostly comes from the blocks' different rest viscosities; the "
                      "mechanism itself is tested by the ablation (`benchmarks/paper/fig07_ablation.py`, "
                      "docs/physics_decisions.md §1.4).")
    elif fig == "fig09":
        jets = [(f"{n} (poured jet)", d) for n, d in variants.get("companion", {}).items() if "coiling" in d]
        for name, d in list(data.items()) + jets:
            res[name] = d["coiling"]
            c = d["coiling"]
            md.append(f"* V5 {name}: {c['samples']} frames of the falling foot "
                      f"({c['t_from'] if c['t_from'] is None else round(c['t_from'], 3)}–"
                      f"{c['t_to'] if c['t_to'] is None else round(c['t_to'], 3)} s); "
                      + ("too few to analyse" if c["frequency_hz"] is None else
                         f"FFT peak {c['frequency_hz']:.2f} Hz at {c['peak_over_median']:.1f}× the median, "
                         f"lateral rms {1e3 * c['lateral_rms_m']:.1f} mm, foot spread "
                         f"{1e3 * c['foot_spread_m']:.1f} mm against the jet width {1e3 * c['jet_width_m']:.1f} mm")
                      + f" → coiling **{'yes' if c['coiling'] else 'no'}**")
    elif fig == "fig10":
        _fig10_metric(data, variants, T, res, md)
    elif fig in ("fig11", "fig12"):
        for name, d in data.items():
            rows = d["groups"]["all"]
            ts = np.linspace(0, d["t"][-1], 6)
            S = [_at(rows, t)["S"] for t in ts]
            res[name] = {"status": d["status"], "t": list(map(float, ts)), "M": [1 - x for x in S]}
            line = f"* {'V3' if fig == 'fig11' else 'V6'} {name}: status **{d['status']}**; mixing index M = 1 − S at " \
                   + ", ".join(f"{t:.2f} s: {1 - x:.3f}" for t, x in zip(ts, S))
            if fig == "fig12":
                after = [r["S"] for r in rows if r["t"] >= 0.3]
                res[name]["S_falls_under_stirring"] = bool(after[-1] < after[0]) if len(after) > 1 else None
                line += f"; S falls after the paddle starts (0.3 s): **{res[name]['S_falls_under_stirring']}**"
            md.append(line)
            for vname, vd in variants.items():
                v = vd.get(name)
                if v is None:
                    continue
                vrows = v["groups"]["all"]
                vS = [_at(vrows, t)["S"] for t in ts if t <= v["t"][-1] + 1e-9]
                res[name][vname] = {"status": v["status"], "t_last": float(v["t"][-1]), "M": [1 - x for x in vS]}
                md.append(f"* V3 {name}, variant {vname}: status **{v['status']}** (last frame {v['t'][-1]:.2f} s); "
                          "M = " + ", ".join(f"{t:.2f} s: {1 - x:.3f}" for t, x in zip(ts, vS)))
    return res, md


def _paddle_stop(cfg_path: Path) -> float | None:
    """The stop time of the config's rotating wall (Fig. 12's paddle), None if it never stops."""
    doc = yaml.safe_load(cfg_path.read_text())
    sc = doc["scenes"][0] if "scenes" in doc else doc
    for b in sc.get("boundaries", []):
        rot = (b.get("motion") or {}).get("rotate")
        if rot is not None and rot.get("stop") is not None:
            return float(rot["stop"])
    return None


def _zero_shear_nu(cfg_path: Path) -> dict:
    """Per fluid body of the config's side view (Fig. 1): the prescribed zero-shear ν of eq. 31 at its
    initial α (:func:`benchmarks.paper.figure_scales.scales`), keyed by the body's initial α2 as
    :func:`scene_series` names its groups."""
    from benchmarks.paper.figure_scales import scales
    from torchsph.config import load_config
    out = {}
    for cfg in load_config(cfg_path):
        if cfg.name != "side":
            continue
        for body in cfg.fluids:
            row = [r for r in scales(cfg_path) if r["scene"] == "side" and r["body"] == (body.name or body.shape)][0]
            out[f"a2={round(float(body.alpha[1]), 6):g}"] = row["nu_p0"]
    return out


def figure_criteria(fig, data, variants, cfg_path: Path) -> list[dict] | None:
    """The figure's criteria of :mod:`benchmarks.lib.figure_verdicts` (None for a figure without any)."""
    if fig == "fig06":
        # the ball's own run where the figure has one (COMPANION), else the ball scene of the batch
        ball = variants.get("companion", {}).get("ball", data.get("ball"))
        b = {"rise_ratio": 0.0, "lift": 0.0}
        ball_s = None
        if ball is not None:
            rows, w = ball["groups"]["all"], ball["walls"]
            ball_s = w["s"]
            b = fv.ball_bounce([r["t"] for r in rows], [r["y_min"] for r in rows], [r["y_c"] for r in rows],
                               w["floor_surface"], w["s"])
        widths = {n: _at(d["groups"]["all"], 1.0)["width"] for n, d in data.items() if n.startswith("eta")
                  and d["t"][-1] >= 1.0 - 1e-9}
        clear = {}
        for n, d in data.items():
            w = d["walls"]
            if w["left_surface"] is None or w["right_surface"] is None:
                continue
            rows = d["groups"]["all"]
            clear[n] = min(min(r["x_min"] - w["left_surface"], w["right_surface"] - r["x_max"]) for r in rows)
        s = next(iter(data.values()))["walls"]["s"]
        crit = fv.fig06_criteria(b, widths, clear, s, ball_s)
        crit[0]["value"], crit[1]["value"] = b["rise_ratio"], b["lift"]
        return crit
    if fig == "fig09":
        # the poured jet at its own size, where there is one (the column at s = 8 cm is 8 particles across)
        src = variants.get("companion") or data
        return fv.fig09_criteria(next(iter(src.values()))["coiling"])
    if fig == "fig12":
        d = next(iter(data.values()))
        rows = d["groups"]["all"]
        return fv.fig12_criteria([r["t"] for r in rows], [1 - r["S"] for r in rows], _paddle_stop(cfg_path))
    if fig == "fig01":
        d = data.get("side")
        if d is None:
            return None
        bodies = {k: v for k, v in d["groups"].items() if k != "all"}
        growth = {k: v[-1]["width"] / max(v[0]["width"], 1e-12) for k, v in bodies.items()}
        return fv.fig01_criteria(growth, _zero_shear_nu(cfg_path))
    if fig == "fig07":
        xf15 = {n: _at(d["groups"]["all"], 1.5)["x_f"] for n, d in data.items()}
        xfmax = {n: max(r["x_f"] for r in d["groups"]["all"]) for n, d in data.items()}
        w = next(iter(data.values()))["walls"]
        lo, hi = w["plate"]
        return fv.fig07_criteria(xf15, xfmax, hi, (hi - lo) / w["block_width"])
    if fig == "fig11":
        d = next(iter(data.values()))
        imm = variants.get("imm_0.1ms", {})
        imm_status = next(iter(imm.values()))["status"] if imm else None
        return fv.fig11_criteria(imm_status, d["status"], 1 - _at(d["groups"]["all"], 3.0)["S"])
    return None


# ------------------------------------------------------------------------------------------
# the page
# ------------------------------------------------------------------------------------------

def metric_table(data, times, by_body):
    lines = ["| scene | group | t [s] | width | height | y_c | x_f | S | dy | speed | visc |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, d in data.items():
        for gname, rows in d["groups"].items():
            if by_body and gname == "all":
                continue
            for t in times:
                r = _at(rows, t)
                lines.append(f"| {name} | {gname} | {r['t']:.2f} | {r['width']:.3f} | {r['height']:.3f} | "
                             f"{r['y_c']:.3f} | {r['x_f']:.3f} | {r['S']:.3f} | {r['dy']:+.3f} | {r['speed']:.2f} | "
                             f"{r['visc']:.2f} |")
    return lines


#: The paper's claim per figure, quoted (Zhang, Shen et al., SCA 2024: captions and Sec. 6)
CLAIM = {
    "fig01": "“The letters in S-C-A come with decreasing shear thickening, whereas the numbers in 2-0-2-4 use "
             "gradually enhanced shear thinning … Moving a fork across the seven characters shows different flow "
             "behaviors and dynamic interactions after fluid contact.” (Fig. 1)",
    "fig06": "“The timeline in the upper part shows the flow of different viscosity parameters (η0, ηmax) with equal "
             "elastic coefficients (relaxation time λ) … The last small ball demonstrates the bouncing effect at high "
             "viscoelasticity.” (Fig. 6); “the other scenarios adopt a fixed time step of 1.5ms, which cannot be "
             "achieved by … the existing explicit viscosity solvers” (Sec. 6)",
    "fig07": "“0–1.5s: the shear thinning fluid reduces the viscosity due to shear effect, and promotes the flow; the "
             "shear thickening fluid increases viscosity and blocks flow.” (Fig. 7)",
    "fig09": "“The buckling effect is a complex flow behavior of highly viscous fluids, which can be correctly "
             "reproduced by our model” (Sec. 6); “The scenes have a stable and obvious buckling effect.” (Fig. 9)",
    "fig10": "“We visually observe the blocking effect of the bonding network on phase separation through a simple "
             "scenario” (Sec. 6, Fig. 10)",
    "fig11": "“we set the time step of IMM to 0.1 ms and the time step of our method to 1 ms. Our method is able to "
             "stably mix the fluid” (Sec. 6); “At high speed mixing, the IMM is not stable, while our method is able "
             "to operate stably.” (Fig. 11)",
    "fig12": "“It can be seen that the two liquid columns can be stably mixed and maintain a high viscoelastic "
             "mixing state.” (Fig. 12)",
}
#: the two readings of the paper's viscosity numbers (physics.md A6): config suffix and label
READINGS = {"paper": ("", "the paper's reading: ν in m²/s at s = 8 cm"),
            "pas": ("_pas", "the Pa·s reading at s ≈ 1 cm (variant)")}


def _companion(fig: str, comp: str, args, runs: Path) -> tuple[dict, dict]:
    """A figure's body at its own size (:data:`COMPANION`): its run info and its scenes' series (Fig. 9's with the
    coiling metric of its poured jet)."""
    cp = ROOT / "configs" / "scenes" / f"{comp}.yaml"
    info = run_scene(cp, runs / f"{comp}.h5", None, [], args.threads, args.reuse, args.device, args.no_run)
    with h5py.File(runs / f"{comp}.h5", "r") as f:
        data = {n: scene_series(f[n], f, SLOPE.get(fig)) for n in _scenes(f)}
        if fig == "fig09":
            cs = float(f.attrs.get("spacing", 0.01))
            for n, d in data.items():
                d["coiling"] = coiling(f[n], f, d["y_floor"], cs, _nozzle(cp))
    return info, data


def run_figure(fig: str, reading: str, args, out: Path, runs: Path) -> dict:
    """One figure at one reading: runs (and variants), metrics, criteria, pictures, size table."""
    from torchsph.render import render
    from benchmarks.paper.figure_scales import markdown as size_markdown, scales

    stem = CONFIG[fig] + READINGS[reading][0]
    cfgp = ROOT / "configs" / "scenes" / f"{stem}.yaml"
    print(f"== {fig} ({reading}): {cfgp.name}", flush=True)
    traj = runs / f"{stem}.h5"
    sets = [x.split(":", 1)[1] if x.split("=", 1)[0].count(":") else x for x in args.sets
            if not x.split("=", 1)[0].count(":") or x.split(":", 1)[0] in (fig, f"{fig}@{reading}")]
    info = run_scene(cfgp, traj, args.t_end, sets, args.threads, args.reuse, args.device, args.no_run)
    T = info["t_end"]
    vinfo, vdata = {}, {}
    if not args.no_variants:
        for vname, vsets in VARIANTS.get(fig, {}).items():
            vp = runs / f"{stem}__{vname}.h5"
            vinfo[vname] = run_scene(cfgp, vp, args.t_end, sets + vsets, args.threads, args.reuse, args.device, args.no_run)
            with h5py.File(vp, "r") as f:
                vdata[vname] = {n: scene_series(f[n], f, SLOPE.get(fig)) for n in _scenes(f)}
    comp = COMPANION.get((fig, reading))
    if comp is not None:
        vinfo["companion"], vdata["companion"] = _companion(fig, comp, args, runs)
    by_body = fig == "fig01"
    with h5py.File(traj, "r") as f:
        spacing = float(f.attrs.get("spacing", 0.01))
        data = {n: scene_series(f[n], f, SLOPE.get(fig), by_body) for n in _scenes(f)}
        if fig == "fig09":
            for n in data:
                data[n]["coiling"] = coiling(f[n], f, data[n]["y_floor"], spacing)
        nfr = min(len(d["t"]) for d in data.values())
    fres, fmd = figure_metric(fig, data, vdata, T, spacing)
    crit = figure_criteria(fig, data, vdata, cfgp)
    ks = sorted({int(round(q * (nfr - 1))) for q in args.frames})
    pics = []
    view = VIEW.get(fig)
    if view is not None and reading == "paper":
        view = tuple(tuple(8 * c for c in p) for p in view)
    for color in ("alpha", "viscosity"):
        for k in ks:
            png = out / f"{fig}_{reading}_{color}_{k:03d}.png"
            render(traj, png, color=color, frame=k, dpi=args.dpi, bounds=view)
            pics.append((color, k, png.name))
    if comp is not None:
        with h5py.File(runs / f"{comp}.h5", "r") as f:
            nc = min(f[n]["position"].shape[0] for n in _scenes(f))
        for k in sorted({int(round(q * (nc - 1))) for q in args.frames}):
            png = out / f"{fig}_{reading}_{comp}_{k:03d}.png"
            render(runs / f"{comp}.h5", png, color="alpha", frame=k, dpi=args.dpi)
            pics.append(("companion", k, png.name))
    tshow = sorted({float(data[next(iter(data))]["t"][k]) for k in ks})
    tab = metric_table(data, tshow, by_body)
    print("\n".join(tab))
    print("\n".join(fmd), "\n", flush=True)
    if crit is not None:
        print("\n".join(fv.markdown(crit)), flush=True)
    tt = data[next(iter(data))]["t"]
    md = [f"### {READINGS[reading][1]}", "", f"`{info['command']}`"
          + (f" ({info['seconds']:.0f} s wall)" if info["seconds"] else ""), ""]
    for vname, vi in vinfo.items():
        md += [f"variant {vname}: `{vi['command']}`", ""]
    md += ["Status: " + ", ".join(f"{n}: {d['status']}" for n, d in data.items())
           + "".join(f"; {COMPANION_LABEL[comp].split(' (')[0].lower()}, {n}: {d['status']}"
                     for n, d in vdata.get("companion", {}).items()), ""]
    md += ["Sizes and groups (`python benchmarks/paper/figure_scales.py " + f"configs/scenes/{stem}.yaml`):", "",
           size_markdown(scales(cfgp)), ""]
    if comp is not None:
        md += [f"and of `configs/scenes/{comp}.yaml`:", "", size_markdown(scales(ROOT / "configs" / "scenes" / f"{comp}.yaml")), ""]
    for color in ("alpha", "viscosity", "companion"):
        cells = [p for p in pics if p[0] == color]
        if not cells:
            continue
        if color == "companion":
            fdt = float(yaml.safe_load((ROOT / "configs" / "scenes" / f"{comp}.yaml").read_text())["frame_dt"])
            md += [f"{COMPANION_LABEL[comp]} (`configs/scenes/{comp}.yaml`):", ""]
            md.append("| " + " | ".join(f"alpha, t = {k * fdt:.2f} s" for _, k, _ in cells) + " |")
            md.append("|" + "---|" * len(cells))
            md.append("| " + " | ".join(f"![{fig} {comp} {k}]({name})" for _, k, name in cells) + " |")
            md.append("")
            continue
        md.append("| " + " | ".join(f"{color}, t = {float(tt[k]):.2f} s" for _, k, _ in cells) + " |")
        md.append("|" + "---|" * len(cells))
        md.append("| " + " | ".join(f"![{fig} {reading} {color} {k}]({name})" for _, k, name in cells) + " |")
        md.append("")
    if crit is not None:
        md += [f"Verdict: **{'reproduced' if fv.verdict(crit) else 'not reproduced'}**", ""] + fv.markdown(crit) + [""]
    md += fmd + [""] + tab + [""]
    return {"run": info, "variants": vinfo, "t_end": T, "figure_metric": fres, "criteria": crit,
            "verdict": None if crit is None else fv.verdict(crit),
            "status": {n: d["status"] for n, d in data.items()},
            "rows": {n: {gn: [_at(rows, t) for t in tshow] for gn, rows in d["groups"].items()}
                     for n, d in data.items()},
            "variant_status": {v: {n: d["status"] for n, d in vd.items()} for v, vd in vdata.items()},
            "markdown": md}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--out", required=True, help="page folder: index.md, PNGs, paper_figures.json")
    ap.add_argument("--only", nargs="+", choices=FIGS, default=list(FIGS))
    ap.add_argument("--readings", nargs="+", choices=list(READINGS), default=list(READINGS),
                    help="paper: the configs at the paper's reading (ν in m²/s, s = 8 cm); pas: the Pa·s variants")
    ap.add_argument("--t-end", type=float, default=None, help="quick mode: simulated time per figure, s")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "paper_figures"), help="trajectory folder")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--reuse", action="store_true", help="reuse a finished trajectory of the same length")
    ap.add_argument("--no-run", action="store_true",
                    help="with --reuse: run nothing; a figure whose trajectories are missing says so on the page")
    ap.add_argument("--no-variants", action="store_true", help="skip the comparison runs (Fig. 10 and Fig. 11: the IMM)")
    ap.add_argument("--frames", type=float, nargs="+", default=[0, 1 / 3, 2 / 3, 1],
                    help="render times as fractions of the run")
    ap.add_argument("--dpi", type=int, default=60)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="[FIG[@READING]:]KEY=VALUE",
                    help="config override for every figure's runs (or only FIG's, e.g. fig07:dt=cfl, or only at one "
                         "reading, e.g. fig07@paper:t_end=1.5); repeatable")
    args = ap.parse_args(argv)
    out, runs = Path(args.out), Path(args.runs)
    out.mkdir(parents=True, exist_ok=True)
    page = ["# Paper figures (2D analogues): claims, pictures at both readings, metrics and verdicts", "",
            "Generated by `benchmarks/paper/paper_figures.py`; do not edit by hand. Command:", "",
            "    python benchmarks/paper/paper_figures.py " + " ".join(argv if argv is not None else sys.argv[1:]), "",
            "Each figure runs at two readings of the paper's viscosity numbers (docs/physics.md A6): **the paper's** "
            "(`configs/scenes/<fig>_2d.yaml`: every viscosity number is ν in m²/s, at the spacing s = 8 cm its "
            "time-step statements imply; generated from the variant by `benchmarks/paper/paper_scale.py`; Fig. 6's ball "
            "and Fig. 9's poured jet also run at their own sizes, 20 particles across) and "
            "**Pa·s** (`configs/scenes/<fig>_2d_pas.yaml`, s ≈ 1 cm). The verdict is the paper's reading's; the "
            "criteria are defined in `benchmarks/lib/figure_verdicts.py`.", "",
            "Metric columns (`benchmarks/lib/scene_metrics.py`): width = p98 − p2 of x, height = p98 of y above the "
            "floor, y_c centroid height, x_f = p95 of x (Fig. 7: of the along-slope coordinate), "
            "S = Var(α2)/(ᾱ2(1 − ᾱ2)), M = 1 − S, dy = ȳ_water − ȳ_polymer, speed = mean |v|, visc = median "
            "viscosity as the scene reads it (Pa s, or m²/s at the paper's reading). Lengths in m.", ""]
    allres, summary = {}, []
    for fig in args.only:
        res = {}
        for r in args.readings:
            try:
                res[r] = run_figure(fig, r, args, out, runs)
            except NotRun as e:
                res[r] = {"verdict": None, "not_run": str(e),
                          "markdown": [f"### {READINGS[r][1]}", "", f"Not run for this page (`--no-run`): `{e}`", ""]}
        page += [f"## {TITLE[fig]}", "", "The paper: " + CLAIM[fig], ""]
        for r in args.readings:
            page += res[r].pop("markdown")
        v = {r: res[r]["verdict"] for r in args.readings}
        summary.append(f"| {TITLE[fig]} | " + " | ".join("—" if v[r] is None else ("✓" if v[r] else "✗")
                                                         for r in args.readings) + " |")
        allres[fig] = res
    head = ["## Summary", "", "| figure | " + " | ".join(READINGS[r][1] for r in args.readings) + " |",
            "|---|" + "---|" * len(args.readings)] + summary + [""]
    page[10:10] = head
    (out / "index.md").write_text("\n".join(page) + "\n")
    (out / "paper_figures.json").write_text(json.dumps(allres, indent=1, default=float))
    print(f"wrote {out / 'index.md'} and {out / 'paper_figures.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
