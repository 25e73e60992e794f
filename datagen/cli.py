"""The ``datagen`` command: generate, merge, validate, info.

    datagen generate CONFIG.yaml --out DIR [--device cpu|cuda|cuda:N] [--shard I/N]
                     [--set sweep.key=value]... [--scene-set scene.key=value]... [--quiet]
    torchrun --nproc_per_node=G -m datagen generate CONFIG.yaml --out DIR --device cuda
    datagen merge DIR... --out DIR [--overwrite]
    datagen validate DIR
    datagen info DIR [--png FILE]

Every command exits non-zero with a one-line message on bad input (no traceback). ``generate`` locks
its shard folder and ``merge`` its output folder for the whole run: a second run into the same
folder stops at once with "DIR is in use by pid N (datagen generate)".
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import DatagenError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="datagen", description="Sweeps over α mixtures and materials → HDF5 datasets (architecture.md §5).")
    sub = p.add_subparsers(dest="cmd", parser_class=_Parser)
    g = sub.add_parser("generate", help="run (or resume) a sweep into a dataset directory")
    g.add_argument("config", help="sweep YAML (configs/datagen/*.yaml)")
    g.add_argument("--out", required=True, help="dataset directory (resumed if it exists; locked while this runs)")
    g.add_argument("--device", default="cpu", help="cpu, cuda (cuda:LOCAL_RANK under torchrun) or cuda:N")
    g.add_argument("--shard", default=None, help="I/N: run shard I of N (default: RANK/WORLD_SIZE, else 0/1)")
    g.add_argument("--set", dest="sweep_set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a sweep key, e.g. splits.train=4")
    g.add_argument("--scene-set", dest="scene_set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of every scene template, e.g. t_end=0.2")
    g.add_argument("--threads", type=int, default=None,
                   help="torch intra-op threads (default 1 on cpu: small scenes run fastest single-threaded, "
                        "and much slower when cores are shared)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    m = sub.add_parser("merge", help="join finished datasets (e.g. shards) into one")
    m.add_argument("inputs", nargs="+", help="dataset directories")
    m.add_argument("--out", required=True, help="output directory: new, empty, the folder holding the shard "
                   "folders, or (with --overwrite) an earlier merge")
    m.add_argument("--overwrite", action="store_true", help="replace the merged dataset already in --out")
    v = sub.add_parser("validate", help="check a dataset; non-zero exit and a list of problems if invalid")
    v.add_argument("dir")
    i = sub.add_parser("info", help="summary table and a PNG of the sampled α/parameter coverage")
    i.add_argument("dir")
    i.add_argument("--png", default=None, help="coverage plot (default DIR/coverage.png)")
    return p


def _cmd_generate(a) -> int:
    from .generate import generate, parse_shard

    shard = parse_shard(a.shard) if a.shard else None
    threads = a.threads if a.threads is not None else (1 if a.device == "cpu" else None)
    if threads is not None:
        if threads < 1:
            raise DatagenError(f"--threads {threads}: must be >= 1")
        import torch

        torch.set_num_threads(threads)
    s = generate(a.config, a.out, device=a.device, shard=shard, sweep_set=a.sweep_set, scene_set=a.scene_set,
                 progress=not a.quiet)
    return 0 if s["kept"] > 0 else 1


def _cmd_merge(a) -> int:
    from .merge import merge

    merge(a.inputs, a.out, overwrite=a.overwrite)
    return 0


def _cmd_validate(a) -> int:
    from .dataset import validate_dataset

    problems = validate_dataset(a.dir)
    if problems:
        print(f"{a.dir}: {len(problems)} problem(s)")
        for p in problems:
            print(f"  - {p}")
        return 1
    print(f"{a.dir}: valid")
    return 0


def _fmt_range(vals):
    if not vals:
        return "-"
    lo, hi = min(vals), max(vals)
    return f"{lo:.4g}" if lo == hi else f"{lo:.4g} .. {hi:.4g}"


def _cmd_info(a) -> int:
    from .dataset import SPLITS, dataset_summary

    s = dataset_summary(a.dir)
    meta = s["meta"]
    K = int(meta["num_phases"])
    names = meta.get("phase_names") or [str(k) for k in range(K)]
    print(f"dataset {a.dir}  ({meta.get('name', '')}, config {meta.get('config_hash')})")
    print(f"dim {meta['dim']}, {K} phases ({', '.join(names)}), dt {meta['dt']} s x {meta['write_every']} = frame "
          f"{meta['frame_dt']} s, connectivity radius {meta['default_connectivity_radius']}")
    hdr = f"{'split':6} {'trajs':>5} {'held':>5} {'frames':>7} {'particles':>15} {'fluid':>13} " \
          f"{'alpha_' + names[-1] + ' (init mean)':>26} {'mixtures':>8} {'solver s/frame':>14}"
    print(hdr)
    print("-" * len(hdr))
    for sp in SPLITS:
        rows = s["splits"][sp]
        if not rows:
            print(f"{sp:6} {0:>5}")
            continue
        mixes = {tuple(round(x, 3) for x in r["alpha"]) for r in rows}
        print(f"{sp:6} {len(rows):>5} {sum(r['held_out'] for r in rows):>5} {_fmt_range([r['T'] for r in rows]):>7} "
              f"{_fmt_range([r['N'] for r in rows]):>15} {_fmt_range([r['fluid'] for r in rows]):>13} "
              f"{_fmt_range([r['alpha'][-1] for r in rows]):>26} {len(mixes):>8} "
              f"{_fmt_range([r['s_per_frame'] for r in rows]):>14}")
    print()
    print(f"{'parameter':18} " + " ".join(f"{sp:>22}" for sp in SPLITS))
    for k in meta["param_names"]:
        print(f"{k:18} " + " ".join(f"{_fmt_range([r['params'][k] for r in s['splits'][sp] if k in r['params']]):>22}"
                                    for sp in SPLITS))
    png = Path(a.png) if a.png else Path(a.dir) / "coverage.png"
    _coverage_png(s, png)
    print(f"\ncoverage plot: {png}")
    return 0


def _coverage_png(s: dict, png: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    meta = s["meta"]
    names = meta.get("phase_names") or []
    varied = []
    allrows = [r for sp in s["splits"] for r in s["splits"][sp]]
    for k in meta["param_names"]:
        vals = [r["params"].get(k) for r in allrows if k in r["params"]]
        if vals and max(vals) > min(vals):
            varied.append(k)
    panels = max(1, len(varied))
    cols = min(panels, 4)
    rows = (panels + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
    colors = {"train": "tab:blue", "valid": "tab:green", "test": "tab:orange"}
    for n in range(rows * cols):
        ax = axes[n // cols][n % cols]
        if n >= panels:
            ax.axis("off")
            continue
        for sp, rs in s["splits"].items():
            if not rs:
                continue
            x = np.array([r["alpha"][-1] for r in rs])
            y = np.array([r["params"].get(varied[n], 0.0) for r in rs]) if varied else np.zeros(len(rs))
            ho = np.array([r["held_out"] for r in rs], bool)
            ax.scatter(x[~ho], y[~ho], s=14, c=colors[sp], label=sp, alpha=0.8)
            if ho.any():
                ax.scatter(x[ho], y[ho], s=30, marker="x", c="tab:red", label=f"{sp} held out")
        ax.set_xlabel(f"initial α ({names[-1] if names else 'last phase'}, mean)")
        ax.set_ylabel(varied[n] if varied else "(no parameter varied)")
        ax.set_xlim(-0.05, 1.05)
        if n == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"{meta.get('name', '')}: sampled coverage", fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from .jobs import Interrupted

    parser = build_parser()
    a = parser.parse_args(argv)
    if a.cmd is None:
        parser.print_help()
        return 2
    try:
        return {"generate": _cmd_generate, "merge": _cmd_merge, "validate": _cmd_validate,
                "info": _cmd_info}[a.cmd](a)
    except DatagenError as e:
        print(f"datagen: {e}", file=sys.stderr)
        return 1
    except Interrupted as e:  # SIGINT/SIGTERM during a solver batch: that batch is redone on resume
        print(f"datagen: interrupted by {e} (finished jobs are kept; rerun the same command to resume)",
              file=sys.stderr)
        return {"SIGINT": 130, "SIGTERM": 143}.get(str(e), 1)
    except KeyboardInterrupt:
        print("datagen: interrupted (rerun the same command to resume)", file=sys.stderr)
        return 130
    except OSError as e:
        print(f"datagen: {e.strerror or e}: {getattr(e, 'filename', '') or ''}".rstrip(": "), file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
