"""Memory of a differentiable rollout against its horizon, with and without per-step checkpointing
(issue 25 item 3; docs/inverse.md).

A 2D collapse of `ours` with 2,000 fluid particles (float64, 5 Jacobi iterations per pass) runs T steps
with gradients and backpropagates a loss on the final positions and α. Each (T, checkpoint) point runs in
its own process; the figure is the peak resident memory of that process above its resident memory just
before the rollout (the scene, the pairs and torch itself excluded), and the seconds of forward + backward.
The children run with ``MALLOC_MMAP_THRESHOLD_=65536`` (blocks above 64 kB are mapped and returned to the
OS when freed), so that the peak measures what autograd holds rather than glibc's heap fragmentation.

    python benchmarks/speed/diff_memory.py --json mem.json [--horizons 25 50 100 200] [--no-plain-above 100]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def scene() -> dict:
    return {"dim": 2, "method": "ours", "particle_radius": 0.005, "dt": 5e-4, "t_end": 1.0, "frame_dt": 0.01,
            "gravity": [0.0, -9.81], "domain": {"min": [-0.05, -0.05], "max": [1.05, 0.7]},
            "solver": {"stability": {"enabled": False}},
            "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [1.0, 0.6], "open_top": True}],
            "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.02},
                       {"name": "polymer", "density": 1200.0, "viscosity": 0.0}],
            "material": {"C_d0": 0.6, "C_f": 1e-4, "beta0": 0.25, "alpha0": 0.55, "eta0": 1.0, "eta_max": 2.0,
                         "relaxation_time": 0.02},
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.25], "alpha": [0.7, 0.3]},
                       {"shape": "box", "min": [0.0, 0.25], "max": [0.4, 0.5], "alpha": [0.2, 0.8]}]}


def child(steps: int, ckpt: bool) -> dict:
    import torch

    from torchsph.diff import Rollout

    torch.set_num_threads(1)
    ro = Rollout(scene(), jacobi_iterations=5, checkpoint=ckpt)
    p = ro.parameters("eta0", "relaxation_time", "C_d0")
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    f = ro.run(p, steps, every=steps)[-1].fluid
    loss = (f.x ** 2).sum() + (f.alpha[:, 1] * f.x[:, 1]).sum()
    loss.backward()
    sec = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"steps": steps, "checkpoint": ckpt, "particles": int(f.x.shape[0]), "peak_mib": (peak - base) / 1024,
            "seconds": sec, "finite": bool(all(torch.isfinite(v.grad).all() for v in p.values()))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--no-plain-above", type=int, default=50,
                    help="skip the runs without checkpointing above this horizon (their memory is linear)")
    ap.add_argument("--json")
    ap.add_argument("--glibc-default", action="store_true",
                    help="keep glibc's malloc thresholds (the peak then includes heap fragmentation: about 10 MiB "
                         "per step here instead of 2)")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child(int(a.child[0]), a.child[1] == "1")))
        return 0
    rows = []
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if not a.glibc_default:  # freed blocks go back to the OS: the peak is what autograd holds, not fragmentation
        env.setdefault("MALLOC_MMAP_THRESHOLD_", "65536")
    for T in a.horizons:
        for ckpt in (True, False):
            if not ckpt and T > a.no_plain_above:
                continue
            out = subprocess.run([sys.executable, __file__, "--child", str(T), "1" if ckpt else "0"], env=env,
                                 capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            r = rows[-1]
            print(f"T={T:4d} checkpoint={'on ' if ckpt else 'off'} particles={r['particles']} "
                  f"peak +{r['peak_mib']:8.1f} MiB  {r['seconds']:7.1f} s  finite={r['finite']}", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
