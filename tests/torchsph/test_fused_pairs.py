"""The fused pair passes (torchsph._ext, issue 23) against the pure-PyTorch reference path: same physics.

Every registered method, and every option whose pair sums the fused path computes differently (stress form,
mobility, periodic axes, walls or none, a batch of scenes, the viscosity operators and laws, wall conditions,
the gradient correction, the divergence residual, warm starts, the transport limiters, 3D), runs the same
jittered scene with ``solver.pair_backend: fused`` and ``reference``. After 20 steps positions, velocities, α and
C agree to 1e-10 relative in float64: the two paths sum the same pair terms in a different order, so they differ
by round-off only (a missing, duplicated or mis-weighted pair changes v at the 1e-3 level).
"""
import copy
import warnings

import pytest
import torch

import torchsph._ext as ext
from torchsph.methods import METHODS
from torchsph.neighbors import radius_pairs

from .scenes import make_sim, mixture_box, periodic_box
from .test_method_smoke import _tiny

pytestmark = pytest.mark.skipif(not ext.available(), reason=f"C++ pair passes not built: {ext.unavailable_reason()}")

TOL = 1e-10


def _run(raw, backend, steps=20, jitter=0.2, seed=0, dtype=torch.float64):
    raw = copy.deepcopy(raw)
    for scene in raw.get("scenes", [raw]):
        scene.setdefault("solver", {})["stability"] = {"enabled": False}
        scene["solver"]["pair_backend"] = backend
    sim = make_sim(raw, dtype=dtype)
    g = torch.Generator().manual_seed(seed)
    x = sim.state.fluid.x
    noise = 2 * torch.rand(x.shape, generator=g, dtype=x.dtype) - 1
    sim.set_fluid(x=x + jitter * sim.layout.s * noise)
    for _ in range(steps):
        sim.step(sim.stable_dt())
    return sim


def _same(raw, tol=TOL, **kw):
    fused, ref = _run(raw, "fused", **kw), _run(raw, "reference", **kw)
    assert fused.pairs.pair_layout == "fused" and ref.pairs.pair_layout == "edges"
    moved = float(ref.state.fluid.v_phase.abs().max())
    assert moved > 1e-6, "the scene did not move"
    for name in ("x", "v_phase", "alpha", "C"):
        ta, tb = getattr(fused.state.fluid, name), getattr(ref.state.fluid, name)
        scale = float(tb.abs().max()) or 1.0
        err = float((ta - tb).abs().max()) / scale
        assert err <= tol, f"{name}: fused vs reference differ by {err:.3g} (relative) after {fused.steps} steps"
    return fused, ref


def _with(raw, **sections):
    raw = copy.deepcopy(raw)
    for sec, kv in sections.items():
        raw.setdefault(sec, {}).update(kv)
    return raw


@pytest.mark.parametrize("method", sorted(METHODS))
def test_fused_equals_reference(method):
    _same(_tiny(method))


@pytest.mark.parametrize("case", [
    ("ours", {"material": {"stress_form": "difference"}}),
    ("ours", {"solver": {"mobility_correction": False}}),
    ("imm", {"solver": {"mobility_correction": False}}),
    ("ours", {"solver": {"wall_bc": "slip"}}),
    ("ours", {"solver": {"grad_correction": True}}),
    ("ours", {"solver": {"visc_operator": "morris", "transport_limiter": "none"}}),
    ("ours", {"solver": {"transport_limiter": "imm_exclusion", "warm_start": True}}),
    ("ours", {"material": {"solvent_visc": "none", "bond_normalise": False, "ct_integrator": "split_exact"}}),
    ("imm", {"solver": {"div_pass": "imm_code", "visc_operator": "morris"}}),
    ("dfsph_ev", {"solver": {"visc_operator": "morris", "warm_start": True, "divergence_solve": False}}),
    ("dfsph_ev", {"viscosity": {"model": "cross", "eta_zero": 0.5, "eta_inf": 0.01, "cross_l": 0.1}}),
    ("dfsph_iv", {"solver": {"wall_bc": "slip", "visc_operator": "morris"}}),
], ids=lambda c: c if isinstance(c, str) else None)
def test_fused_equals_reference_options(case):
    method, over = case
    raw = _tiny(method)
    if "viscosity" in over:
        raw["viscosity"] = over.pop("viscosity")
    _same(_with(raw, **over))


@pytest.mark.parametrize("method", ["dfsph_ev", "ours"])
def test_fused_equals_reference_periodic_no_walls(method):
    raw = mixture_box(method, n=10) if method == "ours" else periodic_box(method, 8, 8, 0.05, rho=1000.0,
                                                                         viscosity=0.01)
    fused, _ = _same(raw, jitter=0.3)
    assert fused.walls.num == 0


def test_fused_equals_reference_batch_of_scenes():
    """Three scenes with different materials in one batch: pairs never cross scenes (the scene id is part of the
    cell key), per-scene convergence."""
    base = _tiny("ours")
    scenes = []
    for k, (cd, eta0) in enumerate([(0.5, 1.0), (0.9, 3.0), (0.2, 0.5)]):
        s = copy.deepcopy(base)
        s["name"] = f"s{k}"
        s["material"] = dict(s["material"], C_d0=cd, eta0=eta0, eta_max=2 * eta0)
        scenes.append(s)
    fused, ref = _same({"scenes": scenes})
    assert fused.num_scenes == 3


def test_fused_equals_reference_3d():
    s = 0.05
    raw = {"dim": 3, "method": "ours", "particle_radius": s / 2, "dt": 1e-3, "t_end": 0.1, "frame_dt": 0.01,
           "domain": {"min": [-0.1, -0.1, -0.1], "max": [0.4, 0.4, 0.4]},
           "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                      {"name": "polymer", "density": 1500.0, "viscosity": 0.5}],
           "material": {"C_d0": 0.5, "C_f": 0.01, "alpha0": 0.3, "beta0": 0.2, "eta0": 1.0, "eta_max": 2.0},
           "boundaries": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [0.3, 0.3, 0.3], "open_top": True}],
           "fluids": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [0.15, 0.2, 0.15], "alpha": [0.4, 0.6]}]}
    _same(raw, steps=8)
    _same(dict(raw, method="dfsph_ev", viscosity=0.05), steps=8)


def test_float32_close_to_reference():
    """float32: the same pairs, kernel and sums in float32; the two paths stay within float32 round-off growth."""
    fused, ref = (_run(_tiny("ours"), b, dtype=torch.float32) for b in ("fused", "reference"))
    err = float((fused.state.fluid.x - ref.state.fluid.x).abs().max())
    assert err < 1e-5 * float(ref.state.fluid.x.abs().max())


# ------------------------------------------------------------------------------ the pair search itself
@pytest.mark.parametrize("dim,periodic,k", [(2, None, 1), (2, None, 2), (2, (True, False), 2), (2, (True, True), 3),
                                            (3, None, 1), (3, (False, True, True), 1), (3, (True, True, True), 2)])
def test_cell_pairs_are_the_exact_pairs(dim, periodic, k):
    """cell_pairs finds exactly radius_pairs' pairs (fluid–fluid and fluid–wall, per scene, minimum image), and
    its φ, g and counts are the sums over them."""
    from torchsph._ext.ops import OPS
    from torchsph.kernels import cubic_spline, cubic_spline_grad
    from torchsph.neighbors import minimum_image

    g = torch.Generator().manual_seed(dim + k)
    L, h, n, m, S = 1.0, 0.23, 300, 80, 3
    x = L * torch.rand(n, dim, generator=g, dtype=torch.float64)
    bx = L * torch.rand(m, dim, generator=g, dtype=torch.float64)
    sc = torch.randint(0, S, (n,), generator=g)
    bs = torch.randint(0, S, (m,), generator=g)
    Vb = 0.001 + 0.001 * torch.rand(m, generator=g, dtype=torch.float64)
    per = list(periodic) if periodic else [False] * dim
    mask = sum(1 << d for d in range(dim) if per[d])
    V0 = 0.002
    fp, fc, fv, bp, bc, bv, phi, nn, gF, gB = OPS.cell_pairs(x, sc, bx, bs, Vb, None, h, V0, S, [0.0] * dim,
                                                             [L] * dim, mask, k)
    kw = dict(periodic=per, box_min=[0.0] * dim, box_max=[L] * dim) if periodic else {}
    allx = torch.cat([x, bx])
    i, j = radius_pairs(allx, h, torch.cat([sc, bs]), **kw)
    keep = i < n
    i, j = i[keep], j[keep]
    rows = torch.repeat_interleave(torch.arange(n), (fp[1:] - fp[:-1]).long())
    rows_b = torch.repeat_interleave(torch.arange(n), (bp[1:] - bp[:-1]).long())
    got = sorted(zip(rows.tolist(), fc.tolist())) + sorted(zip(rows_b.tolist(), (bc + n).tolist()))
    want = sorted(zip(i[j < n].tolist(), j[j < n].tolist())) + sorted(zip(i[j >= n].tolist(), j[j >= n].tolist()))
    assert got == want
    assert torch.equal(nn, torch.bincount(i, minlength=n))
    d = allx[i] - allx[j]
    if periodic:
        d = minimum_image(d, **kw)
    r = torch.linalg.vector_norm(d, dim=1)
    V = torch.where(j < n, torch.full_like(r, V0), torch.cat([torch.zeros(n, dtype=Vb.dtype), Vb])[j])
    phi_ref = V0 * float(cubic_spline(torch.zeros((), dtype=torch.float64), h, dim)) + \
        torch.zeros(n, dtype=r.dtype).index_add_(0, i, V * cubic_spline(r, h, dim))
    torch.testing.assert_close(phi, phi_ref, rtol=1e-12, atol=1e-12)
    gw = V.unsqueeze(1) * cubic_spline_grad(d, r, h, dim)
    torch.testing.assert_close(gF + gB, torch.zeros(n, dim, dtype=r.dtype).index_add_(0, i, gw), rtol=1e-12,
                               atol=1e-10)


def test_inactive_particles_never_pair():
    """The ``active`` hook (fixed-capacity emitters): inactive particles are neither targets nor sources."""
    from torchsph._ext.ops import OPS

    g = torch.Generator().manual_seed(1)
    x = torch.rand(200, 2, generator=g, dtype=torch.float64)
    active = torch.rand(200, generator=g) > 0.3
    sc = torch.zeros(200, dtype=torch.long)
    e = torch.zeros(0, 2, dtype=torch.float64)
    fp, fc, *_ = OPS.cell_pairs(x, sc, e, sc[:0], e[:, 0], active, 0.15, 1e-3, 1, [0.0, 0.0], [0.0, 0.0], 0, 2)
    counts = (fp[1:] - fp[:-1]).long()
    assert int(counts[~active].sum()) == 0
    assert bool(active[fc.long()].all())
    ia = torch.nonzero(active).squeeze(1)
    i, _ = radius_pairs(x[ia], 0.15)
    assert torch.equal(counts[ia], torch.bincount(i, minlength=ia.numel()))


# ------------------------------------------------------------------------------ contracts of the fused path
def test_default_is_fused_and_reference_stays_reachable(monkeypatch):
    raw = _tiny("dfsph_ev")
    assert make_sim(raw).pairs.pair_layout == "fused"
    monkeypatch.setenv("TORCHSPH_PAIR_BACKEND", "reference")
    assert make_sim(raw).pairs.pair_layout == "edges"
    monkeypatch.delenv("TORCHSPH_PAIR_BACKEND")
    assert make_sim(_with(raw, neighbors={"layout": "dense"})).pairs.pair_layout == "dense"
    assert make_sim(_with(raw, solver={"compile": "on"})).pairs.pair_layout == "dense"


def test_without_the_extension_auto_warns_once_and_fused_is_an_error(monkeypatch):
    """A fresh clone without a compiler: ``auto`` runs the reference path after one warning; ``fused`` says why
    it cannot run."""
    monkeypatch.setattr(ext, "_STATE", {"ok": False, "why": "ImportError: no _C"})
    raw = _tiny("dfsph_ev")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = make_sim(raw, quiet=False)
        b = make_sim(raw, quiet=False)
    assert a.pairs.pair_layout == "edges" and b.pairs.pair_layout == "edges"
    msgs = [str(m.message) for m in w if "pure-PyTorch pair path" in str(m.message)]
    assert len(msgs) == 1 and "no _C" in msgs[0]
    with pytest.raises(ValueError, match="pair_backend: fused cannot run here.*not built"):
        make_sim(_with(raw, solver={"pair_backend": "fused"}))


def test_inputs_that_require_grad_take_the_reference_path():
    """The passes are forward-only: a velocity that requires grad gets the reference operators, so the result is
    differentiable and equals the fused forward value."""
    from torchsph.viscoelastic import velocity_gradient

    sim = _run(_tiny("ours"), "fused", steps=2)
    pairs = sim.geometry()
    f = sim.state.fluid
    v = f.v.clone().requires_grad_(True)
    vb, Vb = sim.state.boundary.v, sim.walls.volume
    L = velocity_gradient(pairs.ff, pairs.fb, v, vb, sim.layout.V0, Vb)
    assert L.requires_grad
    L.sum().backward()
    assert v.grad is not None and torch.isfinite(v.grad).all()
    with torch.no_grad():
        L0 = velocity_gradient(pairs.ff, pairs.fb, f.v, vb, sim.layout.V0, Vb)
    torch.testing.assert_close(L.detach(), L0, rtol=1e-12, atol=1e-12)


def test_ops_have_fake_implementations_and_compile_as_one_op():
    """torch.compile (fullgraph) traces a fused pass as one op next to elementwise code."""
    from torchsph._ext.ops import OPS

    sim = _run(_tiny("dfsph_ev"), "fused", steps=1)
    ff = sim.geometry().ff
    p = torch.rand(ff.n, dtype=torch.float64)

    def f(ptr, col, val, p):
        return 2.0 * OPS.csr_matvec(ptr, col, val, p) + 1.0

    torch.library.opcheck(torch.ops.torchsph_ext.csr_matvec.default, (ff.ptr, ff.col, ff.val, p),
                          test_utils=("test_schema", "test_faketensor"))
    out = torch.compile(f, fullgraph=True, backend="eager")(ff.ptr, ff.col, ff.val, p)
    torch.testing.assert_close(out, f(ff.ptr, ff.col, ff.val, p))



def test_artificial_stress_hook_adds_the_pair_term():
    """The hook for the artificial-stress pair term: ``artificial=(R, n, 1/W(Δp))`` adds
    Σ_j V0 (W_ij/W(Δp))^n (R_i + R_j)·∇W_ij to the symmetric stress divergence, summed over the reference pairs here."""
    from torchsph._ext import passes
    from torchsph.kernels import cubic_spline
    from torchsph.sph import matvec

    sim = _run(_tiny("ours"), "fused", steps=3)
    pairs = sim.geometry()
    ff, fb = pairs.ff, pairs.fb
    n, D = sim.state.fluid.x.shape
    g = torch.Generator().manual_seed(3)
    sigma, R = (torch.randn(n, D, D, generator=g, dtype=torch.float64) for _ in range(2))
    sigma, R = sigma + sigma.transpose(1, 2), R + R.transpose(1, 2)
    V0, Vb, h = sim.layout.V0, sim.walls.volume, sim.layout.h
    inv = 1.0 / float(cubic_spline(torch.tensor(sim.layout.s, dtype=torch.float64), h, D))
    base = passes.stress_divergence(ff, fb, sigma, V0, Vb)
    got = passes.stress_divergence(ff, fb, sigma, V0, Vb, artificial=(R, 4.0, inv))
    p = ff.pairs()
    f = float(V0) * (p.W * inv) ** 4
    want = p.sum(f.unsqueeze(-1) * matvec(p.at_i(R) + p.at_j(R), p.gradW))
    assert float(want.abs().max()) > 0
    torch.testing.assert_close(got - base, want, rtol=1e-10, atol=1e-10 * float(want.abs().max()))
    with pytest.raises(NotImplementedError, match="symmetric form"):
        passes.stress_divergence(ff, fb, sigma, V0, Vb, form="difference", artificial=(R, 4.0, inv))


def test_artificial_stress_runs_on_the_reference_path():
    """``material.artificial_stress`` is not in the fused passes: ``auto`` takes the reference path for such a
    batch (the term is then computed, not silently dropped), and ``fused`` refuses it with one line."""
    raw = _with(_tiny("ours"), material={"artificial_stress": True})
    assert make_sim(raw).pairs.pair_layout == "edges"
    assert make_sim(_tiny("ours")).pairs.pair_layout == "fused"
    with pytest.raises(ValueError, match="artificial_stress is not in the fused passes"):
        make_sim(_with(raw, solver={"pair_backend": "fused"}))


@pytest.mark.parametrize("method", ["ours", "dfsph_ev"])
def test_a_batch_with_an_emitter_runs_fused_and_equals_the_reference_path(method):
    """An emitter batch (fixed-capacity slots, an active mask) takes the fused path: its inactive slots are in no
    pair (``cell_pairs``' active hook), the per-scene means divide by the active counts, and the stability figures
    are the masked ones. float64, fixed dt, 150 steps with layers placed all along and the nozzle holding them:
    the same fluid as the reference path to round-off, the same layers and the same verdict."""
    from .test_emitter import jet

    from torchsph.config import load_config
    from torchsph.simulate import Simulator

    raw = jet(method, dt=0.001, t_end=0.16, phases=[{"name": "water", "density": 1000.0, "viscosity": 0.02},
                                                   {"name": "polymer", "density": 1000.0, "viscosity": 1.0}]
              if method == "ours" else None)
    if raw["phases"] is None:
        raw.pop("phases")
    sims = {}
    for backend in ("fused", "reference"):
        r = copy.deepcopy(raw)
        r.setdefault("solver", {})["pair_backend"] = backend
        sims[backend] = Simulator(load_config(r), dtype=torch.float64)
        for _ in range(150):
            sims[backend].step(0.001)
    fu, ref = sims["fused"], sims["reference"]
    assert fu.pairs.pair_layout == "fused" and ref.pairs.pair_layout == "edges"
    assert fu.emitters.layers == ref.emitters.layers and fu.emitters.layers[0] >= 7  # 1 m/s × 0.15 s / s
    assert torch.equal(fu.state.fluid.active, ref.state.fluid.active)
    act = ref.state.fluid.active
    assert int(act.sum()) >= 28 and float(ref.state.fluid.v_phase[act].abs().max()) > 0.5
    for name in ("x", "v_phase", "alpha", "C"):
        ta, tb = getattr(fu.state.fluid, name), getattr(ref.state.fluid, name)
        scale = float(tb.abs().max()) or 1.0
        err = float((ta - tb).abs().max()) / scale
        assert err <= TOL, f"{name}: fused vs reference differ by {err:.3g} (relative)"
    assert fu.status() == ref.status() == ["ok"]
