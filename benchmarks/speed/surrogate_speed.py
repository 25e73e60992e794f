"""Surrogate against solver speed, under the one protocol of ``surrogate.protocol`` (issue 13 item 1).

Same device, same scenes, the same output frames (the ``--frames`` frames after the surrogate's input
window) on both sides, warm-up excluded on both; the solver re-run now for every timed scene (never
a recorded time); batching the same on both sides, reported for one scene at a time and for one
batch of ``--batch`` scenes as datagen runs them; the surrogate's time includes its neighbour
search; seconds per frame and fluid particle-frames per second on both sides.

    python benchmarks/speed/surrogate_speed.py                       # shipped checkpoint, its sweep's test scenes
    python benchmarks/speed/surrogate_speed.py --ckpt C.ckpt --data DIR [--split test] --json out.json
    python benchmarks/speed/surrogate_speed.py --ckpt C.ckpt --sweep SWEEP.yaml --scenes 4 --batch 4

Prints a table; ``--json PATH`` writes {"protocol", "device", "threads", "checkpoint", "source",
"single": {...}, "batch": {...}} (keys of ``surrogate.protocol.speed_entry``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from benchmarks.lib import ROOT


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", default="pretrained", help="checkpoint (default: the shipped one)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", default=None, help="dataset directory: time its --split trajectories")
    src.add_argument("--sweep", default=None, help="sweep YAML: time fresh solver runs of its scenes "
                                                   "(default: the shipped checkpoint's sweep, surrogate.checkpoint.PRETRAINED_SWEEP)")
    p.add_argument("--split", default="test")
    p.add_argument("--scenes", type=int, default=4, help="scenes timed one at a time")
    p.add_argument("--batch", type=int, default=None, help="scenes of the timed batch (default: datagen's)")
    p.add_argument("--frames", type=int, default=20, help="output frames timed after the input window")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (both sides)")
    p.add_argument("--repeats", type=int, default=5, help="interleaved timings of each side (medians reported)")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)

    from surrogate.errors import SurrogateError
    from surrogate.evaluate import (dataset_trajectories, load_checkpoint, speed_protocol, speed_table,
                                    sweep_trajectories)
    from surrogate.protocol import batch_size_of

    try:
        module = load_checkpoint(a.ckpt, a.device)
        need = max(a.scenes, a.batch or 0)
        if a.data:
            _, trajs = dataset_trajectories(module, a.data, a.split)
            B = a.batch or batch_size_of(a.data)
            source = {"data": a.data, "split": a.split}
        else:
            from surrogate.checkpoint import PRETRAINED_SWEEP

            sweep = a.sweep or str(ROOT / PRETRAINED_SWEEP)
            trajs, _, B = sweep_trajectories(module, sweep, a.split, max(need, a.batch or 8),
                                             a.frames, a.device, a.batch)
            source = {"sweep": sweep, "split": a.split}
        speed = speed_protocol(module, trajs, a.frames, a.scenes, B, a.device,
                               lambda m: print(f"warning: {m}", file=sys.stderr), a.repeats)
    except SurrogateError as exc:
        print(f"surrogate_speed: error: {exc}", file=sys.stderr)
        return 2
    print(f"device {a.device}, {torch.get_num_threads()} thread(s), checkpoint {a.ckpt}, {source}")
    print(speed_table(speed))
    if a.json:
        out = {"protocol": "surrogate.protocol (solver re-run, same frames, warm-up excluded)",
               "device": a.device, "threads": torch.get_num_threads(), "checkpoint": a.ckpt,
               "source": source, **speed}
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
