"""Viscosity of the single-phase DFSPH baselines, one module per published method (STYLE §1).

Selected by name from the scene's ``solver.visc_operator`` (explicit, ``dfsph_ev``) or by the
method (``dfsph_iv`` uses :mod:`.weiler2018`). The viscosity *law* (Newtonian or the Cross
model of eq. 28) comes from the scene's ``viscosity`` block and gives a per-particle dynamic
viscosity μ_i; pairs use μ_ij = (μ_i + μ_j)/2.

Modules:
    :mod:`.explicit`    explicit Laplacian viscosity (Monaghan 1992 or Morris 1997 operator).
    :mod:`.weiler2018`  implicit viscosity, matrix-free CG with block-Jacobi preconditioner.
"""
from .explicit import explicit_viscosity_accel, particle_viscosity  # noqa: F401
from .weiler2018 import implicit_viscosity_solve  # noqa: F401

__all__ = ["explicit_viscosity_accel", "particle_viscosity", "implicit_viscosity_solve"]
