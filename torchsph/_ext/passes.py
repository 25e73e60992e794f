"""The physics sums of a step on the fused pairs: one ``torchsph_ext`` op per sum (issue 23).

Each function here has the signature of the reference function it stands for, which calls it when its pair
arguments are fused (:class:`torchsph._ext.pairs.FusedPairSet`, ``p.fused``); it computes the same equation, the
pair sums in one C++ loop over the step's CSR and the rest with the reference's own elementwise code. Where a case
has no fused pass (a per-source ``V0``, inputs that require grad, an operator not in :data:`LAPLACIANS`), it calls
the reference function with the reference pairs (:meth:`~torchsph._ext.pairs.FusedPairSet.pairs`): the same
numbers, the reference speed.

Hooks for passes in progress elsewhere: :func:`stress_divergence` takes ``artificial=(R, n, inv_W_dp)`` for the
artificial-stress pair term Σ_j V0 (W_ij/W(Δp))^n (R_i + R_j)·∇W_ij [Monaghan 2000] (computed in the same loop);
:func:`velocity_gradient` and :func:`stress_divergence` are the two passes of an implicit conformation
operator.
"""
from __future__ import annotations

import torch

from .ops import OPS

__all__ = ["explicit_viscosity_accel", "imm_pair_sums", "velocity_gradient", "stress_divergence",
           "blocking_factor", "transport_change", "LAPLACIANS"]

#: the viscosity operators with a fused pass (torchsph.viscosity.get_operator names) and their op codes
LAPLACIANS = {"monaghan": 0, "morris": 1}


def _plain(*ts) -> bool:
    """No input requires grad (the fused passes have no backward)."""
    if not torch.is_grad_enabled():
        return True
    return not any(isinstance(t, torch.Tensor) and t.requires_grad for t in ts)


def _ref(p):
    return None if p is None else p.pairs()


def _has(p) -> bool:
    return p is not None and p.num_edges > 0


def _laplacian(p, vi, vj, mu_i, mu_j, op: str, want_T: bool = False):
    lap, T = OPS.pair_laplacian(p.ptr, p.col, p.val, p.xi, p.xj, vi, vj, mu_i, mu_j, LAPLACIANS[op], p.h, p.periodic,
                                p.box_len, want_T)
    return lap, T


# ------------------------------------------------------------------------------------------------ viscosity
def explicit_viscosity_accel(ff, fb, v, vb, V0, Vb, mu, rho, dim, operator="monaghan", wall_bc="noslip"):
    """:func:`torchsph.viscosity.explicit.explicit_viscosity_accel` on fused pairs."""
    from ..viscosity import explicit, get_operator

    walls = _has(fb) and wall_bc == "noslip"
    if not (ff.same_volume(V0) and (not walls or fb.same_volume(Vb)) and operator in LAPLACIANS
            and _plain(v, vb, mu, rho)):
        return explicit.explicit_viscosity_accel(_ref(ff), _ref(fb), v, vb, V0, Vb, mu, rho, dim, operator, wall_bc)
    c = get_operator(operator).factor(dim)
    lap = c * _laplacian(ff, v, v, mu, mu, operator)[0]
    if walls:
        lap = lap + c * _laplacian(fb, v, vb, mu, None, operator)[0]
    return lap / rho.unsqueeze(1)


def imm_pair_sums(pairs_ff, pairs_fb, vbar, v_b, V0, Vb, dim, wall_bc, operator):
    """The pair sums of :func:`torchsph.viscosity.xu2023._imm_viscosity`: (Δv̄ (N, D), T (N, D, D)) with
    T_i = 2(d+2) Σ_j V0 ∇W_ij ⊗ x_ij/(r² + 0.01h²)."""
    from ..viscosity import get_operator, xu2023

    walls = wall_bc == "noslip" and _has(pairs_fb)
    if not (pairs_ff.same_volume(V0) and (not walls or pairs_fb.same_volume(Vb)) and operator in LAPLACIANS
            and _plain(vbar, v_b)):
        return xu2023.imm_pair_sums(_ref(pairs_ff), _ref(pairs_fb), vbar, v_b, V0, Vb, dim, wall_bc, operator)
    c = get_operator(operator).factor(dim)
    lap, T = _laplacian(pairs_ff, vbar, vbar, None, None, operator, want_T=True)
    lap = c * lap
    if walls:
        if v_b is None or Vb is None:
            raise ValueError("viscosity: v_b and Vb are required with boundary pairs")
        lap = lap + c * _laplacian(pairs_fb, vbar, v_b, None, None, operator)[0]
    return lap, (2.0 * (dim + 2)) * T


# ------------------------------------------------------------------------------------------------ viscoelastic
def velocity_gradient(pairs_ff, pairs_fb, v, v_b, V0, Vb=None, wall_bc="noslip", *, grad_correction=False,
                      cond_max=1e3):
    """:func:`torchsph.viscoelastic.velocity_gradient` on fused pairs (L, and G for the correction, in one pass
    per pair set)."""
    from .. import viscoelastic

    if wall_bc not in ("noslip", "slip"):
        raise ValueError(f"wall_bc must be 'noslip' or 'slip', got {wall_bc!r}")
    use_b = wall_bc == "noslip" and _has(pairs_fb)
    if not (pairs_ff.same_volume(V0) and (not use_b or pairs_fb.same_volume(Vb)) and _plain(v, v_b)):
        return viscoelastic.velocity_gradient(_ref(pairs_ff), _ref(pairs_fb), v, v_b, V0, Vb, wall_bc,
                                              grad_correction=grad_correction, cond_max=cond_max)
    if use_b and (v_b is None or Vb is None):
        raise ValueError("velocity_gradient: v_b and Vb are required with boundary pairs")

    def grad(p, fj):
        return OPS.pair_gradient(p.ptr, p.col, p.val, p.xi, p.xj, v, fj, grad_correction, p.periodic, p.box_len)

    L, G = grad(pairs_ff, v)
    if use_b:
        Lb, Gb = grad(pairs_fb, v_b)
        L = L + Lb
        if grad_correction:
            G = G + Gb
    if not grad_correction:
        return L
    ok = torch.linalg.cond(G) < cond_max
    eye = torch.eye(G.shape[-1], dtype=G.dtype, device=G.device)
    G_safe = torch.where(ok[:, None, None], G, eye.expand_as(G))
    L_corr = L @ torch.linalg.inv(G_safe)
    return torch.where(ok[:, None, None], L_corr, L)


def stress_divergence(pairs_ff, pairs_fb, sigma, V0, Vb=None, wall_bc="noslip", form="symmetric", *,
                      artificial=None):
    """:func:`torchsph.viscoelastic.stress_divergence` on fused pairs.

    ``artificial=(R, n, inv_W_dp)`` adds Σ_j V0 (W_ij inv_W_dp)^n (R_i + R_j)·∇W_ij (the artificial-stress pair
    term, R (N, D, D)) in the same loop.
    """
    from .. import viscoelastic

    R, n, inv_wdp = artificial if artificial is not None else (None, 1.0, 1.0)
    if form not in ("symmetric", "difference"):
        raise ValueError(f"form must be 'symmetric' or 'difference', got {form!r}")
    if not (pairs_ff.same_volume(V0) and _plain(sigma, R)) or (artificial is not None and form != "symmetric"):
        if artificial is not None:
            raise NotImplementedError("stress_divergence: the artificial-stress term needs plain fused inputs and "
                                      "the symmetric form")
        return viscoelastic.stress_divergence(_ref(pairs_ff), _ref(pairs_fb), sigma, V0, Vb, wall_bc, form)
    p = pairs_ff
    out = OPS.pair_stress_div(p.ptr, p.col, p.val, p.xi, sigma, 0 if form == "symmetric" else 1, R, float(n),
                              float(inv_wdp), p.h, p.periodic, p.box_len)
    if form == "difference":
        return out
    if wall_bc == "noslip":
        if _has(pairs_fb):
            if Vb is None:
                raise ValueError("stress_divergence: Vb is required with boundary pairs")
            if not pairs_fb.same_volume(Vb):
                gb = pairs_fb.pairs().sum(pairs_fb.pairs().gradW * pairs_fb.pairs().at_j(Vb).unsqueeze(-1))
            else:
                gb = pairs_fb.g
            out = out + 2.0 * viscoelastic.matvec(sigma, gb)
    elif wall_bc != "slip":
        raise ValueError(f"wall_bc must be 'noslip' or 'slip', got {wall_bc!r}")
    return out


# ------------------------------------------------------------------------------------------------ mixture
def blocking_factor(pairs_ff, alpha2, V0, normalise=True):
    """:func:`torchsph.bonding.blocking_factor` on fused pairs: Σ_j V0 α_2^j W_ij and Σ_j V0 W_ij in one pass."""
    from .. import bonding

    if isinstance(V0, torch.Tensor) and V0.dim() > 0 or not _plain(alpha2):
        return bonding.blocking_factor(_ref(pairs_ff), alpha2, V0, normalise)
    p = pairs_ff
    f = torch.stack([alpha2, torch.ones_like(alpha2)], 1)
    V = torch.as_tensor(V0, dtype=alpha2.dtype, device=alpha2.device).reshape(1)
    s = OPS.pair_interp(p.ptr, p.col, p.xi, p.xj, f, V, p.h, p.periodic, p.box_len)
    num, den = s[:, 0], s[:, 1]
    if not normalise:
        return num
    pos = den > 0
    return torch.where(pos, num / torch.where(pos, den, torch.ones_like(den)), torch.zeros_like(num))


def transport_change(pairs_ff, alpha, v_phase, vbar, V0, C_f, dt, limiter):
    """The limited α change Σ_j θ_ij F_k,ij and θ of :func:`torchsph.mixture.phase_transport` on fused pairs:
    (dA (N, K), θ (N,)). The iterative ``imm_exclusion`` limiter runs on the reference pairs."""
    from .. import mixture

    if limiter not in ("pairwise_theta", "none") or not pairs_ff.same_volume(V0) or not _plain(alpha, v_phase, vbar):
        return mixture.transport_change(_ref(pairs_ff), alpha, v_phase, vbar, V0, C_f, dt, limiter)
    p = pairs_ff
    u = mixture.drift_flux_velocity(alpha, v_phase)
    dt_t = torch.as_tensor(dt, dtype=alpha.dtype, device=alpha.device).reshape(-1)
    cf = torch.as_tensor(C_f, dtype=alpha.dtype, device=alpha.device).reshape(-1)

    def flux(mode, theta=None):
        return OPS.phase_flux(p.ptr, p.col, p.val, p.xi, u, alpha, dt_t, cf, theta, mode, p.h, p.periodic,
                              p.box_len)

    if limiter == "none":
        return flux(0), torch.ones_like(alpha[:, 0])
    theta = mixture.theta_of_outflow(alpha, flux(1))
    return flux(2, theta), theta
