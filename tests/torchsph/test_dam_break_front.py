"""physics.md §B and issue 9: the 2D dam break with the adaptive step and defaults stays stable and its surge front
follows Martin & Moyce (1952) — the coarse CPU version of benchmarks/dam_break_front.py."""
import warnings

import numpy as np
import pytest
import torch

from torchsph.config import load_config
from torchsph.simulate import simulate

#: Martin & Moyce (1952), Fig. 3, n² = 2: (T = t sqrt(2g/a), Z = x_front/a) for a = 1.125 in and 2.25 in
#: (the digitised values of PySPH's db_exp_data), the points with 0.8 ≤ T ≤ 3.
MARTIN_MOYCE = np.array([[0.849, 1.245], [1.212, 1.443], [1.602, 1.884], [2.283, 2.689], [2.950, 3.728],
                         [0.832, 1.217], [1.219, 1.474], [1.997, 2.292], [2.547, 2.995]])
A = 0.25  # column width a (height 2a)


def front_rms(T, Z, data=MARTIN_MOYCE):
    """RMS relative error of Z_sim(T − shift) against the data, minimised over a shift in [0, 1]."""
    best = (np.inf, 0.0)
    for sh in np.linspace(0.0, 1.0, 1001):
        z = np.interp(data[:, 0] - sh, T, Z)
        best = min(best, (float(np.sqrt(np.mean(((z - data[:, 1]) / data[:, 1]) ** 2))), float(sh)))
    return best


@pytest.mark.slow
def test_coarse_dam_break_follows_martin_moyce():
    raw = {"dim": 2, "method": "dfsph_ev", "particle_radius": 0.01, "dt": "cfl", "t_end": 0.34, "frame_dt": 0.01,
           "domain": {"min": [-0.05, -0.05], "max": [1.05, 1.6]},
           "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.001}], "viscosity": 0.001,
           "boundaries": [{"shape": "box", "min": [0, 0], "max": [1.0, 0.6], "open_top": True}],
           "fluids": [{"shape": "box", "min": [0, 0], "max": [A, 2 * A]}]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(load_config(raw), dtype=torch.float32, keep_frames=True)
    assert res.status == ["ok"]
    T = np.array([d[0]["time"] for _, d in res.frames]) * np.sqrt(2 * 9.81 / A)
    Z = np.array([a[0]["position"][a[0]["alpha"].sum(1) > 0.5][:, 0].max() for a, _ in res.frames]) / A
    rms, shift = front_rms(T, Z)
    assert rms <= 0.05, (rms, shift)  # measured 3.2 % after a shift of 0.12
