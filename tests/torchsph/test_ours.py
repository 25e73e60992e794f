"""Methods `ours` and `imm` end to end: conservation, invariance, drift settling, the Step 4 ordering
(physics.md U14, U22, U25, I3)."""
import copy
import math

import numpy as np
import pytest
import torch

from torchsph import viscoelastic as ve
from torchsph.simulate import Simulator, simulate

from ..helpers import dam_scene, resolved, tank_scene
from ..measure import report
from .scenes import (DT, NO_STABILITY, fluid, freeze_transport, make_sim, mixture_box, momentum, momentum_drift,
                     momentum_scale, oldroyd_shear_wave_scene, randomise, set_velocity)

TWO_PHASES = [{"name": "water", "density": 1000.0, "viscosity": 0.01},
              {"name": "polymer", "density": 2000.0, "viscosity": 0.01}]


def _periodic_box(method="ours", n=12, s=0.05, **material):
    L = n * s
    mat = {"C_d0": 0.5, "C_f": 0.0, "alpha0": 0.4, "beta0": 0.5, "eta0": 1.0, "eta_max": 2.0,
           "relaxation_time": 0.05, "cross_l": 1.0, "cross_N": 2.0}
    mat.update(material)
    return {"dim": 2, "method": method, "particle_radius": s / 2, "dt": 1e-3, "t_end": 1.0, "frame_dt": 0.1,
            "gravity": [0.0, 0.0], "periodic": [True, True], "domain": {"min": [0.0, 0.0], "max": [L, L]},
            "phases": copy.deepcopy(TWO_PHASES), "material": mat,
            # the tests jitter this box by 0.1 s (φ errors up to 14 %): a deliberately violent start that the
            # stability criteria of physics.md §B would freeze at once; these tests check identities, not stability
            "solver": {"max_volume_error": 1e-6, "max_divergence_error": 1e-6, "max_iterations": 200,
                       "stability": {"enabled": False}},
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [L, L], "alpha": [0.5, 0.5]}]}


def _randomise(sim, seed=0, vel=1e-2, jitter=0.1):
    g = torch.Generator().manual_seed(seed)
    f = sim.state.fluid
    N = f.x.shape[0]
    dt = f.x.dtype
    a2 = 0.2 + 0.6 * torch.rand(N, generator=g, dtype=dt)
    f.alpha = torch.stack([1 - a2, a2], 1)
    f.v_phase = vel * torch.randn(f.v_phase.shape, generator=g, dtype=dt)
    f.x = f.x + jitter * sim.layout.s * (2 * torch.rand(f.x.shape, generator=g, dtype=dt) - 1)
    A = 0.05 * torch.randn(N, 2, 2, generator=g, dtype=dt)
    f.C = torch.eye(2, dtype=dt) + 0.5 * (A + A.transpose(1, 2))


def _momentum(sim):
    b = sim.batch
    f = b.fluid
    rho = b.params.rho0[f.scene]
    return (b.V0 * (f.alpha * rho).unsqueeze(-1) * f.v_phase).sum((0, 1))


@pytest.fixture
def no_transport(monkeypatch):
    """Steps 1–5 only: Step 6's phase transfer returns α unchanged (physics.md U22, I3)."""
    freeze_transport(monkeypatch)


@pytest.mark.parametrize("mobility", [True, False])
@pytest.mark.parametrize("method,material", [("ours", {"dynamic_drag": True}), ("imm", {})])
def test_u22_momentum_conserved_without_transport(no_transport, mobility, method, material):
    raw = _periodic_box(method, **material)
    raw["solver"]["mobility_correction"] = mobility
    raw["phases"][0]["viscosity"] = 0.0  # η_f = 0: the only non-conservative term of the spec is off
    raw["phases"][1]["viscosity"] = 0.0
    sim = Simulator(resolved(raw), dtype=torch.float64)
    _randomise(sim)
    P0 = _momentum(sim)
    b = sim.batch
    scale = float((b.V0 * (b.fluid.alpha * b.params.rho0[b.fluid.scene]).unsqueeze(-1)
                   * b.fluid.v_phase.norm(dim=-1, keepdim=True)).sum())
    for _ in range(3):
        sim.step(1e-3)
    P1 = _momentum(sim)
    assert float((P1 - P0).abs().max()) <= 1e-12 * scale * 10, (P1 - P0, scale)


def test_u25_galilean_invariance():
    raw = _periodic_box("ours", C_f=0.01)
    raw["solver"] = {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "min_iterations": 3,
                     "max_iterations": 3,  # fixed iteration counts: convergence tests are not invariant to 1e-10
                     "stability": {"enabled": False}}  # jittered start (see _periodic_box)
    U = torch.tensor([3.0, -2.0], dtype=torch.float64)
    sims = []
    for shift in (False, True):
        sim = Simulator(resolved(raw), dtype=torch.float64)
        _randomise(sim, seed=3)
        if shift:
            sim.state.fluid.v_phase = sim.state.fluid.v_phase + U
        sims.append(sim)
    dt = 1e-3
    for _ in range(50):
        for sim in sims:
            sim.step(dt)
    a, b = sims[0].batch.fluid, sims[1].batch.fluid
    L = 0.6
    d = torch.remainder(b.x - U * 50 * dt - a.x + L / 2, L) - L / 2
    assert float(d.abs().max()) <= 1e-9
    torch.testing.assert_close(b.alpha, a.alpha, rtol=0, atol=1e-10)
    torch.testing.assert_close(b.C, a.C, rtol=0, atol=1e-10)
    torch.testing.assert_close(b.v_phase - U, a.v_phase, rtol=0, atol=1e-10)


def _settled_mixture():
    """I2's column as a 50/50 mixture of ρ = (1000, 2000), settled at C_d = 1 (no drift).

    Method ``ours`` with the polymer stress negligible (α0 = 0 so η_s = η0 = 1e-3 Pa s) and the
    solvent viscosity η_f = 2 Pa s; constant C_d (bonding network off), C_f = 0.
    """
    raw = tank_scene(method="ours", phases=[{"name": "water", "density": 1000.0, "viscosity": 2.0},
                                            {"name": "heavy", "density": 2000.0, "viscosity": 2.0}],
                     material={"C_d0": 1.0, "C_f": 0.0, "dynamic_drag": False, "alpha0": 0.0, "eta0": 1e-3,
                               "eta_max": 1e-3},
                     solver={"max_volume_error": 1e-4, "max_divergence_error": 1e-3},
                     fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.8], "alpha": [0.5, 0.5]}])
    sim = Simulator(resolved(raw), dtype=torch.float64)
    for _ in range(300):
        sim.step(0.002)
        sim.set_fluid(v_phase=sim.state.fluid.v_phase * 0.98)
    return sim


@pytest.mark.slow
def test_i3_drift_settling(no_transport):
    """physics.md I3: after settling at C_d = 1, C_d := 0 gives the analytic hydrostatic drift increment."""
    sim = _settled_mixture()
    f = sim.state.fluid
    assert float((f.v_phase[:, 1] - f.v_phase[:, 0]).abs().max()) < 1e-12  # C_d = 1: no drift at all
    sim.params.material.C_d0.fill_(0.0)
    x = f.x
    interior = (x[:, 0] > 0.1) & (x[:, 0] < 0.3) & (x[:, 1] > 0.1) & (x[:, 1] < 0.55)
    drifts = []
    for _ in range(5):
        f = sim.state.fluid
        vbar = torch.einsum("nk,nkd->nd", f.alpha, f.v_phase)
        d_before = f.v_phase[:, 1] - vbar
        sim.step(0.002)
        f = sim.state.fluid
        vbar = torch.einsum("nk,nkd->nd", f.alpha, f.v_phase)
        drifts.append(((f.v_phase[:, 1] - vbar) - d_before)[interior, 1].mean().item())
        light = (f.v_phase[:, 0] - vbar)
        heavy = (f.v_phase[:, 1] - vbar)
        torch.testing.assert_close(0.5 * light + 0.5 * heavy, torch.zeros_like(light), rtol=0, atol=1e-12)
    # ζ = 1.125, f_2 = 0.75: dt g (ζ − f_2)/ζ = −6.54e-3 m/s per step
    expected = 0.002 * -9.81 * (1.125 - 0.75) / 1.125
    assert abs(np.mean(drifts) / expected - 1.0) <= 0.10, (np.mean(drifts), expected)


@pytest.mark.slow
def test_i3_transport_sinks_heavy_phase_and_conserves_volume():
    sim = _settled_mixture()
    f = sim.state.fluid
    alpha0 = f.alpha.clone()
    for _ in range(20):
        sim.step(0.002)
    f = sim.state.fluid
    assert torch.equal(f.alpha, alpha0)  # C_d = 1, C_f = 0: α bit-identical with transport on
    sim.params.material.C_d0.fill_(0.0)
    vol0 = (sim.layout.V0 * f.alpha).sum(0)
    ys = []
    for _ in range(150):
        sim.step(0.002)
        f = sim.state.fluid
        ys.append(float((f.alpha[:, 1] * f.x[:, 1]).sum() / f.alpha[:, 1].sum()))
    assert sim.status() == ["ok"]
    vol1 = (sim.layout.V0 * f.alpha).sum(0)
    torch.testing.assert_close(vol1, vol0, rtol=1e-12, atol=0)
    assert float(f.alpha.min()) >= 0.0 and float(f.alpha.max()) <= 1.0
    torch.testing.assert_close(f.alpha.sum(1), torch.ones_like(f.alpha[:, 0]), rtol=0, atol=1e-12)
    light_y = float((f.alpha[:, 0] * f.x[:, 1]).sum() / f.alpha[:, 0].sum())
    assert ys[-1] < ys[0] - 0.01 and light_y > ys[-1]


def test_ours_mixed_batch_equals_alone_and_conserves_phase_volume():
    """Scenes with different α mixtures and materials in one batch = each run alone."""
    base = dam_scene(method="ours", t_end=0.1, phases=copy.deepcopy(TWO_PHASES),
                     material={"C_d0": 0.4, "C_f": 0.01, "alpha0": 0.5, "beta0": 0.2, "eta0": 2.0, "eta_max": 5.0})
    a = copy.deepcopy(base)
    a["fluids"][0]["alpha"] = [0.7, 0.3]
    a["name"] = "thin"
    b = copy.deepcopy(base)
    b["fluids"][0]["alpha"] = [0.1, 0.9]
    b["material"]["C_d0"] = 0.8
    b["name"] = "thick"
    both = simulate(resolved({"scenes": [a, b]}), dtype=torch.float64, keep_frames=True)
    assert both.status == ["ok", "ok"]
    for k, s in enumerate((a, b)):
        alone = simulate(resolved(s), dtype=torch.float64, keep_frames=True)
        for fr_b, fr_a in zip(both.frames, alone.frames):
            np.testing.assert_allclose(fr_b[0][k]["position"], fr_a[0][0]["position"], rtol=0, atol=1e-6)
            np.testing.assert_allclose(fr_b[0][k]["alpha"], fr_a[0][0]["alpha"], rtol=0, atol=1e-6)
        pv = np.array([fr[1][k]["phase_volume"] for fr in both.frames])
        np.testing.assert_allclose(pv, np.broadcast_to(pv[0], pv.shape), rtol=1e-10)


def _shepard_drag(x: np.ndarray, alpha2: np.ndarray, h: float, C_d0: float) -> np.ndarray:
    """C_d of eq. 32 with the Shepard-normalised blocking factor (physics.md A12), by brute force over all fluid
    pairs: B_i = Σ_{j≠i} W_ij α_2^j / Σ_{j≠i} W_ij, C_d = C_d0 + (1 − C_d0) B_i (the equal V0 cancels)."""
    from torchsph.kernels import cubic_spline

    r = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    W = cubic_spline(torch.from_numpy(r), h, 2).numpy()
    np.fill_diagonal(W, 0.0)
    B = (W * alpha2[None, :]).sum(1) / W.sum(1)
    return C_d0 + (1.0 - C_d0) * B


def test_ours_writes_material_fields(tmp_path):
    """The trajectory has conformation, viscosity and drag; frame 0's drag is eq. 32 on the initial positions
    for a crafted α field (a polymer-rich block α_2 = 0.8 beside a watery one, α_2 = 0.1), against a brute-force
    Shepard average: inside each block C_d = 0.6 + 0.4 α_2, across the interface in between."""
    from torchsph.io import read_trajectory

    raw = dam_scene(method="ours", r=0.02, t_end=0.1, phases=copy.deepcopy(TWO_PHASES),
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.16, 0.3], "alpha": [0.2, 0.8]},
                            {"shape": "box", "min": [0.16, 0], "max": [0.32, 0.3], "alpha": [0.9, 0.1]}])
    out = tmp_path / "o.h5"
    simulate(resolved(raw), out=out)
    sc = read_trajectory(out)[0]
    fl = sc.particle_type == 0
    for k in ("conformation", "viscosity", "drag"):
        assert k in sc.fields, k
    visc = sc["viscosity"][:, fl]
    drag = sc["drag"][:, fl]
    assert np.isfinite(visc).all() and (visc > 0).all()
    x0, a2 = sc["position"][0][fl].astype(np.float64), sc["alpha"][0][fl][:, 1].astype(np.float64)
    expected = _shepard_drag(x0, a2, 4 * 0.02, C_d0=0.6)
    assert expected.min() < 0.65 < 0.9 < expected.max()  # both blocks and the interface between them
    np.testing.assert_allclose(drag[0], expected, rtol=0, atol=1e-5)
    C = sc["conformation"][-1][fl]
    np.testing.assert_allclose(C, np.transpose(C, (0, 2, 1)), atol=1e-6)


def test_material_warnings():
    """physics.md A5 (eq. 31 thins where η_max > κη0) and §3.3b (η_f ≪ η_p) warn at configuration time."""
    raw = dam_scene(method="ours", r=0.02, t_end=0.1, phases=copy.deepcopy(TWO_PHASES),
                    material={"alpha0": 0.5, "eta0": 1.0, "eta_max": 10.0},
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.4, 0.6]}])
    with pytest.warns(UserWarning, match="thins"):
        Simulator(resolved(raw))
    raw["material"] = {"alpha0": 0.5, "eta0": 20.0, "eta_max": 10.0}
    raw["phases"][0]["viscosity"] = 0.0
    with pytest.warns(UserWarning, match="checkerboard"):
        Simulator(resolved(raw))


def test_imm_with_unequal_phase_viscosities_keeps_alpha_at_cd_one():
    """C_d = 1 ⇒ no drift (U21) also with μ_water ≠ μ_polymer: α stays bit-identical (C_f = 0)."""
    raw = dam_scene(method="imm", r=0.02, t_end=0.1,
                    phases=[{"name": "water", "density": 1000.0, "viscosity": 0.01},
                            {"name": "polymer", "density": 1200.0, "viscosity": 5.0}],
                    material={"C_d0": 1.0, "C_f": 0.0},
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.35, 0.65]}])
    sim = Simulator(resolved(raw), dtype=torch.float64)
    a0 = sim.state.fluid.alpha.clone()
    for _ in range(50):
        sim.step(1e-3)
    assert torch.equal(sim.state.fluid.alpha, a0)
    v = sim.state.fluid.v_phase
    assert float((v[:, 0] - v[:, 1]).abs().max()) == 0.0


def test_u14_ordering_in_a_full_ours_step():
    """U14 through the method, not the module functions: C^n = I, a shear wave (L ≠ 0), one `ours` step with
    the solvent viscosity off and no gravity. The velocity changes, by exactly dt ∇·σ(C^{n+1})/ρ with the
    *updated* C (physics.md Step 4 ordering), and against the wave. With the stress from C^n = I the change would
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


def _u22_box(term, mobility):
    """U22's periodic 12 × 12 box; ``term`` selects which momentum source acts (the others off)."""
    cd_one = term in ("solvent", "all")  # the solvent term conserves momentum only at C_d = 1 (physics.md §3.3b)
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


@pytest.mark.parametrize("term", ["polymer", "all"])
def test_u22_momentum_semi_implicit(monkeypatch, term):
    """U22 with ``ct_integrator: semi_implicit`` (physics.md Step 4.3): the force is re-evaluated from the solved
    velocity as the symmetric divergence of σ̄_θ, so momentum is conserved to 1e-12·Σ m|v| whatever the Krylov
    residual (here a loose 1e-3, few iterations). Measured |ΔP|/Σ m|v| ≤ 3e-16."""
    freeze_transport(monkeypatch)
    raw = _u22_box(term, True)
    raw["material"]["ct_integrator"] = "semi_implicit"
    raw["solver"].update(ct_tolerance=1e-3)
    sim = make_sim(raw)
    randomise(sim, seed=0)

    def iterated(info):
        assert int(info.conformation_iterations[0]) > 0

    worst = momentum_drift(sim, check=iterated)
    report("U22", term=term, integrator="semi_implicit", dP_over_sum_m_v=worst)
    assert worst <= 1e-12
    sim2 = make_sim(_u22_box(term, True))
    randomise(sim2, seed=0)
    assert float((fluid(sim).v_phase - fluid(sim2).v_phase).abs().max()) > 1e-5
@pytest.mark.parametrize("mobility", [True, False])
@pytest.mark.parametrize("term", ["polymer", "all"])
def test_u22_momentum_with_artificial_stress(monkeypatch, term, mobility):
    """U22 with ``material.artificial_stress`` on (physics.md §1.2: its fluid pair terms are antisymmetric):
    the polymer term alone and every term together conserve momentum to 1e-12·Σ m|v| over 3 full steps
    without transport, and the artificial stress acted (the velocities differ from the run without it by
    far more than the tolerance)."""
    freeze_transport(monkeypatch)
    runs = []
    for on in (True, False):
        raw = _u22_box(term, mobility)
        raw["material"].update(artificial_stress=on, artificial_stress_epsilon=0.5, artificial_stress_n=4.0)
        sim = make_sim(raw)
        randomise(sim, seed=0)
        runs.append((sim, momentum_drift(sim)))
    (sim_on, worst), (sim_off, _) = runs
    dv = float((fluid(sim_on).v_phase - fluid(sim_off).v_phase).abs().max())
    report("U22", term=f"{term}+artificial_stress", mobility=mobility, dP_over_sum_m_v=worst, dv_vs_off=dv)
    assert worst <= 1e-12, worst
    assert dv > 1e-5, dv  # measured 3.1e-4 (polymer), 6.5e-5 (all); the momentum tolerance is ~1e-14 m/s here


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
    "physics.md I3's mobility-off value dt g (ζ − f_2) = −7.36e-3 m/s assumes the pressure pass returns a_p = −g "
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


def test_artificial_stress_config_and_layouts():
    """``material.artificial_stress`` is a batch switch with per-scene ε and n (one-line errors out of range); on a
    jittered `ours` scene the dense and edge layouts agree with it on (physics.md §1.2), and it changes the run."""
    from torchsph.config import ConfigError, load_config

    from .test_method_smoke import _tiny
    from .test_pair_layouts import _run, _same

    raw = _tiny("ours")
    raw.setdefault("material", {})
    for bad, msg in (({"artificial_stress_epsilon": 1.5}, "allowed range"), ({"artificial_stress_n": 0.0}, "allowed range"),
                     ({"artificial_stress": "yes"}, "expected true or false")):
        with pytest.raises(ConfigError, match=msg):
            load_config({**raw, "material": {**raw["material"], **bad}})
    two = {"scenes": [copy.deepcopy(raw), copy.deepcopy(raw)]}
    two["scenes"][1]["name"], two["scenes"][0]["name"] = "b", "a"
    two["scenes"][1]["material"]["artificial_stress_epsilon"] = 0.1  # numbers per scene: fine
    assert [s.material.artificial_stress_epsilon for s in load_config(two)] == [0.3, 0.1]
    two["scenes"][1]["material"]["artificial_stress"] = True  # the switch is the batch's
    with pytest.raises(ConfigError, match="shared by a batch"):
        load_config(two)
    on = copy.deepcopy(raw)
    on["material"]["artificial_stress"] = True
    dense, edges = _run(on, "dense"), _run(on, "edges")
    _same(dense, edges)
    off = _run(raw, "edges")
    assert float((off.state.fluid.v_phase - edges.state.fluid.v_phase).abs().max()) > 1e-9
