"""Viscosity: the Laplacian operators, the baselines' explicit and implicit viscosity and IMM's phase
viscosity — one module per published method, selected by name (architecture.md §9.1).

Operators (the scene's ``solver.visc_operator``; :func:`get_operator`):
    :mod:`.monaghan1992`  ``monaghan`` — central-force operator (IMM-code, SPlisHSPlasH); the default.
    :mod:`.morris1997`    ``morris`` — componentwise Brookshaw operator (accurate for shear).

Viscosity solvers:
    :mod:`.explicit`    explicit Laplacian viscosity of the ``dfsph_ev`` baseline (Newtonian or the
                        Cross model of eq. 28, from the scene's ``viscosity`` block).
    :mod:`.weiler2018`  implicit viscosity, matrix-free CG with block-Jacobi preconditioner (``dfsph_iv``).
    :mod:`.xu2023`      IMM's phase viscosity (eq. 12, ``imm``) and the solvent viscosity of ``ours``
                        (physics.md §3.3b) in IMM-code form.

Adding an operator is one module with NAME, EULER_DT, laplacian, factor, apply_pair, pair_block,
listed in :data:`.operators.OPERATORS`, plus a test.
"""
from . import monaghan1992, morris1997  # noqa: F401
from .operators import OPERATORS, get_operator  # noqa: F401
from .explicit import explicit_viscosity_accel, particle_viscosity  # noqa: F401
from .weiler2018 import implicit_viscosity_solve  # noqa: F401
from .xu2023 import phase_viscosity_accel, solvent_viscosity_accel  # noqa: F401

__all__ = ["OPERATORS", "get_operator", "explicit_viscosity_accel", "particle_viscosity",
           "implicit_viscosity_solve", "phase_viscosity_accel", "solvent_viscosity_accel"]
