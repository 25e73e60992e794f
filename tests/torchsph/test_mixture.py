"""Mixture model: physics.md §2, §3.3b, Step 6 and §D.4 U21, U22 (lite), U23, U24."""
import math

import pytest
import torch

from torchsph import mixture as mx
from torchsph.viscosity import xu2023
from torchsph.viscoelastic import polymer_stress, stress_divergence

from ..helpers import brute_pairs, lattice, make_wrap
from ..measure import report

DT = torch.float64


# ------------------------------------------------------------------ helpers


def periodic_box(n=12, s=0.05, dim=2, jitter=0.0, seed=0):
    x = lattice([n] * dim, s, dim)
    if jitter:
        gen = torch.Generator().manual_seed(seed)
        x = x + (torch.rand(x.shape, generator=gen, dtype=DT) - 0.5) * 2 * jitter * s
    wrap = make_wrap([n * s] * dim, [True] * dim)
    return x, brute_pairs(x, x, 2 * s, dim, wrap)


def random_alpha(N, K, gen, lo=0.2, hi=0.8):
    if K == 2:
        a2 = lo + (hi - lo) * torch.rand(N, generator=gen, dtype=DT)
        return torch.stack([1 - a2, a2], -1)
    a = torch.rand(N, K, generator=gen, dtype=DT) + 0.1
    return a / a.sum(-1, keepdim=True)


# ------------------------------------------------------------------ U21
def test_u21_distribution_identities():
    gen = torch.Generator().manual_seed(0)
    N, K = 500, 2
    alpha = random_alpha(N, K, gen, 0.0, 1.0)
    rho0 = 500 + 2500 * torch.rand(N, K, generator=gen, dtype=DT)
    Cd = torch.rand(N, generator=gen, dtype=DT)
    a = torch.randn(N, 3, generator=gen, dtype=DT)
    rb = mx.mixture_density(alpha, rho0)
    f = mx.distribution_factor(alpha, rho0, Cd)
    Ml_ = (alpha * rho0 * f - alpha * rb[:, None])[..., None] * a[:, None]
    report("U21", mass_rel_err=(((alpha * rho0 * f).sum(-1) - rb) / rb).abs().max(),
           sum_Ml_rel=(Ml_.sum(1).abs() / (rb * a.norm(dim=-1))[:, None]).max(),
           zeta_min=mx.mobility(alpha, f).min())
    assert torch.allclose((alpha * rho0 * f).sum(-1), rb, rtol=1e-13, atol=0)
    zeta = mx.mobility(alpha, f)
    assert torch.all(zeta >= 1 - 1e-14)
    # interphase momentum M_k^l = α_k ρ_k f_k a − α_k ρ̄ a = C_d α_k a (ρ_k − ρ̄), Σ_k M_k^l = 0
    Ml = (alpha * rho0 * f - alpha * rb[:, None])[..., None] * a[:, None]
    ref = (Cd[:, None] * alpha * (rho0 - rb[:, None]))[..., None] * a[:, None]
    scale = (rb * a.norm(dim=-1))[:, None, None]
    assert ((Ml - ref).abs() <= 1e-12 * scale).all()
    assert (Ml.sum(1).abs() <= 1e-12 * scale[:, 0]).all()
    # limits
    assert torch.all(mx.distribution_factor(alpha, rho0, 1.0) == 1.0)
    f0 = mx.distribution_factor(alpha, rho0, 0.0)
    assert torch.allclose(f0, rb[:, None] / rho0, rtol=1e-15)
    # (K,) densities broadcast; K = 3 works
    al3 = random_alpha(N, 3, gen)
    f3 = mx.distribution_factor(al3, torch.tensor([900.0, 1000.0, 2500.0], dtype=DT), Cd)
    assert f3.shape == (N, 3)


def test_mixture_velocity_drift_density():
    gen = torch.Generator().manual_seed(1)
    N, K, D = 50, 3, 2
    alpha = random_alpha(N, K, gen)
    v = torch.randn(N, K, D, generator=gen, dtype=DT)
    vb = mx.mixture_velocity(alpha, v)
    vd = mx.drift_velocity(v, vb)
    assert (torch.einsum("nk,nkd->nd", alpha, vd).abs() < 1e-14).all()
    rho = torch.tensor([1000.0, 2000.0, 500.0], dtype=DT)
    assert torch.allclose(mx.mixture_density(alpha, rho), alpha @ rho)
    # distribute: v̄ changes by ζ a dt (A14), mass-weighted momentum by ρ̄ a dt
    f = mx.distribution_factor(alpha, rho, 0.3)
    a = torch.randn(N, D, generator=gen, dtype=DT)
    v2 = mx.distribute(v, a, f, 0.01)
    dvb = mx.mixture_velocity(alpha, v2) - vb
    assert torch.allclose(dvb, 0.01 * mx.mobility(alpha, f)[:, None] * a, atol=1e-14)
    assert torch.allclose(torch.einsum("nk,k,nkd->nd", alpha, rho, v2 - v),
                          0.01 * mx.mixture_density(alpha, rho)[:, None] * a, atol=1e-11)


# ------------------------------------------------------------------ U22-lite momentum
def test_u22_lite_momentum_of_distributed_pair_forces():
    x, p = periodic_box(12, 0.05, 2, jitter=0.2, seed=3)
    N, D, V0, dt = x.shape[0], 2, 0.05 ** 2, 1e-3
    gen = torch.Generator().manual_seed(5)
    alpha = random_alpha(N, 2, gen)
    rho = torch.tensor([1000.0, 2000.0], dtype=DT)
    rb = mx.mixture_density(alpha, rho)
    m = rb * V0
    v = 1e-2 * torch.randn(N, 2, D, generator=gen, dtype=DT)

    def P(vp):
        return V0 * torch.einsum("nk,k,nkd->d", alpha, rho, vp)

    # polymer stress force (random C near I) and a pressure-like force, both antisymmetric pairs
    B = torch.randn(N, D, D, generator=gen, dtype=DT)
    C = torch.eye(D, dtype=DT) + 0.05 * (B @ B.transpose(-1, -2))
    sig = polymer_stress(C, alpha[:, 1], 6.0, 0.006)
    pr = 1e3 * torch.rand(N, generator=gen, dtype=DT)
    fp = -torch.zeros(N, D, dtype=DT).index_add_(
        0, p.i, V0 * (pr[p.i] + pr[p.j])[:, None] * p.gradW)
    for M in (stress_divergence(p, None, sig, V0), fp):
        a = M / rb[:, None]
        for Cd in (torch.rand(N, generator=gen, dtype=DT), torch.ones(N, dtype=DT)):
            f = mx.distribution_factor(alpha, rho, Cd)
            v2 = mx.distribute(v, a, f, dt)
            dP = P(v2) - P(v)
            scale = (m[:, None] * (v2 - v).norm(dim=-1)).sum()
            assert torch.allclose(dP, (m[:, None] * a * dt).sum(0), atol=1e-12 * scale)
            assert dP.abs().max() <= 1e-12 * scale
    # solvent viscosity with C_d = 1 is antisymmetric too
    vb = mx.mixture_velocity(alpha, v)
    acc = xu2023.solvent_viscosity_accel(p, None, v, vb, None, rb, 1.0, 0.5, V0, dim=D)
    dP = V0 * torch.einsum("nk,k,nkd->d", alpha, rho, acc)
    assert dP.abs().max() <= 1e-12 * (V0 * rb[:, None] * acc.norm(dim=-1)).sum()


# ------------------------------------------------------------------ solvent / phase viscosity
def test_solvent_viscosity_forms():
    x, p = periodic_box(10, 0.05, 2)
    N, D, V0 = x.shape[0], 2, 0.05 ** 2
    gen = torch.Generator().manual_seed(7)
    alpha = random_alpha(N, 2, gen)
    rho = torch.tensor([1000.0, 2000.0], dtype=DT)
    rb = mx.mixture_density(alpha, rho)
    k = 2 * math.pi / 0.5
    vbar = torch.stack([torch.sin(k * x[:, 1]), torch.zeros(N, dtype=DT)], -1)
    v = vbar[:, None].repeat(1, 2, 1)
    a = xu2023.solvent_viscosity_accel(p, None, v, vbar, None, rb, 0.3, 2.0, V0, dim=D)
    # zero drift: every phase gets (η/ρ̄) ∇²v̄, which opposes the shear wave
    assert torch.allclose(a[:, 0], a[:, 1], atol=1e-12)
    assert (a[:, 0] * vbar).sum() < 0
    ak = xu2023.solvent_viscosity_accel(p, None, v, vbar, None, rb, 0.3, 2.0, V0, dim=D,
                                    viscosity_units="kinematic")
    assert torch.allclose(ak, a * rb[:, None, None], rtol=1e-12)
    # drift only (uniform v̄): the (1 − C_d) term drags each phase against its drift
    vd = torch.randn(N, 2, D, generator=gen, dtype=DT)
    vd = vd - mx.mixture_velocity(alpha, vd)[:, None]
    vbar0 = torch.zeros(N, D, dtype=DT)
    ad = xu2023.solvent_viscosity_accel(p, None, vd, vbar0, None, rb, 0.2, 2.0, V0, dim=D)
    assert torch.all((ad * vd).sum(-1) < 0)
    assert torch.all(xu2023.solvent_viscosity_accel(p, None, vd, vbar0, None, rb, 1.0, 2.0, V0, dim=D) == 0)
    # IMM phase viscosity equals the solvent form when ν_k = μ_k/ρ_k is the same for all phases
    nu = 1e-3
    aimm = xu2023.phase_viscosity_accel(p, None, vd, vbar0, None, rho, nu * rho, 0.2, V0, dim=D)
    asol = xu2023.solvent_viscosity_accel(p, None, vd, vbar0, None, rb, 0.2, nu, V0, dim=D,
                                      viscosity_units="kinematic")
    assert torch.allclose(aimm, asol, rtol=1e-12, atol=1e-15)
    # different μ_k: each phase scaled by its own ν_k
    mu = torch.tensor([0.01, 10.0], dtype=DT)
    aimm = xu2023.phase_viscosity_accel(p, None, v, vbar, None, rho, mu, 0.2, V0, dim=D)
    base = xu2023.solvent_viscosity_accel(p, None, v, vbar, None, rb, 0.2, 1.0, V0, dim=D,
                                      viscosity_units="kinematic")
    assert torch.allclose(aimm, base * (mu / rho)[None, :, None], rtol=1e-12, atol=1e-15)


def test_solvent_viscosity_noslip_wall():
    s, dim, nx, ny = 0.05, 2, 8, 6
    xf = lattice([nx, ny], s, dim)
    xb = lattice([nx, 2], s, dim)
    xb[:, 1] -= 2 * s
    wrap = make_wrap([nx * s, 10.0], [True, False])
    pff = brute_pairs(xf, xf, 2 * s, dim, wrap)
    pfb = brute_pairs(xf, xb, 2 * s, dim, wrap, same=False)
    N = xf.shape[0]
    alpha = torch.full((N, 2), 0.5, dtype=DT)
    rb = torch.full((N,), 1000.0, dtype=DT)
    U = torch.tensor([1.0, 0.0], dtype=DT)
    vbar = U.expand(N, 2).clone()
    v = vbar[:, None].repeat(1, 2, 1)
    vb = torch.zeros(xb.shape[0], 2, dtype=DT)
    a = xu2023.solvent_viscosity_accel(pff, pfb, v, vbar, vb, rb, 1.0, 1.0, s * s, s * s, dim, "noslip")
    first = xf[:, 1] < s
    assert torch.all(a[first, :, 0] < 0)  # wall friction decelerates the first row
    assert torch.all(a[xf[:, 1] > 2 * s] == 0)  # out of the wall's reach: uniform flow, no force
    a_slip = xu2023.solvent_viscosity_accel(pff, pfb, v, vbar, vb, rb, 1.0, 1.0, s * s, s * s, dim, "slip")
    assert a_slip.abs().max() < 1e-12


# ------------------------------------------------------------------ U23 transport
def _transport_run(K, C_f, limiter, steps=100, seed=11):
    x, p = periodic_box(12, 0.05, 2, jitter=0.2, seed=seed)
    N, D, V0, dt = x.shape[0], 2, 0.05 ** 2, 0.01
    gen = torch.Generator().manual_seed(seed)
    alpha = random_alpha(N, K, gen, 0.0, 1.0)
    alpha[::5] = torch.eye(K, dtype=DT)[0]  # some pure particles, so the limiter must act
    v = 1.5 * torch.randn(N, K, D, generator=gen, dtype=DT)  # |v^d| dt ≈ 0.3 s
    vol0 = (V0 * alpha).sum(0)
    limited = 0.0
    for _ in range(steps):
        vbar = mx.mixture_velocity(alpha, v)
        alpha, v, diag = mx.phase_transport(p, alpha, v, vbar, V0, C_f, dt, limiter=limiter)
        limited = max(limited, diag["frac_limited"].item())
        assert alpha.min() >= 0 and alpha.max() <= 1
        assert (alpha.sum(-1) - 1).abs().max() <= 1e-12
    return vol0, (V0 * alpha).sum(0), limited, diag


@pytest.mark.parametrize("C_f", [0.0, 0.1])
@pytest.mark.parametrize("K", [2, 3])
def test_u23_conservation_and_bounds(K, C_f):
    vol0, vol, limited, diag = _transport_run(K, C_f, "pairwise_theta")
    report("U23", K=K, C_f=C_f, vol_rel_err=((vol - vol0).abs() / vol0.sum()).max(), frac_limited=limited)
    assert ((vol - vol0).abs() <= 1e-12 * vol0.sum()).all()
    assert limited > 0.0  # the limiter was active
    assert diag["max_guard_correction"] <= 1e-12


def test_u23_imm_exclusion_and_none():
    vol0, vol, limited, diag = _transport_run(2, 0.1, "imm_exclusion", steps=30)
    assert ((vol - vol0).abs() <= 1e-12 * vol0.sum()).all()
    assert limited > 0
    # without a limiter the guard has to clip (non-conservative): shows why the limiter exists
    x, p = periodic_box(12, 0.05, 2)
    N = x.shape[0]
    alpha = torch.full((N, 2), 0.5, dtype=DT)
    alpha[::2] = torch.tensor([1.0, 0.0], dtype=DT)
    v = 1.5 * torch.randn(N, 2, 2, generator=torch.Generator().manual_seed(0), dtype=DT)
    _, _, d = mx.phase_transport(p, alpha, v, mx.mixture_velocity(alpha, v), 0.05 ** 2, 0.0, 0.01,
                                 limiter="none")
    assert d["max_guard_correction"] > 1e-6


def test_u23_zero_drift_bit_identical():
    x, p = periodic_box(12, 0.05, 2, jitter=0.2, seed=2)
    N = x.shape[0]
    gen = torch.Generator().manual_seed(3)
    alpha = random_alpha(N, 2, gen, 0.0, 1.0)
    u = torch.randn(N, 2, generator=gen, dtype=DT)
    v = u[:, None].repeat(1, 2, 1)
    a0, v0 = alpha.clone(), v.clone()
    a, vv = alpha, v
    for _ in range(100):
        a, vv, _ = mx.phase_transport(p, a, vv, u, 0.05 ** 2, 0.0, 0.01)
    assert torch.equal(a, a0) and torch.equal(vv, v0)
    assert torch.equal(alpha, a0) and torch.equal(v, v0)  # inputs untouched


def test_release_of_drift_and_flux_antisymmetry():
    x, p = periodic_box(8, 0.05, 2, jitter=0.2, seed=4)
    N = x.shape[0]
    gen = torch.Generator().manual_seed(4)
    alpha = random_alpha(N, 2, gen, 0.0, 1.0)
    alpha[0] = torch.tensor([1.0, 0.0], dtype=DT)
    v = torch.randn(N, 2, 2, generator=gen, dtype=DT)
    vbar = mx.mixture_velocity(alpha, v)
    F = mx.phase_fluxes(p, alpha, v, vbar, 0.05 ** 2, 0.1, 0.01)
    # F_ji = −F_ij (pairs come in both orientations) and Σ_k F_k,ij = 0
    key = p.i * N + p.j
    rev = torch.argsort(key)[torch.searchsorted(key.sort().values, p.j * N + p.i)]
    assert torch.equal(F[rev], -F)
    assert F.sum(-1).abs().max() <= 1e-15
    # v_k of a vanished phase is released to v̄ (the isolated pure-water particle's polymer phase)
    vz = v.clone()
    vz[:, :, :] = vbar[:, None]  # no drift anywhere, no diffusion: α stays, phase 1 of particle 0
    vz[0, 1] = torch.tensor([5.0, 5.0], dtype=DT)  # carries a stale velocity with α = 0
    _, vn, _ = mx.phase_transport(p, alpha, vz, vbar, 0.05 ** 2, 0.0, 0.01)
    assert torch.equal(vn[0, 1], vbar[0])


# ------------------------------------------------------------------ U24 diffusion
def test_u24_diffusion_decay():
    n, s, dim = 20, 0.05, 2
    x, p = periodic_box(n, s, dim)
    N, V0 = x.shape[0], s * s
    k = 2 * math.pi
    C_f, dt, steps = 0.01, 5e-3, 400
    a2 = 0.5 + 0.2 * torch.sin(k * x[:, 0])
    alpha = torch.stack([1 - a2, a2], -1)
    v = torch.zeros(N, 2, dim, dtype=DT)
    vbar = torch.zeros(N, dim, dtype=DT)
    basis = torch.sin(k * x[:, 0])

    def amp(al):
        return (al[:, 1] * basis).sum() / (basis * basis).sum()

    A0 = amp(alpha)
    var_prev = (V0 * (alpha[:, 1] - alpha[:, 1].mean()) ** 2).sum()
    for _ in range(steps):
        alpha, v, _ = mx.phase_transport(p, alpha, v, vbar, V0, C_f, dt)
        var = (V0 * (alpha[:, 1] - alpha[:, 1].mean()) ** 2).sum()
        assert var <= var_prev * (1 + 1e-14)
        var_prev = var
    t = steps * dt
    rate = -math.log(amp(alpha).item() / A0.item()) / t
    exact = 0.5 * C_f * k * k
    report("U24", rate_ratio=rate / exact, amp_ratio=amp(alpha).item() / A0.item(), amp_exact=math.exp(-exact * t))
    assert abs(rate / exact - 1) < 0.05
