"""The registry of Laplacian operators, selected by the scene's ``solver.visc_operator``.

A leaf of the package: the viscosity solvers (:mod:`.explicit`, :mod:`.weiler2018`, :mod:`.xu2023`)
look their operator up here, and :mod:`torchsph.viscosity` re-exports it.
"""
from __future__ import annotations

from . import monaghan1992, morris1997

__all__ = ["OPERATORS", "get_operator"]

OPERATORS = {m.NAME: m for m in (monaghan1992, morris1997)}


def get_operator(name: str):
    """The operator module registered as ``name`` (``monaghan`` or ``morris``)."""
    if name not in OPERATORS:
        raise ValueError(f"viscosity operator {name!r}: allowed {', '.join(OPERATORS)}")
    return OPERATORS[name]
