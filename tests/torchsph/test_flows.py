"""Validation against analytic channel flows (physics.md I5, issue 4): Poiseuille (Morris et al. 1997
series), Couette start-up, and the Oldroyd-B start-up of simple shear measured in an SPH flow.

Channels are periodic in x with 20 fluid rows across L = 1 m and 2-layer lattice walls (V_b = V0);
the no-slip plane is the first wall row, s/2 outside the geometric wall, so the reference uses
L_e = L + s and y_e = y + s/2 (physics.md I5). Morris viscosity, as §1.2 asks for analytic viscous tests.
"""
import math

import numpy as np
import pytest
import torch

from torchsph.simulate import Simulator

from ..flows import channel_scene, couette_series, poiseuille_series
from ..helpers import resolved
from ..measure import report

S = 0.05
LE = 1.0 + S
KAPPA_HALF = 0.5 ** -1.2  # κ at α2 = 0.5 (eq. 29)


def _run(raw, t_end, dt, static=False, sample=()):
    sim = Simulator(resolved(raw), dtype=torch.float64)
    x0 = sim.state.fluid.x.clone()
    out = {}
    n = int(round(t_end / dt))
    for k in range(1, n + 1):
        sim.step(dt)
        if static:
            sim.set_fluid(x=x0.clone())
        f = sim.state.fluid
        if k in sample:
            out[k] = (f.x.clone(), f.v.clone(), f.C.clone(), sim.state.t)
    assert sim.status() == ["ok"]
    return sim, out


def _rel_l2(u, ua):
    return float(np.linalg.norm(u - ua) / np.linalg.norm(ua))


def _ours_newtonian_channel(lam, eta_total=1.0, eta_f=0.05, **kw):
    """`ours` with α2 = α0 = 0.5 (so r = 0 and β = 0: η_s = κη0) and c κ η0 = η_total − η_f."""
    eta0 = (eta_total - eta_f) / (0.5 * KAPPA_HALF)
    return channel_scene(
        "ours", solver={"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "visc_operator": "morris"},
        phases=[{"name": "water", "density": 1.0, "viscosity": eta_f},
                {"name": "polymer", "density": 1.0, "viscosity": 0.0}],
        material={"alpha0": 0.5, "eta0": eta0, "eta_max": eta0, "relaxation_time": lam, "C_d0": 1.0, "C_f": 0.0,
                  "beta0": 0.0},
        fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 1.0], "alpha": [0.5, 0.5]}], **kw)


@pytest.mark.slow
def test_poiseuille_dfsph_ev_transient_and_steady():
    """DFSPH_ev, moving particles: start-up within 4 % of the series at t = 0.1 s, steady ≤ 4 % at 1.2 s."""
    dt = 5e-4
    sim, snaps = _run(channel_scene("dfsph_ev", dt=dt), 1.2, dt, sample=(200, 2400))
    for k, (x, v, _, t) in snaps.items():
        y, u = x[:, 1].numpy(), v[:, 0].numpy()
        err = _rel_l2(u, poiseuille_series(y + S / 2, t, 8.0, 1.0, LE))
        report("I5", part="newtonian_moving_dfsph_ev", t=t, rel_l2=err)
        assert err <= 0.04, (t, err)
        assert float(v[:, 1].abs().max()) < 0.01


@pytest.mark.slow
def test_poiseuille_dfsph_iv_static():
    """DFSPH_iv (implicit Morris viscosity, CG) at dt = 2 ms, 4× the explicit limit; static particles ≤ 3 %."""
    dt = 2e-3
    sim, snaps = _run(channel_scene("dfsph_iv", dt=dt), 1.2, dt, static=True, sample=(50, 600))
    for k, (x, v, _, t) in snaps.items():
        err = _rel_l2(v[:, 0].numpy(), poiseuille_series(x[:, 1].numpy() + S / 2, t, 8.0, 1.0, LE))
        report("I5", part="newtonian_static_dfsph_iv", t=t, rel_l2=err)
        assert err <= 0.03, (t, err)


@pytest.mark.slow
def test_poiseuille_ours_newtonian_limit():
    """`ours` at α2 = α0 with λ → 0 (2 ms): the polymer stress acts as viscosity c κ η0; steady ≤ 3 %.

    Static particles (physics.md I5's static variant): with moving particles the 20-row channel develops
    transverse particle motion after ~0.6 s and the error wanders between 2 and 8 % (issue note).
    """
    dt = 5e-4
    sim, snaps = _run(_ours_newtonian_channel(0.002), 1.2, dt, static=True, sample=(2400,))
    x, v, _, t = snaps[2400]
    err = _rel_l2(v[:, 0].numpy(), poiseuille_series(x[:, 1].numpy() + S / 2, t, 8.0, 1.0, LE))
    assert err <= 0.03, err


@pytest.mark.slow
def test_poiseuille_oldroyd_b_profile_and_conformation():
    """physics.md I5 Oldroyd-B: η_p = 0.95, η_f = 0.05, λ = 0.05, steady at 1.2 s; profile ≤ 5 %, and away from
    the wall rows C_xy within 5 % of λ du/dy and C_xx − 1 within 10 % of 2(λ du/dy)² (max-norm relative to
    the peak). Static particles, as in the Newtonian-limit test above."""
    dt = 5e-4
    lam = 0.05
    sim, snaps = _run(_ours_newtonian_channel(lam), 1.2, dt, static=True, sample=(2400,))
    x, v, C, t = snaps[2400]
    y = x[:, 1].numpy()
    ye = y + S / 2
    err = _rel_l2(v[:, 0].numpy(), poiseuille_series(ye, t, 8.0, 1.0, LE))
    assert err <= 0.05, err
    dudy = 8.0 / 1.0 * (LE / 2 - ye)  # F/ν (L_e/2 − y_e)
    inner = (y > 1.5 * S) & (y < 1.0 - 1.5 * S)
    cxy_ref = lam * dudy[inner]
    cxx_ref = 2 * (lam * dudy[inner]) ** 2
    cxy = C[inner, 0, 1].numpy()
    cxx = C[inner, 0, 0].numpy() - 1.0
    report("I5", part="oldroyd_b_static", rel_l2=err, cxy=np.abs(cxy - cxy_ref).max() / np.abs(cxy_ref).max(),
           cxx=np.abs(cxx - cxx_ref).max() / np.abs(cxx_ref).max())
    assert np.abs(cxy - cxy_ref).max() / np.abs(cxy_ref).max() <= 0.05
    assert np.abs(cxx - cxx_ref).max() / np.abs(cxx_ref).max() <= 0.10


@pytest.mark.slow
def test_poiseuille_oldroyd_b_moving_particles_difference_form():
    """Moving particles, Oldroyd-B (λ = 0.05): with ``material.stress_form: difference`` the channel stays
    free of transverse motion (|v_y| < 0.02 m/s, vs ≈ 0.08 with the symmetric form) and the steady
    profile is within 5 % at 0.6, 0.8, 1.0 and 1.2 s."""
    dt = 5e-4
    raw = _ours_newtonian_channel(0.05)
    raw["material"]["stress_form"] = "difference"
    sim, snaps = _run(raw, 1.2, dt, sample=(1200, 1600, 2000, 2400))
    for k, (x, v, _, t) in snaps.items():
        err = _rel_l2(v[:, 0].numpy(), poiseuille_series(x[:, 1].numpy() + S / 2, t, 8.0, 1.0, LE))
        assert err <= 0.05, (t, err)
        assert float(v[:, 1].abs().max()) < 0.02, t


@pytest.mark.slow
def test_couette_startup_dfsph_ev():
    """Top wall moving at U = 1 m/s from t = 0: the series solution within 2 % at 0.05, 0.2 and 0.6 s."""
    dt = 5e-4
    sim, snaps = _run(channel_scene("dfsph_ev", force=0.0, top_velocity=1.0, dt=dt), 0.6, dt,
                      sample=(100, 400, 1200))
    for k, (x, v, _, t) in snaps.items():
        err = _rel_l2(v[:, 0].numpy(), couette_series(x[:, 1].numpy() + S / 2, t, 1.0, 1.0, LE))
        assert err <= 0.02, (t, err)


@pytest.mark.slow
def test_oldroyd_b_startup_in_sph_shear_cell():
    """Start-up of simple shear measured in the SPH flow (not the ODE): a linear velocity profile between a
    resting and a moving wall, the polymer stress starting from C = I. In the interior
    C_xy(t) = λγ̇(1 − e^{−t/λ}) within 3 % for t ≤ 5λ (the lattice gradient factor is +1.3 %) and, at t = 5λ,
    C_xx − 1 = 2(λγ̇)²[1 − (1 + t/λ)e^{−t/λ}] within 10 %; the profile stays linear (1e-3)."""
    lam, U, dt = 0.1, 1.0, 5e-4
    raw = _ours_newtonian_channel(lam, force=0.0, top_velocity=U)
    sim = Simulator(resolved(raw), dtype=torch.float64)
    f = sim.state.fluid
    gd = U / LE
    f.v_phase[:, :, 0] = (gd * (f.x[:, 1] + S / 2)).unsqueeze(1)
    for k in range(1, 1001):
        sim.step(dt)
        if k % 200:
            continue
        t = sim.state.t
        f = sim.state.fluid
        y = f.x[:, 1]
        inner = (y > 0.15) & (y < 0.85)
        exy = lam * gd * (1 - math.exp(-t / lam))
        assert float((f.C[inner, 0, 1] - exy).abs().max()) / exy <= 0.03, t
        u_ref = gd * (y + S / 2)
        assert float((f.v[:, 0] - u_ref).norm() / u_ref.norm()) <= 1e-3
    exx = 2 * (lam * gd) ** 2 * (1 - (1 + t / lam) * math.exp(-t / lam))
    assert float((f.C[inner, 0, 0] - 1 - exx).abs().max()) / exx <= 0.10
    assert sim.status() == ["ok"]
