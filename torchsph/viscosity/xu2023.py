"""IMM's phase viscosity (eq. 12 with eq. 10) and the solvent viscosity of ``ours`` (physics.md §3.3b),
in the form of IMM-code [XWW23] (physics.md A8): the phase velocity at i against the mixture velocity at j.

The mixture part uses the registered Laplacian (:func:`torchsph.viscosity.get_operator`: Monaghan by
default, Morris for the analytic flow tests); the drift drag keeps Monaghan's pair tensor T_i.

References:
    [XWW23] Y. Xu, X. Wang, J. Wang et al., "An Implicitly Stable Mixture Model for Dynamic
        Multi-fluid Simulations", SIGGRAPH Asia 2023 Conference Papers, 1–11.
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eqs. 10–12.
"""
from __future__ import annotations

from typing import Optional

import torch

from ..mixture import Scalar, _col, _edge, _t
from ..sph import ETA2, Pairs
from .operators import get_operator

__all__ = ["solvent_viscosity_accel", "phase_viscosity_accel"]


def _kinematic_flag(viscosity_units, like: torch.Tensor):
    """``viscosity_units`` as a bool (0-d or per particle (N,)): ``"dynamic"`` False, ``"kinematic"`` True, or a
    bool tensor of the scenes' readings gathered per particle (``params.kinematic[scene]``, physics.md A6)."""
    if isinstance(viscosity_units, torch.Tensor):
        return viscosity_units.to(device=like.device, dtype=torch.bool)
    if viscosity_units not in ("dynamic", "kinematic"):
        raise ValueError(f"viscosity_units must be 'dynamic' or 'kinematic', got {viscosity_units!r}")
    return torch.tensor(viscosity_units == "kinematic", device=like.device)


def _imm_viscosity(pairs_ff: Pairs, pairs_fb: Optional[Pairs], v_phase: torch.Tensor,
                   vbar: torch.Tensor, v_b: Optional[torch.Tensor], C_d: Scalar, nu: torch.Tensor,
                   V0: Scalar, Vb: Optional[Scalar], dim: int, wall_bc: str,
                   operator: str = "monaghan", nu_mix: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Shared operator of eqs. 10/12 in IMM-code form, with per-particle-and-phase ν (N, K) or (N, 1):

        a_k,i = 2(d+2) ν_k,i Σ_j V0 [(1 − C_d^i)(v_k^i − v̄_j) + C_d^i (v̄_i − v̄_j)]·x_ij/(r² + 0.01h²) ∇W_ij
              + 2(d+2) ν_k,i Σ_b V_b (v̄_i − v_b)·x_ib/(r² + 0.01h²) ∇W_ib        (noslip only).

    Written as v_k^i − v̄_j = v_k^{d,i} + (v̄_i − v̄_j), so that
    a_k = ν_k [Δ_Mon v̄ + (1 − C_d) T_i v_k^{d,i}] with T_i = 2(d+2) Σ_j V0 ∇W_ij ⊗ x_ij/(r² + 0.01h²).

    ``operator="morris"`` replaces the mixture part Δ_Mon v̄ by the Morris Laplacian (accurate for
    shear on lattices, physics.md §1.2; used by the analytic flow tests); the drift drag keeps T_i.

    ``nu_mix`` (N, 1): the viscosity of the C_d-weighted (mixture) part, a_k = (1 − C_d) ν_k [Δv̄ +
    T v_k^d] + C_d ν_mix Δv̄. With one viscosity for all phases (the solvent term) ν_mix = ν_k and
    this is the formula above; with per-phase μ_k (IMM) it keeps "C_d = 1 ⇒ no drift" (U21).
    """
    if wall_bc not in ("noslip", "slip"):
        raise ValueError(f"wall_bc must be 'noslip' or 'slip', got {wall_bc!r}")
    lap, T = imm_pair_sums(pairs_ff, pairs_fb, vbar, v_b, V0, Vb, dim, wall_bc, operator)
    vd = v_phase - vbar.unsqueeze(-2)
    drift_term = torch.einsum("nab,nkb->nka", T, vd)
    cd = _col(C_d, vbar, 2)
    if nu_mix is None:
        return nu.unsqueeze(-1) * (lap.unsqueeze(-2) + (1.0 - cd) * drift_term)
    nk = nu.unsqueeze(-1)
    return (1.0 - cd) * nk * (lap.unsqueeze(-2) + drift_term) + cd * nu_mix.unsqueeze(-1) * lap.unsqueeze(-2)


def imm_pair_sums(pairs_ff: Pairs, pairs_fb: Optional[Pairs], vbar: torch.Tensor, v_b: Optional[torch.Tensor],
                  V0: Scalar, Vb: Optional[Scalar], dim: int, wall_bc: str, operator: str = "monaghan"):
    """The pair sums of :func:`_imm_viscosity`: the mixture Laplacian Δv̄ (N, D) (walls with ``noslip``) and
    T_i = 2(d+2) Σ_j V0 ∇W_ij ⊗ x_ij/(r² + 0.01h²) (N, D, D)."""
    if getattr(pairs_ff, "fused", False):  # the C++ pair passes (torchsph._ext)
        return pairs_ff.passes.imm_pair_sums(pairs_ff, pairs_fb, vbar, v_b, V0, Vb, dim, wall_bc, operator)
    lap_op = get_operator(operator).laplacian
    lap = lap_op(pairs_ff, vbar, vbar, V0, dim)  # (N, D)
    if wall_bc == "noslip" and pairs_fb is not None and pairs_fb.num_edges > 0:
        if v_b is None or Vb is None:
            raise ValueError("viscosity: v_b and Vb are required with boundary pairs")
        lap = lap + lap_op(pairs_fb, vbar, v_b, Vb, dim)
    p = pairs_ff
    w = 2.0 * (dim + 2) * _edge(V0, p.j, vbar) / (p.r * p.r + ETA2 * p.h * p.h)
    T = p.sum((w.unsqueeze(-1) * p.gradW).unsqueeze(-1) * p.x_ij.unsqueeze(-2))
    return lap, T


def solvent_viscosity_accel(pairs_ff: Pairs, pairs_fb: Optional[Pairs], v_phase: torch.Tensor,
                            vbar: torch.Tensor, v_b: Optional[torch.Tensor], rho_bar: torch.Tensor,
                            C_d: Scalar, eta_f: Scalar, V0: Scalar, Vb: Optional[Scalar] = None,
                            dim: int = 3, wall_bc: str = "noslip",
                            viscosity_units="dynamic", operator: str = "monaghan") -> torch.Tensor:
    """Solvent (water) viscosity acceleration of physics.md §3.3b (eqs. 10/12 as IMM-code, A8):

        a_k,i^f = (2(d+2) η_f/ρ̄_i) Σ_j V0 [(1 − C_d^i)(v_k^i − v̄_j) + C_d^i (v̄_i − v̄_j)]·x_ij/(r² + 0.01h²) ∇W_ij
                + (2(d+2) η_f/ρ̄_i) Σ_b V_b (v̄_i − v_b)·x_ib/(r² + 0.01h²) ∇W_ib      (no-slip walls only).

    Deviation: the paper lists η_f (Table 1) but never uses it; eq. 12's garbled
    "∇²(v̄ + Σ_j v_k^d W_ij)" is read as phase velocity at i against mixture velocity at j (A8).
    The (1 − C_d) part is the only drag on drift. For C_d = 1 the pair forces are antisymmetric.
    ``viscosity_units="dynamic"`` (default, A6): η_f in Pa·s, ν = η_f/ρ̄. ``"kinematic"``: η_f is
    used directly as ν (the codes). Apply as v_k += dt a_k (no distribution factor).

    Args:
        pairs_ff: fluid–fluid pairs. pairs_fb: fluid–boundary pairs or None.
        v_phase: (N, K, D) phase velocities. vbar: (N, D) mixture velocity (Σ_k α_k v_k).
        v_b: (M, D) boundary velocities or None.
        rho_bar: (N,) mixture density.
        C_d: (N,) or float drag coefficient.
        eta_f: solvent viscosity, float or (N,).
        V0: rest volume, float or (N,). Vb: boundary volumes, float or (M,).
        dim: spatial dimension. wall_bc: ``"noslip"`` or ``"slip"``.
        viscosity_units: ``"dynamic"`` or ``"kinematic"``, or an (N,) bool tensor (True: kinematic) for a
            batch whose scenes read differently.

    Returns:
        (N, K, D) acceleration of each phase [m/s²].
    """
    kin = _kinematic_flag(viscosity_units, vbar)
    eta = _t(eta_f, vbar).expand(vbar.shape[0])
    nu = torch.where(kin, eta, eta / rho_bar)
    return _imm_viscosity(pairs_ff, pairs_fb, v_phase, vbar, v_b, C_d, nu.unsqueeze(-1), V0, Vb,
                          dim, wall_bc, operator)


def phase_viscosity_accel(pairs_ff: Pairs, pairs_fb: Optional[Pairs], v_phase: torch.Tensor,
                          vbar: torch.Tensor, v_b: Optional[torch.Tensor], rho0: torch.Tensor,
                          mu: torch.Tensor, C_d: Scalar, V0: Scalar, Vb: Optional[Scalar] = None,
                          dim: int = 3, wall_bc: str = "noslip",
                          viscosity_units="dynamic", operator: str = "monaghan",
                          alpha: Optional[torch.Tensor] = None) -> torch.Tensor:
    """IMM baseline phase viscosity (eq. 12 with eq. 10; physics.md §3.3b and the §B IMM protocol).

    The same operator as :func:`solvent_viscosity_accel`, with each phase's own viscosity μ_k:
    ν_k = μ_k/ρ_k^0 (``"dynamic"``, default; IMM-code's k_vis_inner = k_vis_inter = ν_k) or
    ν_k = μ_k (``"kinematic"``, i.e. μ_k,dyn = ρ_k ν_k). As the paper notes after eq. 12, Σ_k of the phase
    momenta is not conservative unless all μ_k/ρ_k are equal.

    Deviation (with ``alpha`` given, as the ``imm`` method does): the C_d-weighted mixture part
    uses the mixture viscosity ν̄ = Σ_k α_k μ_k,dyn / ρ̄ for every phase, and only the (1 − C_d) part
    the phase's own ν_k — the distribution rule of eq. 11 applied to viscosity. Otherwise phases
    with different μ_k/ρ_k drift apart even at C_d = 1 (no drag blocking), contradicting U21.

    Args:
        pairs_ff, pairs_fb, v_phase, vbar, v_b, C_d, V0, Vb, dim, wall_bc: as in
            :func:`solvent_viscosity_accel`.
        rho0: (K,) or (N, K) phase rest densities.
        mu: (K,) or (N, K) phase viscosities μ_k [Pa·s] (or m²/s with ``"kinematic"``).
        viscosity_units: ``"dynamic"`` or ``"kinematic"``, or an (N,) bool tensor (True: kinematic).

    Returns:
        (N, K, D) acceleration of each phase [m/s²].
    """
    kin = _kinematic_flag(viscosity_units, vbar)
    N, K = vbar.shape[0], v_phase.shape[1]
    mu_t = _t(mu, vbar).expand(N, K)
    rho_t = _t(rho0, vbar).expand(N, K)
    kin_k = kin.unsqueeze(-1) if kin.dim() else kin
    nu = torch.where(kin_k, mu_t, mu_t / rho_t)
    nu_mix = None
    if alpha is not None:  # ν̄ = Σ_k α_k μ_k,dyn / ρ̄, μ_k,dyn = ρ_k ν_k where kinematic
        nu_mix = ((alpha * torch.where(kin_k, rho_t * mu_t, mu_t)).sum(-1) / (alpha * rho_t).sum(-1)).unsqueeze(-1)
    return _imm_viscosity(pairs_ff, pairs_fb, v_phase, vbar, v_b, C_d, nu, V0, Vb, dim, wall_bc, operator,
                          nu_mix)
