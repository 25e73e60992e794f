"""Matrix-free Krylov solvers for batched per-scene linear systems A x = b.

Every vector is a (N, ...) tensor over the particles of a batch; ``scene`` (N,) says which scene each
row belongs to, and every scalar of the iteration (step lengths, residual norms) is an (S,) tensor, one
per scene. The scenes share the operator calls but converge independently: a scene whose relative
residual ‖b − A x‖/‖b − A x0‖ fell to ``tol`` stops updating (its step lengths are masked to 0), and the
loop ends when every scene has converged or after ``max_iter`` iterations. One host sync per iteration
(``active.any()``); no loop over particles; device and dtype follow the inputs.

* :func:`cg` — preconditioned conjugate gradients, for symmetric positive definite A
  (the implicit viscosity of [WKBB18], :mod:`torchsph.viscosity.weiler2018`).
* :func:`bicgstab` — BiCGSTAB [vdV92], for non-symmetric A (the semi-implicit conformation–velocity
  update, :mod:`torchsph.semi_implicit`).

References:
    [HS52] M. R. Hestenes, E. Stiefel, "Methods of conjugate gradients for solving linear systems",
        J. Res. Natl. Bur. Stand. 49 (1952) 409–436.
    [vdV92] H. A. van der Vorst, "Bi-CGSTAB: a fast and smoothly converging variant of Bi-CG for the
        solution of nonsymmetric linear systems", SIAM J. Sci. Stat. Comput. 13 (1992) 631–644.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch

from .sph import scatter_sum

__all__ = ["KrylovInfo", "scene_dot", "cg", "bicgstab"]


@dataclass
class KrylovInfo:
    """Per-scene outcome of a Krylov solve: iterations (S,) int64, final relative residual (S,)."""

    iterations: torch.Tensor
    residual: torch.Tensor


def scene_dot(a: torch.Tensor, b: torch.Tensor, scene: torch.Tensor, num_scenes: int) -> torch.Tensor:
    """(S,) Σ over each scene's rows of the row dot products of two (N, ...) tensors."""
    return scatter_sum((a * b).flatten(1).sum(1), scene, num_scenes)


def _rows(s: torch.Tensor, scene: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """A per-scene (S,) scalar gathered to the rows of ``like`` (N, ...), broadcastable against it."""
    return s[scene].reshape((-1,) + (1,) * (like.dim() - 1))


def _div(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a/b, 0 where b = 0 (a breakdown or an inactive scene: its step is masked anyway)."""
    nz = b != 0
    return torch.where(nz, a / torch.where(nz, b, torch.ones_like(b)), torch.zeros_like(a))


def cg(A: Callable, b: torch.Tensor, x0: torch.Tensor, scene: torch.Tensor, num_scenes: int, tol: float = 1e-4,
       max_iter: int = 100, precond: Optional[Callable] = None):
    """Preconditioned conjugate gradients [HS52] for SPD ``A``, per scene. Returns (x, :class:`KrylovInfo`).

    Args:
        A: x (N, ...) → A x (N, ...), matrix-free.  b: right-hand side.  x0: start (copied).
        scene: (N,) scene of each row.  num_scenes: S.
        tol: relative residual per scene, ‖r‖ ≤ tol ‖r_0‖ (r_0 = b − A x0).
        max_iter: iteration cap.  precond: r → M⁻¹ r (identity when None).
    """
    def sdot(a, bb):
        return scene_dot(a, bb, scene, num_scenes)

    def rows(s, like):
        return _rows(s, scene, like)

    M = precond if precond is not None else (lambda r: r)
    x = x0.clone()
    r = b - A(x)
    # residual relative to the initial one: relative to ‖b‖ the tolerance would be loose exactly where
    # the change made by the solve is small against b (the implicit viscosity's b = M v*).
    bnorm = sdot(r, r).sqrt().clamp_min(1e-300)
    z = M(r)
    p = z
    rz = sdot(r, z)
    iters = torch.zeros(num_scenes, dtype=torch.long, device=x.device)
    active = (sdot(r, r).sqrt() / bnorm) > tol
    for _ in range(max_iter):
        if not bool(active.any()):
            break
        Ap = A(p)
        pAp = sdot(p, Ap)
        alpha = torch.where(active, rz / pAp.clamp_min(1e-300), torch.zeros_like(rz))
        x = x + rows(alpha, p) * p
        r = r - rows(alpha, Ap) * Ap
        iters = iters + active.long()
        res = sdot(r, r).sqrt() / bnorm
        active = active & (res > tol)
        z = M(r)
        rz_new = sdot(r, z)
        beta = torch.where(active, rz_new / rz.clamp_min(1e-300), torch.zeros_like(rz))
        p = z + rows(beta, p) * p
        rz = rz_new
    res = sdot(r, r).sqrt() / bnorm
    return x, KrylovInfo(iterations=iters, residual=res)


def bicgstab(A: Callable, b: torch.Tensor, x0: Optional[torch.Tensor], scene: torch.Tensor, num_scenes: int,
             tol: float = 1e-6, max_iter: int = 100, precond: Optional[Callable] = None):
    """BiCGSTAB [vdV92] (right-preconditioned) for non-symmetric ``A``, per scene. Returns (x, :class:`KrylovInfo`).

    Each iteration applies ``A`` twice. A scene whose half-step residual ‖s‖ already meets ``tol`` takes the
    half step only (ω = 0). A Bi-CG breakdown (ρ = (r̂, r) = 0 with r ≠ 0) restarts that scene's shadow
    residual r̂ := r. Scenes with b − A x0 = 0 take no iteration.

    Args:
        A: x (N, ...) → A x (N, ...), matrix-free.  b: right-hand side.  x0: start (None: 0).
        scene: (N,) scene of each row.  num_scenes: S.
        tol: relative residual per scene, ‖r‖ ≤ tol ‖r_0‖ (r_0 = b − A x0; = ‖b‖ for x0 = 0).
        max_iter: iteration cap.  precond: r → M⁻¹ r (identity when None).
    """
    def sdot(a, bb):
        return scene_dot(a, bb, scene, num_scenes)

    def rows(s, like):
        return _rows(s, scene, like)

    M = precond if precond is not None else (lambda r: r)
    if x0 is None:
        x = torch.zeros_like(b)
        r = b.clone()
    else:
        x = x0.clone()
        r = b - A(x)
    r0n = sdot(r, r).sqrt()
    rnorm = r0n.clamp_min(1e-300)
    r_hat = r.clone()
    ones = torch.ones_like(r0n)
    rho, alpha, omega = ones, ones, ones
    p = torch.zeros_like(b)
    v = torch.zeros_like(b)
    iters = torch.zeros(num_scenes, dtype=torch.long, device=b.device)
    active = r0n / rnorm > tol
    for _ in range(max_iter):
        if not bool(active.any()):
            break
        rho_new = sdot(r_hat, r)
        # breakdown (r̂ ⊥ r while r ≠ 0): restart the scene with r̂ = r, p = v = 0
        broken = active & (rho_new.abs() <= 1e-30 * sdot(r_hat, r_hat).sqrt() * sdot(r, r).sqrt())
        r_hat = torch.where(rows(broken, r), r, r_hat)
        rho_new = torch.where(broken, sdot(r, r), rho_new)
        keep = (~broken).to(b.dtype)
        beta = _div(rho_new, rho) * _div(alpha, omega) * keep
        p = r + rows(beta, p) * (p - rows(omega * keep, v) * v)
        p_hat = M(p)
        v = A(p_hat)
        alpha = torch.where(active, _div(rho_new, sdot(r_hat, v)), torch.zeros_like(rho_new))
        s = r - rows(alpha, v) * v
        x = x + rows(alpha, p_hat) * p_hat
        half = active & (sdot(s, s).sqrt() / rnorm <= tol)
        s_hat = M(s)
        t = A(s_hat)
        omega = torch.where(active & ~half, _div(sdot(t, s), sdot(t, t)), torch.zeros_like(rho_new))
        x = x + rows(omega, s_hat) * s_hat
        r = s - rows(omega, t) * t
        rho = rho_new
        iters = iters + active.long()
        active = active & (sdot(r, r).sqrt() / rnorm > tol)
    return x, KrylovInfo(iterations=iters, residual=sdot(r, r).sqrt() / rnorm)
