"""The settle: block (issue 9 item 4): damped settling before t = 0 with α frozen, gates that exist only
while settling, frames starting at rest after it, and the file recording that it ran."""
import warnings

import numpy as np
import torch

from torchsph.config import load_config
from torchsph.io import read_trajectory
from torchsph.simulate import Simulator, simulate

from ..helpers import dam_scene

MIX = [{"name": "water", "density": 1000.0, "viscosity": 0.01}, {"name": "heavy", "density": 2000.0, "viscosity": 0.01}]


def _gated(method="dfsph_ev", **over):
    raw = dam_scene(method=method, r=0.02, t_end=0.1, settle={"steps": 150},
                    boundaries=[{"shape": "box", "min": [0.0, 0.0], "max": [0.8, 0.5], "open_top": True},
                                {"shape": "plate", "center": [0.32, 0.3], "size": [0.04, 0.6], "angle_deg": 0.0,
                                 "until": "settle"}])
    raw.update(over)
    return raw


def test_gate_holds_the_column_while_settling_then_vanishes(tmp_path):
    raw = _gated()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim_no = Simulator(load_config(raw), settle=False)
        sim = Simulator(load_config(raw))
    gate = int(sim_no.walls.gate.sum())
    assert gate > 0 and sim.walls.num == sim_no.walls.num - gate and not bool(sim.walls.gate.any())
    assert sim.settle_steps == 150 and sim.state.t == 0.0
    f = sim.state.fluid
    assert float(f.v_phase.abs().max()) == 0.0  # frames start at rest
    assert float(f.x[:, 0].max()) < 0.30  # the column stayed behind the gate (at x ≈ 0.30)
    out = tmp_path / "g.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(load_config(raw), out=out)
    traj = read_trajectory(out)
    assert res.status == ["ok"] and traj.attrs["settled_steps"] == 150
    sc = traj["00000"]
    assert (sc.particle_type > 0).sum() == sim.walls.num
    assert np.abs(sc["velocity"][0][sc.particle_type == 0]).max() == 0.0
    assert sc["position"][-1][sc.particle_type == 0][:, 0].max() > 0.33  # released at t = 0: the dam breaks
    assert "until: settle" in traj.attrs["config"]


def test_settling_does_not_transport_alpha():
    """A two-density mixture with free drift (C_d = 0) and diffusion: α is bit-identical after settling."""
    raw = _gated("ours", phases=MIX, material={"C_d0": 0.0, "C_f": 0.02, "dynamic_drag": False, "alpha0": 0.0,
                                              "eta0": 0.01, "eta_max": 0.01},
                 fluids=[{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.5, 0.5]}])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim0 = Simulator(load_config(raw), settle=False)
        sim = Simulator(load_config(raw))
    assert torch.equal(sim.state.fluid.alpha, sim0.state.fluid.alpha)
    assert not torch.equal(sim.state.fluid.x, sim0.state.fluid.x)  # it did move
    eye = torch.eye(2, dtype=sim.state.fluid.C.dtype)
    assert torch.equal(sim.state.fluid.C, eye.expand_as(sim.state.fluid.C))


def test_settled_tank_is_quieter_than_a_lattice_start():
    raw = dam_scene(r=0.02, t_end=0.3, fluids=[{"shape": "box", "min": [0, 0], "max": [0.8, 0.3]}])
    raw["viscosity"] = 0.001
    speeds = []
    for settle in (None, {"steps": 600}):
        r = dict(raw, settle=settle) if settle else raw
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = simulate(load_config(r), keep_frames=True)
        assert res.status == ["ok"]
        v = [np.linalg.norm(a[0]["velocity"][a[0]["alpha"].sum(1) > 0.5], axis=1).mean() for a, _ in res.frames]
        speeds.append(max(v))
    assert speeds[1] < 0.5 * speeds[0], speeds
