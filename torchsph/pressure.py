"""Volume-based DFSPH (VFSPH): divergence-free and incompressibility solves on the volume ratio.

The solver works on the volume ratio φ_i = Σ_j V0 W_ij + Σ_b V_b W_ib (eq. 15) instead of the
density, so it applies unchanged to mixtures whose rest density varies with α (physics.md §3
Steps 2 and 5). Both passes are Jacobi iterations on pressure increments p_i = r_i/(dt² V0 A_i)
with the factor A_i of physics.md §A.1 (one update removes an isolated residual exactly, test U9).

Scenes of a batch converge independently: a scene whose mean residual fell below the tolerance
(after ``min_iterations``) stops updating while the others iterate. The host checks convergence
every ``check_every`` iterations (1 on the eager CPU path; a chunk of iterations runs on the device
between checks when compiled, and an iteration after convergence is an exact no-op, so the result
does not depend on the chunk size).

Pair sums inside the iterations use V0 ∇W_ij built once per step:
    Σ_j V0 (p_i + p_j)∇W_ij = p_i g_i^F + G p,     Σ_j V0 (u_i − u_j)·∇W_ij = u_i·g_i^F − Σ_d (G_d u_d)_i,
with G either D CSR matrices (the edge layout, architecture.md §4: fastest eager on CPU) or gathers over the
padded (N, K) neighbour matrix (the dense layout: static shapes for the compiled step and
coalesced GPU loads). docs/performance.md has the measurements behind the choice.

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

__all__ = ["PairOperator", "volume_ratio", "dfsph_factor", "factor_floor", "solve_divergence",
           "solve_incompressibility", "SolveInfo"]


class PairOperator:
    """The fluid–fluid ∇W sums of the pressure passes, plus the boundary vectors, for one step.

    Edge layout: D CSR matrices (N, N), ``G[d][i, j] = V0 ∂_d W_ij``, sharing row pointers and
    columns (G p for the pressure force, Σ_d G_d u_d for the divergence; architecture.md §4).
    Dense layout: the same sums as gathers over the (N, K) neighbour matrix, Σ_k G[:, k] p[J[:, k]]
    (no sparse format; static shapes, so the compiled step fuses gather, product and sum).

    Attributes:
        gF: (N, D) Σ_j V0 ∇W_ij over fluid neighbours.  gB: (N, D) Σ_b V_b ∇W_ib.  g = gF + gB.
    """

    def __init__(self, ff: Pairs, fb: Pairs | None, V0: float, Vb: torch.Tensor | None):
        N = ff.n
        D = ff.gradW.shape[-1]
        self.N, self.D, self.V0 = N, D, V0
        self.ff, self.fb, self.Vb = ff, fb, Vb
        g = V0 * ff.gradW
        self.gF = ff.sum(g)
        if fb is not None and fb.num_edges:
            self.gB = fb.sum(fb.at_j(Vb).unsqueeze(-1) * fb.gradW)
        else:
            self.gB = torch.zeros_like(self.gF)
        self.g = self.gF + self.gB
        self.dense = ff.dense
        self.empty = not ff.dense and ff.num_edges == 0  # no fluid–fluid pair: the sums over j are 0
        if self.dense:
            self.Gs = g.permute(2, 0, 1).contiguous()  # (D, N, K): components apart, so gathers vectorise over K
        elif not self.empty:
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
        if self.dense:
            pj = self.ff.at_j(p)
            Gp = torch.stack([(self.Gs[d] * pj).sum(1) for d in range(self.D)], dim=1)
        elif self.empty:
            Gp = torch.zeros_like(self.g)
        else:
            Gp = torch.stack([torch.mv(G, p) for G in self.G], dim=1)
        return p.unsqueeze(1) * self.g + Gp

    def divergence(self, u: torch.Tensor, ub_term: torch.Tensor | None) -> torch.Tensor:
        """D_i = Σ_j V0 (u_i − u_j)·∇W_ij + Σ_b V_b (u_i − v_b)·∇W_ib  (= Dφ_i/Dt). (N,).

        ``ub_term`` is the precomputed Σ_b V_b v_b·∇W_ib (constant during the iterations).
        """
        if self.dense:
            Gu = (self.Gs[0] * self.ff.at_j(u[:, 0])).sum(1)
            for d in range(1, self.D):
                Gu = Gu + (self.Gs[d] * self.ff.at_j(u[:, d])).sum(1)
        elif self.empty:
            Gu = torch.zeros_like(u[:, 0])
        else:
            Gu = torch.mv(self.G[0], u[:, 0].contiguous())
            for d in range(1, self.D):
                Gu = Gu + torch.mv(self.G[d], u[:, d].contiguous())
        out = rowdot(u, self.g) - Gu
        if ub_term is not None:
            out = out - ub_term
        return out

    def boundary_velocity_term(self, vb: torch.Tensor) -> torch.Tensor | None:
        """Σ_b V_b v_b·∇W_ib for fluid particles (None without boundary pairs)."""
        fb = self.fb
        if fb is None or fb.num_edges == 0:
            return None
        return fb.sum(fb.at_j(self.Vb) * rowdot(fb.at_j(vb), fb.gradW))


def volume_ratio(ff: Pairs, fb: Pairs | None, V0: float, Vb: torch.Tensor | None, W0: float) -> torch.Tensor:
    """φ_i = Σ_{j∈F} V0 W_ij + Σ_{b∈B} V_b W_ib, self included (eq. 15). (N,)."""
    phi = V0 * W0 + ff.sum(V0 * ff.W)
    if fb is not None and fb.num_edges:
        phi = phi + fb.sum(fb.at_j(Vb) * fb.W)
    return phi


def dfsph_factor(op: PairOperator, rho: torch.Tensor, zeta: torch.Tensor) -> torch.Tensor:
    """VFSPH factor A_i = ζ_i |g_i|²/m_i + Σ_j ζ_j V0² |∇W_ij|² / m_j, m = ρ̄ V0 (physics.md Step 1.6, §A.1).

    With ζ ≡ 1 this is the DFSPH factor of [BK17] written for volumes. Boundary neighbours enter
    g_i only (they do not move).
    """
    if getattr(op, "fused", False):  # the C++ pair pass (torchsph._ext)
        return op.factor(rho, zeta)
    ff, V0 = op.ff, op.V0
    m = rho * V0
    second = ff.sum(ff.at_j(zeta / m) * (V0 * V0) * rowdot(ff.gradW, ff.gradW))
    return zeta * (op.g * op.g).sum(-1) / m + second


@dataclass
class SolveInfo:
    """Per-scene outcome of one pass: iterations (S,), final mean residual (S,), hit the cap (S,)."""

    iterations: torch.Tensor
    error: torch.Tensor
    capped: torch.Tensor


def factor_floor(A_ref: float | None, rho: torch.Tensor, V0: float):
    """A_min = 1e-6 A_ref/m_i with m_i = ρ_i V0 (physics.md Step 1.6): particles with A_i ≤ A_min (isolated) get
    no pressure. ``A_ref`` is Σ_j V0²|∇W_ij|² of a full interior lattice particle
    (:func:`torchsph.pairs.lattice_factor`); None: A_min = 0 (only A_i = 0 gets none)."""
    return 0.0 if A_ref is None else 1e-6 * A_ref / (rho * V0)


def _jacobi_start(op: PairOperator, u: torch.Tensor, vb, dt, A: torch.Tensor, rho: torch.Tensor,
                  zeta: torch.Tensor, p_init: torch.Tensor | None, A_ref, num_scenes: int):
    """The Jacobi state before the first iteration: (u, a_total, P, iterations, error, active, it), inv and
    the boundary term Σ_b V_b v_b·∇W_ib (None without walls).

    Particles with A_i ≤ A_min (:func:`factor_floor`) get no pressure (inv = 0).
    """
    vb_term = op.boundary_velocity_term(vb) if vb is not None else None
    V0 = op.V0
    A_min = factor_floor(A_ref, rho, V0)
    inv = torch.where(A > A_min, 1.0 / (dt * dt * V0 * A.clamp_min(1e-300)), torch.zeros_like(A))
    a_total = torch.zeros_like(u)
    P = torch.zeros_like(A)
    if p_init is not None:
        p_init = 0.5 * p_init  # warm start: half the previous step's pressure
        a = -op.pressure_sum(p_init) / rho.unsqueeze(1)
        u = u + dt * zeta.unsqueeze(1) * a
        a_total = a_total + a
        P = P + p_init
    iters = torch.zeros(num_scenes, dtype=torch.long, device=u.device)
    err = torch.zeros(num_scenes, dtype=u.dtype, device=u.device)
    active_s = torch.ones(num_scenes, dtype=torch.bool, device=u.device)
    it = torch.zeros((), dtype=torch.long, device=u.device)
    return (u, a_total, P, iters, err, active_s, it), inv, vb_term


def _jacobi_iterations(op: PairOperator, carry, inv, vb_term, phi, nn, n_min, dt, rho, zeta, scene, num_scenes: int,
                       counts, tol, min_it: int, max_it: int, m: int):
    """``m`` Jacobi iterations on the device, no host sync.

    Iteration ``it``: r_i = max(φ_i − 1 + dt D_i, 0) (``phi`` None: max(dt D_i, 0)), 0 where the neighbour
    count ``nn`` is below ``n_min`` (``nn`` None: nowhere), the per-scene mean
    residual; a scene stays active while ``it < min_it`` or its residual exceeds ``tol``, and never past
    ``max_it``; active scenes take the update p_i = r_i inv_i. An iteration after a scene stopped leaves
    its state exactly unchanged, so any ``m`` gives the result of checking after every iteration.
    """
    u, a_total, P, iters, err, active_s, it = carry
    for _ in range(m):
        Dv = dt * op.divergence(u, vb_term)
        r = (Dv if phi is None else (phi - 1.0) + Dv).clamp_min(0.0)
        if nn is not None:
            r = torch.where(nn >= n_min, r, torch.zeros_like(r))
        err = scatter_sum(r, scene, num_scenes) / counts
        active_s = active_s & ((it < min_it) | (err > tol)) & (it < max_it)
        active = active_s.index_select(0, scene)
        p = torch.where(active, r * inv, torch.zeros_like(r))
        a = -op.pressure_sum(p) / rho.unsqueeze(1)
        u = u + dt * zeta.unsqueeze(1) * a
        a_total = a_total + a
        P = P + p
        iters = iters + active_s.long()
        it = it + 1
    return u, a_total, P, iters, err, active_s, it


def _jacobi(op: PairOperator, u: torch.Tensor, vb, phi, nn, n_min, dt, A: torch.Tensor,
            rho: torch.Tensor, zeta: torch.Tensor, scene: torch.Tensor, num_scenes: int, counts: torch.Tensor,
            tol: float, min_it: int, max_it: int, p_init: torch.Tensor | None, fuse=None, A_ref=None):
    """Shared Jacobi loop of both passes. Returns (u, a_total, P_total, SolveInfo).

    Residual as in :func:`_jacobi_iterations`.
    ``fuse`` (:class:`torchsph.fuse.Fuser`) compiles the start and the iterations and sets how many
    iterations run between host checks of convergence (default: eager, a check after each).
    """
    from .fuse import EAGER

    fuse = fuse or EAGER
    if getattr(op, "fused", False) and not fuse.enabled:  # the whole loop in one C++ op (torchsph._ext)
        u, a_total, P, iters, err = op.jacobi(u, vb, phi, nn, n_min, dt, A, rho, zeta, scene, num_scenes, counts, tol,
                                              min_it, max_it, p_init, A_ref)
        return u, a_total, P, SolveInfo(iterations=iters, error=err, capped=err > tol)
    m = max(1, fuse.check_every)
    carry, inv, vb_term = fuse(_jacobi_start)(op, u, vb, dt, A, rho, zeta, p_init, A_ref, num_scenes)
    step = fuse(_jacobi_iterations)
    done = 0
    while done <= max_it:
        carry = step(op, carry, inv, vb_term, phi, nn, n_min, dt, rho, zeta, scene, num_scenes, counts, tol, min_it,
                     max_it, m)
        done += m
        if not bool(carry[5].any()):  # the pass's one host sync per check
            break
    u, a_total, P, iters, err, _, _ = carry
    return u, a_total, P, SolveInfo(iterations=iters, error=err, capped=err > tol)


def solve_divergence(op: PairOperator, u: torch.Tensor, vb: torch.Tensor | None, dt: float, A: torch.Tensor,
                     rho: torch.Tensor, zeta: torch.Tensor, n_neighbors: torch.Tensor, n_min: int,
                     scene: torch.Tensor, num_scenes: int, counts: torch.Tensor, tol: float, min_it: int,
                     max_it: int, p_init: torch.Tensor | None = None, phi: torch.Tensor | None = None,
                     mode: str = "dfsph", fuse=None, A_ref=None):
    """Divergence-free pass (Algorithm 1 Step 2; physics.md §3 Step 2).

    Residual r_i = max(dt D_i, 0) where particle i has at least ``n_min`` neighbours, else 0
    (``mode="dfsph"``); ``mode="imm_code"`` uses the incompressibility residual max(φ − 1 + dt D, 0).

    Args:
        u: (N, D) mixture velocity v̄ (working copy; not modified).
        vb: (M, D) boundary velocities.
        A: (N,) factor; rho: (N,) ρ̄; zeta: (N,) mobility ζ (ones without mobility correction).
        p_init: the previous step's pressure (warm start from 0.5 p_init), or None.
        A_ref: the lattice factor of :func:`factor_floor` (particles with A_i ≤ 1e-6 A_ref/(ρ_i V0) get no
            pressure, physics.md Step 1.6); None: only those with A_i = 0.
        fuse: :class:`torchsph.fuse.Fuser` (compiled iterations, checks every ``check_every``); None: eager.

    Returns:
        (u_new, a_total (N, D) the summed pressure acceleration to distribute by eq. 11,
        P (N,) accumulated pressure in Pa, SolveInfo).
    """
    if mode == "imm_code":
        assert phi is not None
        nn = None
    else:
        phi, nn = None, n_neighbors
    return _jacobi(op, u, vb, phi, nn, n_min, dt, A, rho, zeta, scene, num_scenes, counts, tol, min_it, max_it,
                   p_init, fuse, A_ref)


def solve_incompressibility(op: PairOperator, phi: torch.Tensor, u: torch.Tensor, vb: torch.Tensor | None,
                            dt: float, A: torch.Tensor, rho: torch.Tensor, zeta: torch.Tensor,
                            scene: torch.Tensor, num_scenes: int, counts: torch.Tensor, tol: float, min_it: int,
                            max_it: int, p_init: torch.Tensor | None = None, fuse=None, A_ref=None):
    """Incompressibility pass (Algorithm 1 Step 5): residual r_i = max(φ_i − 1 + dt D_i, 0).

    φ is the volume ratio at the start of the step (positions move only in Step 6); the
    predicted ratio after the step is φ + dt Dφ/Dt. Same returns as :func:`solve_divergence`.
    """
    return _jacobi(op, u, vb, phi, None, 0, dt, A, rho, zeta, scene, num_scenes, counts, tol, min_it,
                   max_it, p_init, fuse, A_ref)
