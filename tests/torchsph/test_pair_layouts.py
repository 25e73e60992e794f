"""The dense (N, K) neighbour matrices (issue 12) against the compacted pair lists: same physics.

Every registered method runs the same jittered scene with ``neighbors.layout: dense`` and ``edges``;
after 20 steps positions, velocities, α and C agree to 1e-10 relative in float64 (the layouts sum
the same pair terms in a different order, so they differ by round-off only; 1e-10 leaves room for
20 steps of growth of 1e-16 differences but not for a missing, duplicated or mis-weighted pair,
which changes v at the 1e-3 level). A periodic box checks the minimum image on (N, K, D) matrices,
and a compressed column checks that a rebuild needing more columns reallocates instead of
truncating.
"""
import copy

import pytest
import torch

from torchsph.methods import METHODS

from .scenes import make_sim, periodic_box
from .test_method_smoke import _tiny

TOL = 1e-10


def _run(raw, layout, steps=20, skin=0.25, jitter=0.2, seed=0, device="cpu"):
    raw = copy.deepcopy(raw)
    raw["neighbors"] = {"layout": layout, "skin": skin}
    raw.setdefault("solver", {})["stability"] = {"enabled": False}
    sim = make_sim(raw, device=device)
    g = torch.Generator().manual_seed(seed)
    x = sim.state.fluid.x
    noise = 2 * torch.rand(x.shape, generator=g, dtype=x.dtype) - 1
    sim.set_fluid(x=x + jitter * sim.layout.s * noise.to(x.device))
    for _ in range(steps):
        sim.step(sim.stable_dt())
    return sim


def _same(a, b):
    fa, fb = a.state.fluid, b.state.fluid
    for name in ("x", "v_phase", "alpha", "C"):
        ta, tb = getattr(fa, name), getattr(fb, name)
        scale = float(ta.abs().max()) or 1.0
        err = float((ta - tb).abs().max()) / scale
        assert err <= TOL, f"{name}: dense vs edges differ by {err:.3g} (relative) after {a.steps} steps"


@pytest.mark.parametrize("method", sorted(METHODS))
def test_dense_equals_edges(method, device):
    dense, edges = _run(_tiny(method), "dense", device=device), _run(_tiny(method), "edges", device=device)
    assert dense.pairs.pair_layout == "dense" and edges.pairs.pair_layout == "edges"
    moved = float((dense.state.fluid.v_phase).abs().max())
    assert moved > 1e-3, "the scene did not move"
    _same(dense, edges)


@pytest.mark.parametrize("skin", [0.0, 0.5])
def test_dense_equals_edges_periodic(skin):
    raw = periodic_box("dfsph_ev", 8, 8, 0.05, rho=1000.0, viscosity=0.01)
    dense, edges = _run(raw, "dense", skin=skin, jitter=0.3), _run(raw, "edges", skin=skin, jitter=0.3)
    assert float(dense.state.fluid.v.abs().max()) > 1e-6
    _same(dense, edges)


def test_overflow_reallocates_not_truncates():
    """A column compressed after the first build needs more neighbours than allocated: the matrices
    grow (reallocations counted) and the pairs stay exact."""
    raw = _tiny("dfsph_ev")
    raw["neighbors"] = {"layout": "dense", "skin": 0.0}
    sim = make_sim(raw)
    sim.step(sim.stable_dt())
    cap = list(sim.pairs.capacity)
    f = sim.state.fluid
    c = f.x.mean(0)
    sim.set_fluid(x=c + 0.6 * (f.x - c))  # 1/0.36 ≈ 2.8x the neighbours
    pairs = sim.pairs(sim.state)
    assert sim.pairs.capacity[0] > cap[0] and sim.pairs.reallocations >= 1
    from torchsph.neighbors import radius_pairs
    i, _ = radius_pairs(sim.state.fluid.x, sim.layout.h, sim.state.fluid.scene)
    assert torch.equal(pairs.ff.count(), torch.bincount(i, minlength=f.x.shape[0]))
    assert sim.pairs.pair_capacity[0] >= int(pairs.ff.count().max())


def test_packing_overflow_grows_and_repacks():
    """More pairs within h than packed columns (no rebuild): the overflow flag makes the builder widen the
    packed matrices and pack again; the pair count equals the exact radius search."""
    raw = _tiny("dfsph_ev")
    raw["neighbors"] = {"layout": "dense"}
    sim = make_sim(raw)
    sim.pairs(sim.state)
    sim.pairs.pair_capacity = [3, 2]  # far fewer columns than the ~12 neighbours
    before = sim.pairs.reallocations
    pairs = sim.pairs(sim.state)
    assert sim.pairs.reallocations > before and sim.pairs.pair_capacity[0] > 3
    from torchsph.neighbors import radius_pairs
    f = sim.state.fluid
    i, _ = radius_pairs(f.x, sim.layout.h, f.scene)
    assert torch.equal(pairs.ff.count(), torch.bincount(i, minlength=f.x.shape[0]))


@pytest.mark.parametrize("method", sorted(METHODS))
def test_dense_with_no_wall_neighbour(method, device):
    """A block in the air, farther than h from every wall: the fluid-boundary matrix has 0 columns. The dense
    layout used to crash there (``view(N, 0, -1)`` of an empty gather is ambiguous; found by Table 3's
    falling 3D blocks in the compiled step); now it steps, and matches the pair lists."""
    raw = _tiny(method)
    raw["fluids"] = [{"shape": "box", "min": [0.12, 0.2], "max": [0.24, 0.32], "alpha": [0.4, 0.6]}]
    dense, edges = (_run(raw, lay, steps=3, skin=0.0, jitter=0.0, device=device) for lay in ("dense", "edges"))
    assert float(dense.state.fluid.v_phase.abs().max()) > 1e-3  # it fell
    _same(dense, edges)
