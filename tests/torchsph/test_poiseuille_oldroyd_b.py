"""physics.md I5, the Oldroyd-B channel with *moving* particles (tests/flows.py's channel: periodic in x,
8 × 20 particles across L = 1, 2-layer walls with V_b = V0, F = 8 m/s², ρ = 1, Morris solvent viscosity,
dt = 0.5 ms, t = 1.2 s), as a pure polymer: α = (0, 1), α0 = 0 ⇒ η_s = η0 = η_p, σ = η_p (C − I)/λ.

The existing tests/torchsph/test_flows.py covers static particles with the default (symmetric) stress form and
moving particles with ``stress_form: difference`` (profile and |v_y| only). Here: the default form with
moving particles (I5 as written), the difference form against all I5 tolerances, η_f = 0, and the default
form with ``material.artificial_stress`` (physics.md §1.2), which removes the transverse motion but biases
the flow (docs/physics_decisions.md §9), so the xfail stays.

The profile is compared with the Newtonian series (ν = (η_p + η_f)/ρ = 1) only at t ≥ 0.6 s: the
Oldroyd-B start-up overshoots (elastic), so early times are not the Newtonian transient.
"""
import pytest

from ..measure import report
from .scenes import artificial_stress_weight, biased_channel_errors, channel_errors, oldroyd_channel, run_channel

DT_CH = 5e-4
LAM = 0.05
SAMPLES = (0.6, 0.8, 1.0, 1.2)


def _i5_figures(raw, lam=LAM, samples=SAMPLES, quiet=True):
    sim, snaps = run_channel(raw, DT_CH, samples, quiet=quiet)
    return sim, {t: channel_errors(*snaps[t], t, lam) for t in samples}


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "known issue: with moving particles the symmetric (momentum-conserving) stress divergence develops "
    "transverse motion after ~0.7 s. Measured at t = 1.2 s: profile 3.1 % (passes 5 %), but max |v_y| = 7.2 % "
    "of the peak (> 1 %), C_xy error 10.2 % (> 5 %), C_xx − 1 error 80 % (> 10 %); |v_y| is 0.27 % at 0.6 s and "
    "6.8 % at 0.8 s. stress_form: difference does not show it (test below)."))
def test_i5_oldroyd_b_moving_particles_default_stress_form():
    """I5 Oldroyd-B (η_p = 0.95, η_f = 0.05, λ = 0.05), moving particles, default stress form: at 1.2 s the
    profile within 5 %, C_xy within 5 % and C_xx − 1 within 10 % (excluding the wall rows), and at every
    sample t ∈ {0.6, 0.8, 1.0, 1.2} s |v_y| ≤ 1 % of the peak velocity."""
    sim, fig = _i5_figures(oldroyd_channel(0.95, 0.05, LAM))
    end = fig[1.2]
    report("I5", part="oldroyd_b_moving_symmetric", status=sim.status()[0], profile=end["profile"], cxy=end["cxy"],
           cxx=end["cxx"], vy_max=max(f["vy"] for f in fig.values()))
    assert sim.status() == ["ok"]
    assert end["profile"] <= 0.05, end
    assert max(f["vy"] for f in fig.values()) <= 0.01, {t: f["vy"] for t, f in fig.items()}
    assert end["cxy"] <= 0.05, end
    assert end["cxx"] <= 0.10, end


@pytest.mark.slow
def test_i5_artificial_stress_removes_the_transverse_motion_with_a_known_bias():
    """The default form with the artificial stress (ε = 0.3, n = 4, walls mirroring R; physics.md §1.2): the
    transverse instability is gone, |v_y| ≤ 1 % of the peak at every sample (measured ≤ 0.69 %, off 6.4 %),
    and what it costs is the bias it predicts. On a smooth flow R acts as the extra stress −ε k σ₊ (k = 0.674,
    the lattice weight of f⁴), which in shear removes ≈ ε k/2 of the polymer shear stress: the flow runs
    ≈ 12 % fast, so I5 itself fails (profile 10.5–12 %, C_xx − 1 13–26 %: docs/physics_decisions.md §9).
    Against the steady flow with that bias the profile is within 5 % at every sample (measured ≤ 2.8 %) and
    C_xx − 1 within 15 % (measured ≤ 11.7 %); against the plain solution the profile misses by more than 5 %."""
    raw = oldroyd_channel(0.95, 0.05, LAM)
    raw["material"].update(artificial_stress=True, artificial_stress_epsilon=0.3, artificial_stress_n=4.0)
    sim, snaps = run_channel(raw, DT_CH, SAMPLES)
    k = artificial_stress_weight()
    fig = {t: {**channel_errors(*snaps[t], t, LAM), **biased_channel_errors(snaps[t][0], snaps[t][1], snaps[t][3],
                                                                           0.3, k, LAM)} for t in SAMPLES}
    report("I5", part="oldroyd_b_moving_artificial_stress", status=sim.status()[0],
           vy_max=max(f["vy"] for f in fig.values()), profile_max=max(f["profile"] for f in fig.values()),
           profile_biased_max=max(f["profile_biased"] for f in fig.values()),
           cxx_max=max(f["cxx"] for f in fig.values()), cxx_biased_max=max(f["cxx_biased"] for f in fig.values()))
    assert sim.status() == ["ok"]
    for t, f in fig.items():
        assert f["vy"] <= 0.01, (t, f)
        assert f["profile_biased"] <= 0.05, (t, f)
        assert f["cxx_biased"] <= 0.15, (t, f)
        assert f["profile"] > 0.05, (t, f)  # the bias is real: this is why the option stays off


@pytest.mark.slow
def test_i5_oldroyd_b_moving_particles_difference_form_all_tolerances():
    """The same channel with ``stress_form: difference`` meets every I5 tolerance at every sample time
    t ∈ {0.6, 0.8, 1.0, 1.2} s: profile ≤ 5 % (measured ≤ 4.5 %), |v_y| ≤ 1 % of the peak (≤ 0.34 %),
    C_xy ≤ 5 % (≤ 2.4 %), C_xx − 1 ≤ 10 % (≤ 8.0 %), excluding the first fluid row at each wall."""
    sim, fig = _i5_figures(oldroyd_channel(0.95, 0.05, LAM, stress_form="difference"))
    report("I5", part="oldroyd_b_moving_difference", profile=max(f["profile"] for f in fig.values()),
           cxy=max(f["cxy"] for f in fig.values()), cxx=max(f["cxx"] for f in fig.values()),
           vy_max=max(f["vy"] for f in fig.values()))
    assert sim.status() == ["ok"]
    for t, f in fig.items():
        assert f["profile"] <= 0.05, (t, f)
        assert f["vy"] <= 0.01, (t, f)
        assert f["cxy"] <= 0.05, (t, f)
        assert f["cxx"] <= 0.10, (t, f)


@pytest.mark.slow
def test_i5_oldroyd_b_without_solvent_viscosity_is_wrong():
    """physics.md I5: with η_f = 0 the run must be expected-to-fail/unstable (zero-energy modes of ∇·σ(∇v)).

    Documented, not hidden: η_p = 1, η_f = 0, moving particles, default stress form. The driver does *not*
    flag the run (status "ok" — its failure checks are finiteness, speed and domain only), but the profile
    is 16–70 % off the analytic one at every sample t ∈ {0.6, 0.8, 1.0, 1.2} s (measured 70 / 22 / 16 / 31 %)
    and max |v_y| is 32–58 % of the peak at those times. Asserted: the run is marked unstable, or it fails
    the I5 profile tolerance (5 %) at every sample and |v_y| exceeds 10 % of the peak at some sample.
    The config-time warning of physics.md §3.3b (η_f < 1e-3 η_p) is emitted.
    """
    with pytest.warns(UserWarning, match="checkerboard"):
        sim, fig = _i5_figures(oldroyd_channel(1.0, 0.0, LAM), quiet=False)
    report("I5", part="eta_f_0", status=sim.status()[0], profile_min=min(f["profile"] for f in fig.values()),
           profile_max=max(f["profile"] for f in fig.values()), vy_max=max(f["vy"] for f in fig.values()))
    if sim.status() != ["ok"]:
        assert sim.status()[0].startswith("unstable")
        return
    assert min(f["profile"] for f in fig.values()) > 0.05, {t: f["profile"] for t, f in fig.items()}
    assert max(f["vy"] for f in fig.values()) > 0.10, {t: f["vy"] for t, f in fig.items()}
