"""The method protocol: what every registered solver declares, and the registry (architecture.md §9.1, §9.2).

A method is one module with one :class:`Method` subclass registered under its name. The method
object answers every question the rest of the code would otherwise branch on by name: how many
phases it needs, which trajectory fields it writes, its explicit time-step limits (physics.md §B),
its initial output fields, its config-time warnings, and ``make_step(setup)``, which fixes the
batch's switches once and returns a pure ``step(state, pairs, dt, switches) -> (state, StepInfo)``, where
``switches`` (:class:`StepSwitches`: the phase timer, settling or not) are the driver's per step.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Callable, ContextManager, Optional

import torch

from ..boundary import Walls
from ..config import METHOD_PHASES, Scene, Solver
from ..fuse import EAGER, Fuser
from ..pressure import SolveInfo
from ..state import Layout, MaterialSwitches, Params

__all__ = ["NO_TIMER", "RUNNING", "Method", "Setup", "StepSwitches", "StepInfo", "TransportInfo", "register",
           "get_method", "method_names", "METHODS", "Step"]


class NullTimer:
    """The default timer of :class:`StepSwitches`: marks phases, measures nothing."""

    def __call__(self, name: str):
        return contextlib.nullcontext()


NO_TIMER = NullTimer()


@dataclass(frozen=True)
class StepSwitches:
    """What the driver decides for each step (the third argument after ``dt`` of a step).

    Attributes:
        timer: ``timer(name)`` is a context manager around each phase of a step (a no-op by default;
            :class:`torchsph.simulate.PhaseTimers` measures them).
        settling: true while the scene settles before t = 0 (``settle:``): no phase transport.
    """

    timer: Callable[[str], ContextManager] = NO_TIMER
    settling: bool = False


#: the switches of an ordinary step: no timer, not settling.
RUNNING = StepSwitches()


@dataclass(frozen=True)
class Setup:
    """Everything fixed for a run that a step is built from (``make_step``'s argument).

    Attributes:
        scenes: the resolved :class:`~torchsph.config.Scene` of each scene.
        layout: :class:`~torchsph.state.Layout`.  params: :class:`~torchsph.state.Params`.
        walls: :class:`~torchsph.boundary.Walls` (static wall particles: volumes, scene ids).
        fuse: :class:`~torchsph.fuse.Fuser` — ``fuse(fn)`` is ``fn`` compiled (``solver.compile``) or
            ``fn`` itself; the step's phases go through it.
        material: the batch's material switches (:class:`~torchsph.state.MaterialSwitches`; the numbers
            per scene are in ``params.material``), from the scenes.
        viscosity_model: the baselines' viscosity law (``viscosity.model``: newtonian or cross; its
            numbers per scene are in ``params.viscosity``), from the scenes.
        diff_mode: a differentiable rollout (:mod:`torchsph.diff`): γ̇ regularised by
            ``rheology.DIFF_SHEAR_EPS``, the ``split_exact`` relaxation without ``eigh``; off for a run.
    """

    scenes: tuple[Scene, ...]
    layout: Layout
    params: Params
    walls: Walls
    fuse: Fuser = EAGER
    diff_mode: bool = False
    material: MaterialSwitches = field(init=False)
    viscosity_model: str = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "scenes", tuple(self.scenes))
        object.__setattr__(self, "material", MaterialSwitches.of(self.scenes[0].material))
        object.__setattr__(self, "viscosity_model", self.scenes[0].viscosity.model)

    @property
    def solver(self) -> Solver:
        """The batch's shared :class:`~torchsph.config.Solver` block."""
        return self.scenes[0].solver


@dataclass
class TransportInfo:
    """Phase-transport figures of one step (0-d tensors, batch-wide): the largest α change made by
    the round-off guard, the fraction of particles the limiter touched (θ_i < 1), min θ."""

    max_guard_correction: torch.Tensor
    frac_limited: torch.Tensor
    theta_min: torch.Tensor


@dataclass
class StepInfo:
    """Per-scene figures of one step, tensors of shape (S,), and the step's output fields.

    Attributes:
        div, inc: the divergence and incompressibility passes (:class:`~torchsph.pressure.SolveInfo`).
        mean_volume_error, max_volume_error: mean (φ − 1)+ and max (φ − 1) at x^n.
        clamps: SPD-safeguard clamps of the conformation tensor (0 for methods without one).
        viscosity_iterations: CG iterations of an implicit viscosity solve (or None).
        conformation_iterations, conformation_residual: BiCGSTAB iterations and final relative residual of
            the semi-implicit conformation–velocity update (``ct_integrator: semi_implicit``; else None).
        max_accel: largest non-pressure acceleration |a| (gravity, viscosity, polymer stress), m/s²,
            for the force criterion of the adaptive step (or None).
        viscosity, drag: (N,) η_s (or μ) and C_d of this step, for the trajectory (or None).
        transport: :class:`TransportInfo` of methods with phase transport (or None).
    """

    div: Optional[SolveInfo]
    inc: SolveInfo
    mean_volume_error: torch.Tensor
    max_volume_error: torch.Tensor
    clamps: torch.Tensor
    viscosity_iterations: Optional[torch.Tensor] = None
    conformation_iterations: Optional[torch.Tensor] = None
    conformation_residual: Optional[torch.Tensor] = None
    max_accel: Optional[torch.Tensor] = None
    viscosity: Optional[torch.Tensor] = None
    drag: Optional[torch.Tensor] = None
    transport: Optional[TransportInfo] = None


#: ``step(state, pairs, dt, switches=RUNNING) -> (state, StepInfo)`` (switches: :class:`StepSwitches`)
Step = Callable


class Method:
    """Base of the registered methods. Subclasses set the class attributes and ``make_step``.

    Attributes:
        name: the config's ``method`` value (a key of :data:`torchsph.config.METHOD_PHASES`, which also says
            how many phases the method needs: :attr:`num_phases`).
        fields: optional per-frame trajectory fields the method writes (``torchsph.schema``).
        cpu_compile_min_particles: the batch size from which the compiled step is the CPU default.
    """

    name: str = ""
    fields: tuple = ()
    #: ``solver.compile: auto`` on CPU compiles batches of at least this many fluid + wall particles (None:
    #: never; the eager step measured faster for every size, docs/performance.md).
    cpu_compile_min_particles: Optional[int] = None

    # ------------------------------------------------------------------ configuration
    @property
    def num_phases(self) -> Optional[int]:
        """Phases the method needs (None: any number), as the config declares it (``METHOD_PHASES``)."""
        return METHOD_PHASES[self.name]

    def config_warnings(self, setup: Setup, alpha: torch.Tensor, scene: torch.Tensor) -> list[str]:
        """One-line warnings about the material at configuration time (none by default)."""
        return []

    # ------------------------------------------------------------------ time step
    def dt_limits(self, setup: Setup, state=None, info=None) -> dict:
        """The method's time-step limits of physics.md §B (seconds, the §B safety factor applied), by name.

        With ``state`` None only the hard, state-independent limits (for the config-time check of a
        fixed dt); otherwise also those that depend on the state and on the last step's ``info``
        (:class:`StepInfo`). Values are floats or 0-d tensors (the driver reads them with one sync).
        The CFL and force limits, which every method has, are the driver's.
        """
        return {}

    def setup_limits(self, setup: Setup, state, info) -> dict:
        """The limits a fixed dt is checked against at set-up (:meth:`dt_limits` at the initial state by default;
        a method may take a stiffer state the run is bound to reach, e.g. ``ours``' elastic limit)."""
        return self.dt_limits(setup, state, info)

    def watched_limits(self, setup: Setup, state, info) -> dict:
        """The state-dependent limits a fixed dt is watched against during a run (0-d tensors by name; none by
        default): the driver warns once when the fixed dt exceeds one of them."""
        return {}

    # ------------------------------------------------------------------ fields and steps
    def initial_fields(self, setup: Setup, state, pairs) -> tuple:
        """(viscosity, drag) per particle before the first step (None where the method has none)."""
        return None, None

    def make_step(self, setup: Setup) -> Step:  # pragma: no cover - every method overrides it
        raise NotImplementedError


METHODS: dict = {}


def register(cls):
    """Class decorator: register a :class:`Method` subclass under its ``name``, which the config must
    declare (:data:`torchsph.config.METHOD_PHASES`: the methods a scene may name and their phases)."""
    if cls.name not in METHOD_PHASES:
        raise ValueError(f"method {cls.name!r} is not declared in torchsph.config.METHOD_PHASES "
                         f"({', '.join(METHOD_PHASES)}): add it there with the number of phases it needs")
    inst = cls()
    METHODS[inst.name] = inst
    return cls


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"method {name!r} is not available; available: {', '.join(sorted(METHODS))}")
    return METHODS[name]


def method_names() -> tuple:
    return tuple(METHODS)
