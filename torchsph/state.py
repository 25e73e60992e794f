"""The explicit state of a batch and its per-scene parameters (DESIGN §2, STYLE §3).

* :class:`State` — what a step changes: the fluid (:class:`FluidState`), the walls' kinematic
  positions and velocities (:class:`BoundaryState`), the solver's warm starts
  (:class:`SolverData`) and the time. A step returns a new State; it never writes into the old one.
* :class:`Layout` — what never changes during a run: dimensions, spacing, V0, particle counts.
* :class:`Params` — the per-scene parameters as tensors with a leading scene index.

Every per-particle tensor has the particles of all scenes concatenated (fluid particles scene
after scene; ``scene`` says which scene each belongs to).

:class:`Params` mirrors the config (``params.material.C_d0`` is ``scene.material.C_d0`` of every
scene, as an (S,) tensor): each numeric field declared ``scope="scene"`` in
:mod:`torchsph.config` becomes a tensor with a leading scene index, and every ``scope="batch"``
switch keeps the batch's one value. The physics gathers per particle with the particles' scene
ids (``params.material.C_d0[scene]``); nothing in the hot path looks a parameter up by string.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from .config import Material, Scene, Viscosity, scene_numbers

__all__ = ["Params", "stack_model", "FluidState", "BoundaryState", "SolverData", "State", "Layout"]


def stack_model(instances: list, **tt):
    """The first instance with each numeric per-scene field replaced by the (S,) tensor of all of them."""
    cls = type(instances[0])
    vals = {name: torch.tensor([getattr(m, name) for m in instances], **tt) for name in scene_numbers(cls)}
    return dataclasses.replace(instances[0], **vals)


@dataclass
class Params:
    """Per-scene parameters of a batch. Shapes: S scenes, K phases, D dimensions.

    Attributes:
        gravity: (S, D) m/s².   domain_min, domain_max: (S, D) m.
        rho0: (S, K) phase rest densities ρ_k (kg/m³).   phase_viscosity: (S, K) η_f / μ_k (Pa s).
        material: :class:`~torchsph.config.Material` with (S,) tensors for every number.
        viscosity: :class:`~torchsph.config.Viscosity` (baselines) with (S,) tensors for every number.
        stress_time_scale: (S,) τ_σ of σ = cη_s(C − I)/τ_σ (PHYSICS A2).
    """

    gravity: torch.Tensor
    domain_min: torch.Tensor
    domain_max: torch.Tensor
    rho0: torch.Tensor
    phase_viscosity: torch.Tensor
    material: Material
    viscosity: Viscosity
    stress_time_scale: torch.Tensor

    @staticmethod
    def from_scenes(scenes: list[Scene], **tt) -> "Params":
        return Params(
            gravity=torch.tensor([s.gravity for s in scenes], **tt),
            domain_min=torch.tensor([s.domain.min for s in scenes], **tt),
            domain_max=torch.tensor([s.domain.max for s in scenes], **tt),
            rho0=torch.tensor([[ph.density for ph in s.phases] for s in scenes], **tt),
            phase_viscosity=torch.tensor([[ph.viscosity for ph in s.phases] for s in scenes], **tt),
            material=stack_model([s.material for s in scenes], **tt),
            viscosity=stack_model([s.viscosity for s in scenes], **tt),
            stress_time_scale=torch.tensor([s.material.stress_time() for s in scenes], **tt),
        )

    def to(self, device=None, dtype=None) -> "Params":
        def cv(v):
            if isinstance(v, torch.Tensor):
                return v.to(device=device, dtype=dtype) if v.is_floating_point() else v.to(device=device)
            if dataclasses.is_dataclass(v):
                return dataclasses.replace(v, **{f.name: cv(getattr(v, f.name)) for f in dataclasses.fields(v)})
            return v
        return cv(self)


@dataclass
class FluidState:
    """Fluid particles. Shapes: x (N, D), v_phase (N, K, D), alpha (N, K), C (N, D, D), scene (N,)."""

    x: torch.Tensor
    v_phase: torch.Tensor
    alpha: torch.Tensor
    C: torch.Tensor
    scene: torch.Tensor

    @property
    def v(self) -> torch.Tensor:
        """Mixture velocity v̄ = Σ_k α_k v_k (eq. 5)."""
        return torch.einsum("nk,nkd->nd", self.alpha, self.v_phase)

    def replace(self, **changes) -> "FluidState":
        return dataclasses.replace(self, **changes)


@dataclass
class BoundaryState:
    """Kinematic wall particles at the current time: x (M, D), v (M, D)."""

    x: torch.Tensor
    v: torch.Tensor


@dataclass
class SolverData:
    """The pressure solver's memory between steps: the accumulated pressures (Pa) of the last
    incompressibility (``pressure``) and divergence (``pressure_div``) passes, (N,) each — the
    warm starts of ``solver.warm_start`` and the hydrostatic-test observable."""

    pressure: torch.Tensor
    pressure_div: torch.Tensor


@dataclass
class State:
    """Everything a step changes. ``t`` is the simulated time (s)."""

    fluid: FluidState
    boundary: BoundaryState
    solver: SolverData
    t: float = 0.0

    def replace(self, **changes) -> "State":
        return dataclasses.replace(self, **changes)


@dataclass
class Layout:
    """The fixed facts of a batch (never change during a run).

    Attributes:
        dim: D.  num_phases: K.  num_scenes: S.
        s: spacing 2r.  h: support radius 4r.  V0: rest volume of a fluid particle.
        fluid_counts, boundary_counts: particles per scene (lists of S ints).
        counts: (S,) fluid particles per scene as a float tensor (≥ 1), for per-scene means.
        periodic: per-axis flags.  box_min, box_max: (D,) the shared periodic box (domain of scene 0).
    """

    dim: int
    num_phases: int
    num_scenes: int
    s: float
    h: float
    V0: float
    fluid_counts: list
    boundary_counts: list
    counts: torch.Tensor
    periodic: list
    box_min: torch.Tensor
    box_max: torch.Tensor
