"""Inflow emitters (``boundaries: [{shape: emitter, ...}]``): fluid placed layer by layer during a run.

An emitter is a segment (2D), disk or square (3D) of width ``w`` through ``position``, normal to the unit
``direction`` d. It places *layers*: the points of a lattice of spacing s = 2r on the segment (disk,
square), with every phase moving at ``velocity`` v along d, volume fractions ``alpha`` and C = I. Layer
k is due at ``start + k s/v`` (the nozzle's flux ρ v w) and is placed once the previous layer has
cleared the plane: every particle of layer k − 1 moved at least s along d from it (the emitters of
SPlisHSPlasH place a layer by time alone; the clearance test keeps a layer that a backed-up jet has not
carried away from being overlapped). The new layer sits at the distance the time since it fell due has
carried the fluid, min(v (t − due), δ_min − s) ≥ 0, δ_min the previous layer's smallest distance, so the
layers stay one spacing apart. No layer falls due after ``stop`` (default: the run's end).

**Fixed capacity, an active mask.** A batch's tensors have a fixed size, so that emitting neither
reallocates nor recompiles anything: each emitter owns ``layers × points`` fluid slots after its
scene's initial fluid (:func:`emitter_capacity`: every layer due in [start, min(stop, t_end)]), and
``FluidState.active`` (N,) says which slots hold fluid. An inactive slot

* is *parked*: at its layer point on the plane, at rest, with the emitter's α and C = I, restored after
  every step (:meth:`Emitters.park`), so it never holds a non-finite or out-of-domain value;
* appears in **no neighbour pair**: :class:`torchsph.pairs.PairBuilder` searches the active particles
  only and maps the pairs back, and the fused path's ``cell_pairs`` (:mod:`torchsph._ext.pairs`) leaves the
  inactive slots out of its cell list, so the pair code needs no per-pair mask; a lone particle's volume
  ratio is V0 W(0) < 1, so it has no pressure residual and gets no pressure;
* enters **no per-scene reduction**: the step's (mean and max volume errors, the largest acceleration,
  the state-dependent dt limits), the stability monitor's (speed, domain, energy, C, α) and the frame
  diagnostics' take the one mask ``active`` (``StepPairs.active`` inside the step,
  ``state.fluid.active`` outside), and per-scene means divide by the active counts
  (``StepPairs.counts``).

**The nozzle.** While an emitter emits (up to its last layer, not after ``stop``), the active fluid of its
scene within ``nozzle_length`` ahead of the plane (default 1.5 support radii; from s/2 behind it) and
within the width (± s/2) moves at the emitter's velocity: after every step its phase velocities are set
to v d (:meth:`Emitters.nozzle`). That is the pipe the fluid leaves: it holds the jet up against
gravity, so a viscous jet hangs from its nozzle and stretches, where free layers would fall away from it
one by one and the jet would tear into clumps. SPlisHSPlasH's emitters do the same in a box reaching
1.5 support radii ahead of their plane (its ``Emitter::emitParticles``); ``nozzle_length: 0`` turns it off.
The kinetic energy and momentum that setting the velocity adds or removes are booked as the emitter's work
(:meth:`torchsph.stability.StabilityMonitor.add_work`).

The mass, kinetic and potential energy and momentum of every emitted layer are the emitter's work on
the fluid: the stability monitor adds them to its energy budget (:meth:`torchsph.stability.StabilityMonitor.add_inflow`).
In trajectory files inactive rows are padding: ``frame_particle_type`` −1, NaN positions, zero
velocity and α (docs/trajectory_format.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["EmitterSpec", "emitter_specs", "emitter_capacity", "layer_offsets", "plane_axes", "Emitters"]

#: layer k is due at start + k s/v; a step ending within this fraction of s/v before that counts as on time
_DUE_TOL = 1e-9


def plane_axes(direction) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the 3D plane normal to ``direction`` (the axes of a ``square`` layer)."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ d) * d
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def layer_offsets(direction, width: float, s: float, dim: int, footprint: str | None = None) -> np.ndarray:
    """(n, D) offsets from the emitter's centre of the points of one layer, in the plane normal to ``direction``.

    2D: n = ⌊w/s⌋ points s apart on the segment, centred. 3D: the centred ⌊w/s⌋ × ⌊w/s⌋ grid of spacing s
    on the plane (``square``), or its points within (w − s)/2 of the centre (``disk``: every particle's
    own disk of diameter s inside the emitter's).
    """
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    n = max(1, int(math.floor(width / s + 1e-9)))
    c = (np.arange(n) - 0.5 * (n - 1)) * s
    if dim == 2:
        t = np.array([-d[1], d[0]])
        return c[:, None] * t[None]
    e1, e2 = plane_axes(d)
    u, w = (g.reshape(-1) for g in np.meshgrid(c, c, indexing="ij"))
    pts = u[:, None] * e1[None] + w[:, None] * e2[None]
    if footprint == "disk":
        keep = np.hypot(u, w) <= 0.5 * (width - s) + 1e-9 * s
        if not keep.any():
            keep = np.hypot(u, w) <= np.hypot(u, w).min() + 1e-12
        pts = pts[keep]
    return pts


def emitter_capacity(body, t_end: float, s: float) -> int:
    """Layers an emitter can place: those due at start + k s/v within [start, min(stop, t_end)]."""
    end = t_end if body.stop is None else min(body.stop, t_end)
    if end < body.start:
        return 0
    return int(math.floor((end - body.start) * body.velocity / s + _DUE_TOL)) + 1


@dataclass(frozen=True)
class EmitterSpec:
    """One emitter of a batch, its slots and its geometry (host numbers).

    Attributes:
        scene: its scene.  index: its entry in the scene's ``boundaries``.
        position, direction: (D,) centre and unit direction.  offsets: (n, D) points of a layer.
        velocity, start, stop: m/s, s, s (stop ∞ when the config gives none).  alpha: (K,).
        period: s/v, the time between layers.  layers: capacity in layers.  first: index of its first slot in
            the batch's fluid.  nozzle: m, the nozzle's length ahead of the plane (0: none).  width, footprint:
            the config's.
    """

    scene: int
    index: int
    position: np.ndarray
    direction: np.ndarray
    offsets: np.ndarray
    velocity: float
    start: float
    stop: float
    alpha: np.ndarray
    period: float
    layers: int
    first: int
    nozzle: float = 0.0
    width: float = 0.0
    footprint: str | None = None

    @property
    def points(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def slots(self) -> int:
        return self.layers * self.points

    def parked(self) -> np.ndarray:
        """(slots, D) positions of the slots while inactive: each at its layer point on the plane."""
        return np.tile(self.position[None] + self.offsets, (self.layers, 1))

    def due(self, k: int) -> float:
        """The time layer ``k`` falls due."""
        return self.start + k * self.period


def emitter_specs(cfg, scene: int, first: int, t_end: float | None = None) -> list[EmitterSpec]:
    """The emitters of the resolved scene ``cfg`` (scene index ``scene``), their slots numbered from ``first``."""
    s, dim = cfg.spacing, cfg.dim
    out = []
    for n, b in enumerate(cfg.boundaries):
        if b.shape != "emitter":
            continue
        spec = EmitterSpec(scene=scene, index=n, position=np.asarray(b.position, float),
                           direction=np.asarray(b.direction, float),
                           offsets=layer_offsets(b.direction, b.width, s, dim, b.footprint),
                           velocity=float(b.velocity), start=float(b.start),
                           stop=math.inf if b.stop is None else float(b.stop), alpha=np.asarray(b.alpha, float),
                           period=s / float(b.velocity),
                           layers=emitter_capacity(b, cfg.t_end if t_end is None else t_end, s), first=first,
                           nozzle=1.5 * cfg.support_radius if b.nozzle_length is None else float(b.nozzle_length),
                           width=float(b.width), footprint=b.footprint)
        out.append(spec)
        first += spec.slots
    return out


class Emitters:
    """The emitters of a batch at run time: which slots are active, parking, and placing layers.

    Args:
        specs: every emitter of the batch (:func:`emitter_specs`), in slot order.
        initial: the batch's fluid at t = 0 (its inactive slots hold the parked values).
        s: spacing.

    Attributes:
        layers: layers placed so far, per emitter (host ints; the emitter's whole state: the active mask
            is :meth:`active_mask` of it).
    """

    def __init__(self, specs: list[EmitterSpec], initial, s: float):
        self.specs = specs
        self.s = float(s)
        self.layers = [0] * len(specs)
        f = initial
        dev, dt = f.x.device, f.x.dtype
        self.parked_x, self.parked_alpha = f.x.clone(), f.alpha.clone()
        idx, em, lay = [], [], []
        for e, sp in enumerate(specs):
            j = np.arange(sp.slots)
            idx.append(sp.first + j)
            em.append(np.full(sp.slots, e))
            lay.append(j // sp.points)
        cat = (lambda a: np.concatenate(a)) if specs else (lambda a: np.zeros(0, np.int64))
        long = dict(device=dev, dtype=torch.long)
        self.slot = torch.as_tensor(cat(idx), **long)  # (M,) fluid index of each slot
        self.slot_emitter = torch.as_tensor(cat(em), **long)
        self.slot_layer = torch.as_tensor(cat(lay), **long)
        tt = dict(device=dev, dtype=dt)
        D = f.x.shape[1]
        self.position = torch.as_tensor(np.array([sp.position for sp in specs]).reshape(-1, D), **tt)
        self.direction = torch.as_tensor(np.array([sp.direction for sp in specs]).reshape(-1, D), **tt)
        # the 3D plane axes of each emitter (for a square nozzle's lateral extent)
        self.axes = [torch.as_tensor(np.array(plane_axes(sp.direction)), **tt) if D == 3 else None for sp in specs]
        self.initial_active = f.active.clone()
        self.active = f.active

    # ------------------------------------------------------------------ the mask
    def active_mask(self, layers=None) -> torch.Tensor:
        """(N,) active fluid: the initial fluid and every slot of a placed layer."""
        layers = self.layers if layers is None else layers
        lt = torch.as_tensor(layers, dtype=torch.long, device=self.slot.device)
        on = self.slot_layer < lt.index_select(0, self.slot_emitter) if len(self.specs) else self.slot_layer > 0
        return self.initial_active.index_put((self.slot,), on)

    def set_layers(self, layers) -> torch.Tensor:
        """Restore the emitters to ``layers`` placed (a restart); returns the active mask."""
        self.layers = [int(k) for k in layers]
        self.active = self.active_mask()
        return self.active

    def open_speed(self, t: float) -> float:
        """The largest speed of the emitters that may still place a layer at or after ``t`` (for the CFL)."""
        v = [sp.velocity for e, sp in enumerate(self.specs) if self.layers[e] < sp.layers and t <= sp.stop]
        return max(v, default=0.0)

    # ------------------------------------------------------------------ per step
    def nozzle(self, fluid, t: float, alive: torch.Tensor | None = None):
        """The fluid in the nozzles of the emitters still emitting at ``t`` set moving at their velocities.

        Returns ``(fluid, held)``: ``held`` (N,) the particles set, or ``(fluid, None)`` when no nozzle is open
        (the same fluid object). A particle is in a nozzle when it is active, of the emitter's scene (one still
        ``alive``, (S,) bool, when given: a failed scene stays frozen), at
        −s/2 ≤ (x − p)·d ≤ ``nozzle`` and laterally within w/2 + s/2 of the axis (the square's half side per
        axis, 3D ``square``)."""
        open_ = [e for e, sp in enumerate(self.specs)
                 if sp.nozzle > 0 and self.layers[e] < sp.layers and t <= sp.stop]
        if not open_:
            return fluid, None
        held = torch.zeros_like(fluid.active)
        live = fluid.active if alive is None else fluid.active & alive.index_select(0, fluid.scene)
        v_set = torch.zeros_like(fluid.x)
        for e in open_:
            sp = self.specs[e]
            p, d = self.position[e], self.direction[e]
            r = fluid.x - p
            xi = r @ d
            perp = r - xi.unsqueeze(1) * d
            half = 0.5 * (sp.width + self.s)
            if sp.footprint == "square":
                lat = (perp @ self.axes[e].T).abs().amax(1)
            else:
                lat = perp.norm(dim=1)
            inside = (live & (fluid.scene == sp.scene) & (xi >= -0.5 * self.s) & (xi <= sp.nozzle)
                      & (lat <= half))
            held = held | inside
            v_set = torch.where(inside.unsqueeze(1), (sp.velocity * d).expand_as(v_set), v_set)
        v_phase = torch.where(held.view(-1, 1, 1), v_set.unsqueeze(1).expand_as(fluid.v_phase), fluid.v_phase)
        return fluid.replace(v_phase=v_phase), held

    def park(self, fluid, solver):
        """Inactive slots back at their parked values (a step moved them as lone particles), pressures 0."""
        act = fluid.active
        a1 = act.unsqueeze(1)
        eye = torch.eye(fluid.C.shape[-1], dtype=fluid.C.dtype, device=fluid.C.device)
        fluid = fluid.replace(x=torch.where(a1, fluid.x, self.parked_x),
                              v_phase=torch.where(act.view(-1, 1, 1), fluid.v_phase, torch.zeros_like(fluid.v_phase)),
                              alpha=torch.where(a1, fluid.alpha, self.parked_alpha),
                              C=torch.where(act.view(-1, 1, 1), fluid.C, eye))
        solver = type(solver)(pressure=torch.where(act, solver.pressure, torch.zeros_like(solver.pressure)),
                              pressure_div=torch.where(act, solver.pressure_div, torch.zeros_like(solver.pressure_div)))
        return fluid, solver

    def due(self, t: float) -> list[int]:
        """The emitters whose next layer is due at ``t`` (capacity left, not after stop)."""
        out = []
        for e, sp in enumerate(self.specs):
            k = self.layers[e]
            if k >= sp.layers:
                continue
            due = sp.due(k)
            if t >= due - _DUE_TOL * sp.period and due <= sp.stop + _DUE_TOL * sp.period:
                out.append(e)
        return out

    def clearance(self, x: torch.Tensor) -> list[float]:
        """Per emitter, the smallest distance along d from the plane of its last layer's particles (∞ before
        the first layer): one host transfer."""
        E = len(self.specs)
        lt = torch.as_tensor(self.layers, dtype=torch.long, device=x.device)
        prev = self.slot_layer == lt.index_select(0, self.slot_emitter) - 1
        e = self.slot_emitter
        delta = ((x.index_select(0, self.slot) - self.position.index_select(0, e)) *
                 self.direction.index_select(0, e)).sum(1)
        delta = torch.where(prev, delta, torch.full_like(delta, math.inf))
        out = torch.full((E,), math.inf, dtype=x.dtype, device=x.device).scatter_reduce(0, e, delta, reduce="amin")
        return out.tolist()

    def emit(self, fluid, t: float, alive: torch.Tensor):
        """Place the layers due at ``t`` whose previous layer has cleared the plane (in the scenes still
        ``alive``, (S,) bool: a failed scene stays frozen).

        Returns ``(fluid, newly)``: the fluid with the new layers (active, at their places, moving at the
        emitters' velocities, their α, C = I) and the (N,) mask of the slots just filled — or ``(fluid, None)``
        when no layer was placed (the same fluid object: the pair builder keeps its active index).
        """
        due = self.due(t)
        if due:
            live = alive.tolist()  # a host transfer only when a layer is due
            due = [e for e in due if live[self.specs[e].scene]]
        if not due:
            return fluid, None
        gap = self.clearance(fluid.x) if any(self.layers[e] > 0 for e in due) else [math.inf] * len(self.specs)
        placed = {}
        for e in due:
            sp = self.specs[e]
            if gap[e] < self.s * (1 - 1e-9):
                continue  # the last layer has not cleared the plane yet
            placed[e] = min(max(sp.velocity * (t - sp.due(self.layers[e])), 0.0), max(gap[e] - self.s, 0.0), self.s)
        if not placed:
            return fluid, None
        dev, dt = fluid.x.device, fluid.x.dtype
        E = len(self.specs)
        lt = torch.as_tensor(self.layers, dtype=torch.long, device=dev)
        emitting = torch.zeros(E, dtype=torch.bool, device=dev)
        off = torch.zeros(E, dtype=dt, device=dev)
        speed = torch.zeros(E, dtype=dt, device=dev)
        for e, o in placed.items():
            emitting[e], off[e], speed[e] = True, o, self.specs[e].velocity
        e = self.slot_emitter
        new_slot = emitting.index_select(0, e) & (self.slot_layer == lt.index_select(0, e))
        idx = self.slot[new_slot]
        es = e[new_slot]
        d = self.direction.index_select(0, es)
        x_new = self.parked_x.index_select(0, idx) + d * off.index_select(0, es).unsqueeze(1)
        K = fluid.v_phase.shape[1]
        v_new = (d * speed.index_select(0, es).unsqueeze(1)).unsqueeze(1).expand(-1, K, -1)
        for k in placed:
            self.layers[k] += 1
        newly = torch.zeros_like(fluid.active).index_fill(0, idx, True)
        self.active = fluid.active | newly
        fluid = fluid.replace(x=fluid.x.index_copy(0, idx, x_new), v_phase=fluid.v_phase.index_copy(0, idx, v_new),
                              alpha=fluid.alpha.index_copy(0, idx, self.parked_alpha.index_select(0, idx)),
                              active=self.active)
        return fluid, newly

    # ------------------------------------------------------------------ what was emitted
    def emitted_volume(self, num_scenes: int, num_phases: int, V0: float) -> np.ndarray:
        """(S, K) phase volumes placed so far, Σ V0 α_k over the emitted particles of each scene."""
        out = np.zeros((num_scenes, num_phases))
        for e, sp in enumerate(self.specs):
            out[sp.scene] += self.layers[e] * sp.points * V0 * sp.alpha
        return out
