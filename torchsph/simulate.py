"""The driver: a batch's state, its pairs, stepping with failure detection, frames and output.

Physics lives in the registered methods (:mod:`torchsph.methods`), whose pure ``step(state,
pairs, dt)`` this module calls; it owns what happens around them. A scene that fails
(non-finite state, runaway speed, a particle leaving the domain) is frozen at its last good
state and marked with the reason and time while the other scenes of the batch go on — never
dropped silently.
"""
from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from .frames import FrameDiagnostics, frame_arrays, particle_types
from .methods import NO_TIMER, Setup, get_method
from .neighbors import default_backend, radius_pairs
from .pairs import PairBuilder, StepPairs
from .scene import Batch, build_batch
from .state import State

__all__ = ["Simulator", "StepPairs", "simulate", "run", "RunResult", "PhaseTimers", "TrajectoryOutput"]


@dataclass
class RunResult:
    """What :func:`simulate` returns."""

    status: list
    num_frames: int
    steps: int
    seconds: float
    frames: list = field(default_factory=list)  # per-frame list of per-scene dicts when kept in memory


class Simulator:
    """A batch of scenes and the machinery to advance it.

    Args:
        configs: resolved scenes (``config.load_config``), all sharing ``dim``, particle radius,
            method, ``dt``, ``frame_dt`` and ``t_end``.
        device, dtype: where and in which precision to simulate.

    Attributes:
        state: the current :class:`~torchsph.state.State` (replaced by every step).
        setup: the fixed :class:`~torchsph.methods.Setup` (scenes, layout, params, walls).
        method: the registered :class:`~torchsph.methods.Method`.
    """

    def __init__(self, configs: list, device="cpu", dtype=torch.float32, batch: Batch | None = None):
        self.device = torch.device(device)
        self.dtype = dtype
        c0 = configs[0]
        self.configs = configs
        self.method = get_method(c0.method)
        nb = c0.neighbors
        self.backend = default_backend(self.device) if nb.backend == "auto" else nb.backend
        if batch is None:
            batch = build_batch(configs, device=self.device, dtype=dtype,
                                pair_fn=lambda x, r, grp: radius_pairs(x, r, grp, backend=self.backend))
        self.setup = Setup(scenes=configs, layout=batch.layout, params=batch.params, walls=batch.walls)
        self.state: State = batch.state
        self.pairs = PairBuilder(batch.layout, batch.walls.volume, batch.walls.scene, self.backend,
                                 nb.skin * batch.layout.h)
        self._step = self.method.make_step(self.setup)
        S = self.num_scenes
        self.alive = torch.ones(S, dtype=torch.bool, device=self.device)
        self.fail_time = torch.full((S,), -1.0, dtype=torch.float64, device=self.device)
        self.fail_code = torch.zeros(S, dtype=torch.long, device=self.device)
        self.max_speed_allowed = float(c0.solver.max_speed)
        self.steps = 0
        self.fields = None  # (viscosity, drag) of the last step, for methods that write them
        self._static_dt = self.method.dt_limits(self.setup)
        self.diagnostics = FrameDiagnostics(S, self.device)
        for msg in self.method.config_warnings(self.setup, self.state.fluid.alpha, self.state.fluid.scene):
            warnings.warn(msg, stacklevel=2)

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
        return Batch(scenes=s.scenes, layout=s.layout, params=s.params, walls=s.walls, state=self.state)

    def set_fluid(self, **changes) -> None:
        """Replace fluid fields of the current state (x, v_phase, alpha, C): for scripted set-ups."""
        self.state = self.state.replace(fluid=self.state.fluid.replace(**changes))

    def geometry(self) -> StepPairs:
        """The pairs at the current positions (what the next step will use)."""
        return self.pairs(self.state)

    # ---------------------------------------------------------------- stepping
    def stable_dt(self) -> float:
        """The fixed dt, or with ``dt: cfl`` the CFL step capped by the method's explicit limits."""
        c0 = self.configs[0]
        if c0.dt != "cfl":
            return float(c0.dt)
        vp = self.state.fluid.v_phase
        vmax = float(torch.linalg.vector_norm(vp, dim=-1).max()) if vp.numel() else 0.0
        dt = c0.dt_max
        if vmax > 0:
            dt = min(dt, c0.cfl_factor * self.layout.s / vmax)
        for limit in self._static_dt.values():
            dt = min(dt, limit)
        return max(dt, c0.dt_min)

    def step(self, dt: float):
        """Advance every live scene by dt; failed scenes stay frozen."""
        old = self.state
        timer = self.setup.timer
        with timer("step"):
            with timer("neighbours"):
                pairs = self.pairs(old)
            new, info = self._step(old, pairs, dt)
        self.state = self._check(old, new)
        self.steps += 1
        if info.viscosity is not None:
            self.fields = (info.viscosity, info.drag)
        self.diagnostics.add(info)
        return info

    def _check(self, old: State, new: State) -> State:
        """Per-scene failure flags, no host sync: 1 non-finite, 2 runaway speed, 3 left the domain.
        Returns ``new`` with the scenes that failed (now or before) frozen at ``old``."""
        f = new.fluid
        S = self.num_scenes
        sc = f.scene
        p = self.params
        finite = torch.isfinite(f.x).all(1) & torch.isfinite(f.v_phase).flatten(1).all(1) & \
            torch.isfinite(f.alpha).all(1) & torch.isfinite(f.C).flatten(1).all(1)
        speed = torch.linalg.vector_norm(f.v_phase, dim=-1).amax(1)
        outside = ((f.x < p.domain_min[sc]) | (f.x > p.domain_max[sc])).any(1)
        code = torch.where(~finite, 1, torch.where(speed > self.max_speed_allowed, 2, torch.where(outside, 3, 0)))
        worst = torch.zeros(S, dtype=torch.long, device=self.device).scatter_reduce(0, sc, code, reduce="amax")
        newly = (worst > 0) & self.alive
        self.fail_code = torch.where(newly, worst, self.fail_code)
        self.fail_time = torch.where(newly, torch.full_like(self.fail_time, new.t), self.fail_time)
        self.alive = self.alive & ~newly
        dead = ~self.alive[sc]
        o = old.fluid
        fluid = f.replace(x=torch.where(dead.unsqueeze(1), o.x, f.x),
                          v_phase=torch.where(dead.view(-1, 1, 1), torch.zeros_like(o.v_phase), f.v_phase),
                          alpha=torch.where(dead.unsqueeze(1), o.alpha, f.alpha),
                          C=torch.where(dead.view(-1, 1, 1), o.C, f.C))
        return new.replace(fluid=fluid)

    # ---------------------------------------------------------------- frames
    def frame_diagnostics(self) -> list[dict]:
        """Per-scene diagnostics of the frame just finished (:mod:`torchsph.frames`); starts the next frame."""
        return self.diagnostics.collect(self)

    def frame_arrays(self) -> list[dict]:
        """Per-scene numpy arrays of the current state, fluid particles first then boundary."""
        if self.fields is None and any(k in self.method.fields for k in ("viscosity", "drag")):
            self.fields = self.method.initial_fields(self.setup, self.state, self.pairs(self.state))
        return frame_arrays(self.state, self.layout, self.method.fields, self.fields)

    def particle_types(self) -> list[np.ndarray]:
        return particle_types(self.layout, self.walls)

    def status(self) -> list[str]:
        codes = self.fail_code.cpu().tolist()
        times = self.fail_time.cpu().tolist()
        reasons = {1: "non-finite state", 2: f"speed above solver.max_speed = {self.max_speed_allowed} m/s",
                   3: "a particle left the domain"}
        return ["ok" if c == 0 else f"unstable: {reasons[c]} at t={t:.6g} s" for c, t in zip(codes, times)]


# ----------------------------------------------------------------------------- the run loop
class PhaseTimers:
    """Per-phase wall-clock time of the steps (a hook: ``run(..., hooks=[timers])``).

    The methods mark their phases (``neighbours``, ``precompute``, ``divergence``, ``viscosity``,
    ``viscoelastic``, ``incompressibility``, ``transport``; ``step`` is the whole step) with
    ``setup.timer(name)``; attaching this object as the timer measures them, synchronising the device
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
        sim.setup.timer = self

    def on_step(self, sim, info) -> None:
        self.steps += 1
        self._on = self.steps >= self.warmup

    @property
    def timed_steps(self) -> int:
        return max(self.steps - self.warmup, 0)

    def on_end(self, sim) -> None:
        sim.setup.timer = NO_TIMER

    def per_step(self) -> dict:
        """Seconds per timed step of each phase (``step``: the whole step)."""
        return {k: v / max(self.timed_steps, 1) for k, v in self.seconds.items()}


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run(sim: "Simulator", t_end: float | None = None, frame_dt: float | None = None, *, on_frame=None,
        hooks=(), progress: bool = False) -> RunResult:
    """Advance ``sim`` to ``t_end``, calling ``on_frame(k, sim)`` at every frame (k = 0 at the start).

    The one driver loop of ``torchsph run``, datagen and the benchmarks. Steps of ``sim.stable_dt()``
    land exactly on the frame times ``k · frame_dt``; the loop ends early when no scene is alive or a
    hook's ``stop(sim)`` says so. ``hooks`` are objects with any of ``on_start(sim)``,
    ``on_step(sim, info)``, ``on_frame(sim, k)``, ``stop(sim) -> bool`` and ``on_end(sim)``:
    per-phase timers (:class:`PhaseTimers`), stability monitors, writers.

    Args:
        t_end, frame_dt: default to the scenes' own.
        progress: a progress bar (frames, simulated time, particle-steps/s).
    """
    from .schema import n_frames as _n_frames

    c0 = sim.configs[0]
    t_end = c0.t_end if t_end is None else t_end
    frame_dt = c0.frame_dt if frame_dt is None else frame_dt
    n_frames = _n_frames(t_end, frame_dt)
    calls = {name: [getattr(h, name) for h in hooks if hasattr(h, name)]
             for name in ("on_start", "on_step", "on_frame", "stop", "on_end")}
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames - 1, unit="frame", desc=f"{c0.method} x{sim.num_scenes}", dynamic_ncols=True)
    frames_done = 0

    def frame(k):
        nonlocal frames_done
        if on_frame is not None:
            on_frame(k, sim)
        for fn in calls["on_frame"]:
            fn(sim, k)
        frames_done = k + 1

    try:
        for fn in calls["on_start"]:
            fn(sim)
        frame(0)
        stopped = False
        for k in range(1, n_frames):
            t_target = k * frame_dt
            while sim.state.t < t_target - 1e-9 * frame_dt:
                info = sim.step(min(sim.stable_dt(), t_target - sim.state.t))
                for fn in calls["on_step"]:
                    fn(sim, info)
                if any(fn(sim) for fn in calls["stop"]):
                    stopped = True
                    break
            frame(k)
            if bar is not None:
                el = time.perf_counter() - t0
                npart = sum(sim.layout.fluid_counts)
                bar.set_postfix_str(f"t={sim.state.t:.3f}s {npart * sim.steps / max(el, 1e-9) / 1e3:.0f}k "
                                    f"particle-steps/s")
                bar.update(1)
            if stopped or not bool(sim.alive.any()):
                break
    finally:
        for fn in calls["on_end"]:
            fn(sim)
        if bar is not None:
            bar.close()
    return RunResult(status=sim.status(), num_frames=frames_done, steps=sim.steps,
                     seconds=time.perf_counter() - t0)


class TrajectoryOutput:
    """A hook that writes every frame of a run to a trajectory file (:mod:`torchsph.io`) and the scenes'
    final status at the end.

    Args:
        path: output ``.h5``.  sim: the simulator.  config_yaml: the resolved configuration.
        names: group names per scene (default: the scenes' names).  extra_attrs: per-scene attributes
            beyond :func:`torchsph.schema.scene_attributes` (e.g. datagen's sweep labels).
        final_attrs: ``final_attrs(sim) -> [dict per scene]``, attributes written when the run ends.
    """

    def __init__(self, path, sim: "Simulator", config_yaml: str | None = None, names=None, extra_attrs=None,
                 final_attrs=None):
        from .config import to_yaml
        from .io import SceneInfo, TrajectoryWriter
        from .schema import discretisation_attrs, scene_attributes

        c0 = sim.configs[0]
        names = names or [c.name if c.name else f"{n:05d}" for n, c in enumerate(sim.configs)]
        infos = [SceneInfo(name=name, particle_type=pt, num_phases=sim.layout.num_phases,
                           attrs={**scene_attributes(c), **((extra_attrs or [{}] * len(names))[n])},
                           params_json=False)
                 for n, (name, c, pt) in enumerate(zip(names, sim.configs, sim.particle_types()))]
        self.writer = TrajectoryWriter(path, dim=c0.dim, dt=c0.dt if c0.dt != "cfl" else -1.0, frame_dt=c0.frame_dt,
                                       method=c0.method, config_yaml=config_yaml or to_yaml(sim.configs),
                                       seed=c0.seed, scenes=infos, optional_fields=sim.method.fields,
                                       root_attrs=discretisation_attrs(sim.layout))
        self.final_attrs = final_attrs

    def on_frame(self, sim, k) -> None:
        self.writer.write_frame(sim.frame_arrays(), sim.frame_diagnostics())

    def on_end(self, sim) -> None:
        for n, st in enumerate(sim.status()):
            self.writer.set_status(n, st)
        if self.final_attrs is not None:
            for n, a in enumerate(self.final_attrs(sim)):
                self.writer.set_final_attrs(n, a)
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
        hooks.append(TrajectoryOutput(out, sim, config_yaml))
    on_frame = None
    if keep_frames:
        def on_frame(k, sim_):
            frames.append((sim_.frame_arrays(), sim_.frame_diagnostics()))
    res = run(sim, t_end=t_end, on_frame=on_frame, hooks=hooks, progress=progress)
    res.frames = frames
    return res
