"""Boundary particles: volumes and kinematic motion (physics.md §C).

Boundary particles are kinematic: a moving body has prescribed ``x_b(t)`` and ``v_b(t)``,
evaluated analytically from its initial positions at every step, never integrated.

Volumes (physics.md §C DECISION):
    * planar, lattice-sampled walls (box containers, plates): ``V_b = V0``;
    * irregular samplings (spheres, polygons, text, fans): Akinci ψ_b = 1/Σ_{b'} W_bb' over the
      body's own particles [AIA+12], computed once (invariant under rigid motion).

References:
    [AIA+12] N. Akinci, M. Ihmsen, G. Akinci, B. Solenthaler, M. Teschner, "Versatile rigid-fluid
        coupling for incompressible SPH", ACM TOG 31(4) 2012. doi:10.1145/2185520.2185558
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .kernels import cubic_spline

__all__ = ["Motion", "akinci_volumes", "Walls"]


@dataclass
class Motion:
    """Rigid kinematic motion of one body: translation and/or rotation, each with start/stop times.

    Translation: d(t) = v · clamp(t − start, 0, stop − start).
    Rotation: θ(t) = ω · clamp(t − start, 0, stop − start) about ``center + d(t)``
    (2D: counter-clockwise; 3D: about ``axis``).
    """

    velocity: tuple | None = None
    t_start: float = 0.0
    t_stop: float = 1e9
    center: tuple | None = None
    omega: float = 0.0
    axis: tuple | None = None
    r_start: float = 0.0
    r_stop: float = 1e9

    @staticmethod
    def from_config(m) -> "Motion | None":
        """From a :class:`torchsph.config.Motion` (None: a static body)."""
        if m is None:
            return None
        out = Motion()
        if m.translate is not None:
            t = m.translate
            out.velocity, out.t_start, out.t_stop = tuple(t.velocity), t.start, t.stop
        if m.rotate is not None:
            r = m.rotate
            out.center, out.omega, out.r_start, out.r_stop = tuple(r.center), r.omega, r.start, r.stop
            out.axis = tuple(r.axis) if r.axis else None
        return out

    def evaluate(self, x0: torch.Tensor, t: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and velocities at time ``t`` of the body whose initial positions are ``x0``."""
        dim = x0.shape[1]
        dev, dt_ = x0.device, x0.dtype
        d = torch.zeros(dim, device=dev, dtype=dt_)
        vel = torch.zeros(dim, device=dev, dtype=dt_)
        if self.velocity is not None:
            u = torch.tensor(self.velocity, device=dev, dtype=dt_)
            tau = min(max(t - self.t_start, 0.0), self.t_stop - self.t_start)
            d = u * tau
            if self.t_start <= t < self.t_stop:
                vel = u
        x = x0 + d
        v = vel.expand_as(x0).clone()
        if self.center is not None and self.omega != 0.0:
            c = torch.tensor(self.center, device=dev, dtype=dt_)
            tau = min(max(t - self.r_start, 0.0), self.r_stop - self.r_start)
            th = self.omega * tau
            active = self.r_start <= t < self.r_stop
            R = _rot(th, dim, self.axis, dev, dt_)
            rel = (x0 - c) @ R.T
            x = c + d + rel
            if active:
                if dim == 2:
                    v = v + self.omega * torch.stack([-rel[:, 1], rel[:, 0]], dim=1)
                else:
                    k = torch.tensor(self.axis or (0.0, 0.0, 1.0), device=dev, dtype=dt_)
                    k = k / torch.linalg.vector_norm(k)
                    v = v + self.omega * torch.cross(k.expand_as(rel), rel, dim=1)
        return x, v


def _rot(th: float, dim: int, axis, dev, dtype) -> torch.Tensor:
    """:func:`torchsph.geometry.rotation_matrix` as a tensor on ``dev``."""
    from .geometry import rotation_matrix

    return torch.as_tensor(rotation_matrix(th, dim, axis), device=dev, dtype=dtype)


def akinci_volumes(x: torch.Tensor, body: torch.Tensor, h: float, dim: int, pair_fn) -> torch.Tensor:
    """Akinci 2012 boundary volumes ψ_b = 1 / Σ_{b' in the same body} W(x_b − x_b') (self included).

    Args:
        x: (M, D) boundary positions; body: (M,) body ids (bodies never see each other).
        pair_fn: ``pair_fn(x, r, group) -> (i, j)`` radius search (e.g. ``neighbors.radius_pairs``).
    """
    i, j = pair_fn(x, h, body)
    r = torch.linalg.vector_norm(x[i] - x[j], dim=-1)
    s = torch.full((x.shape[0],), float(cubic_spline(torch.zeros((), dtype=x.dtype), h, dim)),
                   dtype=x.dtype, device=x.device)
    s = s.index_add(0, i, cubic_spline(r, h, dim))
    return 1.0 / s


@dataclass
class Walls:
    """The static description of all boundary particles of a batch (flat, ordered by scene then body).

    Where the walls are at time t is :meth:`state_at` (prescribed, never integrated).

    Attributes:
        x0: (M, D) initial positions.  volume: (M,) V_b.  scene: (M,) scene ids.  body: (M,) global
        body ids.  ptype: (M,) 1 static wall, 2 moving wall.  motions: list of (body_id, Motion) for
        the moving bodies.  gate: (M,) bool, the particles of ``until: settle`` bodies.
    """

    x0: torch.Tensor
    volume: torch.Tensor
    scene: torch.Tensor
    body: torch.Tensor
    ptype: torch.Tensor
    motions: list = field(default_factory=list)
    gate: torch.Tensor | None = None  # (M,) bool: particles of bodies that exist only while settling
    _masks: dict = field(default_factory=dict, repr=False)

    @property
    def num(self) -> int:
        return int(self.x0.shape[0])

    @property
    def moving(self) -> bool:
        return bool(self.motions)

    def max_speed_per_scene(self, num_scenes: int) -> torch.Tensor:
        """(S,) the largest speed any wall particle of each scene reaches under its motion (0 for static walls)."""
        out = torch.zeros(num_scenes, dtype=torch.float64)
        for bid, motion in self.motions:
            m = torch.nonzero(self.body == bid).squeeze(1)
            if m.numel() == 0:
                continue
            sp = 0.0
            if motion.velocity is not None:
                sp += float(torch.linalg.vector_norm(torch.tensor(motion.velocity, dtype=torch.float64)))
            if motion.center is not None and motion.omega:
                c = torch.tensor(motion.center, dtype=torch.float64)
                sp += abs(motion.omega) * float(torch.linalg.vector_norm(self.x0[m].double().cpu() - c, dim=1).max())
            s = int(self.scene[m[0]])
            out[s] = max(float(out[s]), sp)
        return out

    def state_at(self, t: float):
        """:class:`~torchsph.state.BoundaryState` (x, v) prescribed at time ``t`` (a loop over moving
        bodies only)."""
        from .state import BoundaryState

        x, v = self.x0.clone(), torch.zeros_like(self.x0)
        for bid, motion in self.motions:
            m = self._masks.get(bid)
            if m is None:
                m = torch.nonzero(self.body == bid).squeeze(1)
                self._masks[bid] = m
            x[m], v[m] = motion.evaluate(self.x0[m], t)
        return BoundaryState(x=x, v=v)

    def to(self, device=None, dtype=None) -> "Walls":
        def cv(t):
            return t.to(device=device, dtype=dtype) if t.is_floating_point() else t.to(device=device)
        return Walls(cv(self.x0), cv(self.volume), cv(self.scene), cv(self.body), cv(self.ptype), self.motions,
                     None if self.gate is None else cv(self.gate))

    def without_gates(self) -> "Walls":
        """The walls without the ``until: settle`` bodies (their motions dropped too)."""
        if self.gate is None or not bool(self.gate.any()):
            return self
        keep = ~self.gate
        gone = set(self.body[self.gate].tolist())
        return Walls(self.x0[keep], self.volume[keep], self.scene[keep], self.body[keep], self.ptype[keep],
                     [(b, m) for b, m in self.motions if b not in gone], self.gate[keep])
