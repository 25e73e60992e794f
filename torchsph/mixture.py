"""Implicit mixture model ([XWW23] as used by [ZLS24] §3.2): mixture quantities, distribution of
mixture forces to the phases and phase transport (physics.md §2, §3 Step 6). The IMM-form
viscosities (eq. 12, physics.md §3.3b) are in :mod:`torchsph.viscosity.xu2023`.

Shapes: ``alpha (N, K)``, ``v_phase (N, K, D)``, ``vbar (N, D)``, ``rho0 (K,)`` or ``(N, K)``.
Per-scene parameters (C_d, η_f, C_f, dt, V0) are floats or tensors broadcastable to (N,).
Phase 0 = water, phase 1 = polymer. All functions are pure; inputs are never modified in place.

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eqs. 4–6, 10–14, 24–26.
    [XWW23] Y. Xu, X. Wang, J. Wang et al., "An Implicitly Stable Mixture Model for Dynamic
        Multi-fluid Simulations", SIGGRAPH Asia 2023 Conference Papers, 1–11.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple, Union

import torch

from .sph import ETA2, Pairs

__all__ = [
    "mixture_velocity",
    "drift_velocity",
    "mixture_density",
    "distribution_factor",
    "mobility",
    "distribute",
    "bonded_drag_rate",
    "bonded_drift_drag",
    "drift_flux_velocity",
    "phase_fluxes",
    "theta_of_outflow",
    "transport_change",
    "phase_transport",
]

Scalar = Union[float, torch.Tensor]

#: α below which a phase's velocity is released to v̄ (physics.md Step 6.4).
EPS_ALPHA = 1e-6


def _t(x: Scalar, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)


def _col(x: Scalar, like: torch.Tensor, extra: int) -> torch.Tensor:
    """Tensor of ``like``'s dtype with ``extra`` trailing singleton dims if it is not 0-d."""
    t = _t(x, like)
    return t.reshape(t.shape + (1,) * extra) if t.dim() > 0 else t


def _edge(V: Scalar, idx: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    t = _t(V, like)
    return t[idx] if t.dim() > 0 else t


# --------------------------------------------------------------------------------------------
# mixture quantities (physics.md §2)


def mixture_velocity(alpha: torch.Tensor, v_phase: torch.Tensor) -> torch.Tensor:
    """Volume-averaged mixture velocity v̄ = Σ_k α_k v_k (eq. 5).

    Args:
        alpha: (N, K) volume fractions.
        v_phase: (N, K, D) phase velocities.

    Returns:
        (N, D) v̄.
    """
    return torch.einsum("nk,nkd->nd", alpha, v_phase)


def drift_velocity(v_phase: torch.Tensor, vbar: torch.Tensor) -> torch.Tensor:
    """Drift velocities v_k^d = v_k − v̄ (eq. 4); Σ_k α_k v_k^d = 0 when v̄ is eq. 5.

    Args:
        v_phase: (N, K, D) phase velocities.
        vbar: (N, D) mixture velocity.

    Returns:
        (N, K, D) v_k^d.
    """
    return v_phase - vbar.unsqueeze(-2)


def mixture_density(alpha: torch.Tensor, rho0: torch.Tensor) -> torch.Tensor:
    """Mixture rest density ρ̄ = Σ_k α_k ρ_k^0 (eq. 6). The particle mass is m = ρ̄ V0.

    Args:
        alpha: (N, K) volume fractions.
        rho0: (K,) or (N, K) phase rest densities [kg/m³].

    Returns:
        (N,) ρ̄.
    """
    return (alpha * _t(rho0, alpha)).sum(-1)


def distribution_factor(alpha: torch.Tensor, rho0: torch.Tensor, C_d: Scalar,
                        rho_bar: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Distribution factor f_k = C_d + (1 − C_d) ρ̄/ρ_k^0 (eqs. 11, 26; physics.md §2).

    Σ_k α_k ρ_k f_k = ρ̄ exactly (mass-weighted momentum of a mixture force is preserved);
    C_d = 1 gives f_k = 1 (no drift), C_d = 0 gives f_k = ρ̄/ρ_k (free drift).

    Args:
        alpha: (N, K) volume fractions.
        rho0: (K,) or (N, K) phase rest densities.
        C_d: (N,) or float drag coefficient (eq. 32).
        rho_bar: optional precomputed (N,) ρ̄.

    Returns:
        (N, K) f_k.
    """
    rb = mixture_density(alpha, rho0) if rho_bar is None else rho_bar
    cd = _col(C_d, alpha, 1)
    return cd + (1.0 - cd) * rb.unsqueeze(-1) / _t(rho0, alpha)


def mobility(alpha: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Phase mobility ζ = Σ_k α_k f_k ≥ 1 (physics.md §2, A14): v̄ changes by ζ a dt under eq. 11.

    Args:
        alpha: (N, K) volume fractions.
        f: (N, K) distribution factors.

    Returns:
        (N,) ζ.
    """
    return (alpha * f).sum(-1)


def distribute(v_phase: torch.Tensor, accel: torch.Tensor, f: torch.Tensor,
               dt: Scalar) -> torch.Tensor:
    """Distribute a mixture acceleration to the phases: v_k += dt f_k a (eqs. 11, 24 + 26).

    Args:
        v_phase: (N, K, D) phase velocities.
        accel: (N, D) mixture acceleration a = M̄/ρ̄ (pressure or ∇·σ̄).
        f: (N, K) distribution factors (:func:`distribution_factor`).
        dt: time step, float or (N,).

    Returns:
        (N, K, D) new phase velocities.
    """
    return v_phase + _col(dt, accel, 2) * f.unsqueeze(-1) * accel.unsqueeze(-2)


#: ε of :func:`bonded_drag_rate`: keeps the rate finite at C_d = 1 (the drift is then damped by
#: 1/(1 + (1 − C_d0) dt/(ε λ)) per step, 1/176 at C_d0 = 0.3, λ = 4 ms, dt = 1 ms).
BONDED_DRAG_EPS = 1e-3


def bonded_drag_rate(C_d: Scalar, C_d0: Scalar, relaxation_time: Scalar,
                     eps: float = BONDED_DRAG_EPS) -> torch.Tensor:
    """Relative (interphase) drag rate of the bonding network, k = (C_d − C_d0) / ((1 − C_d + ε) λ) [1/s]
    (``material.bonded_drag``; physics.md Step 1.3b).

    **Not in the paper** (an extension; docs/physics_decisions.md section 3, item 7): in [ZLS24] the network
    enters only through f_k (eq. 11), which scales the drift's drive and the solvent drag alike by (1 − C_d),
    so the terminal drift does not depend on C_d (physics.md A.4). This rate is zero at C_d = C_d0 (the IMM's
    eqs. 10/12 unchanged) and grows without bound as C_d → 1 (a fully bonded neighbourhood freezes the
    drift). Its time scale is the polymer relaxation time λ: no particle size, so no resolution dependence.

    Args:
        C_d: (N,) drag coefficient (eq. 32), in [C_d0, 1].
        C_d0: basic drag, float or (N,).
        relaxation_time: λ [s], float or (N,).
        eps: keeps k finite at C_d = 1.

    Returns:
        (N,) k ≥ 0; exactly 0 where C_d = C_d0.
    """
    cd = torch.as_tensor(C_d)
    c0, lam = _t(C_d0, cd), _t(relaxation_time, cd)
    return torch.clamp(cd - c0, min=0.0) / ((1.0 - cd + eps) * lam)


def bonded_drift_drag(alpha: torch.Tensor, v_phase: torch.Tensor, rho0: torch.Tensor, C_d: Scalar,
                      C_d0: Scalar, relaxation_time: Scalar, dt: Scalar,
                      eps: float = BONDED_DRAG_EPS) -> torch.Tensor:
    """Implicit (backward-Euler) interphase drag of the bonding network on every phase velocity
    (``material.bonded_drag``; physics.md Step 1.3b; not in the paper, see :func:`bonded_drag_rate`):

        v_m = Σ_k α_k ρ_k v_k / ρ̄,   v_k ← v_m + (v_k − v_m) / (1 + k dt),   k = bonded_drag_rate(C_d, …).

    The drift is relaxed about the mass-averaged velocity v_m, so the mass-weighted momentum Σ_k α_k ρ_k v_k
    is unchanged (the interphase forces M_k = α_k ρ_k Δv_k/dt sum to zero, as eq. 9's, U21) and the kinetic
    energy only falls (its drift part ½Σ_k α_k ρ_k |v_k − v_m|² is scaled by 1/(1 + k dt)² ≤ 1). The
    volume-averaged v̄ moves by (1 − 1/(1 + k dt))(v_m − v̄), a drift-sized change that the following
    incompressibility solve (Step 5) sees and corrects. Unconditionally stable. Where k = 0 (C_d = C_d0: no
    network) the velocities are returned bit-identical.

    Args:
        alpha: (N, K) volume fractions.
        v_phase: (N, K, D) phase velocities.
        rho0: (K,) or (N, K) phase rest densities.
        C_d: (N,) drag coefficient (eq. 32).
        C_d0: basic drag, float or (N,).
        relaxation_time: λ [s], float or (N,).
        dt: time step, float or (N,).
        eps: see :func:`bonded_drag_rate`.

    Returns:
        (N, K, D) new phase velocities.
    """
    k = bonded_drag_rate(_t(C_d, alpha).expand(alpha.shape[:1]), C_d0, relaxation_time, eps)
    w = alpha * _t(rho0, alpha)  # (N, K) α_k ρ_k
    m = w.sum(-1)  # ρ̄; 0 only in an emitter's empty slots, which keep their velocities (k = 0 there)
    k = torch.where(m > 0, k, torch.zeros_like(k))
    vm = torch.einsum("nk,nkd->nd", w, v_phase) / torch.where(m > 0, m, torch.ones_like(m)).unsqueeze(-1)
    scale = 1.0 / (1.0 + k * _t(dt, alpha))
    new = vm.unsqueeze(-2) + scale.reshape(-1, 1, 1) * (v_phase - vm.unsqueeze(-2))
    return torch.where((k > 0).reshape(-1, 1, 1), new, v_phase)


# --------------------------------------------------------------------------------------------
# phase transport (eqs. 13-14; physics.md Step 6)


def drift_flux_velocity(alpha: torch.Tensor, v_phase: torch.Tensor) -> torch.Tensor:
    """u_k = α_k (v_k − v̄) of eq. 13 (N, K, D), written as Σ_l (α_k α_l)(v_k − v_l).

    Equal when Σ_l α_l = 1; this form is exactly zero when the phase velocities are equal (no round-off drift from
    Σα ≠ 1 in the last bit, so C_d = 1 keeps α bit-identical, physics.md I3) and, for K = 2, Σ_k u_k = 0 exactly.
    """
    w = alpha.unsqueeze(-1) * alpha.unsqueeze(-2)  # (N, K, K), symmetric
    dv = v_phase.unsqueeze(-2) - v_phase.unsqueeze(-3)  # (N, K, K, D): v_k − v_l
    return (w.unsqueeze(-1) * dv).sum(-2)  # (N, K, D)


def phase_fluxes(pairs_ff: Pairs, alpha: torch.Tensor, v_phase: torch.Tensor, vbar: torch.Tensor,
                 V0: Scalar, C_f: Scalar, dt: Scalar) -> torch.Tensor:
    """Pair volume-fraction fluxes over one step (eqs. 13, 14 times dt; physics.md Step 6.1–6.2):

        u_k^i = α_k^i (v_k^i − v̄_i)  (computed as Σ_l α_k α_l (v_k − v_l), see below),
        F_k,ij = −dt V0 (u_k^i + u_k^j)·∇W_ij + dt C_f V0 (α_k^i − α_k^j)(x_ij·∇W_ij)/(r² + 0.01h²).

    Deviation (A9): eq. 14 is written as "∇²α" without V_j or dt; restored here, so the effective
    diffusivity is D = C_f/2 [m²/s]. F_k,ji = −F_k,ij and Σ_k F_k,ij = 0 (when Σ_k α_k = 1).
    Self pairs get zero flux. ``C_f``, ``dt`` and ``V0`` are taken at the target i (pairs never
    cross scenes).

    Args:
        pairs_ff: fluid–fluid pairs (both orientations).
        alpha: (N, K). v_phase: (N, K, D). vbar: (N, D) the Step-5 mixture velocity.
        V0, C_f, dt: floats or (N,).

    Returns:
        (E, K) F_k,ij, the change of α_k^i due to pair (i, j).
    """
    p = pairs_ff
    u = drift_flux_velocity(alpha, v_phase)
    adv = ((p.at_i(u) + p.at_j(u)) * p.gradW.unsqueeze(-2)).sum(-1)  # (E, K)
    lap_w = (p.x_ij * p.gradW).sum(-1) / (p.r * p.r + ETA2 * p.h * p.h)  # (E,)
    diff = (p.at_i(alpha) - p.at_j(alpha)) * lap_w.unsqueeze(-1)
    scale = (_edge(dt, p.i, alpha) * _edge(V0, p.i, alpha))
    scale = scale.unsqueeze(-1) if scale.dim() > 0 else scale
    cf = _edge(C_f, p.i, alpha)
    cf = cf.unsqueeze(-1) if cf.dim() > 0 else cf
    F = scale * (cf * diff - adv)
    return F * (p.i != p.j).to(F.dtype).unsqueeze(-1)


def _theta_limiter(pairs_ff: Pairs, alpha: torch.Tensor, F: torch.Tensor):
    """One-pass conservative positivity limiter (physics.md Step 6.3): θ_i, per-pair θ_ij."""
    p = pairs_ff
    theta = theta_of_outflow(alpha, p.sum(torch.clamp(F, max=0.0)))
    return theta, torch.minimum(p.at_i(theta), p.at_j(theta))


def theta_of_outflow(alpha: torch.Tensor, O: torch.Tensor) -> torch.Tensor:
    """θ_i = min(1, min_{k: O<0} α_k^i/(−O_k^i)), ≥ 0 (physics.md Step 6.3) from the outflow O_k^i = Σ_j min(F_k,ij, 0)
    (N, K). (N,)."""
    neg = O < 0
    ratio = torch.where(neg, alpha / torch.where(neg, -O, torch.ones_like(O)),
                        torch.full_like(O, float("inf")))
    theta = torch.clamp(ratio.min(dim=-1).values, max=1.0)  # (N,)
    return torch.clamp(theta, min=0.0)


def _exclusion_limiter(pairs_ff: Pairs, alpha: torch.Tensor, F: torch.Tensor, max_iter: int = 20):
    """Pair-exclusion limiter in the spirit of IMM-code (our reading, not a copy): repeatedly drop
    every pair that touches a particle whose update would make some α_k < 0, until none does.
    Dropping pairs symmetrically keeps the update conservative; it always terminates (after at
    most ``max_iter`` rounds all remaining offending pairs are dropped)."""
    p = pairs_ff
    valid = p.valid
    active = valid.clone()
    for it in range(max_iter + 1):
        dA = p.sum(F * active.to(F.dtype).unsqueeze(-1))
        bad = ((alpha + dA) < 0).any(dim=-1)
        if not bool(bad.any()):
            break
        active = active & ~p.at_i(bad) & ~p.at_j(bad)
    theta = torch.ones_like(alpha[:, 0])
    # θ_i = 0 marks particles that lost at least one pair (diagnostic only).
    lost = p.sum((valid & ~active).to(alpha.dtype)) > 0
    theta = torch.where(lost, torch.zeros_like(theta), theta)
    return theta, active.to(F.dtype)


def transport_change(pairs_ff: Pairs, alpha: torch.Tensor, v_phase: torch.Tensor, vbar: torch.Tensor, V0: Scalar,
                     C_f: Scalar, dt: Scalar, limiter: str):
    """Steps 6.1–6.3 of :func:`phase_transport`: the limited change dA_k^i = Σ_j θ_ij F_k,ij (N, K) and θ (N,)."""
    if getattr(pairs_ff, "fused", False):  # the C++ pair passes (torchsph._ext)
        return pairs_ff.passes.transport_change(pairs_ff, alpha, v_phase, vbar, V0, C_f, dt, limiter)
    p = pairs_ff
    F = phase_fluxes(p, alpha, v_phase, vbar, V0, C_f, dt)
    if limiter == "pairwise_theta":
        theta, w = _theta_limiter(p, alpha, F)
        Fl = F * w.unsqueeze(-1)
    elif limiter == "imm_exclusion":
        theta, w = _exclusion_limiter(p, alpha, F)
        Fl = F * w.unsqueeze(-1)
    else:
        theta = torch.ones_like(alpha[:, 0])
        Fl = F
    return p.sum(Fl), theta


def phase_transport(pairs_ff: Pairs, alpha: torch.Tensor, v_phase: torch.Tensor,
                    vbar: torch.Tensor, V0: Scalar, C_f: Scalar, dt: Scalar,
                    limiter: str = "pairwise_theta", eps_alpha: float = EPS_ALPHA
                    ) -> Tuple[torch.Tensor, torch.Tensor, Dict[str, torch.Tensor]]:
    """Volume-fraction transport by drift and diffusion (eqs. 13–14; physics.md Step 6.1–6.4).

    1. Pair fluxes F_k,ij (:func:`phase_fluxes`) at the pre-transport α and the Step-5 v̄.
    2. Limiter (``transport_limiter``):
       * ``"pairwise_theta"`` (default, replaces IMM-code's iterative exclusion):
         O_k^i = Σ_j min(F_k,ij, 0), θ_i = min(1, min_{k: O<0} α_k^i/(−O_k^i)),
         θ_ij = min(θ_i, θ_j), α_k^i += Σ_j θ_ij F_k,ij. Conserves every phase volume, keeps
         Σ_k α_k and guarantees α ≥ 0 (up to round-off).
       * ``"imm_exclusion"``: drop all pairs of particles that would go negative, iterate
         (our reading of IMM-code; conservative).
       * ``"none"``: α_k^i += Σ_j F_k,ij.
    3. Round-off guard: α ← max(α, 0), α ← α/Σ_k α on particles whose α changed (particles with
       no net flux are returned bit-identical). With ``"none"`` this guard is where
       non-conservation shows up (``max_guard_correction``).
    4. Release of drift: where α_k^new < ε_α, v_k ← v̄ (IMM-code's zero_out_small_drift).
    The driver then moves x with v̄ and recomputes ρ̄, m and v̄ = Σ_k α_k^new v_k.

    Args:
        pairs_ff: fluid–fluid pairs (both orientations) at x^n.
        alpha: (N, K) pre-transport fractions.
        v_phase: (N, K, D) phase velocities.
        vbar: (N, D) Step-5 mixture velocity.
        V0: rest volume, float or (N,).
        C_f: diffusion coefficient, float or (N,) (D = C_f/2).
        dt: time step, float or (N,).
        limiter: ``"pairwise_theta"``, ``"imm_exclusion"`` or ``"none"``.
        eps_alpha: drift-release threshold ε_α.

    Returns:
        alpha_new (N, K), v_phase_new (N, K, D), and a dict of 0-d tensors:
        ``max_guard_correction`` (largest |α change| made by step 3), ``frac_limited`` (fraction
        of particles with θ_i < 1), ``theta_min``.
    """
    if limiter not in ("pairwise_theta", "imm_exclusion", "none"):
        raise ValueError(f"limiter must be 'pairwise_theta', 'imm_exclusion' or 'none', got {limiter!r}")
    dA, theta = transport_change(pairs_ff, alpha, v_phase, vbar, V0, C_f, dt, limiter)
    raw = alpha + dA
    touched = (dA != 0).any(dim=-1, keepdim=True)
    clamped = torch.clamp(raw, min=0.0)
    s = clamped.sum(-1, keepdim=True)
    guarded = clamped / torch.where(s > 0, s, torch.ones_like(s))
    alpha_new = torch.where(touched, guarded, alpha)
    release = (alpha_new < eps_alpha).unsqueeze(-1)
    v_new = torch.where(release, vbar.unsqueeze(-2).expand_as(v_phase), v_phase)
    n = max(alpha.shape[0], 1)
    zero = alpha.new_zeros(())
    diag = {
        "max_guard_correction": (alpha_new - raw).abs().max() if alpha.numel() else zero,
        "frac_limited": (theta < 1).to(alpha.dtype).sum() / n,
        "theta_min": theta.min() if theta.numel() else alpha.new_ones(()),
    }
    return alpha_new, v_new, diag
