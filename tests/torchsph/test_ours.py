"""Methods `ours` and `imm` end to end: conservation, invariance, drift settling (PHYSICS U22, U25, I3)."""
import copy

import numpy as np
import pytest
import torch

from torchsph.simulate import Simulator, simulate

from ..helpers import dam_scene, resolved, tank_scene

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
            # stability criteria of PHYSICS §B would freeze at once; these tests check identities, not stability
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
    """Steps 1–5 only: Step 6's phase transfer returns α unchanged (PHYSICS U22, I3)."""
    from torchsph.methods import TransportInfo, common

    def fake(setup, pairs, alpha, v_phase, dt, settling=False):
        z = torch.zeros((), dtype=alpha.dtype)
        return alpha, v_phase, torch.einsum("nk,nkd->nd", alpha, v_phase), TransportInfo(z, z, torch.ones_like(z))
    monkeypatch.setattr(common, "phase_transfer", fake)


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
    """PHYSICS I3: after settling at C_d = 1, C_d := 0 gives the analytic hydrostatic drift increment."""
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


def test_ours_writes_material_fields(tmp_path):
    from torchsph.io import read_trajectory

    raw = dam_scene(method="ours", r=0.02, t_end=0.1, phases=copy.deepcopy(TWO_PHASES),
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.2, 0.8]}])
    out = tmp_path / "o.h5"
    simulate(resolved(raw), out=out)
    sc = read_trajectory(out)[0]
    fl = sc.particle_type == 0
    for k in ("conformation", "viscosity", "drag"):
        assert k in sc.fields, k
    visc = sc["viscosity"][:, fl]
    drag = sc["drag"][:, fl]
    assert np.isfinite(visc).all() and (visc > 0).all()
    assert (drag >= 0.6 - 1e-6).all() and (drag <= 1.0 + 1e-6).all()
    C = sc["conformation"][-1][fl]
    np.testing.assert_allclose(C, np.transpose(C, (0, 2, 1)), atol=1e-6)


def test_material_warnings():
    """PHYSICS A5 (eq. 31 thins where η_max > κη0) and §3.3b (η_f ≪ η_p) warn at configuration time."""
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
