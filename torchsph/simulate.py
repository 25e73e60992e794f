"""The driver: neighbours, time stepping, boundaries, failure detection, frames and output.

Physics lives in the method step functions (:mod:`torchsph.methods`); this module owns what
happens around them. A scene that fails (non-finite state, runaway speed, a particle leaving
the domain) is frozen at its last good state and marked with the reason and time while the
other scenes of the batch go on — never dropped silently.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from . import methods as _methods  # noqa: F401  (registers the methods)
from .kernels import cubic_spline
from .kernels import cubic_spline_grad
from .neighbors import NeighborList, default_backend, minimum_image, radius_pairs
from .pressure import PairOperator, dfsph_factor, volume_ratio
from .scene import Batch, build_batch
from .schema import lattice_offsets
from .sph import make_pairs, scatter_sum

__all__ = ["Simulator", "Geometry", "simulate", "RunResult"]


@dataclass
class Geometry:
    """Everything computed once per step at x^n and shared by the sub-steps."""

    ff: object
    fb: object
    op: PairOperator
    phi: torch.Tensor
    n_neighbors: torch.Tensor
    rho: torch.Tensor
    A: torch.Tensor
    A_min: torch.Tensor
    scene: torch.Tensor
    counts: torch.Tensor
    W0: float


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
        configs: resolved scene configurations (``config.load_config``), all sharing ``dim``,
            particle radius, method, ``dt``, ``frame_dt`` and ``t_end``.
        device, dtype: where and in which precision to simulate.
    """

    def __init__(self, configs: list[dict], device="cpu", dtype=torch.float32, batch: Batch | None = None):
        self.device = torch.device(device)
        self.dtype = dtype
        c0 = configs[0]
        self.configs = configs
        self.method_name = c0.method
        self.step_fn = _methods.get_method(self.method_name)
        nb = c0.neighbors
        self.backend = default_backend(self.device) if nb.backend == "auto" else nb.backend
        if batch is None:
            batch = build_batch(configs, device=self.device, dtype=dtype,
                                pair_fn=lambda x, r, grp: radius_pairs(x, r, grp, backend=self.backend))
        self.batch = batch
        self.num_scenes = batch.num_scenes
        self.solver_cfg = c0.solver
        b = batch
        periodic = b.periodic if any(b.periodic) else None
        self.skin = nb.skin * b.h
        self.nlist = NeighborList(b.h, skin=self.skin, backend=self.backend, periodic=periodic,
                                  box_min=b.box_min if periodic else None, box_max=b.box_max if periodic else None)
        self._cand = None
        self._wrap = (lambda dx: minimum_image(dx, b.periodic, b.box_min, b.box_max)) if periodic else None
        self.W0 = float(cubic_spline(torch.zeros((), dtype=torch.float64), b.h, b.dim))
        self.counts = torch.tensor(b.fluid_counts, device=self.device, dtype=dtype).clamp_min(1)
        self.alive = torch.ones(self.num_scenes, dtype=torch.bool, device=self.device)
        self.fail_time = torch.full((self.num_scenes,), -1.0, dtype=torch.float64, device=self.device)
        self.fail_code = torch.zeros(self.num_scenes, dtype=torch.long, device=self.device)
        self.max_speed_allowed = float(c0.solver.max_speed)
        self.steps = 0
        # A_ref: geometric part of the factor for a full interior lattice particle (PHYSICS Step 1.6)
        self.A_ref_geom = _lattice_factor(b.s, b.h, b.dim, b.V0)
        self._acc = None
        self.reset_frame_stats()
        if self.method_name == "ours":
            self._material_warnings()

    def _material_warnings(self) -> None:
        """Config-time warnings of PHYSICS A5 (eq. 31 thinning where it should thicken) and §3.3b
        (solvent viscosity too small against the polymer viscosity: checkerboard modes)."""
        import warnings

        from .rheology import thickening_warning

        b = self.batch
        p = b.params
        sc = b.fluid.scene
        a2 = b.fluid.alpha[:, 1].double().cpu()
        sc_cpu = sc.cpu()
        m = p.material

        def pc(t):
            return t.double().cpu()[sc_cpu]
        msg = thickening_warning(pc(m.eta0), pc(m.eta_max), pc(m.alpha0), pc(m.kappa_n), pc(m.kappa_delta), alpha2=a2)
        if msg:
            warnings.warn(msg, stacklevel=3)
        eta_f = p.phase_viscosity[:, 0].double().cpu()
        eta_p = p.material.eta0.double().cpu()
        low = (eta_f < 1e-3 * eta_p)
        if bool(low.any()):
            s = int(torch.nonzero(low)[0])
            warnings.warn(f"scene {self.configs[s].name}: solvent viscosity phases[0].viscosity = {float(eta_f[s]):g} "
                          f"Pa s is below 1e-3 x eta0 = {float(eta_p[s]):g} Pa s; the polymer stress alone leaves "
                          "checkerboard modes undamped (PHYSICS §3.3b)", stacklevel=3)

    # ---------------------------------------------------------------- geometry
    def _candidates(self, x_all: torch.Tensor, s_all: torch.Tensor, N: int):
        """Fluid–fluid and fluid–boundary candidate pairs within h + skin (Verlet list, DESIGN §3).

        :class:`~torchsph.neighbors.NeighborList` decides when to rebuild (a particle — fluid or
        moving wall — moved more than skin/2; one host sync per step); at a rebuild the candidates
        are split once into fluid–fluid and fluid–wall lists and boundary rows are dropped.
        """
        ci, cj, rebuilt = self.nlist.candidates(x_all, s_all)
        if rebuilt or self._cand is None:
            keep = torch.nonzero(ci < N).squeeze(1)
            i, j = ci.index_select(0, keep), cj.index_select(0, keep)
            isf = j < N
            self._cand = {"ff": (i[isf], j[isf]), "fb": (i[~isf], j[~isf] - N)}
        return self._cand

    def geometry(self) -> Geometry:
        """Pairs at x^n, φ, neighbour counts, ρ̄ and the factor (Step 1 items 1, 2 and 6)."""
        b = self.batch
        f, bd = b.fluid, b.boundary
        N = f.x.shape[0]
        x_all = torch.cat([f.x, bd.x]) if bd.num else f.x
        s_all = torch.cat([f.scene, bd.scene]) if bd.num else f.scene
        cand = self._candidates(x_all, s_all, N)
        cut = b.h if self.skin > 0 else None  # candidates within h + skin: keep the pairs within h
        ff = make_pairs(*cand["ff"], f.x, f.x, N, b.h, b.dim, self._wrap, cut)
        fb = make_pairs(*cand["fb"], f.x, bd.x, N, b.h, b.dim, self._wrap, cut) if bd.num else None
        op = PairOperator(ff, fb, b.V0, bd.volume if bd.num else None)
        phi = volume_ratio(ff, fb, b.V0, bd.volume if bd.num else None, self.W0)
        nn = torch.bincount(ff.i, minlength=N)
        if fb is not None:
            nn = nn + torch.bincount(fb.i, minlength=N)
        rho = torch.einsum("nk,nk->n", f.alpha, b.params.rho0[f.scene])
        A = dfsph_factor(op, rho, torch.ones_like(rho))
        A_min = 1e-6 * self.A_ref_geom / (rho * b.V0)
        return Geometry(ff=ff, fb=fb, op=op, phi=phi, n_neighbors=nn, rho=rho, A=A, A_min=A_min, scene=f.scene,
                        counts=self.counts, W0=self.W0)

    # ---------------------------------------------------------------- time step
    def stable_dt(self) -> float:
        """dt from the config, or the CFL step (PHYSICS §B.1–2), shared by the batch."""
        c0 = self.configs[0]
        if c0.dt != "cfl":
            return float(c0.dt)
        vmax = float(torch.linalg.vector_norm(self.batch.fluid.v_phase, dim=-1).max()) if self.batch.fluid.x.numel() else 0.0
        s = self.batch.s
        dt = c0.dt_max
        if vmax > 0:
            dt = min(dt, c0.cfl_factor * s / vmax)
        if self.method_name == "dfsph_ev":
            p = self.batch.params
            eta = p.viscosity.eta
            if p.viscosity.model == "cross":
                eta = torch.maximum(p.viscosity.eta_zero, p.viscosity.eta_inf)
            nu = float((eta / p.rho0.min(dim=1).values).max())
            if nu > 0:
                coef = 0.153 if self.batch.dim == 2 else 0.140
                if self.solver_cfg.visc_operator == "morris":
                    coef = 0.381 if self.batch.dim == 2 else 0.344
                dt = min(dt, 0.8 * coef * s * s / nu)
        return max(dt, c0.dt_min)

    def step(self, dt: float):
        """Advance every live scene by dt; failed scenes stay frozen."""
        b = self.batch
        f = b.fluid
        old = (f.x, f.v_phase, f.alpha, f.C)
        g = self.geometry()
        info = self.step_fn(self, g, dt)
        # Step 6: positions (with the Step-5 v̄ when the method transported α already)
        f.x = f.x + dt * (info.v_move if info.v_move is not None else f.v)
        if any(b.periodic):
            f.x = _wrap_positions(f.x, b.periodic, b.box_min, b.box_max)
        b.t += dt
        self.steps += 1
        if b.boundary.moving:
            b.boundary.move_to(b.t)
            if any(b.periodic):
                b.boundary.x = _wrap_positions(b.boundary.x, b.periodic, b.box_min, b.box_max)
        self._check(old, b.t)
        self._accumulate(info, g)
        return info

    def _check(self, old, t: float) -> None:
        """Per-scene failure flags, no host sync: 1 non-finite, 2 runaway speed, 3 left the domain."""
        b = self.batch
        f = b.fluid
        S = self.num_scenes
        sc = f.scene
        finite = torch.isfinite(f.x).all(1) & torch.isfinite(f.v_phase).flatten(1).all(1) & \
            torch.isfinite(f.alpha).all(1) & torch.isfinite(f.C).flatten(1).all(1)
        speed = torch.linalg.vector_norm(f.v_phase, dim=-1).amax(1)
        dmin = b.params.domain_min[sc]
        dmax = b.params.domain_max[sc]
        outside = ((f.x < dmin) | (f.x > dmax)).any(1)
        code = torch.where(~finite, 1, torch.where(speed > self.max_speed_allowed, 2, torch.where(outside, 3, 0)))
        worst = torch.zeros(S, dtype=torch.long, device=self.device).scatter_reduce(0, sc, code, reduce="amax")
        newly = (worst > 0) & self.alive
        self.fail_code = torch.where(newly, worst, self.fail_code)
        self.fail_time = torch.where(newly, torch.full_like(self.fail_time, t), self.fail_time)
        self.alive = self.alive & ~newly
        dead = ~self.alive[sc]
        f.x = torch.where(dead.unsqueeze(1), old[0], f.x)
        f.v_phase = torch.where(dead.view(-1, 1, 1), torch.zeros_like(old[1]), f.v_phase)
        f.alpha = torch.where(dead.unsqueeze(1), old[2], f.alpha)
        f.C = torch.where(dead.view(-1, 1, 1), old[3], f.C)

    # ---------------------------------------------------------------- diagnostics
    def reset_frame_stats(self):
        S = self.num_scenes
        z = lambda: torch.zeros(S, dtype=torch.float64, device=self.device)  # noqa: E731
        self._acc = {"steps": 0, "pressure_iterations": z(), "divergence_iterations": z(),
                     "mean_volume_error": z(), "max_volume_error": torch.full((S,), -1.0, dtype=torch.float64,
                                                                               device=self.device),
                     "pressure_capped": z(), "alpha_guard_max": z(), "limited_fraction": z(),
                     "conformation_clamps": z(), "viscosity_iterations": z()}

    def _accumulate(self, info, g):
        a = self._acc
        a["steps"] += 1
        a["pressure_iterations"] += info.inc.iterations.double()
        if info.div is not None:
            a["divergence_iterations"] += info.div.iterations.double()
        a["mean_volume_error"] += info.mean_volume_error.double()
        a["max_volume_error"] = torch.maximum(a["max_volume_error"], info.max_volume_error.double())
        a["pressure_capped"] += info.inc.capped.double()
        if info.viscosity_iterations is not None:
            a["viscosity_iterations"] += info.viscosity_iterations.double()
        ex = info.extra
        if ex:
            self.batch.extra["viscosity"] = ex["viscosity"]
            self.batch.extra["drag"] = ex["drag"]
            # transport/C figures are batch-wide scalars (one tensor op, no sync)
            a["alpha_guard_max"] = torch.maximum(a["alpha_guard_max"], ex["max_guard_correction"].double())
            a["limited_fraction"] += ex["frac_limited"].double()
            a["conformation_clamps"] += torch.as_tensor(ex["clamps"], device=self.device).double()

    def frame_diagnostics(self) -> list[dict]:
        """Per-scene diagnostics of the frame just finished (one host transfer)."""
        b = self.batch
        f = b.fluid
        S = self.num_scenes
        sc = f.scene
        rho_k = b.params.rho0[sc]
        m = torch.einsum("nk,nk->n", f.alpha, rho_k) * b.V0
        v = f.v
        ek = scatter_sum(0.5 * m * (v * v).sum(1), sc, S)
        vmax = torch.zeros(S, dtype=v.dtype, device=self.device).scatter_reduce(
            0, sc, torch.linalg.vector_norm(v, dim=1), reduce="amax")
        pv = scatter_sum(b.V0 * f.alpha, sc, S)
        n = max(self._acc["steps"], 1)
        stats = {
            "time": torch.full((S,), b.t, dtype=torch.float64),
            "mean_volume_error": self._acc["mean_volume_error"] / n,
            "max_volume_error": self._acc["max_volume_error"],
            "pressure_iterations": self._acc["pressure_iterations"] / n,
            "divergence_iterations": self._acc["divergence_iterations"] / n,
            "pressure_capped_steps": self._acc["pressure_capped"],
            "alpha_guard_max": self._acc["alpha_guard_max"],
            "limited_fraction": self._acc["limited_fraction"] / n,
            "conformation_clamps": self._acc["conformation_clamps"],
            "viscosity_iterations": self._acc["viscosity_iterations"] / n,
            "kinetic_energy": ek, "max_speed": vmax,
        }
        host = {k: t.detach().double().cpu().numpy() for k, t in stats.items()}
        pv = pv.detach().double().cpu().numpy()
        out = []
        for s in range(S):
            d = {k: float(v[s]) for k, v in host.items()}
            d["phase_volume"] = pv[s]
            out.append(d)
        self.reset_frame_stats()
        return out

    def frame_arrays(self) -> list[dict]:
        """Per-scene numpy arrays of the current state, fluid particles first then boundary."""
        b = self.batch
        f, bd = b.fluid, b.boundary
        x = f.x.detach().cpu().float().numpy()
        v = f.v.detach().cpu().float().numpy()
        al = f.alpha.detach().cpu().float().numpy()
        xb = bd.x.detach().cpu().float().numpy()
        vb = bd.v.detach().cpu().float().numpy()
        out = []
        fo = bo = 0
        K = b.num_phases
        extra = {}
        if self.method_fields:
            if "viscosity" not in b.extra:
                self._initial_fields()
            extra = {"conformation": f.C.detach().cpu().float().numpy(),
                     "viscosity": b.extra["viscosity"].detach().cpu().float().numpy(),
                     "drag": b.extra["drag"].detach().cpu().float().numpy()}
        D = b.dim
        for s in range(self.num_scenes):
            nf, nb = b.fluid_counts[s], b.boundary_counts[s]
            d = {
                "position": np.concatenate([x[fo:fo + nf], xb[bo:bo + nb]]),
                "velocity": np.concatenate([v[fo:fo + nf], vb[bo:bo + nb]]),
                "alpha": np.concatenate([al[fo:fo + nf], np.zeros((nb, K), np.float32)]),
            }
            if extra:
                d["conformation"] = np.concatenate([extra["conformation"][fo:fo + nf],
                                                    np.broadcast_to(np.eye(D, dtype=np.float32), (nb, D, D))])
                d["viscosity"] = np.concatenate([extra["viscosity"][fo:fo + nf], np.zeros(nb, np.float32)])
                d["drag"] = np.concatenate([extra["drag"][fo:fo + nf], np.zeros(nb, np.float32)])
            out.append(d)
            fo += nf
            bo += nb
        return out

    @property
    def method_fields(self) -> bool:
        """Whether the method writes conformation, viscosity (η_s) and drag (C_d) per frame."""
        return self.method_name in ("ours", "imm")

    def _initial_fields(self) -> None:
        """η_s and C_d at t = 0 (before any step): eq. 32 on the initial pairs, eqs. 29–31 at γ = 0."""
        from . import bonding, rheology

        b = self.batch
        f, p, m = b.fluid, b.params, b.configs[0].material
        g = self.geometry()
        sc = f.scene
        a2 = f.alpha[:, 1]
        dyn = m.dynamic_drag and self.method_name == "ours"
        b.extra["drag"] = bonding.drag_coefficient(g.ff, a2, b.V0, p.material.C_d0[sc], normalise=m.bond_normalise,
                                                   dynamic=dyn)
        if self.method_name == "ours":
            b.extra["viscosity"] = rheology.effective_viscosity(
                a2, torch.zeros_like(a2), p.material.eta0[sc], p.material.eta_max[sc], p.material.alpha0[sc],
                p.material.cross_l[sc], p.material.cross_N[sc], p.material.kappa_n[sc], p.material.epsilon[sc],
                delta_kappa=p.material.kappa_delta[sc], variant=m.rheology_variant)
        else:
            b.extra["viscosity"] = (f.alpha * p.phase_viscosity[sc]).sum(1)

    def particle_types(self) -> list[np.ndarray]:
        b = self.batch
        pt = b.boundary.ptype.cpu().numpy()
        out = []
        bo = 0
        for s in range(self.num_scenes):
            nf, nb = b.fluid_counts[s], b.boundary_counts[s]
            out.append(np.concatenate([np.zeros(nf, np.int8), pt[bo:bo + nb].astype(np.int8)]))
            bo += nb
        return out

    def status(self) -> list[str]:
        codes = self.fail_code.cpu().tolist()
        times = self.fail_time.cpu().tolist()
        reasons = {1: "non-finite state", 2: f"speed above solver.max_speed = {self.max_speed_allowed} m/s",
                   3: "a particle left the domain"}
        return ["ok" if c == 0 else f"unstable: {reasons[c]} at t={t:.6g} s" for c, t in zip(codes, times)]


def _lattice_factor(s: float, h: float, dim: int, V0: float) -> float:
    """Σ_j V0² |∇W_ij|² for an interior lattice particle (|g_i| = 0 there)."""
    x = lattice_offsets(s, h, dim)
    gw = cubic_spline_grad(x, torch.linalg.vector_norm(x, dim=1), h, dim)
    return float((V0 * V0 * (gw * gw).sum(1)).sum())


def _wrap_positions(x, periodic, box_min, box_max):
    L = box_max - box_min
    wrapped = box_min + torch.remainder(x - box_min, L)
    mask = torch.tensor(periodic, device=x.device)
    return torch.where(mask, wrapped, x)


def simulate(configs: list[dict], *, device="cpu", dtype=torch.float32, out=None, progress=False,
             keep_frames=False, t_end=None, config_yaml: str | None = None) -> RunResult:
    """Run a batch of resolved scenes to ``t_end``, writing frames to ``out`` (HDF5) if given.

    Frames are written every ``frame_dt`` (the first at t = 0). Steps land exactly on frame
    times. Returns a :class:`RunResult`.
    """
    from .config import to_yaml

    sim = Simulator(configs, device=device, dtype=dtype)
    c0 = configs[0]
    t_end = c0.t_end if t_end is None else t_end
    frame_dt = c0.frame_dt
    n_frames = int(math.floor(t_end / frame_dt + 1e-9)) + 1
    writer = None
    if out is not None:
        from .io import SceneInfo, TrajectoryWriter

        scenes = [SceneInfo(name=c.name if c.name else f"{n:05d}", particle_type=pt,
                            num_phases=sim.batch.num_phases, attrs=_scene_attrs(c, sim.batch))
                  for n, (c, pt) in enumerate(zip(configs, sim.particle_types()))]
        writer = TrajectoryWriter(out, dim=c0.dim, dt=c0.dt if c0.dt != "cfl" else -1.0, frame_dt=frame_dt,
                                  method=c0.method, config_yaml=config_yaml or to_yaml(configs), seed=c0.seed,
                                  scenes=scenes,
                                  optional_fields=("conformation", "viscosity", "drag") if sim.method_fields else ())
    frames = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames - 1, unit="frame", desc=f"{c0.method} x{sim.num_scenes}", dynamic_ncols=True)
    try:
        def emit():
            arr = sim.frame_arrays()
            diag = sim.frame_diagnostics()
            if writer is not None:
                writer.write_frame(arr, diag)
            if keep_frames:
                frames.append((arr, diag))

        emit()
        for k in range(1, n_frames):
            t_target = k * frame_dt
            while sim.batch.t < t_target - 1e-9 * frame_dt:
                dt = min(sim.stable_dt(), t_target - sim.batch.t)
                sim.step(dt)
            emit()
            if bar is not None:
                npart = sum(sim.batch.fluid_counts)
                el = time.perf_counter() - t0
                bar.set_postfix_str(f"t={sim.batch.t:.3f}s {npart * sim.steps / max(el, 1e-9) / 1e3:.0f}k particle-steps/s")
                bar.update(1)
            if not bool(sim.alive.any()):
                break
    finally:
        status = sim.status()
        if writer is not None:
            for n, st in enumerate(status):
                writer.set_status(n, st)
            writer.close()
        if bar is not None:
            bar.close()
    return RunResult(status=status, num_frames=len(frames) if keep_frames else n_frames, steps=sim.steps,
                     seconds=time.perf_counter() - t0, frames=frames)


def _scene_attrs(cfg: dict, batch: Batch) -> dict:
    """Scene parameters stored as HDF5 attrs (flat scalars + the scene YAML)."""
    import yaml

    a = {"name": cfg.name, "method": cfg.method, "particle_radius": cfg.particle_radius,
         "spacing": batch.s, "support_radius": batch.h, "V0": batch.V0,
         "domain_min": cfg.domain.min, "domain_max": cfg.domain.max,
         "gravity": cfg.gravity, "periodic": [int(p) for p in cfg.periodic],
         "phase_names": [ph.name for ph in cfg.phases],
         "rho0": [ph.density for ph in cfg.phases],
         "phase_viscosity": [ph.viscosity for ph in cfg.phases],
         "viscosity": cfg.viscosity.eta, "seed": cfg.seed,
         "config": yaml.safe_dump(cfg.to_dict(), sort_keys=False)}
    for k, v in cfg.material.to_dict().items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            a[k] = float(v)
    return a
