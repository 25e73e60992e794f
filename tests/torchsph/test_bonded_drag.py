"""``material.bonded_drag``: the bonding network's implicit interphase drag on the drift (physics.md Step 1.3b;
not in the paper; docs/physics_decisions.md section 3, item 7; issue 21).

(a) a settling column whose neighbourhoods are almost pure polymer (C_d ≈ 0.97 everywhere) keeps its drift
    below the terminal drift of the drag for 2 s, where the paper's model (option off) lets it grow;
(b) with the network off (C_d = C_d0) the option changes nothing, bit for bit;
(c) the update keeps the mass-weighted momentum (Σ_k M_k = 0, U21) and only removes kinetic energy; a full
    ``ours`` step keeps U22 with it on;
(d) the rate k = (C_d − C_d0)/((1 − C_d + ε) λ) against hand-computed values;
and the fused C++ pair path agrees with the reference path with the option on.
"""
import copy

import pytest
import torch

import torchsph._ext as ext
from torchsph import mixture
from torchsph.mixture import BONDED_DRAG_EPS, bonded_drag_rate, bonded_drift_drag

from ..helpers import tank_scene
from ..measure import report
from .scenes import fluid, freeze_transport, make_sim, mixture_box, momentum_drift, randomise

DT = torch.float64


# ------------------------------------------------------------------ (d) the rate
def test_rate_against_hand_values():
    """Fig. 10's uniform α2 = 0.7 (normalised B = 0.7, C_d = 0.79), C_d0 = 0.3, λ = 4 ms, ε = 1e-3:
    k = 0.49 / (0.211 · 0.004) = 580.5687 1/s; C_d = C_d0 gives exactly 0; C_d = 1 gives 0.7/(ε λ) = 175000."""
    cd = torch.tensor([0.79, 0.3, 1.0], dtype=DT)
    k = bonded_drag_rate(cd, 0.3, 0.004)
    assert BONDED_DRAG_EPS == 1e-3
    assert abs(float(k[0]) - 0.49 / (0.211 * 0.004)) <= 1e-12 * 580.6
    assert abs(float(k[0]) - 580.5687203791469) <= 1e-9
    assert float(k[1]) == 0.0
    assert abs(float(k[2]) - 175000.0) <= 1e-9 * 175000.0
    # per-particle C_d0 and λ broadcast like the scene parameters
    k2 = bonded_drag_rate(cd, torch.tensor([0.3, 0.3, 0.5], dtype=DT), torch.tensor([0.004, 1.0, 0.002], dtype=DT))
    assert abs(float(k2[2]) - 0.5 / (1e-3 * 0.002)) <= 1e-9 * 2.5e5
    assert float(k2[1]) == 0.0


# ------------------------------------------------------------------ (c) the update: momentum, energy, factor
def _random_mixture(n=200, seed=0, rho=(1000.0, 1500.0)):
    g = torch.Generator().manual_seed(seed)
    a2 = torch.rand(n, generator=g, dtype=DT)
    alpha = torch.stack([1 - a2, a2], 1)
    v = torch.randn(n, 2, 2, generator=g, dtype=DT)
    cd = 0.3 + 0.7 * torch.rand(n, generator=g, dtype=DT)
    cd[:20] = 0.3  # the network off here
    cd[20:30] = 1.0  # fully bonded
    return alpha, v, torch.tensor(rho, dtype=DT), cd


def test_update_keeps_mass_weighted_momentum_and_removes_energy():
    alpha, v, rho0, cd = _random_mixture()
    dt = 1e-3
    new = bonded_drift_drag(alpha, v, rho0, cd, 0.3, 0.004, dt)
    w = alpha * rho0
    # Σ_k α_k ρ_k Δv_k = 0 per particle (the interphase forces sum to zero, U21)
    dP = torch.einsum("nk,nkd->nd", w, new - v)
    scale = torch.einsum("nk,nkd->nd", w, v.abs()).max()
    assert float(dP.abs().max()) <= 1e-13 * float(scale)
    # the drift is scaled by exactly 1/(1 + k dt): the relative velocity v_1 − v_0 too
    k = bonded_drag_rate(cd, 0.3, 0.004)
    rel_old, rel_new = v[:, 1] - v[:, 0], new[:, 1] - new[:, 0]
    expect = rel_old / (1 + k * dt).unsqueeze(-1)
    assert float((rel_new - expect).abs().max()) <= 1e-13 * float(rel_old.abs().max())
    # kinetic energy only falls, per particle, and strictly where the network acts
    ke = lambda u: 0.5 * (w.unsqueeze(-1) * u * u).sum((1, 2))  # noqa: E731
    assert bool((ke(new) <= ke(v) * (1 + 1e-14)).all())
    assert bool((ke(new)[20:] < ke(v)[20:]).all())
    # C_d = C_d0: bit-identical; C_d = 1: the drift is all but frozen (factor 1/(1 + 175))
    assert torch.equal(new[:20], v[:20])
    assert float((rel_new[20:30]).abs().max()) <= float(rel_old[20:30].abs().max()) / 170
    report("bonded_drag_update", dP_rel=float(dP.abs().max() / scale))


def test_update_is_device_and_dtype_agnostic_and_pure():
    alpha, v, rho0, cd = _random_mixture(n=16)
    a32, v32, r32, c32 = (t.float() for t in (alpha, v, rho0, cd))
    v_keep = v32.clone()
    out = bonded_drift_drag(a32, v32, r32, c32, torch.full((16,), 0.3), torch.full((16,), 0.004), torch.tensor(1e-3))
    assert out.dtype == torch.float32 and out.shape == v32.shape
    assert torch.equal(v32, v_keep)  # inputs untouched
    ref = bonded_drift_drag(alpha, v, rho0, cd, 0.3, 0.004, 1e-3)
    assert float((out.double() - ref).abs().max()) <= 1e-5


# ------------------------------------------------------------------ (b) network off ⇒ bit-identical
def _short(raw, steps=8, seed=0):
    sim = make_sim(raw)
    randomise(sim, seed=seed)
    for _ in range(steps):
        sim.step(1e-3)
    return sim


@pytest.mark.parametrize("network", [False, True])
def test_network_off_is_bit_identical(network):
    """With ``dynamic_drag: false`` (C_d = C_d0) the option is a no-op bit for bit; with the network on it acts."""
    base = mixture_box("ours", n=10, s=0.05, C_f=0.01, dynamic_drag=network)
    on = copy.deepcopy(base)
    on["material"]["bonded_drag"] = True
    a, b = _short(base), _short(on)
    same = all(torch.equal(getattr(fluid(a), n), getattr(fluid(b), n)) for n in ("x", "v_phase", "alpha", "C"))
    if network:
        assert not same
        assert float((fluid(a).v_phase - fluid(b).v_phase).abs().max()) > 1e-6
    else:
        assert same


@pytest.mark.parametrize("mobility", [True, False])
def test_u22_with_bonded_drag(monkeypatch, mobility):
    """U22 (the pressure term, C_d ∈ [0.5, 1] from the network) with the drag on: the mass-weighted momentum of
    full ``ours`` steps without transport is conserved to 1e-12·Σ m|v|."""
    freeze_transport(monkeypatch)
    raw = mixture_box("ours", n=12, s=0.05, C_f=0.0, C_d0=0.5, eta0=1e-12, eta_max=1e-12, solvent_visc="none",
                      bonded_drag=True)
    raw["solver"].update(max_volume_error=1e-6, max_divergence_error=1e-6, max_iterations=200,
                         mobility_correction=mobility)
    sim = make_sim(raw)
    randomise(sim, seed=0)
    worst = momentum_drift(sim)
    report("U22", term="pressure+bonded_drag", mobility=mobility, dP_over_sum_m_v=worst)
    assert worst <= 1e-12


# ------------------------------------------------------------------ (a) fully bonded settling column
A2 = 0.97  # neighbourhoods of 97 % polymer: C_d = 0.3 + 0.7·0.97 = 0.979 (normalised network, uniform α)
T_END, DT_COL, LAM, DAMPED = 2.0, 2e-3, 0.004, 300


def _column(bonded):
    return tank_scene(method="ours", nx=8, ny=16, s=0.05, dt=DT_COL,
                      phases=[{"name": "water", "density": 1000.0, "viscosity": 0.01},
                              {"name": "polymer", "density": 1500.0, "viscosity": 1.0}],
                      material={"C_d0": 0.3, "C_f": 0.0005, "beta0": 0.0, "alpha0": 0.0, "eta0": 1.0, "eta_max": 1.0,
                                "relaxation_time": LAM, "bonded_drag": bonded},
                      solver={"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "min_iterations": 2,
                              "max_iterations": 100},
                      fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.8], "alpha": [1 - A2, A2]}])


def _max_drift(sim, t_end, damped=DAMPED):
    """The largest drift |v_k − v̄| of a present phase in the first and the second half of ``t_end`` of free
    steps, after physics.md I2's ``damped`` settling steps (v_k *= 0.98: the lattice column starts without
    pressure and would slosh)."""
    f = fluid(sim)
    for _ in range(damped):
        sim.step(DT_COL)
        f.v_phase = f.v_phase * 0.98
    n = int(round(t_end / DT_COL))
    worst = [0.0, 0.0]
    for k in range(n):
        sim.step(DT_COL)
        d = f.v_phase - mixture.mixture_velocity(f.alpha, f.v_phase).unsqueeze(1)
        live = (f.alpha > mixture.EPS_ALPHA).unsqueeze(-1)
        h = int(2 * k >= n)
        worst[h] = max(worst[h], float((d.norm(dim=-1, keepdim=True) * live).max()))
    return worst


def test_fully_bonded_column_keeps_its_drift_bounded():
    """The scale: the terminal drift of the implicit drag in a column at rest, a (1/k + dt), with the drive
    a = (1 − C_d)|1 − ρ̄/ρ_k| g of the lighter phase (physics.md A.4) and k at C_d = C_d0 + (1 − C_d0) α2. The
    coarse column is not at rest (after the damping its mixture velocity still oscillates at 0.1–0.25 m/s, so
    its pressure accelerations exceed g): the bound is 4 a (1/k + dt) (measured: median 1.4×, maximum 2.6×
    that scale). The drift does not grow: its maximum over the second second is at most 1.5× that over the
    first. The paper's model (option off) has neither property: its drift exceeds 20× the bound within
    0.5 s."""
    cd = 0.3 + 0.7 * A2
    rho_bar = (1 - A2) * 1000.0 + A2 * 1500.0
    a = (1 - cd) * abs(1 - rho_bar / 1000.0) * 9.81
    k = float(bonded_drag_rate(torch.tensor(cd, dtype=DT), 0.3, LAM))
    bound = 4 * a * (1 / k + DT_COL)
    first, second = _max_drift(make_sim(_column(True)), T_END)
    off = max(_max_drift(make_sim(_column(False)), 0.5))
    report("bonded_drag_column", bound=bound, max_drift_on_0_1s=first, max_drift_on_1_2s=second,
           max_drift_off_0_5s=off)
    assert max(first, second) <= bound
    assert second <= 1.5 * first
    assert off > 20 * bound


# ------------------------------------------------------------------ the fused C++ pair path
@pytest.mark.skipif(not ext.available(), reason=f"C++ pair passes not built: {ext.unavailable_reason()}")
def test_fused_equals_reference_with_bonded_drag():
    """The drag is a per-particle update outside the pair passes: both paths agree to round-off (1e-10)."""
    from .test_fused_pairs import _same, _with
    from .test_method_smoke import _tiny
    fused, ref = _same(_with(_tiny("ours"), material={"bonded_drag": True}))
    plain = make_sim(_tiny("ours"))
    assert fused.configs[0].material.bonded_drag and not plain.configs[0].material.bonded_drag
