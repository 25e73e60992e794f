"""architecture.md §8 "Python functions with fixed names": each exists under its documented module and name, takes
the documented parameters in the documented order (extra parameters only with defaults, so every
documented call keeps working), and is tensor in → tensor out.

The list is written here on purpose (not read from docs/architecture.md): a change of a contract must show up as a
change of this file.
"""
import importlib
import inspect

import pytest
import torch

DT = torch.float64

# (module, name, documented parameters in order, documented defaults)
CONTRACTS = [
    ("torchsph.kernels", "cubic_spline", ["r", "h", "dim"], {}),
    ("torchsph.kernels", "cubic_spline_grad", ["x_ij", "r", "h", "dim"], {}),
    ("torchsph.viscoelastic", "conformation_rate", ["C", "grad_v", "relaxation_time", "beta"], {}),
    ("torchsph.rheology", "thinning_factor", ["alpha2", "beta0", "alpha0", "epsilon"], {}),
    ("torchsph.rheology", "effective_viscosity",
     ["alpha2", "shear_rate", "eta0", "eta_max", "alpha0", "cross_l", "cross_N", "kappa_n", "epsilon"], {}),
    ("torchsph.neighbors", "radius_pairs", ["x", "r", "scene", "backend"], {"scene": None, "backend": "cell"}),
]


@pytest.mark.parametrize("module,name,params,defaults", CONTRACTS, ids=[c[1] for c in CONTRACTS])
def test_fixed_name_and_signature(module, name, params, defaults):
    fn = getattr(importlib.import_module(module), name, None)
    assert callable(fn), f"{module}.{name} is missing"
    sig = inspect.signature(fn)
    plist = list(sig.parameters.values())
    positional = [p for p in plist if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    assert [p.name for p in positional[:len(params)]] == params, sig
    assert all(p.kind == p.POSITIONAL_OR_KEYWORD for p in positional[:len(params)]), sig  # callable by keyword too
    for p in plist:
        if p.name not in params and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            assert p.default is not p.empty, f"{name}: undocumented parameter {p.name!r} has no default"
    for k, v in defaults.items():
        assert sig.parameters[k].default == v, (k, sig.parameters[k].default)


def test_documented_calls_tensor_in_tensor_out():
    from torchsph.kernels import cubic_spline, cubic_spline_grad
    from torchsph.neighbors import radius_pairs
    from torchsph.rheology import effective_viscosity, thinning_factor
    from torchsph.viscoelastic import conformation_rate

    g = torch.Generator().manual_seed(0)
    x = torch.rand(30, 2, generator=g, dtype=DT)
    r = x.norm(dim=1)
    W = cubic_spline(r, 1.0, 2)
    assert isinstance(W, torch.Tensor) and W.shape == (30,) and W.dtype == DT
    gW = cubic_spline_grad(x_ij=x, r=r, h=1.0, dim=2)
    assert gW.shape == (30, 2)
    C = torch.eye(3, dtype=DT).expand(4, 3, 3).clone()
    L = torch.zeros(4, 3, 3, dtype=DT)
    L[:, 0, 1] = 1.0
    R = conformation_rate(C, L, 0.5, 0.0)
    assert R.shape == (4, 3, 3)
    torch.testing.assert_close(R[:, 0, 1], torch.ones(4, dtype=DT))  # L C + C Lᵀ at C = I, L_xy = 1
    a2 = torch.tensor([0.0, 0.3, 0.9], dtype=DT)
    b = thinning_factor(a2, 0.25, 0.55, 1e-6)
    assert b.shape == (3,) and float(b[2]) == 0.0
    eta = effective_viscosity(a2, torch.zeros(3, dtype=DT), 6.0, 10.0, 0.55, 10.0, 5.0, 1.2, 1e-6)
    assert eta.shape == (3,)
    i, j = radius_pairs(x, 0.2)
    assert i.dtype == torch.long and j.dtype == torch.long and i.shape == j.shape
    d = (x[i] - x[j]).norm(dim=1)
    assert bool((d < 0.2).all()) and bool((i != j).all())
    brute = ((torch.cdist(x, x) < 0.2) & ~torch.eye(30, dtype=torch.bool)).sum()
    assert i.numel() == int(brute)
    # scene ids separate scenes
    scene = torch.tensor([0] * 15 + [1] * 15)
    i2, j2 = radius_pairs(x, 0.2, scene=scene, backend="cell")
    assert bool((scene[i2] == scene[j2]).all())
    try:
        import torch_cluster  # noqa: F401
    except ImportError:
        return
    i3, j3 = radius_pairs(x, 0.2, scene, "torch_cluster")
    assert torch.equal(i3, i2) and torch.equal(j3, j2)
