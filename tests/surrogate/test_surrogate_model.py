"""Surrogate network: message passing, symmetries, neighbour graph, α validity."""
import pytest
import torch

from surrogate.data import TrajectoryFile, load_metadata
from surrogate.model import (LearnedSimulator, build_radius_graph, nearest_wall, rollout,
                            theta_limited_divergence)
from surrogate.synthetic import PARAM_NAMES, make_synthetic_dataset




@pytest.fixture(scope="module")
def traj(tmp_path_factory):
    root = make_synthetic_dataset(tmp_path_factory.mktemp("ds"), n_train=1, n_valid=1,
                                  n_test=1, n_frames=16)
    meta = load_metadata(root)
    tf = TrajectoryFile(root / "train.h5", meta["param_names"])
    return meta, tf.read(0)


def make_model(meta, **kw):
    torch.manual_seed(0)
    args = dict(dim=meta["dim"], num_phases=meta["num_phases"], num_params=len(PARAM_NAMES),
                connectivity_radius=meta["default_connectivity_radius"], history=3,
                stats={k: meta[k] for k in ("vel_mean", "vel_std", "acc_mean", "acc_std",
                                            "param_mean", "param_std")},
                noise_std=1e-4, latent=16, hidden=16, num_layers=3,
                mlp_layers=1, type_embedding=4)
    args.update(kw)
    return LearnedSimulator(**args).eval()


def inputs(d, t=0, c1=4):
    return (d["position"][:, t:t + c1], d["alpha"][:, t + c1 - 1], d["particle_type"], None,
            d["params"][None])


@pytest.mark.parametrize("conditioning", ["concat", "film"])
def test_every_layer_changes_node_and_edge_latents(traj, conditioning):
    meta, d = traj
    model = make_model(meta, conditioning=conditioning)
    with torch.no_grad():
        _, _, lat = model(*inputs(d), return_latents=True)
    assert len(lat) == 1 + 3
    for (v0, e0), (v1, e1) in zip(lat[:-1], lat[1:]):
        assert (v1 - v0).abs().max() > 1e-4
        assert (e1 - e0).abs().max() > 1e-4


def test_permutation_equivariance(traj):
    meta, d = traj
    model = make_model(meta)
    pos, al, pt, b, par = inputs(d)
    perm = torch.randperm(pos.shape[0], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        acc, rate = model(pos, al, pt, b, par)
        acc_p, rate_p = model(pos[perm], al[perm], pt[perm], b, par)
    torch.testing.assert_close(acc_p, acc[perm], atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(rate_p, rate[perm], atol=2e-5, rtol=1e-4)


def test_translation_invariance(traj):
    meta, d = traj
    # radius away from the wall lattice's pair distances (s, s√2, 2s), so rounding after the
    # shift cannot flip an edge in or out of the graph
    model = make_model(meta, connectivity_radius=0.085)
    pos, al, pt, b, par = inputs(d)
    shift = torch.tensor([0.375, -0.25])
    with torch.no_grad():
        acc, rate = model(pos, al, pt, b, par)
        acc_s, rate_s = model(pos + shift, al, pt, b, par)
    torch.testing.assert_close(acc_s, acc, atol=2e-4, rtol=1e-3)
    torch.testing.assert_close(rate_s, rate, atol=2e-4, rtol=1e-3)


def test_radius_graph_never_truncates():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, generator=g) * 0.2          # dense: ~all pairs within 0.1
    batch = torch.cat([torch.zeros(150, dtype=torch.long), torch.ones(150, dtype=torch.long)])
    radius = 0.1
    s, r, cap = build_radius_graph(x, radius, batch, max_num_neighbors=4)
    assert cap > 4
    got = set(zip(s.tolist(), r.tolist()))
    dist = torch.cdist(x, x)
    same = batch[:, None] == batch[None, :]
    ii, jj = torch.nonzero((dist < radius) & same, as_tuple=True)   # includes self pairs
    want = set(zip(jj.tolist(), ii.tolist()))
    assert got == want


def test_model_remembers_grown_cap(traj):
    meta, d = traj
    model = make_model(meta, max_num_neighbors=2)
    with torch.no_grad():
        model(*inputs(d))
    assert model.max_num_neighbors > 2


def test_theta_limiter_conserves_and_keeps_alpha_nonnegative():
    """Hand-built antisymmetric fluxes that would drive particle 0 negative: the limiter scales
    them so α ≥ 0, every phase volume is unchanged and Σ_k α_k stays 1."""
    alpha = torch.tensor([[0.1, 0.9], [0.5, 0.5], [1.0, 0.0]])
    recv = torch.tensor([0, 1, 0, 2])
    send = torch.tensor([1, 0, 2, 0])
    f01 = torch.tensor([-0.3, 0.3])
    f02 = torch.tensor([-0.1, 0.1])
    flux = torch.stack([f01, -f01, f02, -f02])
    da, theta = theta_limited_divergence(flux, alpha, recv, send)
    # O_0 = (-0.4, 0) → θ_0 = 0.1 / 0.4 = 0.25; O_1 = (0, -0.3): θ_1 = min(1, 0.5/0.3) = 1;
    # O_2 = (0, -0.1): θ_2 = 0 / 0.1 = 0 → edges 0-1 scaled by 0.25, 0-2 by 0
    torch.testing.assert_close(theta, torch.tensor([0.25, 1.0, 0.0]))
    torch.testing.assert_close(da, torch.tensor([[-0.075, 0.075], [0.075, -0.075], [0.0, 0.0]]))
    new = alpha + da
    assert (new >= 0).all()
    torch.testing.assert_close(new.sum(0), alpha.sum(0))
    torch.testing.assert_close(new.sum(-1), torch.ones(3))


def test_nearest_wall_is_exact_and_per_scene():
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0], [10.0, 0.0], [12.0, 0.0]])
    pt = torch.tensor([0, 1, 1, 0, 0])
    batch = torch.tensor([0, 0, 0, 1, 1])
    d, found = nearest_wall(x, pt, batch)
    torch.testing.assert_close(d[0], torch.tensor([1.0, 0.0]))
    assert found[:3].all() and not found[3:].any()          # scene 1 has no wall particle


def test_wall_features_vary_for_fluid(traj):
    """The features the model sees near walls are not a constant clip (issue 13 item 4)."""
    meta, d = traj
    model = make_model(meta)
    fl = d["particle_type"] == 0
    wf = model.wall_features(d["position"][:, 3], d["particle_type"], None)
    q = wf[fl, 0]
    assert (q < 1).float().mean() > 0.2 and q.std() > 0.05


def test_rollout_keeps_alpha_valid_conservative_and_kinematic_exact(traj):
    meta, d = traj
    model = make_model(meta)
    with torch.no_grad():  # exaggerate the α fluxes so the limiter has work to do
        model.alpha_rate_std.fill_(0.5)
    pos, al = d["position"], d["alpha"]
    p, a = rollout(model, pos, al, d["particle_type"], None, d["params"][None], num_steps=10)
    assert p.shape == (pos.shape[0], 14, 2) and a.shape == (pos.shape[0], 14, 2)
    fl = d["particle_type"] == 0
    af = a[fl]
    assert (af >= -1e-6).all() and (af <= 1 + 1e-6).all()
    torch.testing.assert_close(af.sum(-1), torch.ones_like(af[..., 0]), atol=1e-5, rtol=0)
    vol = af[:, 3:].double().sum(0)      # (T, K) phase volumes from the last input frame on
    assert (vol - vol[:1]).abs().max() < 1e-4 * af.shape[0]
    assert (af[:, 3:] - af[:, 3:4]).abs().max() > 1e-3    # ... while α did move
    assert not torch.allclose(af[:, -1], al[fl, 13])   # α was actually predicted
    torch.testing.assert_close(p[~fl], pos[~fl, :14])
    torch.testing.assert_close(a[~fl], al[~fl, :14])


def _fluid_graph(model, d, t=0, c1=4):
    x = d["position"][:, t + c1 - 1]
    s, r = model.graph(x, None)
    keep = model._fluid_pairs(d["particle_type"], s, r)
    return s, r, keep


def test_alpha_change_is_exactly_zero_at_uniform_alpha(traj):
    """The α head produced flux at uniform α (issue 22): with equal phase densities the update is the
    diffusive D_ij (α_j − α_i) alone, exactly zero when every fluid particle has the same α."""
    meta, d = traj
    model = make_model(meta)
    pos, al, pt, b, par = inputs(d)
    uniform = torch.where((pt == 0).unsqueeze(-1), torch.tensor([0.3, 0.7]), al)
    with torch.no_grad():
        _, rate = model(pos, uniform, pt, b, par)
    assert torch.equal(rate[pt == 0], torch.zeros_like(rate[pt == 0]))
    # the same with the phase densities known and equal (the drift gate is 0)
    dm = make_model(meta, density_index=[PARAM_NAMES.index("rho_0"), PARAM_NAMES.index("rho_1")])
    par_eq = par.clone()
    par_eq[0, PARAM_NAMES.index("rho_1")] = par_eq[0, PARAM_NAMES.index("rho_0")]
    with torch.no_grad():
        _, rate = dm(pos, uniform, pt, b, par_eq)
    assert torch.equal(rate[pt == 0], torch.zeros_like(rate[pt == 0]))


def test_diffusion_coefficients_symmetric_capped_and_alpha_within_neighbour_bounds(traj):
    """D_ij = D_ji ≥ 0, Σ_j D_ij ≤ 1 even when the head asks for far more, and every new α_i lies within
    the bounds of its fluid neighbours' (and its own) α."""
    meta, d = traj
    model = make_model(meta)
    with torch.no_grad():
        model.diffusion_head[-1].bias.fill_(5.0)          # D ~ softplus(10 - 4) ≈ 6 per edge: the cap binds
    pos, al, pt, b, par = inputs(d)
    fl = pt == 0
    g = torch.Generator().manual_seed(3)
    a1 = torch.rand(al.shape[0], generator=g)
    alpha = torch.where(fl.unsqueeze(-1), torch.stack([1 - a1, a1], -1), al)
    s, r, keep = _fluid_graph(model, d)
    with torch.no_grad():
        v = torch.randn(alpha.shape[0], 16, generator=g)
        D = model.diffusion_coefficients(v, pos[:, -1], alpha, pt, s, r)
        _, rate = model(pos, alpha, pt, b, par)
    assert (D >= 0).all() and (D[~keep] == 0).all()
    pair = {(int(i), int(j)): float(x) for i, j, x in zip(r, s, D)}
    assert all(pair[(j, i)] == x for (i, j), x in pair.items())
    rows = torch.zeros(alpha.shape[0]).index_add_(0, r, D)
    assert float(rows.max()) <= 1 + 1e-6 and float(rows.max()) > 0.9      # capped, and the cap binds
    new = alpha + rate * model.alpha_rate_std
    nb_lo, nb_hi = alpha[:, 1].clone(), alpha[:, 1].clone()
    for i, j, k in zip(r.tolist(), s.tolist(), keep.tolist()):
        if k:
            nb_lo[i] = min(nb_lo[i], alpha[j, 1])
            nb_hi[i] = max(nb_hi[i], alpha[j, 1])
    assert (new[fl, 1] >= nb_lo[fl] - 1e-6).all() and (new[fl, 1] <= nb_hi[fl] + 1e-6).all()
    assert (new[fl, 1] - alpha[fl, 1]).abs().max() > 1e-2                # α did move
    torch.testing.assert_close(new[fl].sum(0), alpha[fl].sum(0))        # phase volumes kept


def test_drift_part_acts_only_with_a_density_contrast_and_conserves(traj):
    meta, d = traj
    i0, i1 = PARAM_NAMES.index("rho_0"), PARAM_NAMES.index("rho_1")
    model = make_model(meta, density_index=[i0, i1])
    with torch.no_grad():
        model.alpha_rate_std.fill_(0.5)                   # exaggerate the drift so the limiter works
    pos, al, pt, b, par = inputs(d)
    fl = pt == 0
    uniform = torch.where(fl.unsqueeze(-1), torch.tensor([0.3, 0.7]), al)
    par_c = par.clone()
    par_c[0, i0], par_c[0, i1] = 1000.0, 1300.0
    with torch.no_grad():
        _, rate = model(pos, uniform, pt, b, par_c)
    da = rate * model.alpha_rate_std
    assert da[fl].abs().max() > 1e-3                      # the drift need not vanish at uniform α
    new = uniform + da
    assert (new[fl] >= -1e-6).all() and (new[fl] <= 1 + 1e-6).all()
    torch.testing.assert_close(new[fl].sum(0), uniform[fl].sum(0))
    torch.testing.assert_close(new[fl].sum(-1), torch.ones(int(fl.sum())))


def test_density_feature_is_the_solvers_volume_ratio(traj):
    """φ_i on the model's graph equals surrogate.metrics.volume_ratio (the solver's eq. 15 sum)."""
    from surrogate import metrics as M

    meta, d = traj
    r = float(meta["particle_radius"])
    model = make_model(meta, connectivity_radius=4.2 * r, density_feature=True, particle_radius=r)
    x = d["position"][:, 3]
    fl = d["particle_type"] == 0
    phi = model.volume_ratio(x, model.graph(x, None))[:, 0]
    want = M.volume_ratio(x[fl], x[~fl], r, 2, model.V0)
    torch.testing.assert_close(phi[fl], want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="support"):
        make_model(meta, connectivity_radius=3.0 * r, density_feature=True, particle_radius=r)
