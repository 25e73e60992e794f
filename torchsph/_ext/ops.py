"""Fake (meta) implementations of the ``torchsph_ext`` ops: output shapes and dtypes without running them, so that
``torch.compile`` traces a call as one op and the tensor API (``FakeTensor``, ``torch.library.opcheck``) works.

Imported by :mod:`torchsph._ext` after the C++ library has registered the schemas.
"""
from __future__ import annotations

import torch

import torchsph._ext._C  # noqa: F401  (the C++ library: registers the schemas and CPU kernels)

__all__ = ["OPS"]

OPS = torch.ops.torchsph_ext


def _rows(ptr):
    return ptr.shape[0] - 1


@torch.library.register_fake("torchsph_ext::cell_pairs")
def _(x, scene, bx, bscene, bvol, active, h, V0, num_scenes, box_lo, box_len, periodic, cells_per_h):
    N, D = x.shape
    ctx = torch.library.get_ctx()
    E, Eb = ctx.new_dynamic_size(), ctx.new_dynamic_size()
    i32 = dict(dtype=torch.int32, device=x.device)
    return [x.new_empty((N + 1,), **i32), x.new_empty((E,), **i32), x.new_empty((E, D)),
            x.new_empty((N + 1,), **i32), x.new_empty((Eb,), **i32), x.new_empty((Eb, D)),
            x.new_empty((N,)), x.new_empty((N,), dtype=torch.long), x.new_empty((N, D)), x.new_empty((N, D))]


@torch.library.register_fake("torchsph_ext::csr_matvec")
def _(ptr, col, val, p):
    return val.new_empty((_rows(ptr), val.shape[1]))


@torch.library.register_fake("torchsph_ext::csr_vdot")
def _(ptr, col, val, u):
    return val.new_empty((_rows(ptr),))


@torch.library.register_fake("torchsph_ext::csr_factor")
def _(ptr, col, val, g, rho, zeta, V0):
    return val.new_empty((_rows(ptr),))


@torch.library.register_fake("torchsph_ext::jacobi")
def _(ptr, col, val, g, bptr, bcol, bval, vb, u, A, rho, zeta, p_init, phi, nn, n_min, dt, V0, A_ref, scene, counts,
      tol, min_it, max_it):
    S, n, D = counts.shape[0], _rows(ptr), val.shape[1]
    return [val.new_empty((n, D)), val.new_empty((n, D)), val.new_empty((n,)), counts.new_empty((S,), dtype=torch.long),
            val.new_empty((S,))]


@torch.library.register_fake("torchsph_ext::pair_interp")
def _(ptr, col, xi, xj, f, V, h, periodic, box_len):
    F = f.numel() // max(f.shape[0], 1) if f.dim() > 1 else 1
    return xi.new_empty((_rows(ptr), F))


@torch.library.register_fake("torchsph_ext::pair_gradient")
def _(ptr, col, val, xi, xj, fi, fj, want_G, periodic, box_len):
    n, D = _rows(ptr), val.shape[1]
    F = fi.numel() // max(fi.shape[0], 1)
    return [val.new_empty((n, F, D)), val.new_empty((n, D, D) if want_G else (0,))]


@torch.library.register_fake("torchsph_ext::pair_laplacian")
def _(ptr, col, val, xi, xj, vi, vj, mu_i, mu_j, op, h, periodic, box_len, want_T):
    n, D = _rows(ptr), val.shape[1]
    return [val.new_empty((n, D)), val.new_empty((n, D, D) if want_T else (0,))]


@torch.library.register_fake("torchsph_ext::pair_stress_div")
def _(ptr, col, val, xi, sigma, form, R, n, inv_wdp, h, periodic, box_len):
    return val.new_empty((_rows(ptr), val.shape[1]))


@torch.library.register_fake("torchsph_ext::phase_flux")
def _(ptr, col, val, xi, u, alpha, dt, cf, theta, mode, h, periodic, box_len):
    return val.new_empty((_rows(ptr), alpha.shape[1]))


@torch.library.register_fake("torchsph_ext::stability_figures")
def _(x, x_old, x_u, v_phase, alpha, C, scene, rho0, g, dmin, dmax, V0, num_scenes, periodic, box_len):
    N, D = x.shape
    f64 = dict(dtype=torch.float64)
    return [x.new_empty((N, D), **f64), x.new_empty((num_scenes, 7), **f64), x.new_empty((num_scenes, D), **f64)]
