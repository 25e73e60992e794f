"""physics.md U26: a lattice scene rotated by 90° evolves identically up to that rotation (tol 1e-10).

Full `ours` steps (bonding network, β, Cross blend, conformation update, polymer stress, solvent
viscosity, both pressure passes, phase transport) on
* a periodic 12 × 12 box with a random mixture state (jittered positions, random α, drifting phase
  velocities, random SPD C), and
* a closed box with 2-layer walls on all four sides under gravity (gravity rotated with the scene).

The second scene is the same state rotated by R = 90° about the box centre: x' = c + R(x − c),
v_k' = R v_k, C' = R C Rᵀ, α' = α. Particle n of one run is particle n of the other; only the pair
order (and so the summation order) differs.

Iteration counts: the pressure passes stop on a mean residual that is rotation-invariant only up to
round-off, so a residual that lies within round-off of the tolerance could take one more iteration in
one run than in the other. The test therefore fixes the counts (min = max iterations = 4), as U25 does.
Measured: fixed counts give max deviations 8e-16 m (x), 4e-13 m/s (v_k), 2e-14 (C); with the default
convergence-based counts the iteration counts happen to agree step by step and the deviations are the
same size, but that depends on where the residuals fall relative to the tolerance, so it is not pinned.
"""
import pytest
import torch

from ..measure import report
from .scenes import NO_STABILITY, DT, fluid, make_sim, mixture_box, randomise

R = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=DT)
FIXED = {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "min_iterations": 4, "min_iterations_div": 4,
         "max_iterations": 4}


def _closed_box(n=10, s=0.05):
    L = n * s
    raw = mixture_box("ours", n=n, s=s)
    raw.update(periodic=[False, False], gravity=[0.0, -9.81],
               domain={"min": [-0.2, -0.2], "max": [L + 0.2, L + 0.2]},
               boundaries=[{"shape": "box", "min": [0.0, 0.0], "max": [L, L], "open_top": False}])
    return raw, L


def _rotate_state(src, dst, centre, L=None):
    fa, fb = fluid(src), fluid(dst)
    x = centre + (fa.x - centre) @ R.T
    if L is not None:
        x = torch.remainder(x, L)
    fb.x = x
    fb.alpha = fa.alpha.clone()
    fb.v_phase = fa.v_phase @ R.T
    fb.C = R @ fa.C @ R.T


def _compare(a, b, centre, L=None):
    fa, fb = fluid(a), fluid(b)
    d = fb.x - (centre + (fa.x - centre) @ R.T)
    if L is not None:
        d = torch.remainder(d + L / 2, L) - L / 2
    report("U26", periodic=L is not None, x_err=d.abs().max(), v_err=(fb.v_phase - fa.v_phase @ R.T).abs().max(),
           C_err=(fb.C - R @ fa.C @ R.T).abs().max(), alpha_err=(fb.alpha - fa.alpha).abs().max())
    assert float(d.abs().max()) <= 1e-10
    torch.testing.assert_close(fb.v_phase, fa.v_phase @ R.T, rtol=0, atol=1e-10)
    torch.testing.assert_close(fb.C, R @ fa.C @ R.T, rtol=0, atol=1e-10)
    torch.testing.assert_close(fb.alpha, fa.alpha, rtol=0, atol=1e-10)


@pytest.mark.parametrize("scene", ["periodic", "closed_box"])
def test_u26_rotation_by_90_degrees(scene):
    if scene == "periodic":
        raw, L = mixture_box("ours", n=12, s=0.05), 0.6
        wrap = L
    else:
        raw, L = _closed_box()
        wrap = None
    raw["solver"] = dict(FIXED, stability=dict(NO_STABILITY))  # a jittered start (scenes.NO_STABILITY)
    centre = torch.full((2,), L / 2, dtype=DT)
    a = make_sim(raw)
    randomise(a, seed=5, vel=0.05, jitter=0.1 if scene == "periodic" else 0.05)
    raw_b = dict(raw, gravity=(R @ torch.tensor(raw["gravity"], dtype=DT)).tolist())
    b = make_sim(raw_b)
    _rotate_state(a, b, centre, wrap)
    moved = fluid(a).x.clone()
    for _ in range(20):
        a.step(1e-3)
        b.step(1e-3)
    assert a.status() == ["ok"] and b.status() == ["ok"]
    # the state evolved (the comparison is not between two frozen states)
    assert float((fluid(a).x - moved).abs().max()) > 1e-4
    assert float((fluid(a).C - torch.eye(2, dtype=DT)).abs().max()) > 1e-3
    _compare(a, b, centre, wrap)
