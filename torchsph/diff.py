"""Differentiable rollouts: gradients of a loss on a trajectory with respect to material parameters.

:class:`Rollout` runs a batch on the pure-PyTorch (eager, reference) path with the material numbers as
leaf tensors, so that ``loss.backward()`` gives dL/dη0, dL/dλ, dL/dC_d0, … (docs/inverse.md)::

    ro = Rollout("scene.yaml", jacobi_iterations=10)
    p = ro.parameters("eta0", "relaxation_time", "C_d0")       # (S,) leaf tensors, requires_grad
    states = ro.run(p, steps=40)                               # the states after each step
    loss = (states[-1].fluid.x[:, 1] ** 2).mean()
    loss.backward()                                            # p["eta0"].grad, ...

What diff mode fixes, and what the gradient is where the forward map is not smooth:

* **time step**: fixed (the scene's ``dt``, or ``dt=``); ``dt: cfl`` is refused (its step choice is a
  host-side min over limits, not a function the loss should differentiate).
* **pressure passes**: exactly ``jacobi_iterations`` Jacobi iterations in each pass (min = max
  iterations, no early stop), so the iteration count never jumps with the parameters. The residual
  clamp r_i = max(φ_i − 1 + dt D_i, 0) (free surfaces: the clamp is active for under-dense particles)
  gets the subgradient of ``clamp_min``: 1 where the residual is ≥ 0, 0 below. The gradient is that of
  the forward map on its current active set; central differences agree with it as long as no particle's
  residual crosses 0 inside the difference step (tests/torchsph/test_diff.py). The no-pressure masks
  (A_i below the floor, too few neighbours) are integer decisions: no gradient through them.
* **neighbours**: rebuilt without gradient (the Verlet list and the packing into (N, K) matrices run on
  detached positions); positions carry gradients through x_ij, r, W and ∇W of the pairs. A pair that
  enters or leaves the support does so with W = ∇W = 0 (the cubic spline is C¹ at r = h), so the
  gradient is continuous there.
* **shear rate**: γ̇ = sqrt(2 D:D + ε_γ²) with ε_γ = ``rheology.DIFF_SHEAR_EPS`` (1e-4 1/s) instead of
  sqrt(2 D:D), whose gradient at rest is infinite (0 · ∞ = NaN); the forward changes by at most
  ε_γ in γ̇.
* **conformation**: ``split_exact`` relaxes with the matrix form of its eigenvalue map
  (:func:`torchsph.viscoelastic._matrix_relaxation`) instead of ``eigh``, whose backward is infinite at
  repeated eigenvalues (C = I). The Euler SPD safeguard (physics.md Step 4.3) rebuilds only flagged
  tensors (none in a stable run); in diff mode its gradient is straight through (the identity:
  :func:`torchsph.viscoelastic.spd_repair_straight_through`), since ``eigh``'s backward is unbounded at
  the nearly repeated eigenvalues of a tensor at the SPD boundary.
* **clamps and limiters**: the transport limiter θ (eq. 13 limiter, a min of ratios clamped to [0, 1]),
  the round-off guard of α, C_d's clamp to [C_d0, 1] (eq. 32), β's max(α0 − α2, 0) (eq. 27) and eq. 31's
  max(α2 − α0, 0) take torch's subgradients: the derivative of the branch that is active (for ``min``,
  ``clamp``: the selected argument; at a tie the boundary value counts as inside).
* **units**: under ``viscosity_units: kinematic`` the viscosities are read as m²/s: the gradient is with
  respect to the numbers as written in the scene (ν), not η = ρν.
* **fused pair op** (``solver.pair_backend``, when that key exists): forced to ``reference`` (no
  backward through the fused op; the reference path is the same sums in autograd-visible torch ops).

A gradient that is not finite raises :class:`NonDifferentiableError` naming the parameter (``nan_guard=
"raise"``, the default) or warns (``"warn"``); a non-finite state raises at the step where it appears.
:meth:`Rollout.run` checkpoints each step (``torch.utils.checkpoint``, non-reentrant): the backward
recomputes one step at a time, so memory grows with the horizon by the states only (docs/inverse.md).
"""
from __future__ import annotations

import dataclasses
import warnings
import weakref
from typing import Callable, Iterable, Optional

import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from .config import Solver, load_config
from .methods.base import RUNNING, Setup
from .neighbors import periodic_wrap
from .pairs import assemble
from .simulate import Simulator
from .sph import dense_pairs
from .state import FluidState, Params, SolverData, State

__all__ = ["Rollout", "PARAMETERS", "NonDifferentiableError", "with_parameters", "forced_overrides"]

#: the parameters a rollout can differentiate: name → the path in :class:`~torchsph.state.Params`.
#: Material numbers (``material:``, (S,)), the phases' densities and viscosities ((S, K)), and the
#: single-phase baselines' viscosity law (``viscosity:``, (S,)).
PARAMETERS = {
    **{n: ("material", n) for n in ("eta0", "eta_max", "relaxation_time", "C_d0", "C_f", "beta0", "alpha0",
                                    "cross_l", "cross_N", "kappa_n", "epsilon")},
    "rho0": ("rho0",),
    "phase_viscosity": ("phase_viscosity",),
    **{f"viscosity.{n}": ("viscosity", n) for n in ("eta", "eta_zero", "eta_inf", "cross_l", "cross_N")},
}
#: short names (the issue's symbols)
ALIASES = {"lambda": "relaxation_time", "lam": "relaxation_time", "eta": "viscosity.eta"}


class NonDifferentiableError(RuntimeError):
    """A gradient (or a state) of a differentiable rollout is not finite."""


def forced_overrides(jacobi_iterations: int, dt=None) -> list[str]:
    """The config overrides of diff mode: eager reference path, dense pairs, a fixed Jacobi count."""
    n = int(jacobi_iterations)
    out = ["solver.compile=off", "neighbors.layout=dense", f"solver.min_iterations={n}",
           f"solver.max_iterations={n}", f"solver.min_iterations_div={n}"]
    if "pair_backend" in {f.name for f in dataclasses.fields(Solver)}:
        out.append("solver.pair_backend=reference")
    if dt is not None:
        out.append(f"dt={float(dt)!r}")
    return out


def _canonical(name: str) -> str:
    name = ALIASES.get(name, name)
    if name not in PARAMETERS:
        raise ValueError(f"unknown parameter {name!r}; differentiable: {', '.join(PARAMETERS)}")
    return name


def with_parameters(params: Params, values: dict) -> Params:
    """``params`` with the tensors of ``values`` (name → tensor of the field's shape) in place."""
    groups: dict = {}
    top = {}
    for name, v in values.items():
        path = PARAMETERS[_canonical(name)]
        old = getattr(params, path[0]) if len(path) == 1 else getattr(getattr(params, path[0]), path[1])
        if tuple(v.shape) != tuple(old.shape):
            raise ValueError(f"parameter {name}: shape {tuple(v.shape)}, expected {tuple(old.shape)}")
        if len(path) == 1:
            top[path[0]] = v
        else:
            groups.setdefault(path[0], {})[path[1]] = v
    for g, ch in groups.items():
        top[g] = dataclasses.replace(getattr(params, g), **ch)
    return dataclasses.replace(params, **top)


class Rollout:
    """A differentiable rollout of a batch (module docstring: what is fixed, what the gradients are).

    Args:
        config: a scene file, a raw scene dict, or resolved scenes (``load_config``; then ``overrides``
            must be empty and the scenes must already carry :func:`forced_overrides`).
        overrides: ``key=value`` strings as in ``torchsph run --set``.
        jacobi_iterations: iterations of every pressure pass (fixed).
        dt: the fixed step (default: the scene's ``dt``).
        dtype, device: of the simulation (float64 for gradient checks).
        checkpoint: recompute each step in the backward instead of keeping its activations.
        nan_guard: ``"raise"`` (default) or ``"warn"`` on a non-finite gradient of a parameter.
        settle: run the scene's ``settle:`` block first (without gradient).

    Attributes:
        sim: the :class:`~torchsph.simulate.Simulator` that built the batch (its state is the start).
        steps_run: forward steps done by :meth:`run` so far (the recomputations of the checkpointed backward
            are :attr:`recomputed`).
    """

    def __init__(self, config, overrides: Optional[Iterable[str]] = None, *, jacobi_iterations: int = 10,
                 dt=None, dtype=torch.float64, device="cpu", checkpoint: bool = True, nan_guard: str = "raise",
                 settle: bool = True, quiet: bool = True):
        if nan_guard not in ("raise", "warn"):
            raise ValueError(f"nan_guard must be 'raise' or 'warn', got {nan_guard!r}")
        if isinstance(config, (list, tuple)):
            if overrides:
                raise ValueError("overrides apply to a scene file or dict, not to resolved scenes")
            scenes = list(config)
        else:
            scenes = load_config(config, list(overrides or []) + forced_overrides(jacobi_iterations, dt))
        if scenes[0].dt == "cfl":
            raise ValueError("a differentiable rollout needs a fixed time step: set dt in the scene or pass dt=")
        self.dt = float(scenes[0].dt)
        self.jacobi_iterations = int(jacobi_iterations)
        with warnings.catch_warnings():
            if quiet:
                warnings.simplefilter("ignore")
            self.sim = Simulator(scenes, device=device, dtype=dtype, settle=settle)
        if self.sim.fuser.enabled or self.sim.pairs.pair_layout != "dense":
            raise ValueError("a differentiable rollout runs eager on dense pairs (solver.compile=off, "
                             "neighbors.layout=dense)")
        self.checkpoint = checkpoint
        self.nan_guard = nan_guard
        self.dtype, self.device = dtype, torch.device(device)
        self.steps_run = 0
        self.body_calls = 0
        self._hooked = weakref.WeakSet()
        self.start = self.sim.state

    # ------------------------------------------------------------------ parameters
    @property
    def num_scenes(self) -> int:
        return self.sim.num_scenes

    def value(self, name: str) -> torch.Tensor:
        """The scene's current value of parameter ``name`` (a detached copy)."""
        path = PARAMETERS[_canonical(name)]
        p = self.sim.params
        v = getattr(p, path[0]) if len(path) == 1 else getattr(getattr(p, path[0]), path[1])
        return v.detach().clone()

    def parameters(self, *names: str) -> dict:
        """Leaf tensors (``requires_grad``) holding the scenes' values of ``names``, keyed by name."""
        return {n: self.value(n).requires_grad_(True) for n in names}

    def _guard(self, values: dict) -> None:
        """Hooks that raise (or warn) when the gradient reaching a parameter is not finite."""
        for name, v in values.items():
            if isinstance(v, torch.Tensor) and v.requires_grad and v not in self._hooked:
                self._hooked.add(v)
                v.register_hook(self._hook(name))

    def _hook(self, name):
        def hook(g):
            if not bool(torch.isfinite(g).all()):
                bad = (~torch.isfinite(g)).nonzero().flatten().tolist()
                msg = (f"torchsph.diff: the gradient of the loss with respect to {name} is not finite "
                       f"(entries {bad}): the loss is not differentiable at these parameters (a particle at "
                       f"a kink of a clamp, an unstable step, or a loss that is itself not smooth there); "
                       f"see docs/inverse.md")
                if self.nan_guard == "raise":
                    raise NonDifferentiableError(msg)
                warnings.warn(msg, stacklevel=2)
            return g
        return hook

    # ------------------------------------------------------------------ stepping
    def step_fn(self, values: dict) -> Callable:
        """A pure ``step(state, pair_index) -> state`` with the parameter tensors of ``values``."""
        sim = self.sim
        params = with_parameters(sim.params, values)
        setup = Setup(scenes=sim.setup.scenes, layout=sim.layout, params=params, walls=sim.walls, diff_mode=True)
        return sim.method.make_step(setup)

    def pair_index(self, state: State):
        """The step's neighbour matrices, built without gradient: (J_ff, pad_ff, J_fb, pad_fb)."""
        with torch.no_grad():
            f = state.fluid
            det = state.replace(fluid=f.replace(x=f.x.detach()))
            pr = self.sim.pairs(det)
            fb = pr.fb
            return (pr.ff.j, ~pr.ff.valid, None if fb is None else fb.j, None if fb is None else ~fb.valid)

    def pairs(self, state: State, index):
        """:class:`~torchsph.pairs.StepPairs` of ``state`` on the matrices ``index``, differentiable in x."""
        geo = self.sim.pairs.geometry
        wrap = periodic_wrap(geo.periodic, geo.lengths)
        x, bx = state.fluid.x, state.boundary.x
        Jf, padf, Jb, padb = index
        ff = dense_pairs(Jf, padf, x, x, geo.h, geo.dim, wrap)
        fb = dense_pairs(Jb, padb, x, bx, geo.h, geo.dim, wrap) if Jb is not None else None
        walls = self.sim.walls
        return assemble(ff, fb, state.fluid.scene, self.sim.layout.counts, walls.volume if Jb is not None else None,
                        geo.V0, geo.W0, geo.A_ref)

    def run(self, values: dict, steps: int, state: Optional[State] = None, every: int = 1,
            observe: Optional[Callable] = None) -> list:
        """``steps`` differentiable steps from ``state`` (default: the start) with the parameters ``values``.

        Returns the states after every ``every``-th step (the last one always), or ``observe(state)`` of
        them when given (e.g. observables, so that only they are kept).
        """
        step = self.step_fn(values)
        self._guard(values)
        state = self.start if state is None else state
        dt = torch.tensor(self.dt, dtype=self.dtype, device=self.device)
        out = []
        for n in range(steps):
            index = self.pair_index(state)
            state = self._one(step, state, index, dt)
            self.steps_run += 1
            if not bool(torch.isfinite(state.fluid.x).all() & torch.isfinite(state.fluid.v_phase).all()):
                raise NonDifferentiableError(f"torchsph.diff: the state is not finite after step {n + 1} "
                                             f"(t = {state.t:.6g} s): an unstable rollout; lower dt")
            if (n + 1) % every == 0 or n + 1 == steps:
                out.append(state if observe is None else observe(state))
        return out

    def _one(self, step, state: State, index, dt) -> State:
        f, s = state.fluid, state.solver
        boundary = state.boundary
        t_new = state.t + self.dt
        rollout = self

        def body(x, v_phase, alpha, C, P, P_div):
            rollout.body_calls += 1
            st = State(fluid=FluidState(x=x, v_phase=v_phase, alpha=alpha, C=C, scene=f.scene), boundary=boundary,
                       solver=SolverData(pressure=P, pressure_div=P_div), t=state.t)
            new, _ = step(st, self.pairs(st, index), dt, RUNNING)
            nf, ns = new.fluid, new.solver
            return nf.x, nf.v_phase, nf.alpha, nf.C, ns.pressure, ns.pressure_div

        args = (f.x, f.v_phase, f.alpha, f.C, s.pressure, s.pressure_div)
        if self.checkpoint and torch.is_grad_enabled():
            outs = _checkpoint(body, *args, use_reentrant=False)
        else:
            outs = body(*args)
        x, v_phase, alpha, C, P, P_div = outs
        new = State(fluid=FluidState(x=x, v_phase=v_phase, alpha=alpha, C=C, scene=f.scene), boundary=boundary,
                    solver=SolverData(pressure=P, pressure_div=P_div), t=t_new)
        if self.sim.walls.moving:
            new = self.sim._advance_time(new, t_new)
        return new

    @property
    def recomputed(self) -> int:
        """Steps recomputed by the checkpointed backward passes so far."""
        return self.body_calls - self.steps_run
