"""The stability criteria of physics.md §B, checked on every step of every run, per scene, on the device.

A scene breaches a criterion when (codes in :data:`CRITERIA`):

1. ``finite``: any state value is not finite;
2. ``speed``: max |v_k| exceeds the bound: ``solver.stability.max_speed`` ('auto': 1.5 sqrt(2|g|H) + 1 m/s
   plus twice the largest initial fluid and wall speeds, H the domain's extent along g) or
   ``solver.max_speed``, whichever is smaller;

(with ``solver.stability.enabled: false`` only 1, 3 and ``solver.max_speed`` are checked: for states that
are deliberately not physical, such as the jittered boxes of the conservation tests)
3. ``domain``: a particle left the domain;
4. ``volume_mean``: the run average of mean_i (φ_i − 1)+ exceeds ``mean_volume_error`` (judged during the
   run after ``average_min_steps`` steps, and at its end; see the short-run rule below);
5. ``volume_max``: max_i φ_i − 1 exceeds ``max_volume_error`` after ``grace_steps`` steps;
6. ``pressure_cap``: more than ``capped_fraction`` of the steps hit ``solver.max_iterations`` (as 4);
7. ``energy``: the mechanical energy E = E_kin + E_pot exceeds E(0) plus the work W done on the fluid by
   moving walls plus the work W_in of the emitters (the kinetic and potential energy of every layer they
   placed, :meth:`StabilityMonitor.add_inflow`) plus a tolerance ``energy_tolerance`` · max(E_kin(0),
   E_pot(0), W, W_in') + ½ M v_floor² (W_in' the emitted kinetic energy plus m|g| times the emitted
   particles' height above the domain's lowest point; M the fluid's mass, growing with emission). E_kin
   counts every phase, Σ V0 Σ_k ½ α_k ρ_k |v_k|²; E_pot = −Σ m g·x with the body force g on *unwrapped*
   positions (so a periodic driving force is work, not a leak); E_pot(0) is taken from the lowest fluid
   particle along g. W is bounded above by ∫ |F_walls| max|v_b| dt with F_walls = dP/dt − M g, the part of
   the momentum change that neither gravity nor the (antisymmetric) inner forces explain;
8. ``conformation``: an SPD-safeguard clamp of C, or tr C ≥ ``max_trace``;
9. ``alpha``: some α outside [−tol, 1 + tol].

**The short-run rule** of the run averages (4 and 6). A run shorter than ``average_min_steps`` steps is judged
at its end as if the steps it lacks up to ``average_min_steps`` were clean: an average trips only when it exceeds
its bound *and* its sum exceeds bound × ``average_min_steps``. With the defaults (1 %, 100 steps) a short run may
have one capped pressure pass (a cold start's first step, which alone is 1/30 of a 30-step run) but not two; a
run of at least ``average_min_steps`` steps is judged by its plain average, as before (the second condition
follows from the first). Without it, one capped start-up step of ``configs/scenes/fig10_bonding_2d.yaml`` run
to t = 0.03 s (30 steps) read ``unstable: pressure_cap (0.0333 … vs 0.01)``, while the full run is ``ok``.
The other criteria are not averages: a breach of 1–3, 5 and 7–9 is a breach at any step count.

The monitor keeps no host copy: every figure is a device tensor of shape (S,), read once when a status or
verdict is asked for. In a batch with emitters every per-particle figure is taken over the active
particles only (``state.fluid.active``; :mod:`torchsph.emitter`).
"""
from __future__ import annotations

import math

import torch

from .neighbors import box_lengths, periodic_wrap
from .sph import scatter_sum

__all__ = ["CRITERIA", "StabilityMonitor"]

CRITERIA = ("ok", "finite", "speed", "domain", "volume_mean", "volume_max", "pressure_cap", "energy",
            "conformation", "alpha")
_UNITS = {"speed": "m/s", "energy": "J", "volume_mean": "", "volume_max": "", "pressure_cap": "", "domain": "m",
          "finite": "", "conformation": "", "alpha": ""}


def _smax(values, scene, S, init=-math.inf, active=None):
    """(S,) max of ``values`` (N,) per scene over the ``active`` particles (None: all); ``init`` where none."""
    if active is not None:
        values = torch.where(active, values, torch.full_like(values, init))
    out = torch.full((S,), init, dtype=values.dtype, device=values.device)
    return out.scatter_reduce(0, scene, values, reduce="amax")


def _ssum(values, scene, S):
    return scatter_sum(values, scene, S)


def _active(f, values):
    """``values`` (N, ...) with the rows of inactive emitter slots set to 0 (``f.active`` None: unchanged)."""
    if f.active is None:
        return values
    a = f.active.view((-1,) + (1,) * (values.dim() - 1))
    return torch.where(a, values, torch.zeros_like(values))


class StabilityMonitor:
    """Per-scene physics.md §B criteria of a :class:`~torchsph.simulate.Simulator` (module docstring)."""

    def __init__(self, sim):
        self.sim = sim
        st = sim.configs[0].solver.stability
        self.cfg = st
        self.enabled = st.enabled
        lay, p = sim.layout, sim.params
        S, dev = lay.num_scenes, sim.device
        self.S = S
        f = sim.state.fluid
        sc = f.scene
        dd = torch.float64
        g = p.gravity.to(dd)
        gnorm = torch.linalg.vector_norm(g, dim=1)
        ghat = torch.where(gnorm.unsqueeze(1) > 0, g / gnorm.clamp_min(1e-300).unsqueeze(1), torch.zeros_like(g))
        extent = (p.domain_max - p.domain_min).to(dd).abs()
        H = (extent * ghat.abs()).sum(1)
        v0 = _smax(torch.linalg.vector_norm(f.v_phase, dim=-1).amax(1).to(dd), sc, S, 0.0, f.active)
        emitters = getattr(sim, "emitters", None)
        if emitters is not None:  # an emitter's fluid starts at its velocity: an initial speed of its scene
            for sp in emitters.specs:
                v0[sp.scene] = max(float(v0[sp.scene]), sp.velocity)
        vwall = sim.walls.max_speed_per_scene(S).to(dev)
        cap = torch.full((S,), float(sim.configs[0].solver.max_speed), dtype=dd, device=dev)
        if not st.enabled:
            bound = cap
        elif st.max_speed == "auto":
            bound = 1.5 * torch.sqrt(2 * gnorm * H) + 1.0 + 2.0 * (v0 + vwall)
        else:
            bound = torch.full((S,), float(st.max_speed), dtype=dd, device=dev)
        self.speed_bound = torch.minimum(bound, cap)
        self.g, self.ghat, self.gnorm = g, ghat, gnorm
        # the domain's lowest point along g (the reference height of the emitted potential energy's scale)
        self.floor_depth = torch.maximum(p.domain_min.to(dd) * ghat, p.domain_max.to(dd) * ghat).sum(1)
        self.moving_walls = sim.walls.moving
        # the minimum image of a step's displacements on the periodic axes (None: no periodic axis)
        self._wrap = periodic_wrap(tuple(lay.periodic), box_lengths(lay.box_min, lay.box_max)) \
            if any(lay.periodic) else None
        # the fused path's one-pass figures (torchsph._ext): periodic axis mask and lengths
        self._fused = getattr(sim, "pair_backend", "reference") == "fused"
        self._periodic = (sum(1 << d for d, q in enumerate(lay.periodic) if q),
                          list(box_lengths(lay.box_min, lay.box_max)) if any(lay.periodic) else [0.0] * lay.dim)
        self.rebaseline(sim.state)
        # running figures
        self.steps = 0
        self.steps_t = torch.zeros((), dtype=dd, device=dev)  # the same count on the device, for compiled checks
        self._check_step = sim.fuser(StabilityMonitor._check_step)
        self.sum_mean_vol = torch.zeros(S, dtype=dd, device=dev)
        self.max_vol = torch.full((S,), -1.0, dtype=dd, device=dev)
        self.capped = torch.zeros(S, dtype=dd, device=dev)
        self.energy_ratio = torch.full((S,), -math.inf, dtype=dd, device=dev)
        self.max_trace = torch.zeros(S, dtype=dd, device=dev)
        self.alpha_range = (torch.full((S,), math.inf, dtype=dd, device=dev),
                            torch.full((S,), -math.inf, dtype=dd, device=dev))

    def rebaseline(self, state) -> None:
        """The energy reference E(0), E_pot(0), unwrapped positions and wall work from ``state`` (at start,
        and after a scripted change of the state: :meth:`torchsph.simulate.Simulator.set_fluid`)."""
        f, S, dd = state.fluid, self.S, torch.float64
        sc = f.scene
        self.x_u = f.x.to(dd).clone()
        m = self._mass(f)
        self.M = _ssum(m, sc, S)
        self.E0 = self._energy(f, self.x_u)
        along = (self.x_u * self.ghat[sc]).sum(1)  # height "down" along g
        low = _smax(along, sc, S, active=f.active)  # the lowest (active) particle along g
        ep_ref = _ssum(_active(f, m * self.gnorm[sc] * (low[sc] - along)), sc, S)
        ek0 = _ssum(self.phase_kinetic_energy(f), sc, S)
        self.E_scale = torch.maximum(ek0, ep_ref)
        self.E_floor = 0.5 * self.M * self.cfg.energy_floor_speed ** 2
        self.P = self._momentum(f)
        self.W = torch.zeros(S, dtype=dd, device=f.x.device)
        self.W_in = torch.zeros(S, dtype=dd, device=f.x.device)  # the emitters' work (their layers' energy)
        self.W_in_scale = torch.zeros(S, dtype=dd, device=f.x.device)  # its kinetic part + m|g| × height

    def add_inflow(self, newly, fluid) -> None:
        """The layers an emitter just placed (``newly``: (N,) bool): their mass, momentum and energy enter the
        budget — W_in += their E_kin + E_pot (the work of the emitter on the system), M and the momentum
        reference grow (so the walls' work estimate does not count the inflow), their unwrapped positions
        start where they are placed."""
        S, dd, sc = self.S, torch.float64, fluid.scene
        w = newly.to(dd)
        self.x_u = torch.where(newly.unsqueeze(1), fluid.x.to(dd), self.x_u)
        V0, rho = self.sim.layout.V0, self.sim.params.rho0[sc]
        m = V0 * (fluid.alpha * rho).sum(1).double() * w
        ek = (0.5 * V0 * fluid.alpha * rho * (fluid.v_phase * fluid.v_phase).sum(-1)).sum(1).double() * w
        ep = -(m * (self.g[sc] * self.x_u).sum(1))
        height = (self.floor_depth[sc] - (self.x_u * self.ghat[sc]).sum(1)).clamp_min(0.0)
        self.W_in = self.W_in + _ssum(ek + ep, sc, S)
        self.W_in_scale = self.W_in_scale + _ssum(ek + m * self.gnorm[sc] * height, sc, S)
        self.M = self.M + _ssum(m, sc, S)
        self.E_floor = 0.5 * self.M * self.cfg.energy_floor_speed ** 2
        p = (V0 * (fluid.alpha * rho).unsqueeze(-1) * fluid.v_phase).sum(1).double() * w.unsqueeze(1)
        self.P = self.P + _ssum(p, sc, S)

    def add_work(self, before, after) -> None:
        """A prescribed change of phase velocities from ``before`` to ``after`` (an emitter's nozzle,
        :meth:`torchsph.emitter.Emitters.nozzle`; the particles it did not touch are identical in both): the
        kinetic energy and the momentum it adds (or removes) are work done on the system, W_in += ΔE_kin and
        P += Δp."""
        S, sc = self.S, after.scene
        dek = self.phase_kinetic_energy(after) - self.phase_kinetic_energy(before)
        self.W_in = self.W_in + _ssum(dek, sc, S)
        self.W_in_scale = self.W_in_scale + _ssum(dek.abs(), sc, S)
        self.P = self.P + self._momentum(after) - self._momentum(before)

    # ------------------------------------------------------------------ energy and momentum
    def _mass(self, f):
        return _active(f, self.sim.layout.V0 * (f.alpha * self.sim.params.rho0[f.scene]).sum(1).double())

    def phase_kinetic_energy(self, f):
        """(N,) kinetic energy of the *phases* per particle, V0 Σ_k ½ α_k ρ_k |v_k|² (J): the E_kin of the energy
        criterion (7), drift motion included. Not the trajectory files' ``kinetic_energy`` diagnostic, which is
        the mixture's Σ ½ m |v̄|² (:func:`torchsph.frames.mixture_kinetic_energy`), smaller by the drift's share."""
        rho = self.sim.params.rho0[f.scene]
        return _active(f, (0.5 * self.sim.layout.V0 * f.alpha * rho * (f.v_phase * f.v_phase).sum(-1)).sum(1).double())

    def _energy(self, f, x_u):
        """(S,) mechanical energy E = E_kin + E_pot of criterion 7, E_kin that of the phases
        (:meth:`phase_kinetic_energy`)."""
        S, sc = self.S, f.scene
        ep = -(self._mass(f) * (self.g[sc] * x_u).sum(1))
        return _ssum(self.phase_kinetic_energy(f) + ep, sc, S)

    def _momentum(self, f):
        rho = self.sim.params.rho0[f.scene]
        p = (self.sim.layout.V0 * (f.alpha * rho).unsqueeze(-1) * f.v_phase).sum(1).double()
        return _ssum(_active(f, p), f.scene, self.S)

    # ------------------------------------------------------------------ one step
    def check(self, old, new, info, dt: float):
        """(code, value, bound), each (S,), of the first criterion each scene breaches this step (code 0: none)."""
        self.steps += 1
        return self._check_step(self, old, new, info, torch.tensor(dt, dtype=torch.float64, device=self.steps_t.device))

    def _check_step(self, old, new, info, dt: torch.Tensor):
        """:meth:`check` on the device (dt a 0-d tensor): compiled with the step's phases (no Python number
        that changes from step to step reaches it)."""
        S, cfg = self.S, self.cfg
        dd = torch.float64
        self.steps_t = self.steps_t + 1
        fig = self._particle_figures(old, new)
        speed = fig["speed"]
        zero = torch.zeros(S, dtype=dd, device=speed.device)
        codes, values, bounds = [], [], []

        def crit(name, bad, value, bound):
            codes.append(torch.where(bad, CRITERIA.index(name), 0))
            values.append(value.to(dd))
            bounds.append(torch.as_tensor(bound, dtype=dd, device=speed.device).expand(S))

        crit("finite", fig["nonfinite"], zero, 0.0)
        crit("speed", speed > self.speed_bound, speed, self.speed_bound)
        crit("domain", fig["outside"] > 0, fig["outside"], 0.0)
        if self.enabled:
            n = self.steps_t
            self.sum_mean_vol = self.sum_mean_vol + info.mean_volume_error.to(dd)
            mean_vol = self.sum_mean_vol / n
            self.max_vol = torch.where(n > cfg.grace_steps, torch.maximum(self.max_vol, info.max_volume_error.to(dd)),
                                       self.max_vol)
            cap = info.inc.capped.to(dd)
            if info.div is not None:
                cap = torch.maximum(cap, info.div.capped.to(dd))
            self.capped = self.capped + cap
            judged = n >= cfg.average_min_steps
            crit("volume_mean", (mean_vol > cfg.mean_volume_error) & judged, mean_vol, cfg.mean_volume_error)
            crit("volume_max", self.max_vol > cfg.max_volume_error, self.max_vol, cfg.max_volume_error)
            frac = self.capped / n
            crit("pressure_cap", (frac > cfg.capped_fraction) & judged, frac, cfg.capped_fraction)
            excess, tol = self._energy_excess(fig, new, dt)
            crit("energy", excess > tol, excess, tol)
            tr = fig["trace"]
            self.max_trace = torch.maximum(self.max_trace, tr)
            clamps = info.clamps.to(dd)
            crit("conformation", (clamps > 0) | (tr >= cfg.max_trace), torch.where(clamps > 0, clamps, tr),
                 torch.where(clamps > 0, zero, torch.full_like(zero, cfg.max_trace)))
            lo, hi = fig["alpha_min"], fig["alpha_max"]
            self.alpha_range = (torch.minimum(self.alpha_range[0], lo), torch.maximum(self.alpha_range[1], hi))
            dev_a = torch.maximum(-lo, hi - 1.0)
            crit("alpha", dev_a > cfg.alpha_tolerance, dev_a, cfg.alpha_tolerance)
        return _first(codes, values, bounds)

    def _particle_figures(self, old, new) -> dict:
        """The per-scene reductions over the particles of a step, (S,) float64 each: ``nonfinite`` (bool),
        ``speed`` (max |v_k|), ``outside`` (the farthest distance outside the domain); with the criteria enabled
        also ``trace`` (max tr C), ``alpha_min``, ``alpha_max``, ``energy`` (E on the unwrapped positions, which it
        advances) and, with moving walls, ``momentum`` (S, D). One C++ pass on the fused path (torchsph._ext),
        which has no mask: a batch with an emitter (``f.active``: its inactive slots enter no figure) takes the
        masked PyTorch code below on either path."""
        S, f = self.S, new.fluid
        sc = f.scene
        dd = torch.float64
        act = f.active
        if self._fused and act is None:
            from ._ext.ops import OPS

            p, lay = self.sim.params, self.sim.layout
            x_u, red, mom = OPS.stability_figures(f.x, old.fluid.x, self.x_u, f.v_phase, f.alpha, f.C, sc, p.rho0,
                                                  self.g, p.domain_min, p.domain_max, float(lay.V0), S,
                                                  self._periodic[0], self._periodic[1])
            out = {"nonfinite": red[:, 0] > 0, "speed": red[:, 1], "outside": red[:, 2]}
            if self.enabled:
                self.x_u = x_u
                out.update(energy=red[:, 3], trace=red[:, 4], alpha_min=red[:, 5], alpha_max=red[:, 6],
                           momentum=mom)
            return out
        finite = torch.isfinite(f.x).all(1) & torch.isfinite(f.v_phase).flatten(1).all(1) & \
            torch.isfinite(f.alpha).all(1) & torch.isfinite(f.C).flatten(1).all(1)
        out = {"nonfinite": _ssum(_active(f, (~finite).to(dd)), sc, S) > 0,
               "speed": _smax(torch.linalg.vector_norm(f.v_phase, dim=-1).amax(1).to(dd), sc, S, 0.0, act)}
        p = self.sim.params
        out_by = torch.maximum((p.domain_min[sc] - f.x).amax(1), (f.x - p.domain_max[sc]).amax(1)).to(dd)
        out["outside"] = _smax(out_by, sc, S, active=act)
        if self.enabled:
            dx = (f.x - old.fluid.x).double()
            if self._wrap is not None:
                dx = self._wrap(dx)
            self.x_u = self.x_u + dx
            if self.moving_walls:
                out["momentum"] = self._momentum(f)
            out["energy"] = self._energy(f, self.x_u)
            out["trace"] = _smax(f.C.diagonal(dim1=-2, dim2=-1).sum(-1).to(dd), sc, S, 0.0, act)
            out["alpha_min"] = -_smax(-f.alpha.amin(1).to(dd), sc, S, active=act)
            out["alpha_max"] = _smax(f.alpha.amax(1).to(dd), sc, S, active=act)
        return out

    def _energy_excess(self, fig, new, dt):
        """E(t) − E(0) − W and its tolerance (criterion 7), (S,) each, from the step's figures
        (:meth:`_particle_figures`: E on the unwrapped positions, the momentum)."""
        if self.moving_walls:
            P = fig["momentum"]
            F = (P - self.P) / dt - self.M.unsqueeze(1) * self.g
            self.P = P
            w = self.sim.walls
            vb = torch.zeros(self.S, dtype=torch.float64, device=P.device)
            if w.num:
                vb = _smax(torch.linalg.vector_norm(new.boundary.v, dim=1).double(), w.scene, self.S, 0.0)
            self.W = self.W + torch.linalg.vector_norm(F, dim=1) * vb * dt
        excess = fig["energy"] - self.E0 - self.W - self.W_in
        scale = torch.maximum(torch.maximum(self.E_scale, self.W), self.W_in_scale)
        self.energy_ratio = torch.maximum(self.energy_ratio, excess / torch.maximum(scale, self.E_floor).clamp_min(1e-300))
        return excess, self.cfg.energy_tolerance * scale + self.E_floor

    # ------------------------------------------------------------------ the end of a run
    def final(self):
        """(code, value, bound) of the run averages judged at the end (volume_mean, pressure_cap)."""
        S, cfg = self.S, self.cfg
        dd = torch.float64
        dev = self.sum_mean_vol.device
        if not self.enabled or self.steps == 0:
            z = torch.zeros(S, dtype=torch.long, device=dev)
            return z, z.to(dd), z.to(dd)
        mean_vol = self.sum_mean_vol / self.steps
        frac = self.capped / self.steps
        codes = [torch.where(_average_breached(mean_vol, self.sum_mean_vol, cfg.mean_volume_error, cfg.average_min_steps),
                             CRITERIA.index("volume_mean"), 0),
                 torch.where(_average_breached(frac, self.capped, cfg.capped_fraction, cfg.average_min_steps),
                             CRITERIA.index("pressure_cap"), 0)]
        values = [mean_vol, frac]
        bounds = [torch.full((S,), cfg.mean_volume_error, dtype=dd, device=dev),
                  torch.full((S,), cfg.capped_fraction, dtype=dd, device=dev)]
        return _first(codes, values, bounds)

    def figures(self) -> list[dict]:
        """Per-scene verdict figures: max φ − 1, mean volume error, capped-step share, energy ratio
        ((E − E(0) − W) / max(E_kin(0), E_pot(0), W)), max tr C, α range."""
        n = max(self.steps, 1)
        h = {k: v.detach().cpu().tolist() for k, v in (
            ("max_volume_error", self.max_vol), ("mean_volume_error", self.sum_mean_vol / n),
            ("capped_fraction", self.capped / n), ("energy_ratio", self.energy_ratio),
            ("max_trace_C", self.max_trace), ("alpha_min", self.alpha_range[0]), ("alpha_max", self.alpha_range[1]))}
        return [{k: v[s] for k, v in h.items()} for s in range(self.S)]


def _average_breached(average, total, bound: float, min_steps: int):
    """The short-run rule of a run average (module docstring): above ``bound``, and its ``total`` over the run above
    ``bound`` × ``min_steps`` (the average over at least ``min_steps`` steps, missing steps counted clean)."""
    return (average > bound) & (total > bound * min_steps)


def _first(codes, values, bounds):
    """Per scene, the first criterion (in list order) with a nonzero code, its value and bound."""
    C = torch.stack(codes)
    V = torch.stack(values)
    B = torch.stack(bounds)
    hit = C > 0
    first = torch.where(hit.any(0), hit.to(torch.int8).argmax(0), 0)
    idx = first.unsqueeze(0)
    return C.gather(0, idx)[0], V.gather(0, idx)[0], B.gather(0, idx)[0]


def describe(code: int, value: float, bound: float) -> str:
    """``<criterion> (<value> vs <bound>)`` for a status line."""
    name = CRITERIA[code]
    if name == "finite":
        return "finite (non-finite state)"
    if name == "domain":
        return f"domain (a particle {value:.3g} m outside)"
    if name == "conformation" and bound == 0:
        return f"conformation ({int(value)} SPD clamps of C vs 0)"
    if name == "pressure_cap":
        return f"pressure_cap ({value:.3g} of the steps at solver.max_iterations vs {bound:.3g})"
    unit = _UNITS.get(name, "")
    u = f" {unit}" if unit else ""
    return f"{name} ({value:.4g}{u} vs {bound:.4g}{u})"
