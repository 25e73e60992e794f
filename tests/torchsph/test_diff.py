"""Differentiable rollouts (torchsph.diff, issue 25): dL/dp against central finite differences in float64.

Every check runs one batch of 1 + 2P identical scenes: scene 0 at the parameters, scenes 2k+1 and 2k+2 at
p_k ± h. The scenes of a batch are independent (per-scene parameters and convergence, no cross-scene
pairs, a fixed Jacobi count), so one forward and one backward give the gradient of scene 0's loss and
every central difference. The loss is a fixed random weighting of the final displacements and the final
change of α_2 (loss on final positions and α).
"""
from __future__ import annotations

import copy
import dataclasses
import math

import pytest
import torch

from torchsph import rheology
from torchsph.config import Solver
from torchsph.diff import NonDifferentiableError, Rollout

DT = torch.float64
S_ = 0.01  # spacing of the small scenes


def periodic_scene(method: str, n: int = 10) -> dict:
    """A fully periodic n × n box (no walls, no free surface: the pressure clamp stays inactive)."""
    L = n * S_
    raw = {"dim": 2, "method": method, "particle_radius": S_ / 2, "dt": 5e-4, "t_end": 1.0, "frame_dt": 0.01,
           "gravity": [0.0, 0.0], "periodic": [True, True], "domain": {"min": [0.0, 0.0], "max": [L, L]},
           "solver": {"stability": {"enabled": False}},
           "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [L, L]}]}
    if method == "ours":
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.02},
                         {"name": "polymer", "density": 1300.0, "viscosity": 0.0}]
        raw["material"] = {"C_d0": 0.6, "C_f": 2e-4, "beta0": 5.0, "alpha0": 0.55, "eta0": 0.5, "eta_max": 1.5,
                           "relaxation_time": 0.01, "cross_l": 0.2}
    else:
        raw["phases"] = [{"name": "fluid", "density": 1000.0, "viscosity": 0.0}]
        raw["viscosity"] = {"model": "cross", "eta_zero": 0.5, "eta_inf": 0.05, "cross_l": 0.2, "cross_N": 1.0}
    return raw


def tank_scene(method: str = "ours") -> dict:
    """A small 2D collapse in an open box: free surface, walls, the pressure clamp active."""
    raw = {"dim": 2, "method": method, "particle_radius": S_ / 2, "dt": 5e-4, "t_end": 1.0, "frame_dt": 0.01,
           "gravity": [0.0, -9.81], "domain": {"min": [-0.05, -0.05], "max": [0.25, 0.3]},
           "solver": {"stability": {"enabled": False}},
           "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.2], "open_top": True}],
           "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.02},
                      {"name": "polymer", "density": 1200.0, "viscosity": 0.0}],
           "material": {"C_d0": 0.6, "C_f": 2e-4, "beta0": 0.25, "alpha0": 0.55, "eta0": 0.5, "eta_max": 1.0,
                        "relaxation_time": 0.02},
           "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.06, 0.1], "alpha": [0.3, 0.7]},
                      {"shape": "box", "min": [0.06, 0.0], "max": [0.2, 0.03], "alpha": [0.9, 0.1]}]}
    return raw


def batch(raw: dict, S: int) -> dict:
    return {"scenes": [copy.deepcopy(raw) for _ in range(S)]}


def smooth_start(ro: Rollout) -> "State":  # noqa: F821
    """The box with a smooth velocity field (shear everywhere) and, for two phases, a smooth α."""
    f = ro.start.fluid
    L = float(ro.sim.layout.box_max[0] - ro.sim.layout.box_min[0])
    k = 2 * math.pi / L
    x, y = f.x[:, 0], f.x[:, 1]
    v = torch.stack([0.05 * torch.sin(k * y), 0.03 * torch.sin(k * x)], 1)
    changes = {"v_phase": v.unsqueeze(1).expand_as(f.v_phase).clone()}
    if f.alpha.shape[1] == 2:
        a2 = 0.7 + 0.25 * torch.sin(k * x) * torch.cos(k * y)
        changes["alpha"] = torch.stack([1 - a2, a2], 1)
    return ro.start.replace(fluid=f.replace(**changes))


def fd_check(raw: dict, names: list, steps: int, rel: float = 1e-4, jacobi: int = 3, start=None, rels=None, **kw):
    """[(name, dL/dp, central difference)] for scene 0 (module docstring). ``names`` entries are a parameter
    name or (name, component) for the (S, K) ones; the difference step is ``rel`` × the value (``rels``:
    per name)."""
    items = [n if isinstance(n, tuple) else (n, None) for n in names]
    rels = rels or {}
    S = 1 + 2 * len(items)
    ro = Rollout(batch(raw, S), jacobi_iterations=jacobi, **kw)
    values, hs = {}, []
    for k, (name, comp) in enumerate(items):
        v = values.get(name, ro.value(name))
        at = (slice(None),) if comp is None else (slice(None), comp)
        h = rels.get(name, rel) * float(v[(0,) + at[1:]].abs())
        v[(2 * k + 1,) + at[1:]] += h
        v[(2 * k + 2,) + at[1:]] -= h
        values[name] = v
        hs.append(h)
    for v in values.values():
        v.requires_grad_(True)
    state0 = start(ro) if start is not None else ro.start
    f = ro.run(values, steps, state=state0, every=steps)[-1].fluid
    f0 = state0.fluid
    n0 = int((f0.scene == 0).sum())
    loc = torch.arange(f0.x.shape[0]) % n0
    g = torch.Generator().manual_seed(7)
    w = torch.randn((n0, 2), generator=g, dtype=DT)[loc]
    wa = torch.randn(n0, generator=g, dtype=DT)[loc]
    per = 100.0 * (w * (f.x - f0.x)).sum(1)
    if f.alpha.shape[1] > 1:
        per = per + 10.0 * wa * (f.alpha[:, 1] - f0.alpha[:, 1])
    loss = torch.zeros(S, dtype=DT).index_add(0, f.scene, per)
    loss.sum().backward()
    out = []
    Ld = loss.detach()
    for k, (name, comp) in enumerate(items):
        gr = values[name].grad[(0,) if comp is None else (0, comp)]
        out.append((name if comp is None else f"{name}[{comp}]", float(gr),
                    float(Ld[2 * k + 1] - Ld[2 * k + 2]) / (2 * hs[k])))
    return out, ro


def assert_close(results, tol=1e-4):
    bad = [f"{n}: grad {g:.9e} fd {d:.9e} rel {abs(g - d) / abs(d):.1e}" for n, g, d in results
           if not abs(g - d) <= tol * abs(d)]
    assert not bad, "; ".join(bad)


OURS_PARAMS = ["eta0", "eta_max", "relaxation_time", "C_d0", "C_f", "beta0", "alpha0", ("rho0", 0), ("rho0", 1),
               ("phase_viscosity", 0)]


def test_ours_gradients_match_finite_differences():
    """Every material parameter of `ours`, a smooth periodic flow, 20 steps: 1e-4 relative.

    C_d0 and β0 move this short flow at second order only (dL/dp ~ 1e-6 and 1e-8 against ~1e-2 for the
    others): their differences take a larger step (1e-3 relative) to rise above round-off."""
    res, _ = fd_check(periodic_scene("ours"), OURS_PARAMS, steps=20, start=smooth_start,
                      rels={"C_d0": 1e-3, "beta0": 1e-3})
    assert all(d != 0 for _, _, d in res)  # each parameter changes the loss
    assert_close(res)


def test_dfsph_ev_gradients_match_finite_differences():
    """The baseline's Cross law (eq. 28, γ̇ regularised) and density, 20 steps: 1e-4 relative."""
    res, _ = fd_check(periodic_scene("dfsph_ev"), ["viscosity.eta_zero", "viscosity.eta_inf", "viscosity.cross_l",
                                                   ("rho0", 0)], steps=20, start=smooth_start)
    assert all(d != 0 for _, _, d in res)
    assert_close(res)


def test_gradients_with_the_pressure_clamp_active():
    """A free-surface collapse with walls: the residual clamp max(φ − 1 + dt D, 0) is active at the surface.

    The gradient is that of the forward map on its active set (the clamp's subgradient: 1 where the
    residual is ≥ 0, 0 below); differences within which no residual changes sign agree with it to 1e-4
    for the parameters that move the flow at first order."""
    res, ro = fd_check(tank_scene(), ["eta0", "C_d0", ("phase_viscosity", 0)], steps=20)
    phi = ro.sim.geometry().phi
    assert int((phi < 1 - 1e-3).sum()) > 10  # under-dense surface particles: clamped residuals
    assert_close(res)


def test_checkpointing_gives_the_same_gradient_and_counts_recomputation():
    grads = []
    for ckpt in (True, False):
        ro = Rollout(tank_scene(), jacobi_iterations=3, checkpoint=ckpt)
        p = ro.parameters("eta0", "C_d0")
        x = ro.run(p, 6)[-1].fluid.x
        (x ** 2).sum().backward()
        grads.append(torch.stack([p["eta0"].grad, p["C_d0"].grad]))
        assert ro.steps_run == 6 and ro.recomputed == (6 if ckpt else 0)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-12, atol=0)


def test_nan_guard_raises_a_clear_error():
    """A loss that is not differentiable where it is evaluated (sqrt at 0) gives an error, not NaN grads."""
    ro = Rollout(tank_scene(), jacobi_iterations=2)
    p = ro.parameters("eta0")
    x = ro.run(p, 2)[-1].fluid.x
    loss = torch.sqrt(((x - x.detach()) ** 2).sum())
    with pytest.raises(NonDifferentiableError, match="gradient of the loss with respect to eta0 is not finite"):
        loss.backward()
    ro2 = Rollout(tank_scene(), jacobi_iterations=2, nan_guard="warn")
    p2 = ro2.parameters("eta0")
    x2 = ro2.run(p2, 2)[-1].fluid.x
    with pytest.warns(UserWarning, match="not finite"):
        torch.sqrt(((x2 - x2.detach()) ** 2).sum()).backward()


def test_shear_rate_regulariser_at_rest():
    """γ̇ = sqrt(2 D:D) at rest (L = 0) has an infinite gradient (NaN after the chain rule); diff mode's
    sqrt(2 D:D + ε_γ²) has gradient 0 there, moves γ̇ by at most ε_γ, and a rollout from rest (uniform
    velocities in the interior: L = 0 exactly) has finite gradients."""
    L = torch.zeros(3, 2, 2, dtype=DT, requires_grad=True)
    (rheology.shear_rate(L) * torch.ones(3, dtype=DT)).sum().backward()
    assert not torch.isfinite(L.grad).all()
    L.grad = None
    g = rheology.shear_rate(L, eps=rheology.DIFF_SHEAR_EPS)
    g.sum().backward()
    assert torch.equal(L.grad, torch.zeros_like(L)) and torch.allclose(g, torch.full_like(g, rheology.DIFF_SHEAR_EPS))
    Ls = torch.tensor([[[0.0, 3.0], [0.0, 0.0]]], dtype=DT)
    assert abs(float(rheology.shear_rate(Ls, eps=rheology.DIFF_SHEAR_EPS)) - 3.0) < rheology.DIFF_SHEAR_EPS
    assert float(rheology.shear_rate(Ls)) == 3.0
    ro = Rollout(tank_scene(), jacobi_iterations=2)
    p = ro.parameters("eta0", "eta_max", "relaxation_time")
    x = ro.run(p, 3)[-1].fluid.x
    (x ** 2).sum().backward()
    assert all(torch.isfinite(v.grad).all() for v in p.values())


def test_split_exact_from_c_equal_identity():
    """``split_exact`` from C = I (repeated eigenvalues: eigh's backward is infinite there): the matrix
    relaxation of diff mode gives the finite-difference gradient."""
    raw = periodic_scene("ours")
    raw["material"]["ct_integrator"] = "split_exact"
    res, _ = fd_check(raw, ["relaxation_time", "eta0"], steps=10, start=smooth_start)
    assert_close(res)


def test_refuses_adaptive_dt():
    raw = tank_scene()
    raw["dt"] = "cfl"
    with pytest.raises(ValueError, match="fixed time step"):
        Rollout(raw)


def _fused_available() -> bool:
    if "pair_backend" not in {f.name for f in dataclasses.fields(Solver)}:
        return False
    from torchsph import _ext

    return _ext.available()


@pytest.mark.skipif(not _fused_available(), reason="no fused pair op here (solver.pair_backend, the C++ extension)")
def test_fused_pair_backend_is_forced_to_reference():
    """Issue 25 item 5: the fused pair op has no backward; a rollout always runs the reference path, so a
    scene that asks for the fused op gets the reference gradients, and its loss equals the fused forward."""
    grads, losses = [], []
    for backend in ("reference", "fused"):
        raw = tank_scene()
        raw["solver"]["pair_backend"] = backend
        ro = Rollout(raw, jacobi_iterations=3)
        assert ro.sim.configs[0].solver.pair_backend == "reference"
        p = ro.parameters("eta0", "C_d0")
        x = ro.run(p, 5)[-1].fluid.x
        loss = (x ** 2).sum()
        loss.backward()
        grads.append(torch.stack([p["eta0"].grad, p["C_d0"].grad]))
        losses.append(float(loss.detach()))
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-12, atol=0)
    from torchsph.simulate import Simulator
    from torchsph.config import load_config
    from torchsph.diff import forced_overrides

    raw = tank_scene()
    raw["solver"]["pair_backend"] = "fused"
    # the fused passes need neighbors.layout: auto (dense and edges name the reference path's layouts)
    over = [o for o in forced_overrides(3) if "pair_backend" not in o and "layout" not in o]
    sim = Simulator(load_config(raw, over), dtype=DT)
    for _ in range(5):
        sim.step(5e-4)
    assert abs(float((sim.state.fluid.x ** 2).sum()) - losses[0]) <= 1e-10 * abs(losses[0])
