"""physics.md I4 (shear-wave decay) and I6 (Oldroyd-B → Newtonian limit), full methods on a periodic box.

The wave u_x = A0 sin(k y), k = 2π, in a periodic 2D box of 8 × 20 particles (L_y = 1, s = 0.05, ρ = 1)
is divergence-free, so the pressure passes do nothing and the amplitude A(t) (projection of v̄_x on
sin(k y)) follows the linear viscous or viscoelastic mode.
"""
import numpy as np
import pytest

from ..measure import report

from .scenes import (SHEAR_A0, SHEAR_K, maxwell_mode, oldroyd_shear_wave_scene, shear_wave_amplitudes,
                     shear_wave_scene)

K2 = SHEAR_K ** 2


def _nu_eff(t, a):
    """Effective kinematic viscosity from the decay over [0, t_end]: ln(A0/A)/(k² t)."""
    return -np.log(a[-1] / SHEAR_A0) / (K2 * t[-1])


@pytest.mark.parametrize("method", ["dfsph_ev", "dfsph_iv"])
def test_i4_newtonian_morris(method):
    """I4 Newtonian: η = 1, Morris, dt = 1.25e-4, t = 0.05; max |A − A0 e^{−νk²t}| ≤ 2 % A0
    (measured 0.98 % dfsph_ev, 1.15 % dfsph_iv; prototype 0.94 %). The wave stays a pure shear (v_y ≡ 0)."""
    t, a, vy, status = shear_wave_amplitudes(shear_wave_scene(method, "morris", viscosity=1.0), 1.25e-4, 400)
    assert status == "ok"
    exact = SHEAR_A0 * np.exp(-1.0 * K2 * t)
    err = np.abs(a - exact).max() / SHEAR_A0
    report("I4", part=f"newtonian_morris_{method}", max_err_over_A0=err)
    assert err <= 0.02, err
    assert vy <= 1e-12


def test_i4_newtonian_monaghan_regression():
    """I4 with the Monaghan operator (the dfsph_ev default): a pinned regression, not correctness.

    The operator is ≈ 35 % low for shear on a lattice (physics.md §1.2), so the wave decays with an
    effective ν ≈ 0.65 ν (measured 0.644) and misses the analytic amplitude by ≈ 16 % A0 (measured
    16.05 %; prototype 16 %). Pinned to ±1 % A0 and ν_eff to ±0.03 ν.
    """
    t, a, _, status = shear_wave_amplitudes(shear_wave_scene("dfsph_ev", "monaghan", viscosity=1.0), 1.25e-4, 400)
    assert status == "ok"
    err = np.abs(a - SHEAR_A0 * np.exp(-K2 * t)).max() / SHEAR_A0
    report("I4", part="monaghan_regression", max_err_over_A0=err, nu_eff=_nu_eff(t, a))
    assert abs(err - 0.16) <= 0.01, err
    assert abs(_nu_eff(t, a) - 0.65) <= 0.03, _nu_eff(t, a)


def test_i4_oldroyd_b_ours():
    """I4 Oldroyd-B with `ours`: η_p = 1, λ = 0.2 (G = η_p/λ = 5), η_f = 0.02 (Morris), dt = 1 ms, t = 0.6.

    A(t) = first component of exp(Mt)(A0, 0), M = [[−ν_f k², −Gk/ρ], [k, −1/λ]]; max error ≤ 3 % A0
    (measured 0.45 %; prototype 0.25 % without gradient correction). The mode is underdamped
    (period ≈ 0.45 s), so A must change sign: a Newtonian decay would not.
    """
    raw = oldroyd_shear_wave_scene(eta_p=1.0, lam=0.2, eta_f=0.02)
    t, a, vy, status = shear_wave_amplitudes(raw, 1e-3, 600)
    assert status == "ok"
    ref = maxwell_mode(t, SHEAR_A0, nu_f=0.02, G=5.0, lam=0.2)
    err = np.abs(a - ref).max() / SHEAR_A0
    report("I4", part="oldroyd_b", max_err_over_A0=err)
    assert err <= 0.03, err
    assert a.min() < -0.1 * SHEAR_A0 and ref.min() < -0.1 * SHEAR_A0
    assert vy <= 1e-5 * SHEAR_A0


def test_i6_oldroyd_b_newtonian_limit_split_exact():
    """I6: λ = 1e-3, η_p = 1, η_f = 0.02, ``ct_integrator: split_exact``, I4's Newtonian wave (dt = 1.25e-4,
    t = 0.05): the decay follows ν = (η_p + η_f)/ρ within 3 % (measured ν_eff/ν = 1.014).

    The amplitude reading of "within 3 %" (max |A − A0 e^{−νk²t}| ≤ 3 % A0) is not reachable by a correct
    solver at this λ: the *continuum* Oldroyd-B mode itself differs from the Newtonian decay by 3.26 % A0
    (its stress lags by ≈ λ and its late decay is faster by ≈ λνk² = 4 %); the SPH run gives 3.10 %.
    Instead the amplitude is checked against the exact Oldroyd-B mode with I4's tolerance 3 % A0
    (measured 0.22 %).
    """
    eta_p, eta_f, lam = 1.0, 0.02, 1e-3
    raw = oldroyd_shear_wave_scene(eta_p=eta_p, lam=lam, eta_f=eta_f, ct_integrator="split_exact")
    t, a, _, status = shear_wave_amplitudes(raw, 1.25e-4, 400)
    assert status == "ok"
    nu = eta_p + eta_f
    report("I6", nu_eff_over_nu=_nu_eff(t, a) / nu)
    assert abs(_nu_eff(t, a) / nu - 1.0) <= 0.03, _nu_eff(t, a) / nu
    ref = maxwell_mode(t, SHEAR_A0, nu_f=eta_f, G=eta_p / lam, lam=lam)
    assert np.abs(a - ref).max() / SHEAR_A0 <= 0.03
