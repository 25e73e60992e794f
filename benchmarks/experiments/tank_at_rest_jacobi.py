"""Issue 9 experiment: does the form of the pressure iteration make the tank at rest lively?

torchsph's Jacobi (``torchsph.pressure._jacobi``) adds non-negative increments p = max(r, 0)/(dt² V0 A)
with ω = 1, so a particle's pressure never falls within a step. SPlisHSPlasH's DFSPH iterates the
total pressure with the unclamped residual, relaxed and projected: p ← max(p + ½ r/(dt² V0 A), 0).
This script swaps that iteration into torchsph's passes (a monkeypatch of ``torchsph.pressure``
for this process only; the package is unchanged) and runs the tank of :mod:`benchmarks.validation.tank_at_rest`.

    python benchmarks/experiments/tank_at_rest_jacobi.py [SUBSTR ...]   (run the variants whose label contains one)
"""
import sys
import time

import torch

import torchsph.pressure as P
from torchsph.sph import scatter_sum

from benchmarks.validation import tank_at_rest as TR


def make(omega, passes=("inc",)):
    def projected(op, u, vb_term, residual_fn, dt, A, rho, zeta, scene, S, counts, tol, min_it, max_it, p_init, A_min,
                  A_ref=None):
        if A_ref is not None:  # the library's isolated-particle floor (torchsph.pressure._jacobi_start)
            A_min = 1e-6 * A_ref / (rho * op.V0)
        inv = torch.where(A > A_min, 1.0 / (dt * dt * op.V0 * A.clamp_min(1e-300)), torch.zeros_like(A))
        Pt = torch.zeros_like(A) if p_init is None else p_init.clone()
        iters = torch.zeros(S, dtype=torch.long, device=u.device)
        active_s = torch.ones(S, dtype=torch.bool, device=u.device)
        for it in range(max_it + 1):
            a = -op.pressure_sum(Pt) / rho.unsqueeze(1)
            uu = u + dt * zeta.unsqueeze(1) * a
            r = residual_fn(op.divergence(uu, vb_term))  # unclamped
            err = scatter_sum(r.clamp_min(0.0), scene, S) / counts
            if it >= min_it:
                active_s = active_s & (err > tol)
            if it == max_it or not bool(active_s.any()):
                break
            act = active_s[scene]
            Pt = torch.where(act, (Pt + omega * r * inv).clamp_min(0.0), Pt)
            iters = iters + active_s.long()
        return uu, a, Pt, P.SolveInfo(iterations=iters, error=err, capped=err > tol)

    def inc(op, phi, u, vb, dt, A, rho, zeta, scene, S, counts, tol, min_it, max_it, p_init=None, A_min=0.0,
            A_ref=None, fuse=None):
        vb_term = op.boundary_velocity_term(vb) if vb is not None else None
        return projected(op, u, vb_term, lambda Dv: phi - 1.0 + dt * Dv, dt, A, rho, zeta, scene, S, counts, tol,
                         min_it, max_it, p_init, A_min, A_ref)

    def div(op, u, vb, dt, A, rho, zeta, n_neighbors, n_min, scene, S, counts, tol, min_it, max_it, p_init=None,
            phi=None, mode="dfsph", A_min=0.0, A_ref=None, fuse=None):
        vb_term = op.boundary_velocity_term(vb) if vb is not None else None
        ok = n_neighbors >= n_min
        # SPlisHSPlasH: residual of particles with too few neighbours is 0
        return projected(op, u, vb_term, lambda Dv: torch.where(ok, dt * Dv, torch.zeros_like(Dv)), dt, A, rho, zeta,
                         scene, S, counts, tol, min_it, max_it, p_init, A_min, A_ref)
    if "inc" in passes:
        P.solve_incompressibility = inc
    if "div" in passes:
        P.solve_divergence = div


torch.set_num_threads(1)
orig = (P.solve_incompressibility, P.solve_divergence)
for label, omega, passes, extra in [
        ("torchsph's own Jacobi (unchanged)", None, (), {}),
        ("torchsph's own Jacobi (unchanged), settle 1000", None, (), {"settle_steps": 1000}),
        ("projected Jacobi w=0.5, incompressibility pass", 0.5, ("inc",), {}),
        ("projected Jacobi w=0.5, both passes", 0.5, ("inc", "div"), {}),
        ("projected Jacobi w=1.0, incompressibility pass", 1.0, ("inc",), {}),
        ("projected Jacobi w=0.5, both passes, settle 1000", 0.5, ("inc", "div"), {"settle_steps": 1000}),
        ]:
    if len(sys.argv) > 1 and not any(s in label for s in sys.argv[1:]):
        continue
    P.solve_incompressibility, P.solve_divergence = orig
    if omega is not None:
        make(omega, passes)
    t0 = time.perf_counter()
    r = TR.run_torchsph(label=label, **extra)
    nan = {"mean": float("nan"), "max": float("nan")}
    s1, s3 = r["speeds"].get("1") or nan, r["speeds"].get("3") or nan
    print(f"{label:50s} 1 s {s1['mean']:.4f} / {s1['max']:.3f}  3 s {s3['mean']:.4f} / {s3['max']:.3f}  "
          f"dCoM {r['com_change_mm']:+.2f} mm  {r['status']}  {time.perf_counter() - t0:.0f} s", flush=True)
