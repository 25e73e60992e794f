"""Semi-implicit (trapezoidal) conformation–velocity update of Step 4 (``ct_integrator: semi_implicit``).

The explicit Step 4 of Algorithm 1 (C^{n+1} from L(v*), then v += dt ∇·σ(C^{n+1})/ρ̄) is stable only for
dt ≲ 2/(k c_e), c_e = sqrt(G/ρ̄) the elastic shear-wave speed (physics.md §B.3) and G → G c_max in the
stretched state (physics.md §B.3b). At the paper's kinematic reading of the viscosities that is 0.05–0.6 ms
at s = 1 cm. This update treats the elastic coupling (stretching by the new velocity, force from the new
stress) with the θ-method, by default θ = ½ (``solver.ct_theta``; trapezoidal), which conserves the energy of
an undamped elastic wave for any dt (|g| = 1), where backward Euler (θ = 1) would damp it by
1/sqrt(1 + ω²dt²) per step. θ > ½ damps by about 1 − (θ − ½)ω²dt² per step (first order in time): the
grid-scale elastic modes that θ = ½ leaves ringing at ω dt ≫ 1 decay. One step (physics.md Step 4.3,
``semi_implicit``):

1. relaxation over dt/2, exact (:func:`torchsph.viscoelastic._exact_relaxation`, the Bernoulli solution of
   ``split_exact``, keeps C SPD): C^a;
2. the coupled stretch over dt with the velocity gradient L̄ = (1 − θ)L* + θL^{n+1} (L* from the
   post-Step-3 velocity v*, L^{n+1} from the unknown post-Step-4 velocity), as the Cayley map
   C^b = F C^a Fᵀ, F = (I − ½dt M̄)⁻¹(I + ½dt M̄) (M̄ = L̄, or L̄ᵀ for ``paper_literal``), and the momentum
   with the stress σ̄_θ = (1 − θ)σ(C^a) + θσ(C^b), σ(C) = G (C − I): v^{n+1} = v* + dt ζ/ρ̄ ∇·σ̄_θ,
   distributed to the phases by f_k (eq. 26; ζ = Σ_k α_k f_k is how much v̄ moves per unit of a dt);
3. relaxation over dt/2 again: C^{n+1} (Strang: second order, exact for L = 0).

Linearisation. C^b is linearised about the predictor L̄ = L* (C^b_* = F_* C^a F_*ᵀ):
C^b ≈ C^b_* + J(θ δM), δM = M(L₀(δv)), δv = v^{n+1} − v*, with J the exact derivative of the Cayley map,
J(δM) = P + Pᵀ, P = ½dt (I − ½dt M_*)⁻¹ δM (F_* + I) C^a F_*ᵀ (→ dt (δM C + C δM ᵀ) for small dt), and L₀
the velocity gradient of δv with the walls at rest (L is affine in v). This gives the linear system

    (I − θ²dt² A) δv = r,   A δv = (ζ/ρ̄) ∇·(G J(M(L₀ δv))/dt),   r = dt (ζ/ρ̄) ∇·((1 − θ)σ(C^a) + θσ(C^b_*)),

(θ² = ¼ at θ = ½: θ once in the stretch, once in the stress). Which C multiplies L: the Cayley map is the implicit
midpoint rule, so the stretch acts on the midpoint ½(C^a + C^b) — second order, SPD by congruence, and the
stretched state's tangent modulus G·C enters the operator, so the physics.md §B.3b waves are implicit too. A is not
symmetric (the difference-form gradient L₀ is not the adjoint of the symmetric divergence, C ≠ I, the
ζ/ρ̄ weights), so the system is solved by BiCGSTAB (:func:`torchsph.krylov.bicgstab`), matrix-free: one
operator call is one velocity-gradient pass and one stress-divergence pass. After the solve the force is
re-evaluated from the solved δv (a = ∇·σ̄_θ/ρ̄, one more operator call), so that momentum is conserved to
round-off whatever the Krylov residual (the symmetric divergence is antisymmetric pair by pair, and
Σ_k α_k ρ_k f_k = ρ̄); C^b is then the Cayley map with the actual L̄ = (1 − θ)L* + θL(v^{n+1}) — SPD — and
C^{n+1} follows by step 3. The SPD safeguard stays as a backstop: eigenvalues below ε_C after either
relaxation are clamped and counted.

What stays explicit: η_s (from L*, as in the explicit update), the solvent viscosity (Step 3), the
artificial stress and the β rate's dependence on α. The linearisation error is O(|δL|² dt²) per step.

Shapes: C (N, D, D), L (N, D, D) with L[n, a, b] = ∂v_a/∂x_b, velocities (N, D), per-particle numbers (N,).
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import torch

from . import krylov
from .viscoelastic import _exact_relaxation, _eye_like, _per, _stretch_gradient, _sym

__all__ = ["Predictor", "relax_half", "predict", "cayley_tangent", "theta_stress", "finish_conformation", "solve"]


class Predictor(NamedTuple):
    """The state of one coupled step about the predictor L̄ = L* (:func:`predict`)."""

    C_a: torch.Tensor  # (N, D, D) C after the first half relaxation
    C_b: torch.Tensor  # (N, D, D) Cayley map of C_a with M_* over dt (the predictor C^b_*)
    F: torch.Tensor  # (N, D, D) F_* = (I − ½dt M_*)⁻¹ (I + ½dt M_*)
    Pinv: torch.Tensor  # (N, D, D) (I − ½dt M_*)⁻¹
    flags: torch.Tensor  # (N,) bool: the first relaxation clamped an eigenvalue


def relax_half(C: torch.Tensor, dt, relaxation_time, b_rate, eps_C: float):
    """Exact relaxation −(1/λ)(C − I) − b (C − I) C over dt/2 (physics.md Step 4.3(b)). Returns (C, flags)."""
    inv_lam = 1.0 / _per(relaxation_time, C, 1)
    b = _per(b_rate, C, 1)
    return _exact_relaxation(C, 0.5 * _per(dt, C, 1), inv_lam, b, eps_C)


def _cayley(M: torch.Tensor, dt):
    """F = (I − ½dt M)⁻¹(I + ½dt M) and (I − ½dt M)⁻¹ (the Cayley map over dt)."""
    I = _eye_like(M)
    half = 0.5 * _per(dt, M, 2) * M
    Pinv = torch.linalg.inv(I - half)
    return Pinv @ (I + half), Pinv


def predict(C: torch.Tensor, L: torch.Tensor, dt, relaxation_time, b_rate, *, convected_form: str = "upper",
            eps_C: float) -> Predictor:
    """Steps 1 and 2 of the module docstring at δv = 0: C^a, the Cayley predictor C^b_* with M_* = M(L*)."""
    C_a, flags = relax_half(C, dt, relaxation_time, b_rate, eps_C)
    F, Pinv = _cayley(_stretch_gradient(L, convected_form), dt)
    return Predictor(C_a=C_a, C_b=_sym(F @ C_a @ F.transpose(-1, -2)), F=F, Pinv=Pinv, flags=flags)


def cayley_tangent(pred: Predictor, dM: torch.Tensor, dt) -> torch.Tensor:
    """J(δM): the derivative of C^b = F C^a Fᵀ with respect to M in the direction δM, at M_*.

    dF = ½dt (I − ½dt M_*)⁻¹ δM (F_* + I), so J = P + Pᵀ with P = dF C^a F_*ᵀ (exact; the Cayley map's
    Jacobian, linear in δM). For small dt, J ≈ dt (δM C + C δMᵀ).
    """
    I = _eye_like(dM)
    P = (0.5 * _per(dt, dM, 2)) * (pred.Pinv @ dM @ (pred.F + I) @ pred.C_a @ pred.F.transpose(-1, -2))
    return P + P.transpose(-1, -2)


def theta_stress(G: torch.Tensor, pred: Predictor, dL: Optional[torch.Tensor], dt, *, theta: float = 0.5,
                 convected_form: str = "upper") -> torch.Tensor:
    """σ̄_θ = (1 − θ)σ(C^a) + θσ(C^b_* + J(θ M(δL))) = G ((1 − θ)C^a + θC^b_* − I) + θ² G J(M(δL)) (physics.md
    Step 4.4 with σ(C) = G (C − I), G = c η_s/τ_σ (N,)); ``dL`` None: the predictor's part only."""
    Gc = G.reshape(G.shape + (1, 1))
    sigma = Gc * ((1.0 - theta) * pred.C_a + theta * pred.C_b - _eye_like(pred.C_a))
    if dL is None:
        return sigma
    return sigma + (theta * theta) * Gc * cayley_tangent(pred, _stretch_gradient(dL, convected_form), dt)


def finish_conformation(pred: Predictor, L_star: torch.Tensor, L_new: torch.Tensor, dt, relaxation_time, b_rate, *,
                        theta: float = 0.5, convected_form: str = "upper", eps_C: float):
    """C^{n+1}: the Cayley map of C^a with the θ-weighted L̄ = (1 − θ)L* + θL^{n+1} over dt, then the exact
    relaxation over dt/2. SPD for any dt (congruence, then the Bernoulli solution). Returns (C^{n+1}, flags)."""
    F, _ = _cayley(_stretch_gradient((1.0 - theta) * L_star + theta * L_new, convected_form), dt)
    C_b = _sym(F @ pred.C_a @ F.transpose(-1, -2))
    C_new, flags = relax_half(C_b, dt, relaxation_time, b_rate, eps_C)
    return C_new, flags | pred.flags


def solve(operator: Callable, rhs: torch.Tensor, scene: torch.Tensor, num_scenes: int, tol: float, max_iter: int):
    """The linear system (I − θ²dt² A) δv = r by BiCGSTAB from δv = 0, per scene (relative residual ‖r − Op δv‖/‖r‖
    ≤ ``tol``). ``operator``: δv → (I − θ²dt² A) δv. Returns (δv, :class:`torchsph.krylov.KrylovInfo`)."""
    return krylov.bicgstab(operator, rhs, None, scene, num_scenes, tol=tol, max_iter=max_iter)
