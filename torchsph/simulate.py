"""The driver: a batch's state, its pairs, stepping with failure detection, frames and output.

Physics lives in the registered methods (:mod:`torchsph.methods`), whose pure ``step(state,
pairs, dt)`` this module calls; it owns what happens around them. A scene that fails
(non-finite state, runaway speed, a particle leaving the domain) is frozen at its last good
state and marked with the reason and time while the other scenes of the batch go on — never
dropped silently.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import math
import os
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from ._ext import resolve_pair_backend
from .emitter import Emitters
from .frames import FrameDiagnostics, frame_arrays, frame_particle_types, particle_types
from .methods import NO_TIMER, Setup, StepSwitches, get_method
from .fuse import Fuser, resolve as resolve_compile
from .neighbors import default_backend, radius_pairs, wrap_positions
from .pairs import PairBuilder, StepPairs
from .scene import Batch, build_batch
from .stability import StabilityMonitor
from .state import SolverData, State
from .timestep import SAFETY, cfl_limit, force_limit, iteration_limit

__all__ = ["Simulator", "StepPairs", "simulate", "run", "RunResult", "PhaseTimers", "TrajectoryOutput", "SignalGuard"]


@dataclass
class _Fields:
    viscosity: object = None
    max_accel: object = None


@dataclass
class RunResult:
    """What :func:`simulate` returns."""

    status: list
    num_frames: int
    steps: int
    seconds: float
    frames: list = field(default_factory=list)  # per-frame list of per-scene dicts when kept in memory
    interrupted: str | None = None  # SIGINT / SIGTERM, when a signal ended the run
    error: str | None = None  # what stopped the run early (e.g. a full disk), else None


#: with ``dt: cfl``, a step whose incompressibility pass hits the iteration cap is redone as two halves, at most
#: this many times in a row (dt / 2**MAX_SPLITS; Simulator.step).
MAX_SPLITS = 6
#: with a fixed dt, the steps between two host reads of the state-dependent limits it is watched against
#: (Simulator._watch_fixed_dt)
WATCH_EVERY = 20


def _dt_candidates(method, setup, state, info) -> dict:
    """The inputs of the adaptive dt as float64 0-d tensors: vmax, amax (after a step) and the method's limits."""
    vp = state.fluid.v_phase
    cand = {"vmax": torch.linalg.vector_norm(vp, dim=-1).max() if vp.numel() else vp.new_zeros(())}
    if getattr(info, "max_accel", None) is not None:
        cand["amax"] = info.max_accel.max()
    inc = getattr(info, "inc", None)
    if inc is not None:
        cand["iters"] = inc.iterations.max()
    for k, v in method.dt_limits(setup, state, info).items():
        cand[k] = torch.as_tensor(v, device=vp.device)
    return {k: v.to(torch.float64).reshape(()) for k, v in cand.items()}


def _record_failures(code, value, bound, t, alive, fail_code, fail_value, fail_bound, fail_time):
    """The scenes that breached a criterion now (code > 0 while alive): their code, value, bound and time."""
    newly = (code > 0) & alive
    return (alive & ~newly, torch.where(newly, code, fail_code), torch.where(newly, value, fail_value),
            torch.where(newly, bound, fail_bound), torch.where(newly, t, fail_time))


def _freeze_failed(old, new, code, value, bound, t, alive, fail_code, fail_value, fail_bound, fail_time):
    """Record this step's failures and keep failed scenes at their last state (velocities 0).
    Returns (fluid, alive, fail_code, fail_value, fail_bound, fail_time)."""
    alive, fail_code, fail_value, fail_bound, fail_time = _record_failures(
        code, value, bound, t, alive, fail_code, fail_value, fail_bound, fail_time)
    dead = ~alive.index_select(0, new.scene)
    fluid = new.replace(x=torch.where(dead.unsqueeze(1), old.x, new.x),
                        v_phase=torch.where(dead.view(-1, 1, 1), torch.zeros_like(old.v_phase), new.v_phase),
                        alpha=torch.where(dead.unsqueeze(1), old.alpha, new.alpha),
                        C=torch.where(dead.view(-1, 1, 1), old.C, new.C))
    return fluid, alive, fail_code, fail_value, fail_bound, fail_time


class Simulator:
    """A batch of scenes and the machinery to advance it.

    Args:
        configs: resolved scenes (``config.load_config``), all sharing ``dim``, particle radius,
            method, ``dt``, ``frame_dt`` and ``t_end``.
        device, dtype: where and in which precision to simulate.
        settle: run the scenes' ``settle:`` block now (frames start after it).

    Attributes:
        state: the current :class:`~torchsph.state.State` (replaced by every step).
        setup: the fixed :class:`~torchsph.methods.Setup` (scenes, layout, params, walls).
        method: the registered :class:`~torchsph.methods.Method`.
        timer: ``timer(name)`` around each phase of a step, passed to the step in its
            :class:`~torchsph.methods.StepSwitches` (a no-op; :class:`PhaseTimers` sets itself here).
    """

    def __init__(self, configs: list, device="cpu", dtype=torch.float32, batch: Batch | None = None,
                 settle: bool = True):
        self.device = torch.device(device)
        self.dtype = dtype
        self.timer = NO_TIMER
        c0 = configs[0]
        self.configs = configs
        self.method = get_method(c0.method)
        nb = c0.neighbors
        self.backend = default_backend(self.device) if nb.backend == "auto" else nb.backend
        if batch is None:
            batch = build_batch(configs, device=self.device, dtype=dtype,
                                pair_fn=lambda x, r, grp: radius_pairs(x, r, grp, backend=self.backend))
        self.state: State = batch.state
        self.emitters = Emitters(batch.emitters, batch.state.fluid, batch.layout.s) if batch.emitters else None
        self._assemble(batch.layout, batch.params, batch.walls)
        S = self.num_scenes
        self.alive = torch.ones(S, dtype=torch.bool, device=self.device)
        self.fail_time = torch.full((S,), -1.0, dtype=torch.float64, device=self.device)
        self.fail_code = torch.zeros(S, dtype=torch.long, device=self.device)
        self.fail_value = torch.zeros(S, dtype=torch.float64, device=self.device)
        self.fail_bound = torch.zeros(S, dtype=torch.float64, device=self.device)
        self.max_speed_allowed = float(c0.solver.max_speed)
        self.ended = None  # a status for the scenes still running when a run ended early
        self.settle_steps = 0
        self._freeze = self.fuser(_freeze_failed)
        self._dt_fn = self.fuser(_dt_candidates)
        self._reset_run()
        for msg in self.method.config_warnings(self.setup, self.state.fluid.alpha, self.state.fluid.scene):
            warnings.warn(msg, stacklevel=2)
        self._check_fixed_dt()
        if settle and c0.settle is not None:
            self.settle()
        if self.emitters is not None:  # the layers due at t = 0 are in the first frame
            self.state = self._emit(self.state, settling=False)

    def _assemble(self, layout, params, walls) -> None:
        """Setup, pair builder and step function for the batch's (current) walls."""
        c0 = self.configs[0]
        nb = c0.neighbors
        if not hasattr(self, "fuser"):
            sv = c0.solver
            forced = sv.compile == "on" or (sv.compile == "auto" and os.environ.get("TORCHSPH_COMPILE") == "1")
            # options the fused passes do not implement take the reference path (auto) or are refused (fused)
            unsupported = "material.artificial_stress" if getattr(c0.material, "artificial_stress", False) else None
            self.pair_backend = resolve_pair_backend(sv.pair_backend, self.device, forced, nb.layout, layout.dim,
                                                     unsupported)
            # the fused passes replace the eager path's pair phase; they measured faster than the compiled step too
            on = self.pair_backend != "fused" and resolve_compile(
                sv.compile, self.device, self.method.cpu_compile_min_particles,
                int(sum(layout.fluid_counts)) + int(sum(layout.boundary_counts)))
            self.fuser = Fuser(on, sv.check_every or (4 if self.device.type == "cuda" else 1))
        self.setup = Setup(scenes=tuple(self.configs), layout=layout, params=params, walls=walls, fuse=self.fuser)
        if self.pair_backend == "fused":
            from ._ext.pairs import FusedPairBuilder

            self.pairs = FusedPairBuilder(layout, walls.volume, walls.scene)
        else:
            pair_layout = nb.layout if nb.layout != "auto" else ("dense" if self.fuser.enabled else "edges")
            self.pairs = PairBuilder(layout, walls.volume, walls.scene, self.backend, nb.skin * layout.h, pair_layout,
                                     fuse=self.fuser)
        self._step = self.method.make_step(self.setup)

    def _reset_run(self) -> None:
        """Counters, diagnostics and the stability monitor from the current state (a new t = 0)."""
        self.steps = 0
        self.dt_bounds: dict = {}
        self.fields = None  # (viscosity, drag) of the last step, for methods that write them
        self._last_info = None
        self.dt_bound = None
        self._dt_iter = math.inf  # the pressure-iteration limit of adaptive dt (stable_dt)
        self.rejected_steps = 0  # adaptive steps redone as two halves after a capped pressure pass (step)
        self._last_dt = None
        self.diagnostics = FrameDiagnostics(self.num_scenes, self.device, self.fuser)
        self.monitor = StabilityMonitor(self)

    def settle(self) -> None:
        """The scene's ``settle:`` block: damped steps without phase transport (walls held at their t = 0
        place), then velocities 0, C = I, t = 0, the ``until: settle`` bodies removed. Scenes that go
        unstable while settling stay frozen and keep that status."""
        c0 = self.configs[0]
        st = c0.settle
        dt = st.dt if st.dt is not None else (float(c0.dt) if c0.dt != "cfl" else 1e-3)
        held = self.walls.state_at(0.0)
        held = type(held)(x=held.x, v=torch.zeros_like(held.v))
        self.state = self.state.replace(boundary=held)
        for n in range(st.steps):
            self.step(dt, settling=True)
            f = self.state.fluid
            self.state = self.state.replace(fluid=f.replace(v_phase=f.v_phase * st.damping), t=0.0, boundary=held)
            self.settle_steps = n + 1
            if st.until_speed > 0 and n % 20 == 19 and \
                    float(torch.linalg.vector_norm(self.state.fluid.v_phase, dim=-1).max()) < st.until_speed:
                break
        f = self.state.fluid
        eye = torch.eye(f.C.shape[-1], dtype=f.C.dtype, device=f.C.device).expand_as(f.C).clone()
        fluid = f.replace(v_phase=torch.zeros_like(f.v_phase), C=eye)
        self.drop_gates()
        self.state = State(fluid=fluid, boundary=self.walls.state_at(0.0),
                           solver=SolverData(torch.zeros_like(f.x[:, 0]), torch.zeros_like(f.x[:, 0])), t=0.0)
        self._reset_run()

    def drop_gates(self) -> None:
        """Remove the ``until: settle`` bodies (the end of :meth:`settle`; a resumed run starts without them)."""
        walls = self.walls.without_gates()
        if walls is not self.walls:
            lay = self.layout
            counts = [int((walls.scene == k).sum()) for k in range(lay.num_scenes)]
            self._assemble(dataclasses.replace(lay, boundary_counts=counts), self.params, walls)

    # ---------------------------------------------------------------- views
    @property
    def layout(self):
        return self.setup.layout

    @property
    def params(self):
        return self.setup.params

    @property
    def walls(self):
        return self.setup.walls

    @property
    def num_scenes(self) -> int:
        return self.setup.layout.num_scenes

    @property
    def method_name(self) -> str:
        return self.method.name

    @property
    def batch(self) -> Batch:
        """The batch as :func:`~torchsph.scene.build_batch` describes it, at the current state."""
        s = self.setup
        return Batch(scenes=list(s.scenes), layout=s.layout, params=s.params, walls=s.walls, state=self.state,
                     emitters=list(self.emitters.specs) if self.emitters is not None else [])

    def set_fluid(self, **changes) -> None:
        """Replace fluid fields of the current state (x, v_phase, alpha, C): for scripted set-ups. The
        stability monitor takes the new state as its energy reference (a scripted state is a new start)."""
        self.state = self.state.replace(fluid=self.state.fluid.replace(**changes))
        self.monitor.rebaseline(self.state)

    def geometry(self) -> StepPairs:
        """The pairs at the current positions (what the next step will use)."""
        return self.pairs(self.state)

    # ---------------------------------------------------------------- stepping
    def stable_dt(self) -> float:
        """The fixed ``dt``, or with ``dt: cfl`` the smallest limit of physics.md §B that applies: the CFL on
        phase velocities, the force criterion, and the method's own (viscosity, Oldroyd-B, Euler
        conformation, β, diffusion), within [dt_min, dt_max]; one host sync. The scenes of a batch
        share the step, so the stiffest scene sets it. ``self.dt_bound`` names the limit that bound it."""
        c0 = self.configs[0]
        if c0.dt != "cfl":
            self.dt_bound = "fixed"
            return float(c0.dt)
        cand = self._dt_fn(self.method, self.setup, self.state, self._last_info if self._last_info is not None
                           else self._initial_info())
        names = list(cand)
        vals = torch.stack([cand[k] for k in names]).tolist()  # one sync
        got = dict(zip(names, vals))
        lay = self.layout
        vmax = got.pop("vmax")
        if self.emitters is not None:  # the fluid an emitter is about to place moves at its velocity
            vmax = max(vmax, self.emitters.open_speed(self.state.t))
        limits = {"dt_max": c0.dt_max, "cfl": cfl_limit(vmax, lay.s, c0.cfl_factor)}
        if "amax" in got:
            limits["force"] = SAFETY * force_limit(got.pop("amax"), lay.h)
        iters = got.pop("iters", None)
        if iters is not None and self._last_dt is not None:
            self._dt_iter = iteration_limit(self._dt_iter, self._last_dt, iters, c0.solver.max_iterations)
        if self._dt_iter < c0.dt_max:
            limits["iterations"] = self._dt_iter
        limits.update(got)
        name = min(limits, key=limits.get)
        dt = limits[name]
        if dt < c0.dt_min:
            name, dt = "dt_min", c0.dt_min
        self.dt_bound = name
        self._last_dt = float(dt)
        return float(dt)

    def _initial_info(self):
        """The output fields before the first step, as a StepInfo-like object for ``dt_limits``."""
        if self.fields is None and self.method.fields:
            self.fields = self.method.initial_fields(self.setup, self.state, self.pairs(self.state))
        vis = self.fields[0] if self.fields is not None else None
        return _Fields(viscosity=vis, max_accel=None)

    def _check_fixed_dt(self) -> None:
        """A fixed dt above one of the method's limits (physics.md §B) at t = 0: a one-line warning
        (:meth:`~torchsph.methods.Method.setup_limits`; during the run :meth:`_watch_fixed_dt`)."""
        c0 = self.configs[0]
        self._watch = None
        if c0.dt == "cfl":
            return
        for name, limit in self.method.setup_limits(self.setup, self.state, self._initial_info()).items():
            limit = float(limit)
            if c0.dt > limit:
                warnings.warn(f"dt = {c0.dt:g} s exceeds the {name} limit {limit:.3g} s of physics.md §B (safety "
                              f"factor {SAFETY} included): expect an unstable run, or use dt: cfl", stacklevel=3)
        self._watch = {"min": {}, "warned": set(), "steps": 0}

    def _watch_fixed_dt(self, info, final: bool = False) -> None:
        """A fixed dt against the method's state-dependent limits during the run (physics.md §B.3b: the elastic
        limit of the current C): the smallest limit since the last look stays on the device, and every
        WATCH_EVERY steps (and at the end) one host read; a one-line warning the first time the fixed dt
        exceeds a limit, once per limit and run."""
        w = self._watch
        if w is None:
            return
        if info is not None:
            for name, lim in self.method.watched_limits(self.setup, self.state, info).items():
                if name not in w["warned"]:
                    prev = w["min"].get(name)
                    lim = torch.as_tensor(lim, dtype=torch.float64)
                    w["min"][name] = lim if prev is None else torch.minimum(prev, lim)
            w["steps"] += 1
        if not w["min"] or not (final or w["steps"] % WATCH_EVERY == 0):
            return
        dt = float(self.configs[0].dt)
        for name, lim in list(w["min"].items()):
            limit = float(lim)
            if dt > limit:
                w["warned"].add(name)
                del w["min"][name]
                warnings.warn(f"dt = {dt:g} s exceeds the {name} limit {limit:.3g} s of the state reached by "
                              f"t={self.state.t:.4g} s (physics.md §B.3b; safety factor {SAFETY} included): expect "
                              f"an unstable run, or use dt: cfl", stacklevel=3)

    def step(self, dt: float, _split: int = 0, _pairs=None, *, settling: bool = False):
        """Advance every live scene by dt; failed scenes stay frozen. ``settling``: a step of :meth:`settle`
        (no phase transport); :attr:`timer` times its phases.

        With ``dt: cfl``, a step whose incompressibility pass hit ``solver.max_iterations`` in a live scene
        is rejected and done as two steps of dt/2 (at most MAX_SPLITS halvings, never below dt_min): a
        capped pass leaves a compression that later cold-started passes must remove again (the r = 2.5 mm
        dam break from rest, docs/physics_decisions.md). The check reads the pass's per-scene flag, one host
        sync next to the convergence checks of the pass itself.
        """
        old = self.state
        timer = self.timer
        with timer("step"):
            with timer("neighbours"):
                pairs = self.pairs(old) if _pairs is None else _pairs
            new, info = self._step(old, pairs, torch.tensor(dt, dtype=self.dtype, device=self.device),
                                   StepSwitches(timer=timer, settling=settling))
        c0 = self.configs[0]
        if (c0.dt == "cfl" and _split < MAX_SPLITS and 0.5 * dt >= c0.dt_min
                and bool((info.inc.capped & self.alive).any())):
            self.rejected_steps += 1
            self._dt_iter = min(self._dt_iter, 0.5 * dt)
            self.step(0.5 * dt, _split + 1, _pairs=pairs, settling=settling)  # the same state: its pairs stand
            return self.step(0.5 * dt, _split + 1, settling=settling)
        new = self._advance_time(new, old.t + dt)
        self.state = self._check(old, new, info, dt)
        if self.emitters is not None:
            self.state = self._emit(self.state, settling)
        self.dt_bounds[self.dt_bound] = self.dt_bounds.get(self.dt_bound, 0) + 1
        self.steps += 1
        self._last_info = info
        if info.viscosity is not None:
            self.fields = (info.viscosity, info.drag)
        self.diagnostics.add(info, dt, self.dt_bound)
        if not settling:
            self._watch_fixed_dt(info)
        return info

    def _advance_time(self, new: State, t: float) -> State:
        """The new state at time t, with the walls prescribed there (moving walls; wrapped on periodic axes)."""
        boundary = new.boundary
        if self.walls.moving:
            boundary = self.walls.state_at(t)
            lay = self.layout
            if any(lay.periodic):
                boundary.x = wrap_positions(boundary.x, lay.periodic, lay.box_min, lay.box_max)
        return new.replace(boundary=boundary, t=t)

    def _check(self, old: State, new: State, info, dt: float) -> State:
        """The stability criteria of physics.md §B per scene (:mod:`torchsph.stability`), no host sync.
        Returns ``new`` with the scenes that breached one (now or before) frozen at ``old``."""
        code, value, bound = self.monitor.check(old, new, info, dt)
        if self.pair_backend == "fused" and not bool((code > 0).any() | ~self.alive.all()):
            return new  # nothing to freeze (a host check is free on the CPU path): _freeze_failed would change nothing
        t = torch.tensor(new.t, dtype=torch.float64, device=self.device)
        fluid, self.alive, self.fail_code, self.fail_value, self.fail_bound, self.fail_time = self._freeze(
            old.fluid, new.fluid, code, value, bound, t, self.alive, self.fail_code, self.fail_value, self.fail_bound,
            self.fail_time)
        return new.replace(fluid=fluid)

    def _emit(self, state: State, settling: bool) -> State:
        """After a step: the emitters' inactive slots parked again, the fluid in their nozzles set moving at their
        velocities, then the layers due now placed (:mod:`torchsph.emitter`; not while settling), the energy of
        both booked as the emitters' work."""
        fluid, solver = self.emitters.park(state.fluid, state.solver)
        if not settling:
            held_fluid, held = self.emitters.nozzle(fluid, state.t, self.alive)
            if held is not None:
                self.monitor.add_work(fluid, held_fluid)
                fluid = held_fluid
            fluid, newly = self.emitters.emit(fluid, state.t, self.alive)
            if newly is not None:
                self.monitor.add_inflow(newly, fluid)
        return state.replace(fluid=fluid, solver=solver)

    def _fail(self, code, value, bound, t: float) -> None:
        t = torch.tensor(t, dtype=torch.float64, device=self.device)
        self.alive, self.fail_code, self.fail_value, self.fail_bound, self.fail_time = _record_failures(
            code, value, bound, t, self.alive, self.fail_code, self.fail_value, self.fail_bound, self.fail_time)

    def end_live(self, status: str) -> None:
        """The scenes still running end here with ``status`` (interrupted, or an error)."""
        self.ended = status

    def finish(self) -> None:
        """The end of a run: the run averages (mean volume error, capped share) are judged."""
        self._watch_fixed_dt(None, final=True)
        code, value, bound = self.monitor.final()
        self._fail(code, value, bound, self.state.t)

    def verdict(self) -> list[dict]:
        """Per scene: status and the stability figures (:meth:`torchsph.stability.StabilityMonitor.figures`),
        plus the time-step limit that bound most steps."""
        fig = self.monitor.figures()
        common = max(self.dt_bounds, key=self.dt_bounds.get) if self.dt_bounds else "fixed"
        return [dict(f, status=st, dt_limit=common) for f, st in zip(fig, self.status())]

    # ---------------------------------------------------------------- frames
    def frame_diagnostics(self) -> list[dict]:
        """Per-scene diagnostics of the frame just finished (:mod:`torchsph.frames`); starts the next frame."""
        return self.diagnostics.collect(self)

    def frame_arrays(self) -> list[dict]:
        """Per-scene numpy arrays of the current state, fluid particles first then boundary."""
        if self.fields is None and any(k in self.method.fields for k in ("viscosity", "drag")):
            self.fields = self.method.initial_fields(self.setup, self.state, self.pairs(self.state))
        out = frame_arrays(self.state, self.layout, self.method.fields, self.fields)
        if self.emitters is not None:  # the rows of inactive slots are padding in this frame
            for d, pt in zip(out, frame_particle_types(self.particle_types(), self.state.fluid.active, self.layout)):
                d["frame_particle_type"] = pt
        return out

    def particle_types(self) -> list[np.ndarray]:
        """Per scene (N,) particle types (0 fluid, 1 static wall, 2 moving wall; an emitter's slots 0)."""
        return particle_types(self.layout, self.walls)

    def status(self) -> list[str]:
        """Per scene ``ok`` or ``unstable: <criterion> (<value> vs <bound>) at t=… s``."""
        from .stability import describe

        codes = self.fail_code.cpu().tolist()
        vals, bnds, times = (t.cpu().tolist() for t in (self.fail_value, self.fail_bound, self.fail_time))
        live = self.ended or "ok"
        return [live if c == 0 else f"unstable: {describe(c, v, b)} at t={t:.6g} s"
                for c, v, b, t in zip(codes, vals, bnds, times)]


# ----------------------------------------------------------------------------- the run loop
class PhaseTimers:
    """Per-phase wall-clock time of the steps (a hook: ``run(..., hooks=[timers])``).

    The methods mark their phases (``neighbours``, ``precompute``, ``divergence``, ``viscosity``,
    ``viscoelastic``, ``incompressibility``, ``transport``; ``step`` is the whole step) with the
    ``timer(name)`` of the step's switches; attaching this object as the simulator's :attr:`Simulator.timer`
    measures them, synchronising the device
    around each phase. The first ``warmup`` steps are not timed.
    """

    def __init__(self, device="cpu", warmup: int = 0):
        self.device = torch.device(device)
        self.seconds: dict = {}
        self.warmup = warmup
        self.steps = 0  # steps seen; the first ``warmup`` of them are not timed
        self._on = warmup == 0

    @contextlib.contextmanager
    def __call__(self, name: str):
        if not self._on:
            yield
            return
        _sync(self.device)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            _sync(self.device)
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    def on_start(self, sim) -> None:
        sim.timer = self

    def on_step(self, sim, info) -> None:
        self.steps += 1
        self._on = self.steps >= self.warmup

    @property
    def timed_steps(self) -> int:
        return max(self.steps - self.warmup, 0)

    def on_end(self, sim) -> None:
        sim.timer = NO_TIMER

    def per_step(self) -> dict:
        """Seconds per timed step of each phase (``step``: the whole step)."""
        return {k: v / max(self.timed_steps, 1) for k, v in self.seconds.items()}


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class SignalGuard:
    """SIGINT and SIGTERM end a run at the next step boundary instead of killing it (main thread only):
    the scenes still running get the status ``interrupted at t=… (k of n frames)``; a second signal
    acts at once (the previous handlers are back)."""

    _active: "SignalGuard | None" = None

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.received = None
        self._old = {}
        self._outer = None

    def __enter__(self):
        if self.enabled:
            self._outer = SignalGuard._active
            SignalGuard._active = self
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.received = signal.Signals(signum).name
        self._restore()
        if self._outer is not None:  # an enclosing guard (datagen's) learns of it too
            self._outer.received = self.received

    def _restore(self):
        for sig, h in self._old.items():
            signal.signal(sig, h)
        self._old = {}

    def __exit__(self, *exc):
        self._restore()
        if self.enabled and SignalGuard._active is self:
            SignalGuard._active = self._outer
        return False


def run(sim: "Simulator", t_end: float | None = None, frame_dt: float | None = None, *, on_frame=None,
        hooks=(), progress: bool = False, handle_signals: bool = True, first_frame: int = 0) -> RunResult:
    """Advance ``sim`` to ``t_end``, calling ``on_frame(k, sim)`` at every frame (k = 0 at the start).

    The one driver loop of ``torchsph run``, datagen and the benchmarks. Steps of ``sim.stable_dt()``
    land exactly on the frame times ``k · frame_dt``; the loop ends early when no scene is alive or a
    hook's ``stop(sim)`` says so. ``hooks`` are objects with any of ``on_start(sim)``,
    ``on_step(sim, info)``, ``on_frame(sim, k)``, ``stop(sim) -> bool`` and ``on_end(sim)``:
    per-phase timers (:class:`PhaseTimers`), stability monitors, writers.

    How a run ends is in the result and the scenes' status: completed (the run averages of the
    stability criteria are judged, :meth:`Simulator.finish`); ``interrupted`` by SIGINT/SIGTERM
    (``handle_signals``) at a step boundary; or stopped by an ``error`` of a hook (a full disk while
    writing a frame): every frame written before stays readable.

    Args:
        t_end, frame_dt: default to the scenes' own.
        progress: a progress bar (frames, simulated time, particle-steps/s).
        first_frame: the first frame to produce (a resumed run, :mod:`torchsph.restart`: ``sim`` is at the time
            of frame ``first_frame − 1``, which is not produced again).
    """
    from .schema import n_frames as _n_frames

    c0 = sim.configs[0]
    frame_dt = c0.frame_dt if frame_dt is None else frame_dt
    loop = _RunLoop(sim, _n_frames(c0.t_end if t_end is None else t_end, frame_dt), frame_dt, on_frame, hooks,
                    progress, first_frame)
    interrupted = error = None
    try:
        with SignalGuard(handle_signals) as signals:
            try:
                loop.frames(signals)
            except OSError as exc:  # a write error (disk full): stop cleanly, keep what was written
                error = f"error: {_os_error_text(exc)} {loop.where()}"
                sim.end_live(error)
            if signals.received:
                interrupted = signals.received
                sim.end_live(f"interrupted by {signals.received} {loop.where()}")
            elif error is None and loop.frames_done == loop.n_frames:
                sim.finish()
    finally:
        loop.close()
    return RunResult(status=sim.status(), num_frames=loop.frames_done, steps=sim.steps,
                     seconds=time.perf_counter() - loop.t0, interrupted=interrupted, error=error)


class _RunLoop:
    """The frames and steps of one :func:`run`: the hooks by kind, the frames written so far, the progress bar."""

    def __init__(self, sim, n_frames: int, frame_dt: float, on_frame, hooks, progress: bool, first_frame: int = 0):
        self.sim, self.n_frames, self.frame_dt, self.on_frame = sim, n_frames, frame_dt, on_frame
        self.first = first_frame
        self.calls = {name: [getattr(h, name) for h in hooks if hasattr(h, name)]
                      for name in ("on_start", "on_step", "on_frame", "stop", "on_end")}
        self.t0 = time.perf_counter()
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=n_frames - max(first_frame, 1), unit="frame",
                            desc=f"{sim.configs[0].method} x{sim.num_scenes}", dynamic_ncols=True)
        self.frames_done = first_frame

    def frames(self, signals) -> None:
        """The start hooks and frame 0, then steps and frames to the last one; ends early at a signal, a hook's
        stop, or when no scene is alive."""
        for fn in self.calls["on_start"]:
            fn(self.sim)
        if self.first == 0:
            self.frame(0)
        for k in range(max(self.first, 1), self.n_frames):
            stopped = self.advance_to(k * self.frame_dt, signals)
            if signals.received:
                break
            self.frame(k)
            self.show_progress()
            if stopped or not bool(self.sim.alive.any()):
                break

    def advance_to(self, t_target: float, signals) -> bool:
        """Steps landing on ``t_target``; true when a signal or a hook's ``stop`` ended them early."""
        sim = self.sim
        while sim.state.t < t_target - 1e-9 * self.frame_dt:
            info = sim.step(_landing_step(sim.stable_dt(), t_target - sim.state.t))
            for fn in self.calls["on_step"]:
                fn(sim, info)
            if signals.received or any(fn(sim) for fn in self.calls["stop"]):
                return True
        return False

    def frame(self, k: int) -> None:
        if self.on_frame is not None:
            self.on_frame(k, self.sim)
        for fn in self.calls["on_frame"]:
            fn(self.sim, k)
        self.frames_done = k + 1

    def show_progress(self) -> None:
        if self.bar is not None:
            el = time.perf_counter() - self.t0
            npart = sum(self.sim.layout.fluid_counts)
            self.bar.set_postfix_str(f"t={self.sim.state.t:.3f}s {npart * self.sim.steps / max(el, 1e-9) / 1e3:.0f}k "
                                     f"particle-steps/s")
            self.bar.update(1)

    def where(self) -> str:
        return f"at t={self.sim.state.t:.6g} s ({self.frames_done} of {self.n_frames} frames)"

    def close(self) -> None:
        """The end hooks (also after an error), and the progress bar."""
        try:
            for fn in self.calls["on_end"]:
                fn(self.sim)
        finally:
            if self.bar is not None:
                self.bar.close()


def _os_error_text(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC or "No space" in str(exc) or "ENOSPC" in str(exc):
        return "no space left on device while writing a frame"
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def _landing_step(dt: float, remaining: float) -> float:
    """The next step towards a frame time ``remaining`` seconds away: the remaining time split into
    equal steps no longer than ``dt``. Never a sliver: the incompressibility pass removes the
    position-level volume error in one step, so a tiny step turns a small residual (φ − 1) into a
    velocity of order (φ − 1) h/dt (measured: an 8 µs step to a frame time launched a 2D dam break's
    corner particles at 34 m/s)."""
    if remaining <= dt:
        return remaining
    return remaining / math.ceil(remaining / dt * (1 - 1e-12))


class TrajectoryOutput:
    """A hook that writes every frame of a run to a trajectory file (:mod:`torchsph.io`) and the scenes'
    final status at the end.

    Args:
        path: output ``.h5``.  sim: the simulator.  config_yaml: the resolved configuration.
        names: group names per scene (default: the scenes' names).  extra_attrs: per-scene attributes
            beyond :func:`torchsph.schema.scene_attributes` (e.g. datagen's sweep labels).
        final_attrs: ``final_attrs(sim) -> [dict per scene]``, attributes written when the run ends.
        restart: write the restart data of every frame (:mod:`torchsph.restart`; ``torchsph run`` does).
        resume: go on writing ``path`` after its first ``resume`` frames (a resumed run) instead of creating it.
    """

    def __init__(self, path, sim: "Simulator", config_yaml: str | None = None, names=None, extra_attrs=None,
                 final_attrs=None, restart: bool = False, resume: int | None = None):
        from .config import to_yaml
        from .io import SceneInfo, TrajectoryWriter
        from .io.layout import frame_dataset
        from .schema import discretisation_attrs, scene_attributes

        self.final_attrs, self.restart = final_attrs, restart
        if resume is not None:
            self.writer = TrajectoryWriter.append(path, resume, root_attrs={"config": config_yaml or to_yaml(sim.configs)})
            return
        c0 = sim.configs[0]
        names = names or [c.name if c.name else f"{n:05d}" for n, c in enumerate(sim.configs)]
        infos = [SceneInfo(name=name, particle_type=pt, num_phases=sim.layout.num_phases,
                           attrs={**scene_attributes(c), **((extra_attrs or [{}] * len(names))[n])},
                           params_json=False)
                 for n, (name, c, pt) in enumerate(zip(names, sim.configs, sim.particle_types()))]
        optional = {name: frame_dataset(name) for name in sim.method.fields}
        if sim.emitters is not None:
            optional["frame_particle_type"] = frame_dataset("frame_particle_type")
        self.writer = TrajectoryWriter(path, dim=c0.dim, dt=c0.dt if c0.dt != "cfl" else -1.0, frame_dt=c0.frame_dt,
                                       method=c0.method, config_yaml=config_yaml or to_yaml(sim.configs),
                                       seed=c0.seed, scenes=infos, optional_fields=optional,
                                       root_attrs={**discretisation_attrs(sim.layout),
                                                   "settled_steps": int(sim.settle_steps)})

    def on_frame(self, sim, k) -> None:
        arrays, diagnostics = sim.frame_arrays(), sim.frame_diagnostics()
        if self.restart:
            from .restart import snapshot

            self.writer.write_frame(arrays, diagnostics, restart=snapshot(sim, k))
        else:
            self.writer.write_frame(arrays, diagnostics)

    def on_end(self, sim) -> None:
        try:
            for n, st in enumerate(sim.status()):
                self.writer.set_status(n, st)
            if self.final_attrs is not None:
                for n, a in enumerate(self.final_attrs(sim)):
                    self.writer.set_final_attrs(n, a)
        finally:
            self.writer.close()


def simulate(configs: list, *, device="cpu", dtype=torch.float32, out=None, progress=False,
             keep_frames=False, t_end=None, config_yaml: str | None = None, hooks=()) -> RunResult:
    """Run a batch of resolved scenes to ``t_end``, writing frames to ``out`` (HDF5) if given.

    Frames are written every ``frame_dt`` (the first at t = 0). Steps land exactly on frame
    times. Returns a :class:`RunResult` (with ``frames`` when ``keep_frames``).
    """
    sim = Simulator(configs, device=device, dtype=dtype)
    hooks = list(hooks)
    frames = []
    if out is not None:
        hooks.append(TrajectoryOutput(out, sim, config_yaml, restart=True))
    def keep(k, sim_):
        frames.append((sim_.frame_arrays(), sim_.frame_diagnostics()))

    res = run(sim, t_end=t_end, on_frame=keep if keep_frames else None, hooks=hooks, progress=progress)
    res.frames = frames
    return res
