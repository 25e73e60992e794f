"""physics.md U3 extra rows: lattice sums at h = 3s and h = 4s (tol 1e-6, as the h = 2s table).

φ = Σ_j V0 W(x_j) over an infinite lattice (self included) and G = Σ_j V0 (x_j − x_i) ⊗ ∇W_ij = g I at an
interior particle, V0 = s^d (uncalibrated). physics.md §D.1: at h = 3s φ = 1.004115 / 1.003440 / 1.001795 and
g = 0.987654 / 1.006725 / 1.010123; at h = 4s φ = 1.000000 / 0.999958 / 1.000079 (1D / 2D / 3D).
"""
import pytest
import torch

from torchsph.kernels import cubic_spline
from torchsph.scene import lattice_offsets
from torchsph.sph import make_pairs

from ..measure import report

DT = torch.float64

PHI = {3: (1.004115, 1.003440, 1.001795), 4: (1.000000, 0.999958, 1.000079)}
G = {3: (0.987654, 1.006725, 1.010123)}


def _centre_pairs(dim, s, h):
    """Pairs (origin, every other lattice point within the offsets) of an interior lattice particle."""
    x = lattice_offsets(s, h, dim).to(DT)
    c = int(torch.argmin(x.norm(dim=1)))
    j = torch.arange(x.shape[0])
    j = j[j != c]
    return make_pairs(torch.zeros_like(j), j, x[c:c + 1], x, 1, h, dim)


@pytest.mark.parametrize("ratio", [3, 4])
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_u3_lattice_phi_and_g_wide_support(dim, ratio):
    s = 1.0
    h = ratio * s
    V0 = s ** dim
    p = _centre_pairs(dim, s, h)
    # the offsets must reach beyond the support, or the sum would be truncated silently
    assert float(p.r.max()) >= h
    W0 = float(cubic_spline(torch.zeros((), dtype=DT), h, dim))
    phi = V0 * W0 + float((V0 * p.W).sum())
    assert abs(phi - PHI[ratio][dim - 1]) <= 1e-6, phi
    Gm = -(V0 * p.x_ij.unsqueeze(2) * p.gradW.unsqueeze(1)).sum(0)
    report("U3", part=f"h={ratio}s", dim=dim, phi_dev=abs(phi - PHI[ratio][dim - 1]),
           g_dev=float((Gm - G[ratio][dim - 1] * torch.eye(dim, dtype=DT)).abs().max()) if ratio in G else "n/a")
    if ratio in G:
        torch.testing.assert_close(Gm, G[ratio][dim - 1] * torch.eye(dim, dtype=DT), rtol=0, atol=1e-6)
    else:  # h = 4s: physics.md gives no g; G is still isotropic on the lattice
        torch.testing.assert_close(Gm, Gm[0, 0] * torch.eye(dim, dtype=DT), rtol=0, atol=1e-12)
    # Σ_j ∇W_ij = 0 at an interior lattice particle (symmetry), for every support
    assert float(p.gradW.sum(0).abs().max()) <= 1e-12
