"""Per-scene parameters as tensors (DESIGN §2): the config models stacked over the scenes of a batch.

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

__all__ = ["Params", "stack_model"]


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
