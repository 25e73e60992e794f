"""Neighbour search: both backends equal a brute-force reference, exactly (architecture.md §3, §7)."""
import math

import pytest
import torch

from torchsph.neighbors import NeighborList, default_backend, minimum_image, radius_pairs

try:
    import torch_cluster  # noqa: F401
    BACKENDS = ["cell", "torch_cluster"]
except Exception:  # pragma: no cover - torch-cluster is a declared dependency
    BACKENDS = ["cell"]




def brute(x, r, scene=None, periodic=None, box_min=None, box_max=None):
    """All ordered pairs i != j, same scene, |minimum_image(x_i - x_j)| < r, sorted by (i, j)."""
    n, dim = x.shape
    i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    i, j = i.reshape(-1), j.reshape(-1)
    dx = x[i] - x[j]
    if periodic is not None:
        dx = minimum_image(dx, periodic, box_min, box_max)
    d2 = dx[:, 0] * dx[:, 0]
    for d in range(1, dim):
        d2 = d2 + dx[:, d] * dx[:, d]
    keep = (d2 < r * r) & (i != j)
    if scene is not None:
        keep &= scene[i] == scene[j]
    return i[keep], j[keep]


def check(x, r, scene=None, **kw):
    ref = brute(x, r, scene, kw.get("periodic"), kw.get("box_min"), kw.get("box_max"))
    for backend in BACKENDS:
        i, j = radius_pairs(x, r, scene, backend, **kw)
        assert i.dtype == torch.long and j.dtype == torch.long
        assert torch.equal(i, ref[0]) and torch.equal(j, ref[1]), backend
    return ref[0].numel()


def lattice(shape, s, dtype=torch.float64):
    axes = [torch.arange(m, dtype=torch.float64) * s for m in shape]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(shape)).to(dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_random_points_several_unsorted_scenes(dim, dtype):
    g = torch.Generator().manual_seed(dim)
    n = {1: 300, 2: 500, 3: 600}[dim]
    x = torch.rand(n, dim, generator=g, dtype=torch.float64).to(dtype)
    scene = torch.randint(0, 4, (n,), generator=g)  # interleaved ids, one id unused maybe
    r = {1: 0.02, 2: 0.08, 3: 0.15}[dim]
    assert check(x, r) > 0
    assert check(x, r, scene) > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_lattice_distances_exactly_r_and_on_cell_borders(dim, dtype):
    s = 0.1
    shape = {1: (40,), 2: (17, 13), 3: (8, 7, 6)}[dim]
    x = lattice(shape, s, dtype)
    x = x[torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(0))]
    for r in (2 * s, s, 1.5 * s, math.sqrt(2) * s):
        check(x, r)
    scene = torch.arange(x.shape[0]) % 3
    check(x, 2 * s, scene)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("periodic", [[True, False], [False, True], [True, True]])
def test_periodic_2d(periodic, dtype):
    s = 0.1
    x = lattice((20, 12), s, dtype)  # fills [0, 2) x [0, 1.2) exactly: pairs across faces
    scene = (torch.arange(x.shape[0]) // 7) % 2
    kw = dict(periodic=periodic, box_min=[0.0, 0.0], box_max=[2.0, 1.2])
    n_per = check(x, 2 * s, scene, **kw)
    assert n_per > check(x, 2 * s, scene)
    g = torch.Generator().manual_seed(1)
    y = (torch.rand(400, 2, generator=g, dtype=torch.float64) * torch.tensor([2.0, 1.2])).to(dtype)
    check(y, 0.13, None, **kw)
    check(y - 5.0, 0.13, None, **kw)  # positions outside the box are wrapped


@pytest.mark.parametrize("box", [1.0, 0.3, 0.2])  # 0.3: 3 cells of r; 0.2: box = 2 r exactly
def test_periodic_3d_and_small_boxes(box):
    g = torch.Generator().manual_seed(2)
    x = torch.rand(300, 3, generator=g, dtype=torch.float64) * box
    kw = dict(periodic=[True, True, False], box_min=[0.0] * 3, box_max=[box] * 3)
    check(x, 0.1, torch.randint(0, 2, (300,), generator=g), **kw)
    check(x, 0.1, None, periodic=[True] * 3, box_min=[0.0] * 3, box_max=[box] * 3)


def test_periodic_1d_lattice():
    x = lattice((30,), 0.1)
    check(x, 0.2, None, periodic=[True], box_min=[0.0], box_max=[3.0])


def test_dense_cluster_never_truncated():
    g = torch.Generator().manual_seed(3)
    cluster = torch.rand(150, 3, generator=g, dtype=torch.float64) * 0.05   # 149 neighbours each
    sparse = torch.rand(200, 3, generator=g, dtype=torch.float64) * 3.0 + 1.0
    x = torch.cat([sparse, cluster])
    n = check(x, 0.1)
    assert n >= 150 * 149
    if "torch_cluster" in BACKENDS:
        i, _ = radius_pairs(x, 0.1, backend="torch_cluster", max_num_neighbors=4)
        assert torch.bincount(i).max() == 149


def test_empty_singleton_and_far_scenes():
    for backend in BACKENDS:
        for n in (0, 1):
            i, j = radius_pairs(torch.zeros(n, 2), 0.1, backend=backend)
            assert i.numel() == 0 and j.numel() == 0 and i.dtype == torch.long
        # no pair within r at all; coincident points in different scenes never connect
        i, j = radius_pairs(torch.tensor([[0.0, 0.0], [1.0, 0.0]]), 0.5, backend=backend)
        assert i.numel() == 0
        x = torch.zeros(4, 2)
        i, j = radius_pairs(x, 0.5, torch.tensor([1, 0, 1, 0]), backend=backend)
        assert i.tolist() == [0, 1, 2, 3] and j.tolist() == [2, 3, 0, 1]


def test_bad_input():
    x = torch.rand(10, 2)
    with pytest.raises(ValueError, match="shape"):
        radius_pairs(torch.rand(10), 0.1)
    with pytest.raises(ValueError, match="D in 1, 2, 3"):
        radius_pairs(torch.rand(10, 4), 0.1)
    with pytest.raises(ValueError, match="positive"):
        radius_pairs(x, 0.0)
    with pytest.raises(ValueError, match="unknown neighbour backend"):
        radius_pairs(x, 0.1, backend="kdtree")
    with pytest.raises(ValueError, match="box_min and box_max"):
        radius_pairs(x, 0.1, periodic=[True, False])
    with pytest.raises(ValueError, match="2 r"):
        radius_pairs(x, 0.6, periodic=[True, False], box_min=[0, 0], box_max=[1, 1])
    with pytest.raises(ValueError, match="scene"):
        radius_pairs(x, 0.1, torch.zeros(9, dtype=torch.long))
    with pytest.raises(ValueError, match="periodic"):
        radius_pairs(x, 0.1, periodic=[True])
    with pytest.raises(ValueError, match="floating"):
        radius_pairs(torch.zeros(3, 2, dtype=torch.long), 0.1)
    with pytest.raises(ValueError, match="non-finite"):
        radius_pairs(torch.tensor([[0.0, float("nan")], [0.0, 0.0]]), 0.1)


def test_minimum_image():
    dx = torch.tensor([[0.9, 0.9], [-0.6, 0.2], [2.3, -1.7]])
    out = minimum_image(dx, [True, False], [0.0, 0.0], [1.0, 1.0])
    assert torch.allclose(out, torch.tensor([[-0.1, 0.9], [0.4, 0.2], [0.3, -1.7]]))
    assert minimum_image(dx) is dx


@pytest.mark.parametrize("backend", BACKENDS)
def test_neighbor_list_reuse_and_rebuild(backend):
    g = torch.Generator().manual_seed(4)
    x = lattice((20, 20), 0.05) + 0.01 * torch.rand(400, 2, generator=g, dtype=torch.float64)
    scene = torch.arange(400) % 2
    kw = dict(periodic=[True, False], box_min=[0.0, 0.0], box_max=[1.0, 1.0])
    nl = NeighborList(0.1, skin=0.02, backend=backend, **kw)
    for step in range(5):  # small moves (< skin / 2 in total): filter the cached candidates
        i, j = nl.update(x, scene)
        ref = radius_pairs(x, 0.1, scene, **kw)
        assert torch.equal(i, ref[0]) and torch.equal(j, ref[1])
        x = x + 0.0015 * (torch.rand(x.shape, generator=g, dtype=torch.float64) - 0.5)
    assert nl.rebuilds == 1
    x[0, 0] += 0.05  # one big move
    i, j = nl.update(x, scene)
    ref = radius_pairs(x, 0.1, scene, **kw)
    assert nl.rebuilds == 2 and torch.equal(i, ref[0]) and torch.equal(j, ref[1])
    nl.update(x[:-1], scene[:-1])  # N changed
    assert nl.rebuilds == 3
    nl0 = NeighborList(0.1, skin=0.0, backend=backend, **kw)
    nl0.update(x, scene); nl0.update(x, scene)
    assert nl0.rebuilds == 2


def test_default_backend():
    assert default_backend("cuda") == "cell"
    assert default_backend(torch.device("cpu")) in ("cell", "torch_cluster")


@pytest.mark.parametrize("dim", [2, 3])
def test_sparse_domain_uses_searchsorted_path(dim):
    # clusters far apart: the dense cell table would be huge, the sparse key search is used
    g = torch.Generator().manual_seed(5)
    centres = torch.rand(6, dim, generator=g, dtype=torch.float64) * 1000.0
    x = (centres[:, None, :] + 0.2 * torch.rand(6, 40, dim, generator=g, dtype=torch.float64)).reshape(-1, dim)
    scene = torch.randint(0, 2, (x.shape[0],), generator=g)
    assert check(x, 0.1, scene) > 0
    check(x, 0.1, scene, periodic=[True] + [False] * (dim - 1), box_min=[0.0] * dim, box_max=[1000.5] * dim)


def test_huge_sparse_domain():
    x = torch.tensor([[0.0, 0.0, 0.0], [1e-4, 0.0, 0.0], [1e9, -1e9, 1e9], [1e9, -1e9, 1e9 + 5e-5]],
                     dtype=torch.float64)
    check(x, 1e-3)


@pytest.mark.parametrize("grouped", [True, False])
def test_sort_pairs_paths(grouped):
    from torchsph.neighbors import _sort_pairs

    g = torch.Generator().manual_seed(6)
    n = 50
    deg = torch.randint(0, 8, (n,), generator=g)
    deg[7] = 45  # one heavy row: padded sort for small n, global sort fallback otherwise
    i = torch.repeat_interleave(torch.randperm(n, generator=g), deg[torch.randperm(n, generator=g)])
    j = torch.randint(0, n, (i.numel(),), generator=g)
    if not grouped:
        shuffle = torch.randperm(i.numel(), generator=g)
        i, j = i[shuffle], j[shuffle]
    key = torch.unique(i * n + j)
    si, sj = _sort_pairs(i, j, n, grouped=grouped, dedupe=True)
    assert torch.equal(si * n + sj, key)
    k2 = torch.sort(i * n + j).values
    si, sj = _sort_pairs(i, j, n, grouped=grouped)
    assert torch.equal(si * n + sj, k2)
