"""Weiler et al. 2018 implicit viscosity (torchsph/viscosity/weiler2018.py) against a dense direct solve.

A small jittered 2D fluid set (6 × 5 particles, ±0.2 s) above a 2-layer wall that moves tangentially,
random per-particle μ and ρ. The backward-Euler system of the module docstring,

    m_i v_i − dt Σ_j k_ij B_ij (v_i − v_j) − dt Σ_b k_ib B_ib (v_i − v_b) = m_i v*_i,
    Monaghan: k_ij = 2(d+2) V0² μ_ij/(r² + 0.01h²), B_ij = ∇W_ij x_ijᵀ;
    Morris: k_ij = 2 V0² μ_ij/(r² + 0.01h²), B_ij = (x_ij·∇W_ij) I;
    μ_ij = (μ_i + μ_j)/2, walls k_ib = c V0 V_b μ_i/(r² + 0.01h²),

is assembled here as a dense (N·D × N·D) matrix from that formula (independently of the module's
matrix-free code), solved with torch.linalg.solve, and compared with the CG result at a tight CG
tolerance. The dense matrix is also checked to be symmetric positive definite (what CG needs), and
its viscous part to equal the explicit operator of torchsph/viscosity/explicit.py (m_i a_i).
Measured (dt = 0.01, cond(A) = 22 / 8.5): CG at tol 1e-13 matches the dense solve to 3.5e-13 (Monaghan,
46 iterations) and 9.8e-14 (Morris, 24); the viscous step changes v by 83 % / 78 % of ‖v*‖.
"""
import pytest
import torch

from torchsph.sph import ETA2
from torchsph.viscosity import explicit_viscosity_accel, implicit_viscosity_solve

from ..helpers import brute_pairs, lattice

DT = torch.float64


def _scene(seed=0, s=0.1):
    dim, h = 2, 2 * s
    g = torch.Generator().manual_seed(seed)
    xf = lattice([6, 5], s, dim)
    xf = xf + 0.2 * s * (2 * torch.rand(xf.shape, generator=g, dtype=DT) - 1)
    xb = lattice([8, 2], s, dim)
    xb[:, 0] -= s
    xb[:, 1] -= 2 * s
    ff = brute_pairs(xf, xf, h, dim)
    fb = brute_pairs(xf, xb, h, dim, same=False)
    N, M = xf.shape[0], xb.shape[0]
    mu = 0.5 + 2.0 * torch.rand(N, generator=g, dtype=DT)
    rho = 0.8 + 0.4 * torch.rand(N, generator=g, dtype=DT)
    v_star = torch.randn(N, dim, generator=g, dtype=DT)
    vb = torch.zeros(M, dim, dtype=DT)
    vb[:, 0] = 0.7  # a wall sliding along x
    Vb = 1.2 * s * s * torch.ones(M, dtype=DT)
    return dict(ff=ff, fb=fb, N=N, D=dim, V0=s * s, Vb=Vb, mu=mu, rho=rho, v_star=v_star, vb=vb, h=h)


def _dense_system(sc, dt, operator):
    """(A, b) of the backward-Euler system, assembled pair by pair."""
    N, D, V0 = sc["N"], sc["D"], sc["V0"]
    c = 2.0 * (D + 2) if operator == "monaghan" else 2.0
    K = torch.zeros(N * D, N * D, dtype=DT)
    wall_rhs = torch.zeros(N, D, dtype=DT)

    def block(x, gw):
        if operator == "monaghan":
            return torch.outer(gw, x)
        return torch.dot(x, gw) * torch.eye(D, dtype=DT)

    ff, fb = sc["ff"], sc["fb"]
    for e in range(ff.num_edges):
        i, j = int(ff.i[e]), int(ff.j[e])
        x, gw, r = ff.x_ij[e], ff.gradW[e], float(ff.r[e])
        k = c * V0 * V0 * 0.5 * float(sc["mu"][i] + sc["mu"][j]) / (r * r + ETA2 * sc["h"] ** 2)
        B = k * block(x, gw)
        K[i * D:(i + 1) * D, i * D:(i + 1) * D] += B
        K[i * D:(i + 1) * D, j * D:(j + 1) * D] -= B
    for e in range(fb.num_edges):
        i, b = int(fb.i[e]), int(fb.j[e])
        x, gw, r = fb.x_ij[e], fb.gradW[e], float(fb.r[e])
        k = c * V0 * float(sc["Vb"][b]) * float(sc["mu"][i]) / (r * r + ETA2 * sc["h"] ** 2)
        B = k * block(x, gw)
        K[i * D:(i + 1) * D, i * D:(i + 1) * D] += B
        wall_rhs[i] += B @ sc["vb"][b]
    m = sc["rho"] * V0
    Mm = torch.diag(m.repeat_interleave(D))
    A = Mm - dt * K
    b = (m.unsqueeze(1) * sc["v_star"] - dt * wall_rhs).reshape(-1)
    return A, b, K, wall_rhs


@pytest.mark.parametrize("operator", ["monaghan", "morris"])
def test_weiler2018_cg_equals_dense_solve(operator):
    sc = _scene()
    dt = 0.01  # dt ν/s² ≈ 1.5: the viscous part dominates the mass matrix (the solve is not ≈ v*)
    A, b, K, wall_rhs = _dense_system(sc, dt, operator)
    # what CG relies on: A symmetric positive definite
    torch.testing.assert_close(A, A.T, rtol=0, atol=1e-12 * float(A.abs().max()))
    ev = torch.linalg.eigvalsh(A)
    assert float(ev.min()) > 0
    m_min = float((sc["rho"] * sc["V0"]).min())
    assert float(ev.max()) > 5 * m_min  # the viscous part is not negligible against M
    v_dense = torch.linalg.solve(A, b).reshape(sc["N"], sc["D"])
    scene = torch.zeros(sc["N"], dtype=torch.long)
    v_cg, info = implicit_viscosity_solve(sc["ff"], sc["fb"], sc["v_star"], sc["vb"], sc["V0"], sc["Vb"], sc["mu"],
                                          sc["rho"], dt, sc["D"], scene, 1, tol=1e-13, max_iter=500,
                                          operator=operator)
    assert int(info.iterations[0]) < 500
    err = float((v_cg - v_dense).norm() / v_dense.norm())
    assert err <= 1e-10, err
    assert float((v_dense - sc["v_star"]).norm() / sc["v_star"].norm()) > 0.1  # the viscosity acted
    # the implicit operator is the explicit one: (K v)_i − Σ_b k B v_b = m_i a_i^explicit
    v = sc["v_star"]
    a = explicit_viscosity_accel(sc["ff"], sc["fb"], v, sc["vb"], sc["V0"], sc["Vb"], sc["mu"], sc["rho"], sc["D"],
                                 operator=operator)
    Kv = (K @ v.reshape(-1)).reshape(sc["N"], sc["D"]) - wall_rhs
    torch.testing.assert_close(Kv, (sc["rho"] * sc["V0"]).unsqueeze(1) * a, rtol=1e-12,
                               atol=1e-12 * float(Kv.abs().max()))
