"""The explicit state of a batch and its per-scene parameters (architecture.md §2, §9.2).

* :class:`State` — what a step changes: the fluid (:class:`FluidState`), the walls' kinematic
  positions and velocities (:class:`BoundaryState`), the solver's warm starts
  (:class:`SolverData`) and the time. A step returns a new State; it never writes into the old one.
* :class:`Layout` — what never changes during a run: dimensions, spacing, V0, particle counts.
* :class:`Params` — the per-scene parameters as tensors with a leading scene index.
* :class:`MaterialSwitches` — the batch's one value of each material switch.

The config models (:mod:`torchsph.config`) hold a scene's numbers as floats; the runtime keeps them
apart from the models, in typed dataclasses of (S,) tensors: :class:`MaterialParams` has one field per
numeric ``scope="scene"`` field of :class:`~torchsph.config.Material` (``params.material.C_d0`` is
``scene.material.C_d0`` of every scene), :class:`ViscosityParams` the same for
:class:`~torchsph.config.Viscosity`; the ``scope="batch"`` switches are in :class:`MaterialSwitches`
(and ``Setup.viscosity_model``). The physics gathers per particle with the particles' scene ids
(``params.material.C_d0[scene]``); nothing in the hot path looks a parameter up by string.

A switch that is per scene is an (S,) tensor too: ``material.viscosity_units``, which reads every viscosity
number of a scene (phases, material, ``viscosity`` block), is the bool tensor :attr:`Params.kinematic`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, Optional, Union

import torch

__all__ = ["Params", "MaterialParams", "ViscosityParams", "MaterialSwitches", "FluidState", "BoundaryState",
           "SolverData", "State", "Layout"]


def _stack(cls, models: list, **tt):
    """``cls`` with each field the (S,) tensor of that attribute of the config ``models`` (one per scene)."""
    return cls(**{f.name: torch.tensor([getattr(m, f.name) for m in models], **tt) for f in dataclasses.fields(cls)})


@dataclass(frozen=True)
class MaterialParams:
    """The paper's per-scene material numbers (``material:``, Table 1), (S,) tensors.

    One field per numeric ``scope="scene"`` field of :class:`~torchsph.config.Material`, with the same
    name, unit and meaning (declared there).
    """

    C_d0: torch.Tensor  # rest drag coefficient (eq. 32)
    C_f: torch.Tensor  # diffusion coefficient, m²/s (eq. 14)
    beta0: torch.Tensor  # rest shear-thinning factor, 1/s (eq. 27)
    alpha0: torch.Tensor  # phase volume fraction threshold (eqs. 27, 31)
    eta0: torch.Tensor  # basic viscosity of the solution, Pa s (eq. 30)
    eta_max: torch.Tensor  # max viscosity of the solution, Pa s (eq. 31)
    relaxation_time: torch.Tensor  # λ, s (eq. 18); τ_σ of the stress: torchsph.viscoelastic.stress_time
    cross_l: torch.Tensor  # l of eqs. 28/31, s
    cross_N: torch.Tensor  # N of eqs. 28/31
    kappa_n: torch.Tensor  # n of eq. 29
    kappa_delta: torch.Tensor  # clamp of 1 − α2 in eq. 29 (physics.md A13)
    epsilon: torch.Tensor  # ε of eqs. 27, 31
    artificial_stress_epsilon: torch.Tensor  # ε of the artificial stress (physics.md §1.2)
    artificial_stress_n: torch.Tensor  # n of f_ij^n of the artificial stress (physics.md §1.2)

    @classmethod
    def from_models(cls, materials: list, **tt) -> "MaterialParams":
        """From each scene's :class:`~torchsph.config.Material`; ``tt``: dtype and device."""
        return _stack(cls, materials, **tt)


@dataclass(frozen=True)
class ViscosityParams:
    """The single-phase baselines' per-scene viscosity law (``viscosity:``), (S,) tensors.

    One field per numeric ``scope="scene"`` field of :class:`~torchsph.config.Viscosity`; the law itself
    (``newtonian`` or ``cross``) is a batch switch (``Setup.viscosity_model``).
    """

    eta: torch.Tensor  # Newtonian viscosity, Pa s
    eta_zero: torch.Tensor  # Cross: viscosity at zero shear, Pa s
    eta_inf: torch.Tensor  # Cross: viscosity at infinite shear, Pa s
    cross_l: torch.Tensor  # Cross: l, s
    cross_N: torch.Tensor  # Cross: N

    @classmethod
    def from_models(cls, viscosities: list, **tt) -> "ViscosityParams":
        """From each scene's :class:`~torchsph.config.Viscosity`; ``tt``: dtype and device."""
        return _stack(cls, viscosities, **tt)


@dataclass(frozen=True)
class MaterialSwitches:
    """The batch's material switches: the ``scope="batch"`` fields of :class:`~torchsph.config.Material`
    (one value shared by every scene; meanings and choices declared there). No per-scene number is here:
    those are the (S,) tensors of :class:`MaterialParams`."""

    dynamic_drag: bool
    bonded_drag: bool
    convected_form: Literal["upper", "paper_literal"]
    stress_time_scale: Union[str, float]
    beta_scaling: Literal["rate", "giesekus"]
    rheology_variant: Literal["paper", "vtphysics"]
    bond_normalise: bool
    ct_integrator: Literal["euler", "split_exact", "semi_implicit"]
    stress_form: Literal["symmetric", "difference"]
    solvent_visc: Literal["imm", "none"]
    artificial_stress: bool

    @classmethod
    def of(cls, material) -> "MaterialSwitches":
        """The switches of a :class:`~torchsph.config.Material` (the batch's: every scene has the same)."""
        return cls(**{f.name: getattr(material, f.name) for f in dataclasses.fields(cls)})


@dataclass(frozen=True)
class Params:
    """Per-scene parameters of a batch. Shapes: S scenes, K phases, D dimensions.

    Attributes:
        gravity: (S, D) m/s².   domain_min, domain_max: (S, D) m.
        rho0: (S, K) phase rest densities ρ_k (kg/m³).   phase_viscosity: (S, K) η_f / μ_k (Pa s).
        material: :class:`MaterialParams`, (S,) tensors.
        viscosity: :class:`ViscosityParams` (baselines), (S,) tensors.
        kinematic: (S,) bool, ``material.viscosity_units == "kinematic"``: the scene's viscosity numbers (the
            phases', ``material``'s and ``viscosity``'s) are ν in m²/s, not η in Pa s (physics.md A6;
            :mod:`torchsph.units`).
    """

    gravity: torch.Tensor
    domain_min: torch.Tensor
    domain_max: torch.Tensor
    rho0: torch.Tensor
    phase_viscosity: torch.Tensor
    material: MaterialParams
    viscosity: ViscosityParams
    kinematic: torch.Tensor

    @staticmethod
    def from_scenes(scenes: list, **tt) -> "Params":
        """From the resolved scenes (:class:`~torchsph.config.Scene`); ``tt``: dtype and device."""
        return Params(
            gravity=torch.tensor([s.gravity for s in scenes], **tt),
            domain_min=torch.tensor([s.domain.min for s in scenes], **tt),
            domain_max=torch.tensor([s.domain.max for s in scenes], **tt),
            rho0=torch.tensor([[ph.density for ph in s.phases] for s in scenes], **tt),
            phase_viscosity=torch.tensor([[ph.viscosity for ph in s.phases] for s in scenes], **tt),
            material=MaterialParams.from_models([s.material for s in scenes], **tt),
            viscosity=ViscosityParams.from_models([s.viscosity for s in scenes], **tt),
            kinematic=torch.tensor([s.material.viscosity_units == "kinematic" for s in scenes], dtype=torch.bool,
                                   device=tt.get("device")),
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
    """Fluid particles. Shapes: x (N, D), v_phase (N, K, D), alpha (N, K), C (N, D, D), scene (N,).

    ``active`` (N,) bool: which rows hold fluid in a batch with emitters (the rest are parked slots that
    pair with nothing and enter no per-scene sum: :mod:`torchsph.emitter`); None: every row (no emitter)."""

    x: torch.Tensor
    v_phase: torch.Tensor
    alpha: torch.Tensor
    C: torch.Tensor
    scene: torch.Tensor
    active: Optional[torch.Tensor] = None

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
