"""What a frame of a run holds: per-scene particle arrays and per-scene diagnostics (:mod:`torchsph.schema`).

:class:`FrameDiagnostics` accumulates the steps of a frame on the device (no host sync per step) and
:meth:`~FrameDiagnostics.collect` turns them into one dict per scene with one host transfer;
:func:`frame_arrays` cuts the batch's state into per-scene arrays (fluid first, then walls).
"""
from __future__ import annotations

import numpy as np
import torch

from .sph import scatter_sum

__all__ = ["FrameDiagnostics", "mixture_kinetic_energy", "frame_arrays", "particle_types", "frame_particle_types"]


def mixture_kinetic_energy(m: torch.Tensor, v: torch.Tensor, scene: torch.Tensor, num_scenes: int) -> torch.Tensor:
    """(S,) kinetic energy of the *mixture* motion, Σ_i ½ m_i |v̄_i|² (J, per unit depth in 2D), from the particle
    masses m_i = V0 Σ_k α_k ρ_k and mixture velocities v̄: the ``kinetic_energy`` diagnostic of trajectory files.

    Not the energy of the phases, Σ_i V0 Σ_k ½ α_k ρ_k |v_k|², which also counts the drift motion and which the
    energy criterion of the stability monitor uses (:meth:`torchsph.stability.StabilityMonitor.phase_kinetic_energy`).
    """
    return scatter_sum(0.5 * m * (v * v).sum(1), scene, num_scenes)


class FrameDiagnostics:
    """Per-scene figures of the steps since the last frame (names: :data:`torchsph.schema.DIAGNOSTICS`)."""

    def __init__(self, num_scenes: int, device, fuse=None):
        self.S, self.device = num_scenes, device
        self._add = fuse(FrameDiagnostics._add_tensors) if fuse is not None else FrameDiagnostics._add_tensors
        self.reset()

    def reset(self) -> None:
        S, dev = self.S, self.device

        def z():
            return torch.zeros(S, dtype=torch.float64, device=dev)
        self.steps = 0
        self.pressure_iterations, self.divergence_iterations, self.mean_volume_error = z(), z(), z()
        self.max_volume_error = torch.full((S,), -1.0, dtype=torch.float64, device=dev)
        self.pressure_capped, self.alpha_guard_max, self.limited_fraction = z(), z(), z()
        self.conformation_clamps, self.viscosity_iterations = z(), z()
        self.conformation_iterations, self.conformation_residual = z(), z()
        self.dt_sum, self.dt_min, self.dt_limit = 0.0, float("inf"), -1

    def add(self, info, dt: float = 0.0, bound: str | None = None) -> None:
        """One step's :class:`~torchsph.methods.StepInfo`, its dt and the limit that set it."""
        from .schema import DT_LIMITS

        self.steps += 1
        self.dt_sum += float(dt)
        if dt < self.dt_min:
            self.dt_min = float(dt)
            self.dt_limit = DT_LIMITS.index(bound) if bound in DT_LIMITS else -1
        self._add(self, info)

    def _add_tensors(self, info) -> None:
        """The device part of :meth:`add` (compiled with the step's phases when the run compiles)."""
        self.pressure_iterations += info.inc.iterations.double()
        if info.div is not None:
            self.divergence_iterations += info.div.iterations.double()
        self.mean_volume_error += info.mean_volume_error.double()
        self.max_volume_error = torch.maximum(self.max_volume_error, info.max_volume_error.double())
        self.pressure_capped += info.inc.capped.double()
        self.conformation_clamps += info.clamps.double()
        if info.viscosity_iterations is not None:
            self.viscosity_iterations += info.viscosity_iterations.double()
        if info.conformation_iterations is not None:
            self.conformation_iterations += info.conformation_iterations.double()
            self.conformation_residual = torch.maximum(self.conformation_residual,
                                                       info.conformation_residual.double())
        tr = info.transport
        if tr is not None:  # transport figures are batch-wide scalars (one tensor op, no sync)
            self.alpha_guard_max = torch.maximum(self.alpha_guard_max, tr.max_guard_correction.double())
            self.limited_fraction += tr.frac_limited.double()

    def collect(self, sim) -> list[dict]:
        """One dict per scene for the frame just finished (one host transfer), then :meth:`reset`."""
        f = sim.state.fluid
        S, sc, V0 = self.S, f.scene, sim.layout.V0
        m = torch.einsum("nk,nk->n", f.alpha, sim.params.rho0[sc]) * V0
        v = f.v
        alpha = f.alpha
        if f.active is not None:  # the emitters' inactive slots: in no figure
            m = torch.where(f.active, m, torch.zeros_like(m))
            v = torch.where(f.active.unsqueeze(1), v, torch.zeros_like(v))
            alpha = torch.where(f.active.unsqueeze(1), alpha, torch.zeros_like(alpha))
        n = max(self.steps, 1)
        stats = {
            "time": torch.full((S,), sim.state.t, dtype=torch.float64),
            "mean_volume_error": self.mean_volume_error / n,
            "max_volume_error": self.max_volume_error,
            "pressure_iterations": self.pressure_iterations / n,
            "divergence_iterations": self.divergence_iterations / n,
            "pressure_capped_steps": self.pressure_capped,
            "alpha_guard_max": self.alpha_guard_max,
            "limited_fraction": self.limited_fraction / n,
            "conformation_clamps": self.conformation_clamps,
            "viscosity_iterations": self.viscosity_iterations / n,
            "conformation_iterations": self.conformation_iterations / n,
            "conformation_residual": self.conformation_residual,
            "dt": torch.full((S,), self.dt_sum / n if self.steps else 0.0, dtype=torch.float64),
            "dt_min": torch.full((S,), self.dt_min if self.steps else 0.0, dtype=torch.float64),
            "dt_limit": torch.full((S,), float(self.dt_limit), dtype=torch.float64),
            "kinetic_energy": mixture_kinetic_energy(m, v, sc, S),
            "max_speed": torch.zeros(S, dtype=v.dtype, device=v.device).scatter_reduce(
                0, sc, torch.linalg.vector_norm(v, dim=1), reduce="amax"),
        }
        emitters = getattr(sim, "emitters", None)
        if emitters is not None:
            stats["fluid_particles"] = scatter_sum(f.active.double(), sc, S)
        host = {k: t.detach().double().cpu().numpy() for k, t in stats.items()}
        pv = scatter_sum(V0 * alpha, sc, S).detach().double().cpu().numpy()
        ev = emitters.emitted_volume(S, alpha.shape[1], V0) if emitters is not None else None
        out = []
        for s in range(S):
            d = {k: float(val[s]) for k, val in host.items()}
            d["phase_volume"] = pv[s]
            if ev is not None:
                d["emitted_volume"] = ev[s]
            out.append(d)
        self.reset()
        return out


def frame_arrays(state, layout, fields: tuple, values) -> list[dict]:
    """Per-scene numpy arrays of ``state``: position, velocity (v̄), alpha, and the method's optional
    ``fields`` (conformation from the state; viscosity and drag from ``values = (viscosity, drag)``).
    Fluid particles first, then the scene's walls (α 0, C = I, viscosity and drag 0). The rows of the
    emitters' inactive slots are padding: NaN positions, every other field 0 (:mod:`torchsph.emitter`)."""
    f, bd = state.fluid, state.boundary
    x = f.x.detach().cpu().float().numpy()
    v = f.v.detach().cpu().float().numpy()
    al = f.alpha.detach().cpu().float().numpy()
    off = None if f.active is None else ~f.active.cpu().numpy()
    xb = bd.x.detach().cpu().float().numpy()
    vb = bd.v.detach().cpu().float().numpy()
    K, D = layout.num_phases, layout.dim
    extra = {}
    if "conformation" in fields:
        extra["conformation"] = f.C.detach().cpu().float().numpy()
    if values is not None:
        for k, val in zip(("viscosity", "drag"), values):
            if k in fields:
                extra[k] = val.detach().cpu().float().numpy()
    if off is not None and off.any():  # copies: the arrays may share memory with the state's tensors
        x, v, al = x.copy(), v.copy(), al.copy()
        x[off] = np.nan
        v[off] = al[off] = 0.0
        for k in extra:
            extra[k] = extra[k].copy()
            extra[k][off] = 0.0
    out = []
    fo = bo = 0
    for s in range(layout.num_scenes):
        nf, nb = layout.fluid_counts[s], layout.boundary_counts[s]
        d = {
            "position": np.concatenate([x[fo:fo + nf], xb[bo:bo + nb]]),
            "velocity": np.concatenate([v[fo:fo + nf], vb[bo:bo + nb]]),
            "alpha": np.concatenate([al[fo:fo + nf], np.zeros((nb, K), np.float32)]),
        }
        if "conformation" in extra:
            d["conformation"] = np.concatenate([extra["conformation"][fo:fo + nf],
                                                np.broadcast_to(np.eye(D, dtype=np.float32), (nb, D, D))])
        for k in ("viscosity", "drag"):
            if k in extra:
                d[k] = np.concatenate([extra[k][fo:fo + nf], np.zeros(nb, np.float32)])
        out.append(d)
        fo += nf
        bo += nb
    return out


def particle_types(layout, walls) -> list[np.ndarray]:
    """Per-scene (N,) particle types: 0 fluid (an emitter's slots too: their type once placed), then the walls'
    1 (static) or 2 (moving)."""
    pt = walls.ptype.cpu().numpy()
    out = []
    bo = 0
    for s in range(layout.num_scenes):
        nf, nb = layout.fluid_counts[s], layout.boundary_counts[s]
        out.append(np.concatenate([np.zeros(nf, np.int8), pt[bo:bo + nb].astype(np.int8)]))
        bo += nb
    return out


def frame_particle_types(static: list[np.ndarray], active, layout) -> list[np.ndarray]:
    """Per-scene (N,) particle types of the current frame: the ``static`` ones, −1 (padding) on the rows of the
    emitters' inactive slots (``active``: (N_fluid,) bool of the batch)."""
    act = active.cpu().numpy()
    out, fo = [], 0
    for s, pt in enumerate(static):
        nf = layout.fluid_counts[s]
        t = pt.copy()
        t[:nf][~act[fo:fo + nf]] = -1
        out.append(t)
        fo += nf
    return out
