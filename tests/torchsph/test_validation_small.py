"""physics.md §D.7 validation scenes (V2, V4, V6) as small CPU versions.

The scenes and metrics are the paper-figures benchmark's own: ``benchmarks/lib/scenes.py`` (``settle_scene``,
``stir_scene``, ``segregation_index``, ``centroid_offset``, ``phase_volumes``, ``verdicts``),
``benchmarks/lib/scene_metrics.py`` (``metrics``: width, y_c) and ``configs/scenes/fig06_viscoelastic_2d_pas.yaml``,
coarsened to s = 2 cm (1 cm for the balls) and shortened so that each test stays under ~30 s on one CPU
thread. The large versions stay in the benchmarks (docs/physics_decisions.md §3 has their measurements).

V1 (Fig. 7 incline with the 3-seed ablation), V3 (Fig. 11 / Table 4, IMM at dt = 0.1 ms) and V5 (Fig. 9
coiling) have no small version here: see docs/test_plan.md for why.
"""
import copy
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from benchmarks.lib import scene_metrics as SM
from benchmarks.lib import scenes as BS
from torchsph.api import Simulator, load_config

from ..measure import report

ROOT = Path(__file__).resolve().parents[2]
DT64 = torch.float64


def _fig06_scenes(names, s, t_end, **material):
    """Scenes ``names`` of configs/scenes/fig06_viscoelastic_2d_pas.yaml at particle spacing ``s``."""
    doc = yaml.safe_load((ROOT / "configs" / "scenes" / "fig06_viscoelastic_2d_pas.yaml").read_text())
    by_name = {sc["name"]: sc for sc in doc["scenes"]}
    out = []
    for nm in names:
        sc = copy.deepcopy(by_name[nm])
        sc.update(particle_radius=s / 2, t_end=t_end, frame_dt=t_end)
        sc["material"].update(material)
        out.append(sc)
    return out


def _per_scene_metrics(sim):
    f = sim.batch.fluid
    x, v, a2, sc = f.x.numpy(), f.v.numpy(), f.alpha[:, 1].numpy(), f.scene.numpy()
    return [SM.metrics(x[sc == i], v[sc == i], a2[sc == i], None, 0.0, None) for i in range(sim.num_scenes)]


# ------------------------------------------------------------------ V2 (Fig. 10)
V2_T, V2_DT = 0.6, 1e-3


@pytest.fixture(scope="module")
def v2_runs():
    """Fig. 10 settling box at s = 2 cm (0.3 m × 0.24 m, 15 × 12 particles, ρ = (900, 1000), α = (0.3, 0.7),
    C_d0 = 0.3, C_f = 5e-4, λ = 4 ms, η0 = η_max = 1): ours (bonding network) and the IMM (constant C_d = 0.3,
    μ = (0.01, 1) Pa s), to 0.6 s. S and Δy every 0.1 s."""
    sims = [BS.make_sim([BS.settle_scene(m, dt=V2_DT, t_end=V2_T, s=0.02, size=(0.3, 0.24))], "cpu", DT64)
            for m in ("ours", "imm")]
    vol0 = [np.array(BS.phase_volumes(sim)[0]) for sim in sims]
    S, dy, t = [], [], []
    n = int(round(V2_T / V2_DT))
    for k in range(1, n + 1):
        for sim in sims:
            sim.step(V2_DT)
        if k % 100 == 0:
            t.append(k * V2_DT)
            S.append([BS.segregation_index(sim)[0] for sim in sims])
            dy.append([BS.centroid_offset(sim)[0] for sim in sims])
    vol = [np.abs(np.array(BS.phase_volumes(sim)[0]) / v0 - 1).max() for sim, v0 in zip(sims, vol0)]
    return dict(t=np.array(t), S=np.array(S), dy=np.array(dy), vol=vol, status=[sim.status()[0] for sim in sims])


@pytest.mark.slow
def test_v2_bonding_network_slows_separation_small(v2_runs):
    """V2 pass criterion, small: S_ours(t) < S_IMM(t) at every sample t > 0.2 s, and at the end S_ours ≤ 0.5
    S_IMM (physics.md: at 2 s; here at 0.6 s, the 2 s run costs 2 min at this size). Both separate the right way
    (Δy > 0: light phase on top) and conserve the phase volumes (1e-12 in float64; physics.md 1e-6 in float32).

    Measured (s = 2 cm): S_ours / S_IMM = 0.006/0.041 (0.3 s), 0.043/0.163 (0.5 s), 0.087/0.231 (0.6 s).
    Note: the paper-size 2D run (50 × 40, s = 1 cm, docs/physics_decisions.md §3 item 1) gives the opposite order
    (S(1 s) = 0.238 ours vs 0.072 IMM), so this small version passing is not evidence for the paper-size claim.
    """
    r = v2_runs
    S, t = r["S"], r["t"]
    report("V2", t_end=t[-1], S_ours=S[-1, 0], S_imm=S[-1, 1], ratio=S[-1, 0] / S[-1, 1],
           dy_ours=r["dy"][-1, 0], dy_imm=r["dy"][-1, 1], vol_err=max(r["vol"]))
    assert r["status"] == ["ok", "ok"]
    late = t > 0.2 + 1e-9
    assert np.all(S[late, 0] < S[late, 1]), S
    assert S[-1, 0] <= 0.5 * S[-1, 1], S[-1]
    assert np.all(r["dy"][-1] > 0), r["dy"][-1]
    assert max(r["vol"]) <= 1e-12, r["vol"]


# ------------------------------------------------------------------ V4 (Fig. 6)
V4_DT = 0.0015


@pytest.fixture(scope="module")
def v4_eta_row():
    """The η row of Fig. 6 (diamonds, η0 = η_max = 1, 5, 15 Pa s, λ = 0.05 s) at s = 2 cm (108 particles
    each), stepped to 0.24 s (before the bodies reach the 1.2 m tank walls). Returns the live simulator."""
    sim = Simulator(load_config({"scenes": _fig06_scenes(["eta1", "eta5", "eta15"], 0.02, 1.2)}), dtype=DT64)
    for _ in range(160):
        sim.step(V4_DT)
    return sim


@pytest.mark.slow
def test_v4_spread_decreases_with_viscosity_before_the_walls(v4_eta_row):
    """V4 upper row: spread (width p98 − p2 of x, benchmarks/lib/scene_metrics.py) decreases with η. Measured at
    t = 0.24 s, s = 2 cm: 0.758 / 0.714 / 0.575 m for η = 1 / 5 / 15 Pa s (paper-size 2D: 0.77 / 0.66 / 0.57).
    physics.md asks at t = 1 and 2 s; see the xfail below for why that reading fails."""
    sim = v4_eta_row
    w = [m["width"] for m in _per_scene_metrics(sim)]
    report("V4", part="eta_row_t0.24", t=sim.state.t, width_eta1=w[0], width_eta5=w[1], width_eta15=w[2])
    assert sim.status() == ["ok", "ok", "ok"]
    assert w[0] > w[1] > w[2], w


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "physics.md V4 measures the spread at t = 1 and 2 s. With the paper's η in Pa s every diamond reaches the "
    "1.2 m tank walls by ≈ 0.4 s (docs/physics_decisions.md §3 item 2), so at t = 1 s the widths no longer order: "
    "measured at s = 2 cm 1.136 (η = 1, frozen: conformation SPD clamps at t = 0.30 s) / 1.150 (η = 5) / "
    "1.121 m (η = 15)."))
def test_v4_spread_decreases_with_viscosity_at_one_second(v4_eta_row):
    sim = v4_eta_row
    while sim.state.t < 1.0 - 1e-9:  # continues the fixture's run (0.24 s → 1.005 s)
        sim.step(V4_DT)
    w = [m["width"] for m in _per_scene_metrics(sim)]
    report("V4", part="eta_row_t1", t=sim.state.t, width_eta1=w[0], width_eta5=w[1], width_eta15=w[2],
           status=";".join(sim.status()))
    assert sim.status() == ["ok", "ok", "ok"]
    assert w[0] > w[1] > w[2], w


def _rebound_ratio(yc, dt, t_impact_max=0.35):
    """(max y_c after the first impact − y_c at impact) / (y_c(0) − y_c at impact); impact = lowest y_c before
    ``t_impact_max``."""
    yc = np.asarray(yc)
    i = int(np.argmin(yc[: int(round(t_impact_max / dt))]))
    return (yc[i:].max() - yc[i]) / (yc[0] - yc[i])


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "physics.md V4 lower row: the rebound ratio of a dropped ball must increase with λ, 0 ≤ ratio < 1. Measured "
    "(Fig. 6's ball, radius 5 cm, η = 15 Pa s, s = 1 cm, dt = 1.5 ms, λ = 0.005 / 0.05 / 0.3 s): ratio 0.000 / "
    "0.041 / 0.000, and the λ = 0.3 s ball is frozen as unstable (conformation SPD clamps at t = 0.234 s). "
    "The paper-size run (docs/physics_decisions.md §3 item 2) also finds no rebound for its λ = 0.3 s ball."))
def test_v4_rebound_increases_with_relaxation_time():
    lams = (0.005, 0.05, 0.3)
    raws = []
    for lam in lams:
        sc = _fig06_scenes(["ball"], 0.01, 0.45, relaxation_time=lam)[0]
        sc["name"] = f"ball-lambda{lam}"
        raws.append(sc)
    sim = Simulator(load_config({"scenes": raws}), dtype=DT64)
    yc = [[] for _ in lams]
    for _ in range(300):
        sim.step(V4_DT)
        f = sim.batch.fluid
        for i in range(len(lams)):
            yc[i].append(float(f.x[f.scene == i, 1].mean()))
    ratios = [_rebound_ratio(y, V4_DT) for y in yc]
    report("V4", part="rebound", ratio_l0005=ratios[0], ratio_l005=ratios[1], ratio_l03=ratios[2],
           status=";".join(sim.status()))
    assert sim.status() == ["ok"] * 3, sim.status()
    assert all(0.0 <= r < 1.0 for r in ratios), ratios
    assert ratios[0] < ratios[1] < ratios[2], ratios


# ------------------------------------------------------------------ V6 (Fig. 11/12 smoke)
@pytest.mark.slow
def test_v6_stirring_smoke_stable_and_mixing():
    """V6 smoke, small: the stirring tank of benchmarks/lib/scenes.stir_scene (water | polymer columns, 10 rad/s
    fan, `ours`, η_p = 10 Pa s, C_f = 0.015 as Fig. 11/12) at s = 2 cm, dt = 1 ms, 0.4 s. Stable by the
    library's physics.md §B criteria with the benchmark's protocol thresholds (benchmarks/lib/scenes.stability; the energy
    criterion counts the fan's work), S(t) strictly decreasing at every 0.05 s sample, and below the same
    tank with the fan at rest, so the decrease is the stirring's and not only diffusion's. Measured (the
    0.26 m bar): S(0.4 s) = 0.657 stirred vs 0.757 still, no criterion tripped (max φ − 1 = 0.0064; speed
    bound 7.2 m/s)."""
    dt, T = 1e-3, 0.4
    bound = 2 * 10.0 * 0.13 + 1.5 * math.sqrt(2 * BS.G * 0.3) + 1.0  # tip speed ×2 + dam-break speed + 1
    raws = [BS.stir_scene("ours", dt=dt, t_end=T, s=0.02, C_f=0.015, omega=om, speed_bound=bound)
            for om in (10.0, 0.0)]
    raws[1]["name"] = "stir-still"
    sim = BS.make_sim(raws, "cpu", DT64)
    S = [BS.segregation_index(sim)]
    for k in range(1, int(round(T / dt)) + 1):
        sim.step(dt)
        if k % 50 == 0:
            S.append(BS.segregation_index(sim))
    S = np.array(S)
    verd = BS.verdicts(sim)
    report("V6", S_end_stirred=S[-1, 0], S_end_still=S[-1, 1], failed=";".join(verd[0]["failed"]) or "none",
           max_volume_error=verd[0]["max_volume_error"])
    assert verd[0]["stable"], verd[0]
    assert np.all(np.diff(S[:, 0]) < 0), S[:, 0]
    assert S[-1, 0] < S[-1, 1], S[-1]
