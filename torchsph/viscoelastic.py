"""Conformation-tensor viscoelasticity of [ZLS24] §4.1: dC/dt, its integrators, stress and force.

Shapes: ``C (N, D, D)`` SPD conformation tensors, ``grad_v (N, D, D)`` with
``grad_v[n, a, b] = ∂v_a/∂x_b`` (L of physics.md §0). Per-particle parameters (relaxation time λ,
thinning factor β, dt, concentration c, viscosity η_s) are floats or tensors broadcastable to (N,).
All functions are pure; inputs are never modified in place.

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eqs. 16–20, 25.
    [BTRD11] N. Balci, B. Thomases, M. Renardy, C. R. Doering, "Symmetric factorization of the
        conformation tensor in viscoelastic fluid models", J. Non-Newton. Fluid Mech. 166 (2011)
        546–553 (the paper's source of eq. 17; its ∇v is Lᵀ, physics.md A1).
    [FK04] R. Fattal, R. Kupferman, "Constitutive laws for the matrix-logarithm of the
        conformation tensor", J. Non-Newton. Fluid Mech. 123 (2004) 281–285 (not used: the
        ``split_exact`` integrator preserves SPD without the log transform).
    [GMS01] J. P. Gray, J. J. Monaghan, R. P. Swift, "SPH elastic dynamics", Comput. Methods Appl.
        Mech. Engrg. 190 (2001) 6641–6662 (the artificial stress against the tensile instability).
"""
from __future__ import annotations

from typing import Optional, Tuple, Union

import torch

from .kernels import cubic_spline
from .sph import Pairs, divergence_symmetric, gradient_diff, matvec

__all__ = [
    "beta_rate",
    "stress_time",
    "spd_flags",
    "spd_repair",
    "conformation_rate",
    "update_conformation",
    "spd_safeguard",
    "polymer_stress",
    "stress_divergence",
    "artificial_stress",
    "velocity_gradient",
    "steady_shear_conformation",
]

Scalar = Union[float, torch.Tensor]

#: smallest eigenvalue kept by the SPD safeguard (physics.md Step 4.3).
EPS_C = 1e-4


def _per(x: Scalar, like: torch.Tensor, extra: int) -> torch.Tensor:
    """``x`` as a tensor of ``like``'s dtype/device, with ``extra`` trailing singleton dims if it
    has any dims (so an (N,) tensor broadcasts against (N, D, D))."""
    t = torch.as_tensor(x, dtype=like.dtype, device=like.device)
    if t.dim() > 0:
        t = t.reshape(t.shape + (1,) * extra)
    return t


def _eye_like(C: torch.Tensor) -> torch.Tensor:
    return torch.eye(C.shape[-1], dtype=C.dtype, device=C.device).expand_as(C)


def _sym(C: torch.Tensor) -> torch.Tensor:
    return 0.5 * (C + C.transpose(-1, -2))


def _stretch_gradient(grad_v: torch.Tensor, convected_form: str) -> torch.Tensor:
    """The matrix M with convected term M C + C Mᵀ: L for "upper", Lᵀ for "paper_literal"."""
    if convected_form == "upper":
        return grad_v
    if convected_form == "paper_literal":
        return grad_v.transpose(-1, -2)
    raise ValueError(f"convected_form must be 'upper' or 'paper_literal', got {convected_form!r}")


def beta_rate(beta: Scalar, relaxation_time: Scalar, beta_scaling: str, like: Optional[torch.Tensor] = None):
    """The effective rate b of the term −b (C − I) C (physics.md A4): β ("rate") or β/λ ("giesekus").

    The one place of the Giesekus scaling: the conformation update and the β time-step limit
    (:meth:`torchsph.methods.ours.Ours.dt_limits`) both read b from here. ``like`` gives dtype and device
    (default: ``beta``'s, or ``relaxation_time``'s when only it is a tensor).
    """
    if like is None:
        like = next((t for t in (beta, relaxation_time) if isinstance(t, torch.Tensor)),
                    torch.empty((), dtype=torch.float64))
    b = torch.as_tensor(beta, dtype=like.dtype, device=like.device)
    if beta_scaling == "rate":
        return b
    if beta_scaling == "giesekus":
        return b / torch.as_tensor(relaxation_time, dtype=like.dtype, device=like.device)
    raise ValueError(f"beta_scaling must be 'rate' or 'giesekus', got {beta_scaling!r}")


def stress_time(relaxation_time: torch.Tensor, stress_time_scale: Union[str, float]) -> torch.Tensor:
    """τ_σ of σ = c η_s (C − I)/τ_σ (physics.md A2), shaped like ``relaxation_time``.

    ``stress_time_scale="lambda"`` (the default of ``material.stress_time_scale``): τ_σ = λ, the relaxation
    time itself (standard Oldroyd-B); a number: that fixed time in seconds (the literal reading).
    """
    if stress_time_scale == "lambda":
        return relaxation_time
    return torch.full_like(relaxation_time, float(stress_time_scale))


def conformation_rate(C: torch.Tensor, grad_v: torch.Tensor, relaxation_time: Scalar,
                      beta: Scalar, *, convected_form: str = "upper",
                      beta_scaling: str = "rate") -> torch.Tensor:
    """dC/dt of eq. 18 with s(C) = C − I (eq. 19).

    ``convected_form="upper"`` (default; physics.md A1, deviates from the paper's literal text):
        dC/dt = L C + C Lᵀ − (1/λ)(C − I) − b (C − I) C,
    the upper-convected Oldroyd-B/Giesekus-type law with L_ab = ∂v_a/∂x_b. The paper's eq. 17
    writes "C∇v + (∇v)ᵀC" in the continuum convention ∇v = Lᵀ; ``"paper_literal"`` uses
    C L + Lᵀ C (eq. 17 read with the SPH gradient of eq. 2, and VT-code), which is not objective.

    ``beta_scaling="rate"`` (default, A4): b = β [1/s]. ``"giesekus"``: b = β/λ.
    ``relaxation_time = inf`` gives 1/λ = 0 (no relaxation).

    Args:
        C: (N, D, D) conformation tensors.
        grad_v: (N, D, D) velocity gradients L.
        relaxation_time: λ [s], float or (N,).
        beta: β, float or (N,) (eq. 27, :func:`torchsph.rheology.thinning_factor`).
        convected_form: ``"upper"`` or ``"paper_literal"``.
        beta_scaling: ``"rate"`` or ``"giesekus"``.

    Returns:
        (N, D, D) dC/dt (symmetric when C is).
    """
    M = _stretch_gradient(grad_v, convected_form)
    I = _eye_like(C)
    S = C - I
    inv_lam = 1.0 / _per(relaxation_time, C, 2)
    b = beta_rate(beta, relaxation_time, beta_scaling, C)
    b = b.reshape(b.shape + (1, 1)) if b.dim() > 0 else b
    return M @ C + C @ M.transpose(-1, -2) - inv_lam * S - b * (S @ C)


def spd_safeguard(C: torch.Tensor, eps_C: float = EPS_C, return_flags: bool = False
                  ) -> Tuple[torch.Tensor, torch.Tensor]:
    """SPD safeguard of physics.md Step 4.3 (not in the paper).

    Flags tensors with min eig(C) ≤ ε_C cheaply by ``cholesky_ex(C − ε_C I).info``, and only on the
    flagged subset rebuilds C = Q max(Λ, ε_C) Qᵀ from ``eigh``. Stable runs flag nothing.

    Args:
        C: (N, D, D) symmetric tensors.
        eps_C: smallest eigenvalue kept.

    Returns:
        (C_safe (N, D, D), n_clamped 0-d int64 tensor: number of rebuilt tensors), or with
        ``return_flags`` the (N,) bool flags of the rebuilt tensors instead of their number.
    """
    flag = spd_flags(C, eps_C)
    return spd_repair(C, flag, eps_C), (flag if return_flags else flag.sum())


def spd_flags(C: torch.Tensor, eps_C: float = EPS_C) -> torch.Tensor:
    """(N,) bool: tensors with min eig(C) ≤ ε_C, by ``cholesky_ex(C − ε_C I).info`` (no host sync)."""
    return torch.linalg.cholesky_ex(C - eps_C * _eye_like(C)).info != 0


def spd_repair(C: torch.Tensor, flag: torch.Tensor, eps_C: float = EPS_C) -> torch.Tensor:
    """C with the flagged tensors rebuilt as Q max(Λ, ε_C) Qᵀ (``eigh`` on the flagged subset only; one host
    sync to learn whether any is flagged)."""
    if C.shape[0] == 0 or not bool(flag.any()):
        return C
    idx = flag.nonzero(as_tuple=True)[0]
    lam, Q = torch.linalg.eigh(C[idx])
    lam = torch.clamp(lam, min=eps_C)
    fixed = (Q * lam.unsqueeze(-2)) @ Q.transpose(-1, -2)
    out = C.clone()
    out[idx] = _sym(fixed)
    return out


def spd_repair_straight_through(C: torch.Tensor, flag: torch.Tensor, eps_C: float = EPS_C) -> torch.Tensor:
    """:func:`spd_repair` in the forward, the identity in the backward (the differentiable rollouts of
    :mod:`torchsph.diff`): the backward of ``eigh`` is unbounded for the nearly repeated eigenvalues that a
    tensor driven to the SPD boundary has, so the repair passes the gradient straight through."""
    if C.shape[0] == 0 or not bool(flag.any()):
        return C
    return C + (spd_repair(C.detach(), flag, eps_C) - C.detach())


def _cayley_stretch(C: torch.Tensor, M: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
    """C' = F C Fᵀ with F = (I − ½dt M)⁻¹(I + ½dt M): the Cayley (implicit-midpoint) solution of
    dC/dt = M C + C Mᵀ for constant M; an exact rotation when M is antisymmetric."""
    I = _eye_like(C)
    half = 0.5 * dt * M
    F = torch.linalg.solve(I - half, I + half)
    return _sym(F @ C @ F.transpose(-1, -2))


def _exact_relaxation(C: torch.Tensor, dt: torch.Tensor, inv_lam: torch.Tensor, b: torch.Tensor,
                      eps_C: float) -> Tuple[torch.Tensor, torch.Tensor]:
    """Exact solution over dt of dC/dt = −(1/λ)(C − I) − b (C − I) C in C's eigenbasis.

    Each eigenvalue c = 1 + u obeys the Bernoulli equation du/dt = −k u − b u², k = 1/λ + b:
        u(dt) = u0 e^{−k dt} / (1 + b u0 (1 − e^{−k dt})/k),
    written with φ(x) = (1 − e^{−x})/x (φ(0) = 1) so that k = 0 is safe. Keeps c > 0 for c0 > 0.
    Eigenvalues below ε_C (round-off only) are clamped and counted.
    """
    lam, Q = torch.linalg.eigh(C)
    k = inv_lam + b  # (N, 1) or scalar
    x = k * dt
    small = x.abs() < 1e-8
    x_safe = torch.where(small, torch.ones_like(x), x)
    phi = torch.where(small, 1.0 - 0.5 * x, -torch.expm1(-x_safe) / x_safe)
    u0 = lam - 1.0
    u = u0 * torch.exp(-x) / (1.0 + b * u0 * dt * phi)
    c = 1.0 + u
    bad = (c < eps_C).any(dim=-1)
    c = torch.clamp(c, min=eps_C)
    return _sym((Q * c.unsqueeze(-2)) @ Q.transpose(-1, -2)), bad


def _matrix_relaxation(C: torch.Tensor, dt: torch.Tensor, inv_lam: torch.Tensor, b: torch.Tensor,
                       eps_C: float) -> Tuple[torch.Tensor, torch.Tensor]:
    """:func:`_exact_relaxation` as a matrix function, without ``eigh`` (the differentiable rollouts of
    :mod:`torchsph.diff`): with U0 = C − I, C' = I + e^{−k dt} U0 (I + b dt φ(k dt) U0)⁻¹ — the same map
    of each eigenvalue, so the same C' up to round-off, but smooth at repeated eigenvalues (C = I), where
    the backward of ``eigh`` is infinite. No clamp: the tensors with an eigenvalue below ε_C are flagged
    (``cholesky_ex``) and left as they are."""
    k = inv_lam + b
    x = k * dt
    small = x.abs() < 1e-8
    x_safe = torch.where(small, torch.ones_like(x), x)
    phi = torch.where(small, 1.0 - 0.5 * x, -torch.expm1(-x_safe) / x_safe)
    I = _eye_like(C)
    U0 = C - I
    col = (lambda t: t.unsqueeze(-1) if isinstance(t, torch.Tensor) and t.dim() > 0 else t)
    c = col(b * dt * phi)
    out = I + col(torch.exp(-x)) * torch.linalg.solve(I + c * U0, U0)
    return _sym(out), spd_flags(out, eps_C)


def update_conformation(C: torch.Tensor, grad_v: torch.Tensor, dt: Scalar,
                        relaxation_time: Scalar, beta: Scalar, *, integrator: str = "euler",
                        convected_form: str = "upper", beta_scaling: str = "rate",
                        eps_C: float = EPS_C, return_flags: bool = False,
                        repair: bool = True, spectral: bool = True) -> Tuple[torch.Tensor, torch.Tensor]:
    """One conformation step C^n → C^{n+1} of eq. 18 (physics.md Step 4.3, ``ct_integrator``).

    ``integrator="euler"`` (default; the paper's explicit scheme):
        C ← C + dt · :func:`conformation_rate`, then C ← ½(C + Cᵀ), then :func:`spd_safeguard`
        (not in the paper). Needs dt ≤ λ (physics.md §B.3).
    ``integrator="split_exact"`` (unconditionally SPD): Strang splitting
        stretch(dt/2) → exact relaxation(dt) → stretch(dt/2),
    where stretch is the Cayley map of physics.md Step 4.3(a) and relaxation the exact Bernoulli
    solution of Step 4.3(b). Deviation from physics.md: the spec's Lie order (stretch, relax) is
    made symmetric (Strang) for second-order accuracy at the same cost (one ``eigh``).

    Args:
        C: (N, D, D) SPD conformation at step n.
        grad_v: (N, D, D) L (from the post-Step-3 velocities).
        dt: time step [s], float or (N,).
        relaxation_time: λ [s], float or (N,); ``inf`` disables relaxation.
        beta: β, float or (N,).
        integrator: ``"euler"`` or ``"split_exact"``.
        convected_form: ``"upper"`` or ``"paper_literal"`` (see :func:`conformation_rate`).
        beta_scaling: ``"rate"`` or ``"giesekus"``.
        eps_C: SPD safeguard threshold.

        return_flags: return the (N,) bool flags of the clamped tensors instead of their number.
        repair: ``False`` leaves the Euler safeguard's repair to the caller (:func:`spd_repair` with the
            returned flags; implies ``return_flags``): the update itself then has no host sync.
        spectral: ``split_exact`` relaxes in C's eigenbasis (``eigh``); ``False`` (the differentiable
            rollouts) uses :func:`_matrix_relaxation`, the same map without ``eigh``.

    Returns:
        (C_new (N, D, D), n_clamped 0-d int64 tensor: tensors touched by the safeguard).
    """
    if integrator == "euler":
        rate = conformation_rate(C, grad_v, relaxation_time, beta, convected_form=convected_form,
                                 beta_scaling=beta_scaling)
        C_new = _sym(C + _per(dt, C, 2) * rate)
        if not repair:
            return C_new, spd_flags(C_new, eps_C)
        return spd_safeguard(C_new, eps_C, return_flags)
    if integrator == "split_exact":
        M = _stretch_gradient(grad_v, convected_form)
        dt3 = _per(dt, C, 2)
        dt1 = _per(dt, C, 1)
        inv_lam = 1.0 / _per(relaxation_time, C, 1)
        b = beta_rate(beta, relaxation_time, beta_scaling, C)
        b = b.reshape(b.shape + (1,)) if b.dim() > 0 else b
        C1 = _cayley_stretch(C, M, 0.5 * dt3)
        C2, flags = (_exact_relaxation if spectral else _matrix_relaxation)(C1, dt1, inv_lam, b, eps_C)
        return _cayley_stretch(C2, M, 0.5 * dt3), (flags if return_flags or not repair else flags.sum())
    raise ValueError(f"integrator must be 'euler' or 'split_exact', got {integrator!r}")


def polymer_stress(C: torch.Tensor, c: Scalar, eta_s: Scalar, tau: Scalar) -> torch.Tensor:
    """Mixture polymer stress σ̄ = c η_s (C − I)/τ_σ (eqs. 16, 19, 20; physics.md A2, A3, Step 4.4).

    Deviations: eq. 20's "s(C − I)" is read as s(C) = C − I (A3, a typo: C − 2I would be a
    spurious tension at rest), and the 1/τ_σ factor (A2) makes σ a stress in Pa for η_s in Pa·s.
    With ``stress_time_scale="lambda"`` (default) pass τ_σ = λ: standard Oldroyd-B with modulus
    G = c η_s/λ and zero-shear polymer viscosity c η_s. The literal reading passes a fixed number of
    seconds.

    Args:
        C: (N, D, D) conformation (the *updated* C^{n+1}, Algorithm 1 order).
        c: (N,) polymer concentration c = α_2.
        eta_s: (N,) solution viscosity η_s [Pa·s] (eq. 31).
        tau: τ_σ [s], float or (N,).

    Returns:
        (N, D, D) σ̄ [Pa].
    """
    G = _per(c, C, 2) * _per(eta_s, C, 2) / _per(tau, C, 2)
    return G * (C - _eye_like(C))


def stress_divergence(pairs_ff: Pairs, pairs_fb: Optional[Pairs], sigma: torch.Tensor,
                      V0: Scalar, Vb: Optional[Scalar] = None,
                      wall_bc: str = "noslip", form: str = "symmetric") -> torch.Tensor:
    """Force density M̄^vise = ∇·σ̄ (eq. 25), symmetric volume form of physics.md §1.2:

        (∇·σ)_i = Σ_{j∈F} V0 (σ_i + σ_j)·∇W_ij + Σ_{b∈B} V_b (2σ_i)·∇W_ib,   (σ·∇W)_a = σ_ab ∂_b W.

    The boundary term mirrors the stress (σ_b := σ_i) and is used only with ``wall_bc="noslip"``
    (A17; ``"slip"`` drops it, as VT-code). Fluid pair forces V0²(σ_i + σ_j)∇W_ij are antisymmetric,
    so Σ_i V0 (∇·σ)_i over fluid–fluid pairs is zero (momentum conservation). The acceleration is
    a_i = (∇·σ)_i/ρ̄_i, distributed to the phases by eq. 26 (:func:`torchsph.mixture.distribute`).

    Args:
        pairs_ff: fluid–fluid pairs (no self pairs needed; ∇W_ii = 0).
        pairs_fb: fluid–boundary pairs (i fluid, j boundary), or None.
        sigma: (N, D, D) polymer stress of the fluid particles.
        V0: fluid rest volume, float or (N,).
        Vb: boundary volumes, float or (M,).
        wall_bc: ``"noslip"`` or ``"slip"``.

    Returns:
        (N, D) force density [N/m³].
    """
    if getattr(pairs_ff, "fused", False):  # the C++ pair pass (torchsph._ext)
        return pairs_ff.passes.stress_divergence(pairs_ff, pairs_fb, sigma, V0, Vb, wall_bc, form)
    if form == "difference":
        # Σ_j V0 (σ_j − σ_i)·∇W_ij: exact for constant stress on any particle arrangement, so no
        # spurious σ_i Σ_j ∇W_ij force on disordered particles; not momentum-conserving; walls
        # drop out under mirroring (σ_b = σ_i). Measured: removes the transverse instability of the
        # symmetric form in a moving-particle Oldroyd-B channel (issue note).
        p = pairs_ff
        ds = p.at_j(sigma) - p.at_i(sigma)
        g = p.gradW * (p.at_j(V0).unsqueeze(-1) if isinstance(V0, torch.Tensor) and V0.dim() else V0)
        return p.sum(matvec(ds, g))
    if form != "symmetric":
        raise ValueError(f"form must be 'symmetric' or 'difference', got {form!r}")
    out = divergence_symmetric(pairs_ff, sigma, sigma, V0)
    if wall_bc == "noslip":
        if pairs_fb is not None and pairs_fb.num_edges > 0:
            if Vb is None:
                raise ValueError("stress_divergence: Vb is required with boundary pairs")
            w = pairs_fb.gradW * (pairs_fb.at_j(Vb).unsqueeze(-1)
                                  if isinstance(Vb, torch.Tensor) and Vb.dim() > 0 else Vb)
            gb = pairs_fb.sum(w)  # Σ_b V_b ∇W_ib, (N, D)
            out = out + 2.0 * matvec(sigma, gb)
    elif wall_bc != "slip":
        raise ValueError(f"wall_bc must be 'noslip' or 'slip', got {wall_bc!r}")
    return out


def _tensile_part(sigma: torch.Tensor) -> torch.Tensor:
    """σ₊ = Q max(Λ, 0) Qᵀ, the tensile (positive) principal part of symmetric (N, D, D) tensors.

    2D in closed form, σ₊ = ½(σ + |σ|) with |σ| = (σ² + |det σ| I)/√(tr σ² + 2|det σ|) (the square root of
    the 2×2 SPD matrix σ²; 0 where σ = 0), which needs no eigen-solver and compiles; 3D by ``eigh``.
    """
    if sigma.shape[-1] == 2:
        a, b, d = sigma[..., 0, 0], sigma[..., 0, 1], sigma[..., 1, 1]
        det = (a * d - b * b).abs()
        sq = sigma @ sigma
        den = (sq[..., 0, 0] + sq[..., 1, 1] + 2.0 * det).clamp_min(0.0).sqrt()
        inv = torch.where(den > 0, 1.0 / torch.where(den > 0, den, torch.ones_like(den)), torch.zeros_like(den))
        absval = (sq + det[..., None, None] * _eye_like(sigma)) * inv[..., None, None]
        return _sym(0.5 * (sigma + absval))
    lam, Q = torch.linalg.eigh(sigma)
    return _sym((Q * lam.clamp_min(0.0).unsqueeze(-2)) @ Q.transpose(-1, -2))


def artificial_stress(pairs_ff: Pairs, pairs_fb: Optional[Pairs], sigma: torch.Tensor, V0: Scalar,
                      Vb: Optional[Scalar] = None, wall_bc: str = "noslip", *, epsilon: Scalar = 0.3,
                      n: Scalar = 4.0, spacing: float) -> torch.Tensor:
    """Artificial-stress force density against the tensile instability [GMS01], physics.md §1.2:

        Σ_{j∈F} V0 (R_i + R_j) f_ij^n · ∇W_ij + Σ_{b∈B} V_b (2R_i) f_ib^n · ∇W_ib,   f_ij = W(r_ij)/W(s),

    added to :func:`stress_divergence` (``material.artificial_stress``). R_i is built in the principal frame
    of σ_i: R'_aa = −ε σ'_aa for each tensile principal stress σ'_aa > 0 and 0 for a compressive one, rotated
    back; i.e. R_i = −ε σ₊,i with σ₊ the tensile part (:func:`_tensile_part`). [GMS01] write the mass form
    m_j (σ_i/ρ_i² + σ_j/ρ_j² + f^n (R_i + R_j))·∇W with R' = −ε σ'/ρ²; in the volume form here (a force
    density, divided by ρ̄ later) the same term carries σ itself.

    Sign: σ = c η_s (C − I)/τ_σ is positive along a stretched direction (C > I), so tension is positive, as in
    [GMS01]. ∇W_ij = W'(r) x_ij/r with W' < 0 points from i to j, so a pair term σ·∇W_ij with σ tensile pulls
    i toward j: that attraction clumps particles under tension. R = −ε σ₊ is negative semi-definite and
    repels each pair, most strongly at the closest distances (f_ij^n grows as r_ij falls below s). [GMS01]
    build R from the total stress −pI + S; here the incompressibility pressure is solved separately and not
    part of σ, so R is built from the polymer stress alone.

    Walls (``wall_bc="noslip"``) mirror R as they mirror σ (R_b := R_i, V_b, f_ib from the wall distance):
    a uniform R near a wall then balances as in the interior, instead of the fluid-only sum pushing a
    tensile particle onto the wall row; ``"slip"`` drops the wall term, as it drops σ's. Fluid pair forces
    V0² (R_i + R_j) f_ij^n ∇W_ij are antisymmetric (f_ij = f_ji; ε, n per scene), so fluid–fluid momentum is
    conserved to round-off (physics.md U22).

    Args:
        pairs_ff, pairs_fb, sigma, V0, Vb, wall_bc: as in :func:`stress_divergence`.
        epsilon: ε, float or (N,) per fluid particle.
        n: exponent n, float or (N,) per fluid particle (a pair takes its target's).
        spacing: particle spacing s [m] of f_ij = W(r_ij)/W(s).

    Returns:
        (N, D) force density [N/m³].
    """
    if wall_bc not in ("noslip", "slip"):
        raise ValueError(f"wall_bc must be 'noslip' or 'slip', got {wall_bc!r}")
    R = -_per(epsilon, sigma, 2) * _tensile_part(sigma)
    p = pairs_ff
    W_s = cubic_spline(torch.as_tensor(float(spacing), dtype=sigma.dtype, device=sigma.device), p.h,
                       sigma.shape[-1])

    def fn(q: Pairs) -> torch.Tensor:
        nn = q.at_i(n) if isinstance(n, torch.Tensor) and n.dim() > 0 else n
        return torch.pow(q.W / W_s, nn)

    f = fn(p)
    g = p.gradW * (f * (p.at_j(V0) if isinstance(V0, torch.Tensor) and V0.dim() else V0)).unsqueeze(-1)
    out = p.sum(matvec(p.at_i(R) + p.at_j(R), g))
    if wall_bc == "noslip" and pairs_fb is not None and pairs_fb.num_edges > 0:
        if Vb is None:
            raise ValueError("artificial_stress: Vb is required with boundary pairs")
        q = pairs_fb
        wb = q.at_j(Vb) if isinstance(Vb, torch.Tensor) and Vb.dim() > 0 else Vb
        gb = q.sum(q.gradW * (fn(q) * wb).unsqueeze(-1))  # Σ_b V_b f_ib^n ∇W_ib, (N, D)
        out = out + 2.0 * matvec(R, gb)
    return out


def velocity_gradient(pairs_ff: Pairs, pairs_fb: Optional[Pairs], v: torch.Tensor,
                      v_b: Optional[torch.Tensor], V0: Scalar, Vb: Optional[Scalar] = None,
                      wall_bc: str = "noslip", *, grad_correction: bool = False,
                      cond_max: float = 1e3) -> torch.Tensor:
    """Velocity gradient L_i of physics.md §1.2 (eq. 2 in difference form, exact for constants):

        L_i = Σ_{j∈F} V0 (v̄_j − v̄_i) ⊗ ∇W_ij + Σ_{b∈B} V_b (v_b − v̄_i) ⊗ ∇W_ib,

    with ``L[n, a, b] = ∂v_a/∂x_b``. The boundary term is used with ``wall_bc="noslip"`` only.
    ``grad_correction=True`` (not in the paper) right-multiplies by G_i⁻¹ with
    G_i = Σ_j V_j (x_j − x_i) ⊗ ∇W_ij over the same neighbours, where cond(G_i) < ``cond_max``;
    elsewhere the uncorrected value is kept. On an interior lattice G = g_d I (g_2 = 1.013099).

    Args:
        pairs_ff: fluid–fluid pairs.
        pairs_fb: fluid–boundary pairs or None.
        v: (N, D) mixture velocity v̄ of the fluid particles.
        v_b: (M, D) boundary velocities (prescribed), or None without boundary pairs.
        V0: fluid rest volume, float or (N,).
        Vb: boundary volumes, float or (M,).
        wall_bc: ``"noslip"`` or ``"slip"``.
        grad_correction: apply the kernel-gradient correction.
        cond_max: condition-number limit of that correction.

    Returns:
        (N, D, D) L [1/s].
    """
    if getattr(pairs_ff, "fused", False):  # the C++ pair passes (torchsph._ext)
        return pairs_ff.passes.velocity_gradient(pairs_ff, pairs_fb, v, v_b, V0, Vb, wall_bc,
                                                 grad_correction=grad_correction, cond_max=cond_max)
    if wall_bc not in ("noslip", "slip"):
        raise ValueError(f"wall_bc must be 'noslip' or 'slip', got {wall_bc!r}")
    use_b = wall_bc == "noslip" and pairs_fb is not None and pairs_fb.num_edges > 0
    L = gradient_diff(pairs_ff, v, v, V0)
    if use_b:
        if v_b is None or Vb is None:
            raise ValueError("velocity_gradient: v_b and Vb are required with boundary pairs")
        L = L + gradient_diff(pairs_fb, v, v_b, Vb)
    if not grad_correction:
        return L

    def _G(p: Pairs, V) -> torch.Tensor:
        w = p.at_j(V) if isinstance(V, torch.Tensor) and V.dim() > 0 else V
        g = p.gradW * (w.unsqueeze(-1) if isinstance(w, torch.Tensor) and w.dim() > 0 else w)
        return p.sum((-p.x_ij).unsqueeze(-1) * g.unsqueeze(-2))

    G = _G(pairs_ff, V0)
    if use_b:
        G = G + _G(pairs_fb, Vb)
    ok = torch.linalg.cond(G) < cond_max
    eye = torch.eye(G.shape[-1], dtype=G.dtype, device=G.device)
    G_safe = torch.where(ok[:, None, None], G, eye.expand_as(G))
    L_corr = L @ torch.linalg.inv(G_safe)
    return torch.where(ok[:, None, None], L_corr, L)


def steady_shear_conformation(shear_rate: torch.Tensor, relaxation_time: Scalar, beta: Scalar,
                              *, beta_scaling: str = "rate", convected_form: str = "upper",
                              iters: int = 60) -> torch.Tensor:
    """Steady simple-shear solution of eq. 18 for L = γ̇ e_x ⊗ e_y (reference and plotting helper).

    Solves :func:`conformation_rate` (C) = 0 for the in-plane block (C_xx, C_xy, C_yy) by damped
    Newton (central-difference Jacobian, exact for this quadratic residual) from the Oldroyd-B solution (C_xx = 1 + 2(λγ̇)², C_xy = λγ̇, C_yy = 1); C_zz = 1. Used by
    the U15 test and ``benchmarks/plot_fig4.py``. Not for the time-stepping hot path.

    Args:
        shear_rate: (M,) γ̇ [1/s].
        relaxation_time: λ, float or (M,).
        beta: β, float or (M,).
        beta_scaling, convected_form: as in :func:`conformation_rate`.
        iters: Newton iterations.

    Returns:
        (M, 3, 3) steady C.
    """
    g = shear_rate
    M_ = g.shape[0]
    lam = torch.as_tensor(relaxation_time, dtype=g.dtype, device=g.device).expand(M_)
    bet = torch.as_tensor(beta, dtype=g.dtype, device=g.device).expand(M_)
    L = torch.zeros(M_, 2, 2, dtype=g.dtype, device=g.device)
    L[:, 0, 1] = g

    def unpack(y):
        C = torch.stack([torch.stack([y[..., 0], y[..., 1]], -1),
                         torch.stack([y[..., 1], y[..., 2]], -1)], -2)
        return C

    def res(y, Lm, lm, bm):
        R = conformation_rate(unpack(y), Lm, lm, bm, convected_form=convected_form,
                              beta_scaling=beta_scaling)
        return torch.stack([R[:, 0, 0], R[:, 0, 1], R[:, 1, 1]], -1)

    def jac(y, Lm, lm, bm):
        # the residual is quadratic in y, so central differences are exact up to round-off
        cols = []
        for k in range(3):
            e = torch.zeros_like(y)
            e[:, k] = 1e-3 * torch.clamp(y[:, k].abs(), min=1.0)
            cols.append((res(y + e, Lm, lm, bm) - res(y - e, Lm, lm, bm)) / (2 * e[:, k:k + 1]))
        return torch.stack(cols, -1)

    Wi = lam * g
    y = torch.stack([1.0 + 2.0 * Wi * Wi, Wi, torch.ones_like(Wi)], -1)
    for _ in range(iters):
        F = res(y, L, lam, bet)
        if bool((F.abs().amax(-1) <= 1e-14 * (y.abs().amax(-1) / lam + y.abs().amax(-1) * g)).all()):
            break
        J = jac(y, L, lam, bet)
        step = torch.linalg.solve(J, -F.unsqueeze(-1)).squeeze(-1)
        # damping: keep the in-plane block SPD and do not increase the residual
        t = torch.ones_like(g)
        for _ls in range(30):
            y_try = y + t.unsqueeze(-1) * step
            det = y_try[:, 0] * y_try[:, 2] - y_try[:, 1] ** 2
            ok = (y_try[:, 0] > 0) & (det > 0) & (
                res(y_try, L, lam, bet).norm(dim=-1) <= F.norm(dim=-1) * (1 - 1e-4 * t) + 1e-300)
            if bool(ok.all()):
                break
            t = torch.where(ok, t, 0.5 * t)
        y = y + t.unsqueeze(-1) * step
    out = torch.zeros(M_, 3, 3, dtype=g.dtype, device=g.device)
    out[:, :2, :2] = unpack(y)
    out[:, 2, 2] = 1.0
    return out
