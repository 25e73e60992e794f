"""The compiled step (issue 12): ``torch.compile`` of the step's pure phases, the eager path as reference.

A step is a chain of phases (pairs, precompute, the pressure passes, viscosity, viscoelastic stress,
transport); each phase is a pure function of tensors that :class:`Fuser` compiles once per process
(inductor: C++/OpenMP on CPU, Triton on CUDA) with ``fullgraph=True``, so a phase is one call instead of
hundreds of small aten ops. The Jacobi passes are a compiled chunk of ``check_every`` iterations between
host checks of convergence (:func:`torchsph.pressure.solve_incompressibility`). Shapes are static
between neighbour rebuilds (the dense (N, K) pair layout of :mod:`torchsph.pairs`); a shape change
(a reallocated neighbour matrix, a new batch size) recompiles once and then marks that size dynamic
(torch's automatic dynamic shapes). ``dt`` reaches the phases as a 0-d tensor, so a changing step
neither recompiles nor syncs.

Compiled code is cached on disk by inductor (``TORCHINDUCTOR_CACHE_DIR``, default
``/tmp/torchinductor_$USER``): a second run of the same scene skips code generation.
"""
from __future__ import annotations

import os

import torch

__all__ = ["Fuser", "EAGER", "compiled", "resolve"]

_CACHE: dict = {}


def compiled(fn):
    """``torch.compile(fn, fullgraph=True)``, one wrapper per function for the whole process."""
    c = _CACHE.get(fn)
    if c is None:
        import torch._dynamo

        # a batch of each shape, dtype and pass kind is one entry; datagen runs many batches
        torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit, 64)
        c = _CACHE[fn] = torch.compile(fn, fullgraph=True)
    return c


class Fuser:
    """``fuse(fn)``: ``fn`` compiled when enabled, else ``fn`` itself (the eager reference path).

    Attributes:
        enabled: compile the phases.  check_every: Jacobi iterations between convergence checks (a host
            sync each; 1 on CPU, where a check costs nothing, 4 on CUDA).
    """

    def __init__(self, enabled: bool = False, check_every: int = 1):
        self.enabled = bool(enabled)
        self.check_every = int(check_every)

    def __call__(self, fn):
        return compiled(fn) if self.enabled else fn

    def __repr__(self) -> str:
        return f"Fuser(enabled={self.enabled}, check_every={self.check_every})"


EAGER = Fuser(False, 1)


def resolve(setting: str, device: torch.device, cpu_min_particles: int | None = None,
            num_particles: int = 0) -> bool:
    """Whether ``solver.compile`` (``auto``, ``on``, ``off``) compiles this run.

    ``auto``: on CUDA (one call per phase instead of hundreds of kernel launches); on CPU only where the
    method measured faster compiled (:attr:`torchsph.methods.Method.cpu_compile_min_particles`: batches of
    at least that many fluid + wall particles; none for ``dfsph_ev``, whose eager step measured faster at
    1.7k–75k particles, docs/performance.md), else off. ``TORCHSPH_COMPILE=0|1`` overrides ``auto``.
    """
    if setting in ("on", "off"):
        return setting == "on"
    env = os.environ.get("TORCHSPH_COMPILE")
    if env in ("0", "1"):
        return env == "1"
    if device.type == "cuda":
        return True
    return cpu_min_particles is not None and num_particles >= cpu_min_particles
