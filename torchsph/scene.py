"""Turn resolved scene configurations into one batch: its layout, parameters, walls and initial state.

All fluid particles of all scenes come first (scene after scene), boundary particles after,
in separate tensors; ``scene`` ids say which scene a particle belongs to (DESIGN §2). Per-scene
parameters are (S,) / (S, K) / (S, D) tensors gathered per particle in the physics.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from . import geometry
from .boundary import Motion, Walls, akinci_volumes
from .config import ConfigError, Scene
from .schema import lattice_offsets, lattice_volume, rest_volume  # noqa: F401  (re-exported)
from .state import BoundaryState, FluidState, Layout, Params, SolverData, State

__all__ = ["Batch", "build_batch", "lattice_offsets", "lattice_volume"]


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
    def boundary(self) -> Walls:
        return self.walls

    @property
    def num_scenes(self) -> int:
        return len(self.scenes)

    def to(self, device=None, dtype=None) -> "Batch":
        def cv(t):
            return t.to(device=device, dtype=dtype) if t.is_floating_point() else t.to(device=device)

        st = self.state
        f = st.fluid
        fluid = FluidState(cv(f.x), cv(f.v_phase), cv(f.alpha), cv(f.C), cv(f.scene))
        lay = self.layout
        layout = Layout(lay.dim, lay.num_phases, lay.num_scenes, lay.s, lay.h, lay.V0, lay.fluid_counts,
                        lay.boundary_counts, cv(lay.counts), lay.periodic, cv(lay.box_min), cv(lay.box_max))
        walls = self.walls.to(device=device, dtype=dtype)
        state = State(fluid, walls.state_at(st.t), SolverData(cv(st.solver.pressure), cv(st.solver.pressure_div)),
                      st.t)
        return Batch(self.scenes, layout, self.params.to(device=device, dtype=dtype), walls, state)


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


def build_batch(configs: list[Scene], device=None, dtype=torch.float64, pair_fn=None) -> Batch:
    """Sample every scene, check it (inside the domain, no fluid inside a wall) and batch it."""
    if pair_fn is None:
        from .neighbors import radius_pairs as pair_fn
    c0 = configs[0]
    dim = c0.dim
    r = c0.particle_radius
    s, h = c0.spacing, c0.support_radius
    K = c0.num_phases
    V0 = rest_volume(r, dim, c0.calibrate_V0)
    xs, vs, als, scs = [], [], [], []
    bx, bsc, bbody, bptype, bvol_kind, bgate, motions = [], [], [], [], [], [], []
    fluid_counts, boundary_counts = [], []
    body_id = 0
    for si, cfg in enumerate(configs):
        where = f"scenes[{si}]" if len(configs) > 1 else "scene"
        origin = cfg.domain.min
        dmin = np.asarray(cfg.domain.min)
        dmax = np.asarray(cfg.domain.max)
        rng = np.random.default_rng(cfg.seed)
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
            keep[off:off + len(p)] = _min_dist(scene_x[off:off + len(p)], scene_x[:off][keep[:off]]) > 0.5 * s
            off += len(p)
        alpha = np.concatenate([np.tile(np.asarray(b.alpha)[None], (len(p), 1)) for p, b in fpts])
        vel = np.concatenate([np.tile(np.asarray(b.velocity)[None], (len(p), 1)) for p, b in fpts])
        scene_x, alpha, vel = scene_x[keep], alpha[keep], vel[keep]
        out = np.any((scene_x < dmin) | (scene_x > dmax), axis=1)
        if out.any():
            k = int(np.argmax(out))
            raise ConfigError(f"config error: {where}.fluids: particle at {scene_x[k].round(6).tolist()} lies outside "
                              f"the domain [{dmin.tolist()}, {dmax.tolist()}]")
        # boundaries
        bpts_scene = []
        for n, body in enumerate(cfg.boundaries):
            p, aligned = _sample_boundary(body, s, origin, dim)
            if len(p) == 0:
                raise ConfigError(f"config error: {where}.boundaries[{n}]: shape holds no particle at spacing {s}")
            kind = body.volume
            if kind == "auto":
                kind = "lattice" if aligned else "akinci"
            mo = Motion.from_config(body.motion)
            if mo is not None:
                motions.append((body_id, mo))
            bx.append(p)
            bsc.append(np.full(len(p), si))
            bbody.append(np.full(len(p), body_id))
            bptype.append(np.full(len(p), 2 if mo is not None else 1))
            bvol_kind.append(np.full(len(p), kind == "akinci"))
            bgate.append(np.full(len(p), body.until == "settle"))
            bpts_scene.append((n, p))
            body_id += 1
        for n, p in bpts_scene:
            if len(scene_x):
                d = _min_dist(p, scene_x)
                bad = d < 0.75 * s
                if bad.any():
                    k = int(np.argmax(bad))
                    raise ConfigError(
                        f"config error: {where}.boundaries[{n}] overlaps the fluid near {p[k].round(6).tolist()}: "
                        f"fluid and wall particles closer than 0.75 spacing ({0.75 * s:g} m)")
        xs.append(scene_x)
        vs.append(vel)
        als.append(alpha)
        scs.append(np.full(len(scene_x), si))
        fluid_counts.append(len(scene_x))
        boundary_counts.append(sum(len(p) for _, p in bpts_scene))

    tt = dict(device=device, dtype=dtype)
    x = torch.tensor(np.concatenate(xs), **tt)
    N = x.shape[0]
    vel = torch.tensor(np.concatenate(vs), **tt)
    alpha = torch.tensor(np.concatenate(als), **tt)
    v_phase = vel.unsqueeze(1).repeat(1, K, 1)
    C = torch.eye(dim, **tt).expand(N, dim, dim).clone()
    scene = torch.tensor(np.concatenate(scs), device=device, dtype=torch.long)
    fluid = FluidState(x=x, v_phase=v_phase, alpha=alpha, C=C, scene=scene)
    if bx:
        xb = torch.tensor(np.concatenate(bx), **tt)
        body = torch.tensor(np.concatenate(bbody), device=device, dtype=torch.long)
        akin = torch.tensor(np.concatenate(bvol_kind), device=device)
        vol = torch.full((xb.shape[0],), V0, **tt)
        if bool(akin.any()):
            psi = akinci_volumes(xb, body, h, dim, pair_fn)
            vol = torch.where(akin, psi, vol)
        bscene = torch.tensor(np.concatenate(bsc), device=device, dtype=torch.long)
        bptype = torch.tensor(np.concatenate(bptype), device=device, dtype=torch.long)
        gate = torch.tensor(np.concatenate(bgate), device=device)
    else:
        xb = torch.zeros((0, dim), **tt)
        body = torch.zeros(0, device=device, dtype=torch.long)
        vol = torch.zeros(0, **tt)
        bscene = torch.zeros(0, device=device, dtype=torch.long)
        bptype = torch.zeros(0, device=device, dtype=torch.long)
        gate = torch.zeros(0, device=device, dtype=torch.bool)
    walls = Walls(x0=xb, volume=vol, scene=bscene, body=body, ptype=bptype, motions=motions, gate=gate)
    params = Params.from_scenes(configs, **tt)
    periodic = list(c0.periodic)
    if any(periodic):
        for n, cfg in enumerate(configs[1:], 1):
            if cfg.periodic != periodic or cfg.domain != c0.domain:
                raise ConfigError(f"config error: scenes[{n}].domain: periodic scenes of a batch share one domain")
    layout = Layout(dim=dim, num_phases=K, num_scenes=len(configs), s=s, h=h, V0=V0, fluid_counts=fluid_counts,
                    boundary_counts=boundary_counts,
                    counts=torch.tensor(fluid_counts, **tt).clamp_min(1), periodic=periodic,
                    box_min=torch.tensor(c0.domain.min, **tt), box_max=torch.tensor(c0.domain.max, **tt))
    state = State(fluid=fluid, boundary=walls.state_at(0.0),
                  solver=SolverData(pressure=torch.zeros(N, **tt), pressure_div=torch.zeros(N, **tt)), t=0.0)
    return Batch(scenes=configs, layout=layout, params=params, walls=walls, state=state)


_CDIST_ELEMENTS = 1 << 20  # distances per block of _min_dist (8 MB in float64)


def _min_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point of ``a`` to its nearest point of ``b`` (blocked brute force).

    Memory stays bounded: blocks of at most ``_CDIST_ELEMENTS`` distances, written into one
    preallocated result (small results kept between large temporaries fragment glibc's heap:
    measured, 4 GB for 4000 wall against 125 000 fluid particles)."""
    ta = torch.from_numpy(np.ascontiguousarray(a))
    tb = torch.from_numpy(np.ascontiguousarray(b))
    out = torch.empty(len(ta), dtype=ta.dtype)
    step = max(1, min(4096, _CDIST_ELEMENTS // max(len(tb), 1)))
    for k in range(0, len(ta), step):
        torch.amin(torch.cdist(ta[k:k + step], tb), dim=1, out=out[k:k + step])
    return out.numpy()
