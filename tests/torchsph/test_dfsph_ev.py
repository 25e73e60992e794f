"""Method dfsph_ev end to end: hydrostatic tank (I2), dam break, batching, periodic axes, moving walls."""
import numpy as np
import pytest
import torch

from torchsph.simulate import Simulator, simulate

from ..helpers import dam_scene, resolved, tank_scene
from ..measure import report


def _fit_slope(y, p):
    A = np.stack([y, np.ones_like(y)], 1)
    return np.linalg.lstsq(A, p, rcond=None)[0][0]


@pytest.mark.slow
def test_i2_hydrostatic_column():
    """physics.md I2: 8 × 16 column, s = 0.05, η = 2 Pa s, dt = 2 ms; 400 damped + 100 free steps.

    Morris viscosity, as physics.md §1.2 asks for the analytic viscous tests (the prototype's 0.022 m/s
    mean speed is reproduced with it; Monaghan's lattice error gives ≈ 0.04).
    """
    s = 0.05
    solver = {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "visc_operator": "morris"}
    sim = Simulator(resolved(tank_scene(solver=solver)), dtype=torch.float64)
    for _ in range(400):
        sim.step(0.002)
        sim.set_fluid(v_phase=sim.state.fluid.v_phase * 0.98)
    errs, maxs, speeds = [], [], []
    for _ in range(100):
        info = sim.step(0.002)
        errs.append(float(info.mean_volume_error[0]))
        maxs.append(float(info.max_volume_error[0]))
        speeds.append(float(sim.state.fluid.v.norm(dim=1).mean()))
    f = sim.state.fluid
    assert sim.status() == ["ok"]
    assert np.mean(errs) <= 1.5e-4, np.mean(errs)
    assert max(maxs) <= 2e-3, max(maxs)
    assert np.mean(speeds) <= 0.03, np.mean(speeds)
    # pressure slope of the Step-5 pressure: ≥ 2 rows from walls, ≥ 3 rows below the surface
    x, y, P = f.x[:, 0].numpy(), f.x[:, 1].numpy(), sim.state.solver.pressure.numpy()
    top = y.max()
    sel = (x > 2 * s) & (x < 8 * s - 2 * s) & (y > 2 * s) & (y < top - 3 * s)
    # Step-5 pressure is accumulated as p = r/(dt² V0 A) with r in volume units; convert with 1/dt-consistent P
    slope = _fit_slope(y[sel], P[sel])
    report("I2", part="single_phase", mean_excess=np.mean(errs), max_excess=max(maxs),
           slope_rel_err=slope / (-1000.0 * 9.81) - 1.0, mean_speed=np.mean(speeds))
    assert abs(slope / (-1000.0 * 9.81) - 1.0) <= 0.10, slope


def test_dam_break_stays_inside_and_incompressible():
    """A short 2D dam break: no particle leaves the tank, mean volume error within the tolerance.

    "Inside" means at least a quarter spacing on the fluid side of the first wall row (which sits
    s/2 outside the geometric wall): particles may touch the wall surface when the collapsing
    column hits the corner, but never pass into the wall layer.
    """
    cfg = resolved(dam_scene(r=0.01, t_end=0.4, solver={"max_volume_error": 5e-4}))
    res = simulate(cfg, dtype=torch.float32, keep_frames=True)
    assert res.status == ["ok"]
    fluid = res.frames[0][0][0]["alpha"].sum(1) > 0.5  # boundary rows carry α = 0
    assert fluid.sum() == 15 * 15
    for arr, diag in res.frames:
        x = arr[0]["position"][fluid]
        margin = -0.25 * 0.02
        assert (x[:, 0] > margin).all() and (x[:, 0] < 0.8 - margin).all() and (x[:, 1] > margin).all()
        assert diag[0]["mean_volume_error"] <= 5e-4 * 1.5  # mean over the steps of the start-of-step error
        assert diag[0]["max_volume_error"] <= 0.05
    # the front moved: the column collapsed
    x_end = res.frames[-1][0][0]["position"][fluid]
    assert x_end[:, 0].max() > 0.5


def test_batch_equals_scenes_alone():
    """Two different scenes batched give the same trajectories as each run alone (float64)."""
    a = dam_scene(col=(0.2, 0.3), t_end=0.1, name="a")
    b = dam_scene(col=(0.3, 0.2), t_end=0.1, name="b", viscosity=0.5, gravity=[0.0, -5.0])
    both = simulate(resolved({"scenes": [a, b]}), dtype=torch.float64, keep_frames=True)
    alone = [simulate(resolved(s), dtype=torch.float64, keep_frames=True) for s in (a, b)]
    for k in range(len(both.frames)):
        for sidx in range(2):
            xa = both.frames[k][0][sidx]["position"]
            xs = alone[sidx].frames[k][0][0]["position"]
            np.testing.assert_allclose(xa, xs, rtol=0, atol=1e-6)


def test_periodic_box_at_rest_and_wrapping():
    """A fully periodic lattice (no walls, no gravity) stays at rest; a uniform drift wraps around."""
    s = 0.05
    raw = {"dim": 2, "method": "dfsph_ev", "particle_radius": s / 2, "dt": 0.002, "t_end": 0.2, "frame_dt": 0.1,
           "gravity": [0.0, 0.0], "periodic": [True, True], "domain": {"min": [0, 0], "max": [0.5, 0.5]},
           "viscosity": 0.1, "solver": {"max_volume_error": 1e-4},
           "fluids": [{"shape": "box", "min": [0, 0], "max": [0.5, 0.5], "velocity": [1.0, 0.0]}]}
    sim = Simulator(resolved(raw), dtype=torch.float64)
    x0 = sim.state.fluid.x.clone()
    geo = sim.geometry()
    torch.testing.assert_close(geo.phi, torch.ones_like(geo.phi), rtol=0, atol=1e-12)
    for _ in range(100):
        sim.step(0.002)
    assert sim.status() == ["ok"]
    v = sim.state.fluid.v
    torch.testing.assert_close(v, torch.tensor([1.0, 0.0], dtype=v.dtype).expand_as(v), rtol=0, atol=1e-9)
    x = sim.state.fluid.x
    assert float(x[:, 0].min()) >= 0.0 and float(x[:, 0].max()) <= 0.5
    # moved 0.2 m in x (mod 0.5)
    dx = torch.remainder(x[:, 0] - x0[:, 0], 0.5)
    torch.testing.assert_close(dx, torch.full_like(dx, 0.2), rtol=0, atol=1e-9)


def test_leaving_domain_is_reported_not_dropped():
    """A scene whose particle leaves the domain is frozen and reported with the scene's time."""
    raw = dam_scene(t_end=0.2, domain={"min": [-0.1, -0.1], "max": [0.9, 0.45]},
                    fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.3, 0.3], "velocity": [0.0, 3.0]}])
    res = simulate(resolved(raw), dtype=torch.float32)
    assert res.status[0].startswith("unstable: domain (a particle ") and " at t=" in res.status[0]


def test_moving_wall_pushes_fluid():
    """A translating plate (kinematic, velocity entering the solver) pushes the fluid along."""
    raw = dam_scene(col=(0.4, 0.2), tank=(0.8, 0.5), t_end=0.2, gravity=[0.0, -9.81],
                    boundaries=[{"shape": "box", "min": [0.0, 0.0], "max": [0.8, 0.5], "open_top": True},
                                {"shape": "plate", "center": [0.05, 0.3], "size": [0.02, 0.6], "angle_deg": 0.0,
                                 "motion": {"translate": {"velocity": [1.0, 0.0], "start": 0.0, "stop": 0.15}}}],
                    fluids=[{"shape": "box", "min": [0.12, 0.0], "max": [0.5, 0.2]}])
    cfg = resolved(raw)
    sim = Simulator(cfg, dtype=torch.float32)
    assert int((sim.walls.ptype == 2).sum()) > 0
    x0 = sim.state.fluid.x[:, 0].mean().item()
    for _ in range(150):
        sim.step(0.001)
    w, xb = sim.walls, sim.state.boundary.x
    moved = xb[w.ptype == 2][:, 0].mean().item() - w.x0[w.ptype == 2][:, 0].mean().item()
    assert abs(moved - 0.15) < 1e-5
    assert sim.state.fluid.x[:, 0].mean().item() > x0 + 0.02
    assert sim.status() == ["ok"]


@pytest.mark.parametrize("method", ["dfsph_ev", "dfsph_iv"])
def test_cross_model_thins_and_thickens_in_couette_flow(method):
    """The Cross model (eq. 28) in the baselines, Couette flow at γ ≈ U/L_e ≈ 0.9/s with l = 10 s, N = 1
    (lγ ≈ 9): a shear-thinning fluid (η0 = 2 > η∞ = 0.2) runs at ≈ 0.38 Pa s, a shear-thickening one
    (η0 = 0.2 < η∞ = 2) at ≈ 1.82 Pa s. Interior viscosities within 25 % of eq. 28 at γ = U/L_e."""
    from torchsph.methods.common import baseline_viscosity
    from torchsph.rheology import cross_viscosity

    from ..flows import channel_scene

    gd = 1.0 / 1.1  # U / L_e for ny = 10 (s = 0.1)
    for e0, einf in ((2.0, 0.2), (0.2, 2.0)):
        raw = channel_scene(method, ny=10, force=0.0, top_velocity=1.0, dt=5e-4, t_end=0.6,
                            viscosity={"model": "cross", "eta_zero": e0, "eta_inf": einf, "cross_l": 10.0,
                                       "cross_N": 1.0})
        sim = Simulator(resolved(raw), dtype=torch.float64)
        f = sim.state.fluid
        f.v_phase[:, :, 0] = (gd * (f.x[:, 1] + 0.05)).unsqueeze(1)  # start from the linear profile
        for _ in range(400):
            sim.step(5e-4)
        assert sim.status() == ["ok"]
        f = sim.state.fluid
        mu = baseline_viscosity(sim.setup, sim.state, sim.geometry(), f.v)
        interior = (f.x[:, 1] > 0.25) & (f.x[:, 1] < 0.75)
        expected = float(cross_viscosity(torch.tensor([gd]), einf, e0, 10.0, 1.0))
        assert abs(float(mu[interior].mean()) / expected - 1.0) < 0.25, (e0, einf, float(mu[interior].mean()))
        assert float(mu.min()) >= min(e0, einf) - 1e-9 and float(mu.max()) <= max(e0, einf) + 1e-9
