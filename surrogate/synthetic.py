"""Test utility: a tiny dataset in the architecture.md §5 layout from cheap analytic motion.

This is **not** physics and not training data for real use. It exists so that the learning
machinery (data loading, training, rollout, evaluation, CLI) can be tested without the solver:
fluid particles fall under gravity with a per-scene linear drag, bounce off the walls of a unit
box (restitution 0.6) and repel each other weakly; the polymer fraction α₁ diffuses between
neighbouring fluid particles (a pairwise exchange within 2 spacings at a per-scene rate 1/τ, so
every phase volume is conserved, as in the solver). Wall particles (type 1) ring the box.

The files follow exactly what ``datagen generate`` writes: ``train.h5``, ``valid.h5``,
``test.h5`` with groups ``"00000"``… holding ``position (T,N,D)``, ``velocity (T,N,D)``,
``alpha (T,N,K)``, ``particle_type (N,)`` and scene attributes, plus ``metadata.json``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import numpy as np
import yaml

from torchsph.schema import dataset_parameter_names

__all__ = ["make_synthetic_dataset", "PARAM_NAMES"]

PARAM_NAMES = dataset_parameter_names(2)


def _lattice(lo, hi, s, dim):
    axes = [np.arange(lo[d] + s / 2, hi[d] - s / 4, s) for d in range(dim)]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=-1)


def _walls(box_lo, box_hi, s, dim, layers=2):
    """Boundary particles in `layers` shells just outside the box."""
    lo = np.asarray(box_lo) - layers * s
    hi = np.asarray(box_hi) + layers * s
    pts = _lattice(lo, hi, s, dim)
    inside = np.all((pts > box_lo) & (pts < box_hi), axis=-1)
    return pts[~inside]


def _simulate(rng, dim, r, n_frames, write_every, dt, drag, tau, mix, fluid_hi):
    s = 2 * r
    box_lo, box_hi = np.zeros(dim), np.ones(dim)
    x = _lattice(np.full(dim, 0.1), np.asarray(fluid_hi), s, dim)
    x = x + rng.normal(scale=0.05 * s, size=x.shape)
    v = rng.normal(scale=0.2, size=x.shape)
    walls = _walls(box_lo, box_hi, s, dim)
    g = np.zeros(dim)
    g[-1] = -9.81
    a1 = np.clip(mix + 0.25 * np.sin(2 * math.pi * x[:, 0] / 0.3), 0.0, 1.0)
    xs, vs, al = [], [], []
    t = 0.0
    for f in range(n_frames):
        xs.append(np.concatenate([x, walls]))
        vs.append(np.concatenate([v, np.zeros_like(walls)]))
        alpha_f = np.stack([1 - a1, a1], axis=-1)
        alpha_w = np.tile([1.0, 0.0], (len(walls), 1))
        al.append(np.concatenate([alpha_f, alpha_w]))
        for _ in range(write_every):
            # weak pairwise repulsion within 2s (all pairs: N is tiny)
            d = x[:, None, :] - x[None, :, :]
            dist = np.linalg.norm(d, axis=-1) + np.eye(len(x))
            w = np.clip(1.0 - dist / (2 * s), 0.0, None) ** 2
            rep = 20.0 * (w[..., None] * d / dist[..., None]).sum(1)
            # conservative pairwise exchange of α₁ (antisymmetric: Σ_i α₁ is kept)
            a1 = a1 + dt / tau * (w * (a1[None, :] - a1[:, None])).sum(1)
            v = v + dt * (g + rep - drag * v)
            x = x + dt * v
            lo, hi = box_lo + r, box_hi - r
            below, above = x < lo, x > hi
            x = np.where(below, 2 * lo - x, np.where(above, 2 * hi - x, x))
            v = np.where(below | above, -0.6 * v, v)
            t += dt
    return (np.asarray(xs, np.float32), np.asarray(vs, np.float32),
            np.asarray(al, np.float32), len(walls))


def make_synthetic_dataset(root, *, dim: int = 2, n_train: int = 2, n_valid: int = 1,
                           n_test: int = 2, n_frames: int = 40, particle_radius: float = 0.025,
                           fluid_hi=None, dt: float = 0.002, write_every: int = 5,
                           seed: int = 0, test_held_out: int = 1) -> Path:
    """Write a tiny synthetic dataset to ``root`` and return the path.

    Args:
        root: output directory (created).
        dim: 2 or 3.
        n_train, n_valid, n_test: trajectories per split (a split may be 0: then its file holds
            no groups — used to test the "empty split" error).
        n_frames: stored frames per trajectory.
        particle_radius: r; spacing 2r.
        fluid_hi: upper corner of the initial fluid block (lower corner is 0.1 on every axis).
        dt, write_every: solver step and steps per stored frame (frame interval dt*write_every).
        seed: RNG seed.
        test_held_out: how many of the test trajectories are "held-out mixtures" (attr
            ``held_out = 1``, mixture outside the training range).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    fluid_hi = fluid_hi or [0.4] * dim
    r = particle_radius
    frame_dt = dt * write_every
    splits = {"train": n_train, "valid": n_valid, "test": n_test}
    train_trajs = []
    train_params = []
    n_max = 0
    for split, count in splits.items():
        with h5py.File(root / f"{split}.h5", "w") as f:
            for k in range(count):
                held = split == "test" and k >= count - test_held_out
                mix = float(rng.uniform(0.75, 0.9) if held else rng.uniform(0.2, 0.6))
                drag = float(rng.uniform(0.5, 2.0))
                tau = float(rng.uniform(0.1, 0.4))
                x, v, a, nw = _simulate(rng, dim, r, n_frames, write_every, dt, drag, tau,
                                        mix, fluid_hi)
                n = x.shape[1]
                n_max = max(n_max, n)
                ptype = np.zeros(n, np.int64)
                ptype[n - nw:] = 1
                grp = f.create_group(f"{k:05d}")
                grp.create_dataset("position", data=x, chunks=(1, n, dim))
                grp.create_dataset("velocity", data=v, chunks=(1, n, dim))
                grp.create_dataset("alpha", data=a, chunks=(1, n, 2))
                grp.create_dataset("particle_type", data=ptype)
                params = dict(C_d0=0.6, C_f=0.015, beta0=0.25, alpha0=mix, eta0=drag,
                              eta_max=10.0, relaxation_time=tau, rho_0=1000.0, rho_1=1000.0,
                              particle_radius=r)
                for name, val in params.items():
                    grp.attrs[name] = float(val)
                cfg = {"dim": dim, "method": "ours", "particle_radius": r, "dt": dt,
                       "t_end": frame_dt * (n_frames - 1), "frame_dt": frame_dt,
                       "seed": seed, "material": {"eta0": drag, "relaxation_time": tau},
                       "synthetic": True}
                grp.attrs["config"] = yaml.safe_dump(cfg)
                grp.attrs["held_out"] = int(held)
                grp.attrs["solver_s_per_frame"] = 0.05
                grp.attrs["status"] = "ok"
                if split == "train":
                    train_trajs.append((x, a, ptype))
                    train_params.append([params[p] for p in PARAM_NAMES])
    meta = _metadata(train_trajs, train_params, dim, dt, write_every, r, n_frames,
                     splits, n_max)
    (root / "metadata.json").write_text(json.dumps(meta, indent=2))
    return root


def _metadata(trajs, params, dim, dt, write_every, r, n_frames, splits, n_max):
    vels, accs, alphas = [], [], []
    for x, a, ptype in trajs:
        fl = ptype == 0
        vel = x[1:, fl] - x[:-1, fl]
        vels.append(vel.reshape(-1, dim))
        accs.append((vel[1:] - vel[:-1]).reshape(-1, dim))
        alphas.append(a[:, fl].reshape(-1, a.shape[-1]))
    if vels:
        vel, acc, al = np.concatenate(vels), np.concatenate(accs), np.concatenate(alphas)
        p = np.asarray(params)
        stats = dict(vel_mean=vel.mean(0), vel_std=vel.std(0), acc_mean=acc.mean(0),
                     acc_std=acc.std(0), alpha_mean=al.mean(0), alpha_std=al.std(0),
                     param_mean=p.mean(0), param_std=p.std(0))
    else:
        stats = dict(vel_mean=np.zeros(dim), vel_std=np.ones(dim), acc_mean=np.zeros(dim),
                     acc_std=np.ones(dim), alpha_mean=np.zeros(2), alpha_std=np.ones(2),
                     param_mean=np.zeros(len(PARAM_NAMES)), param_std=np.ones(len(PARAM_NAMES)))
    meta = {
        "dim": dim, "dt": dt, "write_every": write_every,
        "bounds": [[0.0, 1.0]] * dim,
        "periodic_boundary_conditions": [False] * dim,
        "default_connectivity_radius": 4 * r, "particle_radius": r, "dx": 2 * r,
        "sequence_length_train": n_frames, "num_trajs_train": splits["train"],
        "sequence_length_test": n_frames, "num_trajs_test": splits["test"],
        "num_particles_max": n_max,
        "num_phases": 2, "phase_names": ["water", "polymer"], "param_names": PARAM_NAMES,
    }
    meta.update({k: [float(x) for x in v] for k, v in stats.items()})
    return meta
