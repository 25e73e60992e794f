"""The run's fixed Setup and the per-scene parameters: typed dataclasses apart from the config models.

* ``Params.material`` / ``Params.viscosity`` hold one (S,) tensor per numeric per-scene field of the config's
  ``Material`` / ``Viscosity``; ``Setup.material`` holds only the batch switches (no scene's float);
* λ lives in ``params.material.relaxation_time`` only: τ_σ of a fixed ``stress_time_scale`` equal to λ gives
  the same run as ``"lambda"``;
* ``Setup`` is frozen; the driver's switches (timer, settling) reach the step as arguments.
"""
import dataclasses
import typing

import pytest
import torch

from torchsph.config import Material, Spec, Viscosity, scene_numbers
from torchsph.methods import NO_TIMER, RUNNING, StepSwitches
from torchsph.simulate import PhaseTimers, run
from torchsph.state import MaterialParams, MaterialSwitches, ViscosityParams
from torchsph.viscoelastic import stress_time

from .scenes import fluid, make_sim, mixture_box


def _names(cls):
    return [f.name for f in dataclasses.fields(cls)]


def _batch_fields(model):
    return [f.name for f in dataclasses.fields(model) if f.metadata.get("spec", Spec()).scope == "batch"]


def test_parameter_dataclasses_mirror_the_config_declarations():
    """Every per-scene number of the config is an (S,) tensor field of the same name, every batch switch a
    field of MaterialSwitches, and nothing else; the annotations say so."""
    assert _names(MaterialParams) == scene_numbers(Material)
    assert _names(ViscosityParams) == scene_numbers(Viscosity)
    assert _names(MaterialSwitches) == _batch_fields(Material)
    for cls in (MaterialParams, ViscosityParams):
        assert set(typing.get_type_hints(cls).values()) == {torch.Tensor}, cls


def test_setup_is_frozen_and_exposes_only_switches():
    sim = make_sim(mixture_box("ours", n=6, s=0.05, relaxation_time=0.02))
    setup = sim.setup
    assert isinstance(setup.material, MaterialSwitches) and setup.material.stress_time_scale == "lambda"
    assert not hasattr(setup.material, "relaxation_time")  # the number is per scene: params.material
    assert isinstance(sim.params.material, MaterialParams)
    torch.testing.assert_close(sim.params.material.relaxation_time, torch.tensor([0.02], dtype=torch.float64))
    assert setup.viscosity_model == "newtonian"
    with pytest.raises(dataclasses.FrozenInstanceError):
        setup.fuse = None
    with pytest.raises(dataclasses.FrozenInstanceError):
        sim.params.material = None


def test_stress_time_is_lambda_or_the_fixed_time():
    lam = torch.tensor([0.006, 0.02], dtype=torch.float64)
    assert stress_time(lam, "lambda") is lam
    torch.testing.assert_close(stress_time(lam, 0.001), torch.full_like(lam, 0.001), rtol=0, atol=0)


def test_a_fixed_stress_time_equal_to_lambda_gives_the_same_run():
    """τ_σ has one source, λ: ``stress_time_scale: 0.02`` with λ = 0.02 s steps exactly like ``"lambda"``."""
    out = []
    for tau in ("lambda", 0.02):
        raw = mixture_box("ours", n=6, s=0.05, relaxation_time=0.02, stress_time_scale=tau)
        sim = make_sim(raw)
        g = torch.Generator().manual_seed(0)
        fluid(sim).v_phase = 0.05 * torch.randn(fluid(sim).v_phase.shape, generator=g, dtype=torch.float64)
        for _ in range(3):
            sim.step(1e-3)
        out.append(fluid(sim).C.clone())
    assert float((out[0] - torch.eye(2, dtype=torch.float64)).abs().max()) > 1e-6  # the stress acted
    assert torch.equal(out[0], out[1])


def test_the_timer_is_the_drivers_not_the_setup():
    """PhaseTimers times the phases through the step's switches and leaves the setup as it was."""
    sim = make_sim(mixture_box("ours", n=6, s=0.05))
    setup = sim.setup
    assert RUNNING == StepSwitches(timer=NO_TIMER, settling=False)
    timers = PhaseTimers()
    run(sim, t_end=0.004, frame_dt=0.002, hooks=[timers], handle_signals=False)
    assert {"step", "neighbours", "precompute", "divergence", "viscoelastic", "transport"} <= set(timers.seconds)
    assert timers.steps == sim.steps > 0
    assert sim.timer is NO_TIMER and sim.setup is setup
