"""``material.viscosity_units`` (physics.md A6), one switch per scene for every viscosity number.

* A kinematic scene (numbers ν in m²/s) with equal phase densities ρ steps exactly like its dynamic twin whose
  every viscosity number is ρν (phases, η0, η_max, the ``viscosity`` block: Newtonian and Cross), to
  round-off in float64, for ``ours``, ``imm``, ``dfsph_ev`` and ``dfsph_iv`` — both scenes in one batch, so the
  switch is per scene; the same numbers read dynamic give another flow.
* With unequal densities the kinematic reading multiplies by the density the physics divides by: the
  particle's mixture rest density ρ̄ (``ours``, the baselines), the phase's own ρ_k for the IMM μ_k
  (physics.md §5.3).
* The time-step limits and the fixed-dt warning read the scene's numbers the same way.
"""
import copy
import warnings

import pytest
import torch

from torchsph.config import ConfigError, load_config
from torchsph.simulate import Simulator

from ..helpers import dam_scene

RHO = 1200.0
STEPS = 25


def _scene(method, rho=(RHO, RHO), alpha=None, units="kinematic", nu_f=0.002, nu_p=0.01, viscosity=None):
    """A 10 × 10 column collapsing in a tank (s = 4 cm), 25 steps of 1 ms; viscosity numbers as given."""
    alpha = alpha or ([0.0, 1.0] if method == "ours" else [0.5, 0.5])
    raw = dam_scene(method=method, r=0.02, col=(0.4, 0.4), dt=1e-3, t_end=0.1, frame_dt=0.05,
                    phases=[{"name": "water", "density": rho[0], "viscosity": nu_f},
                            {"name": "polymer", "density": rho[1], "viscosity": nu_p}],
                    material={"viscosity_units": units, "eta0": nu_p, "eta_max": 2 * nu_p, "alpha0": 0.3,
                              "relaxation_time": 0.02, "C_d0": 0.6, "C_f": 0.001, "beta0": 0.2},
                    viscosity=viscosity if viscosity is not None else 0.01,
                    fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.4], "alpha": alpha}])
    return raw


def _times(raw, f, f_phase=None):
    """``raw`` read dynamic with every viscosity number multiplied by f (the phases' by ``f_phase[k]``)."""
    raw = copy.deepcopy(raw)
    raw["material"]["viscosity_units"] = "dynamic"
    for k, ph in enumerate(raw["phases"]):
        ph["viscosity"] *= f if f_phase is None else f_phase[k]
    raw["material"]["eta0"] *= f
    raw["material"]["eta_max"] *= f
    v = raw["viscosity"]
    if isinstance(v, dict):
        raw["viscosity"] = {k: (x * f if k in ("eta", "eta_zero", "eta_inf") else x) for k, x in v.items()}
    else:
        raw["viscosity"] = v * f
    return raw


def _run_batch(raws, steps=STEPS):
    scenes = [dict(r, name=f"s{n}") for n, r in enumerate(raws)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(load_config({"scenes": scenes}), dtype=torch.float64)
    for _ in range(steps):
        sim.step(1e-3)
    f = sim.state.fluid
    assert sim.status() == ["ok"] * len(raws), sim.status()
    return [(f.x[f.scene == s], f.v_phase[f.scene == s], f.C[f.scene == s], f.alpha[f.scene == s])
            for s in range(len(raws))], sim


def _close(a, b, rtol=1e-9):
    for u, w in zip(a, b):
        scale = float(w.abs().max()) or 1.0
        assert float((u - w).abs().max()) <= rtol * scale, float((u - w).abs().max()) / scale


def _far(a, b, tol=1e-6):
    """The velocities differ by more than ``tol`` of their size: the numbers were read another way."""
    assert float((a[1] - b[1]).abs().max()) > tol * float(b[1].abs().max())


CASES = {
    "ours": dict(method="ours"),
    "imm": dict(method="imm"),
    "dfsph_ev_newtonian": dict(method="dfsph_ev", viscosity=0.02),
    "dfsph_ev_cross": dict(method="dfsph_ev", viscosity={"model": "cross", "eta_zero": 0.02, "eta_inf": 0.002,
                                                         "cross_l": 0.5, "cross_N": 1.0}),
    "dfsph_iv": dict(method="dfsph_iv", viscosity=0.05),
}


@pytest.mark.parametrize("case", list(CASES))
def test_kinematic_scene_equals_its_dynamic_twin_with_numbers_times_rho(case):
    """Equal phase densities ρ = 1200: the kinematic scene, its twin (every number × ρ, dynamic) and the same
    numbers read dynamic, in one batch; the first two agree to round-off, the third does not."""
    kin = _scene(**CASES[case])
    (a, b, c), sim = _run_batch([kin, _times(kin, RHO), _times(kin, 1.0)])
    assert sim.params.kinematic.tolist() == [True, False, False]
    _close(a, b)
    _far(a, c)


def test_unequal_densities_read_with_the_particles_mixture_density():
    """ρ = (1000, 1500): a pure-polymer `ours` body (ρ̄ = 1500 everywhere) equals the twin × ρ̄ = 1500, not × the
    water's 1000; the IMM's μ_k go with their own ρ_k (physics.md §5.3); `dfsph_ev` at α = (0.5, 0.5) with
    ρ̄ = 1250."""
    rho = (1000.0, 1500.0)
    kin = _scene("ours", rho=rho, alpha=[0.0, 1.0])
    (a, b, c), _ = _run_batch([kin, _times(kin, 1500.0), _times(kin, 1000.0)])
    _close(a, b)
    _far(a, c)
    kin = _scene("imm", rho=rho, alpha=[0.5, 0.5], nu_f=0.01, nu_p=0.05)
    (a, b, c), _ = _run_batch([kin, _times(kin, 1.0, f_phase=rho), _times(kin, 1250.0)])
    _close(a, b)
    _far(a, c)
    kin = _scene("dfsph_ev", rho=rho, alpha=[0.5, 0.5], viscosity=0.05)
    (a, b, c), _ = _run_batch([kin, _times(kin, 1250.0), _times(kin, 1000.0)])
    _close(a, b)
    _far(a, c)


@pytest.mark.parametrize("case", ["ours", "imm", "dfsph_ev_newtonian", "dfsph_ev_cross"])
def test_dt_limits_read_the_scene_numbers_the_same_way(case):
    """The method's limits (physics.md §B.2, §B.3, §B.3b, at t = 0 and after a few steps) of the kinematic scene
    equal its twin's."""
    kin = _scene(**CASES[case])
    out = []
    for raw in (kin, _times(kin, RHO)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = Simulator(load_config(raw), dtype=torch.float64)
        lims = [sim.method.setup_limits(sim.setup, sim.state, sim._initial_info())]
        for _ in range(5):
            info = sim.step(1e-3)
        lims.append(sim.method.dt_limits(sim.setup, sim.state, info))
        out.append([{k: float(v) for k, v in d.items()} for d in lims])
    assert out[0][0].keys() == out[1][0].keys() and "viscosity" in out[0][0]
    for d0, d1 in zip(out[0], out[1]):
        for k in d0:
            assert d0[k] == pytest.approx(d1[k], rel=1e-9), k


def test_fixed_dt_warning_reads_kinematic_numbers():
    """A kinematic ν = 1 m²/s baseline at s = 4 cm: the viscous limit 0.8 · 0.153 s²/ν = 0.196 ms, so 1 ms warns; the
    same number read as Pa s (ν = 1e-3 m²/s) does not."""
    raw = _scene("dfsph_ev", viscosity=1.0)
    with pytest.warns(UserWarning, match=r"exceeds the viscosity limit 0\.000196 s"):
        Simulator(load_config(raw))
    raw["material"]["viscosity_units"] = "dynamic"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Simulator(load_config(raw))


def test_the_paper_numbers_fit_the_ranges_in_either_reading():
    """15 m²/s read as Pa s at ρ = 1000 is 1.5e4 Pa s: accepted for η0, η_max, phases and the viscosity block."""
    raw = _scene("ours", nu_p=15000.0, units="dynamic")
    raw["material"]["eta_max"] = 15000.0
    load_config(raw)
    load_config(_scene("dfsph_ev", viscosity={"model": "cross", "eta_zero": 15000.0, "eta_inf": 1.5}))
    with pytest.raises(ConfigError, match=r"material\.viscosity_units = 'SI'"):
        load_config(_scene("ours", units="SI"))
