"""The discretisation relations of a particle lattice (physics.md §0), with no dependency on the config.

* spacing s = 2r (the lattice spacing, the particle "diameter");
* support radius h = 4r = 2s (the paper's h in eq. 1);
* rest volume V0 = s^D, or in 2D by default the calibrated V0 = 1/Σ_j W(x_j) over an infinite
  square lattice (the 2D lattice is 0.086 % over-dense with s², more than the solver tolerance).

:mod:`torchsph.schema` re-exports these (the tools read them from there); the config's derived
``Scene.spacing``/``Scene.support_radius`` read them from here.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["spacing", "support_radius", "rest_volume", "lattice_offsets", "lattice_volume"]


def spacing(particle_radius: float) -> float:
    """Lattice spacing s = 2r."""
    return 2.0 * float(particle_radius)


def support_radius(particle_radius: float) -> float:
    """Kernel support radius h = 4r = 2s."""
    return 4.0 * float(particle_radius)


def lattice_offsets(s: float, h: float, dim: int):
    """(P, D) float64 tensor of every square/cubic lattice point within the support of the origin
    (the origin included): the neighbourhood of an interior lattice particle."""
    import torch

    n = int(math.ceil(h / s)) + 1
    ax = np.arange(-n, n + 1) * s
    mesh = np.meshgrid(*([ax] * dim), indexing="ij")
    return torch.from_numpy(np.stack([m.reshape(-1) for m in mesh], 1))


def lattice_volume(s: float, h: float, dim: int) -> float:
    """Calibrated rest volume V0 = 1/Σ_j W(x_j) over an infinite square/cubic lattice (physics.md §0)."""
    import torch

    from .kernels import cubic_spline

    r = torch.linalg.vector_norm(lattice_offsets(s, h, dim), dim=1)
    return 1.0 / cubic_spline(r, h, dim).sum().item()


def rest_volume(particle_radius: float, dim: int, calibrate: bool) -> float:
    """V0: the calibrated lattice volume when ``calibrate`` (2D default), else s^D."""
    s, h = spacing(particle_radius), support_radius(particle_radius)
    return lattice_volume(s, h, dim) if calibrate else s ** dim
