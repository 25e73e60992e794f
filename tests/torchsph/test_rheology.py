"""Rheology closures, physics.md §D.2 U16 and §D.3 U17–U19."""

import pytest
import torch

from torchsph import rheology as rh

from ..measure import report

DT = torch.float64


def t(x):
    return torch.as_tensor(x, dtype=DT)


# ---------------------------------------------------------------- U16 shear rate
def test_u16_shear_rate():
    L = torch.zeros(3, 3, 3, dtype=DT)
    L[0, 0, 1] = 2.5  # simple shear v = (γ̇ y, 0, 0)
    L[1, 0, 0], L[1, 1, 1] = 0.7, -0.7  # planar extension
    L[2, 0, 1], L[2, 1, 0] = -3.0, 3.0  # rigid rotation
    g = rh.shear_rate(L)
    report("U16", max_abs_err=(g - t([2.5, 1.4, 0.0])).abs().max())
    assert torch.allclose(g, t([2.5, 1.4, 0.0]), rtol=1e-14, atol=1e-12)
    # 2D works too, and batch dims are preserved
    L2 = torch.zeros(4, 5, 2, 2, dtype=DT)
    L2[..., 0, 1] = 1.0
    assert rh.shear_rate(L2).shape == (4, 5)
    assert torch.allclose(rh.shear_rate(L2), torch.ones(4, 5, dtype=DT))


# ---------------------------------------------------------------- U17 eq. 27
def test_u17_thinning_factor():
    beta0, alpha0 = 0.25, 0.55
    a2 = t([0.0, alpha0 / 2, alpha0, 0.8, 1.0])
    b = rh.thinning_factor(a2, beta0, alpha0, 1e-6)
    assert abs(b[0].item() / beta0 - 1) < 1e-5  # α0/(α0 + ε)
    assert abs(b[1].item() / (beta0 / 2) - 1) < 1e-5
    assert torch.all(b[2:] == 0)
    assert torch.all(rh.thinning_factor(a2, beta0, 0.0) == 0)
    # per-particle parameter tensors (gathered from (S,)) and inputs untouched
    scene = torch.tensor([0, 0, 1, 1, 1])
    a2c = a2.clone()
    b2 = rh.thinning_factor(a2, t([0.25, 0.5])[scene], t([0.55, 0.0])[scene])
    assert torch.equal(a2, a2c)
    assert b2[0] == b[0] and torch.all(b2[2:] == 0)


# ---------------------------------------------------------------- U18 eq. 29
def test_u18_concentration_scaling():
    k = rh.concentration_scaling(t([0.0, 0.5, 0.9, 1.0]))
    ref = t([1.0, 2.297397, 15.848932, 0.05 ** -1.2])
    report("U18", max_rel_err=((k - ref) / ref).abs().max(), kappa1=k[3])
    assert torch.allclose(k, ref, rtol=2e-7)
    assert abs(k[3].item() - 36.411) < 1e-3


# ---------------------------------------------------------------- U19 eq. 31
S_PARAMS = dict(eta0=6.0, eta_max=10.0, alpha0=0.55, cross_l=10.0, cross_N=5.0, kappa_n=1.2,
                epsilon=1e-6)


def test_u19_limits():
    p = S_PARAMS
    a2 = t([0.3, 0.55, 0.7, 0.9, 1.0])
    kap = rh.concentration_scaling(a2)
    r = torch.clamp(a2 - p["alpha0"], min=0) / (1 - p["alpha0"] + p["epsilon"])
    es0 = kap * p["eta0"]

    def eta(g):
        return rh.effective_viscosity(a2, torch.full_like(a2, g), **p)

    report("U19", part="limits", high_shear_rel_err=((eta(1e6 / p["cross_l"]) - es0) / es0).abs().max(),
           zero_shear_rel_err=((eta(0.0) - es0 - (p["eta_max"] - es0) * r) / eta(0.0)).abs().max(),
           mid_rel_err=((eta(1.0 / p["cross_l"]) - 0.5 * (eta(0.0) + es0)) / es0).abs().max())
    assert torch.allclose(eta(1e6 / p["cross_l"]), es0, rtol=1e-9)  # lγ = 1e6
    assert torch.allclose(eta(0.0), es0 + (p["eta_max"] - es0) * r, rtol=1e-14)
    assert torch.allclose(eta(1.0 / p["cross_l"]), 0.5 * (eta(0.0) + es0), rtol=1e-14)  # lγ = 1
    # α_2 ≤ α0: κη0 for every γ
    for g in (0.0, 0.05, 1.0, 1e3):
        assert torch.allclose(eta(g)[:2], es0[:2], rtol=1e-14)
    # α0 = 0: η_s = η0 whatever α_2 and γ
    q = dict(p, alpha0=0.0)
    e = rh.effective_viscosity(a2, torch.full_like(a2, 0.3), **q)
    assert torch.all(e == 6.0)
    e = rh.effective_viscosity(a2, torch.full_like(a2, 0.3), **q, variant="vtphysics")
    assert torch.all(e == 6.0)


def test_u19_worked_value_S():
    a2 = t([0.9])
    kap_eta0 = rh.concentration_scaling(a2) * 6.0
    assert abs(kap_eta0.item() - 95.094) < 1e-3
    r = (0.9 - 0.55) / (1 - 0.55 + 1e-6)
    assert abs(r - 0.777776) < 1e-6
    g = torch.logspace(-4, 4, 200, dtype=DT)
    eta = rh.effective_viscosity(a2.expand_as(g), g, **S_PARAMS)
    report("U19", part="worked_S", kappa_eta0=kap_eta0, r=r, eta_s0=eta[0], eta_inf=eta[-1])
    assert abs(eta[0].item() - 28.910) < 2e-3  # γ → 0
    assert abs(eta[-1].item() - 95.094) < 1e-3  # γ → ∞
    assert torch.all(eta[1:] >= eta[:-1])  # thickening: dη/dγ ≥ 0
    assert rh.thickening_warning(6.0, 10.0, 0.55) is None


def test_u19_thinning_warning():
    msg = rh.thickening_warning(2.0, 20.0, 0.3)  # κ(0.3)·2 = 3.07 < 20
    assert msg is not None and "thins" in msg
    # α0 = 0 has no Cross term; η_max ≤ κη0 everywhere is fine
    assert rh.thickening_warning(2.0, 20.0, 0.0) is None
    assert rh.thickening_warning(2.0, 2.5, 0.65) is None  # κ(0.65)·2 = 7.0
    # per-scene tensors: only the second scene thins
    msg = rh.thickening_warning(t([6.0, 2.0]), t([10.0, 20.0]), t([0.55, 0.3]))
    assert msg is not None and "thins" in msg
    # restricted to the α_2 that occur: values far into the interval thicken again
    assert rh.thickening_warning(2.0, 20.0, 0.3, alpha2=t([0.1, 0.95])) is None
    assert rh.thickening_warning(2.0, 20.0, 0.3, alpha2=t([0.4])) is not None
    # the warned case indeed thins: η(0) > η(∞)
    a2 = t([0.4, 0.4])
    e = rh.effective_viscosity(a2, t([0.0, 1e5]), 2.0, 20.0, 0.3)
    assert e[0] > e[1]


def test_vtphysics_variant_thins_or_constant():
    a2 = t([0.2, 0.5, 0.9]).repeat_interleave(50)
    g = torch.logspace(-3, 3, 50, dtype=DT).repeat(3)
    e = rh.effective_viscosity(a2, g, 6.0, 10.0, 0.55, variant="vtphysics").view(3, 50)
    assert torch.all(e[:, 1:] <= e[:, :-1] + 1e-12)
    # γ → ∞: η0 ; γ = 0: η0 + (min(κη0, η_max) − η0) min(1, α_2/α0)
    kap = rh.concentration_scaling(t([0.2, 0.5, 0.9]))
    e0 = rh.effective_viscosity(t([0.2, 0.5, 0.9]), torch.zeros(3, dtype=DT), 6.0, 10.0, 0.55,
                                variant="vtphysics")
    ref = 6.0 + (torch.minimum(kap * 6.0, t(10.0)) - 6.0) * torch.clamp(t([0.2, 0.5, 0.9]) / 0.55,
                                                                         max=1)
    assert torch.allclose(e0, ref, rtol=1e-14)
    with pytest.raises(ValueError):
        rh.effective_viscosity(a2, g, 6.0, 10.0, 0.55, variant="bogus")


def test_cross_viscosity():
    g = t([0.0, 0.1, 1e6])
    mu = rh.cross_viscosity(g, 1.0, 5.0, 10.0, 2.0)
    assert torch.allclose(mu, t([5.0, 3.0, 1.0]), rtol=1e-10)
    assert rh.cross_viscosity(g.float(), 1.0, 5.0).dtype == torch.float32


def test_plot_fig4_values():
    from benchmarks.paper import plot_fig4 as mod
    # γ from 1e-7 1/s: the γ → 0 value below is independent of the Cross l, N (default l = 0.5 s, N = 1
    # leaves 1/(1 + lγ) = 0.9995 at γ = 1e-3, which would shift η_s by 0.03 Pa·s)
    data = mod.compute(n_rates=15, rate_min=1e-7)
    eta_s = torch.tensor(data["eta_s"], dtype=DT)
    eta_app = torch.tensor(data["eta_app"], dtype=DT)
    a2 = torch.tensor(data["alpha2"], dtype=DT)
    thick = a2 > data["params"]["alpha0"]
    assert torch.all(eta_s[thick, 1:] >= eta_s[thick, :-1])  # thickening interval
    assert torch.all(eta_s[~thick] == eta_s[~thick, :1])  # η_s flat below α0
    assert torch.all(eta_app[~thick, -1] < eta_app[~thick, 0])  # β thins below α0
    assert data["warning"] is None
    assert abs(data["eta_s"][-1][0] - 28.910) < 2e-3  # letter "S", γ → 0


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
