"""Stable Python entry points for other tools (datagen, surrogate, notebooks).

    from torchsph.api import load_config, simulate, Simulator
    scenes = load_config("configs/scenes/dam_break_2d.yaml", ["t_end=0.5"])
    result = simulate(scenes, device="cpu", out="run.h5")      # RunResult: status, steps, seconds, ...
    sim = Simulator(scenes); run(sim, on_frame=lambda k, s: ...)  # the one run loop, with hooks
    resume(scenes, "run.h5")                                    # go on from its last finished frame to t_end
"""
from .config import ConfigError, load_config, resolve_batch, resolve_scene, to_yaml  # noqa: F401
from .resume import resume  # noqa: F401
from .simulate import PhaseTimers, RunResult, Simulator, TrajectoryOutput, run, simulate  # noqa: F401

__all__ = ["ConfigError", "load_config", "resolve_batch", "resolve_scene", "to_yaml", "RunResult", "Simulator",
           "simulate", "run", "PhaseTimers", "TrajectoryOutput", "resume"]
