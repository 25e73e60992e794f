"""The viscosity reading of a scene (``material.viscosity_units``, physics.md A6) and the SI units of what
torchsph writes.

A scene's viscosity numbers — phase viscosities (η_f, IMM μ_k), η0 and η_max, the ``viscosity`` block of
the baselines (Newtonian ``eta``, Cross ``eta_zero``/``eta_inf``) — are read one way for the whole scene:

* ``dynamic`` (the default): η in Pa·s, ν = η/ρ;
* ``kinematic`` (the paper's numbers, A6): ν in m²/s, η_dyn = ρν.

ρ is the density the physics divides by at that place: the particle's mixture rest density ρ̄ for the
solvent term, the polymer stress and the baselines' viscosity; the phase's own ρ_k for the IMM μ_k
(physics.md §5.3). The reading is per scene: ``Params.kinematic`` is an (S,) bool tensor, gathered per
particle with the scene ids, so one batch may mix readings.
"""
from __future__ import annotations

import torch

__all__ = ["READINGS", "VISCOSITY_UNITS", "viscosity_unit", "dynamic_viscosity", "kinematic_viscosity"]

#: the values of ``material.viscosity_units``
READINGS = ("dynamic", "kinematic")
#: the SI unit of a scene's viscosity numbers (and of its ``viscosity`` dataset) under each reading
VISCOSITY_UNITS = {"dynamic": "Pa s", "kinematic": "m^2/s"}


def viscosity_unit(reading: str) -> str:
    """``"Pa s"`` or ``"m^2/s"``: the unit of the viscosity numbers of a scene read ``reading``."""
    if reading not in VISCOSITY_UNITS:
        raise ValueError(f"viscosity_units must be one of {', '.join(READINGS)}, got {reading!r}")
    return VISCOSITY_UNITS[reading]


def dynamic_viscosity(value: torch.Tensor, rho: torch.Tensor, kinematic: torch.Tensor) -> torch.Tensor:
    """The dynamic viscosity (Pa·s) of a viscosity number as the scene reads it (physics.md A6):
    ``value`` itself where the reading is dynamic, η_dyn = ρ·value where it is kinematic.

    Args:
        value: viscosity numbers, (N,) or broadcastable.  rho: density ρ (kg/m³), broadcastable.
        kinematic: bool, broadcastable (per particle: ``params.kinematic[scene]``).
    """
    return torch.where(kinematic, rho * value, value)


def kinematic_viscosity(value: torch.Tensor, rho: torch.Tensor, kinematic: torch.Tensor) -> torch.Tensor:
    """The kinematic viscosity ν (m²/s) of a viscosity number as the scene reads it (physics.md A6):
    ν = value/ρ where the reading is dynamic, ``value`` itself where it is kinematic."""
    return torch.where(kinematic, value, value / rho)
