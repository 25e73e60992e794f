"""physics.md I2, mixture variant: the hydrostatic column as a 50/50 mixture of ρ = (1000, 2000) at C_d = 1.

Setup (I2): 2D, 8 × 16 particles, s = 0.05, h = 0.1, calibrated V0, 2-layer walls with V_b = V0,
η_f = 2 Pa s, dt = 2 ms; 400 steps with v_k *= 0.98, then 100 undamped steps. Method `ours` with constant
C_d = 1 (bonding network off), C_f = 0, and a negligible polymer (α0 = 0 ⇒ η_s = η0 = 1e-3 Pa s, modulus
0.08 Pa against a hydrostatic 8 kPa). The solvent term uses the Morris operator, as the single-phase I2
test (tests/torchsph/test_dfsph_ev.py) does and as physics.md §1.2 asks for the analytic tests; I2's prototype
(0.022 m/s single phase) is reproduced with it.

Investigation of the probe that failed (slope 0.954, mean (φ−1)+ 9.8e-5, mean |v̄| 0.043 > 0.03). The probe
was tests/torchsph/test_ours.py's ``_settled_mixture``: **300** damped steps (I2: 400) and the **Monaghan** solvent
operator (the default). Measured, mean |v̄| over the 100 free steps:

=====================================================  ======  =======  =====
setup                                                   |v̄|     slope    (φ−1)+
=====================================================  ======  =======  =====
mixture, Monaghan, 300 damped (the probe)               0.0426  0.954    9.8e-5
mixture, Monaghan, 400 damped                           0.0302  0.995    9.8e-5
mixture, Morris, 300 damped                             0.0283  1.011    9.9e-5
**mixture, Morris, 400 damped (I2 as written)**         0.0199  0.941    9.9e-5
single phase ρ = 1500 (both phases), Morris, 400        0.0199  0.941    9.9e-5  (identical to the mixture)
mixture, mobility_correction off                        0.0199  0.941    9.9e-5  (identical: ζ = 1 at C_d = 1)
dfsph_ev ρ = 1000 / 1500, Morris, 400                   0.017 / 0.021
dfsph_ev ρ = 1000, Monaghan, 400                        0.0314
mixture, Morris, η_f = 0.5 / 5                          0.047 / 0.013
mixture, Morris, pressure tol 1e-5 / 1e-6               0.037 / 0.041
mixture, Morris, no divergence pass                     0.016
mixture, Morris / Monaghan, **800** damped              0.0061 / 0.0090
=====================================================  ======  =======  =====

Cause: nothing mixture-specific. At C_d = 1, f_k = 1 and ζ = 1, so the mixture run is bit-for-bit the
single-phase run at ρ̄ = 1500 (asserted below). The free-phase motion is the column still settling: the
square lattice rearranges under load (particles end up to 1.4–1.9 s from their lattice sites), the column
centroid drops by 0.13 mm (Morris) / 0.22 mm (Monaghan) during the 100 free steps, releasing 0.6 / 1.0 J of
potential energy of which 0.34 / 0.44 J show up as kinetic energy (per step, gravity + viscosity add
0.097 J and the incompressibility pass removes 0.093 J). 400 damped steps are not enough for it to finish;
after 800 the free-phase mean |v̄| is 0.006. The figure therefore depends chaotically on anything that
changes the rearrangement (operator, tolerance, η_f, damping length): the Monaghan operator's ≈ 35 % low
shear viscosity (physics.md §1.2) damps it less, and the probe's shorter damping left more of it.
With I2's setup as written (400 damped steps) and the Morris operator every I2 figure holds.
"""
import numpy as np
import pytest
import torch

from ..helpers import tank_scene
from ..measure import report
from .scenes import fluid, make_sim

S = 0.05
DT_I2 = 0.002


def _mixture_tank(alpha=(0.5, 0.5), rho=(1000.0, 2000.0), op="morris", mobility=True):
    return tank_scene(method="ours",
                      phases=[{"name": "water", "density": rho[0], "viscosity": 2.0},
                              {"name": "heavy", "density": rho[1], "viscosity": 2.0}],
                      material={"C_d0": 1.0, "C_f": 0.0, "dynamic_drag": False, "alpha0": 0.0, "eta0": 1e-3,
                                "eta_max": 1e-3},
                      solver={"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "visc_operator": op,
                              "mobility_correction": mobility},
                      fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.8], "alpha": list(alpha)}])


def _settle(sim, damped, free):
    """I2 protocol: ``damped`` steps with v_k *= 0.98, then ``free`` steps; per-free-step figures."""
    f = fluid(sim)
    for _ in range(damped):
        sim.step(DT_I2)
        f.v_phase = f.v_phase * 0.98
    errs, maxs, speeds = [], [], []
    for _ in range(free):
        info = sim.step(DT_I2)
        errs.append(float(info.mean_volume_error[0]))
        maxs.append(float(info.max_volume_error[0]))
        speeds.append(float(f.v.norm(dim=1).mean()))
    return np.mean(errs), max(maxs), np.mean(speeds)


def _pressure_slope(sim):
    """Fitted dP/dy of the Step-5 pressure, ≥ 2 rows from the walls and ≥ 3 rows below the surface."""
    f = fluid(sim)
    x, y, P = f.x[:, 0].numpy(), f.x[:, 1].numpy(), f.pressure.numpy()
    sel = (x > 2 * S) & (x < 6 * S) & (y > 2 * S) & (y < y.max() - 3 * S)
    A = np.stack([y[sel], np.ones(int(sel.sum()))], 1)
    return np.linalg.lstsq(A, P[sel], rcond=None)[0][0]


@pytest.mark.slow
def test_i2_hydrostatic_column_mixture_variant():
    """I2 variant: mean (φ−1)+ ≤ 1.5e-4 (measured 9.85e-5), max φ − 1 ≤ 2e-3 (3.8e-4), pressure slope within
    10 % of −ρ̄ g with ρ̄ = 1500 (measured −5.9 %), mean |v̄| ≤ 0.03 m/s (0.0199)."""
    sim = make_sim(_mixture_tank())
    mean_err, max_err, speed = _settle(sim, 400, 100)
    slope = _pressure_slope(sim)
    report("I2", part="mixture", mean_excess=mean_err, max_excess=max_err, slope_rel_err=slope / (-1500.0 * 9.81) - 1.0,
           mean_speed=speed)
    assert sim.status() == ["ok"]
    assert mean_err <= 1.5e-4, mean_err
    assert max_err <= 2e-3, max_err
    assert abs(slope / (-1500.0 * 9.81) - 1.0) <= 0.10, slope
    assert speed <= 0.03, speed


def test_mixture_at_cd_one_is_the_single_phase_fluid_of_density_rho_bar():
    """C_d = 1 ⇒ f_k = 1, ζ = 1 (physics.md §2): the 50/50 mixture of ρ = (1000, 2000) moves exactly as a single
    fluid of ρ = 1500, with and without mobility correction, and its phases never drift apart (100 steps of
    the I2 protocol; 1e-12)."""
    runs = [make_sim(_mixture_tank()), make_sim(_mixture_tank(rho=(1500.0, 1500.0))),
            make_sim(_mixture_tank(mobility=False))]
    for sim in runs:
        f = fluid(sim)
        for _ in range(100):
            sim.step(DT_I2)
            f.v_phase = f.v_phase * 0.98
    ref = fluid(runs[1])
    assert float(ref.v.norm(dim=1).max()) > 0.05  # the column is moving (the transient of I2)
    for sim in (runs[0], runs[2]):
        f = fluid(sim)
        torch.testing.assert_close(f.x, ref.x, rtol=0, atol=1e-12)
        torch.testing.assert_close(f.v_phase, ref.v_phase, rtol=0, atol=1e-12)
        torch.testing.assert_close(f.pressure / 1500.0, ref.pressure / 1500.0, rtol=0, atol=1e-9)
        assert float((f.v_phase[:, 0] - f.v_phase[:, 1]).abs().max()) == 0.0


@pytest.mark.slow
def test_i2_mixture_free_phase_motion_is_unfinished_settling():
    """The cause of the I2 speed figure (see the module docstring): with twice the damping (800 steps) the
    free-phase mean |v̄| falls to 0.0061 (Morris), a factor 3 below the 400-step value; asserted ≤ 0.01."""
    sim = make_sim(_mixture_tank())
    _, _, speed = _settle(sim, 800, 100)
    assert sim.status() == ["ok"]
    assert speed <= 0.01, speed
