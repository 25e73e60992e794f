"""The elastic time-step limit of the stretched state (physics.md §B.3b): bound 3 with G·c_max.

* c_max is the largest eigenvalue of C, in closed form (2×2 and 3×3);
* ``dt: cfl`` takes the limit and records it as ``elastic`` (``dt_limit`` of the trajectory file);
* on a pre-stretched periodic shear wave (C = diag(c_max, 1), c_max ∈ {1, 3, 7}) the bound lies within 2× of
  the measured blow-up dt: runs at bound/2 stay stable, runs at 2 × bound blow up, and two bisection steps
  narrow the edge (the full bisection and Fig. 6: ``benchmarks/validation/elastic_limit.py``); at c_max = 7
  the rest-modulus limit blows up;
* a fixed dt is checked at set-up (c_max = 1, the high-shear η_s) and watched during the run (one warning).
"""
import math
import warnings

import pytest
import torch

from benchmarks.validation import elastic_limit as EL
from torchsph import timestep as ts
from torchsph.config import load_config
from torchsph.io import read_trajectory
from torchsph.simulate import TrajectoryOutput, run


@pytest.mark.parametrize("d", [2, 3])
def test_max_eigenvalue_closed_form(d):
    g = torch.Generator().manual_seed(1)
    A = torch.randn(2000, d, d, generator=g, dtype=torch.float64)
    C = A @ A.transpose(-1, -2) + 1e-3 * torch.eye(d, dtype=torch.float64)
    C[:5] = torch.eye(d, dtype=torch.float64)  # C = I (p = 0 in 3D)
    C[5] = torch.diag(torch.tensor([7.0] + [1.0] * (d - 1), dtype=torch.float64))
    torch.testing.assert_close(ts.max_eigenvalue(C), torch.linalg.eigvalsh(C)[..., -1], rtol=1e-12, atol=1e-12)


def test_elastic_limit_is_bound_three_with_the_stretched_modulus():
    G, lam, rho, s = 1.5e4, 0.05, 1000.0, 0.01
    assert float(ts.elastic_limit(G, 1.0, lam, rho, s, 2)) == float(ts.oldroyd_b_limit(G, lam, rho, s, 2))
    assert float(ts.oldroyd_b_limit(G, lam, rho, s, 2)) == pytest.approx(3.45e-3, rel=2e-3)  # physics.md §B.3b
    # λ ν_p k² ≫ 1: dt ≈ 2/(k c_e), c_e = sqrt(G c_max/ρ), so c_max = 7 gives 1/√7 of the rest bound
    r = float(ts.elastic_limit(G, 7.0, lam, rho, s, 2)) / float(ts.oldroyd_b_limit(G, lam, rho, s, 2))
    assert r == pytest.approx(1 / math.sqrt(7), rel=0.02)


@pytest.mark.parametrize("c_max", [1.0, 3.0, 7.0])
def test_shear_wave_blows_up_within_twice_the_bound(c_max):
    raw = EL.wave_scene(n=8)
    lim = EL.wave_limit(raw, c_max)
    assert lim["dt_limit"] == "elastic"
    bound = float(ts.elastic_limit(EL.WAVE_G, c_max, EL.WAVE_LAMBDA, 1.0, 0.05, 2))
    assert lim["bound"] == pytest.approx(bound, rel=1e-12)
    b = EL.bisect(lambda dt: EL.wave_blows_up(raw, c_max, dt, 100)[0], 0.5 * bound, 2.0 * bound, 2)
    assert b["bracketed"], b["runs"]  # stable at bound/2, blown up at 2 × bound
    assert 0.5 <= bound / b["hi"] and bound / b["lo"] <= 2.0
    if c_max == 7.0:  # the rest modulus alone (bound 3 as dt: cfl took it before physics.md §B.3b) is not enough
        rest = 0.8 * float(ts.oldroyd_b_limit(EL.WAVE_G, EL.WAVE_LAMBDA, 1.0, 0.05, 2))
        assert EL.wave_blows_up(raw, c_max, rest, 100)[0]


def test_dt_cfl_records_the_elastic_limit(tmp_path):
    raw = dict(EL.wave_scene(n=8), t_end=0.02, frame_dt=0.01)
    sim = EL.wave_sim(raw, 7.0)
    path = tmp_path / "wave.h5"
    run(sim, hooks=[TrajectoryOutput(path, sim)], handle_signals=False)
    t = read_trajectory(path)
    names = t.attrs["dt_limit_names"]
    assert {names[int(k)] for k in t["00000"].diagnostics["dt_limit"][1:]} == {"elastic"}
    assert sim.verdict()[0]["dt_limit"] == "elastic"


def test_fixed_dt_set_up_check_takes_the_high_shear_viscosity():
    """A thickening pure polymer: η_s = η_max = 2 at γ = 0, κη0 = 36.4 at high shear; the set-up elastic limit is
    that of κη0 (with c_max = 1), below the limit of the initial state."""
    raw = EL.wave_scene(n=8)
    raw["material"].update(alpha0=0.5, eta0=0.01, eta_max=0.02)
    sim = EL.wave_sim(raw, 1.0)
    info = sim._initial_info()
    at_rest = float(sim.method.dt_limits(sim.setup, sim.state, info)["elastic"])
    setup = float(sim.method.setup_limits(sim.setup, sim.state, info)["elastic"])
    kappa = 0.05 ** -1.2
    G = kappa * 0.01 / EL.WAVE_TAU
    assert setup == pytest.approx(0.8 * float(ts.elastic_limit(G, 1.0, EL.WAVE_LAMBDA, 1.0, 0.05, 2)), rel=1e-9)
    assert setup < 0.5 * at_rest


def test_fixed_dt_is_watched_against_the_stretched_state_once():
    """dt = 4 ms is within the rest limit (5.44 ms) of the wave: no warning at set-up; after C is stretched to
    c_max = 7 (limit 2.06 ms) one warning during the run, not one per step."""
    from torchsph.simulate import Simulator

    raw = dict(EL.wave_scene(n=8), dt=0.004, t_end=0.4, frame_dt=0.04)
    raw["phases"][0]["viscosity"] = 0.01  # no solvent warning (physics.md §3.3b)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sim = Simulator(load_config(raw), dtype=torch.float64)
    f = sim.state.fluid
    C = f.C.clone()
    C[:, 0, 0] = 7.0
    sim.set_fluid(C=C)
    with pytest.warns(UserWarning, match=r"dt = 0.004 s exceeds the elastic limit 0\.00[12]\d* s") as rec:
        for _ in range(3 * 20):
            sim.step(0.004)
    assert len([w for w in rec if "elastic limit" in str(w.message)]) == 1
