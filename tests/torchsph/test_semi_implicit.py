"""``material.ct_integrator: semi_implicit`` (physics.md Step 4.3, :mod:`torchsph.semi_implicit`) and the shared
Krylov solvers (:mod:`torchsph.krylov`).

The Maxwell (Oldroyd-B) shear wave of physics.md I4 at 3× the explicit elastic limit of physics.md §B.3, the
linear solve on a pre-stretched state (c_max ≥ 5, with walls), the limit dt → 0 against the explicit update,
the time-step limits of the method; the momentum check U22 is in test_ours.py.
"""
import math

import numpy as np
import pytest
import torch

from torchsph import krylov, semi_implicit
from torchsph.krylov import scene_dot
from torchsph.methods.ours import _phases, _solution_viscosity
from torchsph.methods.ours_semi_implicit import coupled_step4
from torchsph.timestep import oldroyd_b_limit

from ..helpers import tank_scene
from ..measure import report
from .scenes import (DT, SHEAR_A0, SHEAR_K, fluid, make_sim, periodic_box, polymer_material, polymer_phases,
                     set_velocity, shear_wave_amplitudes)


# ------------------------------------------------------------------ Krylov solvers
def _block_system(seed, sizes, symmetric):
    """A block-diagonal batch: scene s has a dense (n_s·2 × n_s·2) matrix, well conditioned."""
    g = torch.Generator().manual_seed(seed)
    blocks, scene = [], []
    for s, n in enumerate(sizes):
        m = 2 * n
        R = torch.randn(m, m, generator=g, dtype=DT) / math.sqrt(m)
        A = R @ R.T + (0.5 + s) * torch.eye(m, dtype=DT) if symmetric else torch.eye(m, dtype=DT) * (2 + s) + R
        blocks.append(A)
        scene += [s] * n
    A = torch.block_diag(*blocks)
    scene = torch.tensor(scene)

    def op(x):
        return (A @ x.reshape(-1)).reshape(x.shape)
    b = torch.randn(len(scene), 2, generator=g, dtype=DT)
    return A, op, b, scene


@pytest.mark.parametrize("solver", ["cg", "bicgstab"])
def test_krylov_per_scene_convergence(solver):
    """Three scenes converge independently to ‖b − A x‖ ≤ tol ‖b‖ each (checked against the dense solve);
    a scene with b = 0 takes no iteration and stays at 0; BiCGSTAB solves a non-symmetric system."""
    A, op, b, scene = _block_system(0, (30, 12, 20), symmetric=solver == "cg")
    b[scene == 2] = 0.0
    tol = 1e-10
    x0 = torch.zeros_like(b)
    if solver == "cg":
        x, info = krylov.cg(op, b, x0, scene, 3, tol=tol, max_iter=200)
    else:
        x, info = krylov.bicgstab(op, b, None, scene, 3, tol=tol, max_iter=200)
    res = (scene_dot(b - op(x), b - op(x), scene, 3).sqrt() / scene_dot(b, b, scene, 3).sqrt().clamp_min(1e-300))
    exact = torch.linalg.solve(A, b.reshape(-1)).reshape(b.shape)
    report("krylov", solver=solver, iterations=info.iterations.tolist(), residual=info.residual.tolist())
    assert bool((res[:2] <= tol).all()), res
    assert torch.allclose(info.residual[:2], res[:2], rtol=1e-6, atol=1e-14)
    assert float((x - exact).abs().max()) <= 1e-8
    assert int(info.iterations[2]) == 0 and bool((x[scene == 2] == 0).all())
    assert int(info.iterations[0]) != int(info.iterations[1])  # masked: each scene stopped on its own


# ------------------------------------------------------------------ Maxwell shear wave
ETA_P, LAM, ETA_F = 1.0, 0.2, 0.002  # G = 5 Pa, ν_p = Gλ/ρ = 1; η_f ≥ 1e-3 η_p (physics.md §3.3b)
G_MOD = ETA_P / LAM


def _wave(ny, integrator, eta_f=ETA_F, **material):
    """I4's Oldroyd-B wave (u_x = A0 sin(2πy), L_y = 1, ρ = 1, Morris solvent) on 8 × ny particles."""
    raw = periodic_box("ours", 8, ny, 1.0 / ny, rho=1.0, phases=polymer_phases(eta_f),
                       material=polymer_material(ETA_P, LAM, ct_integrator=integrator, **material))
    raw["solver"]["visc_operator"] = "morris"
    raw["fluids"][0]["alpha"] = [0.0, 1.0]
    return raw


def _mode(t, a):
    """(ω, decay rate) of a sampled damped oscillation by Prony's method: a_{n+1} = p a_n + q a_{n−1}."""
    dt = t[1] - t[0]
    p, q = np.linalg.lstsq(np.stack([a[1:-1], a[:-2]], 1), a[2:], rcond=None)[0]
    s = np.log(np.roots([1.0, -p, -q]).astype(complex)) / dt
    s = s[np.argmax(s.imag)]
    return float(s.imag), float(-s.real)


def _analytic_mode(nu_f=ETA_F):
    M = np.array([[-nu_f * SHEAR_K ** 2, -G_MOD * SHEAR_K], [SHEAR_K, -1.0 / LAM]])
    w = np.linalg.eigvals(M)
    w = w[np.argmax(w.imag)]
    return float(w.imag), float(-w.real)


def test_maxwell_wave_at_three_times_the_elastic_limit():
    """8 × 40 particles (s = 1/40): the elastic limit of physics.md §B.3 (no safety factor) is 14.9 ms; at 3× it
    (44.8 ms, ω dt = 0.62 for the wave, 6 for the grid-scale mode) the explicit update blows up while
    semi_implicit follows the analytic mode exp(Mt) of physics.md I4: ω within 5 % (measured −2.25 %, the
    trapezoidal phase error (ωdt)²/12 ≈ 3 % less the spatial error) and the decay rate within 10 % (measured
    −0.03 %) over two periods. The solvent limit (0.8 · 0.381 s²/ν_f = 95 ms) is not broken."""
    ny = 40
    dt = 3.0 * float(oldroyd_b_limit(G_MOD, LAM, 1.0, 1.0 / ny, 2))
    assert dt < 0.8 * 0.381 / ny ** 2 / ETA_F
    steps = int(math.ceil(0.9 / dt))
    t, a, vy, status = shear_wave_amplitudes(_wave(ny, "semi_implicit"), dt, steps)
    om, decay = _mode(t, a)
    om_ref, decay_ref = _analytic_mode()
    report("semi_implicit", part="maxwell_3x", dt=dt, omega_rel=om / om_ref - 1, decay_rel=decay / decay_ref - 1)
    assert status == "ok"
    assert abs(om / om_ref - 1) <= 0.05, (om, om_ref)
    assert abs(decay / decay_ref - 1) <= 0.10, (decay, decay_ref)
    assert a.min() < -0.2 * SHEAR_A0  # it oscillates
    _, a_ex, _, status_ex = shear_wave_amplitudes(_wave(ny, "euler"), dt, steps)
    assert status_ex != "ok" or not np.isfinite(a_ex).all() or np.abs(a_ex).max() > SHEAR_A0, status_ex


def test_theta_above_one_half_damps_the_wave():
    """``solver.ct_theta`` (physics.md Step 4.3): the same 3× run with θ = 1 (backward Euler in the coupling) decays
    much faster than the analytic mode (measured decay rate +149 %; θ-method damping per step
    1 − (θ − ½)ω²dt² for small ω dt, 1/sqrt(1 + ω²dt²) at θ = 1), θ = 0.55 by +16 % (predicted
    (θ − ½)ω²dt/γ ≈ 17 %): θ = ½ is what keeps the wave's energy."""
    ny = 40
    dt = 3.0 * float(oldroyd_b_limit(G_MOD, LAM, 1.0, 1.0 / ny, 2))
    _, decay_ref = _analytic_mode()
    rel = {}
    for theta in (0.55, 1.0):
        raw = _wave(ny, "semi_implicit")
        raw["solver"]["ct_theta"] = theta
        t, a, _, status = shear_wave_amplitudes(raw, dt, int(math.ceil(0.9 / dt)))
        assert status == "ok"
        rel[theta] = _mode(t, a)[1] / decay_ref - 1
    report("semi_implicit", part="theta", decay_rel=rel)
    assert rel[1.0] > 0.5 and 0.05 < rel[0.55] < 0.3


def _one_step(integrator, dt, seed_state):
    """One step of I4's 8 × 20 wave from a smooth pre-stretched C, pressure passes off; (v̄, C) after it."""
    raw = _wave(20, integrator, eta_f=0.02)
    raw["solver"].update(divergence_solve=False, min_iterations=0, max_volume_error=0.1, ct_tolerance=1e-12,
                         stability={"enabled": False})
    sim = make_sim(raw)
    seed_state(sim)
    sim.step(dt)
    f = fluid(sim)
    return f.v.clone(), f.C.clone()


def _stretched_wave(sim):
    f = fluid(sim)
    y = f.x[:, 1]
    k = SHEAR_K
    set_velocity(sim, torch.stack([SHEAR_A0 * torch.sin(k * y), 0.3 * SHEAR_A0 * torch.cos(k * y)], 1))
    C = torch.zeros(len(y), 2, 2, dtype=DT)
    C[:, 0, 0] = 1.5 + 0.3 * torch.sin(k * y)
    C[:, 0, 1] = C[:, 1, 0] = 0.4 * torch.cos(k * y)
    C[:, 1, 1] = 1.0 + 0.2 * torch.cos(k * y)
    f.C = C


def test_reduces_to_the_explicit_update_as_dt_vanishes():
    """From the same smooth stretched state, one semi_implicit step and one explicit (euler, Algorithm 1) step
    differ by O(dt²) in v̄ and C (both consistent to first order), while the step itself changes them by O(dt):
    halving dt divides the difference by 4 ± 1. A mis-scaled term (a factor on the force, on the stretch or
    on the relaxation) would leave an O(dt) difference (ratio 2)."""
    v0, C0 = _one_step("euler", 1e-9, _stretched_wave)
    diffs, changes = [], []
    for dt in (4e-3, 2e-3, 1e-3):
        v_e, C_e = _one_step("euler", dt, _stretched_wave)
        v_s, C_s = _one_step("semi_implicit", dt, _stretched_wave)
        diffs.append((float((v_s - v_e).abs().max()), float((C_s - C_e).abs().max())))
        changes.append((float((v_e - v0).abs().max()), float((C_e - C0).abs().max())))
    ratios = [(diffs[i][c] / diffs[i + 1][c]) for i in range(2) for c in range(2)]
    report("semi_implicit", part="dt_to_0", diffs=diffs, ratios=ratios)
    assert all(3.0 <= r <= 5.0 for r in ratios), ratios
    for (dv, dC), (cv, cC) in zip(diffs, changes):
        assert dv < 0.1 * cv and dC < 0.1 * cC


def test_second_order_in_time_on_the_wave():
    """The wave amplitude over 0.16 s with dt = 8, 4, 2 ms, compared on the 8 ms grid: the largest difference
    between successive runs shrinks by 4 ± 1.2 (second order; the explicit update is first order, ratio 2)."""
    runs = []
    for k, dt in enumerate((8e-3, 4e-3, 2e-3)):
        t, a, _, status = shear_wave_amplitudes(_wave(20, "semi_implicit", eta_f=0.02), dt, int(round(0.16 / dt)))
        assert status == "ok"
        runs.append(a[2 ** k - 1::2 ** k])
    d1, d2 = np.abs(runs[0] - runs[1]).max(), np.abs(runs[1] - runs[2]).max()
    report("semi_implicit", part="order", diffs=[d1, d2], ratio=d1 / d2)
    assert 2.8 <= d1 / d2 <= 5.2, (d1, d2)


# ------------------------------------------------------------------ the linear solve
def _prestretched_tank():
    """A pure-polymer block (8 × 8, s = 1 cm, ρ = 1000, η_p = 500 Pa s, λ = 0.05 s: G = 1e4 Pa) in a no-slip tank,
    random velocities, C = Q diag(c1, c2) Qᵀ with c1 ∈ [1, 6] and random axes: c_max = 6."""
    raw = tank_scene(nx=8, ny=8, s=0.01, method="ours", phases=polymer_phases(0.5, rho=1000.0),
                     material=polymer_material(500.0, 0.05, ct_integrator="semi_implicit"))
    raw["fluids"][0]["alpha"] = [0.0, 1.0]
    raw["solver"]["stability"] = {"enabled": False}
    sim = make_sim(raw)
    f = fluid(sim)
    N = f.x.shape[0]
    g = torch.Generator().manual_seed(3)
    set_velocity(sim, 0.05 * torch.randn(N, 2, generator=g, dtype=DT))
    ang = math.pi * torch.rand(N, generator=g, dtype=DT)
    Q = torch.stack([torch.stack([ang.cos(), -ang.sin()], -1), torch.stack([ang.sin(), ang.cos()], -1)], -2)
    c = torch.stack([1.0 + 5.0 * torch.rand(N, generator=g, dtype=DT), 0.5 + 0.5 * torch.rand(N, generator=g,
                                                                                             dtype=DT)], -1)
    c[0, 0] = 6.0
    f.C = (Q * c.unsqueeze(-2)) @ Q.transpose(-1, -2)
    return sim


def test_linear_solve_residual_on_a_prestretched_state():
    """c_max = 6, walls, dt = 10 ms (5.7× the stretched-state elastic limit, G → G c_max of physics.md §B.3b): the
    BiCGSTAB result, re-checked with the operator outside the solver, meets ‖r − Op δv‖ ≤ tol ‖r‖, and the
    operator is not symmetric (⟨y, Op x⟩ ≠ ⟨Op y, x⟩), which is why it is not CG. The step then reports the
    iterations and residual, keeps C SPD without a clamp and conserves nothing it should not: finite v."""
    sim = _prestretched_tank()
    f = fluid(sim)
    c_max = float(torch.linalg.eigvalsh(f.C).max())
    assert c_max >= 5.0
    dt = 1e-2
    limit = float(oldroyd_b_limit(1e4 * c_max, 0.05, 1000.0, sim.layout.s, 2))
    assert dt >= 5 * limit, limit
    setup, state = sim.setup, sim.state
    pairs = sim.geometry()
    rho, _, alpha2, _, fk, _, _, beta = _phases(setup).precompute(state, pairs)
    step4 = coupled_step4(setup, _solution_viscosity)
    dtt = torch.tensor(dt, dtype=DT)
    sys = step4.system(state, pairs, f.v_phase, alpha2, beta, rho, fk, dtt)
    tol = setup.solver.ct_tolerance
    x, info = semi_implicit.solve(sys.operator, sys.rhs, pairs.scene, 1, tol, setup.solver.ct_max_iterations)
    r = sys.rhs - sys.operator(x)
    rel = float(r.norm() / sys.rhs.norm())
    report("semi_implicit", part="residual", c_max=c_max, iterations=int(info.iterations[0]), rel_residual=rel)
    assert rel <= tol and int(info.iterations[0]) > 0
    assert abs(rel - float(info.residual[0])) <= 1e-3 * tol
    g = torch.Generator().manual_seed(5)
    u, w = torch.randn(x.shape, generator=g, dtype=DT), torch.randn(x.shape, generator=g, dtype=DT)
    asym = float((w * sys.operator(u)).sum() - (sys.operator(w) * u).sum())
    assert abs(asym) > 1e-6 * float((w * sys.operator(u)).sum().abs())
    info_step = sim.step(dt)
    assert float(info_step.conformation_residual[0]) <= tol and int(info_step.conformation_iterations[0]) > 0
    assert int(info_step.clamps[0]) == 0
    assert bool(torch.isfinite(f.v).all()) and float(torch.linalg.eigvalsh(f.C).min()) > 0


def test_dt_limits_drop_the_elastic_bound():
    """physics.md Step 4.3: with semi_implicit the Oldroyd-B bound of §B.3 is not among the method's limits;
    the solvent viscosity, α diffusion and β limits remain (and euler's dt ≤ λ is gone, as with split_exact)."""
    sims = {k: make_sim(_wave(20, k, eta_f=0.02, beta0=0.5)) for k in ("euler", "semi_implicit")}
    lim = {k: s.method.dt_limits(s.setup, s.state, s._initial_info()) for k, s in sims.items()}
    assert "oldroyd_b" in lim["euler"] and "oldroyd_b" not in lim["semi_implicit"]
    assert {"viscosity", "diffusion", "beta"} <= set(lim["semi_implicit"])
    assert "euler_conformation" not in lim["semi_implicit"]
