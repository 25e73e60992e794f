"""Inflow emitters (issue 26 item 1): layers placed on a lattice as the previous one clears the plane, a fixed
capacity with an active mask that pairs with nothing and enters no per-scene sum, the emitted energy as work,
padding rows in the file."""
import copy
import warnings

import numpy as np
import pytest
import torch

from torchsph.config import ConfigError, load_config
from torchsph.emitter import emitter_capacity, layer_offsets
from torchsph.io import read_trajectory
from torchsph.simulate import Simulator, run, simulate


def jet(method="dfsph_ev", dt=0.002, t_end=0.3, **over) -> dict:
    """A 2D jet (4 particles wide, 1 m/s, downwards) into an open tank, no initial fluid."""
    raw = {"dim": 2, "method": method, "particle_radius": 0.01, "dt": dt, "t_end": t_end, "frame_dt": 0.02,
           "domain": {"min": [-0.1, -0.1], "max": [0.7, 0.9]},
           "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [0.6, 0.4], "open_top": True},
                          {"shape": "emitter", "position": [0.3, 0.6], "direction": [0.0, -1.0], "width": 0.08,
                           "velocity": 1.0}]}
    raw.update(copy.deepcopy(over))
    return raw


def _mass(sim) -> np.ndarray:
    f = sim.state.fluid
    m = sim.layout.V0 * (f.alpha * sim.params.rho0[f.scene]).sum(1)
    m = torch.where(f.active, m, torch.zeros_like(m))
    return torch.zeros(sim.num_scenes, dtype=m.dtype).index_add(0, f.scene, m).numpy()


def _emitted_mass(sim) -> np.ndarray:
    out = np.zeros(sim.num_scenes)
    rho = sim.params.rho0.numpy()
    for e, sp in enumerate(sim.emitters.specs):
        out[sp.scene] += sim.emitters.layers[e] * sp.points * sim.layout.V0 * float(sp.alpha @ rho[sp.scene])
    return out


def test_config_keys_defaults_and_errors():
    sc = load_config(jet())[0]
    em = sc.boundaries[1]
    assert em.direction == [0.0, -1.0] and em.start == 0.0 and em.stop is None and em.alpha == [1.0]
    assert sc.fluids == []  # a scene fed by an emitter may start empty
    bad = jet()
    bad["boundaries"][1]["layers"] = 2
    with pytest.raises(ConfigError, match="layers"):
        load_config(bad)
    bad = jet()
    bad["boundaries"][1]["direction"] = [0.0, 0.0]
    with pytest.raises(ConfigError, match="zero vector"):
        load_config(bad)
    bad = jet()
    bad["boundaries"][1]["position"] = [0.3, 1.5]
    with pytest.raises(ConfigError, match="outside the domain"):
        load_config(bad)
    bad = jet()
    bad["boundaries"][1]["width"] = 0.005
    with pytest.raises(ConfigError, match="one spacing"):
        load_config(bad)
    bad = jet()
    bad["boundaries"].pop(1)
    with pytest.raises(ConfigError, match="fluids"):
        load_config(bad)
    bad = jet()
    bad["boundaries"][1]["nozzle_length"] = -0.1
    with pytest.raises(ConfigError, match="nozzle_length"):
        load_config(bad)


def _nozzle_region(sim, x):
    sp = sim.emitters.specs[0]
    xi = (x - torch.as_tensor(sp.position)) @ torch.as_tensor(sp.direction)
    return (xi >= -0.5 * sim.layout.s) & (xi <= sp.nozzle)


def test_the_nozzle_holds_the_jet_at_the_emitter_speed():
    """A viscous jet hangs from its nozzle: every particle in the nozzle (1.5 support radii ahead of the plane by
    default) moves at the emitter's velocity after each step. Without the nozzle (``nozzle_length: 0``) the whole
    jet falls freely: after 0.1 s its first layer moves at v + g t (± 2 %); with it, the viscous jet (ν = 0.05 m²/s)
    holds its first layer back to under v + 0.6 g t, and the gaps between its layers stay smaller."""
    out = {}
    for length in (None, 0.0):
        raw = jet(t_end=0.1, phases=[{"name": "honey", "density": 1000.0, "viscosity": 50.0}])
        if length is not None:
            raw["boundaries"][1]["nozzle_length"] = length
        sim = Simulator(load_config(raw), dtype=torch.float64)
        sp = sim.emitters.specs[0]
        assert sp.nozzle == pytest.approx(1.5 * sim.layout.h if length is None else 0.0)
        for _ in range(50):
            sim.step(0.002)
            f = sim.state.fluid
            held = f.active & _nozzle_region(sim, f.x)
            if length is None:
                v = f.v_phase[held]
                np.testing.assert_allclose(v[..., 1].numpy(), -1.0, rtol=1e-12)
                np.testing.assert_allclose(v[..., 0].numpy(), 0.0, atol=1e-12)
        f = sim.state.fluid
        y = np.sort(f.x[f.active][:, 1].numpy())[::-1]
        out[length] = (sim, float(np.diff(-y).max()), float(-f.v_phase[:sp.points, 0, 1].mean()))
        assert sim.status() == ["ok"]
    assert out[0.0][2] == pytest.approx(1.0 + 9.81 * 0.1, rel=0.02)  # without the nozzle: free fall
    assert out[None][2] < 1.0 + 0.6 * 9.81 * 0.1  # measured 1.41 m/s: held back by the jet hanging above it
    assert out[None][1] < out[0.0][1]  # and the layers stay closer (measured 0.026 against 0.038 m)


def test_layer_lattice_and_capacity():
    off = layer_offsets([0.0, -1.0], 0.08, 0.02, 2)
    assert off.shape == (4, 2)
    np.testing.assert_allclose(off[:, 1], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.diff(off[:, 0]), 0.02 * np.sign(np.diff(off[:, 0])[0]))
    sq = layer_offsets([0.0, 0.0, 1.0], 0.1, 0.02, 3, "square")
    disk = layer_offsets([0.0, 0.0, 1.0], 0.1, 0.02, 3, "disk")
    assert sq.shape == (25, 3) and 1 < disk.shape[0] < 25
    np.testing.assert_allclose(disk @ np.array([0.0, 0.0, 1.0]), 0.0, atol=1e-15)  # in the plane
    assert np.all(np.linalg.norm(disk, axis=1) <= 0.04 + 1e-12)
    em = load_config(jet(t_end=0.3))[0].boundaries[1]
    assert emitter_capacity(em, 0.3, 0.02) == 16  # layers due at 0, 0.02, ..., 0.30 s


def test_mass_in_domain_equals_mass_emitted():
    """ours (two phases, transport on): the fluid's mass is what the emitter placed, to round-off, every step."""
    raw = jet("ours", dt=0.001, t_end=0.12, phases=[{"name": "water", "density": 900.0, "viscosity": 0.02},
                                                    {"name": "polymer", "density": 1000.0, "viscosity": 1.0}])
    raw["boundaries"][1]["alpha"] = [0.3, 0.7]
    raw["fluids"] = [{"shape": "box", "min": [0.0, 0.0], "max": [0.6, 0.06], "alpha": [0.8, 0.2]}]
    sim = Simulator(load_config(raw), dtype=torch.float64)
    assert sim.emitters.layers == [1]  # the layer due at t = 0 is placed before the first frame
    f = sim.state.fluid
    body = torch.zeros_like(f.active)
    body[:sim.emitters.specs[0].first] = True
    m0 = (sim.layout.V0 * (f.alpha * sim.params.rho0[f.scene]).sum(1))[body].sum().item()  # the initial fluid
    seen = set()
    for _ in range(120):
        sim.step(0.001)
        seen.add(sim.emitters.layers[0])
        np.testing.assert_allclose(_mass(sim), m0 + _emitted_mass(sim), rtol=1e-12)
    assert len(seen) > 4 and sim.status() == ["ok"]
    f = sim.state.fluid
    assert int(f.active.sum()) == sim.layout.fluid_counts[0] - (sim.emitters.specs[0].layers - sim.emitters.layers[0]) * 4


def test_inactive_slots_pair_with_nothing_and_are_parked():
    sim = Simulator(load_config(jet()), dtype=torch.float64)
    for _ in range(30):
        sim.step(0.002)
    f = sim.state.fluid
    pairs = sim.geometry()
    off = ~f.active
    assert off.any() and f.active.any()
    for p in (pairs.ff,):
        i, j = (p.i, p.j) if not p.dense else (None, None)
        if i is not None:
            assert not off[i].any() and not off[j].any()
    assert torch.equal(pairs.counts, f.active.double().sum().reshape(1))
    np.testing.assert_array_equal(f.x[off].numpy(), sim.emitters.parked_x[off].numpy())
    assert float(f.v_phase[off].abs().max()) == 0.0


@pytest.mark.parametrize("backend", ["fused", "reference"])
def test_batch_with_an_emitter_equals_its_scenes_alone(backend):
    """float64, fixed dt: two emitter scenes (different α, speeds) and a plain dam break in one batch equal
    each scene run alone, bit for bit (on the default pair path, the fused one; and on the reference one)."""
    a = jet("ours", dt=0.001, t_end=0.06, name="a", phases=[{"name": "water", "density": 1000.0, "viscosity": 0.02},
                                                          {"name": "polymer", "density": 1000.0, "viscosity": 1.0}])
    a["boundaries"][1]["alpha"] = [0.2, 0.8]
    a["solver"] = {"pair_backend": backend}
    b = copy.deepcopy(a)
    b["name"] = "b"
    b["boundaries"][1].update(velocity=0.8, width=0.06, alpha=[0.7, 0.3])
    c = copy.deepcopy(a)
    c["name"] = "c"
    c["boundaries"].pop(1)
    c["fluids"] = [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.2]}]
    batch = Simulator(load_config({"scenes": [a, b, c]}), dtype=torch.float64)
    alone = [Simulator(load_config(r), dtype=torch.float64) for r in (a, b, c)]
    assert {s.pairs.pair_layout for s in [batch, *alone]} == {"edges" if backend == "reference" else "fused"}
    for _ in range(60):
        batch.step(0.001)
        for s in alone:
            s.step(0.001)
    off = 0
    for n, s in enumerate(alone):
        nf = s.layout.fluid_counts[0]
        fb, fa = batch.state.fluid, s.state.fluid
        for name in ("x", "v_phase", "alpha", "C"):
            assert torch.equal(getattr(fb, name)[off:off + nf], getattr(fa, name)), (n, name)
        if fa.active is not None:
            assert torch.equal(fb.active[off:off + nf], fa.active)
        off += nf
    assert batch.emitters.layers == [s.emitters.layers[0] for s in alone[:2]]
    assert batch.status() == ["ok"] * 3


@pytest.mark.parametrize("method", ["ours", "dfsph_ev"])
def test_emitter_scene_stays_ok_under_the_stability_criteria(method):
    """A short run with every criterion on (dt: cfl): ok, the energy budget with the inflow work not exceeded."""
    raw = jet(method, dt="cfl", t_end=0.3)
    if method == "ours":
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.02},
                         {"name": "polymer", "density": 1000.0, "viscosity": 1.0}]
        raw["boundaries"][1]["alpha"] = [0.2, 0.8]
    sim = Simulator(load_config(raw), dtype=torch.float64)
    res = run(sim, handle_signals=False)
    assert res.status == ["ok"], res.status
    v = sim.verdict()[0]
    assert v["energy_ratio"] < 0.1 and v["alpha_min"] >= -1e-9 and v["alpha_max"] <= 1 + 1e-9
    assert float(sim.monitor.W_in[0]) > 0  # the emitters' work was booked
    assert sim.emitters.layers[0] == sim.emitters.specs[0].layers  # every layer placed by t_end


def test_inflow_work_enters_the_energy_budget():
    """Without booking the emitted energy as work, the same run breaches the energy criterion."""
    sim = Simulator(load_config(jet(t_end=0.1)), dtype=torch.float64)
    sim.monitor.add_inflow = lambda newly, fluid: None  # forget the inflow work (and the emitted mass)
    res = run(sim, handle_signals=False)
    assert res.status[0].startswith("unstable: energy"), res.status


def test_trajectory_padding_rows(tmp_path):
    out = tmp_path / "jet.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(load_config(jet(t_end=0.1)), out=out)
    assert res.status == ["ok"]
    sc = read_trajectory(out)["00000"]
    ft = sc["frame_particle_type"]
    static = sc.particle_type
    assert ft.shape == (sc.num_frames, static.shape[0])
    pad = ft == -1
    n_slots = static.shape[0] - int((static != 0).sum())
    assert not pad[0, :4].any() and pad[0, 4:n_slots].all()  # at t = 0 the first layer (4 points) is placed
    assert pad[0].sum() > pad[2].sum() > pad[3].sum() > 0  # fewer padding rows as the jet runs
    assert pad[-1].sum() == 0  # the capacity is the layers due by t_end: all placed
    assert np.isnan(sc["position"][pad]).all() and np.isfinite(sc["position"][~pad]).all()
    assert (sc["velocity"][pad] == 0).all() and (sc["alpha"][pad] == 0).all()
    assert (ft[:, static != 0] == static[static != 0]).all()  # walls keep their type
    np.testing.assert_array_equal(sc.particle_type_at(2), ft[2])
    n_fluid = (ft == 0).sum(1)
    np.testing.assert_array_equal(n_fluid, sc.diagnostics["fluid_particles"])
    V0 = float(read_trajectory(out).attrs["V0"])
    np.testing.assert_allclose(sc.diagnostics["emitted_volume"][:, 0], n_fluid * V0, rtol=1e-6)
    np.testing.assert_allclose(sc.diagnostics["phase_volume"], sc.diagnostics["emitted_volume"], rtol=1e-5)


def test_render_and_export_skip_padding_rows(tmp_path):
    from torchsph.export import export_vtk
    from torchsph.render import render

    out = tmp_path / "jet.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        simulate(load_config(jet(t_end=0.06)), out=out)
    files = export_vtk(out, tmp_path / "vtk")
    sc = read_trajectory(out)["00000"]
    first = next(p for p in files if p.name.endswith("_00001.vtp")).read_text()
    n_present = int((sc["frame_particle_type"][1] != -1).sum())
    assert f'NumberOfPoints="{n_present}"' in first and n_present < len(sc.particle_type)
    png = render(out, tmp_path / "jet.png", frame=1)
    assert png.is_file() and png.stat().st_size > 0
