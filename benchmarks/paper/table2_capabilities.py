"""Table 2 of the paper (method capabilities), every column an executable check, every method run.

A ✓ or ✗ is printed from measured outcomes only; a method that cannot express a check's scene
is run in its nearest expressible form (or reported ✗ with the reason) and never crashes the
script. All scenes are 2D, float32 by default.

Checks (columns):

1. **High viscosity (dt ≥ 1.5 ms).** The Table-3 drop-block scene (20 × 20 block, s = 0.008 m (``--hv-s``),
   dropped 0.1 m, T = 0.3 s, 2 jitter seeds, relaxed start; see ``table3_max_dt.py``) with
   η = 10 Pa s (``ours``: α0 = 0 so η_s = η0 = η_max = 10, λ = 6 ms, C_d0 = 1; ``imm``: μ_polymer = 10;
   ``dfsph_*``: η = 10) is stable at dt = 1.5 ms for both seeds by all 8 criteria of physics.md §B (the library's
   stability monitor, ``torchsph.stability``, with the protocol's thresholds of ``table3_max_dt.py``).
   The check depends on s, and only s ∈ [5.3, 9.9] mm makes it a test of the viscosity scheme: there the
   impact CFL 0.4 s/sqrt(2 g 0.1 m) allows 1.5 ms (s ≥ 5.3 mm) while the explicit Monaghan bound
   0.153 s²ρ/η at η = 10 Pa s forbids it (s ≤ 9.9 mm). At s = 8 mm: CFL 2.3 ms, Monaghan 0.98 ms, ours'
   Oldroyd-B bound (physics.md §B.3, Algorithm-1 ordering, λ = 6 ms) 6.0 ms, DFSPH_iv none. The first version's
   s = 5 mm put 1.5 ms above the CFL step (1.43 ms), so every method failed on the impact; at the protocol's
   s = 0.02 m the Monaghan bound (5.6 ms) is above 1.5 ms and every method passes.
2. **Dynamic mixing.** Two columns side by side (left α = (1, 0), right α = (0, 1)), ρ = 1000 both,
   C_f = 0.015, C_d0 = 0.6, s = 0.01, collapse for T = 0.5 s at dt = 1 ms. Pass iff the run is stable,
   max_i |α2_i(T) − α2_i(0)| > 0.05 (α changes over time) and each phase's volume Σ V0 α_k is
   conserved to 1e-4 (relative). Single-phase DFSPH carries α as a passive label (no phase
   transport), so it fails on "α changes".
3. **Non-Newtonian.** Two blocks dropped onto the floor (s = 0.01, dt = 1 ms, T = 0.4 s). ``ours``: Fig.-7
   material (η0 = 2, η_max = 5, α0 = 0.65, β0 = 0.1, λ = 6 ms, C_d0 = 1, C_f = 0 so α is fixed);
   block A α2 = 0.65, block B α2 = 0.9. ``dfsph_*``: the Cross model η_0 = 5, η_∞ = 0.5, l = 1 s,
   N = 1 for the whole scene (one law per scene is all they can express). ``imm``: phase viscosities
   (0.01, 5) Pa s, blocks α2 = 0.65 / 0.9 (constant μ_k is all it can express). Every 10 steps the
   per-particle shear rate γ = sqrt(2 D':D') (computed here from the SPH velocity gradient) and the
   viscosity the solver used (η_s for ours, Σ α_k μ_k for imm, μ_i for dfsph) are sampled. A block is
   *thinning* / *thickening* when the Spearman correlation of η with γ over its samples is < −0.5 / > 0.5
   and p95/p5 of η exceeds 1.05; *Newtonian* when p95/p5 of η ≤ 1.01; *other* otherwise.
   Blocks start 0.02 m above the floor; "stable" here means no blow-up (physics.md §B criteria 1, 2, 5, 7, 8: the
   library's finite, speed, domain, conformation and alpha; the scene's ``solver.stability`` block puts
   the volume, pressure-cap and energy thresholds out of reach, ``benchmarks.lib.scenes.BLOWUP_ONLY``, and their
   figures are reported as "soft criteria failed" at the protocol's thresholds).
   Pass iff stable and some block is thinning or thickening.
4. **Easy mixing but separation blocked.** physics.md V2 scaled down: a 0.6 × 0.5 m tank (s = 0.01) of a
   uniform 50/50 mixture, once for each of V2's density pairs ρ = (900, 1000) and (1000, 1500),
   C_d0 = 0.3, C_f = 0.0005, λ = 4 ms, α0 = 0, η0 = η_max = 1, T = 2 s (V2's time), dt = 1 ms.
   ``ours``: bonding network; ``imm``: constant C_d = 0.3 (the
   reference) with both phase viscosities = the water's 0.01 Pa s, so that the drift drag (the
   (1 − C_d) viscous term) is the same in both and only C_d differs; ``dfsph_*``: single phase with the
   same α labels. Pass iff check 2 passed (easy mixing) and, for both pairs, the run is stable and
   S(T) ≤ 0.5·S_IMM(T), S = Var_V(α2)/(ᾱ2(1 − ᾱ2)) (physics.md V2's 2× criterion). IMM
   is its own reference, so it can only pass by construction-free failure of the ratio (it cannot).
5. **Multitype fluids in one simulation.** From the run of check 3: pass iff stable and the blocks of
   that one simulation fall into ≥ 2 different classes (thinning / thickening / Newtonian).

Stability everywhere is the library's verdict (``Simulator.status``): a scene is frozen at its first
breach, and ``failed`` names that criterion.

**The paper's reading (``--reading paper``).** The checks above read the viscosity numbers in Pa s at
s ≈ 8 mm–1 cm (``--reading pas``, the default). The project reads the paper's numbers as ν in m²/s at
s = 8 cm (physics.md A6, docs/physics_decisions.md §10); ``--reading paper`` builds every check's scene as
``benchmarks/paper/paper_scale.py`` builds the figures: the same numbers with ``material.viscosity_units:
kinematic`` for every method (ours' phases, η0, η_max; the IMM's μ_k; the DFSPH η and Cross numbers), every length
(s, blocks, tanks, drop heights, domain) × ``0.08 m / s_check`` (10 for check 1 at ``--hv-s`` 8 mm, 8 for the
others), wall velocities × the same factor (no check has moving walls), times (dt, T, λ) kept, the speed bounds
those of the scaled falls, and ``ct_integrator: semi_implicit`` for ours (at ν = 0.5–10 m²/s and λ = 4–6 ms,
G = ρν/λ reaches 1.7e6 Pa: the explicit conformation update's elastic limit is 0.05–0.5 ms, physics.md §B.3b).
Every check keeps its particle count. What each becomes:

1. A 1.6 m block dropped 1 m into a 4 m tank, ν = 10 m²/s, for T = 0.948 s (the one time not kept: 0.3 s ×
   sqrt(10), Froude, in whole 1.5 ms steps; the 1 m fall lands at 0.45 s, so 0.3 s would end before the impact —
   the first run did, max |v| 2.9 m/s). The window of s in which the check tests the viscosity
   scheme moves: the fall now scales with s (drop = 12.5 s), so the impact CFL 0.4 s/sqrt(2 g · 12.5 s) allows
   1.5 ms for s ≥ 3.4 mm, and the explicit Monaghan bound 0.153 s²/ν forbids it for s < 31 cm. At s = 8 cm: CFL
   7.2 ms, Monaghan 0.098 ms — explicit viscosity cannot reach 1.5 ms, as the paper says; ours (semi-implicit
   conformation) and DFSPH_iv have no viscous bound.
2. A 4.8 × 4 m tank, 1.6 × 2.4 m columns, ν = (0.01, 0.5) m²/s; C_f = 0.015 (our number, kept: at 64× the
   spacing² the diffusion s²/C_f per spacing is 64× slower, so "α changes" is harder to pass).
3. 2 × 2 m blocks 0.16 m above the floor of an 8 m tank; ours η0 = 2, η_max = 5 m²/s; the IMM (0.01, 5) m²/s;
   DFSPH Cross η_0 = 5, η_∞ = 0.5 m²/s, l = 1 s (kept). At ν = 5 m²/s the explicit bound is 0.2 ms < dt = 1 ms.
4. A 4.8 × 4 m tank of the 50/50 mixture; ours η0 = η_max = 1 m²/s, the IMM μ_k = 0.01 m²/s; T = 2 s.

``--bonded-drag`` turns ``material.bonded_drag`` on for ours (either reading; physics.md Step 1.3b), under
which ours keeps Fig. 10's mixture mixed. ``--checks`` runs a subset (cells not run print ``·``; check 4 without
check 2 is judged on its ratios alone and says so).

    python benchmarks/paper/table2_capabilities.py [--json out.json] [--threads 1] [--device cpu]
        [--dtype float32] [--size small|paper] [--reading pas|paper] [--bonded-drag] [--methods ours,...]
        [--checks high_viscosity,dynamic_mixing,rheology,separation_blocked]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.lib import scenes as S
from benchmarks.paper.paper_scale import TARGET_S, scale_doc
from torchsph.methods import get_method
import torchsph.viscosity as tviscosity
from torchsph import rheology, viscoelastic

METHODS = ("ours", "imm", "dfsph_ev", "dfsph_iv")
LABEL = {"ours": "Ours", "imm": "IMM", "dfsph_ev": "DFSPH_ev", "dfsph_iv": "DFSPH_iv"}
COLS = ("high_viscosity", "dynamic_mixing", "non_newtonian", "separation_blocked", "multitype")
#: the runs of --checks (rheology gives the non-Newtonian and multitype columns)
CHECKS = ("high_viscosity", "dynamic_mixing", "rheology", "separation_blocked")
COL_LABEL = {"high_viscosity": "High visc. (dt≥1.5ms)", "dynamic_mixing": "Dynamic mixing",
             "non_newtonian": "Non-Newtonian", "separation_blocked": "Mixing, sep. blocked",
             "multitype": "Multitype in one sim"}
PAPER = {"ours": (1, 1, 1, 1, 1), "imm": (0, 1, 0, 0, 0), "dfsph_ev": (0, 0, 1, 0, 0),
         "dfsph_iv": (1, 0, 1, 0, 0)}


def mark(b):
    return "✓" if b else "✗"


#: the readings of the viscosity numbers (module docstring, "The paper's reading")
READINGS = ("pas", "paper")


class Reading:
    """How one run reads the checks' scenes: ``pas`` (the numbers in Pa s at the checks' own sizes, the raw
    dicts unchanged) or ``paper`` (the numbers as ν in m²/s at s = :data:`TARGET_S`: lengths and wall velocities
    × ``TARGET_S / s_check``, times kept, ``viscosity_units: kinematic``; ours with
    ``ct_integrator: semi_implicit``); ``bonded_drag`` turns ``material.bonded_drag`` on for ours."""

    def __init__(self, name: str = "pas", bonded_drag: bool = False):
        if name not in READINGS:
            raise ValueError(f"reading must be one of {', '.join(READINGS)}, got {name!r}")
        self.name, self.bonded_drag = name, bool(bonded_drag)

    def factor(self, s: float) -> float:
        """The length factor of a check whose Pa s scene has spacing ``s``."""
        return TARGET_S / s if self.name == "paper" else 1.0

    def speed(self, h: float, s: float, k: float = 3.0) -> float:
        """The speed bound k·sqrt(2 g h) + 1 m/s of a fall of ``h`` (a Pa s length) at this reading."""
        return k * math.sqrt(2 * S.G * h * self.factor(s)) + 1.0

    def fall_time(self, T: float, dt: float, s: float) -> float:
        """Check 1's run time: ``T`` at ``pas``; at ``paper`` T·sqrt(factor) (Froude: the fall is factor× higher),
        a whole number of ``dt`` steps, so that the block lands (kept at 0.3 s, a 1 m fall would not reach the
        floor, 0.45 s)."""
        if self.name != "paper":
            return T
        return round(T * math.sqrt(self.factor(s)) / dt) * dt

    def apply(self, raw: dict, s: float) -> dict:
        """``raw`` (a Pa s scene of spacing ``s``) at this reading."""
        if self.name == "paper":
            m = raw["method"]
            raw = scale_doc(raw, self.factor(s), 1.0)
            if m == "ours":
                raw["material"]["ct_integrator"] = "semi_implicit"
        if self.bonded_drag and raw["method"] == "ours":
            raw.setdefault("material", {})["bonded_drag"] = True
        return raw


PAS = Reading()


# ---------------------------------------------------------------------------------------------
# 1. high viscosity
# ---------------------------------------------------------------------------------------------

def high_viscosity_scenes(m, s, reading=PAS, seeds=(0, 1)):
    """Check 1's scenes (one per seed) and the relaxation scenes of their starts, at ``reading``."""
    dt, T, n, drop, eta = 1.5e-3, 0.3, 20, 0.1, 10.0
    T = reading.fall_time(T, dt, s)
    geo = dict(n=n, s=s, drop=drop, tank_w=2.5 * n * s, dim=2, t_end=T)
    sb = reading.speed(drop + n * s, s)
    raws = [reading.apply(S.drop_block(m, eta, dt=dt, seed=sd, max_speed=10 * sb, speed_bound=sb, **geo), s)
            for sd in seeds]
    relax = [reading.apply(S.drop_block("dfsph_ev", 0.01, dt=1e-3, seed=sd, **geo), s) for sd in seeds]
    return raws, relax, (dt, T, eta)


def check_high_viscosity(m, device, dtype, s, seeds=(0, 1), reading=PAS):
    raws, relax, (dt, T, eta) = high_viscosity_scenes(m, s, reading, seeds)
    sim = S.make_sim(raws, device, dtype)
    xs = [S.relax_positions(r, device, dtype, steps=20)[0] for r in relax]
    sim.set_fluid(x=torch.cat(xs).clone())
    verd, info = S.run_batch(sim, dt, T)
    ok = all(v["stable"] for v in verd)
    failed = sorted({f for v in verd for f in v["failed"]})
    return ok, ("stable (both seeds)" if ok else "unstable: " + ", ".join(failed)), \
        {"verdicts": verd, "seconds": info["seconds"], "eta": eta, "dt": dt, "s": 2 * raws[0]["particle_radius"]}


# ---------------------------------------------------------------------------------------------
# 2. dynamic mixing
# ---------------------------------------------------------------------------------------------

def columns_scene(m, s=0.01, dt=1e-3, T=0.5, speed_bound=None):
    W, H = 0.6, 0.5
    raw = {"name": f"mix-{m}", "dim": 2, "method": m, "particle_radius": s / 2, "dt": dt, "t_end": T,
           "frame_dt": T, "domain": {"min": [-0.1, -0.1], "max": [W + 0.1, H + 1.0]},
           "solver": {"stability": S.stability(speed_bound)},
           "neighbors": {"skin": 0.2},
           "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                      {"name": "polymer", "density": 1000.0, "viscosity": 0.5}],
           "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H], "open_top": True}],
           "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.3], "alpha": [1.0, 0.0]},
                      {"shape": "box", "min": [0.2, 0.0], "max": [0.4, 0.3], "alpha": [0.0, 1.0]}]}
    if get_method(m).num_phases == 2:  # the mixture methods (ours, imm); imm keeps C_d constant
        raw["material"] = {"C_d0": 0.6, "C_f": 0.015, "alpha0": 0.0, "beta0": 0.0, "eta0": 0.5, "eta_max": 0.5,
                           "relaxation_time": 0.006}
    else:
        raw["viscosity"] = 0.5
    return raw


def reading_columns(m, reading=PAS):
    """Check 2's scene at ``reading``."""
    return reading.apply(columns_scene(m, speed_bound=reading.speed(0.3, 0.01, k=2.0)), 0.01)


def check_dynamic_mixing(m, device, dtype, reading=PAS):
    raw = reading_columns(m, reading)
    sim = S.make_sim([raw], device, dtype)
    a0 = sim.state.fluid.alpha[:, 1].clone()
    vol0 = S.phase_volumes(sim)[0]
    verd, info = S.run_batch(sim, raw["dt"], raw["t_end"])
    da = float((sim.state.fluid.alpha[:, 1] - a0).abs().max())
    vol = S.phase_volumes(sim)[0]
    drift = max(abs(a - b) / max(abs(b), 1e-30) for a, b in zip(vol, vol0))
    st = verd[0]["stable"]
    ok = st and da > 0.05 and drift <= 1e-4
    why = []
    if not st:
        why.append("unstable: " + ", ".join(verd[0]["failed"]))
    if da <= 0.05:
        why.append(f"α unchanged (max |Δα2| = {da:.2g}{': no phase transport' if m.startswith('dfsph') else ''})")
    if drift > 1e-4:
        why.append(f"phase volume drift {drift:.1e}")
    return ok, ("; ".join(why) or f"max |Δα2| = {da:.2f}, volume drift {drift:.1e}"), \
        {"max_dalpha2": da, "phase_volume_drift": drift, "verdict": verd[0], "segregation_end": S.segregation_index(sim)[0]}


# ---------------------------------------------------------------------------------------------
# 3 + 5. non-Newtonian and multitype (one run)
# ---------------------------------------------------------------------------------------------

def rheology_scene(m, s=0.01, dt=1e-3, T=0.4, speed_bound=None):
    W = 1.0
    raw = {"name": f"rheo-{m}", "dim": 2, "method": m, "particle_radius": s / 2, "dt": dt, "t_end": T,
           "frame_dt": T, "domain": {"min": [-0.1, -0.1], "max": [W + 0.1, 1.5]}, "neighbors": {"skin": 0.2},
           "solver": {"stability": S.stability(speed_bound, **S.BLOWUP_ONLY)},
           "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [W, 0.6], "open_top": True}],
           "fluids": [{"shape": "box", "min": [0.1, 0.02], "max": [0.35, 0.27], "name": "A"},
                      {"shape": "box", "min": [0.6, 0.02], "max": [0.85, 0.27], "name": "B"}]}
    if m == "ours":
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                         {"name": "polymer", "density": 1000.0, "viscosity": 0.01}]
        raw["material"] = {"C_d0": 1.0, "C_f": 0.0, "eta0": 2.0, "eta_max": 5.0, "alpha0": 0.65, "beta0": 0.1,
                           "relaxation_time": 0.006}
        raw["fluids"][0]["alpha"] = [0.35, 0.65]
        raw["fluids"][1]["alpha"] = [0.1, 0.9]
    elif m == "imm":
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                         {"name": "polymer", "density": 1000.0, "viscosity": 5.0}]
        raw["material"] = {"C_d0": 1.0, "C_f": 0.0}
        raw["fluids"][0]["alpha"] = [0.35, 0.65]
        raw["fluids"][1]["alpha"] = [0.1, 0.9]
    else:
        raw["phases"] = [{"name": "fluid", "density": 1000.0, "viscosity": 0.01}]
        raw["viscosity"] = {"model": "cross", "eta_zero": 5.0, "eta_inf": 0.5, "cross_l": 1.0, "cross_N": 1.0}
    return raw


def _spearman(a, b):
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    if ra.std() == 0 or rb.std() == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def classify(gam, eta):
    p5, p95 = np.percentile(eta, [5, 95])
    spread = p95 / max(p5, 1e-30)
    rho = _spearman(gam, eta)
    if spread <= 1.01:
        return "Newtonian", rho, spread
    if spread > 1.05 and rho < -0.5:
        return "thinning", rho, spread
    if spread > 1.05 and rho > 0.5:
        return "thickening", rho, spread
    return "other", rho, spread


def reading_rheology(m, reading=PAS):
    """Check 3's (and 5's) scene at ``reading``."""
    return reading.apply(rheology_scene(m, speed_bound=reading.speed(0.35, 0.01)), 0.01)


def check_rheology(m, device, dtype, reading=PAS):
    raw = reading_rheology(m, reading)
    sim = S.make_sim([raw], device, dtype)
    N = sim.layout.fluid_counts[0]
    nA = N // 2  # two equal blocks, A first
    block = np.array([0] * nA + [1] * (N - nA))
    captured = {}
    orig_pv = tviscosity.particle_viscosity

    def pv(*a, **k):
        out = orig_pv(*a, **k)
        captured["mu"] = out
        return out

    samples = {0: ([], []), 1: ([], [])}

    def on_step(sim_, info):
        if sim_.steps % 10 or sim_.steps < 20:
            return
        f, w = sim_.state.fluid, sim_.walls
        g = sim_.geometry()
        L = viscoelastic.velocity_gradient(g.ff, g.fb, f.v, sim_.state.boundary.v if w.num else None,
                                           sim_.layout.V0, w.volume if w.num else None,
                                           sim_.setup.solver.wall_bc)
        gam = rheology.shear_rate(L).detach().cpu().numpy()
        if "viscosity" in sim_.method.fields:  # the method writes its viscosity field
            eta = sim_.fields[0]
        else:
            eta = captured["mu"]
        eta = torch.as_tensor(eta).expand(N).detach().cpu().numpy()
        for k in (0, 1):
            sel = block == k
            samples[k][0].append(gam[sel])
            samples[k][1].append(eta[sel])

    tviscosity.particle_viscosity = pv
    try:
        verd, info = S.run_batch(sim, raw["dt"], raw["t_end"], on_step=on_step)
    finally:
        tviscosity.particle_viscosity = orig_pv
    classes = []
    per = {}
    for k in (0, 1):
        gam = np.concatenate(samples[k][0])
        eta = np.concatenate(samples[k][1])
        c, rho, spread = classify(gam, eta)
        classes.append(c)
        per["AB"[k]] = {"class": c, "spearman_eta_gamma": rho, "eta_p95_over_p5": spread,
                        "eta_median": float(np.median(eta)), "gamma_median": float(np.median(gam))}
    # stability here = no blow-up: criteria 1, 2, 5, 7, 8 (the per-particle max φ and energy criteria
    # judge the impact, not the rheology): only S.BLOWUP can freeze the scene (S.BLOWUP_ONLY); the
    # others are measured and named from the figures at the protocol's thresholds
    st = not (set(verd[0]["failed"]) & set(S.BLOWUP))
    soft = S.soft_breaches(verd[0])
    verd[0]["soft_failed"] = soft
    nn = st and any(c in ("thinning", "thickening") for c in classes)
    multi = st and len(set(classes) - {"other"}) >= 2
    desc = ", ".join(f"{b}: {per[b]['class']} (ρs={per[b]['spearman_eta_gamma']:+.2f}, "
                     f"η p95/p5={per[b]['eta_p95_over_p5']:.2f})" for b in "AB")
    failed = verd[0]["failed"] + [c for c in soft if c not in verd[0]["failed"]]
    if failed:
        desc = ("unstable: " if not st else "(soft criteria failed: ") + ", ".join(failed) + \
            ("; " if not st else "); ") + desc
    return nn, multi, desc, {"blocks": per, "verdict": verd[0]}


# ---------------------------------------------------------------------------------------------
# 4. separation blocked
# ---------------------------------------------------------------------------------------------

#: physics.md V2's two density pairs (water, polymer), kg/m³
SEP_RHO = ((900.0, 1000.0), (1000.0, 1500.0))


def separation_scene(m, T=2.0, rho=SEP_RHO[0], reading=PAS):
    """Check 4's scene for one density pair at ``reading``."""
    sb = reading.speed(0.5, 0.01)
    if m.startswith("dfsph"):
        raw = S.settle_scene("imm", dt=1e-3, t_end=T, s=0.01, rho=rho, alpha=(0.5, 0.5), speed_bound=sb)
        raw.update(method=m, viscosity=1.0)
        raw["phases"] = [{"name": "water", "density": rho[0], "viscosity": 0.01},
                         {"name": "heavy", "density": rho[1], "viscosity": 1.0}]
        raw.pop("material")
    else:
        # the drift of both methods is damped only by the water viscosity (the (1 − C_d) term of
        # physics.md §3.3b): IMM gets μ_polymer = μ_water, so the comparison isolates C_d (constant vs
        # the bonding network); ours' polymer viscosity η0 acts on the mixture only
        raw = S.settle_scene(m, dt=1e-3, t_end=T, s=0.01, rho=rho, alpha=(0.5, 0.5),
                             eta=S.WATER if m == "imm" else 1.0, speed_bound=sb)
    raw["neighbors"] = {"skin": 0.2}
    return reading.apply(raw, 0.01)


def check_separation(m, device, dtype, T=2.0, rho=SEP_RHO[0], reading=PAS):
    raw = separation_scene(m, T, rho, reading)
    sim = S.make_sim([raw], device, dtype)
    trace = []

    def on_step(sim_, info):
        if sim_.steps % 100 == 0:
            trace.append((round(sim_.state.t, 4), S.segregation_index(sim_)[0], S.centroid_offset(sim_)[0]))

    verd, info = S.run_batch(sim, raw["dt"], raw["t_end"], on_step=on_step)
    return {"S_end": S.segregation_index(sim)[0], "dy_end": S.centroid_offset(sim)[0], "trace": trace,
            "verdict": verd[0]}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    S.add_common_args(ap)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--hv-s", type=float, default=0.008,
                    help="particle spacing of the high-viscosity check, m (default 0.008: the impact CFL allows "
                         "1.5 ms and the explicit viscous bound forbids it; see check 1; with --reading paper, the "
                         "spacing of the Pa s scene that is scaled to 8 cm)")
    ap.add_argument("--reading", choices=READINGS, default="pas",
                    help="pas: the viscosity numbers in Pa s at the checks' sizes (default); paper: as nu in m^2/s "
                         "at s = 8 cm (module docstring)")
    ap.add_argument("--bonded-drag", action="store_true", help="material.bonded_drag on for ours")
    ap.add_argument("--checks", default=",".join(CHECKS),
                    help="the checks to run, of " + ",".join(CHECKS) + " (multitype comes with rheology; a check "
                         "not run is reported as not run)")
    return ap


def _judge_separation(methods, checks, sep, res, why, det, device, dtype, reading) -> None:
    """Check 4's verdict per method: S(T) against the IMM's (run here if it is not among the methods)."""
    ref = sep.get("imm")
    if ref is None and "imm" not in methods and "separation_blocked" in checks:
        ref = {rho: check_separation("imm", device, dtype, rho=rho, reading=reading) for rho in SEP_RHO}
        sep["imm_reference"] = ref
    for m in methods:
        if m not in sep:
            continue
        mixing = res[m].get("dynamic_mixing", "dynamic_mixing" not in checks)  # not run: judged on the ratio
        ok, parts, unstable = mixing, [], []
        for rho, d in sep[m].items():
            r0 = ref[rho] if ref else None
            d["S_imm_end"] = r0["S_end"] if r0 else None
            ratio = d["S_end"] / r0["S_end"] if r0 and r0["S_end"] > 0 else float("nan")
            d["ratio"] = ratio
            ok = bool(ok and d["verdict"]["stable"] and ratio <= 0.5)
            parts.append(f"ρ {rho[0]:g}/{rho[1]:g}: S(T) = {d['S_end']:.3f} vs IMM {r0['S_end']:.3f} (ratio {ratio:.2f})"
                         if r0 else f"ρ {rho[0]:g}/{rho[1]:g}: no IMM reference")
            if not d["verdict"]["stable"]:
                unstable.append(f"ρ {rho[0]:g}/{rho[1]:g} unstable: " + ", ".join(d["verdict"]["failed"]))
        res[m]["separation_blocked"] = ok
        if not mixing:
            parts.append("no easy mixing (check 2 failed)")
        elif "dynamic_mixing" not in checks:
            parts.append("check 2 not run: judged on the ratios alone")
        why[m]["separation_blocked"] = "; ".join(parts + unstable)
        det[m]["separation_blocked"] = {f"{rho[0]:g}/{rho[1]:g}": d for rho, d in sep[m].items()}


def _report(args, methods, checks, col_run, res, why, det, cell, total, s_hv, reading, seconds, device) -> None:
    """The table, the reasons per cell and (``--json``) the JSON."""
    w = 24
    print()
    print("Table 2: capabilities, measured [paper]")
    print(f"{'solver':10s}" + "".join(f"{COL_LABEL[c]:>{w}s}" for c in COLS))
    for m in methods:
        row = f"{LABEL[m]:10s}"
        for ci, c in enumerate(COLS):
            row += f"{cell(m, c) + ' [' + mark(PAPER[m][ci]) + ']':>{w}s}"
        print(row)
    print("\nWhy (measured outcome per cell):")
    for m in methods:
        for c in COLS:
            print(f"  {LABEL[m]:9s} {COL_LABEL[c]:22s} {cell(m, c)}  {why[m].get(c, 'not run')}")
    print(f"\ntotal {total:.0f} s (· = not run)")
    if args.json:
        out = {m: {c: bool(res[m].get(c, False)) if col_run[c] in checks else None for c in COLS} for m in methods}
        out["paper"] = {m: {c: bool(PAPER[m][i]) for i, c in enumerate(COLS)} for m in PAPER}
        out["reasons"] = why
        out["details"] = det
        out["setup"] = {"dtype": args.dtype, "device": str(device), "threads": torch.get_num_threads(),
                        "seconds": total, "high_viscosity_s": s_hv, "reading": reading.name,
                        "bonded_drag": reading.bonded_drag, "checks": checks, "seconds_per_check": seconds,
                        "spacing": {"high_viscosity": s_hv * reading.factor(s_hv), "others": 0.01 * reading.factor(0.01)}}
        Path(args.json).write_text(json.dumps(out, indent=1, default=lambda o: float(o) if np.isscalar(o) else str(o)))
        print(f"wrote {args.json}")


def main(argv=None):
    ap = _parser()
    args = ap.parse_args(argv)
    reading = Reading(args.reading, args.bonded_drag)
    checks = [c for c in args.checks.split(",") if c]
    bad = sorted(set(checks) - set(CHECKS))
    if bad:
        ap.error(f"unknown check(s) {', '.join(bad)}; choose from {', '.join(CHECKS)}")
    device, dtype = S.setup(args)
    s_hv = args.hv_s
    methods = [x for x in args.methods.split(",") if x]
    print(f"Table 2 (capabilities) — executable checks, 2D, {args.dtype} on {device}, "
          f"{torch.get_num_threads()} thread(s) ({args.size}; the checks are small either way); reading "
          f"{reading.name}{', bonded drag' if reading.bonded_drag else ''}")
    res = {m: {} for m in methods}
    why = {m: {} for m in methods}
    det = {m: {} for m in methods}
    t0 = time.perf_counter()

    col_run = {"high_viscosity": "high_viscosity", "dynamic_mixing": "dynamic_mixing", "non_newtonian": "rheology",
               "multitype": "rheology", "separation_blocked": "separation_blocked"}

    def cell(m, c):
        return mark(res[m].get(c, False)) if col_run[c] in checks else "·"

    def guarded(m, col, fn):
        try:
            return fn()
        except Exception as e:  # a method that cannot express a scene: ✗ with the reason
            res[m][col] = False
            why[m][col] = f"not expressible: {type(e).__name__}: {str(e).splitlines()[0][:160]}"
            return None

    sep = {}
    seconds = {m: {} for m in methods}

    def timed(m, c, fn):
        tc = time.perf_counter()
        out = fn()
        seconds[m][c] = time.perf_counter() - tc
        return out

    for m in methods:
        tm = time.perf_counter()
        r = "high_viscosity" in checks and timed(m, "high_viscosity", lambda: guarded(
            m, "high_viscosity", lambda: check_high_viscosity(m, device, dtype, s_hv, reading=reading)))
        if r:
            res[m]["high_viscosity"], why[m]["high_viscosity"], det[m]["high_viscosity"] = r
        r = "dynamic_mixing" in checks and timed(m, "dynamic_mixing", lambda: guarded(
            m, "dynamic_mixing", lambda: check_dynamic_mixing(m, device, dtype, reading=reading)))
        if r:
            res[m]["dynamic_mixing"], why[m]["dynamic_mixing"], det[m]["dynamic_mixing"] = r
        r = "rheology" in checks and timed(m, "rheology", lambda: guarded(
            m, "non_newtonian", lambda: check_rheology(m, device, dtype, reading=reading)))
        if r is None:  # not expressible: guarded gave non-Newtonian its reason, multitype shares it
            res[m]["multitype"], why[m]["multitype"] = False, why[m]["non_newtonian"]
        elif r:  # (False: not run)
            nn, multi, desc, d = r
            res[m]["non_newtonian"], why[m]["non_newtonian"], det[m]["non_newtonian"] = nn, desc, d
            res[m]["multitype"], why[m]["multitype"] = multi, desc
        r = "separation_blocked" in checks and timed(m, "separation_blocked", lambda: guarded(
            m, "separation_blocked",
            lambda: {rho: check_separation(m, device, dtype, rho=rho, reading=reading) for rho in SEP_RHO}))
        if r:
            sep[m] = r
        print(f"  {m}: {time.perf_counter() - tm:.0f} s  " +
              "  ".join(f"{c}={mark(res[m].get(c, False))}" for c in COLS if c in res[m]), flush=True)
    _judge_separation(methods, checks, sep, res, why, det, device, dtype, reading)
    total = time.perf_counter() - t0

    _report(args, methods, checks, col_run, res, why, det, cell, total, s_hv, reading, seconds, device)


if __name__ == "__main__":
    main()
