"""GNS-style learned simulator for multiphase particle flows (plain PyTorch, no Lightning).

Encode–process–decode graph network after Sanchez-Gonzalez et al. 2020, extended with phase
fractions α as node inputs *and* outputs:

* nodes: the last ``history`` velocities (finite differences of stored frames, unit step,
  normalised with the widened dataset statistics), α, a particle-type embedding, optionally
  the nearest-wall features (below), and the normalised per-scene material parameters
  (concatenated to the node inputs, or as FiLM modulation of every processor layer);
* edges: relative displacement (x_sender − x_receiver)/R and its norm, radius graph of radius R
  (``graph_radius`` particle radii, default the dataset's ``default_connectivity_radius``) with self
  edges, built per scene with torch-cluster;
* processor: ``num_layers`` *unshared* interaction-network layers; each updates edge latents
  from (edge, sender, receiver) and node latents from (node, Σ incoming edges), both with
  residual connections and LayerNorm;
* decoder: normalised acceleration (D) per node;
* phase fractions in the **gradient form** of the solver's transport (:mod:`torchsph.mixture`
  ``phase_fluxes``: a diffusive part C_f V0 (α_j − α_i)(x_ij·∇W_ij)/(r² + 0.01h²) and a drift part that
  lives on the phases' slip velocities, which vanish at equal phase densities), ``alpha_flux: gradient``:

  - diffusive: ``F_ij = D_ij (α_j − α_i)`` on every fluid–fluid edge i ≠ j, with a learned scalar
    ``D_ij = softplus(φ([v_i, v_j, |d|, |Δα|]) + φ([v_j, v_i, |d|, |Δα|]) − 4) = D_ji ≥ 0``, scaled by
    ``1 / max(1, S_i, S_j)`` (S_i = Σ_j D_ij), so Σ_j D_ij ≤ 1 for every particle and frame. Then
    α_i + Σ_j F_ij = (1 − Σ_j D_ij) α_i + Σ_j D_ij α_j is a convex combination: **exactly zero at
    uniform α**, and α stays within its neighbours' bounds (so in [0, 1], Σ_k α_k = 1), without limiter;
  - drift: ``G_ij = γ_s (ψ(v_i, v_j, g_ij) − ψ(v_j, v_i, g_ji))`` (g: the edge geometry and α_j − α_i),
    antisymmetric and projected onto Σ_k G_k,ij = 0, gated by the scene's phase-density contrast
    γ_s = (max_k ρ_k − min_k ρ_k) / mean_k ρ_k (the ``rho_k`` scene parameters; γ = 0 where they are
    equal or unknown, so at equal densities the α update is the diffusive part alone). It need not
    vanish at uniform α. The one-pass θ limiter of the solver keeps α ≥ 0 after the diffusive step:
    O_k^i = Σ_j min(G_k,ij, 0), θ_i = min(1, min_{k: O<0} α*_k^i / (−O_k^i)), θ_ij = min(θ_i, θ_j),
    dα_i = Σ_j F_ij + Σ_j θ_ij G_ij.

  Both parts are antisymmetric (F_ji = −F_ij exactly: D is computed symmetrically), so every phase
  volume Σ_i α_k^i is conserved exactly (up to float round-off). ``alpha_flux: pair_legacy`` is the
  head of checkpoints trained before issue 22 (one antisymmetric pair flux ψ(v_i, v_j, g) − ψ(v_j, v_i, g)
  under the θ limiter, which produced flux at uniform α); it is kept only to load those.

* density feature (``density_feature``): the solver's volume ratio φ_i = Σ_j V0 W(|x_i − x_j|, h)
  (fluid and wall neighbours, h = 4r the solver's support; physics.md §1.2), as φ_i − 1, on the model's
  graph (its radius must cover h: ``graph_radius`` ≥ 4 particle radii).

Wall features (``wall_distance``): the displacement d_i from particle i to its nearest wall
particle (types 1 and 2, the actual container and obstacles; a k-nearest-neighbour search, no
radius cap), as q_i = min(|d_i| / L, 1) and the direction d_i/|d_i| · (1 − q_i), with
L = ``wall_feature_radius`` · R (default 4 R, so fluid up to ~6 spacings from a wall sees it;
the old distance-to-``bounds`` feature, clipped at R, never varied for fluid particles because
the bounds enclose the wall layers). Every input is invariant under translation.

Wall and moving-wall particles are kinematic nodes: they take part in message passing, but
the caller replaces their predicted state with the ground truth (see :func:`rollout`).

References:
    [SGGP20] A. Sanchez-Gonzalez, J. Godwin, T. Pfaff, R. Ying, J. Leskovec, P. Battaglia,
        "Learning to Simulate Complex Physics with Graph Networks", ICML 2020, arXiv:2002.09405.
    [TPL23] A. Toshev, G. Galletti, F. Fritz, S. Adami, N. Adams, "LagrangeBench: A Lagrangian
        Fluid Mechanics Benchmarking Suite", NeurIPS 2023, arXiv:2309.16342 (pushforward).
    [PSD18] E. Perez, F. Strub, H. de Vries, V. Dumoulin, A. Courville, "FiLM: Visual Reasoning
        with a General Conditioning Layer", AAAI 2018, arXiv:1709.07871.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import nn

__all__ = ["MLP", "InteractionLayer", "LearnedSimulator", "build_radius_graph", "rollout",
           "theta_limited_divergence", "nearest_wall", "FLUID", "ALPHA_FLUXES"]

FLUID = 0
ALPHA_FLUXES = ("gradient", "pair_legacy")


class MLP(nn.Sequential):
    """``layers`` hidden Linear+ReLU blocks, a Linear output, optional LayerNorm."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, layers: int = 2,
                 layer_norm: bool = True):
        mods: list[nn.Module] = []
        d = d_in
        for _ in range(layers):
            mods += [nn.Linear(d, d_hidden), nn.ReLU()]
            d = d_hidden
        mods.append(nn.Linear(d, d_out))
        if layer_norm:
            mods.append(nn.LayerNorm(d_out))
        super().__init__(*mods)


class InteractionLayer(nn.Module):
    r"""One interaction-network step with residuals [SGGP20].

    .. math::
        e'_{ij} = e_{ij} + \phi_e([e_{ij}, v_j, v_i]),\qquad
        v'_i = v_i + \phi_v([v_i, \textstyle\sum_j \phi_e(\cdot)_{ij}])\,(1+\gamma) + \beta

    (γ, β from FiLM when a conditioning vector is given, else γ = β = 0).

    Shapes:
        v: (|V|, L), e: (|E|, L), senders/receivers: (|E|,), film: (|V|, 2L) or None.
    """

    def __init__(self, latent: int, hidden: int, mlp_layers: int, cond_dim: int = 0):
        super().__init__()
        self.edge_mlp = MLP(3 * latent, hidden, latent, mlp_layers)
        self.node_mlp = MLP(2 * latent, hidden, latent, mlp_layers)
        self.film = nn.Linear(cond_dim, 2 * latent) if cond_dim else None
        if self.film is not None:
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)

    def forward(self, v, e, senders, receivers, cond=None):
        msg = self.edge_mlp(torch.cat([e, v[senders], v[receivers]], dim=-1))
        agg = torch.zeros_like(v).index_add_(0, receivers, msg)
        dv = self.node_mlp(torch.cat([v, agg], dim=-1))
        if self.film is not None and cond is not None:
            gamma, beta = self.film(cond).chunk(2, dim=-1)
            dv = dv * (1.0 + gamma) + beta
        return v + dv, e + msg


def build_radius_graph(x: torch.Tensor, radius: float, batch: Optional[torch.Tensor],
                       max_num_neighbors: int = 32, loop: bool = True):
    """Radius graph with torch-cluster that never truncates silently.

    ``torch_cluster.radius_graph`` keeps at most ``max_num_neighbors`` neighbours per node
    (counting the self edge when ``loop``). A node that reaches the cap may have lost edges,
    so the graph is rebuilt with a doubled cap until no node is at the cap.

    Args:
        x: (N, D) positions; batch: (N,) sorted scene index or None.

    Returns:
        (senders, receivers, cap): LongTensors (E,) and the cap that sufficed.
    """
    from torch_cluster import radius_graph

    cap = max(int(max_num_neighbors), 2)
    n = x.shape[0]
    while True:
        ei = radius_graph(x, r=radius, batch=batch, loop=loop, max_num_neighbors=cap,
                          flow="source_to_target")
        deg = torch.bincount(ei[1], minlength=n)
        if n == 0 or int(deg.max()) < cap:
            return ei[0], ei[1], cap
        cap *= 2


def nearest_wall(x: torch.Tensor, particle_type: torch.Tensor, batch: Optional[torch.Tensor]):
    """Displacement (N, D) from every particle to its nearest wall particle (type ≠ fluid) of the
    same scene, and a (N,) mask of the particles whose scene has a wall particle at all.

    An exact k-nearest-neighbour search (``torch_cluster.knn``, k = 1): no radius cap.
    """
    from torch_cluster import knn

    n = x.shape[0]
    wall = particle_type != FLUID
    d = x.new_zeros(x.shape)
    found = torch.zeros(n, dtype=torch.bool, device=x.device)
    if n == 0 or not bool(wall.any()):
        return d, found
    widx = torch.nonzero(wall, as_tuple=True)[0]
    bw = batch[widx] if batch is not None else None
    pair = knn(x[widx], x, 1, batch_x=bw, batch_y=batch)   # pair[0]: query i, pair[1]: index in widx
    d[pair[0]] = x[widx[pair[1]]] - x[pair[0]]
    found[pair[0]] = True
    return d, found


def theta_limited_divergence(flux: torch.Tensor, alpha: torch.Tensor, receivers: torch.Tensor,
                             senders: torch.Tensor):
    """dα_i = Σ_j θ_ij F_ij with the solver's one-pass θ limiter (``torchsph.mixture``).

    Args:
        flux: (E, K) F_ij, the change of α_i due to edge (j → i); antisymmetric over the two
            orientations of a pair and zero-sum over k.
        alpha: (N, K) current fractions (≥ 0).
        receivers, senders: (E,) i and j of every edge.

    Returns:
        (dα (N, K), θ (N,)). With antisymmetric ``flux``, Σ_i dα_i = 0 per phase, and
        α + dα ≥ 0 (up to round-off).
    """
    n = alpha.shape[0]
    out = torch.zeros_like(alpha).index_add_(0, receivers, flux.clamp(max=0.0))   # O ≤ 0
    neg = out < 0
    ratio = torch.where(neg, alpha.clamp(min=0.0) / torch.where(neg, -out, torch.ones_like(out)),
                        torch.full_like(out, float("inf")))
    theta = ratio.min(dim=-1).values.clamp(min=0.0, max=1.0) if n else alpha.new_ones(0)
    w = torch.minimum(theta[receivers], theta[senders]).unsqueeze(-1)
    return torch.zeros_like(alpha).index_add_(0, receivers, w * flux), theta


class LearnedSimulator(nn.Module):
    """GNS encode–process–decode network predicting acceleration and conservative dα.

    Args:
        dim: spatial dimension D.
        num_phases: K.
        num_params: P per-scene material parameters.
        connectivity_radius: R (dataset units).
        history: number of past velocities in the node inputs (C in [SGGP20]; positions = C+1).
        stats: normalisation statistics: ``vel_mean, vel_std, acc_mean, acc_std`` (D),
            ``param_mean, param_std`` (P), ``alpha_rate_std`` (scalar). Missing entries default
            to zero mean / unit std.
        noise_std: training noise std; the velocity and acceleration stds are widened to
            sqrt(std² + noise_std²) as in [SGGP20].
        latent, hidden, num_layers, mlp_layers: network sizes (GNS: 128, 128, 10, 2).
        type_embedding: size of the particle-type embedding (GNS: 16).
        num_types: number of particle types (0 fluid, 1 wall, 2 moving wall).
        conditioning: ``"concat"`` (params appended to node inputs) or ``"film"``.
        wall_distance: include the nearest-wall features (module docstring).
        wall_feature_radius: L / R, the distance (in connectivity radii) at which the wall
            feature saturates.
        max_num_neighbors: initial cap for the radius graph (grown automatically).
        alpha_flux: ``"gradient"`` (diffusive D_ij (α_j − α_i) plus a density-gated drift) or
            ``"pair_legacy"`` (the pre-issue-22 head, for old checkpoints); module docstring.
        density_index: indices of the phase densities ρ_0 … ρ_{K−1} in ``params`` (the drift gate);
            None: unknown, no drift.
        density_feature: the solver's volume ratio φ_i − 1 as a node input (needs R ≥ 4 r).
        particle_radius, V0: the data's discretisation (the density feature's h = 4r and V0).
    """

    def __init__(self, dim: int, num_phases: int, num_params: int, connectivity_radius: float,
                 history: int = 5, stats: Optional[dict] = None, noise_std: float = 0.0,
                 latent: int = 128, hidden: int = 128, num_layers: int = 10,
                 mlp_layers: int = 2, type_embedding: int = 16, num_types: int = 3,
                 conditioning: str = "concat", wall_distance: bool = True,
                 wall_feature_radius: float = 4.0, max_num_neighbors: int = 32,
                 alpha_flux: str = "gradient", density_index: Optional[list] = None,
                 density_feature: bool = False, particle_radius: Optional[float] = None,
                 V0: Optional[float] = None):
        super().__init__()
        if conditioning not in ("concat", "film"):
            raise ValueError(f"conditioning must be 'concat' or 'film', got {conditioning!r}")
        if alpha_flux not in ALPHA_FLUXES:
            raise ValueError(f"alpha_flux must be one of {', '.join(ALPHA_FLUXES)}, got {alpha_flux!r}")
        self.dim, self.num_phases, self.num_params = dim, num_phases, num_params
        self.radius = float(connectivity_radius)
        self.alpha_flux = alpha_flux
        self.density_index = None if density_index is None else [int(i) for i in density_index]
        if self.density_index is not None and len(self.density_index) != num_phases:
            raise ValueError(f"density_index needs {num_phases} entries, got {self.density_index}")
        self.density_feature = bool(density_feature)
        if self.density_feature:
            from torchsph.lattice import rest_volume, support_radius

            if particle_radius is None:
                raise ValueError("density_feature needs the data's particle_radius")
            self.support = support_radius(particle_radius)
            if self.radius < self.support:
                raise ValueError(f"density_feature needs a graph radius covering the solver's support "
                                 f"h = {self.support:g} (4 particle radii), got R = {self.radius:g}")
            self.V0 = float(V0) if V0 is not None else rest_volume(particle_radius, dim, dim == 2)
        self.history = int(history)
        self.conditioning = conditioning
        self.max_num_neighbors = int(max_num_neighbors)
        self.use_walls = bool(wall_distance)
        self.wall_length = float(wall_feature_radius) * self.radius
        stats = stats or {}

        def vec(name, n, default):
            val = stats.get(name)
            t = torch.full((n,), float(default)) if val is None else torch.as_tensor(
                val, dtype=torch.float32).reshape(-1).expand(n).clone()
            return t

        widen = lambda s: torch.sqrt(s ** 2 + noise_std ** 2)  # noqa: E731
        self.register_buffer("vel_mean", vec("vel_mean", dim, 0.0))
        self.register_buffer("vel_std", widen(vec("vel_std", dim, 1.0)).clamp(min=1e-12))
        self.register_buffer("acc_mean", vec("acc_mean", dim, 0.0))
        self.register_buffer("acc_std", widen(vec("acc_std", dim, 1.0)).clamp(min=1e-12))
        pstd = vec("param_std", num_params, 1.0)
        self.register_buffer("param_mean", vec("param_mean", num_params, 0.0))
        self.register_buffer("param_std", torch.where(pstd > 1e-12, pstd, torch.ones_like(pstd)))
        ars = float(stats.get("alpha_rate_std") or 1.0)
        self.register_buffer("alpha_rate_std", torch.tensor(ars if ars > 1e-12 else 1.0))

        self.type_embedding = nn.Embedding(num_types, type_embedding)
        d_node = history * dim + num_phases + type_embedding
        d_node += dim + 1 if self.use_walls else 0
        d_node += 1 if self.density_feature else 0
        d_node += num_params if conditioning == "concat" else 0
        cond_dim = num_params if conditioning == "film" and num_params > 0 else 0
        self.node_encoder = MLP(d_node, hidden, latent, mlp_layers)
        self.edge_encoder = MLP(dim + 1, hidden, latent, mlp_layers)
        self.processor = nn.ModuleList(
            InteractionLayer(latent, hidden, mlp_layers, cond_dim) for _ in range(num_layers))
        self.decoder = MLP(latent, hidden, dim, mlp_layers, layer_norm=False)
        if alpha_flux == "pair_legacy":
            self.flux_head = MLP(2 * latent + dim + 1 + num_phases, hidden, num_phases, mlp_layers,
                                 layer_norm=False)
        else:
            self.diffusion_head = MLP(2 * latent + 2, hidden, 1, mlp_layers, layer_norm=False)
            self.drift_head = MLP(2 * latent + dim + 1 + num_phases, hidden, num_phases, mlp_layers,
                                  layer_norm=False)

    # ---------------------------------------------------------------- graph and features
    def graph(self, x: torch.Tensor, batch: Optional[torch.Tensor]):
        """Radius graph (senders, receivers); the neighbour cap grows and is remembered."""
        s, r, cap = build_radius_graph(x, self.radius, batch, self.max_num_neighbors)
        self.max_num_neighbors = cap
        return s, r

    def wall_features(self, x, particle_type, batch):
        """(N, D + 1) nearest-wall features q = min(|d|/L, 1) and d̂ (1 − q) (module docstring)."""
        d, found = nearest_wall(x, particle_type, batch)
        dist = d.norm(dim=-1, keepdim=True)
        q = torch.where(found.unsqueeze(-1), (dist / self.wall_length).clamp(max=1.0),
                        torch.ones_like(dist))
        unit = torch.where(dist > 0, d / dist.clamp(min=1e-30), torch.zeros_like(d))
        return torch.cat([q, unit * (1.0 - q)], dim=-1)

    def volume_ratio(self, x, graph):
        """(N, 1) φ_i = Σ_j V0 W(|x_i − x_j|, h) over the graph's edges (self edges included; W = 0
        beyond h ≤ R): the solver's volume ratio ([ZLS24] eq. 15, physics.md §1.2, V_b = V0)."""
        from torchsph.kernels import cubic_spline

        senders, receivers = graph
        w = cubic_spline((x[senders] - x[receivers]).norm(dim=-1), self.support, self.dim)
        return torch.zeros(x.shape[0], 1, dtype=x.dtype, device=x.device).index_add_(
            0, receivers, (self.V0 * w).to(x.dtype).unsqueeze(-1))

    def node_features(self, positions, alpha, particle_type, batch, params, graph=None):
        n = positions.shape[0]
        vel = positions[:, 1:] - positions[:, :-1]                         # (N, C, D)
        vel = (vel - self.vel_mean) / self.vel_std
        feats = [vel.reshape(n, -1), alpha, self.type_embedding(particle_type)]
        if self.use_walls:
            feats.append(self.wall_features(positions[:, -1], particle_type, batch))
        if self.density_feature:
            feats.append(self.volume_ratio(positions[:, -1], graph) - 1.0)
        cond = None
        if self.num_params:
            p = ((params - self.param_mean) / self.param_std)
            p = p[batch] if batch is not None else p.expand(n, -1)
            if self.conditioning == "concat":
                feats.append(p)
            else:
                cond = p
        return torch.cat(feats, dim=-1), cond

    def edge_features(self, x, senders, receivers):
        d = (x[senders] - x[receivers]) / self.radius
        return torch.cat([d, d.norm(dim=-1, keepdim=True)], dim=-1)

    @staticmethod
    def _fluid_pairs(particle_type, senders, receivers):
        """(E,) mask of the fluid–fluid edges i ≠ j (the only ones that carry α)."""
        return (senders != receivers) & (particle_type[senders] == FLUID) & \
            (particle_type[receivers] == FLUID)

    def _antisymmetric(self, head, v, x, alpha, senders, receivers):
        """(E, K) ψ(v_i, v_j, g_ij) − ψ(v_j, v_i, g_ji), projected onto Σ_k = 0."""
        d = (x[senders] - x[receivers]) / self.radius
        dn = d.norm(dim=-1, keepdim=True)
        da = alpha[senders] - alpha[receivers]
        fwd = head(torch.cat([v[receivers], v[senders], d, dn, da], dim=-1))
        bwd = head(torch.cat([v[senders], v[receivers], -d, dn, -da], dim=-1))
        f = fwd - bwd
        return f - f.mean(-1, keepdim=True)

    def phase_flux(self, v, x, alpha, particle_type, senders, receivers):
        """``pair_legacy``: (E, K) antisymmetric, zero-sum pair fluxes F_ij (physical α units per
        frame); zero on self edges and on edges that touch a non-fluid particle."""
        f = self._antisymmetric(self.flux_head, v, x, alpha, senders, receivers)
        keep = self._fluid_pairs(particle_type, senders, receivers)
        return f * keep.unsqueeze(-1).to(f.dtype) * self.alpha_rate_std

    def diffusion_coefficients(self, v, x, alpha, particle_type, senders, receivers):
        """(E,) D_ij = D_ji ≥ 0 with Σ_j D_ij ≤ 1 for every particle (module docstring); zero on self
        edges and on edges that touch a non-fluid particle."""
        dn = ((x[senders] - x[receivers]) / self.radius).norm(dim=-1, keepdim=True)
        dal = (alpha[senders] - alpha[receivers]).abs().sum(-1, keepdim=True)
        a = self.diffusion_head(torch.cat([v[receivers], v[senders], dn, dal], dim=-1))
        b = self.diffusion_head(torch.cat([v[senders], v[receivers], dn, dal], dim=-1))
        keep = self._fluid_pairs(particle_type, senders, receivers).to(a.dtype)
        D = torch.nn.functional.softplus((a + b).squeeze(-1) - 4.0) * keep
        S = torch.zeros(alpha.shape[0], dtype=D.dtype, device=D.device).index_add_(0, receivers, D)
        return D / torch.maximum(torch.maximum(S[receivers], S[senders]), torch.ones_like(D))

    def density_contrast(self, params, batch, n):
        """(N,) γ = (max_k ρ_k − min_k ρ_k) / mean_k ρ_k of each particle's scene (0 if unknown)."""
        if self.density_index is None or params is None or params.shape[-1] == 0:
            return None
        rho = params[:, self.density_index]
        g = (rho.max(-1).values - rho.min(-1).values) / rho.mean(-1).clamp(min=1e-12)
        return g[batch] if batch is not None else g.expand(n)

    def alpha_change(self, v, x, alpha, particle_type, senders, receivers, params=None, batch=None):
        """(N, K) dα of one frame (module docstring): Σ_j D_ij (α_j − α_i) + Σ_j θ_ij G_ij."""
        if self.alpha_flux == "pair_legacy":
            flux = self.phase_flux(v, x, alpha, particle_type, senders, receivers)
            return theta_limited_divergence(flux, alpha, receivers, senders)[0]
        D = self.diffusion_coefficients(v, x, alpha, particle_type, senders, receivers)
        F = D.unsqueeze(-1) * (alpha[senders] - alpha[receivers])
        da = torch.zeros_like(alpha).index_add_(0, receivers, F)
        gamma = self.density_contrast(params, batch, alpha.shape[0])
        if gamma is None:
            return da
        keep = self._fluid_pairs(particle_type, senders, receivers)
        g = self._antisymmetric(self.drift_head, v, x, alpha, senders, receivers)
        g = g * (keep.to(g.dtype) * gamma[receivers]).unsqueeze(-1) * self.alpha_rate_std
        return da + theta_limited_divergence(g, alpha + da, receivers, senders)[0]

    # ---------------------------------------------------------------- network
    def forward(self, positions: torch.Tensor, alpha: torch.Tensor,
                particle_type: torch.Tensor, batch: Optional[torch.Tensor] = None,
                params: Optional[torch.Tensor] = None, return_latents: bool = False):
        """Normalised acceleration and the normalised, limited phase-fraction change.

        Args:
            positions: (N, C+1, D) the last C+1 positions of every particle.
            alpha: (N, K) current phase fractions.
            particle_type: (N,) int.
            batch: (N,) sorted scene index (None: one scene).
            params: (S, P) per-scene material parameters (raw units).

        Returns:
            acc_norm (N, D), rate_norm (N, K) = dα / alpha_rate_std with dα of
            :meth:`alpha_change` (Σ_k dα_k = 0, Σ_i dα_i = 0 per scene and phase, α + dα ≥ 0); with
            ``return_latents`` also the list of (node, edge) latents after the encoder and
            every layer.
        """
        if positions.shape[1] != self.history + 1:
            raise ValueError(f"expected {self.history + 1} positions per particle, "
                             f"got {positions.shape[1]}")
        if params is None:
            params = positions.new_zeros(1, self.num_params)
        x = positions[:, -1]
        senders, receivers = self.graph(x, batch)
        nf, cond = self.node_features(positions, alpha, particle_type, batch, params, (senders, receivers))
        v = self.node_encoder(nf)
        e = self.edge_encoder(self.edge_features(x, senders, receivers))
        lat = [(v, e)]
        for layer in self.processor:
            v, e = layer(v, e, senders, receivers, cond)
            lat.append((v, e))
        acc = self.decoder(v)
        dalpha = self.alpha_change(v, x, alpha, particle_type, senders, receivers, params, batch)
        rate = dalpha / self.alpha_rate_std
        return (acc, rate, lat) if return_latents else (acc, rate)

    # ---------------------------------------------------------------- physics-space helpers
    def target_acc_norm(self, positions: torch.Tensor, next_position: torch.Tensor):
        """Normalised acceleration that maps ``positions`` (N, C+1, D) to ``next_position``."""
        acc = next_position - 2 * positions[:, -1] + positions[:, -2]
        return (acc - self.acc_mean) / self.acc_std

    def target_rate_norm(self, alpha: torch.Tensor, next_alpha: torch.Tensor):
        return (next_alpha - alpha) / self.alpha_rate_std

    def decode_state(self, positions, alpha, acc_norm, rate_norm):
        """Semi-implicit Euler with unit step: v' = v + a, x' = x + v'; α' = α + dα (no clamp:
        the limiter already keeps α ≥ 0 and the fluxes keep Σ_k α_k and every phase volume)."""
        acc = acc_norm * self.acc_std + self.acc_mean
        vel = positions[:, -1] - positions[:, -2] + acc
        return positions[:, -1] + vel, alpha + rate_norm * self.alpha_rate_std

    def step(self, positions, alpha, particle_type, batch=None, params=None):
        """Predicted next positions (N, D) and α (N, K) for every node."""
        acc, rate = self(positions, alpha, particle_type, batch, params)
        return self.decode_state(positions, alpha, acc, rate)


@torch.no_grad()
def rollout(model: LearnedSimulator, position: torch.Tensor, alpha: torch.Tensor,
            particle_type: torch.Tensor, batch: Optional[torch.Tensor] = None,
            params: Optional[torch.Tensor] = None, num_steps: Optional[int] = None):
    """Autoregressive rollout; kinematic particles (type ≠ 0) follow the ground truth.

    Args:
        position: (N, T, D) ground truth; the first C+1 frames seed the rollout and frames
            C+1… give the kinematic particles' motion.
        alpha: (N, T, K) ground truth (first C+1 frames used; kinematic particles follow it).
        num_steps: predicted frames (default T − C − 1).

    Returns:
        position (N, C+1+num_steps, D) and alpha (N, C+1+num_steps, K): seed frames followed
        by predictions.
    """
    c1 = model.history + 1
    n_t = position.shape[1]
    num_steps = n_t - c1 if num_steps is None else int(num_steps)
    if num_steps > n_t - c1:
        raise ValueError(f"need {c1 + num_steps} ground-truth frames, have {n_t}")
    kin = (particle_type != FLUID).unsqueeze(-1)
    pos = [position[:, t] for t in range(c1)]
    al = alpha[:, c1 - 1]
    alphas = [alpha[:, t] for t in range(c1)]
    for s in range(num_steps):
        window = torch.stack(pos[-c1:], dim=1)
        nxt, nal = model.step(window, al, particle_type, batch, params)
        t = c1 + s
        nxt = torch.where(kin, position[:, t], nxt)
        nal = torch.where(kin, alpha[:, t], nal)
        pos.append(nxt)
        alphas.append(nal)
        al = nal
    return torch.stack(pos, dim=1), torch.stack(alphas, dim=1)
