"""Analytic channel flows used by the validation tests (physics.md I5)."""
from __future__ import annotations

import math

import numpy as np


def channel_scene(method="dfsph_ev", nx=8, ny=20, L=1.0, force=8.0, rho=1.0, eta=1.0, dt=5e-4, t_end=1.2,
                  top_velocity=None, **over) -> dict:
    """Periodic-in-x channel of ny fluid rows across L, 2-layer plate walls (V_b = V0) at both sides."""
    s = L / ny
    W = nx * s
    top = {"shape": "plate", "center": [W / 2, L + s], "size": [W, 2 * s], "angle_deg": 0.0}
    if top_velocity is not None:
        top["motion"] = {"translate": {"velocity": [top_velocity, 0.0], "start": 0.0, "stop": 1e9}}
    raw = {
        "dim": 2, "method": method, "particle_radius": s / 2, "dt": dt, "t_end": t_end, "frame_dt": t_end,
        "gravity": [force, 0.0], "periodic": [True, False],
        "domain": {"min": [0.0, -3 * s], "max": [W, L + 3 * s]},
        "phases": [{"name": "water", "density": rho, "viscosity": eta}],
        "viscosity": eta,
        "solver": {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "visc_operator": "morris"},
        "boundaries": [{"shape": "plate", "center": [W / 2, -s], "size": [W, 2 * s], "angle_deg": 0.0}, top],
        "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [W, L]}],
    }
    for k, v in over.items():
        raw[k] = v
    return raw


def poiseuille_series(y, t, F, nu, L, n_terms=200):
    """Morris et al. 1997 start-up of plane Poiseuille flow (no-slip at y = 0 and y = L)."""
    y = np.asarray(y, float)
    u = F / (2 * nu) * y * (L - y)
    for n in range(n_terms):
        k = 2 * n + 1
        u = u - 4 * F * L ** 2 / (nu * math.pi ** 3 * k ** 3) * np.sin(k * math.pi * y / L) * \
            math.exp(-k ** 2 * math.pi ** 2 * nu * t / L ** 2)
    return u


def couette_series(y, t, U, nu, L, n_terms=200):
    """Start-up of plane Couette flow: wall at y = L moves with U from t = 0."""
    y = np.asarray(y, float)
    u = U * y / L
    for n in range(1, n_terms + 1):
        u = u + 2 * U / (n * math.pi) * (-1) ** n * np.sin(n * math.pi * y / L) * \
            math.exp(-n ** 2 * math.pi ** 2 * nu * t / L ** 2)
    return u
