"""Inverse rheology (issue 25 item 4): recover η0, λ and C_d0 of `ours` from an observed flow.

An "observed" collapse of a polymer-rich column into a water layer (density contrast 1000/1200 kg/m³ for
C_d0's drift and mixing, λ of the order of the horizon for an elastic response) is simulated at hidden
parameters at a FINER particle size than the fit uses, its observables get Gaussian noise, and the fit
compares observables only, never particles:

* x_f(t): the front position, ∫ sigmoid((h(x) − h_thr)/w) dx of the smoothed height profile;
* h(x, t): the height profile (fluid area per unit length in smooth bins);
* a(x, t): the polymer profile (polymer area per unit length in the same bins);
* M(t): the mixing index, the volume-weighted variance of α_2.

The gradient fit is L-BFGS on log-parameters with gradients from :class:`torchsph.diff.Rollout`; the
baseline is Nelder–Mead (scipy) over the same log-parameters, the same loss and start. Cost is counted
in forward-step equivalents: a no-grad forward step is 1; a gradient evaluation counts its forward steps,
the checkpoint recomputation and its backward, each converted by its measured wall time against a
forward step of the same run. The Gauss–Newton Hessian of the loss at the truth (central differences of
the observables, one batch of 1 + 2P scenes) gives the condition number.

    python benchmarks/experiments/inverse_rheology.py --quick --json out.json

writes ``{"params": {name: {"true", "start", "recovered", "rel_err"}}, "solver_steps": {"gradient",
"baseline"}, ...}`` and prints the table of docs/inverse.md.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import time

import numpy as np
import torch

from torchsph.diff import NonDifferentiableError, Rollout

DT = torch.float64
NAMES = ("eta0", "relaxation_time", "C_d0")
TRUTH = {"eta0": 1.0, "relaxation_time": 0.02, "C_d0": 0.5}
START = {"eta0": 0.6, "relaxation_time": 0.03, "C_d0": 0.7}
#: the search box of both fits (C_d0 ≤ 1 by eq. 32; λ above the Euler limit dt ≤ λ)
BOUNDS = {"eta0": (0.1, 10.0), "relaxation_time": (0.005, 0.2), "C_d0": (0.05, 0.95)}


def scene(r: float, dt: float, t_end: float) -> dict:
    """The 2D collapse of a column in an open box: polymer-rich (α_2 = 0.8, heavier) above polymer-poor
    (α_2 = 0.3): the column slumps (η0, λ) while the heavier mixture sinks through the lighter (C_d0's drift)."""
    return {"dim": 2, "method": "ours", "particle_radius": r, "dt": dt, "t_end": t_end, "frame_dt": dt,
            "gravity": [0.0, -9.81], "domain": {"min": [-0.05, -0.05], "max": [0.35, 0.3]},
            "solver": {"stability": {"enabled": False}},
            "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [0.3, 0.2], "open_top": True}],
            "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.02},
                       {"name": "polymer", "density": 1200.0, "viscosity": 0.0}],
            "material": {**TRUTH, "C_f": 1e-4, "beta0": 0.25, "alpha0": 0.55, "eta_max": 2.0},
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.12, 0.06], "alpha": [0.7, 0.3]},
                       {"shape": "box", "min": [0.0, 0.06], "max": [0.12, 0.12], "alpha": [0.2, 0.8]}]}


class Observables:
    """Smooth, particle-free observables of a state (module docstring); ``bins`` centres over the box."""

    def __init__(self, bins: int = 12, width: float = 0.3):
        self.xb = torch.linspace(0.0, width, bins + 2, dtype=DT)[1:-1]
        self.db = float(self.xb[1] - self.xb[0])
        self.fine = torch.linspace(0.0, width, 121, dtype=DT)

    def __call__(self, state, V0: float, scene_count: int = 1):
        f = state.fluid
        x, a2 = f.x[:, 0], f.alpha[:, 1]
        out = []
        for s in range(scene_count):
            m = f.scene == s
            xs, a2s = x[m], a2[m]
            Kb = torch.exp(-0.5 * ((xs.unsqueeze(0) - self.xb.unsqueeze(1)) / (0.6 * self.db)) ** 2)
            Kb = Kb / (math.sqrt(2 * math.pi) * 0.6 * self.db)
            h = V0 * Kb.sum(1)  # fluid area per unit length (m)
            a = V0 * (Kb * a2s).sum(1)  # polymer area per unit length
            Kf = torch.exp(-0.5 * ((xs.unsqueeze(0) - self.fine.unsqueeze(1)) / 0.01) ** 2)
            Kf = Kf / (math.sqrt(2 * math.pi) * 0.01)
            hf = V0 * Kf.sum(1)
            xf = torch.sigmoid((hf - 0.01) / 0.002).sum() * float(self.fine[1] - self.fine[0])
            ys = f.x[m, 1]
            mean = a2s.mean()
            mix = ((a2s - mean) ** 2).mean()  # mixing index: variance of α_2
            y_a = (a2s * ys).sum() / a2s.sum()  # polymer centroid height
            y_c = ys.mean()  # centroid height
            out.append(torch.cat([xf.reshape(1), 10 * h, 10 * a, 10 * mix.reshape(1), y_a.reshape(1), y_c.reshape(1)]))
        return torch.stack(out)


def make_rollout(r, dt, t_end, jacobi, S=1, **kw):
    raw = scene(r, dt, t_end)
    return Rollout({"scenes": [copy.deepcopy(raw) for _ in range(S)]} if S > 1 else raw, jacobi_iterations=jacobi,
                   **kw)


def trajectory_observables(ro: Rollout, values: dict, steps: int, every: int, obs: Observables):
    """(S, T, F) observables every ``every`` steps, as changes from their values at the start (the start's
    sampling at the rollout's own particle size cancels)."""
    V0 = ro.sim.layout.V0
    S = ro.num_scenes
    o0 = obs(ro.start, V0, S).unsqueeze(1)
    return torch.stack(ro.run(values, steps, every=every, observe=lambda st: obs(st, V0, S)), 1) - o0


class Problem:
    """The fit: log-parameters θ (p = p_ref e^θ), loss = mean squared noise-normalised residual."""

    def __init__(self, args, observed, sigma):
        self.args = args
        self.observed, self.sigma = observed, sigma
        self.obs = Observables()
        self.ro = make_rollout(args.r_fit, args.dt, args.t_end, args.jacobi)
        self.forward_steps = 0
        self.grad_fwd_steps = 0
        self.grad_recomputed = 0
        self.t_forward = 0.0
        self.t_grad = 0.0
        self.evals = {"forward": 0, "gradient": 0}

    def values(self, theta):
        return {n: torch.tensor([START[n] * math.exp(float(t))], dtype=DT) for n, t in zip(NAMES, theta)}

    def loss_of(self, pred):
        return (((pred - self.observed) / self.sigma) ** 2).mean()

    def loss(self, theta) -> float:
        """No-grad forward (the baseline's evaluation)."""
        t0 = time.perf_counter()
        with torch.no_grad():
            pred = trajectory_observables(self.ro, self.values(theta), self.args.steps, self.args.every, self.obs)[0]
        self.t_forward += time.perf_counter() - t0
        self.forward_steps += self.args.steps
        self.evals["forward"] += 1
        return float(self.loss_of(pred))

    def bounds(self):
        return [(math.log(BOUNDS[n][0] / START[n]), math.log(BOUNDS[n][1] / START[n])) for n in NAMES]

    def loss_and_grad(self, theta):
        """Loss and its gradient in θ; a point where the gradient is not finite (the rollout's guard)
        counts as a failed trial (a large loss, which the line search backs off from)."""
        t0 = time.perf_counter()
        try:
            return self._loss_and_grad(theta)
        except NonDifferentiableError:
            self.evals["failed"] = self.evals.get("failed", 0) + 1
            return 1e12, np.zeros(len(NAMES))
        finally:
            self.t_grad += time.perf_counter() - t0

    def _loss_and_grad(self, theta):
        th = torch.tensor(np.asarray(theta, dtype=float), dtype=DT, requires_grad=True)
        vals = {n: (START[n] * torch.exp(th[k])).reshape(1) for k, n in enumerate(NAMES)}
        before = (self.ro.steps_run, self.ro.recomputed)
        pred = trajectory_observables(self.ro, vals, self.args.steps, self.args.every, self.obs)[0]
        L = self.loss_of(pred)
        L.backward()
        self.grad_fwd_steps += self.ro.steps_run - before[0]
        self.grad_recomputed += self.ro.recomputed - before[1]
        self.evals["gradient"] += 1
        return float(L.detach()), th.grad.numpy().copy()


def gauss_newton_condition(args, observed_shape, sigma, obs) -> float:
    """cond(JᵀJ) of the noise-normalised observables at the truth in log-parameters (one batch, 1 + 2P scenes)."""
    P, h = len(NAMES), 1e-3
    ro = make_rollout(args.r_fit, args.dt, args.t_end, args.jacobi, S=1 + 2 * P)
    vals = {}
    for k, n in enumerate(NAMES):
        v = torch.full((1 + 2 * P,), TRUTH[n], dtype=DT)
        v[2 * k + 1] *= math.exp(h)
        v[2 * k + 2] *= math.exp(-h)
        vals[n] = v
    with torch.no_grad():
        o = trajectory_observables(ro, vals, args.steps, args.every, obs)
    J = torch.stack([((o[2 * k + 1] - o[2 * k + 2]) / (2 * h) / sigma).flatten() for k in range(P)], 1)
    H = (J.T @ J).numpy()
    ev = np.linalg.eigvalsh(H)
    return float(ev.max() / ev.min()), 1 + 2 * P


def group_scale(o: torch.Tensor) -> torch.Tensor:
    """(T, F) the largest magnitude of each observable's group (x_f; the height bins; the polymer bins;
    the mixing index; the two centroids) over all times: one noise level per group, so that bins where
    the observable is near 0 do not get huge weights."""
    nb = (o.shape[-1] - 4) // 2
    groups = [slice(0, 1), slice(1, 1 + nb), slice(1 + nb, 1 + 2 * nb), slice(1 + 2 * nb, 2 + 2 * nb),
              slice(2 + 2 * nb, 4 + 2 * nb)]
    out = torch.empty_like(o)
    for g in groups:
        out[..., g] = o[..., g].abs().max().clamp_min(1e-12)
    return out


def observe(args):
    """The observed flow: finer particles, the hidden parameters, noisy observables."""
    ro = make_rollout(args.r_obs, args.dt, args.t_end, args.jacobi)
    obs = Observables()
    with torch.no_grad():
        clean = trajectory_observables(ro, {}, args.steps, args.every, obs)[0]
    g = torch.Generator().manual_seed(args.seed)
    sigma = args.noise * group_scale(clean)
    noisy = clean + sigma * torch.randn(clean.shape, generator=g, dtype=DT)
    return noisy, sigma, clean


def fit_gradient(prob: Problem, max_evals: int):
    from scipy.optimize import minimize

    res = minimize(prob.loss_and_grad, np.zeros(len(NAMES)), jac=True, method="L-BFGS-B", bounds=prob.bounds(),
                   options={"maxfun": max_evals, "ftol": 1e-12, "gtol": 1e-6})
    return res.x, res


def fit_baseline(prob: Problem, max_evals: int):
    from scipy.optimize import minimize

    res = minimize(prob.loss, np.zeros(len(NAMES)), method="Nelder-Mead", bounds=prob.bounds(),
                   options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-6})
    return res.x, res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the CI-sized problem (< 10 min on 2 CPU cores)")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=0.01,
                    help="noise, relative to the largest magnitude of each observable group")
    ap.add_argument("--same-resolution", action="store_true",
                    help="observe at the fit's particle size (the inverse crime: a check of the optimiser only)")
    a = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    # (r_fit, r_obs, dt, steps, every, Jacobi iterations, gradient evaluations, Nelder-Mead evaluations)
    sizes = (0.005, 0.00375, 2e-3, 60, 10, 4, 15, 60) if a.quick else (0.0025, 0.001875, 1e-3, 150, 15, 8, 40, 300)
    a.r_fit, a.r_obs, a.dt, a.steps, a.every, a.jacobi, a.max_grad, a.max_nm = sizes
    if a.same_resolution:
        a.r_obs = a.r_fit
    a.t_end = a.steps * a.dt
    t_all = time.perf_counter()
    observed, sigma, clean = observe(a)
    obs = Observables()
    cond, cond_scenes = gauss_newton_condition(a, observed.shape, sigma, obs)
    prob = Problem(a, observed, sigma)
    # a forward step's wall time (the unit of the cost), measured on the fit's rollout
    prob.loss(np.log([TRUTH[n] / START[n] for n in NAMES]))
    t_step = prob.t_forward / prob.forward_steps
    prob.forward_steps, prob.t_forward, prob.evals["forward"] = 0, 0.0, 0

    t0 = time.perf_counter()
    th_g, res_g = fit_gradient(prob, a.max_grad)
    wall_g = time.perf_counter() - t0
    grad_cost = prob.t_grad / t_step  # forward + recomputation + backward, in forward-step equivalents
    grad_counts = {"evaluations": prob.evals["gradient"], "forward_steps": prob.grad_fwd_steps,
                   "recomputed_steps": prob.grad_recomputed,
                   "backward_equivalents": grad_cost - prob.grad_fwd_steps - prob.grad_recomputed}
    t0 = time.perf_counter()
    th_b, res_b = fit_baseline(prob, a.max_nm)
    wall_b = time.perf_counter() - t0
    base_cost = float(prob.forward_steps)

    def table(th):
        return {n: float(START[n] * math.exp(t)) for n, t in zip(NAMES, th)}

    rec_g, rec_b = table(th_g), table(th_b)
    out = {"params": {n: {"true": TRUTH[n], "start": START[n], "recovered": rec_g[n],
                          "rel_err": abs(rec_g[n] - TRUTH[n]) / TRUTH[n]} for n in NAMES},
           "baseline": {n: {"recovered": rec_b[n], "rel_err": abs(rec_b[n] - TRUTH[n]) / TRUTH[n]} for n in NAMES},
           "solver_steps": {"gradient": grad_cost, "baseline": base_cost},
           "gradient_counts": grad_counts, "baseline_evaluations": prob.evals["forward"],
           "loss": {"gradient": float(res_g.fun), "baseline": float(res_b.fun)},
           "wall_s": {"gradient": wall_g, "baseline": wall_b, "total": time.perf_counter() - t_all},
           "hessian_condition_number": cond, "hessian_scenes": cond_scenes,
           "setup": {"quick": a.quick, "r_fit": a.r_fit, "r_obs": a.r_obs, "dt": a.dt, "steps": a.steps,
                     "observed_every": a.every, "inverse_crime": a.r_obs == a.r_fit, "jacobi_iterations": a.jacobi,
                     "noise": a.noise, "seed": a.seed,
                     "forward_step_s": t_step, "fit_particles": int(prob.ro.sim.state.fluid.x.shape[0])}}
    crime = " (same particle size: the inverse crime)" if a.r_obs == a.r_fit else ""
    print(f"inverse rheology ({'quick' if a.quick else 'full'}): fit r = {a.r_fit} m, observed r = {a.r_obs} m{crime}, "
          f"{a.steps} steps of {a.dt:g} s, noise {a.noise:.0%}, cond(H) at the truth = {cond:.3g}")
    print(f"{'param':16s} {'true':>9s} {'start':>9s} {'L-BFGS':>10s} {'err':>7s} {'Nelder-Mead':>12s} {'err':>7s}")
    for n in NAMES:
        print(f"{n:16s} {TRUTH[n]:9.4g} {START[n]:9.4g} {rec_g[n]:10.5g} {out['params'][n]['rel_err']:7.2%} "
              f"{rec_b[n]:12.5g} {out['baseline'][n]['rel_err']:7.2%}")
    print(f"{'cost (fwd steps)':16s} {'':9s} {'':9s} {grad_cost:10.0f} {'':7s} {base_cost:12.0f}")
    print(f"{'wall (s)':16s} {'':9s} {'':9s} {wall_g:10.1f} {'':7s} {wall_b:12.1f}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
