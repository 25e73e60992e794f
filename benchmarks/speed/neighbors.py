"""Neighbour-search benchmark: our ``cell`` grid against torch-cluster's ``radius_graph``.

Fluid blocks on a jittered lattice of spacing ``s`` with cutoff ``r = 2 s`` (about 12
neighbours per particle in 2D, 32 in 3D), N about 10k and 100k, 2D and 3D, particles in
random order (worst case for memory locality). For each case and backend: milliseconds per
query (median of ``--repeats`` after one warm-up; the JSON also has the minimum), number of edges, and whether the two
backends return identical tensors. ``torch_cluster`` is our wrapper (strict ``< r`` filter,
sorted output, truncation retry); ``raw_tc_ms`` is the bare ``radius_graph`` call for
reference.

    python benchmarks/speed/neighbors.py [--repeats 5] [--device cpu] [--threads T] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from torchsph.neighbors import radius_pairs


def fluid_block(n: int, dim: int, s: float, device, dtype=torch.float32, seed: int = 0):
    """About n particles on a lattice of spacing s, jittered by 0.1 s, in random order."""
    m = round(n ** (1.0 / dim))
    g = torch.Generator().manual_seed(seed)
    axes = [torch.arange(m, dtype=torch.float64) * s] * dim
    x = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    x = x + 0.1 * s * torch.randn(x.shape, generator=g, dtype=torch.float64)
    x = x[torch.randperm(x.shape[0], generator=g)]
    return x.to(device=device, dtype=dtype)


def timed(fn, repeats: int, device) -> tuple[float, float]:
    """(median, min) milliseconds per call after one warm-up call."""
    def sync():
        if torch.device(device).type == "cuda":
            torch.cuda.synchronize()
    fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as one JSON object")
    args = ap.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        import torch_cluster
    except Exception:
        torch_cluster = None

    s = 0.01
    r = 2 * s
    cases = []
    for dim in args.dims:
        for n in args.sizes:
            x = fluid_block(n, dim, s, args.device)
            case = {"dim": dim, "n": int(x.shape[0]), "r_over_s": 2.0}
            ic, jc = radius_pairs(x, r, backend="cell")
            case["edges"] = int(ic.numel())
            case["neighbours_per_particle"] = ic.numel() / x.shape[0]
            case["cell_ms"], case["cell_min_ms"] = timed(lambda: radius_pairs(x, r, backend="cell"), args.repeats, args.device)
            if torch_cluster is not None:
                it, jt = radius_pairs(x, r, backend="torch_cluster")
                case["identical"] = bool(torch.equal(ic, it) and torch.equal(jc, jt))
                case["torch_cluster_ms"], case["torch_cluster_min_ms"] = timed(lambda: radius_pairs(x, r, backend="torch_cluster"),
                                                 args.repeats, args.device)
                nw = max(1, torch.get_num_threads())
                case["raw_tc_ms"], case["raw_tc_min_ms"] = timed(lambda: torch_cluster.radius_graph(
                    x, r, max_num_neighbors=128, num_workers=nw), args.repeats, args.device)
                case["ratio_cell_over_tc"] = case["cell_ms"] / case["torch_cluster_ms"]
                case["ratio_cell_over_raw_tc"] = case["cell_ms"] / case["raw_tc_ms"]
            cases.append(case)

    head = f"{'D':>2} {'N':>8} {'edges':>10} {'nbrs':>5} {'cell ms':>9} {'tc ms':>9} {'raw tc':>9} {'cell/tc':>8} {'cell/raw':>8} {'same':>5}"
    print(f"device={args.device} threads={torch.get_num_threads()} repeats={args.repeats} (median ms)")
    print(head)
    print("-" * len(head))
    for c in cases:
        print(f"{c['dim']:>2} {c['n']:>8} {c['edges']:>10} {c['neighbours_per_particle']:>5.1f} {c['cell_ms']:>9.1f} "
              f"{c.get('torch_cluster_ms', float('nan')):>9.1f} {c.get('raw_tc_ms', float('nan')):>9.1f} "
              f"{c.get('ratio_cell_over_tc', float('nan')):>8.2f} {c.get('ratio_cell_over_raw_tc', float('nan')):>8.2f} "
              f"{str(c.get('identical', '-')):>5}")
    if args.json is not None:
        out = {"benchmark": "neighbors", "device": args.device, "threads": torch.get_num_threads(),
               "repeats": args.repeats, "torch_version": torch.__version__, "cases": cases}
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
