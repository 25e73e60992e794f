"""Implicit viscosity after Weiler et al. 2018 [WKBB18], the paper's DFSPH_iv baseline.

Solves the backward-Euler viscosity step for the mixture velocity,

    m_i v_i − dt Σ_j k_ij B_ij (v_i − v_j) − dt Σ_b k_ib B_ib (v_i − v_b) = m_i v*_i,

with B_ij = ∇W_ij x_ijᵀ/(r_ij² + 0.01h²) (symmetric in i, j and negative semi-definite) and
k_ij = 2(d+2) V0² μ_ij (the Monaghan-form operator of [WKBB18], μ_ij = (μ_i + μ_j)/2), k_ib =
2(d+2) V0 V_b μ_i for no-slip walls. The matrix A = M − dt K is symmetric positive definite, so
matrix-free conjugate gradients (:func:`torchsph.krylov.cg`) with the block-Jacobi (D×D per particle)
preconditioner of [WKBB18] apply; warm start from v*. Scenes of a batch converge independently: a scene whose
residual fell below ``tol`` times its initial residual ‖b − A v*‖ stops updating.

Deviation: [WKBB18] writes the system per unit mass with ρ_j in the neighbour volume; with the
volume-based solver all fluid particles have volume V0, which makes the mass-weighted form
above exactly symmetric even when densities differ.

References:
    [WKBB18] M. Weiler, D. Koschier, M. Brand, J. Bender, "A Physically Consistent Implicit
        Viscosity Solver for SPH Fluids", Computer Graphics Forum 37(2), 2018.
        doi:10.1111/cgf.13349
"""
from __future__ import annotations

import torch

from ..krylov import KrylovInfo, cg
from ..sph import ETA2, Pairs
from .operators import get_operator

__all__ = ["implicit_viscosity_solve", "CGInfo"]

#: per-scene CG outcome: iterations (S,), final relative residual (S,) (the shared :class:`torchsph.krylov.KrylovInfo`)
CGInfo = KrylovInfo


def _edge_coeff(p: Pairs) -> torch.Tensor:
    return 1.0 / (p.r * p.r + ETA2 * p.h * p.h)


def implicit_viscosity_solve(ff: Pairs, fb: Pairs | None, v_star: torch.Tensor, vb: torch.Tensor | None,
                             V0: float, Vb: torch.Tensor | None, mu: torch.Tensor, rho: torch.Tensor, dt: float,
                             dim: int, scene: torch.Tensor, num_scenes: int, tol: float = 1e-4,
                             max_iter: int = 100, wall_bc: str = "noslip", operator: str = "monaghan"):
    """Backward-Euler viscosity step by preconditioned CG. Returns (v_new (N, D), CGInfo).

    Args:
        ff, fb: fluid–fluid and fluid–boundary pairs.  v_star: (N, D) velocity before viscosity.
        vb: (M, D) boundary velocities.  mu: (N,) dynamic viscosity μ_i (Pa s).  rho: (N,) density.
        tol: residual reduction per scene (‖r‖ ≤ tol ‖r_0‖).  max_iter: CG iteration cap.
        operator: ``"monaghan"`` ([WKBB18]'s operator, 2(d+2) factor; ≈ 35 % low for shear on
            lattices, physics.md §1.2) or ``"morris"`` (componentwise, factor 2; same CG machinery —
            its B_ij is a symmetric scalar multiple of I, so A stays SPD).
    """
    op = get_operator(operator)
    N, D = v_star.shape
    c = op.factor(dim)
    kf = c * V0 * V0 * 0.5 * (ff.at_i(mu) + ff.at_j(mu)) * _edge_coeff(ff)  # per pair
    use_wall = fb is not None and fb.num_edges and wall_bc == "noslip"
    if use_wall:
        kb = c * V0 * fb.at_j(Vb) * fb.at_i(mu) * _edge_coeff(fb)
    m = rho * V0

    def A(v):
        Kv = ff.sum(op.apply_pair(ff, kf, ff.at_i(v) - ff.at_j(v)))
        if use_wall:
            Kv = Kv + fb.sum(op.apply_pair(fb, kb, fb.at_i(v)))
        return m.unsqueeze(1) * v - dt * Kv

    b = m.unsqueeze(1) * v_star
    if use_wall:
        b = b - dt * fb.sum(op.apply_pair(fb, kb, fb.at_j(vb)))
    # block-Jacobi preconditioner: P_i = m_i I − dt (Σ_j k_ij B_ij + Σ_b k_ib B_ib)
    P = m.view(-1, 1, 1) * torch.eye(D, dtype=v_star.dtype, device=v_star.device) - \
        dt * ff.sum(op.pair_block(ff, kf, D))
    if use_wall:
        P = P - dt * fb.sum(op.pair_block(fb, kb, D))
    Pinv = torch.linalg.inv(P)

    def precond(r):
        return torch.einsum("nab,nb->na", Pinv, r)

    # warm start from v*; per-scene convergence relative to the initial residual (= dt K v*, the viscous
    # change): relative to ‖b‖ = ‖M v*‖ the tolerance would be loose exactly where viscous changes are small.
    return cg(A, b, v_star, scene, num_scenes, tol=tol, max_iter=max_iter, precond=precond)
