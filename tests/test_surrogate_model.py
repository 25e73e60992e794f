"""Surrogate network: message passing, symmetries, neighbour graph, α validity."""
import pytest
import torch

from surrogate.data import TrajectoryFile, load_metadata
from surrogate.model import LearnedSimulator, build_radius_graph, project_alpha, rollout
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
                noise_std=1e-4, bounds=meta["bounds"], latent=16, hidden=16, num_layers=3,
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
    model = make_model(meta, wall_distance=False, connectivity_radius=0.085)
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


def test_project_alpha_valid():
    a = torch.tensor([[-0.2, 1.2], [0.3, 0.7], [2.0, -1.0]])
    p = project_alpha(a)
    assert (p >= 0).all() and (p <= 1).all()
    torch.testing.assert_close(p.sum(-1), torch.ones(3))


def test_rollout_keeps_alpha_valid_and_kinematic_exact(traj):
    meta, d = traj
    model = make_model(meta)
    with torch.no_grad():  # exaggerate the α rate so the clamp has work to do
        model.alpha_rate_std.fill_(0.5)
    pos, al = d["position"], d["alpha"]
    p, a = rollout(model, pos, al, d["particle_type"], None, d["params"][None], num_steps=10)
    assert p.shape == (pos.shape[0], 14, 2) and a.shape == (pos.shape[0], 14, 2)
    fl = d["particle_type"] == 0
    af = a[fl]
    assert (af >= 0).all() and (af <= 1).all()
    torch.testing.assert_close(af.sum(-1), torch.ones_like(af[..., 0]), atol=1e-5, rtol=0)
    assert not torch.allclose(af[:, -1], al[fl, 13])   # α was actually predicted
    torch.testing.assert_close(p[~fl], pos[~fl, :14])
    torch.testing.assert_close(a[~fl], al[~fl, :14])
