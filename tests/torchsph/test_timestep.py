"""The adaptive step (issue 9 item 1): the limits of physics.md §B against the spec's worked values, each
method's limits binding where they should, the frame diagnostics naming the limit, the config-time
warning for a fixed dt that breaks one."""
import math
import warnings

import pytest
import torch

from torchsph import timestep as ts
from torchsph.config import load_config
from torchsph.io import read_trajectory
from torchsph.simulate import Simulator, simulate

from ..helpers import dam_scene


def test_limits_reproduce_the_worked_example_of_physics_b3():
    """physics.md §B.3: 3D, s = 1 cm, ρ = 1000, cη = 7 Pa s, λ = 6 ms: Oldroyd-B (Alg-1) 7.4 ms, Morris
    4.9 ms, Monaghan explicit 2.0 ms; the 2λ bound is 12 ms."""
    s, rho, ceta, lam = 0.01, 1000.0, 7.0, 0.006
    nu = ceta / rho
    assert float(ts.oldroyd_b_limit(ceta / lam, lam, rho, s, 3)) == pytest.approx(7.41e-3, rel=2e-3)
    assert float(ts.viscous_limit(nu, s, 0.344)) == pytest.approx(4.91e-3, rel=2e-3)
    assert float(ts.viscous_limit(nu, s, 0.140)) == pytest.approx(2.0e-3, rel=2e-3)
    assert float(ts.oldroyd_b_limit(1e-9, lam, rho, s, 3)) == pytest.approx(2 * lam, rel=1e-6)  # λν_p k² ≪ 1
    assert math.isinf(float(ts.oldroyd_b_limit(0.0, lam, rho, s, 3)))
    assert float(ts.diffusion_limit(0.1, s, 3)) == pytest.approx(0.69 * s * s / 0.1)
    assert float(ts.beta_limit(0.5, 3.0)) == pytest.approx(1 / (0.5 * 5))
    assert ts.force_limit(9.81, 0.04) == pytest.approx(0.25 * math.sqrt(0.04 / 9.81))
    assert ts.cfl_limit(2.0, 0.02, 0.4) == pytest.approx(0.004)


def _binding(raw, steps=5):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(load_config(dict(raw, dt="cfl")), dtype=torch.float64)
        for _ in range(steps):
            dt = sim.stable_dt()
            sim.step(dt)
    return sim.dt_bound, dt


def test_each_method_binds_by_its_own_limit():
    # a very viscous baseline: the explicit viscous limit of physics.md §B.2
    name, dt = _binding(dam_scene(r=0.02, viscosity=50.0))
    assert name == "viscosity" and dt == pytest.approx(0.8 * 0.153 * 0.04 ** 2 / 0.05, rel=1e-6)
    # IMM with a viscous polymer phase
    imm = dam_scene(method="imm", r=0.02, phases=[{"name": "water", "density": 1000.0, "viscosity": 0.001},
                                                   {"name": "polymer", "density": 1000.0, "viscosity": 100.0}],
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.5, 0.5]}])
    assert _binding(imm)[0] == "viscosity"
    # ours: λ = 1 ms with the Euler conformation update (the case: 5 ms steps before)
    ours = dam_scene(method="ours", r=0.02, phases=[{"name": "water", "density": 1000.0, "viscosity": 0.01},
                                                    {"name": "polymer", "density": 1000.0, "viscosity": 0.01}],
                     material={"relaxation_time": 1e-3, "C_f": 0.0, "alpha0": 0.0, "eta0": 0.01, "eta_max": 0.01},
                     fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.0, 1.0]}])
    name, dt = _binding(ours)
    assert name == "euler_conformation" and dt == pytest.approx(0.8e-3)
    # ours: a stiff polymer (G = η/λ large) sets the Oldroyd-B mode limit, in the stretched state of physics.md
    # §B.3b (G·c_max, c_max ≥ 1 once the fall stretches C): the limit `elastic`
    stiff = dam_scene(**{**ours, "material": {"relaxation_time": 0.05, "C_f": 0.0, "alpha0": 0.0, "eta0": 5000.0,
                                              "eta_max": 5000.0}})
    assert _binding(stiff)[0] == "elastic"
    # ours: strong diffusion sets physics.md §B.5
    diff = dam_scene(**{**ours, "material": {"relaxation_time": 0.05, "C_f": 1.0, "alpha0": 0.0, "eta0": 0.01,
                                             "eta_max": 0.01}})
    name, dt = _binding(diff)
    assert name == "diffusion" and dt == pytest.approx(0.8 * 0.76 * 0.04 ** 2 / 1.0, rel=1e-6)


def test_frames_record_dt_and_the_limit_that_bound_it(tmp_path):
    out = tmp_path / "d.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        simulate(load_config(dam_scene(r=0.01, dt="cfl", t_end=0.4, frame_dt=0.05)), out=out)
    t = read_trajectory(out)
    d = t["00000"].diagnostics
    names = t.attrs["dt_limit_names"]
    bound = [names[int(k)] for k in d["dt_limit"][1:]]
    # at rest the 5 ms cap, which the pressure-iteration limit shortens while the cold-started solve needs
    # more than half its cap, then the CFL as the column falls
    assert bound[0] in ("dt_max", "iterations") and "cfl" in bound
    assert (d["dt"][1:] > 0).all() and (d["dt_min"][1:] <= d["dt"][1:] + 1e-15).all()


def test_fixed_dt_above_a_hard_limit_warns_at_config_time():
    raw = dam_scene(r=0.02, viscosity=50.0, dt=0.004, frame_dt=0.04)
    with pytest.warns(UserWarning, match=r"dt = 0.004 s exceeds the viscosity limit 0.00392 s"):
        Simulator(load_config(raw))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Simulator(load_config(dam_scene(r=0.02, viscosity=0.01)))  # no warning within the limits


def test_iteration_limit_shrinks_after_hard_solves_and_recovers():
    """The pressure-iteration controller of adaptive dt (docs/physics_decisions.md), by hand: cap 100."""
    assert ts.iteration_limit(math.inf, 2e-3, 100, 100) == pytest.approx(1e-3)  # capped: half the last step
    assert ts.iteration_limit(math.inf, 2e-3, 60, 100) == pytest.approx(1.6e-3)  # > 50 %: x 0.8
    assert ts.iteration_limit(1e-3, 2e-3, 30, 100) == 1e-3  # between 25 % and 50 %: held
    assert ts.iteration_limit(1e-3, 1e-3, 10, 100) == pytest.approx(1.25e-3)  # < 25 %: grows back
    assert ts.iteration_limit(math.inf, 1e-3, 10, 100) == math.inf  # an easy solve never binds


def test_hard_pressure_solves_shorten_the_adaptive_step():
    """A 2D column of 30 rows at rest with a cold-started solve capped at 20 iterations: the first 5 ms step
    hits the cap, so it is redone in halves (still covering the 5 ms) and the next step is bound by
    'iterations' at half of it."""
    raw = dam_scene(dt="cfl", r=0.005)
    raw["solver"] = {"max_iterations": 20, "min_iterations": 2}
    sim = Simulator(load_config(raw))
    dt0 = sim.stable_dt()
    info = sim.step(dt0)
    assert int(info.inc.iterations.max()) == 20
    assert sim.rejected_steps >= 1 and float(sim.state.t) == pytest.approx(dt0)
    dt1 = sim.stable_dt()
    assert sim.dt_bound == "iterations" and dt1 == pytest.approx(0.5 * dt0)


def test_a_capped_adaptive_step_is_redone_in_halves():
    """The r = 2.5 mm dam break's failure, small: a 2D column of 30 rows from rest, iteration cap 30. The
    first 5 ms step caps; redone in halves, no accepted step of the first 0.05 s has a capped pass, and the
    run stays stable (the pressure-cap criterion would trip at 1 % of capped steps)."""
    raw = dam_scene(dt="cfl", r=0.005, t_end=0.05, frame_dt=0.05)
    raw["solver"] = {"max_iterations": 30, "min_iterations": 2}
    sim = Simulator(load_config(raw))
    capped = 0
    t = 0.0
    while t < 0.05 - 1e-12:
        dt = min(sim.stable_dt(), 0.05 - t)
        info = sim.step(dt)
        t += dt
        capped += int(info.inc.capped.any())
    assert sim.rejected_steps >= 1 and capped == 0
    assert sim.status() == ["ok"]
    assert float(sim.state.t) == pytest.approx(0.05)
