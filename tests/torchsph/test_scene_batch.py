"""Unit tests of torchsph/scene.py: the batched layout of architecture.md §2 and the checks of build_batch.

Layout: all fluid particles of all scenes first (scene after scene), boundary particles after (a separate
tensor set, appended after the fluid in the driver's index space and in every output frame); ``scene``
ids per particle; per-scene parameters as (S, ...) tensors. V0 = s^d, or in 2D by default the calibrated
1/Σ_j W_ij of an interior lattice particle (physics.md §0), so that φ = 1 exactly in the interior.
"""
import copy

import numpy as np
import pytest
import torch

from torchsph import geometry as geo
from torchsph.boundary import akinci_volumes
from torchsph.config import ConfigError, load_config
from torchsph.kernels import cubic_spline
from torchsph.neighbors import radius_pairs
from torchsph.scene import build_batch, lattice_offsets, lattice_volume
from torchsph.viscoelastic import stress_time

from .scenes import make_sim

DT = torch.float64
S = 0.05


def _scene(col=(0.2, 0.3), name="a", **over):
    raw = {"dim": 2, "method": "ours", "particle_radius": S / 2, "dt": 1e-3, "t_end": 0.1, "frame_dt": 0.01,
           "name": name, "domain": {"min": [-0.2, -0.2], "max": [0.8, 0.8]},
           "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                      {"name": "polymer", "density": 1200.0, "viscosity": 1.0}],
           "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [0.5, 0.5], "open_top": True}],
           "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": list(col), "alpha": [0.3, 0.7],
                       "velocity": [0.1, -0.2]}]}
    raw.update(copy.deepcopy(over))
    return raw


def _batch(*raws, dtype=DT):
    cfg = load_config({"scenes": list(raws)} if len(raws) > 1 else raws[0])
    return build_batch(cfg, dtype=dtype)


def test_two_scenes_layout_counts_ids_and_parameters():
    a = _scene((0.2, 0.3), "a")
    b = _scene((0.25, 0.15), "b", gravity=[0.0, -5.0], material={"C_d0": 0.3, "relaxation_time": 0.02},
               phases=[{"name": "water", "density": 900.0, "viscosity": 0.02},
                       {"name": "polymer", "density": 1500.0, "viscosity": 1.0}])
    bt = _batch(a, b)
    f, bd = bt.fluid, bt.walls
    assert bt.num_scenes == 2 and bt.layout.fluid_counts == [4 * 6, 5 * 3]
    assert f.x.shape == (39, 2) and f.v_phase.shape == (39, 2, 2) and f.alpha.shape == (39, 2)
    assert f.scene.tolist() == [0] * 24 + [1] * 15  # fluid scene after scene
    # boundary particles: their own tensors, also scene after scene, counts per scene
    walls = geo.container_walls([0, 0], [0.5, 0.5], S, 2, True)
    assert bt.layout.boundary_counts == [len(walls), len(walls)]
    assert bd.scene.tolist() == [0] * len(walls) + [1] * len(walls)
    # positions are the sampled lattice, anchored at the domain minimum
    ref = geo.lattice_box([0, 0], [0.2, 0.3], S, [-0.2, -0.2])
    np.testing.assert_allclose(np.sort(f.x[:24].numpy(), 0), np.sort(ref, 0), atol=1e-12)
    np.testing.assert_allclose(np.sort(bd.x0[bd.scene == 0].numpy(), 0), np.sort(walls, 0), atol=1e-12)
    # state: α and velocity of the body, C = I, pressures 0
    torch.testing.assert_close(f.alpha, torch.tensor([0.3, 0.7], dtype=DT).expand(39, 2), rtol=0, atol=0)
    torch.testing.assert_close(f.v_phase, torch.tensor([0.1, -0.2], dtype=DT).expand(39, 2, 2), rtol=0, atol=0)
    torch.testing.assert_close(f.C, torch.eye(2, dtype=DT).expand(39, 2, 2), rtol=0, atol=0)
    assert float(bt.state.solver.pressure.abs().max()) == 0.0
    # per-scene parameters: (S,) / (S, K) / (S, D) tensors
    p = bt.params
    torch.testing.assert_close(p.rho0, torch.tensor([[1000.0, 1200.0], [900.0, 1500.0]], dtype=DT))
    torch.testing.assert_close(p.phase_viscosity[:, 0], torch.tensor([0.01, 0.02], dtype=DT))
    torch.testing.assert_close(p.gravity, torch.tensor([[0.0, -9.81], [0.0, -5.0]], dtype=DT))
    torch.testing.assert_close(p.material.C_d0, torch.tensor([0.6, 0.3], dtype=DT))
    torch.testing.assert_close(p.material.relaxation_time, torch.tensor([0.006, 0.02], dtype=DT))
    tau = stress_time(p.material.relaxation_time, bt.scenes[0].material.stress_time_scale)
    torch.testing.assert_close(tau, p.material.relaxation_time)  # 'lambda'
    assert bt.layout.s == S and bt.layout.h == 2 * S


def test_output_frames_put_fluid_first_then_boundary():
    sim = make_sim({"scenes": [_scene((0.2, 0.3), "a"), _scene((0.25, 0.15), "b")]})
    frames = sim.frame_arrays()
    types = sim.particle_types()
    bt = sim.batch
    for k in range(2):
        nf, nb = bt.layout.fluid_counts[k], bt.layout.boundary_counts[k]
        assert frames[k]["position"].shape == (nf + nb, 2)
        assert types[k][:nf].tolist() == [0] * nf and set(types[k][nf:].tolist()) == {1}
        np.testing.assert_allclose(frames[k]["position"][:nf], bt.fluid.x[bt.fluid.scene == k].numpy(), atol=1e-6)
        np.testing.assert_allclose(frames[k]["position"][nf:], bt.state.boundary.x[bt.walls.scene == k].numpy(),
                                   atol=1e-6)
        assert (frames[k]["alpha"][nf:] == 0).all()


def test_v0_calibration_2d_and_3d():
    h = 2 * S
    W = cubic_spline(torch.linalg.vector_norm(lattice_offsets(S, h, 2), dim=1), h, 2)
    assert _batch(_scene()).V0 == pytest.approx(1.0 / float(W.sum()), rel=1e-14)
    assert _batch(_scene()).V0 == pytest.approx(lattice_volume(S, h, 2), rel=1e-14)
    assert _batch(_scene(calibrate_V0=False)).V0 == pytest.approx(S * S, rel=1e-14)
    raw3 = {"dim": 3, "method": "dfsph_ev", "particle_radius": S / 2, "dt": 1e-3, "t_end": 0.1, "frame_dt": 0.01,
            "domain": {"min": [0, 0, 0], "max": [0.3, 0.3, 0.3]},
            "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.2, 0.2, 0.2]}]}
    assert _batch(raw3).V0 == pytest.approx(S ** 3, rel=1e-14)
    # the consequence: an interior particle of a fully periodic 2D lattice has φ = 1 exactly
    per = {"dim": 2, "method": "dfsph_ev", "particle_radius": S / 2, "dt": 1e-3, "t_end": 0.1, "frame_dt": 0.01,
           "gravity": [0.0, 0.0], "periodic": [True, True], "domain": {"min": [0, 0], "max": [0.4, 0.4]},
           "fluids": [{"shape": "box", "min": [0, 0], "max": [0.4, 0.4]}]}
    g = make_sim(per).geometry()
    torch.testing.assert_close(g.phi, torch.ones_like(g.phi), rtol=0, atol=1e-12)
    per["calibrate_V0"] = False
    g = make_sim(per).geometry()
    torch.testing.assert_close(g.phi, torch.full_like(g.phi, 1.000862), rtol=0, atol=1e-6)


def test_boundary_volume_kinds_and_types():
    raw = _scene(boundaries=[{"shape": "box", "min": [0.0, 0.0], "max": [0.5, 0.5], "open_top": True},
                             {"shape": "sphere", "center": [0.35, 0.35], "radius": 0.08},
                             {"shape": "plate", "center": [0.25, 0.6], "size": [0.3, 0.1], "volume": "akinci",
                              "motion": {"translate": {"velocity": [1.0, 0.0]}}}])
    bt = _batch(raw)
    bd = bt.walls
    assert torch.all(bd.volume[bd.body == 0] == bt.V0)  # lattice walls: V_b = V0
    for body in (1, 2):  # sphere: Akinci ψ by default; plate: forced by `volume: akinci`
        xb = bd.x0[bd.body == body]
        psi = akinci_volumes(xb, torch.zeros(xb.shape[0], dtype=torch.long), bt.layout.h, 2,
                             lambda x, r, g: radius_pairs(x, r, g))
        torch.testing.assert_close(bd.volume[bd.body == body], psi, rtol=1e-12, atol=0)
        assert float((psi - bt.V0).abs().max()) > 0.1 * bt.V0
    assert set(bd.ptype[bd.body < 2].tolist()) == {1} and set(bd.ptype[bd.body == 2].tolist()) == {2}


def test_overlapping_fluid_bodies_keep_the_earlier_body():
    raw = _scene(fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.2], "alpha": [1.0, 0.0]},
                         {"shape": "box", "min": [0.1, 0.0], "max": [0.3, 0.2], "alpha": [0.0, 1.0]}])
    bt = _batch(raw)
    f = bt.fluid
    assert f.x.shape[0] == 6 * 4  # the union, no duplicates
    d = torch.cdist(f.x, f.x) + torch.eye(f.x.shape[0], dtype=DT)
    assert float(d.min()) >= S - 1e-12
    left = f.x[:, 0] < 0.2
    assert torch.all(f.alpha[left, 0] == 1.0) and torch.all(f.alpha[~left, 1] == 1.0)


def test_jitter_is_seeded_and_bounded():
    a = _batch(_scene(jitter=0.1, seed=3)).fluid.x
    b = _batch(_scene(jitter=0.1, seed=3)).fluid.x
    c = _batch(_scene(jitter=0.1, seed=4)).fluid.x
    x0 = _batch(_scene()).fluid.x
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert 0 < float((a - x0).abs().max()) <= 0.1 * S + 1e-15


@pytest.mark.parametrize("over,match", [
    ({"fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.3]}],
      "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [0.15, 0.5], "open_top": True}]}, "overlaps the fluid"),
    ({"domain": {"min": [-0.2, -0.2], "max": [0.8, 0.2]}}, "outside the domain"),
    ({"fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.02, 0.02]}]}, "holds no particle"),
    ({"fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.3], "alpha": [0.5, 0.6]}]}, "sum to 1"),
])
def test_build_errors_name_the_problem(over, match):
    with pytest.raises(ConfigError, match=match):
        _batch(_scene(**over))


def test_periodic_scenes_must_share_the_domain():
    per = {"periodic": [True, False], "domain": {"min": [0.0, -0.2], "max": [0.5, 0.8]},
           "boundaries": [], "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.5, 0.2]}]}
    a = _scene(name="a", **per)
    b = _scene(name="b", **dict(per, domain={"min": [0.0, -0.2], "max": [0.6, 0.8]}))
    with pytest.raises(ConfigError, match="share one domain"):
        _batch(a, b)



def _wall_gap(dmin, s=0.04):
    raw = _scene(particle_radius=s / 2, domain={"min": [dmin, dmin], "max": [0.8, 0.8]},
                 fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.24, 0.24]}])
    bt = _batch(raw)
    return float(torch.cdist(bt.fluid.x, bt.state.boundary.x).min(dim=1).values.min()), s


def test_fluid_block_lines_up_with_box_walls_aligned_origin():
    gap, s = _wall_gap(-0.2)  # box.min − domain.min = 5 s
    assert abs(gap - s) <= 1e-9 * s


@pytest.mark.xfail(strict=True, reason=(
    "bug: fluid bodies are sampled on a lattice anchored at domain.min (scene._sample_fluid passes the domain "
    "origin) but box walls on one anchored at the box's own min (geometry.container_walls(lo, …) → "
    "_grid(…, origin=lo)); when box.min − domain.min is not a multiple of s the first wall row is not one "
    "spacing from the first fluid row, contrary to geometry.py's docstring. Measured for domain.min = −0.1, "
    "s = 0.04: the fluid lattice is offset by (s/2, s/2) from the wall lattice, the first fluid row/column sits "
    "1.5 s from the first wall row/column (nearest wall particle 1.58 s); no error or warning."))
def test_fluid_block_lines_up_with_box_walls_any_origin():
    gap, s = _wall_gap(-0.1)  # box.min − domain.min = 2.5 s
    assert abs(gap - s) <= 1e-9 * s, gap / s


@pytest.mark.parametrize("dim", [2, 3])
def test_min_dist_matches_brute_force_below_the_cutoff(dim):
    """scene._min_dist (one cell-grid radius query) against the dense O(N·M) distance matrix: the exact
    nearest distance wherever it is below the cutoff (strict), inf elsewhere; empty inputs give inf."""
    from torchsph.scene import _min_dist

    rng = np.random.default_rng(dim)
    a = rng.uniform(0.0, 1.0, (700, dim))
    b = rng.uniform(0.0, 1.0, (900, dim))
    b[:50] = a[:50] + 1e-3  # some very close pairs
    dense = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(axis=1)
    cutoff = float(np.median(dense))  # half the points below it, half above
    want = np.where(dense < cutoff, dense, np.inf)
    got = _min_dist(a, b, cutoff)
    assert np.isfinite(want).sum() > 60 and np.isinf(want).sum() > 60  # both cases are exercised
    assert np.array_equal(np.isinf(got), np.isinf(want))
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-12, atol=0)
    assert np.isinf(_min_dist(a, b[:0], cutoff)).all() and _min_dist(a[:0], b, cutoff).shape == (0,)
