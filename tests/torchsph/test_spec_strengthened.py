"""Stronger versions of existing tests that are weaker than PHYSICS §D (issue 15 audit), as new tests.

Each test names the existing test it strengthens and what was missing there. The existing files are
left alone (they are being refactored); these can replace the weak assertions when that lands.
"""
import math

import numpy as np
import pytest
import torch

from torchsph import rheology as rh
from torchsph import viscoelastic as ve
from torchsph.pressure import solve_divergence, solve_incompressibility

from ..helpers import brute_pairs, lattice, tank_scene
from ..measure import report
from .scenes import (DT, NO_STABILITY, factor, fluid, freeze_transport, make_sim, mixture_box, momentum, momentum_scale,
                     oldroyd_shear_wave_scene, randomise, set_velocity)


# ------------------------------------------------------------------ I1 (tests/torchsph/test_pressure.py)
def _compressed_block():
    """I1: 10 × 10 block on a 2-layer floor with walls, compressed about the floor centre to φ_max ≈ 1.10."""
    sim = make_sim(tank_scene(nx=10, ny=10, eta=0.0))
    f = fluid(sim)
    c = torch.tensor([0.25, 0.0], dtype=DT)
    scale = 1.0 / math.sqrt(1.10)
    f.x = c + (f.x - c) * scale
    f.x[:, 1] = f.x[:, 1] + 0.5 * 0.05 * (1 - scale)
    return sim


def test_i1_incompressibility_converges_below_the_cap():
    """I1 as specified: mean (φ − 1 + dt D)+ ≤ 1e-4 reached in fewer than 100 iterations (not "≤ 100" with a
    cap of 100, which cannot fail), and the solver does not report hitting the cap. Measured: φ_max = 1.101,
    mean (φ − 1)+ = 0.070, 41 iterations (prototype 42), final 8.7e-5. The pressure also pushes the block
    apart (the predicted divergence is negative on average), instead of asserting P ≥ 0 (true by construction:
    p = r/(dt² V0 A) with r = max(·, 0))."""
    sim = _compressed_block()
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
    """I1's second part (missing in tests/torchsph/test_pressure.py): the divergence pass on a random divergent
    velocity field reaches mean (dt D)+ ≤ 1e-3 (over particles with n_i ≥ n_min, where the residual is
    defined). Random field of 5 m/s: initial mean 2.2e-2, measured 8.8e-4 after 5 iterations."""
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


# ------------------------------------------------------------------ U10 (tests/torchsph/test_viscoelastic.py)
def _bernoulli(c0, lam, beta, t):
    """Exact eigenvalue of dC/dt = −(1/λ)(C − I) − β (C − I) C from c0 (PHYSICS U10)."""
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


# ------------------------------------------------------------------ U4 (tests/torchsph/test_viscoelastic.py)
@pytest.mark.xfail(strict=True, reason=(
    "PHYSICS U4 'uncorrected jittered error < 15 %', read as the max over interior particles (issue 15), is not "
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


# ------------------------------------------------------------------ U17 (tests/torchsph/test_rheology.py)
def test_u17_beta_at_zero_polymer_exact_with_epsilon():
    """U17's "β(α_2 = 0) = β0 (±1e-6 relative)" is unreachable with ε = 1e-6 and α0 = 0.55: eq. 27 gives
    β0 α0/(α0 + ε), i.e. a relative error ε/(α0 + ε) = 1.82e-6 > 1e-6 (the existing test loosens to 1e-5).
    Assert instead the exact value of eq. 27 to round-off, and that its distance to β0 is ε/(α0 + ε)."""
    beta0, alpha0, eps = 0.25, 0.55, 1e-6
    b = rh.thinning_factor(torch.tensor([0.0, alpha0 / 2, alpha0, 0.9], dtype=DT), beta0, alpha0, eps)
    torch.testing.assert_close(b[:2], beta0 * torch.tensor([alpha0, alpha0 / 2], dtype=DT) / (alpha0 + eps),
                               rtol=1e-15, atol=0)
    report("U17", rel_dev_beta0=1 - b[0] / beta0, eps_over_alpha0=eps / (alpha0 + eps))
    assert abs(float(1 - b[0] / beta0) - eps / (alpha0 + eps)) <= 1e-15
    assert torch.all(b[2:] == 0)
    # with ε = 0 the spec's 1e-6 holds exactly
    b0 = rh.thinning_factor(torch.tensor([0.0, alpha0 / 2], dtype=DT), beta0, alpha0, 0.0)
    torch.testing.assert_close(b0, torch.tensor([beta0, beta0 / 2], dtype=DT), rtol=1e-15, atol=0)


# ------------------------------------------------------------------ U14 (tests/torchsph/test_viscoelastic.py)
def test_u14_ordering_in_a_full_ours_step():
    """U14 through the method, not the module functions: C^n = I, a shear wave (L ≠ 0), one `ours` step with
    the solvent viscosity off and no gravity. The velocity changes, by exactly dt ∇·σ(C^{n+1})/ρ with the
    *updated* C (PHYSICS Step 4 ordering), and against the wave. With the stress from C^n = I the change would
    be zero. Tolerance 1e-6 relative: the incompressibility pass still runs its 2 minimum iterations on
    round-off residuals (P ≈ 5e-12 Pa), which moves v by ≈ 4e-14 against |Δv| = 1.9e-6 (measured 2e-8)."""
    raw = oldroyd_shear_wave_scene(eta_p=1.0, lam=0.2, eta_f=0.0, solvent_visc="none")
    sim = make_sim(raw)
    f = fluid(sim)
    k = 2 * math.pi
    v0 = torch.stack([0.01 * torch.sin(k * f.x[:, 1]), torch.zeros_like(f.x[:, 1])], 1)
    set_velocity(sim, v0)
    assert float((f.C - torch.eye(2, dtype=DT)).abs().max()) == 0.0
    g = sim.geometry()  # pairs at x^n
    dt = 1e-3
    sim.step(dt)
    dv = f.v - v0
    sigma = ve.polymer_stress(f.C, 1.0, 1.0, 0.2)  # c = 1, η_s = η_p = 1, τ = λ
    expected = dt * ve.stress_divergence(g.ff, g.fb, sigma, sim.layout.V0) / 1.0
    report("U14", dv_max=dv.abs().max(), rel_dev=(dv - expected).abs().max() / expected.abs().max())
    assert float(dv.abs().max()) > 1e-7
    assert float((dv - expected).abs().max()) <= 1e-6 * float(expected.abs().max())
    assert float((dv * v0).sum()) < 0


# ------------------------------------------------------------------ U22 (tests/torchsph/test_ours.py)
def _u22_box(term, mobility):
    """U22's periodic 12 × 12 box; ``term`` selects which momentum source acts (the others off)."""
    cd_one = term in ("solvent", "all")  # the solvent term conserves momentum only at C_d = 1 (§3.3b)
    raw = mixture_box("ours", n=12, s=0.05, C_f=0.0, C_d0=1.0 if cd_one else 0.5, dynamic_drag=not cd_one)
    raw["solver"] = {"max_volume_error": 1e-6, "max_divergence_error": 1e-6, "max_iterations": 200,
                     "mobility_correction": mobility, "stability": dict(NO_STABILITY)}
    raw["phases"][0]["viscosity"] = 0.5 if term in ("solvent", "all") else 0.0
    if term in ("polymer", "solvent"):  # pressure off: no divergence pass, 0 incompressibility iterations
        raw["solver"].update(divergence_solve=False, min_iterations=0, max_volume_error=0.1)
    if term in ("pressure", "solvent"):  # polymer off (η_s → 1e-12 Pa s)
        raw["material"].update(eta0=1e-12, eta_max=1e-12)
    if term in ("pressure", "polymer"):
        raw["material"]["solvent_visc"] = "none"
    return raw


@pytest.mark.parametrize("mobility", [True, False])
@pytest.mark.parametrize("term", ["pressure", "polymer", "solvent", "all"])
def test_u22_momentum_each_term_full_method(monkeypatch, term, mobility):
    """U22 per term, full `ours` steps without transport, at the spec's 1e-12·Σ m|v| (the existing test
    multiplies by 10 and never turns the solvent term on). Pressure and polymer at C_d ∈ [0.5, 1] (bonding
    network), the solvent term (η_f = 0.5) at C_d = 1; with and without mobility correction.
    Measured |ΔP|/Σ m|v| ≤ 2e-16 in every case."""
    freeze_transport(monkeypatch)
    sim = make_sim(_u22_box(term, mobility))
    randomise(sim, seed=0)
    P0 = momentum(sim)
    worst = 0.0
    for _ in range(3):
        info = sim.step(1e-3)
        worst = max(worst, float((momentum(sim) - P0).abs().max()) / momentum_scale(sim))
        if term in ("polymer", "solvent"):
            assert int(info.inc.iterations[0]) == 0 and info.div is None
        else:
            assert int(info.inc.iterations[0]) > 0
        assert float((momentum(sim) - P0).abs().max()) <= 1e-12 * momentum_scale(sim)
    report("U22", term=term, mobility=mobility, dP_over_sum_m_v=worst)
    # the term acted: the velocities changed by much more than the conservation tolerance
    sim2 = make_sim(_u22_box(term, mobility))
    randomise(sim2, seed=0)
    assert float((fluid(sim).v_phase - fluid(sim2).v_phase).abs().max()) > 1e-5


# ------------------------------------------------------------------ U25 (tests/torchsph/test_ours.py)
def test_u25_galilean_invariance_with_converged_solves():
    """U25 with the solvers' own convergence tests (the existing test fixes 3 iterations): the same 50 steps,
    U = (3, −2) m/s, tolerance 1e-9 m / 1e-10. The residuals depend on relative velocities only, so the
    iteration counts agree step by step (asserted; measured identical)."""
    raw = mixture_box("ours", n=12, s=0.05)
    raw["solver"] = {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "stability": dict(NO_STABILITY)}
    U = torch.tensor([3.0, -2.0], dtype=DT)
    sims = []
    for shift in (False, True):
        sim = make_sim(raw)
        randomise(sim, seed=3)
        if shift:
            fluid(sim).v_phase = fluid(sim).v_phase + U
        sims.append(sim)
    dt = 1e-3
    for _ in range(50):
        ia, ib = sims[0].step(dt), sims[1].step(dt)
        assert int(ia.inc.iterations[0]) == int(ib.inc.iterations[0])
        assert int(ia.div.iterations[0]) == int(ib.div.iterations[0])
    a, b = fluid(sims[0]), fluid(sims[1])
    L = 0.6
    d = torch.remainder(b.x - U * 50 * dt - a.x + L / 2, L) - L / 2
    report("U25", x_err=d.abs().max(), alpha_err=(b.alpha - a.alpha).abs().max(), C_err=(b.C - a.C).abs().max(),
           v_err=(b.v_phase - U - a.v_phase).abs().max())
    assert float(d.abs().max()) <= 1e-9
    torch.testing.assert_close(b.alpha, a.alpha, rtol=0, atol=1e-10)
    torch.testing.assert_close(b.C, a.C, rtol=0, atol=1e-10)
    torch.testing.assert_close(b.v_phase - U, a.v_phase, rtol=0, atol=1e-10)


# ------------------------------------------------------------------ I3 (tests/torchsph/test_ours.py)
def _i3_tank(mobility=True):
    from .test_hydrostatic_mixture import _mixture_tank

    return _mixture_tank(mobility=mobility)


@pytest.fixture(scope="module")
def settled_state():
    """I3: the I2 mixture column (Morris, 400 damped steps at C_d = 1), settled once for the module."""
    sim = make_sim(_i3_tank())
    f = fluid(sim)
    for _ in range(400):
        sim.step(0.002)
        f.v_phase = f.v_phase * 0.98
    return [t.clone() for t in (f.x, f.v_phase, f.alpha, f.C)]


def _from_state(state, Cd, mobility=True):
    sim = make_sim(_i3_tank(mobility))
    f = fluid(sim)
    f.x, f.v_phase, f.alpha, f.C = [t.clone() for t in state]
    sim.params.material.C_d0.fill_(Cd)
    return sim


def _drift_increments(sim, steps=5):
    """Per-step heavy-phase drift increment Δv_2^d (y), mean over interior particles; and max |Σ_k α_k v_k^d|."""
    f = fluid(sim)
    x = f.x
    interior = (x[:, 0] > 0.1) & (x[:, 0] < 0.3) & (x[:, 1] > 0.1) & (x[:, 1] < 0.55)
    incs, worst = [], 0.0
    for _ in range(steps):
        vb = torch.einsum("nk,nkd->nd", f.alpha, f.v_phase)
        d0 = f.v_phase[:, 1] - vb
        sim.step(0.002)
        vb = torch.einsum("nk,nkd->nd", f.alpha, f.v_phase)
        incs.append(float(((f.v_phase[:, 1] - vb) - d0)[interior, 1].mean()))
        worst = max(worst, float((torch.einsum("nk,nkd->nd", f.alpha, f.v_phase - vb.unsqueeze(1))).abs().max()))
    return np.mean(incs), worst


def _expected_drift(Cd, mobility, rho=(1000.0, 2000.0), alpha=(0.5, 0.5), dt=0.002, g=-9.81):
    rb = alpha[0] * rho[0] + alpha[1] * rho[1]
    f = [Cd + (1 - Cd) * rb / r for r in rho]
    zeta = alpha[0] * f[0] + alpha[1] * f[1]
    return dt * g * ((zeta - f[1]) / zeta if mobility else (zeta - f[1]))


@pytest.mark.slow
@pytest.mark.parametrize("Cd", [0.0, 0.5])
def test_i3_drift_increment_mobility_on(monkeypatch, settled_state, Cd):
    """I3 drift increment with mobility correction for C_d = 0 (−6.54e-3 m/s; measured −6.44e-3) and the
    missing C_d = 0.5 case (f_k = 0.5 + 0.5 ρ̄/ρ_k: −3.46e-3; measured −3.44e-3), tolerance 10 %; the light
    phase balances it: Σ_k α_k v_k^d = 0 to 1e-12."""
    freeze_transport(monkeypatch)
    mean, worst = _drift_increments(_from_state(settled_state, Cd))
    exp = _expected_drift(Cd, True)
    report("I3", part="mobility_on", Cd=Cd, mean_increment=mean, expected=exp, rel_err=mean / exp - 1,
           sum_alpha_vd=worst)
    assert abs(mean / exp - 1) <= 0.10, (mean, exp)
    assert worst <= 1e-12


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "PHYSICS I3's mobility-off value dt g (ζ − f_2) = −7.36e-3 m/s assumes the pressure pass returns a_p = −g "
    "every step. Measured 5-step mean −6.45e-3 (−12 %, outside 10 %): without mobility correction the Jacobi "
    "update over-predicts (Δv̄ = ζ a dt, not a dt) and v̄ oscillates by ±1e-3 m/s from step to step (+1.4e-3, "
    "−2.8e-3, +1.4e-3, …); the drift increment alternates −7.0e-3 / −5.5e-3 and averages to the mobility-on "
    "value dt g (ζ − f_2)/ζ, because on average the column must be held: ζ ā_p = −g."))
def test_i3_drift_increment_mobility_off(monkeypatch, settled_state):
    freeze_transport(monkeypatch)
    mean, _ = _drift_increments(_from_state(settled_state, 0.0, mobility=False))
    exp = _expected_drift(0.0, False)
    report("I3", part="mobility_off", Cd=0.0, mean_increment=mean, expected=exp, rel_err=mean / exp - 1)
    assert abs(mean / exp - 1) <= 0.10, (mean, exp)


@pytest.mark.slow
def test_i3_cd_one_100_steps_and_transport_sinking(settled_state):
    """I3: C_d = 1 ⇒ α bit-identical after **100** steps with transport (existing: 20). Then C_d = 0 for 150
    transport steps: the heavy-phase volume centroid moves down **monotonically** (measured −0.086 m;
    prototype −0.116 m; bounded by the unhindered linear drift Σ_n n dt² |g|(ζ − f_2)/ζ = 0.148 m), phase
    volumes are conserved to 1e-12, α ∈ [0, 1], Σ_k α_k = 1 (1e-12), and the light phase ends above."""
    sim = _from_state(settled_state, 1.0)
    f = fluid(sim)
    a0 = f.alpha.clone()
    for _ in range(100):
        sim.step(0.002)
    assert torch.equal(f.alpha, a0)
    sim.params.material.C_d0.fill_(0.0)
    vol0 = (sim.layout.V0 * f.alpha).sum(0)

    def centroid(k):
        return float((f.alpha[:, k] * f.x[:, 1]).sum() / f.alpha[:, k].sum())
    ys = [centroid(1)]
    for _ in range(150):
        sim.step(0.002)
        ys.append(centroid(1))
    report("I3", part="transport", centroid_drop=ys[0] - ys[-1], max_step_change=np.diff(ys).max(),
           vol_rel_err=((sim.layout.V0 * f.alpha).sum(0) / vol0 - 1).abs().max(), alpha_min=f.alpha.min())
    assert sim.status() == ["ok"]
    assert np.all(np.diff(ys) < 0), np.diff(ys).max()
    bound = 0.002 ** 2 * 9.81 * (1 - 0.75 / 1.125) * 150 * 151 / 2
    assert 0.01 < ys[0] - ys[-1] <= bound, ys[0] - ys[-1]
    torch.testing.assert_close((sim.layout.V0 * f.alpha).sum(0), vol0, rtol=1e-12, atol=0)
    assert float(f.alpha.min()) >= 0.0 and float(f.alpha.max()) <= 1.0
    assert float((f.alpha.sum(1) - 1).abs().max()) <= 1e-12
    assert centroid(0) > ys[-1]
