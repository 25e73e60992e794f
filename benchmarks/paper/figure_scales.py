"""Dimensionless groups and time-step limits of a scene's fluid bodies, at the size it is run (issue 20 item 5).

The paper's effects depend on groups that move with the size of a scene (El ∝ 1/L, Re ∝ L^1.5 under
gravity, t_v ∝ 1/L, the drift of `ours` ∝ s²), so a figure reproduced at one size says little about
another. For every fluid body of every scene of a config this tabulates, from the config alone (nothing
is simulated):

* ``s`` spacing, ``W × H`` the body's extent, ``L = min(W, H)`` its thickness;
* ``U`` the velocity scale: the impact speed sqrt(2 g h) for a body released h above the floor, else the
  collapse speed sqrt(g H), or the speed of a moving wall (ω R, |v|) where that is larger;
* the viscosities it runs at (the scene's ``viscosity_units``): ν_p = c η_s / ρ̄ of eq. 31 at rest and
  at high shear (c = α_2; dynamic η = ρ̄ ν for ``kinematic`` scenes), ν_f the solvent's;
* ``Re = U L / ν_p`` (ν_f where there is no polymer stress), ``t_v = ν_p / (g H)`` the viscous slump time,
  ``El = G / (ρ̄ g H)`` with G = c η_s,dyn / τ_σ the rest modulus (> 1: the body holds its shape
  elastically), ``De = λ U / L``;
* the drift speed of `ours` (terminal, with the (1 − C_d) η_f drift drag: |1 − ρ̄/ρ_k| g s² / (c_d ν_f),
  c_d the lattice coefficient of the drag's local part), and for the IMM with its phase viscosities;
* the time-step limits of physics.md §B: CFL 0.4 s/U (§B.1), the explicit solvent viscosity (§B.2, Monaghan,
  with the 0.8 safety), the Oldroyd-B mode at rest (physics.md §B.3) and in the stretched state G → G c_max for
  c_max = 7 (physics.md §B.3b, the impact of a ball), all at the rest and the high-shear η_s; the explicit
  viscosity limit of the IMM/DFSPH_ev at the polymer's ν (what the paper's baselines would need).

    python benchmarks/paper/figure_scales.py configs/scenes/fig06_viscoelastic_2d.yaml [--set k=v ...]
        [--c-max 7] [--json PATH] [--markdown]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from torchsph import rheology
from torchsph.config import load_config
from torchsph.lattice import lattice_offsets
from torchsph.kernels import cubic_spline_grad
from torchsph.scene import _sample_fluid, _sample_boundary
from torchsph.timestep import SAFETY, oldroyd_b_limit, viscous_limit
from torchsph.viscosity import monaghan1992

COLUMNS = ("scene", "body", "s", "W", "H", "U", "nu_p0", "nu_pinf", "nu_f", "Re", "t_v", "El", "De",
           "drift", "dt_cfl", "dt_solvent", "dt_elastic", "dt_elastic_cmax", "dt_explicit_polymer")
UNITS = {"s": "m", "W": "m", "H": "m", "U": "m/s", "nu_p0": "m²/s", "nu_pinf": "m²/s", "nu_f": "m²/s",
         "t_v": "s", "drift": "m/s", "dt_cfl": "ms", "dt_solvent": "ms", "dt_elastic": "ms",
         "dt_elastic_cmax": "ms", "dt_explicit_polymer": "ms"}


def drift_drag_coefficient(dim: int) -> float:
    """c_d of the local part of the solvent term (physics.md §3.3b): for a uniform drift δ on an interior
    lattice, 2(d+2) Σ_j V0 (δ·x_ij) ∇W_ij / (r_ij² + 0.01 h²) = −(c_d / s²) δ (h = 2s, V0 = s^d)."""
    s, h = 1.0, 2.0
    x = lattice_offsets(s, h, dim)
    r = torch.linalg.vector_norm(x, dim=1)
    keep = r > 0
    x, r = x[keep], r[keep]
    gw = cubic_spline_grad(x, r, h, dim)
    # the xx-component of Σ x ⊗ ∇W / (r² + 0.01 h²) (isotropic on the lattice)
    m = (x[:, 0] * gw[:, 0] / (r * r + 0.01 * h * h)).sum()
    return float(-2 * (dim + 2) * m)


def _body_points(body, s: float, origin, dim: int) -> np.ndarray:
    return np.asarray(_sample_fluid(body, s, origin, dim), dtype=float)


def _floor_and_wall_speed(cfg, s: float, dim: int) -> tuple[float, float]:
    """The lowest wall particle along gravity (the floor) and the fastest wall point of the scene."""
    floor, vmax = math.inf, 0.0
    for b in cfg.boundaries:
        if b.shape == "emitter":
            continue
        pts, _ = _sample_boundary(b, s, cfg.domain.min, dim)
        pts = np.asarray(pts, float)
        if len(pts):
            floor = min(floor, float(pts[:, 1].min()))
        mo = b.motion
        if mo is None:
            continue
        if mo.rotate is not None:
            c = np.asarray(mo.rotate.center, float)
            R = float(np.linalg.norm(pts[:, :2] - c[:2], axis=1).max()) if len(pts) else 0.0
            vmax = max(vmax, abs(float(mo.rotate.omega)) * R)
        if mo.translate is not None:
            vmax = max(vmax, float(np.linalg.norm(mo.translate.velocity)))
    return (0.0 if floor == math.inf else floor), vmax


def solution_viscosity(material, alpha2, gamma: float) -> np.ndarray:
    """η_s of eqs. 29–31 (:func:`torchsph.rheology.effective_viscosity`) for a config's ``material`` block at the
    polymer fractions ``alpha2`` and one shear rate ``gamma``, as the scene reads the numbers (float64)."""
    m = material
    t = torch.as_tensor(np.atleast_1d(np.asarray(alpha2, dtype=float)), dtype=torch.float64)
    return rheology.effective_viscosity(t, torch.full_like(t, float(gamma)), m.eta0, m.eta_max, m.alpha0, m.cross_l,
                                        m.cross_N, m.kappa_n, m.epsilon, delta_kappa=m.kappa_delta,
                                        variant=m.rheology_variant).numpy()


def _fluid_geometry(cfg, body, s: float) -> dict:
    """Name, extent W × H, speed scale U and α of one fluid body: U is the larger of the free fall onto the floor
    (or √(gH) when it rests there), the fastest wall and the body's own velocity."""
    dim = cfg.dim
    pts = _body_points(body, s, cfg.domain.min, dim)
    ext = pts.max(0) - pts.min(0) + s
    W, H = float(ext[0]), float(ext[1])
    g = float(np.linalg.norm(cfg.gravity)) or 9.81
    floor, v_wall = _floor_and_wall_speed(cfg, s, dim)
    drop = max(float(pts[:, 1].min()) - 0.5 * s - floor, 0.0) if cfg.gravity[1] != 0 else 0.0
    U = max(math.sqrt(2 * g * drop) if drop > 2 * s else math.sqrt(g * H), v_wall,
            float(np.linalg.norm(body.velocity)))
    return {"body": body.name or body.shape, "W": W, "H": H, "U": U, "alpha": body.alpha}


def _emitter_geometry(cfg, em, s: float) -> dict:
    """The same for the jet of an inflow emitter: W its width, H the nozzle's height over the floor and U the
    free-fall speed at the floor, √(v² + 2gH) (the jet's fastest, thinnest point)."""
    g = float(np.linalg.norm(cfg.gravity)) or 9.81
    floor, _ = _floor_and_wall_speed(cfg, s, cfg.dim)
    H = max(float(em.position[1]) - floor, 0.0)
    U = math.sqrt(float(em.velocity) ** 2 + 2 * g * H)
    return {"body": em.name or "emitter", "W": float(em.width), "H": H, "U": U, "alpha": em.alpha}


def body_scales(cfg, geom: dict, s: float, c_max: float) -> dict:
    """The groups and limits of one fluid body (or emitted jet) of one resolved scene (see the module docstring);
    ``geom`` from :func:`_fluid_geometry` or :func:`_emitter_geometry`."""
    dim = cfg.dim
    W, H, U = geom["W"], geom["H"], geom["U"]
    L = min(W, H)
    g = float(np.linalg.norm(cfg.gravity)) or 9.81
    a = np.asarray(geom["alpha"], float)
    rho = np.asarray([ph.density for ph in cfg.phases], float)
    rho_bar = float((a * rho).sum())
    kinematic = cfg.material.viscosity_units == "kinematic"
    to_nu = (lambda eta: eta) if kinematic else (lambda eta: eta / rho_bar)
    m = cfg.material
    out = {"scene": cfg.name, "body": geom["body"], "s": s, "W": W, "H": H, "U": U}
    nu_f = to_nu(cfg.phases[0].viscosity)
    if cfg.method == "ours":
        c = float(a[1])

        def eta_s(gamma):
            return float(solution_viscosity(m, c, gamma)[0])
        nu0, nuinf = c * to_nu(eta_s(0.0)), c * to_nu(eta_s(1e9))
        tau = m.relaxation_time if m.stress_time_scale == "lambda" else float(m.stress_time_scale)
        lam = m.relaxation_time
        G0, Ginf = rho_bar * nu0 / tau, rho_bar * nuinf / tau
    else:
        nu0 = nuinf = to_nu(cfg.phases[-1].viscosity) if len(cfg.phases) > 1 else nu_f
        lam, G0, Ginf = 0.0, 0.0, 0.0
    nu_ref = nu0 if nu0 > 0 else nu_f
    out.update(nu_p0=nu0, nu_pinf=nuinf, nu_f=nu_f, Re=U * L / nu_ref if nu_ref > 0 else math.inf,
               t_v=nu_ref / (g * H), El=G0 / (rho_bar * g * H) if G0 > 0 else 0.0,
               De=lam * U / L if lam else 0.0)
    # the terminal drift of ours / the IMM (physics.md §3.3b, A.4): only where the phase densities differ
    dens = abs(1 - rho_bar / rho.max()) if len(rho) > 1 else 0.0
    cd = drift_drag_coefficient(dim)
    drag_nu = nu_f if cfg.method == "ours" else min(to_nu(ph.viscosity) for ph in cfg.phases)
    out["drift"] = dens * g * s * s / (cd * drag_nu) if dens > 0 and drag_nu > 0 else 0.0
    Gmax = max(G0, Ginf)
    out["dt_cfl"] = 0.4 * s / U * 1e3
    out["dt_solvent"] = float(SAFETY * viscous_limit(nu_f, s, monaghan1992.EULER_DT[dim])) * 1e3
    if Gmax > 0:
        out["dt_elastic"] = float(SAFETY * oldroyd_b_limit(Gmax, lam, rho_bar, s, dim)) * 1e3
        out["dt_elastic_cmax"] = float(SAFETY * oldroyd_b_limit(Gmax * c_max, lam, rho_bar, s, dim)) * 1e3
    else:
        out["dt_elastic"] = out["dt_elastic_cmax"] = math.inf
    out["dt_explicit_polymer"] = float(SAFETY * viscous_limit(max(nu0, nuinf), s, monaghan1992.EULER_DT[dim])) * 1e3
    return out


def scales(config, overrides=(), c_max: float = 7.0) -> list[dict]:
    """One row per fluid body of every scene of ``config`` (a path or a dict), see :func:`body_scales`."""
    rows = []
    for cfg in load_config(config, list(overrides)):
        s = 2 * cfg.particle_radius
        for body in cfg.fluids:
            rows.append(body_scales(cfg, _fluid_geometry(cfg, body, s), s, c_max))
        for b in cfg.boundaries:
            if b.shape == "emitter":
                rows.append(body_scales(cfg, _emitter_geometry(cfg, b, s), s, c_max))
    return rows


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if v == math.inf:
        return "∞"
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.3g}" if 1e-3 <= a < 1e4 else f"{v:.2e}"


def markdown(rows: list[dict]) -> str:
    """The rows as a markdown table with units in the header."""
    head = [c + (f" [{UNITS[c]}]" if c in UNITS else "") for c in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--c-max", type=float, default=7.0, help="stretch of the physics.md §B.3b elastic limit (default 7)")
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    rows = scales(args.config, args.set, args.c_max)
    print(markdown(rows))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"config": args.config, "set": args.set, "c_max": args.c_max,
                                               "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
