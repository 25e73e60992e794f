"""Inverse rheology (issue 25 item 4): recover η0, λ and C_d0 of `ours` from observed flows.

Two canonical experiments in one batch, with the same hidden material, as a rheometer would run them:

* **shear wave** (η0, λ): a channel, periodic in x, between two plates, without gravity, starts with the
  velocity v_x = U sin(π y/H) (U = 5 cm/s, H = 0.1 m). The viscoelastic mixture answers with a damped
  elastic oscillation: its frequency is set by G = η/λ, its decay by λ;
* **sedimentation** (C_d0): the same channel at rest under gravity; the polymer phase is heavier
  (1200 against 1000 kg/m³) and drifts down through the water at a rate set by 1 − C_d, with
  C_d = C_d0 + (1 − C_d0) B (eq. 32).

Both flows are uniform in x, so the channel is 6 particle spacings wide at every particle size, and the
plates are placed so that the no-slip walls (the first wall rows) are at y = 0 and y = H at every size.
The "observed" flows are simulated at the hidden parameters at a FINER particle size than the fit uses
(with 20 Jacobi iterations per pressure pass against the fit's 4), their observables get Gaussian noise,
and the fit compares observables only, never particles:

* A1(t), A3(t): the first and third sine modes of the shear wave's velocity profile (least-squares
  projections of v_x on sin(kπy/H));
* y_a(t): the polymer centroid of the sedimentation, relative to the mixture centroid;
* c1(t): the first cosine mode of its α_2 profile.

Noise: 1 % of each group's largest magnitude (the two velocity modes are one group).

The gradient fit is L-BFGS-B on log-parameters with gradients from :class:`torchsph.diff.Rollout`; the
baseline is Nelder–Mead (scipy) over the same log-parameters, loss, start and bounds. Both optimise
u = θ / STEP (θ the log-parameters, STEP = 0.25): L-BFGS's first step has unit length in u, and the
simplex's edges are unit vectors in u, so both start with the same step scale, a factor e^0.25 ≈ 1.28
in each parameter (scipy's default simplex puts 0.00025 on a zero start, too small to move). Both stop
at a loss change of 1e-3 (L-BFGS: relative between iterations; Nelder–Mead: the simplex's losses within
1e-3 of its best, at a loss of about 1, the noise level; neither has a test on the parameters) or at
their evaluation budget. The fit's rollout runs without per-step checkpointing (100 steps of 276 particles fit
in memory; docs/inverse.md §3 is the long-horizon case). Cost is counted in forward-step equivalents: a
no-grad forward step of the fit's batch is 1 (Nelder–Mead's cost is its count of steps); a gradient
evaluation (the forward with its graph recorded, then the backward) costs the median ratio of gradient to
forward wall time over 5 interleaved pairs of evaluations at the start, after both fits (so that a change
of the machine's load between the two fits does not enter the ratio), times its steps. The fits' own wall
times, and their ratio, are reported beside it. Besides each fit's end point, the cost at which every parameter first lay within 5 % of the
truth is reported (the truth is used for that report only, never by the fits). The Gauss–Newton Hessian
JᵀJ of the noise-normalised observables at the truth (central differences, one batch) gives the
condition number.

    python benchmarks/experiments/inverse_rheology.py --quick --json out.json

writes ``{"params": {name: {"true", "start", "recovered", "rel_err"}}, "solver_steps": {"gradient",
"baseline"}, ...}`` and prints the table of docs/inverse.md.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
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
TRUTH = {"eta0": 15.0, "relaxation_time": 0.05, "C_d0": 0.5}
START = {"eta0": 9.0, "relaxation_time": 0.075, "C_d0": 0.7}
#: the search box of both fits (C_d0 ≤ 1 by eq. 32; λ above the Euler limit dt ≤ λ)
BOUNDS = {"eta0": (1.0, 150.0), "relaxation_time": (0.005, 0.5), "C_d0": (0.05, 0.95)}
H = 0.1  # channel height (m)
U = 0.05  # shear-wave amplitude (m/s)
COLUMNS = 6  # channel width in particle spacings (the flows are uniform in x)
WITHIN = 0.05  # the target: every parameter within 5 % of the truth
#: the optimisers' variable is u = θ / STEP (θ the log-parameters): unit steps in u are factors e^STEP
STEP = 0.25
TOL = 1e-3  # stop when the loss changes by less than this (L-BFGS: relative; Nelder-Mead: absolute, loss ≈ 1)


def scene(n: int, dt: float, t_end: float, gravity: float) -> dict:
    """The channel with n spacings across H: fluid rows at y = (k + ½) s − s/2 for k < n − 1 (the fluid box
    [0, H − s]), plates whose first rows are at y = −s/2 and H − s/2, so the no-slip walls sit s/2 outside
    the fluid at every size (the fluid's y + s/2 runs over (0, H))."""
    s = H / n
    W = COLUMNS * s
    return {"dim": 2, "method": "ours", "particle_radius": s / 2, "dt": dt, "t_end": t_end, "frame_dt": dt,
            "gravity": [0.0, -gravity], "periodic": [True, False],
            "domain": {"min": [0.0, -3 * s], "max": [W, H + 2 * s]},
            "solver": {"stability": {"enabled": False}},
            "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                       {"name": "polymer", "density": 1200.0, "viscosity": 0.0}],
            "material": {**TRUTH, "C_f": 1e-4, "beta0": 0.25, "alpha0": 0.55, "eta_max": 30.0},
            "boundaries": [{"shape": "plate", "center": [W / 2, -s], "size": [W, 2 * s], "angle_deg": 0.0},
                           {"shape": "plate", "center": [W / 2, H], "size": [W, 2 * s], "angle_deg": 0.0}],
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H - s], "alpha": [0.2, 0.8]}]}


class Observables:
    """Smooth, particle-free observables of a batch of (shear wave, sedimentation) pairs (module docstring)."""

    def __init__(self, n: int):
        self.s = H / n

    def __call__(self, state, pairs: int):
        f = state.fluid
        out = []
        for k in range(pairs):
            a_, b_ = f.scene == 2 * k, f.scene == 2 * k + 1
            y = f.x[a_, 1] + self.s / 2
            vx = (f.alpha[a_].unsqueeze(-1) * f.v_phase[a_]).sum(1)[:, 0]
            z = math.pi * y / H
            A1 = (vx * torch.sin(z)).sum() / (torch.sin(z) ** 2).sum()
            A3 = (vx * torch.sin(3 * z)).sum() / (torch.sin(3 * z) ** 2).sum()
            yb = f.x[b_, 1] + self.s / 2
            a2 = f.alpha[b_, 1]
            ya = (a2 * yb).sum() / a2.sum() - yb.mean()
            c1 = ((a2 - a2.mean()) * torch.cos(math.pi * yb / H)).mean()
            out.append(torch.stack([A1, A3, 100 * ya, 10 * c1]))
        return torch.stack(out)


#: the noise groups of the observables (columns of Observables): both velocity modes share one level
GROUPS = (slice(0, 2), slice(2, 3), slice(3, 4))


def make_rollout(n, dt, t_end, jacobi, S=1, **kw) -> Rollout:
    """S (shear wave, sedimentation) pairs at n spacings across the channel; the shear waves start moving."""
    wave, sed = scene(n, dt, t_end, 0.0), scene(n, dt, t_end, 9.81)
    ro = Rollout({"scenes": [copy.deepcopy(x) for _ in range(S) for x in (wave, sed)]}, jacobi_iterations=jacobi,
                 **kw)
    f = ro.start.fluid
    vx = U * torch.sin(math.pi * (f.x[:, 1] + H / n / 2) / H) * (f.scene % 2 == 0)
    v = torch.zeros_like(f.v_phase)
    v[:, :, 0] = vx.unsqueeze(1)
    ro.start = dataclasses.replace(ro.start, fluid=f.replace(v_phase=v))
    return ro


def trajectory_observables(ro: Rollout, values: dict, steps: int, every: int, obs: Observables):
    """(S, T, F) observables of the S pairs every ``every`` steps, as changes from their values at the start;
    ``values`` holds one value per pair, given to both of its scenes."""
    S = ro.num_scenes // 2
    vals = {k: v.repeat_interleave(2) for k, v in values.items()}
    o0 = obs(ro.start, S).unsqueeze(1)
    return torch.stack(ro.run(vals, steps, every=every, observe=lambda st: obs(st, S)), 1) - o0


class Problem:
    """The fit: log-parameters θ = STEP u (p = p_start e^θ; the optimisers see u), loss = mean squared
    noise-normalised residual.

    Every evaluation is logged in ``history`` with its loss and the method's cumulative wall time; the costs
    are set by :meth:`costs` once both fits have run."""

    def __init__(self, args, observed, sigma):
        self.args = args
        self.observed, self.sigma = observed, sigma
        self.obs = Observables(args.n_fit)
        self.ro = make_rollout(args.n_fit, args.dt, args.t_end, args.jacobi, checkpoint=False)
        self.t_step = None  # wall time of one no-grad forward step, set by costs()
        self.grad_ratio = None  # a gradient evaluation's cost in no-grad forward evaluations, set by costs()
        self.forward_steps = 0
        self.grad_fwd_steps = 0
        self.grad_recomputed = 0
        self.t_forward = 0.0
        self.t_grad = 0.0
        self.evals = {"forward": 0, "gradient": 0}
        self.history = {"gradient": [], "baseline": []}

    def values(self, u):
        """The parameters at u, as (1,) tensors (differentiable when u is a tensor that requires grad)."""
        u = torch.as_tensor(u, dtype=DT)
        return {n: (START[n] * torch.exp(STEP * u[k])).reshape(1) for k, n in enumerate(NAMES)}

    def loss_of(self, pred):
        return (((pred - self.observed) / self.sigma) ** 2).mean()

    def costs(self, pairs: int = 5) -> float:
        """The cost of a gradient evaluation in forward steps: the median ratio of its wall time to a no-grad
        forward's over ``pairs`` interleaved pairs at the start (not logged as fit evaluations); then every
        logged evaluation's cumulative cost (Nelder–Mead: its count of steps). Returns the gradient fit's total
        cost."""
        u0, ratios, fwd = np.zeros(len(NAMES)), [], []
        for _ in range(pairs):
            t0 = time.perf_counter()
            with torch.no_grad():
                trajectory_observables(self.ro, self.values(u0), self.args.steps, self.args.every, self.obs)
            t1 = time.perf_counter()
            self._loss_and_grad(u0)
            t2 = time.perf_counter()
            ratios.append((t2 - t1) / (t1 - t0))
            fwd.append(t1 - t0)
        self.grad_ratio = float(np.median(ratios))
        self.t_step = float(np.median(fwd)) / self.args.steps
        for k, h in enumerate(self.history["gradient"]):
            h["cost"] = (k + 1) * self.grad_ratio * self.args.steps
        for k, h in enumerate(self.history["baseline"]):
            h["cost"] = float((k + 1) * self.args.steps)
        return self.evals["gradient"] * self.grad_ratio * self.args.steps

    def _log(self, kind, u, loss, wall, wall_eval):
        self.history[kind].append({"theta": [STEP * float(t) for t in u], "loss": float(loss), "wall": wall,
                                   "wall_eval": wall_eval})

    def loss(self, theta) -> float:
        """No-grad forward (the baseline's evaluation)."""
        t0 = time.perf_counter()
        with torch.no_grad():
            pred = trajectory_observables(self.ro, self.values(theta), self.args.steps, self.args.every, self.obs)[0]
        dt = time.perf_counter() - t0
        self.t_forward += dt
        self.forward_steps += self.args.steps
        self.evals["forward"] += 1
        L = float(self.loss_of(pred))
        self._log("baseline", theta, L, self.t_forward, dt)
        return L

    def bounds(self):
        return [(math.log(BOUNDS[n][0] / START[n]) / STEP, math.log(BOUNDS[n][1] / START[n]) / STEP) for n in NAMES]

    def loss_and_grad(self, theta):
        """Loss and its gradient in θ; a point where the gradient is not finite (the rollout's guard)
        counts as a failed trial (a large loss, which the line search backs off from)."""
        t0 = time.perf_counter()
        before = (self.ro.steps_run, self.ro.recomputed)
        try:
            L, g = self._loss_and_grad(theta)
            self.evals["gradient"] += 1
            self.grad_fwd_steps += self.ro.steps_run - before[0]
            self.grad_recomputed += self.ro.recomputed - before[1]
        except NonDifferentiableError:
            self.evals["failed"] = self.evals.get("failed", 0) + 1
            L, g = 1e12, np.zeros(len(NAMES))
        dt = time.perf_counter() - t0
        self.t_grad += dt
        self._log("gradient", theta, L, self.t_grad, dt)
        return L, g

    def _loss_and_grad(self, theta):
        """Loss and gradient at θ, nothing counted (:meth:`loss_and_grad` counts; :meth:`costs` times it)."""
        th = torch.tensor(np.asarray(theta, dtype=float), dtype=DT, requires_grad=True)
        L = self.loss_of(trajectory_observables(self.ro, self.values(th), self.args.steps, self.args.every,
                                                self.obs)[0])
        L.backward()
        return float(L.detach()), th.grad.numpy().copy()


def rel_errors(theta) -> dict:
    return {n: abs(START[n] * math.exp(t) - TRUTH[n]) / TRUTH[n] for n, t in zip(NAMES, theta)}


def cost_to_target(history: list, within: float = WITHIN):
    """The cost of the first evaluation at which every parameter lay within ``within`` of the truth (a report
    of the fit's path; the fits never see the truth), or None."""
    for h in history:
        if max(rel_errors(h["theta"]).values()) <= within:
            return h["cost"]
    return None


def gauss_newton_condition(args, sigma) -> tuple[float, int]:
    """cond(JᵀJ) of the noise-normalised observables at the truth in log-parameters (one batch, 1 + 2P pairs)."""
    P, h = len(NAMES), 1e-3
    ro = make_rollout(args.n_fit, args.dt, args.t_end, args.jacobi, S=1 + 2 * P)
    vals = {}
    for k, n in enumerate(NAMES):
        v = torch.full((1 + 2 * P,), TRUTH[n], dtype=DT)
        v[2 * k + 1] *= math.exp(h)
        v[2 * k + 2] *= math.exp(-h)
        vals[n] = v
    with torch.no_grad():
        o = trajectory_observables(ro, vals, args.steps, args.every, Observables(args.n_fit))
    J = torch.stack([((o[2 * k + 1] - o[2 * k + 2]) / (2 * h) / sigma).flatten() for k in range(P)], 1)
    ev = np.linalg.eigvalsh((J.T @ J).numpy())
    return float(ev.max() / ev.min()), 1 + 2 * P


def group_scale(o: torch.Tensor) -> torch.Tensor:
    """(T, F) the largest magnitude of each observable group (:data:`GROUPS`) over all times: one noise level
    per group, so that a small mode (A3 beside A1) does not get a huge weight."""
    out = torch.empty_like(o)
    for g in GROUPS:
        out[..., g] = o[..., g].abs().max().clamp_min(1e-12)
    return out


def observe(args):
    """The observed flows: finer particles, the hidden parameters, 20 Jacobi iterations, noisy observables."""
    ro = make_rollout(args.n_obs, args.dt, args.t_end, args.jacobi_obs)
    with torch.no_grad():
        clean = trajectory_observables(ro, {}, args.steps, args.every, Observables(args.n_obs))[0]
    g = torch.Generator().manual_seed(args.seed)
    sigma = args.noise * group_scale(clean)
    noisy = clean + sigma * torch.randn(clean.shape, generator=g, dtype=DT)
    return noisy, sigma, clean


def fit_gradient(prob: Problem, max_evals: int):
    from scipy.optimize import minimize

    res = minimize(prob.loss_and_grad, np.zeros(len(NAMES)), jac=True, method="L-BFGS-B", bounds=prob.bounds(),
                   options={"maxfun": max_evals, "ftol": TOL, "gtol": 1e-5})
    return STEP * res.x, res


def fit_baseline(prob: Problem, max_evals: int):
    from scipy.optimize import minimize

    P = len(NAMES)
    simplex = np.vstack([np.zeros(P), np.eye(P)])
    res = minimize(prob.loss, np.zeros(P), method="Nelder-Mead", bounds=prob.bounds(),
                   options={"maxfev": max_evals, "xatol": math.inf, "fatol": TOL, "initial_simplex": simplex})
    return STEP * res.x, res


#: (n_fit, n_obs, dt, steps, every, Jacobi iterations of the fit, gradient evaluations, Nelder-Mead evaluations)
SIZES = {"quick": (24, 36, 1e-3, 100, 2, 4, 30, 150), "full": (36, 54, 1e-3, 150, 2, 6, 40, 300)}


def _cost(c) -> str:
    return "never" if c is None else f"{c:.0f}"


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
    a.n_fit, a.n_obs, a.dt, a.steps, a.every, a.jacobi, a.max_grad, a.max_nm = SIZES["quick" if a.quick else "full"]
    a.jacobi_obs = 20
    if a.same_resolution:
        a.n_obs, a.jacobi_obs = a.n_fit, a.jacobi
    a.t_end = a.steps * a.dt
    t_all = time.perf_counter()
    observed, sigma, clean = observe(a)
    cond, cond_scenes = gauss_newton_condition(a, sigma)
    prob = Problem(a, observed, sigma)
    t0 = time.perf_counter()
    th_g, res_g = fit_gradient(prob, a.max_grad)
    wall_g = time.perf_counter() - t0
    t0 = time.perf_counter()
    th_b, res_b = fit_baseline(prob, a.max_nm)
    wall_b = time.perf_counter() - t0
    grad_cost = prob.costs()  # forward with its graph + backward, in forward-step equivalents
    grad_counts = {"evaluations": prob.evals["gradient"], "forward_steps": prob.grad_fwd_steps,
                   "recomputed_steps": prob.grad_recomputed,
                   "backward_equivalents": grad_cost - prob.grad_fwd_steps - prob.grad_recomputed}
    base_cost = float(prob.forward_steps)
    return report(a, prob, th_g, res_g, th_b, res_b, grad_cost, base_cost, grad_counts, cond, cond_scenes,
                  {"gradient": wall_g, "baseline": wall_b, "total": time.perf_counter() - t_all})


def report(a, prob, th_g, res_g, th_b, res_b, grad_cost, base_cost, grad_counts, cond, cond_scenes, wall):
    """The JSON figures and the printed table."""
    def table(th):
        return {n: float(START[n] * math.exp(t)) for n, t in zip(NAMES, th)}

    rec_g, rec_b = table(th_g), table(th_b)
    err_g, err_b = rel_errors(th_g), rel_errors(th_b)
    to_g, to_b = cost_to_target(prob.history["gradient"]), cost_to_target(prob.history["baseline"])
    out = {"params": {n: {"true": TRUTH[n], "start": START[n], "recovered": rec_g[n], "rel_err": err_g[n]}
                      for n in NAMES},
           "baseline": {n: {"recovered": rec_b[n], "rel_err": err_b[n]} for n in NAMES},
           "solver_steps": {"gradient": grad_cost, "baseline": base_cost},
           "solver_steps_to_within_5pct": {"gradient": to_g, "baseline": to_b},
           "gradient_counts": grad_counts, "baseline_evaluations": prob.evals["forward"],
           "loss": {"gradient": float(res_g.fun), "baseline": float(res_b.fun)},
           "wall_s": wall, "wall_ratio_gradient_to_baseline": wall["gradient"] / wall["baseline"],
           "evaluation_wall_s": {"gradient": prob.t_grad, "baseline": prob.t_forward},
           "hessian_condition_number": cond, "hessian_scenes": cond_scenes,
           "history": prob.history,
           "setup": {"quick": a.quick, "n_fit": a.n_fit, "n_obs": a.n_obs, "spacing_fit": H / a.n_fit,
                     "spacing_obs": H / a.n_obs, "dt": a.dt, "steps": a.steps, "observed_every": a.every,
                     "inverse_crime": a.n_obs == a.n_fit, "jacobi_iterations": a.jacobi,
                     "jacobi_iterations_observed": a.jacobi_obs, "noise": a.noise, "seed": a.seed,
                     "step": STEP, "tol": TOL, "forward_step_s": prob.t_step,
                     "gradient_to_forward_ratio": prob.grad_ratio,
                     "fit_particles": int(prob.ro.sim.state.fluid.x.shape[0])}}
    crime = " (same particle size: the inverse crime)" if a.n_obs == a.n_fit else ""
    print(f"inverse rheology ({'quick' if a.quick else 'full'}): fit s = H/{a.n_fit}, observed s = H/{a.n_obs}{crime}, "
          f"{a.steps} steps of {a.dt:g} s, noise {a.noise:.0%}, cond(JᵀJ) at the truth = {cond:.3g}")
    print(f"{'param':16s} {'true':>9s} {'start':>9s} {'L-BFGS':>10s} {'err':>7s} {'Nelder-Mead':>12s} {'err':>7s}")
    for n in NAMES:
        print(f"{n:16s} {TRUTH[n]:9.4g} {START[n]:9.4g} {rec_g[n]:10.5g} {err_g[n]:7.2%} {rec_b[n]:12.5g} {err_b[n]:7.2%}")
    print(f"{'loss':16s} {'':9s} {'':9s} {res_g.fun:10.4g} {'':7s} {res_b.fun:12.4g}")
    print(f"{'cost (fwd steps)':16s} {'':9s} {'':9s} {grad_cost:10.0f} {'':7s} {base_cost:12.0f}")
    print(f"{'cost to all ≤5%':16s} {'':9s} {'':9s} {_cost(to_g):>10s} {'':7s} {_cost(to_b):>12s}")
    print(f"{'wall (s)':16s} {'':9s} {'':9s} {wall['gradient']:10.1f} {'':7s} {wall['baseline']:12.1f}   "
          f"(ratio {wall['gradient'] / wall['baseline']:.2f})")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
