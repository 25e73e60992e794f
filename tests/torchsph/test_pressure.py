"""VFSPH pressure solver: factor exactness (U9), convergence (I1), the converged pressure (Step 5), pair sums."""
import math

import pytest
import torch

from torchsph.pressure import PairOperator, dfsph_factor, solve_divergence, solve_incompressibility
from torchsph.simulate import Simulator
from torchsph.sph import scatter_sum

from ..helpers import resolved, tank_scene
from ..measure import report
from .scenes import DT, compressed_block, factor, fluid, make_sim


def _sim(raw, dtype=torch.float64):
    return Simulator(resolved(raw), dtype=dtype)


def _jitter(sim, amount, seed=0):
    g = torch.Generator().manual_seed(seed)
    f = sim.state.fluid
    f.x = f.x + amount * sim.layout.s * (2 * torch.rand(f.x.shape, generator=g, dtype=f.x.dtype) - 1)


@pytest.mark.parametrize("mobility", [False, True])
def test_u9_factor_removes_isolated_residual(mobility):
    """physics.md U9: one Jacobi update of p_i alone removes the predicted residual at i (1e-12)."""
    sim = _sim(tank_scene(nx=10, ny=8, phases=[{"name": "water", "density": 1000.0},
                                                {"name": "heavy", "density": 2000.0}]))
    _jitter(sim, 0.2)
    g = torch.Generator().manual_seed(1)
    f = sim.state.fluid
    a1 = torch.rand(f.x.shape[0], generator=g, dtype=torch.float64)
    f.alpha = torch.stack([1 - a1, a1], 1)
    geo = sim.geometry()
    rho0 = sim.params.rho0[f.scene]
    rho = (f.alpha * rho0).sum(1)
    if mobility:
        Cd = 0.3
        fk = Cd + (1 - Cd) * rho.unsqueeze(1) / rho0
        zeta = (f.alpha * fk).sum(1)
        assert float(zeta.min()) >= 1.0 - 1e-12
    else:
        zeta = torch.ones_like(rho)
    op = geo.op
    A = dfsph_factor(op, rho, zeta)
    dt = 1e-3
    V0 = sim.layout.V0
    u = 0.01 * torch.randn(f.x.shape, generator=g, dtype=torch.float64)
    vb_term = op.boundary_velocity_term(sim.state.boundary.v)
    D0 = op.divergence(u, vb_term)
    # an interior particle and one next to the floor
    y = f.x[:, 1]
    for idx in (int(torch.argmin((f.x[:, 0] - 0.25).abs() + (y - 0.2).abs())), int(torch.argmin(y))):
        r_i = 1e-3
        p = torch.zeros_like(rho)
        p[idx] = r_i / (dt * dt * V0 * A[idx])
        a = -op.pressure_sum(p) / rho.unsqueeze(1)
        u1 = u + dt * zeta.unsqueeze(1) * a
        D1 = op.divergence(u1, vb_term)
        change = dt * (D1[idx] - D0[idx])
        report("U9", mobility=mobility, particle=idx, rel_residual_left=abs(float(change) + r_i) / r_i)
        assert abs(float(change) + r_i) <= 1e-12 * r_i


@pytest.mark.parametrize("layout", ["edges", "dense"])
def test_pair_sums_match_definitions(layout):
    """The pressure operator's sums (CSR products for edges, gathers for the dense (N, K) layout) equal
    the explicit pair sums written with index_add_ over an exact radius-h pair list (architecture.md §4)."""
    raw = tank_scene(nx=12, ny=10)
    raw["neighbors"] = {"layout": layout}
    sim = _sim(raw)
    _jitter(sim, 0.3)
    geo = sim.geometry()
    g = torch.Generator().manual_seed(3)
    N = sim.state.fluid.x.shape[0]
    p = torch.rand(N, generator=g, dtype=torch.float64)
    u = torch.randn(N, 2, generator=g, dtype=torch.float64)
    vb = torch.randn(sim.walls.num, 2, generator=g, dtype=torch.float64)
    # references from exact pair lists of radius h (independent of the Verlet skin and the layout)
    x, bx, h, V0 = sim.state.fluid.x, sim.state.boundary.x, sim.layout.h, sim.layout.V0
    from torchsph.kernels import cubic_spline_grad
    from torchsph.neighbors import radius_pairs
    i, j = radius_pairs(torch.cat([x, bx]), h, torch.cat([sim.state.fluid.scene, sim.walls.scene]))
    keep = i < N
    i, j = i[keep], j[keep]
    isf = j < N
    fi, fj, bi, bj = i[isf], j[isf], i[~isf], j[~isf] - N
    xf, xb = x[fi] - x[fj], x[bi] - bx[bj]
    gf = cubic_spline_grad(xf, xf.norm(dim=1), h, 2)
    gb = cubic_spline_grad(xb, xb.norm(dim=1), h, 2)
    Vb = sim.walls.volume
    P_ref = scatter_sum(V0 * (p[fi] + p[fj]).unsqueeze(1) * gf, fi, N) + \
        scatter_sum(Vb[bj].unsqueeze(1) * p[bi].unsqueeze(1) * gb, bi, N)
    torch.testing.assert_close(geo.op.pressure_sum(p), P_ref, rtol=1e-12, atol=1e-9)
    D_ref = scatter_sum(V0 * ((u[fi] - u[fj]) * gf).sum(1), fi, N) + \
        scatter_sum(Vb[bj] * ((u[bi] - vb[bj]) * gb).sum(1), bi, N)
    t = geo.op.boundary_velocity_term(vb)
    torch.testing.assert_close(geo.op.divergence(u, t), D_ref, rtol=1e-12, atol=1e-9)
    nn = torch.bincount(fi, minlength=N) + torch.bincount(bi, minlength=N)
    assert torch.equal(geo.n_neighbors, nn)


def test_i1_compressed_block_converges():
    """physics.md I1: a block compressed to φ_max ≈ 1.10 converges to mean (φ−1+dtD)+ ≤ 1e-4 in ≤ 100 iterations."""
    sim = compressed_block()
    f = sim.state.fluid
    geo = sim.geometry()
    assert float(geo.phi.max()) > 1.05
    rho = (f.alpha * sim.params.rho0[f.scene]).sum(1)
    zeta = torch.ones_like(rho)
    A = dfsph_factor(geo.op, rho, zeta)
    u = torch.zeros_like(f.x)
    u1, a, P, info = solve_incompressibility(geo.op, geo.phi, u, sim.state.boundary.v, 1e-3, A, rho, zeta,
                                             geo.scene, 1, geo.counts, 1e-4, 2, 1000)
    # the cap raised to 1000, so "within 100" can fail (issue 15: "<= 100" with a cap of 100 could not)
    D_ = geo.op.divergence(u1, geo.op.boundary_velocity_term(sim.state.boundary.v))
    report("I1", part="incompressibility", phi_max=geo.phi.max(), mean_excess0=(geo.phi - 1).clamp_min(0).mean(),
           iterations=int(info.iterations[0]), final=(geo.phi - 1 + 1e-3 * D_).clamp_min(0).mean())
    assert int(info.iterations[0]) < 100 and not bool(info.capped[0])
    assert float(info.error[0]) <= 1e-4
    D = geo.op.divergence(u1, geo.op.boundary_velocity_term(sim.state.boundary.v))
    assert float((geo.phi - 1 + 1e-3 * D).clamp_min(0).mean()) <= 1e-4
    # the converged pressure decompresses the block: positive somewhere, and the corrected velocity field
    # diverges on average (P >= 0 everywhere holds by construction, p = max(r, 0)/(dt² V0 A), so it is not
    # asserted)
    assert float(P.max()) > 0.0 and float(D.mean()) < 0.0


def _poisson_max(a: float, b: float, terms: int = 20) -> float:
    """max of u with ∇²u = −1 in an a × b rectangle, u = 0 on its edges (the series of the torsion function)."""
    series = sum((-1) ** k / ((2 * k + 1) ** 3 * math.cosh((2 * k + 1) * math.pi * b / (2 * a))) for k in range(terms))
    return a * a / 8 - 4 * a * a / math.pi ** 3 * series


def test_converged_pressure_solves_the_pressure_poisson_equation():
    """physics.md Step 5 on the I1 block (one pass from rest, dt = 1 ms): where the pass removes the compression,
    φ − 1 + dt D(u) = 0 with u = −dt ∇P/ρ, i.e. the pressure Poisson equation ∇²P = −ρ (φ − 1)/dt² with P = 0
    at the free surface and ∂P/∂n = 0 on the rigid floor. For the block's uniform compression δ = φ_max − 1 in a
    region of width a = 10 s' and height L = 9.5 s' + s/2 (s' = s/sqrt(1.1), the free surface s'/2 beyond the
    outer particles; the floor face at y = 0), the floor mirrored, the continuum maximum is
    ρ δ/dt² · u_max(a, 2L), u_max of the torsion problem. Measured P_max/that = 1.045 (the SPH Laplacian and the
    softer compression of the surface rows); within 10 %. A factor-2 error in the pressure force passes every
    other I1 assertion (it only doubles the iterations, 41 → 84) but not this one (ratio 2.10).

    The clamp r = max(φ − 1 + dt D, 0) binds here (issue 15): the block's free-surface particles start
    under-dense (φ − 1 down to −0.179) and stay so at convergence (min φ − 1 + dt D = −0.161); they carry no
    pressure, every compressed particle does."""
    sim = compressed_block()
    f = sim.state.fluid
    geo = sim.geometry()
    rho = (f.alpha * sim.params.rho0[f.scene]).sum(1)
    zeta = torch.ones_like(rho)
    A = dfsph_factor(geo.op, rho, zeta)
    u = torch.zeros_like(f.x)
    vb = sim.state.boundary.v
    dt = 1e-3
    u1, a, P, info = solve_incompressibility(geo.op, geo.phi, u, vb, dt, A, rho, zeta,
                                             geo.scene, 1, geo.counts, 1e-4, 2, 1000)
    assert not bool(info.capped[0])
    raw_final = geo.phi - 1 + dt * geo.op.divergence(u1, geo.op.boundary_velocity_term(vb))
    assert float((geo.phi - 1).min()) < -0.05 and float(raw_final.min()) < -0.05  # the clamp binds
    s1 = 0.05 / math.sqrt(1.10)
    delta = float(geo.phi.max()) - 1.0
    P_ppe = 1000.0 * delta / dt ** 2 * _poisson_max(10 * s1, 2 * (0.025 + 9.5 * s1))
    report("I1", part="pressure_poisson", P_min=P.min(), P_max=P.max(), P_ppe=P_ppe, ratio=float(P.max()) / P_ppe,
           min_phi_minus_1=(geo.phi - 1).min(), min_final_residual_unclamped=raw_final.min())
    assert abs(float(P.max()) / P_ppe - 1.0) <= 0.10, (float(P.max()), P_ppe)
    assert bool((P[geo.phi > 1.0 + 1e-6] > 0).all())


def test_i1_incompressibility_converges_below_the_cap():
    """I1 as specified: mean (φ − 1 + dt D)+ ≤ 1e-4 reached in fewer than 100 iterations (not "≤ 100" with a
    cap of 100, which cannot fail), and the solver does not report hitting the cap. Measured: φ_max = 1.101,
    mean (φ − 1)+ = 0.070, 41 iterations (prototype 42), final 8.7e-5. The pressure also pushes the block
    apart (the predicted divergence is negative on average), instead of asserting P ≥ 0 (true by construction:
    p = r/(dt² V0 A) with r = max(·, 0))."""
    sim = compressed_block()
    g = sim.geometry()
    assert abs(float(g.phi.max()) - 1.10) <= 0.01
    u = torch.zeros_like(fluid(sim).x)
    vb = sim.state.boundary.v
    rho, A = factor(sim, g)
    u1, a, P, info = solve_incompressibility(g.op, g.phi, u, vb, 1e-3, A, rho, torch.ones_like(rho), g.scene,
                                             1, g.counts, 1e-4, 2, 100)
    assert int(info.iterations[0]) < 100 and not bool(info.capped[0]), int(info.iterations[0])
    D = g.op.divergence(u1, g.op.boundary_velocity_term(vb))
    assert float((g.phi - 1 + 1e-3 * D).clamp_min(0).mean()) <= 1e-4
    assert float(D.mean()) < 0 and float(P.max()) > 0


def test_i1_divergence_pass_reaches_tolerance_on_a_random_field():
    """I1's second part: the divergence pass on a random divergent velocity field reaches mean (dt D)+ ≤ 1e-3
    (over particles with n_i ≥ n_min, where the residual is defined). Random field of 5 m/s: initial mean
    2.2e-2, measured 8.8e-4 after 5 iterations."""
    sim = make_sim(tank_scene(nx=10, ny=10, eta=0.0))
    g = sim.geometry()
    u = 5.0 * torch.randn(fluid(sim).x.shape, generator=torch.Generator().manual_seed(0), dtype=DT)
    vb = sim.state.boundary.v
    dt = 1e-3
    ok = g.n_neighbors >= 7

    def resid(v):
        D = g.op.divergence(v, g.op.boundary_velocity_term(vb))
        return torch.where(ok, (dt * D).clamp_min(0), torch.zeros_like(D))
    assert float(resid(u).mean()) > 1e-2
    rho, A = factor(sim, g)
    u1, a, P, info = solve_divergence(g.op, u, vb, dt, A, rho, torch.ones_like(rho), g.n_neighbors, 7,
                                      g.scene, 1, g.counts, 1e-3, 1, 100)
    report("I1", part="divergence", initial=resid(u).mean(), final=resid(u1).mean(), iterations=int(info.iterations[0]))
    assert not bool(info.capped[0]) and int(info.iterations[0]) > 1
    assert float(resid(u1).mean()) <= 1e-3


def test_volume_ratio_lattice_calibrated():
    """Interior particles of a calibrated 2D lattice have φ = 1 (physics.md §0), walls give φ ≈ 1.0009 at most."""
    sim = _sim(tank_scene(nx=12, ny=12))
    geo = sim.geometry()
    f = sim.state.fluid
    interior = (f.x[:, 0] > 0.15) & (f.x[:, 0] < 0.45) & (f.x[:, 1] > 0.15) & (f.x[:, 1] < 0.45)
    torch.testing.assert_close(geo.phi[interior], torch.ones_like(geo.phi[interior]), rtol=0, atol=1e-12)
    assert float(geo.phi.max()) < 1.0 + 1e-3


def test_operator_of_a_particle_without_fluid_neighbours():
    """Edge layout without fluid–fluid pairs (a lone particle above a floor): the fluid sums are 0, so the
    pressure sum is p_i Σ_b V_b ∇W_ib and the divergence Σ_b V_b (u_i − v_b)·∇W_ib (references written out)."""
    from torchsph.kernels import cubic_spline_grad
    from torchsph.sph import make_pairs

    h, V0 = 0.1, 0.0025
    x = torch.tensor([[0.02, 0.06]], dtype=torch.float64)
    bx = torch.tensor([[-0.05, 0.0], [0.0, 0.0], [0.05, 0.0], [0.2, 0.0]], dtype=torch.float64)
    Vb = torch.tensor([0.002, 0.003, 0.0025, 0.001], dtype=torch.float64)
    none = torch.zeros(0, dtype=torch.long)
    ff = make_pairs(none, none, x, x, 1, h, 2)
    fb = make_pairs(torch.zeros(4, dtype=torch.long), torch.arange(4), x, bx, 1, h, 2, cutoff=h)
    assert ff.num_edges == 0 and fb.num_edges == 3
    op = PairOperator(ff, fb, V0, Vb)
    dx = x - bx[:3]
    gB = (Vb[:3, None] * cubic_spline_grad(dx, dx.norm(dim=1), h, 2)).sum(0)
    p = torch.tensor([250.0], dtype=torch.float64)
    torch.testing.assert_close(op.pressure_sum(p), p[:, None] * gB, rtol=1e-14, atol=0)
    u = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    vb = torch.tensor([[0.0, 0.1], [0.1, 0.0], [0.0, 0.0], [5.0, 5.0]], dtype=torch.float64)
    gW = cubic_spline_grad(dx, dx.norm(dim=1), h, 2)
    D_ref = (Vb[:3] * ((u - vb[:3]) * gW).sum(1)).sum().reshape(1)
    torch.testing.assert_close(op.divergence(u, op.boundary_velocity_term(vb)), D_ref, rtol=1e-14, atol=1e-18)
