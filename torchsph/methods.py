"""Time-step sequences of the solvers, selected by name (DESIGN §3, STYLE §1).

Each method is a short, readable list of named sub-steps, mirroring Algorithm 1 of the paper
(precompute → divergence-free solve → advection → [viscous / viscoelastic forces] →
incompressibility solve → finalize). Every sub-step is a call into a physics module; the
driver (:mod:`torchsph.simulate`) owns neighbours, time, boundaries, output and failure
detection.

Registered methods:
    ``dfsph_ev``  DFSPH (volume form) with explicit Laplacian viscosity — the paper's DFSPH_ev.
    ``ours``, ``imm``, ``dfsph_iv`` are registered by their issues as they land.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from . import pressure
from .sph import laplacian_monaghan, laplacian_morris

__all__ = ["METHODS", "register", "StepInfo", "get_method"]

METHODS: dict = {}


def register(name: str):
    def deco(fn):
        METHODS[name] = fn
        return fn
    return deco


def get_method(name: str):
    if name not in METHODS:
        raise ValueError(f"method {name!r} is not available; available: {', '.join(sorted(METHODS))}")
    return METHODS[name]


@dataclass
class StepInfo:
    """Per-scene figures of one step (tensors of shape (S,))."""

    div: pressure.SolveInfo | None
    inc: pressure.SolveInfo
    mean_volume_error: torch.Tensor
    max_volume_error: torch.Tensor


# --------------------------------------------------------------------------------------------
# Shared sub-steps
# --------------------------------------------------------------------------------------------

def divergence_free_solve(sim, g, v: torch.Tensor, rho, zeta, dt: float):
    """Algorithm 1 Step 2: Jacobi on v̄; returns (pressure acceleration to distribute, SolveInfo)."""
    sc = sim.solver_cfg
    if not sc["divergence_solve"]:
        return torch.zeros_like(v), None
    p_init = 0.5 * sim.batch.fluid.pressure_div if sc["warm_start"] else None
    _, a, P, info = pressure.solve_divergence(
        g.op, v, sim.batch.boundary.v, dt, g.A, rho, zeta, g.n_neighbors, sc["n_min"], g.scene,
        sim.num_scenes, g.counts, sc["max_divergence_error"], sc["min_iterations"], sc["max_iterations"],
        p_init=p_init, phi=g.phi, mode=sc["div_pass"], A_min=g.A_min)
    sim.batch.fluid.pressure_div = P
    return a, info


def incompressibility_solve(sim, g, v: torch.Tensor, rho, zeta, dt: float):
    """Algorithm 1 Step 5: Jacobi on φ − 1 + dt Dφ/Dt; returns (pressure acceleration, SolveInfo)."""
    sc = sim.solver_cfg
    p_init = 0.5 * sim.batch.fluid.pressure if sc["warm_start"] else None
    _, a, P, info = pressure.solve_incompressibility(
        g.op, g.phi, v, sim.batch.boundary.v, dt, g.A, rho, zeta, g.scene, sim.num_scenes, g.counts,
        sc["max_volume_error"], sc["min_iterations"], sc["max_iterations"], p_init=p_init, A_min=g.A_min)
    sim.batch.fluid.pressure = P
    return a, info


def explicit_viscosity_accel(sim, g, v: torch.Tensor, nu: torch.Tensor) -> torch.Tensor:
    """ν ∇²v with the configured operator (Monaghan or Morris, PHYSICS §1.2), fluid and walls.

    Walls enter with their prescribed velocity (no-slip, ``wall_bc="noslip"``) or not at all
    (``"slip"``). ``nu`` is per particle (N,), m²/s.
    """
    b = sim.batch
    op = sim.solver_cfg["visc_operator"]
    if op == "monaghan":
        lap = laplacian_monaghan(g.ff, v, v, b.V0, b.dim)
        if g.fb is not None and g.fb.num_edges and sim.solver_cfg["wall_bc"] == "noslip":
            lap = lap + laplacian_monaghan(g.fb, v, b.boundary.v, b.boundary.volume, b.dim)
    else:
        lap = laplacian_morris(g.ff, v, v, b.V0)
        if g.fb is not None and g.fb.num_edges and sim.solver_cfg["wall_bc"] == "noslip":
            lap = lap + laplacian_morris(g.fb, v, b.boundary.v, b.boundary.volume)
    return nu.unsqueeze(1) * lap


def _finish(sim, g, info_div, info_inc) -> StepInfo:
    over = (g.phi - 1.0).clamp_min(0.0)
    mx = torch.full((sim.num_scenes,), -torch.inf, dtype=over.dtype, device=over.device)
    mx = mx.scatter_reduce(0, g.scene, g.phi - 1.0, reduce="amax")
    from .sph import scatter_sum
    mean = scatter_sum(over, g.scene, sim.num_scenes) / g.counts
    return StepInfo(div=info_div, inc=info_inc, mean_volume_error=mean, max_volume_error=mx)


# --------------------------------------------------------------------------------------------
# DFSPH with explicit viscosity (the paper's DFSPH_ev baseline)
# --------------------------------------------------------------------------------------------

@register("dfsph_ev")
def step_dfsph_ev(sim, g, dt: float) -> StepInfo:
    """One DFSPH_ev step [BK17] in volume form, single phase (K phases moving together).

    1. precompute (done by the driver: pairs, φ, A);  2. divergence-free solve;
    3. gravity + explicit Newtonian viscosity ν∇²v;  5. incompressibility solve;
    6. positions (by the driver).
    """
    f = sim.batch.fluid
    p = sim.batch.params
    rho = g.rho
    zeta = torch.ones_like(rho)
    v = f.v
    # Step 2
    a_div, info_div = divergence_free_solve(sim, g, v, rho, zeta, dt)
    v = v + dt * a_div
    # Step 3: gravity and viscosity (viscosity from the post-Step-2 velocity)
    v = v + dt * p["gravity"][g.scene]
    nu = p["visc_eta"][g.scene] / rho
    v = v + dt * explicit_viscosity_accel(sim, g, v, nu)
    # Step 5
    a_inc, info_inc = incompressibility_solve(sim, g, v, rho, zeta, dt)
    v = v + dt * a_inc
    f.v_phase = v.unsqueeze(1).expand_as(f.v_phase).clone()
    return _finish(sim, g, info_div, info_inc)
