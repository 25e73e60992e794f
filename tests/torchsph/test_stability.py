"""The stability criteria of physics.md §B in every run (issue 9): each trips on a crafted scene, healthy
scenes trip none, a breach freezes only its own scene, and the status says criterion, value, bound, time."""
import copy
import math
import warnings

import pytest
import torch

from torchsph.config import load_config
from torchsph.simulate import Simulator, simulate

from ..helpers import dam_scene, tank_scene
from .scenes import mixture_box, periodic_box


def _run(raw, steps=None, dtype=torch.float64, t_end=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(load_config(raw), dtype=dtype, t_end=t_end)


def _status(raw, **kw):
    return _run(raw, **kw).status[0]


def _criterion(status: str) -> str:
    return status.split(": ", 1)[1].split(" ", 1)[0] if status.startswith("unstable: ") else status


def test_status_names_criterion_value_bound_and_time():
    raw = dam_scene(r=0.02, t_end=0.2, solver={"stability": {"max_speed": 0.5}})
    st = _status(raw)
    assert st.startswith("unstable: speed (") and " m/s vs 0.5 m/s) at t=" in st, st


def test_healthy_scenes_trip_nothing():
    """A dam break with the adaptive step, a tank at rest, a zero-gravity periodic box moving at 1 m/s and
    physics.md U22's mixture box (random velocities, no jitter) all end ok."""
    raws = [dam_scene(r=0.02, t_end=0.4, dt="cfl"),
            dam_scene(r=0.02, t_end=0.3, fluids=[{"shape": "box", "min": [0, 0], "max": [0.8, 0.3]}]),
            periodic_box("dfsph_ev", 10, 10, 0.05, fluids=[{"shape": "box", "min": [0, 0], "max": [0.5, 0.5],
                                                             "velocity": [1.0, 0.0]}], viscosity=0.1)]
    for raw in raws:
        raw = dict(raw, t_end=min(raw.get("t_end", 0.3), 0.3), frame_dt=0.1)
        assert _status(raw) == "ok", raw
    raw = mixture_box("ours")
    raw["solver"].pop("stability")
    raw.update(t_end=0.05, frame_dt=0.05)
    sim = Simulator(load_config(raw), dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    f = sim.state.fluid
    sim.set_fluid(v_phase=1e-2 * torch.randn(f.v_phase.shape, generator=g, dtype=f.v_phase.dtype))
    for _ in range(50):
        sim.step(1e-3)
    sim.finish()
    assert sim.status() == ["ok"]


def test_breach_freezes_only_its_scene():
    """A NaN injected into one scene of a batch: that scene is frozen as 'finite', the other goes on."""
    a, b = dam_scene(r=0.02, name="a", t_end=0.1), dam_scene(r=0.02, name="b", t_end=0.1)
    sim = Simulator(load_config({"scenes": [a, b]}), dtype=torch.float64)
    f = sim.state.fluid
    v = f.v_phase.clone()
    v[f.scene == 1][0]  # noqa: B018  (scene 1 exists)
    v[torch.nonzero(f.scene == 1)[0, 0], 0, 0] = math.nan
    sim.set_fluid(v_phase=v)
    x_frozen = None
    for k in range(20):
        sim.step(1e-3)
        if k == 0:
            x_frozen = sim.state.fluid.x[sim.state.fluid.scene == 1].clone()
    st = sim.status()
    assert st[0] == "ok" and _criterion(st[1]) == "finite", st
    torch.testing.assert_close(sim.state.fluid.x[sim.state.fluid.scene == 1], x_frozen, rtol=0, atol=0)
    assert float(sim.state.fluid.v[sim.state.fluid.scene == 0].norm(dim=1).max()) > 0.05  # scene a falls on


def test_domain_and_speed():
    raw = dam_scene(t_end=0.2, domain={"min": [-0.1, -0.1], "max": [0.9, 0.45]},
                    fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.3, 0.3], "velocity": [0.0, 3.0]}])
    assert _criterion(_status(raw)) == "domain"
    raw = dam_scene(r=0.02, t_end=0.2, fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.3, 0.3],
                                                "velocity": [9.0, 0.0]}])
    raw["solver"] = {"stability": {"max_speed": 5.0}}
    assert _criterion(_status(raw)) == "speed"


def _compressed_block(**stability):
    """physics.md I1's block: 10 × 10 particles compressed to φ_max ≈ 1.10 on a floor, at rest."""
    raw = tank_scene(nx=10, ny=10, eta=0.01, solver={"max_iterations": 1, "min_iterations": 1, "stability": stability})
    sim = Simulator(load_config(raw), dtype=torch.float64)
    f = sim.state.fluid
    c = torch.tensor([0.25, 0.0], dtype=torch.float64)
    scale = 1.0 / 1.10 ** 0.5
    x = c + (f.x - c) * scale
    x[:, 1] = x[:, 1] + 0.5 * 0.05 * (1 - scale)
    sim.set_fluid(x=x)
    return sim


def test_pressure_solve_starved_trips_volume_mean_then_pressure_cap():
    """One Jacobi iteration per step cannot decompress I1's block at once: the run average of the volume
    error trips; with that bound lifted, the share of capped steps trips."""
    lift = {"average_min_steps": 20, "max_volume_error": 10.0, "max_speed": 100.0, "energy_tolerance": 100.0}
    for stability, expected in ((lift, "volume_mean"), (dict(lift, mean_volume_error=1.0), "pressure_cap")):
        sim = _compressed_block(**stability)
        for _ in range(40):
            sim.step(1e-3)
        assert _criterion(sim.status()[0]) == expected, sim.status()


def test_a_short_healthy_run_with_one_capped_start_up_step_stays_ok():
    """The short-run rule (torchsph.stability): Fig. 10 run to t = 0.03 s (30 steps of 1 ms) caps its cold-started
    first pressure pass in each scene, 1/30 of the steps against the 1 % bound, and ends ok (it read
    ``unstable: pressure_cap (0.0333 …)`` before the rule); the full-length run is ok too."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "fig10_bonding_2d_pas.yaml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(load_config(path, ["t_end=0.03", "frame_dt=0.03"]))
    from torchsph.simulate import run

    res = run(sim, handle_signals=False)
    assert sim.monitor.steps == 30 and sim.monitor.capped.tolist() == [1.0, 1.0]
    assert res.status == ["ok", "ok"], res.status


def test_a_short_run_that_keeps_capping_still_trips():
    """The short-run rule tolerates what a window of average_min_steps = 100 clean steps would: a 30-step run whose
    every pass is capped (I1's block with one Jacobi iteration) still ends volume_mean, and with that bound lifted
    pressure_cap, with the plain share of the run (here 0.5: every other step caps) in its status."""
    lift = {"max_volume_error": 10.0, "max_speed": 100.0, "energy_tolerance": 100.0}
    for stability, expected in ((lift, "volume_mean"), (dict(lift, mean_volume_error=1.0), "pressure_cap")):
        sim = _compressed_block(**stability)
        for _ in range(30):
            sim.step(1e-3)
        assert sim.status()[0] == "ok"  # not judged during a run shorter than average_min_steps
        sim.finish()
        st = sim.status()[0]
        assert _criterion(st) == expected, st
    share = float(st.split("pressure_cap (", 1)[1].split(" ", 1)[0])
    assert share == pytest.approx(sim.monitor.capped.item() / 30, rel=5e-3) and share > 0.3, st


def test_absurd_dt_trips_volume_max_then_energy():
    """A fixed dt of 8 ms (the force/CFL limits give ~2 ms near the impact): the collapse overshoots the volume
    bound; with the volume and speed bounds lifted, the energy created by the position correction trips."""
    raw = dam_scene(r=0.01, t_end=0.5, dt=0.008, frame_dt=0.04)
    raw["solver"] = {"stability": {"max_speed": 1e3}}
    assert _criterion(_status(raw)) == "volume_max"
    raw = periodic_box("dfsph_ev", 12, 12, 0.05, jitter=0.3, viscosity=0.01)  # compressed and stretched lattice
    raw.update(t_end=0.05, frame_dt=0.05)
    raw["solver"]["stability"] = {"max_speed": 1e3, "max_volume_error": 10.0}
    assert _criterion(_status(raw)) == "energy"


def test_relaxation_much_faster_than_dt_trips_conformation():
    """λ ≪ dt with the explicit Euler conformation update (physics.md §B.3 needs dt ≤ λ): SPD clamps."""
    raw = dam_scene(method="ours", r=0.02, t_end=0.2, dt=0.002,
                    phases=[{"name": "water", "density": 1000.0, "viscosity": 0.01},
                            {"name": "polymer", "density": 1000.0, "viscosity": 0.01}],
                    material={"relaxation_time": 2e-4, "alpha0": 0.0, "eta0": 1.0, "eta_max": 1.0, "C_d0": 1.0},
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.0, 1.0]}])
    with pytest.warns(UserWarning, match="euler_conformation limit"):
        Simulator(load_config(raw))
    assert _criterion(_status(raw)) == "conformation"


def test_fractions_outside_the_unit_interval_trip_alpha():
    """The transport limiter and round-off guard keep α in [0, 1]; a state that is not (injected into one
    particle, C_d = 1 and C_f = 0 so nothing moves α) is caught."""
    raw = dam_scene(method="imm", r=0.02, t_end=0.1, material={"C_d0": 1.0, "C_f": 0.0},
                    phases=[{"name": "water", "density": 1000.0, "viscosity": 0.01},
                            {"name": "heavy", "density": 1000.0, "viscosity": 0.01}],
                    fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.5, 0.5]}])
    sim = Simulator(load_config(raw), dtype=torch.float64)
    a = sim.state.fluid.alpha.clone()
    a[0] = torch.tensor([1.2, -0.2], dtype=a.dtype)
    sim.set_fluid(alpha=a)
    sim.step(1e-3)
    assert _criterion(sim.status()[0]) == "alpha", sim.status()


def test_disabled_criteria_keep_the_basic_checks():
    raw = dam_scene(r=0.02, t_end=0.3, solver={"max_iterations": 1, "min_iterations": 1,
                                               "stability": {"enabled": False}})
    assert _status(raw) == "ok"
    raw = copy.deepcopy(raw)
    raw["fluids"][0]["velocity"] = [0.0, 3.0]
    raw["domain"] = {"min": [-0.1, -0.1], "max": [0.9, 0.45]}
    assert _criterion(_status(raw)) == "domain"
