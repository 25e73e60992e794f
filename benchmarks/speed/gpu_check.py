"""One short check of a GPU machine (issue 12): neighbours, solver steps and a surrogate step, one JSON.

1. environment: torch, CUDA, device name and memory;
2. pairs: our ``cell`` grid against torch-cluster's ``radius_graph`` on jittered 3D lattices of 100k
   and 1M particles (ms per query, edges, identical tensors);
3. solver: a 3D dam break (``benchmarks/speed/throughput.py``'s scene) with ``dfsph_ev`` and ``ours`` at
   about 50k, 300k and 1M fluid particles, compiled (and, at the smallest size, the eager reference and the
   fused C++ pair passes of ``torchsph._ext``, which run on the CPU; on CUDA that row says it was skipped):
   ms/step, M particle-steps/s, peak allocated memory per particle, kernel launches per step;
4. surrogate: one training step (forward, loss, backward, optimiser) of the GNS model on a 50k-particle
   graph.

``--dry`` runs the same code at tiny sizes on the CPU (what ``benchmarks/speed/gpu.sh`` does on a machine
without CUDA), so the script is known to run before device time is spent on it. Every section catches
its own failure and records it, so one failure does not cost the other figures.

    python benchmarks/speed/gpu_check.py [--device cuda] [--dry] [--json out.json] [--budget 280]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from pathlib import Path

import torch

from benchmarks.speed.neighbors import fluid_block
from benchmarks.speed.throughput import dam_break

FULL = {"pairs": [100_000, 1_000_000], "steps": [50_000, 300_000, 1_000_000], "surrogate": 50_000}
DRY = {"pairs": [2_000], "steps": [500], "surrogate": 500}


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize()


def _timed(fn, dev, repeats=3):
    fn()
    _sync(dev)
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        _sync(dev)
        best = min(best, time.perf_counter() - t)
    return best, out


def check_pairs(dev, sizes):
    from torchsph.neighbors import _torch_cluster_available, radius_pairs

    rows = []
    for n in sizes:
        s = 0.01
        x = fluid_block(n, 3, s, dev)
        row = {"particles": int(x.shape[0])}
        t, (i, j) = _timed(lambda: radius_pairs(x, 2 * s, backend="cell"), dev)
        row.update(cell_ms=1e3 * t, edges=int(i.numel()))
        if _torch_cluster_available():
            t2, (i2, j2) = _timed(lambda: radius_pairs(x, 2 * s, backend="torch_cluster"), dev)
            row.update(torch_cluster_ms=1e3 * t2, identical=bool(torch.equal(i, i2) and torch.equal(j, j2)))
        else:
            row["torch_cluster_ms"] = None
        rows.append(row)
        print("pairs", row, flush=True)
    return rows


def _side(n_fluid):
    return max(4, round(n_fluid ** (1 / 3)))


def check_steps(dev, sizes, steps, budget_end):
    from torch.profiler import ProfilerActivity, profile

    from torchsph.api import Simulator, load_config

    rows = []
    for method in ("dfsph_ev", "ours"):
        for k, n in enumerate(sizes):
            paths = ("compiled", "eager", "fused") if k == 0 else ("compiled",)
            for path in paths:
                if time.perf_counter() > budget_end:
                    rows.append({"method": method, "target": n, "path": path, "skipped": "time budget"})
                    continue
                if path == "fused" and dev.type != "cpu":
                    rows.append({"method": method, "target": n, "path": path,
                                 "skipped": "the fused pair passes run on the CPU (CUDA: the reference path)"})
                    continue
                try:
                    raw = dam_break(3, _side(n), method, path)
                    if dev.type == "cuda":
                        torch.cuda.empty_cache()
                        torch.cuda.reset_peak_memory_stats()
                    t0 = time.perf_counter()
                    sim = Simulator(load_config(raw), device=dev, dtype=torch.float32)
                    for _ in range(3):
                        sim.step(sim.stable_dt())
                    _sync(dev)
                    warm_s = time.perf_counter() - t0
                    t = time.perf_counter()
                    for _ in range(steps):
                        sim.step(sim.stable_dt())
                    _sync(dev)
                    sec = (time.perf_counter() - t) / steps
                    lay = sim.layout
                    nf, nb = int(sum(lay.fluid_counts)), int(sum(lay.boundary_counts))
                    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if dev.type == "cuda" else [])
                    with profile(activities=acts) as prof:
                        sim.step(sim.stable_dt())
                        _sync(dev)
                    launches = sum(1 for e in prof.events() if "LaunchKernel" in e.name)
                    row = {"method": method, "path": path, "pair_layout": sim.pairs.pair_layout, "fluid": nf,
                           "walls": nb, "ms_per_step": 1e3 * sec,
                           "mpsps": nf / sec / 1e6, "setup_and_compile_s": warm_s, "kernel_launches": launches,
                           "status": sorted(set(sim.status()))}
                    if dev.type == "cuda":
                        row["peak_bytes_per_particle"] = torch.cuda.max_memory_allocated() / (nf + nb)
                    del sim
                except Exception as exc:  # record and go on
                    row = {"method": method, "target": n, "path": path, "error": _err(exc)}
                rows.append(row)
                print("step", row, flush=True)
    return rows


def check_surrogate(dev, n):
    from surrogate.model import LearnedSimulator

    g = torch.Generator().manual_seed(0)
    side = round(n ** 0.5)
    s = 0.01
    xs = torch.stack(torch.meshgrid(torch.arange(side) * s, torch.arange(side) * s, indexing="ij"), -1).reshape(-1, 2)
    hist = 5
    pos = xs.unsqueeze(1) + 0.001 * torch.randn(xs.shape[0], hist + 1, 2, generator=g).cumsum(1)
    pos = pos.to(dev)
    alpha = torch.full((pos.shape[0], 2), 0.5, device=dev)
    ptype = torch.zeros(pos.shape[0], dtype=torch.long, device=dev)
    model = LearnedSimulator(dim=2, num_phases=2, num_params=4, connectivity_radius=3 * s / 2 * 2,
                             history=hist, wall_distance=False).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    params = torch.zeros(1, 4, device=dev)

    def train_step():
        opt.zero_grad()
        acc, rate = model(pos, alpha, ptype, params=params)
        loss = (acc ** 2).mean() + (rate ** 2).mean()
        loss.backward()
        opt.step()
        return loss

    t, loss = _timed(train_step, dev)
    row = {"particles": int(pos.shape[0]), "train_step_ms": 1e3 * t, "loss_finite": bool(torch.isfinite(loss))}
    print("surrogate", row, flush=True)
    return row


def _err(exc) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0][:300] + " @ " + \
        " < ".join(f"{Path(f.filename).name}:{f.lineno}" for f in traceback.extract_tb(exc.__traceback__)[-3:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--dry", action="store_true", help="tiny sizes on the CPU (checks the script itself)")
    ap.add_argument("--steps", type=int, default=5, help="timed steps per solver case")
    ap.add_argument("--budget", type=float, default=280.0, help="seconds; solver cases past it are skipped")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    if args.dry:
        args.device = "cpu"
    dev = torch.device(args.device)
    sizes = DRY if args.dry else FULL
    out = {"mode": "dry" if args.dry else "full", "torch": torch.__version__, "device": str(dev),
           "cuda_available": torch.cuda.is_available()}
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            print("CUDA is not available: run with --dry, or on a machine with a GPU", flush=True)
            return 2
        p = torch.cuda.get_device_properties(dev)
        out.update(gpu=p.name, gpu_memory_gib=p.total_memory / 2 ** 30, cuda=torch.version.cuda)
    print(json.dumps(out), flush=True)
    for name, fn in (("pairs", lambda: check_pairs(dev, sizes["pairs"])),
                     ("steps", lambda: check_steps(dev, sizes["steps"], 2 if args.dry else args.steps,
                                                   t_start + args.budget)),
                     ("surrogate", lambda: check_surrogate(dev, sizes["surrogate"]))):
        try:
            out[name] = fn()
        except Exception as exc:
            out[name] = {"error": _err(exc)}
            print(name, "failed:", out[name]["error"], flush=True)
    out["seconds"] = time.perf_counter() - t_start
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json} ({out['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
