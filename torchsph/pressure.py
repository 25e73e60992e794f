"""Volume-based DFSPH (VFSPH): divergence-free and incompressibility solves on the volume ratio.

The solver works on the volume ratio φ_i = Σ_j V0 W_ij + Σ_b V_b W_ib (eq. 15) instead of the
density, so it applies unchanged to mixtures whose rest density varies with α (PHYSICS.md §3
Steps 2 and 5). Both passes are Jacobi iterations on pressure increments p_i = r_i/(dt² V0 A_i)
with the factor A_i of Appendix A.1 (one update removes an isolated residual exactly, test U9).

Scenes of a batch converge independently: a scene whose mean residual fell below the tolerance
(after ``min_iterations``) stops updating while the others iterate; one host sync per iteration
decides whether any scene is still active.

Pair sums inside the iterations are sparse matrix–vector products with CSR matrices of
V0 ∇W_ij built once per step (DESIGN §4):
    Σ_j V0 (p_i + p_j)∇W_ij = p_i g_i^F + G p,     Σ_j V0 (u_i − u_j)·∇W_ij = u_i·g_i^F − Σ_d (G_d u_d)_i.

References:
    [BK17] J. Bender, D. Koschier, "Divergence-free SPH for incompressible and viscous fluids",
        IEEE TVCG 23(3) 2017. doi:10.1109/TVCG.2016.2578335
    [ZLS24] Zhang, Shen et al. 2024, eqs. 11, 15 and Algorithm 1 Steps 2 and 5.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from .sph import Pairs, rowdot, scatter_sum

__all__ = ["PairOperator", "volume_ratio", "dfsph_factor", "solve_divergence", "solve_incompressibility",
           "SolveInfo"]


class PairOperator:
    """CSR form of the fluid–fluid ∇W sums, plus the boundary vectors, for one step.

    Attributes:
        gF: (N, D) Σ_j V0 ∇W_ij over fluid neighbours.  gB: (N, D) Σ_b V_b ∇W_ib.
        G: D CSR matrices (N, N), G[d][i, j] = V0 ∂_d W_ij, sharing row pointers and columns (both
            sums use them: G p for the pressure force, Σ_d G_d u_d for the divergence).
    """

    def __init__(self, ff: Pairs, fb: Pairs | None, V0: float, Vb: torch.Tensor | None, use_csr: bool = True):
        N = ff.n
        D = ff.gradW.shape[1]
        self.N, self.D, self.V0 = N, D, V0
        self.ff, self.fb, self.Vb = ff, fb, Vb
        g = V0 * ff.gradW
        self.gF = scatter_sum(g, ff.i, N)
        if fb is not None and fb.num_edges:
            self.gB = scatter_sum(Vb.index_select(0, fb.j).unsqueeze(-1) * fb.gradW, fb.i, N)
        else:
            self.gB = torch.zeros_like(self.gF)
        self.g = self.gF + self.gB
        self.use_csr = use_csr and ff.num_edges > 0
        if self.use_csr:
            self._build_csr(g)

    def _build_csr(self, g: torch.Tensor) -> None:
        ff, N, D = self.ff, self.N, self.D
        i, j = ff.i, ff.j
        order = None
        if i.numel() > 1 and not bool((i[1:] >= i[:-1]).all()):
            order = torch.argsort(i * N + j)
            i, j, g = i[order], j[order], g[order]
        counts = torch.bincount(i, minlength=N)
        crow = torch.zeros(N + 1, dtype=torch.long, device=i.device)
        crow[1:] = torch.cumsum(counts, 0)
        # one CSR matrix per component, sharing the row pointers and column indices
        with warnings.catch_warnings():  # "CSR support is in beta": a one-time notice, not for our users
            warnings.simplefilter("ignore", UserWarning)
            self.G = [torch.sparse_csr_tensor(crow, j, g[:, d].contiguous(), size=(N, N), check_invariants=False)
                      for d in range(D)]

    def pressure_sum(self, p: torch.Tensor) -> torch.Tensor:
        """Σ_j V0 (p_i + p_j) ∇W_ij + Σ_b V_b p_i ∇W_ib (boundary one-sided, p_b := 0). (N, D)."""
        if self.use_csr:
            Gp = torch.stack([torch.mv(G, p) for G in self.G], dim=1)
        else:
            Gp = scatter_sum(self.V0 * self.ff.gradW * p[self.ff.j].unsqueeze(-1), self.ff.i, self.N)
        return p.unsqueeze(1) * self.g + Gp

    def divergence(self, u: torch.Tensor, ub_term: torch.Tensor | None) -> torch.Tensor:
        """D_i = Σ_j V0 (u_i − u_j)·∇W_ij + Σ_b V_b (u_i − v_b)·∇W_ib  (= Dφ_i/Dt). (N,).

        ``ub_term`` is the precomputed Σ_b V_b v_b·∇W_ib (constant during the iterations).
        """
        if self.use_csr:
            Gu = torch.mv(self.G[0], u[:, 0].contiguous())
            for d in range(1, self.D):
                Gu = Gu + torch.mv(self.G[d], u[:, d].contiguous())
        else:
            Gu = scatter_sum((self.V0 * self.ff.gradW * u[self.ff.j]).sum(-1), self.ff.i, self.N)
        out = rowdot(u, self.g) - Gu
        if ub_term is not None:
            out = out - ub_term
        return out

    def boundary_velocity_term(self, vb: torch.Tensor) -> torch.Tensor | None:
        """Σ_b V_b v_b·∇W_ib for fluid particles (None without boundary pairs)."""
        fb = self.fb
        if fb is None or fb.num_edges == 0:
            return None
        return scatter_sum(self.Vb.index_select(0, fb.j) * (vb.index_select(0, fb.j) * fb.gradW).sum(-1), fb.i, self.N)


def volume_ratio(ff: Pairs, fb: Pairs | None, V0: float, Vb: torch.Tensor | None, W0: float) -> torch.Tensor:
    """φ_i = Σ_{j∈F} V0 W_ij + Σ_{b∈B} V_b W_ib, self included (eq. 15). (N,)."""
    phi = torch.full((ff.n,), V0 * W0, dtype=ff.W.dtype, device=ff.W.device)
    phi = phi + scatter_sum(V0 * ff.W, ff.i, ff.n)
    if fb is not None and fb.num_edges:
        phi = phi + scatter_sum(Vb.index_select(0, fb.j) * fb.W, fb.i, ff.n)
    return phi


def dfsph_factor(op: PairOperator, rho: torch.Tensor, zeta: torch.Tensor) -> torch.Tensor:
    """VFSPH factor A_i = ζ_i |g_i|²/m_i + Σ_j ζ_j V0² |∇W_ij|² / m_j, m = ρ̄ V0 (PHYSICS Step 1.6, App. A.1).

    With ζ ≡ 1 this is the DFSPH factor of [BK17] written for volumes. Boundary neighbours enter
    g_i only (they do not move).
    """
    ff, V0 = op.ff, op.V0
    m = rho * V0
    second = scatter_sum((zeta / m)[ff.j] * (V0 * V0) * (ff.gradW * ff.gradW).sum(-1), ff.i, ff.n)
    return zeta * (op.g * op.g).sum(-1) / m + second


@dataclass
class SolveInfo:
    """Per-scene outcome of one pass: iterations (S,), final mean residual (S,), hit the cap (S,)."""

    iterations: torch.Tensor
    error: torch.Tensor
    capped: torch.Tensor


def _jacobi(op: PairOperator, u: torch.Tensor, vb_term, residual_fn, dt: float, A: torch.Tensor,
            rho: torch.Tensor, zeta: torch.Tensor, scene: torch.Tensor, num_scenes: int, counts: torch.Tensor,
            tol: float, min_it: int, max_it: int, p_init: torch.Tensor | None, A_min=0.0):
    """Shared Jacobi loop of both passes. Returns (u, a_total, P_total, SolveInfo).

    Particles with A_i ≤ A_min (isolated, PHYSICS Step 1.6) get no pressure.
    """
    V0 = op.V0
    inv = torch.where(A > A_min, 1.0 / (dt * dt * V0 * A.clamp_min(1e-300)), torch.zeros_like(A))
    a_total = torch.zeros_like(u)
    P = torch.zeros_like(A)
    if p_init is not None:
        a = -op.pressure_sum(p_init) / rho.unsqueeze(1)
        u = u + dt * zeta.unsqueeze(1) * a
        a_total = a_total + a
        P = P + p_init
    iters = torch.zeros(num_scenes, dtype=torch.long, device=u.device)
    err = torch.zeros(num_scenes, dtype=u.dtype, device=u.device)
    active_s = torch.ones(num_scenes, dtype=torch.bool, device=u.device)
    for it in range(max_it + 1):
        r = residual_fn(op.divergence(u, vb_term))
        err = scatter_sum(r, scene, num_scenes) / counts
        if it >= min_it:
            active_s = active_s & (err > tol)
        if it == max_it or not bool(active_s.any()):
            break
        active = active_s[scene]
        p = torch.where(active, r * inv, torch.zeros_like(r))
        a = -op.pressure_sum(p) / rho.unsqueeze(1)
        u = u + dt * zeta.unsqueeze(1) * a
        a_total = a_total + a
        P = P + p
        iters = iters + active_s.long()
    capped = err > tol
    return u, a_total, P, SolveInfo(iterations=iters, error=err, capped=capped)


def solve_divergence(op: PairOperator, u: torch.Tensor, vb: torch.Tensor | None, dt: float, A: torch.Tensor,
                     rho: torch.Tensor, zeta: torch.Tensor, n_neighbors: torch.Tensor, n_min: int,
                     scene: torch.Tensor, num_scenes: int, counts: torch.Tensor, tol: float, min_it: int,
                     max_it: int, p_init: torch.Tensor | None = None, phi: torch.Tensor | None = None,
                     mode: str = "dfsph", A_min=0.0):
    """Divergence-free pass (Algorithm 1 Step 2; PHYSICS §3 Step 2).

    Residual r_i = max(dt D_i, 0) where particle i has at least ``n_min`` neighbours, else 0
    (``mode="dfsph"``); ``mode="imm_code"`` uses the incompressibility residual max(φ − 1 + dt D, 0).

    Args:
        u: (N, D) mixture velocity v̄ (working copy; not modified).
        vb: (M, D) boundary velocities.
        A: (N,) factor; rho: (N,) ρ̄; zeta: (N,) mobility ζ (ones without mobility correction).

    Returns:
        (u_new, a_total (N, D) the summed pressure acceleration to distribute by eq. 11,
        P (N,) accumulated pressure in Pa, SolveInfo).
    """
    vb_term = op.boundary_velocity_term(vb) if vb is not None else None
    if mode == "imm_code":
        assert phi is not None

        def res(Dv):
            return (phi - 1.0 + dt * Dv).clamp_min(0.0)
    else:
        ok = n_neighbors >= n_min

        def res(Dv):
            return torch.where(ok, (dt * Dv).clamp_min(0.0), torch.zeros_like(Dv))
    return _jacobi(op, u, vb_term, res, dt, A, rho, zeta, scene, num_scenes, counts, tol, min_it, max_it, p_init,
                   A_min)


def solve_incompressibility(op: PairOperator, phi: torch.Tensor, u: torch.Tensor, vb: torch.Tensor | None,
                            dt: float, A: torch.Tensor, rho: torch.Tensor, zeta: torch.Tensor,
                            scene: torch.Tensor, num_scenes: int, counts: torch.Tensor, tol: float, min_it: int,
                            max_it: int, p_init: torch.Tensor | None = None, A_min=0.0):
    """Incompressibility pass (Algorithm 1 Step 5): residual r_i = max(φ_i − 1 + dt D_i, 0).

    φ is the volume ratio at the start of the step (positions move only in Step 6); the
    predicted ratio after the step is φ + dt Dφ/Dt. Same returns as :func:`solve_divergence`.
    """
    vb_term = op.boundary_velocity_term(vb) if vb is not None else None

    def res(Dv):
        return (phi - 1.0 + dt * Dv).clamp_min(0.0)
    return _jacobi(op, u, vb_term, res, dt, A, rho, zeta, scene, num_scenes, counts, tol, min_it, max_it, p_init,
                   A_min)
