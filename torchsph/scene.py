"""Turn resolved scene configurations into one batch: its layout, parameters, walls and initial state.

All fluid particles of all scenes come first (scene after scene), boundary particles after,
in separate tensors; ``scene`` ids say which scene a particle belongs to (architecture.md §2). Per-scene
parameters are (S,) / (S, K) / (S, D) tensors gathered per particle in the physics.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from . import geometry
from .boundary import Motion, Walls, akinci_volumes
from .config import ConfigError, Scene
from .schema import lattice_offsets, lattice_volume, rest_volume  # noqa: F401  (re-exported)
from .state import FluidState, Layout, Params, SolverData, State

__all__ = ["Batch", "build_batch", "lattice_offsets", "lattice_volume", "estimate_particles", "estimate_bytes",
           "check_size"]

#: Peak resident memory per particle of a run at float32 (fluid and wall particles alike), bytes:
#: measured on CPU with ``ours`` (the heaviest method; dfsph_ev/imm/dfsph_iv use 10-30 % less) on a
#: half-full box, 33 k-129 k particles in 2D (3.2-4.4 kB) and 95 k-231 k in 3D (7.8-8.2 kB), rounded up.
BYTES_PER_PARTICLE = {2: 5_000, 3: 10_000}
FLOAT64_FACTOR = 1.25  # float64 measured 3.95 kB (2D) and 9.9 kB (3D) per particle
#: The default limit: the estimate may use at most this share of the memory available now.
MEMORY_FRACTION = 0.8
#: An explicit particle limit (``torchsph run --max-particles N``); None: the memory limit above.
MAX_PARTICLES: int | None = None


@dataclass
class Batch:
    """A batch of scenes ready to simulate: the resolved scenes, their fixed :class:`Layout`,
    per-scene :class:`Params`, the static :class:`~torchsph.boundary.Walls` and the initial
    :class:`State` (t = 0)."""

    scenes: list
    layout: Layout
    params: Params
    walls: Walls
    state: State
    emitters: list = field(default_factory=list)  # EmitterSpec of every emitter (torchsph.emitter), slot order

    @property
    def fluid(self) -> FluidState:
        return self.state.fluid

    @property
    def V0(self) -> float:
        return self.layout.V0

    @property
    def s(self) -> float:
        return self.layout.s

    @property
    def t(self) -> float:
        return self.state.t

    @property
    def num_scenes(self) -> int:
        return len(self.scenes)

    def to(self, device=None, dtype=None) -> "Batch":
        def cv(t):
            return t.to(device=device, dtype=dtype) if t.is_floating_point() else t.to(device=device)

        st = self.state
        f = st.fluid
        fluid = FluidState(cv(f.x), cv(f.v_phase), cv(f.alpha), cv(f.C), cv(f.scene),
                           None if f.active is None else f.active.to(device=device))
        lay = self.layout
        layout = Layout(lay.dim, lay.num_phases, lay.num_scenes, lay.s, lay.h, lay.V0, lay.fluid_counts,
                        lay.boundary_counts, cv(lay.counts), lay.periodic, cv(lay.box_min), cv(lay.box_max))
        walls = self.walls.to(device=device, dtype=dtype)
        state = State(fluid, walls.state_at(st.t), SolverData(cv(st.solver.pressure), cv(st.solver.pressure_div)),
                      st.t)
        return Batch(self.scenes, layout, self.params.to(device=device, dtype=dtype), walls, state, self.emitters)


def _sample_fluid(body, s: float, origin, dim: int) -> np.ndarray:
    sh = body.shape
    if sh == "box":
        return geometry.lattice_box(body.min, body.max, s, origin)
    if sh == "sphere":
        return geometry.sphere_fluid(body.center, body.radius, s, origin)
    if sh == "polygon":
        return geometry.polygon_fill(body.vertices, s, origin)
    if sh == "text":
        return geometry.text_fill(body.text, body.origin, body.height, s, origin)
    raise AssertionError(sh)


def _sample_boundary(body, s: float, origin, dim: int) -> tuple[np.ndarray, bool]:
    """Returns (points, lattice_aligned)."""
    sh, L = body.shape, body.layers
    if sh == "box":
        return geometry.container_walls(body.min, body.max, s, L, body.open_top), True
    if sh == "plate":
        return geometry.plate(body.center, body.size, body.angle_deg, s, L, body.axis), True
    if sh == "sphere":
        return geometry.sphere_shell(body.center, body.radius, s, L, body.solid), False
    if sh == "polygon":
        return geometry.polygon_wall(body.vertices, s, L), False
    if sh == "text":
        pts = geometry.text_fill(body.text, body.origin, body.height, s, origin)
        return pts, False
    raise AssertionError(sh)


def _ball(radius: float, dim: int) -> float:
    return math.pi * radius ** 2 if dim == 2 else 4.0 / 3.0 * math.pi * radius ** 3


def _polygon_area(v) -> float:
    v = np.asarray(v, float)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _text_area(text: str, height: float) -> float:
    """Glyph area of ``text`` at cap height ``height`` (geometry.text_fill's outlines, even-odd by orientation)."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.path import Path as MPath
    from matplotlib.textpath import TextPath

    tp = TextPath((0, 0), text, size=1.0, prop=FontProperties(family="DejaVu Sans", weight="bold"))
    verts = tp.vertices
    scale = height / max(verts[:, 1].max() - min(0.0, verts[:, 1].min()), 1e-9)
    rings = MPath(verts * scale, tp.codes).to_polygons()
    signed = 0.0
    for ring in rings:
        x, y = ring[:, 0], ring[:, 1]
        signed += 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return abs(signed)


def _body_estimate(body, s: float, dim: int, fluid: bool) -> float:
    """Particles a body samples at spacing ``s``, from its geometry alone (nothing is allocated)."""
    sh = body.shape
    if sh == "box":
        inner = np.maximum(np.asarray(body.max, float) - np.asarray(body.min, float), 0.0)
        if fluid:
            return float(np.prod(np.floor(inner / s + 1e-6)))
        L = body.layers * s
        outer = inner + 2 * L
        if body.open_top:
            outer[1] -= L
        return float(np.prod(np.round(outer / s)) - np.prod(np.round(inner / s)))
    if sh == "plate":
        size = np.asarray(body.size, float).copy()
        size[1] = max(size[1], body.layers * s)
        return float(np.prod(np.maximum(1, np.round(size / s))))
    if sh == "sphere":
        if fluid or not body.solid:
            return _ball(body.radius, dim) / s ** dim
        return (_ball(body.radius, dim) - _ball(max(body.radius - body.layers * s, 0.0), dim)) / s ** dim
    if sh == "polygon":
        area = _polygon_area(body.vertices)
        if fluid:
            return area / s ** 2
        v = np.asarray(body.vertices, float)
        perim = float(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1).sum())
        return min(area, perim * body.layers * s) / s ** 2
    if sh == "text":
        return _text_area(body.text, body.height) / s ** 2
    return 0.0


def estimate_particles(configs: list[Scene]) -> int:
    """Fluid plus wall particles of a batch, estimated from the geometry before sampling: exact for
    boxes (the shipped scenes), within about 15 % for spheres, polygons, plates and text; overlapping
    fluid bodies are counted twice."""
    total = 0.0
    from .emitter import emitter_specs

    for cfg in configs:
        s = cfg.spacing
        total += sum(_body_estimate(b, s, cfg.dim, True) for b in cfg.fluids)
        total += sum(_body_estimate(b, s, cfg.dim, False) for b in cfg.boundaries if b.shape != "emitter")
        total += sum(e.slots for e in emitter_specs(cfg, 0, 0))  # the emitters' slots (capacity)
    return int(math.ceil(total))


def estimate_bytes(n: int, dim: int, dtype=torch.float32) -> int:
    """Peak memory of a run with ``n`` particles (:data:`BYTES_PER_PARTICLE`)."""
    f = FLOAT64_FACTOR if dtype == torch.float64 else 1.0
    return int(n * BYTES_PER_PARTICLE.get(dim, BYTES_PER_PARTICLE[3]) * f)


def _available_bytes(device) -> int | None:
    """Memory available now on ``device`` (CPU: MemAvailable; CUDA: free device memory), or None."""
    dev = torch.device(device if device is not None else "cpu")
    if dev.type == "cuda":
        try:
            return int(torch.cuda.mem_get_info(dev)[0])
        except (RuntimeError, AssertionError):
            return None
    if dev.type != "cpu":
        return None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _gb(b: float) -> str:
    return f"{b / 1e9:.3g} GB"


def check_size(configs: list[Scene], device=None, dtype=torch.float32, max_particles: int | None = None) -> int:
    """Refuse, before anything is sampled, a batch whose estimated size is above the limit.

    The limit is ``max_particles`` (else :data:`MAX_PARTICLES`, set by ``torchsph run --max-particles``),
    or by default :data:`MEMORY_FRACTION` of the memory available on the device. Raises a one-line
    :class:`ConfigError` giving the estimate; returns the estimated particle count.
    """
    n = estimate_particles(configs)
    dim = configs[0].dim
    need = estimate_bytes(n, dim, dtype)
    limit = max_particles if max_particles is not None else MAX_PARTICLES
    what = (f"{'the scenes hold' if len(configs) > 1 else 'the scene holds'} about {n:,} particles (estimated from "
            f"the geometry, "
            f"before sampling; ~{_gb(need)} at {str(dtype).replace('torch.', '')})")
    if limit is not None:
        if n > limit:
            raise ConfigError(f"config error: {what}, above --max-particles {limit:,}; use a larger particle_radius "
                              f"or smaller bodies, or raise --max-particles")
        return n
    avail = _available_bytes(device)
    if avail is not None and need > MEMORY_FRACTION * avail:
        cap = int(MEMORY_FRACTION * avail / max(estimate_bytes(1, dim, dtype), 1))
        raise ConfigError(f"config error: {what}, above the limit of {cap:,} particles "
                          f"({MEMORY_FRACTION:.0%} of the {_gb(avail)} of memory available); use a larger "
                          f"particle_radius or smaller bodies, or set the limit with --max-particles N")
    return n


def build_batch(configs: list[Scene], device=None, dtype=torch.float64, pair_fn=None) -> Batch:
    """Sample every scene, check it (inside the domain, no fluid inside a wall) and batch it.

    First the batch's size is estimated from the geometry and refused above the limit
    (:func:`check_size`), so an impossible scene ends with a one-line error, not a MemoryError."""
    check_size(configs, device, dtype)
    if pair_fn is None:
        from .neighbors import radius_pairs as pair_fn
    c0 = configs[0]
    dim, K = c0.dim, c0.num_phases
    s, h = c0.spacing, c0.support_radius
    V0 = rest_volume(c0.particle_radius, dim, c0.calibrate_V0)
    samples, emitters, first = [], [], 0
    for si, cfg in enumerate(configs):
        where = f"scenes[{si}]" if len(configs) > 1 else "scene"
        x, v, alpha = _sample_scene_fluid(cfg, where, s, c0.particle_radius, dim)
        walls = _sample_scene_walls(cfg, where, si, s, dim)
        _check_wall_overlap(where, walls, x, s)
        ems = _scene_emitters(cfg, where, si, first + len(x), walls)
        emitters += ems
        sample = _SceneSample(x, v, alpha, walls, np.ones(len(x), bool))
        for e in ems:  # the emitters' slots after the scene's fluid, parked (torchsph.emitter)
            sample = _SceneSample(np.concatenate([sample.x, e.parked()]), np.concatenate([sample.v, np.zeros((e.slots, dim))]),
                                  np.concatenate([sample.alpha, np.tile(e.alpha[None], (e.slots, 1))]), walls,
                                  np.concatenate([sample.active, np.zeros(e.slots, bool)]))
        first += len(sample.x)
        samples.append(sample)

    tt = dict(device=device, dtype=dtype)
    fluid = _fluid_state(samples, K, dim, tt)
    if emitters:
        fluid = fluid.replace(active=torch.tensor(np.concatenate([sm.active for sm in samples]), device=device))
    walls = _batch_walls([w for sample in samples for w in sample.walls], V0, h, dim, pair_fn, tt)
    params = Params.from_scenes(configs, **tt)
    _check_periodic(configs)
    fluid_counts = [len(sample.x) for sample in samples]
    layout = Layout(dim=dim, num_phases=K, num_scenes=len(configs), s=s, h=h, V0=V0, fluid_counts=fluid_counts,
                    boundary_counts=[sum(len(w.x) for w in sample.walls) for sample in samples],
                    counts=torch.tensor(fluid_counts, **tt).clamp_min(1), periodic=list(c0.periodic),
                    box_min=torch.tensor(c0.domain.min, **tt), box_max=torch.tensor(c0.domain.max, **tt))
    N = fluid.x.shape[0]
    state = State(fluid=fluid, boundary=walls.state_at(0.0),
                  solver=SolverData(pressure=torch.zeros(N, **tt), pressure_div=torch.zeros(N, **tt)), t=0.0)
    return Batch(scenes=configs, layout=layout, params=params, walls=walls, state=state, emitters=emitters)


def _scene_emitters(cfg: Scene, where: str, si: int, first: int, walls: list) -> list:
    """The emitters of scene ``si`` (:func:`torchsph.emitter.emitter_specs`), their slots from ``first``.

    Raises:
        ConfigError: a layer point outside the domain or inside a wall.
    """
    from .emitter import emitter_specs

    specs = emitter_specs(cfg, si, first)
    dmin, dmax = np.asarray(cfg.domain.min), np.asarray(cfg.domain.max)
    for e in specs:
        pts = e.position[None] + e.offsets
        out = np.any((pts < dmin) | (pts > dmax), axis=1)
        if out.any():
            raise ConfigError(f"config error: {where}.boundaries[{e.index}]: emitter point "
                              f"{pts[int(np.argmax(out))].round(6).tolist()} lies outside the domain "
                              f"[{dmin.tolist()}, {dmax.tolist()}]")
        try:
            _check_wall_overlap(where, walls, pts, cfg.spacing)
        except ConfigError as exc:
            raise ConfigError(f"{exc} (the emitter boundaries[{e.index}])") from None
    return specs


@dataclass
class _WallBody:
    """One sampled boundary body (numpy, before batching)."""

    index: int  # its index in the scene's ``boundaries``
    scene: int
    x: np.ndarray  # (M, D)
    akinci: bool  # Akinci volumes (else V0)
    gate: bool  # ``until: settle``
    motion: Motion | None


@dataclass
class _SceneSample:
    """One scene's sampled particles (numpy, before batching): fluid positions, velocities, phase fractions
    and wall bodies."""

    x: np.ndarray
    v: np.ndarray
    alpha: np.ndarray
    walls: list
    active: np.ndarray  # (n,) bool: false for the emitters' slots


def _sample_scene_fluid(cfg: Scene, where: str, s: float, r: float, dim: int) -> tuple[np.ndarray, ...]:
    """A scene's fluid particles at the batch's spacing ``s`` (particle radius ``r``): every fluid body sampled
    (and jittered), the earlier body keeping its particles where bodies overlap.

    Returns:
        Positions (n, D), velocities (n, D) and phase fractions (n, K).

    Raises:
        ConfigError: a body that holds no particle, or a particle outside the domain.
    """
    origin = cfg.domain.min
    dmin = np.asarray(cfg.domain.min)
    dmax = np.asarray(cfg.domain.max)
    rng = np.random.default_rng(cfg.seed)
    if not cfg.fluids:  # a scene fed by an emitter only
        K = cfg.num_phases
        return np.zeros((0, dim)), np.zeros((0, dim)), np.zeros((0, K))
    fpts = []
    for n, body in enumerate(cfg.fluids):
        p = _sample_fluid(body, s, origin, dim)
        if len(p) == 0:
            raise ConfigError(f"config error: {where}.fluids[{n}]: shape holds no particle at spacing {s} "
                              f"(particle_radius {r}); make it larger or the particles smaller")
        fpts.append((p, body))
    scene_x = np.concatenate([p for p, _ in fpts])
    if cfg.jitter > 0:
        scene_x = scene_x + rng.uniform(-cfg.jitter * s, cfg.jitter * s, scene_x.shape)
    # where fluid bodies overlap, the earlier body keeps its particles
    keep = np.ones(len(scene_x), bool)
    off = len(fpts[0][0])
    for p, _ in fpts[1:]:
        keep[off:off + len(p)] = _min_dist(scene_x[off:off + len(p)], scene_x[:off][keep[:off]],
                                             np.nextafter(0.5 * s, np.inf)) > 0.5 * s
        off += len(p)
    alpha = np.concatenate([np.tile(np.asarray(b.alpha)[None], (len(p), 1)) for p, b in fpts])
    vel = np.concatenate([np.tile(np.asarray(b.velocity)[None], (len(p), 1)) for p, b in fpts])
    scene_x, alpha, vel = scene_x[keep], alpha[keep], vel[keep]
    out = np.any((scene_x < dmin) | (scene_x > dmax), axis=1)
    if out.any():
        k = int(np.argmax(out))
        raise ConfigError(f"config error: {where}.fluids: particle at {scene_x[k].round(6).tolist()} lies outside "
                          f"the domain [{dmin.tolist()}, {dmax.tolist()}]")
    return scene_x, vel, alpha


def _sample_scene_walls(cfg: Scene, where: str, si: int, s: float, dim: int) -> list[_WallBody]:
    """The boundary bodies of scene ``si``, sampled at the batch's spacing ``s``.

    Raises:
        ConfigError: a body that holds no particle.
    """
    bodies = []
    for n, body in enumerate(cfg.boundaries):
        if body.shape == "emitter":  # fluid slots, no wall particles (_scene_emitters)
            continue
        p, aligned = _sample_boundary(body, s, cfg.domain.min, dim)
        if len(p) == 0:
            raise ConfigError(f"config error: {where}.boundaries[{n}]: shape holds no particle at spacing {s}")
        kind = body.volume
        if kind == "auto":
            kind = "lattice" if aligned else "akinci"
        bodies.append(_WallBody(n, si, p, kind == "akinci", body.until == "settle", Motion.from_config(body.motion)))
    return bodies


def _check_wall_overlap(where: str, walls: list[_WallBody], fluid_x: np.ndarray, s: float) -> None:
    """Refuse wall particles closer than 0.75 spacing to the fluid of their scene (a fluid inside a wall).

    Raises:
        ConfigError: naming the body and where.
    """
    if not len(fluid_x):
        return
    for w in walls:
        d = _min_dist(w.x, fluid_x, 0.75 * s)
        bad = d < 0.75 * s
        if bad.any():
            k = int(np.argmax(bad))
            raise ConfigError(
                f"config error: {where}.boundaries[{w.index}] overlaps the fluid near {w.x[k].round(6).tolist()}: "
                f"fluid and wall particles closer than 0.75 spacing ({0.75 * s:g} m)")


def _fluid_state(samples: list[_SceneSample], K: int, dim: int, tt: dict) -> FluidState:
    """The batch's fluid at t = 0: scene after scene, every phase moving with the body's velocity, C = I."""
    x = torch.tensor(np.concatenate([sm.x for sm in samples]), **tt)
    N = x.shape[0]
    vel = torch.tensor(np.concatenate([sm.v for sm in samples]), **tt)
    alpha = torch.tensor(np.concatenate([sm.alpha for sm in samples]), **tt)
    v_phase = vel.unsqueeze(1).repeat(1, K, 1)
    C = torch.eye(dim, **tt).expand(N, dim, dim).clone()
    scene = torch.tensor(np.concatenate([np.full(len(sm.x), si) for si, sm in enumerate(samples)]),
                         device=tt["device"], dtype=torch.long)
    return FluidState(x=x, v_phase=v_phase, alpha=alpha, C=C, scene=scene)


def _batch_walls(bodies: list[_WallBody], V0: float, h: float, dim: int, pair_fn, tt: dict) -> Walls:
    """The batch's :class:`Walls`: every body of every scene in order, its body id its position in that order;
    volumes V0 (lattice walls) or Akinci's ψ."""
    device, long = tt["device"], dict(device=tt["device"], dtype=torch.long)
    motions = [(body_id, w.motion) for body_id, w in enumerate(bodies) if w.motion is not None]
    if not bodies:
        return Walls(x0=torch.zeros((0, dim), **tt), volume=torch.zeros(0, **tt), scene=torch.zeros(0, **long),
                     body=torch.zeros(0, **long), ptype=torch.zeros(0, **long), motions=motions,
                     gate=torch.zeros(0, device=device, dtype=torch.bool))

    def per_particle(value_of):
        return np.concatenate([np.full(len(w.x), value_of(body_id, w)) for body_id, w in enumerate(bodies)])

    xb = torch.tensor(np.concatenate([w.x for w in bodies]), **tt)
    body = torch.tensor(per_particle(lambda b, w: b), **long)
    akin = torch.tensor(per_particle(lambda b, w: w.akinci), device=device)
    vol = torch.full((xb.shape[0],), V0, **tt)
    if bool(akin.any()):
        psi = akinci_volumes(xb, body, h, dim, pair_fn)
        vol = torch.where(akin, psi, vol)
    return Walls(x0=xb, volume=vol, scene=torch.tensor(per_particle(lambda b, w: w.scene), **long), body=body,
                 ptype=torch.tensor(per_particle(lambda b, w: 2 if w.motion is not None else 1), **long),
                 motions=motions, gate=torch.tensor(per_particle(lambda b, w: w.gate), device=device))


def _check_periodic(configs: list[Scene]) -> None:
    """Periodic scenes of a batch share one domain (the periodic box).

    Raises:
        ConfigError: naming the first scene that differs.
    """
    c0 = configs[0]
    periodic = list(c0.periodic)
    if any(periodic):
        for n, cfg in enumerate(configs[1:], 1):
            if cfg.periodic != periodic or cfg.domain != c0.domain:
                raise ConfigError(f"config error: scenes[{n}].domain: periodic scenes of a batch share one domain")


def _min_dist(a: np.ndarray, b: np.ndarray, cutoff: float) -> np.ndarray:
    """Distance from each point of ``a`` to its nearest point of ``b`` where that is below ``cutoff``
    (strictly), else ``inf``.

    One cell-grid radius query (:func:`torchsph.neighbors.radius_pairs`) over both point sets, so time
    and memory grow with the number of points and of close pairs, not with len(a)·len(b): the building
    checks only ask whether a distance is below a fraction of the spacing, and the paper-size 3D scenes
    (768 000 fluid against 705 000 wall particles) made the earlier blocked brute force take O(N·M)."""
    from .neighbors import radius_pairs

    out = np.full(len(a), np.inf)
    if len(a) == 0 or len(b) == 0:
        return out
    x = torch.from_numpy(np.ascontiguousarray(np.concatenate([a, b]), dtype=np.float64))
    i, j = radius_pairs(x, float(cutoff), backend="cell")
    na = len(a)
    cross = (i < na) & (j >= na)
    i, j = i[cross], j[cross]
    d = torch.linalg.vector_norm(x[i] - x[j], dim=1)
    res = torch.full((na,), math.inf, dtype=torch.float64)
    res.scatter_reduce_(0, i, d, reduce="amin")
    return res.numpy()
