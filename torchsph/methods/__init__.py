"""The solvers, one registered module each, selected by the scene's ``method`` (architecture.md §3, §9.1).

Registered methods:
    ``ours``      (:mod:`.ours`) Algorithm 1 of the paper: implicit mixture model + VFSPH + conformation tensor.
    ``imm``       (:mod:`.imm`) the IMM baseline: same mixture model, Newtonian phase viscosities, constant C_d.
    ``dfsph_ev``  (:mod:`.dfsph_ev`) DFSPH (volume form) with explicit Laplacian viscosity.
    ``dfsph_iv``  (:mod:`.dfsph_iv`) DFSPH with the implicit viscosity of Weiler et al. 2018.

Each is a :class:`~torchsph.methods.base.Method`; adding a method is one module with one registered
subclass plus a test. Sub-steps they share are in :mod:`.common`.
"""
from .base import METHODS, NO_TIMER, RUNNING, Method, Setup, StepInfo, StepSwitches, TransportInfo, get_method, \
    method_names, register  # noqa: F401
from . import dfsph_ev, dfsph_iv, imm, ours  # noqa: E402,F401  (registers them)

__all__ = ["METHODS", "NO_TIMER", "RUNNING", "Method", "Setup", "StepInfo", "StepSwitches", "TransportInfo",
           "get_method", "method_names", "register"]
