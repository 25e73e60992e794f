"""Smoke test of every registered method (torchsph.methods.METHODS) in float32 and float64.

5 steps of a tiny 2D two-phase dam break (6 × 6 particles, ρ = (1000, 1500), α = (0.4, 0.6) on the left
half and (0.9, 0.1) on the right, C_d0 = 0.5 and C_f = 0.01 so that `ours`/`imm` really transport α):
the state stays finite and the run "ok", the mass Σ_i V0 Σ_k α_k ρ_k is conserved, Σ_k α_k = 1 and
α ∈ [0, 1]. Tolerances: 1e-12 (float64), 1e-5 relative (float32, physics.md §D). The scene also has to move
(gravity), so a frozen or failed state cannot pass.
"""
import pytest
import torch

from torchsph.config import METHOD_PHASES
from torchsph.methods import METHODS, Method, register

from .scenes import fluid, make_sim, masses

TOL = {torch.float64: 1e-12, torch.float32: 1e-5}


def _tiny(method):
    s = 0.04
    return {"dim": 2, "method": method, "particle_radius": s / 2, "dt": 1e-3, "t_end": 0.1, "frame_dt": 0.01,
            "domain": {"min": [-0.12, -0.12], "max": [0.52, 0.52]},  # a multiple of s: lattice-aligned
            "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                       {"name": "polymer", "density": 1500.0, "viscosity": 0.5}],
            "material": {"C_d0": 0.5, "C_f": 0.01, "alpha0": 0.3, "beta0": 0.2, "eta0": 1.0, "eta_max": 2.0},
            "viscosity": 0.05,
            "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.4], "open_top": True}],
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.12, 0.24], "alpha": [0.4, 0.6]},
                       {"shape": "box", "min": [0.12, 0.0], "max": [0.24, 0.24], "alpha": [0.9, 0.1]}]}


def test_every_method_is_covered():
    assert set(METHODS) == {"ours", "imm", "dfsph_ev", "dfsph_iv"}, sorted(METHODS)


def test_the_config_declares_the_registered_methods():
    """The config validates ``method:`` and the phase count without importing the methods (no import loop):
    its METHOD_PHASES names exactly the registered methods, and a method undeclared there cannot register."""
    assert list(METHOD_PHASES) == list(METHODS)
    assert {k: m.num_phases for k, m in METHODS.items()} == {"dfsph_ev": None, "dfsph_iv": None, "imm": 2, "ours": 2}
    with pytest.raises(ValueError, match="not declared in torchsph.config.METHOD_PHASES"):
        @register
        class Undeclared(Method):
            name = "undeclared"
    assert "undeclared" not in METHODS


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("method", sorted(METHODS))
def test_method_smoke(method, dtype, device):
    sim = make_sim(_tiny(method), dtype=dtype, device=device)
    f = fluid(sim)
    tol = TOL[dtype]
    m0 = masses(sim).double().sum()
    x0, a0 = f.x.clone(), f.alpha.clone()
    for _ in range(5):
        sim.step(1e-3)
        assert torch.isfinite(f.x).all() and torch.isfinite(f.v_phase).all()
        assert torch.isfinite(f.alpha).all() and torch.isfinite(f.C).all()
        assert float(f.alpha.min()) >= 0.0 and float(f.alpha.max()) <= 1.0
        assert float((f.alpha.double().sum(1) - 1).abs().max()) <= tol
        assert abs(float(masses(sim).double().sum() / m0) - 1) <= tol
    assert sim.status() == ["ok"]
    assert f.x.dtype == dtype and f.v_phase.dtype == dtype
    assert float((f.x - x0).abs().max()) > 1e-6  # it moved
    if method in ("ours", "imm"):  # the mixture methods transport α (drift and diffusion)
        assert float((f.alpha - a0).abs().max()) > 1e-4
