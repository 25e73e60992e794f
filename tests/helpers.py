"""Small scene builders shared by the tests."""
from __future__ import annotations

import copy

import torch

from torchsph.config import load_config


def tank_scene(nx=8, ny=16, s=0.05, eta=2.0, dt=0.002, **over) -> dict:
    """physics.md I2: a nx × ny water column in a 2-layer open-top tank of the same width."""
    w, hgt = nx * s, ny * s
    raw = {
        "dim": 2, "method": "dfsph_ev", "particle_radius": s / 2, "dt": dt, "t_end": 1.0, "frame_dt": 0.1,
        "domain": {"min": [-0.2, -0.2], "max": [w + 0.2, hgt + 0.5]},
        "solver": {"max_volume_error": 1e-4, "max_divergence_error": 1e-3},
        "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01}],
        "viscosity": eta,
        "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [w, hgt + 2 * s], "open_top": True}],
        "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [w, hgt]}],
    }
    raw.update(copy.deepcopy(over))
    return raw


def dam_scene(col=(0.3, 0.3), tank=(0.8, 0.5), r=0.01, dt=0.001, t_end=0.3, **over) -> dict:
    raw = {
        "dim": 2, "method": "dfsph_ev", "particle_radius": r, "dt": dt, "t_end": t_end, "frame_dt": 0.05,
        "domain": {"min": [-0.1, -0.1], "max": [tank[0] + 0.1, tank[1] + 0.5]},
        "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01}],
        "viscosity": 0.01,
        "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": list(tank), "open_top": True}],
        "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": list(col)}],
    }
    raw.update(copy.deepcopy(over))
    return raw


def resolved(raw: dict) -> list[dict]:
    return load_config(raw)


def f64():
    return dict(dtype=torch.float64)


# ------------------------------------------------------------ brute-force pairs on small lattices
def lattice(n, s, dim, offset=0.5, dtype=torch.float64):
    """Points (idx + offset)·s of an n[0] × … lattice (float64)."""
    g = torch.meshgrid(*[torch.arange(m, dtype=dtype) for m in n], indexing="ij")
    return (torch.stack([a.reshape(-1) for a in g], -1) + offset) * s


def make_wrap(box, periodic, dtype=torch.float64):
    """Minimum image on the periodic axes of a box of lengths ``box``."""
    box = torch.as_tensor(box, dtype=dtype)
    axes = [a for a, p in enumerate(periodic) if p]

    def wrap(d):
        out = d.clone()
        for a in axes:
            out[..., a] = d[..., a] - box[a] * torch.round(d[..., a] / box[a])
        return out
    return wrap


def brute_pairs(x_i, x_j, h, dim, wrap=None, same=True):
    """All pairs |x_ij| < h by brute force (no self pairs when ``same``), as :class:`Pairs`."""
    from torchsph.sph import make_pairs

    d = x_i[:, None, :] - x_j[None, :, :]
    if wrap is not None:
        d = wrap(d)
    mask = d.norm(dim=-1) < h
    if same:
        mask &= ~torch.eye(x_i.shape[0], dtype=torch.bool)
    i, j = mask.nonzero(as_tuple=True)
    return make_pairs(i, j, x_i, x_j, x_i.shape[0], h, dim, wrap=wrap)
