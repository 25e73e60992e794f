"""Time-step limits of physics.md §B, one named function each (seconds, per scene or scalar).

The adaptive step (``dt: cfl``) is the smallest of the limits that apply to the method (each method
lists its own: :meth:`torchsph.methods.Method.dt_limits`), every limit but the CFL multiplied by the
safety factor 0.8 of physics.md §B (``SAFETY``). A fixed ``dt`` that breaks a hard (state-independent) limit is
reported at configuration time.

References:
    [Mon92] J. J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992) 543–574 (the force criterion
        dt ≤ 0.25 sqrt(h/|a|)).
"""
from __future__ import annotations

import math

import torch

__all__ = ["SAFETY", "KAPPA_S", "DIFFUSION", "cfl_limit", "force_limit", "viscous_limit", "oldroyd_b_limit",
           "elastic_limit", "max_eigenvalue", "euler_conformation_limit", "beta_limit", "diffusion_limit",
           "iteration_limit"]

#: the safety factor of physics.md §B applied to every limit except the CFL.
SAFETY = 0.8
#: spectral radius κ_s of the two-first-derivative operator ∇·(∇v + ∇vᵀ) on lattices (physics.md §B.3).
KAPPA_S = {2: 2.16, 3: 2.39}
#: Morris-operator diffusion limit coefficient: dt ≤ c s²/C_f (physics.md §B.5).
DIFFUSION = {2: 0.76, 3: 0.69}


def cfl_limit(v_max, s: float, cfl_factor: float):
    """physics.md §B.1: dt ≤ cfl_factor · s / v_max (v_max over particles and phases; ∞ at rest)."""
    return cfl_factor * s / v_max if v_max > 0 else math.inf


def force_limit(a_max, h: float):
    """Monaghan's force criterion dt ≤ 0.25 sqrt(h/|a|_max), |a| the largest non-pressure acceleration."""
    return 0.25 * math.sqrt(h / a_max) if a_max > 0 else math.inf


#: the pressure-iteration controller of adaptive dt: above ITER_HIGH x max_iterations the next step shrinks
#: (x ITER_SHRINK; x 0.5 when the pass hit the cap), below ITER_LOW x max_iterations the limit recovers
#: (x ITER_GROW per step) until it no longer binds.
ITER_HIGH, ITER_LOW, ITER_SHRINK, ITER_GROW = 0.5, 0.25, 0.8, 1.25


def iteration_limit(previous: float, last_dt: float, iterations: float, max_iterations: int) -> float:
    """Pressure-iteration limit of adaptive dt (not in physics.md §B; docs/physics_decisions.md).

    The physics.md §B limits bound the explicit terms; nothing in them bounds the implicit pressure solve, which
    converges in few Jacobi iterations only while dt² g per step is small against the spacing over the
    depth of the fluid. A fine dam break at rest (r = 2.5 mm, 100 particle rows) takes dt_max = 5 ms
    steps that the solve cannot converge within its cap, and the column compresses beyond the volume
    criterion in 0.03 s. Like SPlisHSPlasH's iteration-aware CFL: when the last incompressibility pass
    needed more than ITER_HIGH of the cap (or hit it), the next step is shorter than the last one; when
    it needed under ITER_LOW of it, the limit grows back by ITER_GROW per step.
    """
    if iterations >= max_iterations:
        return 0.5 * last_dt
    if iterations > ITER_HIGH * max_iterations:
        return ITER_SHRINK * last_dt
    if iterations < ITER_LOW * max_iterations:
        return previous * ITER_GROW
    return previous


def viscous_limit(nu, s: float, euler_coefficient: float):
    """physics.md §B.2: explicit Newtonian viscosity, dt ≤ c s²/ν (c of the operator: Monaghan 0.153/0.140, Morris
    0.381/0.344 in 2D/3D, :mod:`torchsph.viscosity`). ``nu`` a float or tensor (∞ where ν = 0)."""
    nu = torch.as_tensor(nu, dtype=torch.float64)
    return torch.where(nu > 0, euler_coefficient * s * s / nu.clamp_min(1e-300), torch.full_like(nu, math.inf))


def oldroyd_b_limit(G, relaxation_time, rho, s: float, dim: int):
    """physics.md §B.3 with the Algorithm-1 ordering (C first, then v), for the linearised Maxwell shear mode:

        dt ≤ min(2λ, [sqrt(1 + 4 λ ν_p k²) − 1]/(ν_p k²)),   ν_p = G λ/ρ̄,  k² = κ_s/s².

    ``G = c η_s/τ_σ`` (Pa), λ (s) and ρ̄ as floats or tensors (broadcast); ∞ where G = 0.
    """
    G, lam, rho = (torch.as_tensor(a, dtype=torch.float64) for a in (G, relaxation_time, rho))
    G, lam, rho = torch.broadcast_tensors(G, lam, rho)
    nu_p = G * lam / rho
    k2 = KAPPA_S[dim] / (s * s)
    X = lam * nu_p * k2
    mode = torch.where(X > 1e-12, (torch.sqrt(1 + 4 * X) - 1) / (nu_p * k2).clamp_min(1e-300), 2 * lam)
    # no polymer stress (G = 0): nothing couples C back into the flow, no limit
    return torch.where(G > 0, torch.minimum(2 * lam, mode), torch.full_like(G, math.inf))


def elastic_limit(G, c_max, relaxation_time, rho, s: float, dim: int):
    """physics.md §B.3b: bound 3 (:func:`oldroyd_b_limit`) in the stretched state, with the tangent modulus
    G·c_max instead of the rest modulus G; c_max is the largest eigenvalue of C (:func:`max_eigenvalue`).

    A shear wave running along a direction n in the stretched state C feels the modulus G nᵀCn, largest,
    G·c_max, along C's principal stretch; at rest (C = I) this is bound 3 itself. Floats or tensors
    (broadcast); ∞ where G = 0.
    """
    G, c = (torch.as_tensor(a, dtype=torch.float64) for a in (G, c_max))
    return oldroyd_b_limit(G * c, relaxation_time, rho, s, dim)


def max_eigenvalue(C: torch.Tensor) -> torch.Tensor:
    """Largest eigenvalue of symmetric 2×2 or 3×3 matrices ``C`` (..., d, d), in closed form (no LAPACK).

    2×2: m + sqrt(((a − d)/2)² + b²), m the mean of the diagonal. 3×3: the trigonometric solution of the
    characteristic cubic (Smith 1961), λ_max = q + 2p cos(φ), q = tr C/3, p² = ‖C − qI‖²_F/6,
    φ = acos(det((C − qI)/p)/2)/3 (cos φ clamped); for C = qI (p = 0) λ = q. Only the symmetric part is used.
    """
    d = C.shape[-1]
    A = 0.5 * (C + C.transpose(-1, -2))
    if d == 1:
        return A[..., 0, 0]
    if d == 2:
        a, b, e = A[..., 0, 0], A[..., 0, 1], A[..., 1, 1]
        return 0.5 * (a + e) + torch.sqrt((0.5 * (a - e)) ** 2 + b * b)
    if d != 3:
        raise ValueError(f"max_eigenvalue: 2x2 or 3x3 matrices, got {d}x{d}")
    q = A.diagonal(dim1=-2, dim2=-1).sum(-1) / 3.0
    B = A - q[..., None, None] * torch.eye(3, dtype=A.dtype, device=A.device)
    p = torch.sqrt((B * B).sum((-1, -2)) / 6.0)
    r = torch.linalg.det(B / p.clamp_min(1e-300)[..., None, None]) / 2.0
    phi = torch.acos(r.clamp(-1.0, 1.0)) / 3.0
    return torch.where(p > 0, q + 2.0 * p * torch.cos(phi), q)


def euler_conformation_limit(relaxation_time):
    """physics.md §B.3: with the explicit Euler conformation update, dt ≤ λ (so 1 − dt/λ ≥ 0 cannot drive the
    eigenvalues of C negative)."""
    return torch.as_tensor(relaxation_time, dtype=torch.float64)


def beta_limit(beta_max, c_max):
    """physics.md §B.4: the β term with explicit Euler, dt ≤ 1/(β_max (2 c_max − 1)) (∞ without thinning)."""
    b = torch.as_tensor(beta_max, dtype=torch.float64)
    c = torch.as_tensor(c_max, dtype=torch.float64)
    den = b * (2 * c - 1)
    return torch.where(den > 0, 1.0 / den.clamp_min(1e-300), torch.full_like(den, math.inf))


def diffusion_limit(C_f, s: float, dim: int):
    """physics.md §B.5: α diffusion with D = C_f/2 and the Morris operator, dt ≤ 0.76 s²/C_f (2D), 0.69 s²/C_f (3D)."""
    cf = torch.as_tensor(C_f, dtype=torch.float64)
    return torch.where(cf > 0, DIFFUSION[dim] * s * s / cf.clamp_min(1e-300), torch.full_like(cf, math.inf))
