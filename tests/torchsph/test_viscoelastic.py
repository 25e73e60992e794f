"""Conformation tensor, polymer stress and its SPH operators: physics.md §D.2 U10–U15, §1.2."""
import math

import pytest
import torch

from torchsph import viscoelastic as ve
from torchsph.rheology import shear_rate

from ..helpers import brute_pairs, lattice, make_wrap
from ..measure import report

DT = torch.float64


# ------------------------------------------------------------------ helpers (brute-force pairs)


def eye(n, d):
    return torch.eye(d, dtype=DT).expand(n, d, d).clone()


def shear_L(gdots, d=3):
    L = torch.zeros(len(gdots), d, d, dtype=DT)
    L[:, 0, 1] = torch.as_tensor(gdots, dtype=DT)
    return L


def integrate(C, L, dt, steps, lam, beta, **kw):
    for _ in range(steps):
        C, _ = ve.update_conformation(C, L, dt, lam, beta, **kw)
    return C


# ------------------------------------------------------------------ U10 relaxation
def test_u10_relaxation_linear():
    C0 = torch.diag(torch.tensor([2.0, 0.5, 1.0], dtype=DT))[None]
    L = torch.zeros(1, 3, 3, dtype=DT)
    exact = torch.eye(3, dtype=DT) + (C0 - torch.eye(3, dtype=DT)) * math.exp(-2.0)
    Ce = integrate(C0, L, 1e-3, 2000, 1.0, 0.0)
    err = (Ce - exact).norm() / (exact - torch.eye(3, dtype=DT)).norm()
    assert err <= 2e-3
    Cs, _ = ve.update_conformation(C0, L, 2.0, 1.0, 0.0, integrator="split_exact")
    err_s = (Cs - exact).norm() / (exact - torch.eye(3, dtype=DT)).norm()
    report("U10", part="linear", euler_rel_err=err, split_exact_rel_err=err_s)
    err = err_s
    assert err <= 1e-10


def test_u10_relaxation_bernoulli():
    C0 = torch.diag(torch.tensor([2.0, 0.5, 4.0], dtype=DT))[None]
    L = torch.zeros(1, 3, 3, dtype=DT)
    ref = torch.tensor([1.113097, 0.919717, 1.243362], dtype=DT)
    Cs, n = ve.update_conformation(C0, L, 0.7, 0.5, 0.8, integrator="split_exact")
    assert n.item() == 0
    assert torch.allclose(torch.diagonal(Cs[0]), ref, atol=6e-7)
    # split_exact is exact for L = 0: 7 steps equal 1 step to round-off
    C7 = integrate(C0, L, 0.1, 7, 0.5, 0.8, integrator="split_exact")
    assert torch.allclose(C7, Cs, atol=1e-12)
    Ce = integrate(C0, L, 5e-4, 1400, 0.5, 0.8)  # spec: dt = 1e-4; the error is O(dt) ≈ 2e-4 here
    assert torch.allclose(torch.diagonal(Ce[0]), ref, rtol=1e-3)


# ------------------------------------------------------------------ U11 steady shear
GD = [0.5, 1.0, 2.0, 5.0]


def test_u11_oldroyd_b_steady_shear_euler():
    # Explicit Euler's fixed point is the exact steady state for any stable dt, so dt = λ/50
    # (instead of the spec's λ/1000) reaches t = 30λ at the same accuracy, 20× cheaper.
    L = shear_L(GD)
    C = integrate(eye(4, 3), L, 2e-2, 1500, 1.0, 0.0)
    g = torch.tensor(GD, dtype=DT)
    cxx_err = float(((C[:, 0, 0] - 1 - 2 * g * g) / (1 + 2 * g * g)).abs().max())
    report("U11", integrator="euler", max_rel_err=max(cxx_err, float(((C[:, 0, 1] - g) / g).abs().max()),
                                                     float((C[:, 1, 1] - 1).abs().max())))
    assert torch.allclose(C[:, 0, 0], 1 + 2 * g * g, rtol=1e-3)
    assert torch.allclose(C[:, 0, 1], g, rtol=1e-3)
    assert torch.allclose(C[:, 1, 1], torch.ones(4, dtype=DT), rtol=1e-3)
    assert torch.allclose(C[:, 2, 2], torch.ones(4, dtype=DT), rtol=1e-3)


def test_u11_steady_shear_split_exact_and_literal():
    L = shear_L(GD)
    g = torch.tensor(GD, dtype=DT)
    C = integrate(eye(4, 3), L, 2e-2, 1500, 1.0, 0.0, integrator="split_exact")
    assert torch.allclose(C[:, 0, 0], 1 + 2 * g * g, rtol=1e-3)
    assert torch.allclose(C[:, 0, 1], g, rtol=1e-3)
    # the literal reading of eq. 17 puts the normal stress in C_yy (A1): the test must fail for it
    Cl = integrate(eye(4, 3), L, 2e-2, 1500, 1.0, 0.0, convected_form="paper_literal")
    cxx_err = float(((C[:, 0, 0] - 1 - 2 * g * g) / (1 + 2 * g * g)).abs().max())
    report("U11", integrator="split_exact", max_rel_err=max(cxx_err, float(((C[:, 0, 1] - g) / g).abs().max())),
           literal_Cxx_minus_1=(Cl[:, 0, 0] - 1).abs().max())
    assert torch.allclose(Cl[:, 0, 0], torch.ones(4, dtype=DT), rtol=1e-3)
    assert torch.allclose(Cl[:, 1, 1], 1 + 2 * g * g, rtol=1e-3)
    assert not torch.allclose(Cl[:, 0, 0], 1 + 2 * g * g, rtol=1e-3)


# ------------------------------------------------------------------ U12 start-up transient
def test_u12_startup():
    lam, gd, steps = 1.0, 2.0, 2000
    dt = 10 * lam / steps
    L = shear_L([gd])
    C = eye(1, 3)
    err_xy = err_xx = 0.0
    for n in range(1, steps + 1):
        C, _ = ve.update_conformation(C, L, dt, lam, 0.0)
        tt = n * dt
        e = math.exp(-tt / lam)
        err_xy = max(err_xy, abs(C[0, 0, 1].item() - lam * gd * (1 - e)))
        err_xx = max(err_xx, abs(C[0, 0, 0].item() - 1 - 2 * (lam * gd) ** 2 * (1 - (1 + tt / lam) * e)))
    report("U12", err_xy_rel_steady=err_xy / (lam * gd), err_xx_rel_steady=err_xx / (1 + 2 * (lam * gd) ** 2))
    assert err_xy <= 0.01 * lam * gd
    assert err_xx <= 0.01 * (1 + 2 * (lam * gd) ** 2)


# ------------------------------------------------------------------ U13 rigid rotation
def _principal_angle(C):
    w, Q = torch.linalg.eigh(C[0])
    v = Q[:, -1]
    ang = math.degrees(math.atan2(v[1].item(), v[0].item()))
    return (ang + 90) % 180 - 90


def test_u13_rigid_rotation():
    om = 2 * math.pi
    N = 10_000
    dt = 1.0 / N
    L = torch.tensor([[[0.0, -om], [om, 0.0]]], dtype=DT)
    assert shear_rate(L).abs().item() <= 1e-12
    C0 = torch.diag(torch.tensor([2.0, 0.5], dtype=DT))[None]
    ev0 = torch.tensor([0.5, 2.0], dtype=DT)
    inf = float("inf")
    Ce = integrate(C0, L, dt, N // 8, inf, 0.0)
    report("U13", part="euler_T/8", angle_deg=_principal_angle(Ce))
    assert abs(_principal_angle(Ce) - 45.0) <= 1.0
    Ce = integrate(Ce, L, dt, N - N // 8, inf, 0.0)
    rel = (torch.linalg.eigvalsh(Ce[0]) - ev0).abs() / ev0
    report("U13", part="euler", eig_rel_err=rel.max(), gamma=shear_rate(L).abs())
    assert rel.max() <= 1.5e-2
    # Cayley is an exact rotation for any dt: 1/5 of the steps suffice
    Cs = integrate(C0, L, 5 * dt, N // 40, inf, 0.0, integrator="split_exact")
    assert abs(_principal_angle(Cs) - 45.0) <= 1.0
    Cs = integrate(Cs, L, 5 * dt, (N - N // 8) // 5, inf, 0.0, integrator="split_exact")
    assert (torch.linalg.eigvalsh(Cs[0]) - ev0).abs().max() <= 1e-8
    Cl = integrate(C0, L, dt, N // 8, inf, 0.0, convected_form="paper_literal")
    report("U13", part="split_exact", eig_abs_err=(torch.linalg.eigvalsh(Cs[0]) - ev0).abs().max(),
           literal_angle_deg=_principal_angle(Cl))
    assert abs(_principal_angle(Cl) + 45.0) <= 1.0


# ------------------------------------------------------------------ U15 β term
U15 = [  # λ, β, γ̇, C_xx, C_xy, C_yy, η/η0
    (1, 0.5, 0.5, 1.165059, 0.308929, 0.967843, 0.6179),
    (1, 0.5, 1, 1.520657, 0.527945, 0.904021, 0.5279),
    (1, 0.5, 2, 2.296757, 0.770735, 0.786844, 0.3854),
    (1, 0.5, 5, 4.164734, 1.028364, 0.592002, 0.2057),
    (1, 1.0, 1, 1.287189, math.sqrt(2) - 1, 0.910180, 0.4142),
    (1, 1.0, 2, 1.757888, (math.sqrt(5) - 1) / 2, 0.786151, 0.3090),
    (0.006, 0.25, 100, 1.715390, 0.598140, 0.999464, 0.9969),
    (0.006, 0.25, 1000, 59.16764, 5.280995, 0.958227, 0.8802),
    (0.006, 0.25, 5000, 464.7245, 13.12065, 0.742060, 0.4374),
]


def test_u15_beta_steady_shear():
    lam, beta, g = (torch.tensor([r[k] for r in U15], dtype=DT) for k in range(3))
    ref = torch.tensor([r[3:6] for r in U15], dtype=DT)
    C = ve.steady_shear_conformation(g, lam, beta)
    got = torch.stack([C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]], -1)
    report("U15", max_rel_err=((got - ref) / ref).abs().max())
    assert torch.allclose(got, ref, rtol=1e-4)
    # the root is a zero of conformation_rate
    L = shear_L(g.tolist())
    R = ve.conformation_rate(C, L, lam, beta)
    assert R.abs().max() <= 1e-9 * C.abs().max()
    eta = C[:, 0, 1] / (lam * g)
    assert torch.allclose(eta, torch.tensor([r[6] for r in U15], dtype=DT), atol=1e-4)
    for sl in (slice(0, 4), slice(6, 9)):
        assert torch.all(eta[sl][1:] < eta[sl][:-1])
    assert torch.all(C[:, 0, 0] - C[:, 1, 1] > 0)
    # time integration converges to the same steady state (row 2)
    Ct = integrate(eye(1, 3), shear_L([1.0]), 2e-2, 1500, 1.0, 0.5)
    assert torch.allclose(Ct[0], C[1], rtol=1e-6, atol=1e-8)


def test_beta_giesekus_zero_shear_viscosity():
    beta, lam = 0.5, 0.2
    g = torch.tensor([1e-4], dtype=DT)
    C = ve.steady_shear_conformation(g, lam, beta, beta_scaling="giesekus")
    assert abs(C[0, 0, 1].item() / (lam * g.item()) - 1 / (1 + beta)) < 1e-6
    with pytest.raises(ValueError):
        ve.conformation_rate(eye(1, 2), torch.zeros(1, 2, 2, dtype=DT), 1.0, 0.1, beta_scaling="x")


# ------------------------------------------------------------------ SPD safeguard
def test_spd_safeguard_and_inputs_untouched():
    C = eye(3, 3)
    C[1] = torch.diag(torch.tensor([1.0, -0.5, 2.0], dtype=DT))
    C[2] = torch.diag(torch.tensor([1.0, 5e-5, 2.0], dtype=DT))
    Cc = C.clone()
    out, n = ve.spd_safeguard(C)
    assert torch.equal(C, Cc)
    assert n.item() == 2
    assert torch.equal(out[0], C[0])
    assert torch.linalg.eigvalsh(out).min() >= 1e-4 - 1e-15
    # an Euler step that overshoots (dt > λ) is repaired and counted
    C0 = torch.diag(torch.tensor([0.2, 3.0], dtype=DT))[None]
    Cn, n = ve.update_conformation(C0, torch.zeros(1, 2, 2, dtype=DT), 3.0, 1.0, 0.0)
    assert n.item() == 1 and torch.linalg.eigvalsh(Cn).min() >= 1e-4 - 1e-15
    Cs, n = ve.update_conformation(C0, torch.zeros(1, 2, 2, dtype=DT), 3.0, 1.0, 0.0,
                                   integrator="split_exact")
    assert n.item() == 0 and torch.linalg.eigvalsh(Cs).min() > 0


# ------------------------------------------------------------------ SPH operators
def periodic_box(n, s, dim, jitter=0.0, seed=0):
    x = lattice([n] * dim, s, dim)
    if jitter:
        gen = torch.Generator().manual_seed(seed)
        x = x + (torch.rand(x.shape, generator=gen, dtype=DT) - 0.5) * 2 * jitter * s
    box = [n * s] * dim
    wrap = make_wrap(box, [True] * dim)
    return x, wrap


def test_velocity_gradient_lattice_and_correction():
    s, dim = 0.1, 2
    h = 2 * s
    A = torch.tensor([[0.3, -1.2], [0.7, 0.4]], dtype=DT)
    # linear field on an interior lattice block (non-periodic, interior particles only)
    x = lattice([12, 12], s, dim)
    p = brute_pairs(x, x, h, dim)
    v = x @ A.T + torch.tensor([1.0, -2.0], dtype=DT)
    L = ve.velocity_gradient(p, None, v, None, s * s)
    inner = ((x > 2.5 * s) & (x < 9.5 * s)).all(-1)
    assert torch.allclose(L[inner], (1.013099 * A).expand(int(inner.sum()), 2, 2), atol=1e-6)
    # kernel-gradient correction recovers A exactly, also on a jittered set
    Lc = ve.velocity_gradient(p, None, v, None, s * s, grad_correction=True)
    assert torch.allclose(Lc[inner], A.expand(int(inner.sum()), 2, 2), atol=1e-10)
    gen = torch.Generator().manual_seed(1)
    xj = x + (torch.rand(x.shape, generator=gen, dtype=DT) - 0.5) * 0.4 * s
    pj = brute_pairs(xj, xj, h, dim)
    vj = xj @ A.T
    Lj = ve.velocity_gradient(pj, None, vj, None, s * s, grad_correction=True)
    assert torch.allclose(Lj[inner], A.expand(int(inner.sum()), 2, 2), atol=1e-10)
    Lu = ve.velocity_gradient(pj, None, vj, None, s * s)
    err = (Lu[inner] - A).norm(dim=(-1, -2)) / A.norm()
    report("U4", part="jitter", corrected_lattice_err=(Lc[inner] - A).abs().max(),
           corrected_jitter_err=(Lj[inner] - A).abs().max(), uncorrected_mean=err.mean(), uncorrected_max=err.max())
    assert err.mean() < 0.15  # ≈ 0.10 (max ≈ 0.2)


def _wall_scene(nx=6, ny=6, layers=2, s=0.1):
    """Fluid rows y = (k + ½)s, k ≥ 0, above `layers` lattice boundary rows; periodic in x."""
    dim, h = 2, 2 * s
    xf = lattice([nx, ny], s, dim)
    xb = lattice([nx, layers], s, dim)
    xb[:, 1] -= layers * s
    wrap = make_wrap([nx * s, 1.0], [True, False])
    pff = brute_pairs(xf, xf, h, dim, wrap)
    pfb = brute_pairs(xf, xb, h, dim, wrap, same=False)
    return xf, xb, pff, pfb, s


def test_velocity_gradient_noslip_wall():
    xf, xb, pff, pfb, s = _wall_scene()
    gd = 1.7
    vf = torch.stack([gd * xf[:, 1], torch.zeros_like(xf[:, 1])], -1)
    vb = torch.stack([gd * xb[:, 1], torch.zeros_like(xb[:, 1])], -1)
    V0 = s * s
    L = ve.velocity_gradient(pff, pfb, vf, vb, V0, torch.full((xb.shape[0],), V0, dtype=DT), "noslip")
    bottom = xf[:, 1] < 3 * s  # the rows next to the wall, away from the top surface
    ref = torch.zeros(2, 2, dtype=DT)
    ref[0, 1] = 1.013099 * gd
    assert torch.allclose(L[bottom], ref.expand(int(bottom.sum()), 2, 2), atol=1e-6)
    Ls = ve.velocity_gradient(pff, pfb, vf, vb, V0, V0, "slip")
    assert not torch.allclose(Ls[bottom], L[bottom], atol=1e-3)


def test_stress_divergence_mirroring_constant_stress():
    xf, xb, pff, pfb, s = _wall_scene()
    sig = torch.tensor([[2.0, 0.5], [0.5, -1.0]], dtype=DT).expand(xf.shape[0], 2, 2)
    V0 = s * s
    f = ve.stress_divergence(pff, pfb, sig, V0, V0, "noslip")
    bottom = xf[:, 1] < 3 * s
    assert f[bottom].abs().max() < 1e-9
    fs = ve.stress_divergence(pff, pfb, sig, V0, V0, "slip")
    assert fs[bottom].abs().max() > 1.0


def test_stress_divergence_momentum_random_periodic():
    dim, n, s = 2, 8, 0.05
    x, wrap = periodic_box(n, s, dim, jitter=0.3, seed=3)
    p = brute_pairs(x, x, 2 * s, dim, wrap)
    N = x.shape[0]
    gen = torch.Generator().manual_seed(4)
    B = torch.randn(N, dim, dim, generator=gen, dtype=DT)
    C = eye(N, dim) + 0.2 * (B @ B.transpose(-1, -2))
    c = torch.rand(N, generator=gen, dtype=DT)
    sig = ve.polymer_stress(C, c, 7.0 * torch.ones(N, dtype=DT), 0.006)
    V0 = s * s
    f = ve.stress_divergence(p, None, sig, V0)
    total = (V0 * f).sum(0)
    scale = (V0 * f).abs().sum()
    assert total.abs().max() <= 1e-12 * scale
    # 3D too
    x3, wrap3 = periodic_box(5, s, 3, jitter=0.3, seed=5)
    p3 = brute_pairs(x3, x3, 2 * s, 3, wrap3)
    B3 = torch.randn(x3.shape[0], 3, 3, generator=gen, dtype=DT)
    f3 = ve.stress_divergence(p3, None, B3 + B3.transpose(-1, -2), s ** 3)
    assert (s ** 3 * f3).sum(0).abs().max() <= 1e-12 * (s ** 3 * f3).abs().sum()


def test_polymer_stress():
    C = torch.diag(torch.tensor([3.0, 1.0], dtype=DT))[None].repeat(2, 1, 1)
    sig = ve.polymer_stress(C, torch.tensor([0.5, 1.0], dtype=DT), torch.tensor([2.0, 2.0], dtype=DT), 0.1)
    assert torch.allclose(sig[0], torch.diag(torch.tensor([20.0, 0.0], dtype=DT)))
    assert torch.allclose(sig[1], torch.diag(torch.tensor([40.0, 0.0], dtype=DT)))
    assert torch.all(ve.polymer_stress(eye(2, 3), 1.0, 5.0, 0.01) == 0)


# ------------------------------------------------------------------ U14 ordering
def test_u14_stress_from_updated_C():
    """The module-level half of U14: the stress of the updated C acts on a shear wave against the motion.
    The ordering inside a full ``ours`` step is tested in
    tests/torchsph/test_ours.py::test_u14_ordering_in_a_full_ours_step (issue 15)."""
    dim, n, s = 2, 8, 0.05
    x, wrap = periodic_box(n, s, dim)
    p = brute_pairs(x, x, 2 * s, dim, wrap)
    N = x.shape[0]
    k = 2 * math.pi / (n * s)
    v = torch.stack([0.1 * torch.sin(k * x[:, 1]), torch.zeros(N, dtype=DT)], -1)
    V0 = s * s
    L = ve.velocity_gradient(p, None, v, None, V0)
    C_old = eye(N, dim)
    C_new, _ = ve.update_conformation(C_old, L, 1e-3, 0.006, 0.0)
    sig_old = ve.polymer_stress(C_old, 1.0, 5.0, 0.006)
    sig_new = ve.polymer_stress(C_new, 1.0, 5.0, 0.006)
    f_old = ve.stress_divergence(p, None, sig_old, V0)
    f_new = ve.stress_divergence(p, None, sig_new, V0)
    assert f_old.abs().max() == 0  # σ(I) = 0: a force before the update would be zero (a reference, not the test)
    assert f_new.abs().max() > 1e-3
    # the force opposes the shear wave (viscous-like): negative projection on v
    assert (f_new * v).sum() < 0


# ------------------------------------------------------------------ batching over scenes
@pytest.mark.parametrize("integrator", ["euler", "split_exact"])
def test_per_particle_parameters_match_separate_calls(integrator):
    gen = torch.Generator().manual_seed(9)
    N = 6
    B = torch.randn(N, 3, 3, generator=gen, dtype=DT)
    C = eye(N, 3) + 0.1 * B @ B.transpose(-1, -2)
    L = 0.5 * torch.randn(N, 3, 3, generator=gen, dtype=DT)
    scene = torch.tensor([0, 1, 0, 1, 1, 0])
    dt = torch.tensor([1e-3, 2e-3], dtype=DT)[scene]
    lam = torch.tensor([0.006, 0.05], dtype=DT)[scene]
    beta = torch.tensor([0.25, 0.0], dtype=DT)[scene]
    Cc = C.clone()
    out, _ = ve.update_conformation(C, L, dt, lam, beta, integrator=integrator)
    assert torch.equal(C, Cc)
    for sc, (d, l, b) in enumerate([(1e-3, 0.006, 0.25), (2e-3, 0.05, 0.0)]):
        m = scene == sc
        ref, _ = ve.update_conformation(C[m], L[m], d, l, b, integrator=integrator)
        assert torch.allclose(out[m], ref, rtol=1e-14, atol=1e-14)
    # float32 runs and keeps its dtype
    o32, _ = ve.update_conformation(C.float(), L.float(), 1e-3, 0.006, 0.1, integrator=integrator)
    assert o32.dtype == torch.float32


def _bernoulli(c0, lam, beta, t):
    """Exact eigenvalue of dC/dt = −(1/λ)(C − I) − β (C − I) C from c0 (physics.md U10)."""
    k = 1.0 / lam + beta
    u0 = c0 - 1.0
    return 1.0 + u0 * math.exp(-k * t) / (1.0 + beta * u0 / k * (1.0 - math.exp(-k * t)))


def test_u10_bernoulli_relaxation_at_spec_tolerances():
    """U10 with β = 0.8, λ = 0.5, c0 ∈ {2, 0.5, 4}, t = 0.7: split_exact within 1e-9 (the existing test uses
    atol 6e-7 against the 6-digit table; here the exact formula is evaluated), Euler within 1e-3 relative at
    the spec's dt = 1e-4 (existing: dt = 5e-4). Measured: split_exact 0.0 (exact to round-off), Euler 9.0e-5."""
    ref_table = (1.113097, 0.919717, 1.243362)
    c0 = (2.0, 0.5, 4.0)
    exact = torch.tensor([_bernoulli(c, 0.5, 0.8, 0.7) for c in c0], dtype=DT)
    assert torch.allclose(exact, torch.tensor(ref_table, dtype=DT), atol=5e-7)  # the table's rounding
    C0 = torch.diag(torch.tensor(c0, dtype=DT))[None]
    L = torch.zeros(1, 3, 3, dtype=DT)
    Cs, _ = ve.update_conformation(C0, L, 0.7, 0.5, 0.8, integrator="split_exact")
    assert float((torch.diagonal(Cs[0]) - exact).abs().max()) <= 1e-9
    C = C0
    for _ in range(7000):
        C, _ = ve.update_conformation(C, L, 1e-4, 0.5, 0.8)
    report("U10", part="bernoulli", split_exact_abs_err=(torch.diagonal(Cs[0]) - exact).abs().max(),
           euler_rel_err=((torch.diagonal(C[0]) - exact) / exact).abs().max())
    assert float(((torch.diagonal(C[0]) - exact) / exact).abs().max()) <= 1e-3


@pytest.mark.xfail(strict=True, reason=(
    "physics.md U4 'uncorrected jittered error < 15 %', read as the max over interior particles (issue 15), is not "
    "reached by the difference-form gradient of a linear field on a ±0.2 s jittered 12 × 12 lattice (V0 = s², "
    "h = 2s): measured max ‖L − A‖/‖A‖ = 0.231 / 0.223 / 0.224 / 0.234 / 0.241 for seeds 1–5, "
    "mean 0.100–0.118. "
    "tests/torchsph/test_viscoelastic.py::test_velocity_gradient_lattice_and_correction asserts the mean reading."))
def test_u4_uncorrected_jittered_gradient_error_max_below_15_percent():
    s, dim = 0.1, 2
    A = torch.tensor([[0.3, -1.2], [0.7, 0.4]], dtype=DT)
    x = lattice([12, 12], s, dim)
    inner = ((x > 2.5 * s) & (x < 9.5 * s)).all(-1)
    xj = x + (torch.rand(x.shape, generator=torch.Generator().manual_seed(1), dtype=DT) - 0.5) * 0.4 * s
    L = ve.velocity_gradient(brute_pairs(xj, xj, 2 * s, dim), None, xj @ A.T, None, s * s)
    err = (L[inner] - A).norm(dim=(-1, -2)) / A.norm()
    report("U4", part="jitter_max_reading", uncorrected_max=err.max(), uncorrected_mean=err.mean())
    assert float(err.max()) < 0.15, float(err.max())


# ------------------------------------------------------------------ artificial stress (physics.md §1.2, [GMS01])
def _random_sym(N, d, seed):
    B = torch.randn(N, d, d, generator=torch.Generator().manual_seed(seed), dtype=DT)
    return B + B.transpose(-1, -2)


def _tensile_by_eigh(sig):
    lam, Q = torch.linalg.eigh(sig)
    return (Q * lam.clamp_min(0.0).unsqueeze(-2)) @ Q.transpose(-1, -2)


def test_artificial_stress_tensile_part():
    """R = −ε σ₊: the 2D closed form equals the principal-frame construction (eigh) for random, diagonal,
    zero, purely compressive and purely tensile tensors; 3D uses eigh. σ₊ keeps σ's eigenvectors, takes the
    positive eigenvalues and drops the negative ones."""
    sig = _random_sym(200, 2, 0)
    sig[0] = 0.0
    sig[1] = torch.diag(torch.tensor([3.0, -2.0], dtype=DT))
    sig[2] = -torch.eye(2, dtype=DT)
    sig[3] = 5.0 * torch.eye(2, dtype=DT)
    tp = ve._tensile_part(sig)
    assert torch.allclose(tp, _tensile_by_eigh(sig), atol=1e-12, rtol=0)
    assert torch.equal(tp[0], torch.zeros(2, 2, dtype=DT)) and torch.allclose(tp[2], torch.zeros(2, 2, dtype=DT))
    assert torch.allclose(tp[1], torch.diag(torch.tensor([3.0, 0.0], dtype=DT)))
    assert torch.allclose(tp[3], sig[3])
    assert float(torch.linalg.eigvalsh(tp).min()) >= -1e-12
    s3 = _random_sym(50, 3, 1)
    assert torch.allclose(ve._tensile_part(s3), _tensile_by_eigh(s3), atol=1e-12, rtol=0)


def test_artificial_stress_pair_repels_under_tension():
    """Two particles at distance s along x, uniaxial tension σ = diag(T, 0) on both: the polymer-stress pair
    term pulls them together (the tensile instability), the artificial stress pushes them apart, with exactly
    V0 (R_i + R_j) f^n ∇W_ij, R = −ε σ₊, f = W(s)/W(s) = 1; compression (T < 0) gets none."""
    s, dim, V0, eps, T = 0.1, 2, 0.01, 0.3, 7.0
    x = torch.tensor([[0.0, 0.0], [s, 0.0]], dtype=DT)
    p = brute_pairs(x, x, 2 * s, dim)
    sig = torch.diag(torch.tensor([T, 0.0], dtype=DT)).expand(2, 2, 2)
    f_sig = ve.stress_divergence(p, None, sig, V0)
    f_art = ve.artificial_stress(p, None, sig, V0, epsilon=eps, n=4.0, spacing=s)
    assert float(f_sig[0, 0]) > 0 and float(f_sig[1, 0]) < 0  # 0 pulled toward 1 (+x), 1 toward 0
    assert float(f_art[0, 0]) < 0 and float(f_art[1, 0]) > 0  # pushed apart
    torch.testing.assert_close(f_art, -eps * f_sig, rtol=1e-13, atol=0)
    assert torch.equal(ve.artificial_stress(p, None, -sig, V0, epsilon=eps, spacing=s), torch.zeros(2, 2, dtype=DT))
    # closer than s, f > 1 and f^n grows: the repulsion rises faster than the attraction
    xc = torch.tensor([[0.0, 0.0], [0.6 * s, 0.0]], dtype=DT)
    pc = brute_pairs(xc, xc, 2 * s, dim)
    ratio = ve.artificial_stress(pc, None, sig, V0, epsilon=eps, spacing=s)[0, 0] / \
        ve.stress_divergence(pc, None, sig, V0)[0, 0]
    assert float(ratio) < -eps * 1.5


def test_artificial_stress_wall_mirroring_and_slip():
    """A uniform tensile σ next to a 2-layer wall: with no-slip the mirrored R (R_b := R_i) balances as σ does
    (zero force on the rows next to the wall); without the wall term (slip, or fluid pairs only) the tensile
    particles are pushed toward the wall."""
    xf, xb, pff, pfb, s = _wall_scene()
    sig = torch.tensor([[2.0, 0.5], [0.5, 1.5]], dtype=DT).expand(xf.shape[0], 2, 2)
    V0 = s * s
    bottom = xf[:, 1] < 3 * s
    f = ve.artificial_stress(pff, pfb, sig, V0, V0, "noslip", spacing=s)
    assert f[bottom].abs().max() < 1e-9
    fs = ve.artificial_stress(pff, pfb, sig, V0, V0, "slip", spacing=s)
    assert torch.equal(fs, ve.artificial_stress(pff, None, sig, V0, spacing=s))
    assert float(fs[bottom & (xf[:, 1] < s)][:, 1].max()) < -1.0  # first row: pushed down, toward the wall


def test_artificial_stress_momentum_and_layouts():
    """Fluid pair terms are antisymmetric: Σ_i V0 f_i = 0 to round-off on a jittered periodic box (2D and 3D),
    with per-particle ε and n of two scenes; the dense (N, K) layout gives the edge-list result."""
    from torchsph.sph import dense_pairs

    dim, n, s = 2, 8, 0.05
    x, wrap = periodic_box(n, s, dim, jitter=0.3, seed=3)
    p = brute_pairs(x, x, 2 * s, dim, wrap)
    N = x.shape[0]
    sig = _random_sym(N, dim, 4)
    scene = (torch.arange(N) >= N // 2).long()
    eps = torch.tensor([0.3, 0.1], dtype=DT)[scene]  # per-particle ε (R_i = −ε_i σ₊,i keeps the pair sum symmetric)
    nn = torch.full((N,), 4.0, dtype=DT)  # n must agree across a pair (one scene): here everywhere
    V0 = s * s
    f = ve.artificial_stress(p, None, sig, V0, epsilon=eps, n=nn, spacing=s)
    assert float((V0 * f).sum(0).abs().max()) <= 1e-12 * float((V0 * f).abs().sum())
    assert float(f.abs().max()) > 0
    d = wrap(x[:, None, :] - x[None, :, :]).norm(dim=-1)
    mask = (d < 2 * s) & ~torch.eye(N, dtype=torch.bool)
    K = int(mask.sum(1).max())
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)[:, :K]
    pad = ~torch.gather(mask, 1, order)
    pd = dense_pairs(order, pad, x, x, 2 * s, dim, wrap)
    torch.testing.assert_close(ve.artificial_stress(pd, None, sig, V0, epsilon=eps, n=nn, spacing=s), f,
                               rtol=1e-12, atol=1e-12 * float(f.abs().max()))
    x3, wrap3 = periodic_box(5, s, 3, jitter=0.3, seed=5)
    p3 = brute_pairs(x3, x3, 2 * s, 3, wrap3)
    f3 = ve.artificial_stress(p3, None, _random_sym(x3.shape[0], 3, 6), s ** 3, spacing=s)
    assert float((s ** 3 * f3).sum(0).abs().max()) <= 1e-12 * float((s ** 3 * f3).abs().sum())
