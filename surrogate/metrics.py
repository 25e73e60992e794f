"""Rollout metrics, ours and LagrangeBench's, and the trivial baselines they are compared with.

All functions take torch tensors of one trajectory, frames first: ``(T, N, D)`` positions.

Two families of definitions, named for what they are:

* **ours** (``*_fluid``): over the fluid particles only. ``position_mse``: |Δx|² summed over the
  axes, mean over fluid particles; ``sinkhorn_divergence``: fluid clouds (≤ 1024 points);
  ``kinetic_energy``: ½ mean_i |v_i|² of the fluid (m²/s²).
* **LagrangeBench** (``lagrangebench_*``, reported as ``*_lb``), as ``lagrangebench.evaluate.
  metrics.MetricsComputer`` (v0.2.0) computes them on a rollout of predicted frames:
  ``mse`` = mean over **all** particle rows (fluid, walls and the type −1 padding, whose error
  is 0 because kinematic rows follow the ground truth) **and over the axes** of the squared
  displacement, per rollout step; ``mse{i}`` = mean of the first i steps (present only when
  i < the rollout length); ``e_kin`` = dx^D Σ_rows |v|² per frame with v the difference of
  consecutive *predicted* frames / (dt · write_every) (stride 1, so rollout length − 1 values),
  reported as the MSE between the predicted and true series; ``sinkhorn`` = ott-jax's debiased
  Sinkhorn divergence between the whole predicted and true clouds (all rows, uniform weights,
  squared-Euclidean cost, ε = 0.05 · mean cost of the (pred, true) pair shared by the three
  terms, convergence threshold 1e-4 on the L1 marginal error), averaged over the frames
  ``0::stride`` (LagrangeBench's inference default: stride 1).
  :mod:`surrogate.evaluate` applies them to the trajectory's own rows (fluid and walls), never to a
  dataset's padding rows: LagrangeBench itself, run on a padded dataset, divides ``mse`` by the padded
  row count (``num_rows`` of :func:`lagrangebench_mse` reproduces that), which makes a trajectory's
  value depend on the largest trajectory of its dataset.

Baselines (:func:`baseline_positions`): *constant velocity* x_{t+1} = 2x_t − x_{t−1};
*free fall* x_{t+1} = 2x_t − x_{t−1} + g Δt² (exact for a ballistic particle, g from the scene's
``gravity``, Δt the frame interval); *α unchanged* α_t = α at the last input frame.
Kinematic particles follow the ground truth in all of them, as in the surrogate's rollout.

References:
    [Cut13] M. Cuturi, "Sinkhorn Distances: Lightspeed Computation of Optimal Transport",
        NeurIPS 2013, arXiv:1306.0895.
    [FSV19] J. Feydy, T. Séjourné, F.-X. Vialard, S. Amari, A. Trouvé, G. Peyré,
        "Interpolating between Optimal Transport and MMD using Sinkhorn Divergences",
        AISTATS 2019, arXiv:1810.08278 (debiased divergence, log-domain iterations).
    [TPL23] A. Toshev et al., "LagrangeBench", NeurIPS 2023, arXiv:2309.16342;
        code github.com/tumaer/lagrangebench, ``lagrangebench/evaluate/metrics.py``.
"""
from __future__ import annotations

import math
from typing import Optional

import torch

__all__ = ["position_mse", "alpha_mae", "entropic_ot", "sinkhorn_divergence",
           "kinetic_energy", "volume_ratio", "lagrangebench_mse", "lagrangebench_horizon",
           "lagrangebench_ekin", "lagrangebench_sinkhorn", "baseline_positions",
           "phase_volume_drift", "alpha_activity", "skill"]


def position_mse(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """(T,) ours: mean over the given (fluid) particles of |x_pred − x_true|² summed over the axes
    (= D · N_rows / N_fluid × LagrangeBench's mse on the same rollout)."""
    return ((pred - true) ** 2).sum(-1).mean(-1)


def alpha_mae(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """(T,) mean over particles and phases of |α_pred − α_true|."""
    return (pred - true).abs().mean(dim=(-1, -2))


def entropic_ot(x: torch.Tensor, y: torch.Tensor, eps: float, max_iter: int = 500,
                tol: float = 1e-6, marginal_tol: Optional[float] = None) -> torch.Tensor:
    r"""Entropic OT cost OT_ε(μ, ν) between uniform clouds, squared-Euclidean ground cost.

    Log-domain Sinkhorn [Cut13, FSV19]: the dual potentials are updated by
    ``f_i = −ε log Σ_j b_j exp((g_j − C_ij)/ε)`` and symmetrically for ``g``, which stays
    finite for any ε; the cost is the dual value ⟨a, f⟩ + ⟨b, g⟩ at convergence.

    Args:
        x: (n, D), y: (m, D) points. eps: entropic regularisation (units of squared length).
        tol: stop when the potential f changes by less than ``tol · ε`` (checked every 10
            iterations), unless ``marginal_tol`` is given: then stop when the L1 error of the
            marginal is below it (ott-jax's criterion, ``threshold``).
    """
    c = torch.cdist(x.double(), y.double()) ** 2
    log_a = torch.full((x.shape[0],), -math.log(x.shape[0]), dtype=c.dtype, device=c.device)
    log_b = torch.full((y.shape[0],), -math.log(y.shape[0]), dtype=c.dtype, device=c.device)
    f = torch.zeros_like(log_a)
    g = torch.zeros_like(log_b)
    for it in range(max_iter):
        f_new = -eps * torch.logsumexp((g[None, :] - c) / eps + log_b[None, :], dim=1)
        g = -eps * torch.logsumexp((f_new[:, None] - c) / eps + log_a[:, None], dim=0)
        if it % 10 == 9:
            if marginal_tol is not None:
                # g was just fitted to f_new, so the column marginal is exact: the error is in the
                # row marginal of P_ij = a_i b_j exp((f_i + g_j − C_ij)/ε)
                row = torch.exp(torch.logsumexp((f_new[:, None] + g[None, :] - c) / eps
                                                + log_b[None, :], dim=1) + log_a)
                done = float((row - log_a.exp()).abs().sum()) < marginal_tol
            else:
                done = float((f_new - f).abs().max()) < tol * max(eps, 1e-30)
            if done:
                f = f_new
                break
        f = f_new
    return (log_a.exp() * f).sum() + (log_b.exp() * g).sum()   # float64


def sinkhorn_divergence(x: torch.Tensor, y: torch.Tensor, eps: Optional[float] = None,
                        max_points: int = 1024, **kw) -> torch.Tensor:
    r"""Debiased Sinkhorn divergence S_ε = OT_ε(x,y) − ½OT_ε(x,x) − ½OT_ε(y,y) [FSV19].

    ``eps=None`` uses 0.05 × the mean ground cost between the clouds (ott-jax's default
    relative ε, which LagrangeBench's Sinkhorn metric uses). Clouds larger than
    ``max_points`` are subsampled with the same (evenly spaced) indices in both clouds —
    the particles correspond one to one.
    """
    if x.shape[0] > max_points:
        idx = torch.linspace(0, x.shape[0] - 1, max_points, device=x.device).round().long()
        x, y = x[idx], y[idx]
    if eps is None:
        eps = float(0.05 * (torch.cdist(x.double(), y.double()) ** 2).mean().clamp(min=1e-12))
    return (entropic_ot(x, y, eps, **kw) - 0.5 * entropic_ot(x, x, eps, **kw)
            - 0.5 * entropic_ot(y, y, eps, **kw)).float()


def kinetic_energy(position: torch.Tensor, frame_dt: float) -> torch.Tensor:
    """(T−1,) specific kinetic energy ½ mean_i |v_i|², v = backward difference / frame_dt."""
    v = (position[1:] - position[:-1]) / frame_dt
    return 0.5 * (v ** 2).sum(-1).mean(-1)


def volume_ratio(x_fluid: torch.Tensor, x_boundary: torch.Tensor, particle_radius: float,
                 dim: int, V0: float | None = None) -> torch.Tensor:
    r"""φ_i = Σ_j V0 W(|x_i − x_j|, h) for fluid particles ([ZLS24] eq. 15, physics.md §1.2, with V_b = V0).

    Support h and rest volume V0 are the solver's (:mod:`torchsph.schema`: h = 4r; V0 as the data
    records it, else the solver's rule for the dimension); the sum runs over fluid and boundary
    particles including i itself. Returns (N_fluid,).
    """
    from torchsph.kernels import cubic_spline
    from torchsph.schema import rest_volume, support_radius

    from .model import build_radius_graph

    h = support_radius(particle_radius)
    v0 = V0 if V0 is not None else rest_volume(particle_radius, dim, calibrate=dim == 2)
    nf = x_fluid.shape[0]
    x = torch.cat([x_fluid, x_boundary]).float()
    src, dst, _ = build_radius_graph(x, h, None, 64, loop=True)
    keep = dst < nf
    src, dst = src[keep], dst[keep]
    w = cubic_spline((x[dst] - x[src]).norm(dim=-1), h, dim)
    return torch.zeros(nf, dtype=w.dtype, device=w.device).index_add_(0, dst, v0 * w)


# ----------------------------------------------------------------------------- LagrangeBench
def lagrangebench_mse(pred: torch.Tensor, true: torch.Tensor,
                      num_rows: Optional[int] = None) -> torch.Tensor:
    """(T,) LagrangeBench's ``mse``: mean over particle rows and axes of (x_pred − x_true)².

    ``pred``/``true`` hold the real rows (fluid and kinematic); ``num_rows`` (≥ N) is the row
    count of the dataset including the trailing type −1 padding, whose error is 0 (LagrangeBench
    keeps kinematic and padding rows at the ground truth). None: no padding.
    """
    n, d = pred.shape[-2], pred.shape[-1]
    rows = n if num_rows is None else int(num_rows)
    if rows < n:
        raise ValueError(f"num_rows {rows} < particles {n}")
    return ((pred - true) ** 2).sum(dim=(-1, -2)) / (rows * d)


def lagrangebench_horizon(per_step: torch.Tensor, i: int) -> Optional[float]:
    """LagrangeBench's ``mse{i}``: mean of the first ``i`` steps; None where it reports nothing
    (it keeps a horizon only when i < the rollout length)."""
    return float(per_step[:i].mean()) if i < per_step.shape[0] else None


def lagrangebench_ekin(pred: torch.Tensor, true: torch.Tensor, frame_dt: float, dx: float,
                       dim: int) -> dict:
    """LagrangeBench's ``e_kin`` on predicted frames (T, N, D) of all rows (padding rows add 0).

    e(t) = dx^dim Σ_rows |(x_{t+1} − x_t)/frame_dt|², t = 0 … T−2 (stride 1); returns
    ``{"predicted": (T−1,), "target": (T−1,), "mse": mean (e_pred − e_true)²}``.
    """
    def series(x):
        v = (x[1:] - x[:-1]) / frame_dt
        return (v ** 2).sum(dim=(-1, -2)) * dx ** dim
    ep, et = series(pred.double()), series(true.double())
    mse = ((ep - et) ** 2).mean() if ep.numel() else ep.new_zeros(())
    return {"predicted": ep, "target": et, "mse": float(mse)}


def lagrangebench_sinkhorn(pred: torch.Tensor, true: torch.Tensor, stride: int = 1,
                           threshold: float = 1e-4, max_iter: int = 2000) -> torch.Tensor:
    """Per-frame LagrangeBench ``sinkhorn`` over the frames ``0::stride`` of (T, N, D) clouds of all
    rows: ott-jax's debiased divergence OT_ε(p,t) − ½OT_ε(p,p) − ½OT_ε(t,t), ε = 0.05 · mean of
    the (p, t) squared-distance matrix shared by the three terms, stopped at an L1 marginal error
    below ``threshold``. Returns (ceil(T/stride),)."""
    out = []
    for t in range(0, pred.shape[0], max(int(stride), 1)):
        x, y = pred[t], true[t]
        eps = float(0.05 * (torch.cdist(x.double(), y.double()) ** 2).mean())
        if eps <= 0:
            out.append(torch.zeros((), dtype=torch.float64))
            continue
        kw = dict(max_iter=max_iter, marginal_tol=threshold)
        out.append(entropic_ot(x, y, eps, **kw) - 0.5 * entropic_ot(x, x, eps, **kw)
                   - 0.5 * entropic_ot(y, y, eps, **kw))
    return torch.stack(out) if out else torch.zeros(0, dtype=torch.float64)


# ----------------------------------------------------------------------------- baselines
def baseline_positions(position: torch.Tensor, particle_type: torch.Tensor, c1: int,
                       num_steps: int, accel: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Constant-velocity (``accel`` None or 0) or free-fall (``accel`` = g Δt², (D,)) rollout.

    Args:
        position: (N, T, D) ground truth; frames 0 … c1−1 seed the rollout, later frames give
            the kinematic (type ≠ 0) particles.
    Returns:
        (N, c1 + num_steps, D): the seed frames followed by the extrapolation.
    """
    kin = (particle_type != 0).unsqueeze(-1)
    a = torch.zeros(position.shape[-1], dtype=position.dtype, device=position.device) \
        if accel is None else torch.as_tensor(accel, dtype=position.dtype, device=position.device)
    frames = [position[:, t] for t in range(c1)]
    for s in range(num_steps):
        nxt = 2 * frames[-1] - frames[-2] + a
        frames.append(torch.where(kin, position[:, c1 + s], nxt))
    return torch.stack(frames, dim=1)


# ----------------------------------------------------------------------------- phase fractions
def phase_volume_drift(alpha: torch.Tensor) -> torch.Tensor:
    """(T,) max_k |Σ_i α_k^i(t) − Σ_i α_k^i(0)| / N over (T, N, K) fluid fractions: the drift of
    each phase's volume as a fraction of the fluid volume (V0 cancels; N is constant)."""
    tot = alpha.double().sum(dim=1)                                   # (T, K)
    return ((tot - tot[:1]).abs().max(dim=-1).values / max(alpha.shape[1], 1)).float()


def alpha_activity(alpha: torch.Tensor) -> torch.Tensor:
    """(T,) mean over particles and phases of |α(t) − α(0)| for (T, N, K) true fractions: how much
    α has changed since the window's first frame."""
    return (alpha - alpha[:1]).abs().mean(dim=(-1, -2))


def skill(value: Optional[float], baselines: list) -> Optional[float]:
    """1 − value / min(baselines) (None where undefined)."""
    vals = [b for b in baselines if b is not None and math.isfinite(b)]
    if value is None or not vals or min(vals) <= 0:
        return None
    return 1.0 - float(value) / min(vals)
