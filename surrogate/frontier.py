"""The speed/accuracy frontier (issue 13 item 5) from ``surrogate evaluate`` reports.

    python -m surrogate.frontier runs/f5/m.json runs/f10/m.json runs/f20/m.json runs/big/m.json \\
        --out frontier.png [--skill skill_mse20] [--mode single|batch] [--group all] [--labels a,b,c,d]

One point per report: x = speedup under the protocol of :mod:`surrogate.protocol` (``speed.<mode>``),
y = the position skill over the best trivial baseline of ``groups.<group>.skill.<skill>``; labelled
with the frame interval and the fluid particles per scene, or with ``--labels`` (one per report, e.g.
the model size where every report shares the data). Prints the table it plots; a report
without the speed figure or the skill is refused with a one-line error.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["frontier_points", "main"]


def frontier_points(paths, skill="skill_mse20", mode="single", group="all") -> list[dict]:
    out = []
    for p in paths:
        r = json.loads(Path(p).read_text())
        sp = (r.get("speed") or {}).get(mode)
        g = (r.get("groups") or {}).get(group)
        if sp is None or g is None or g["skill"].get(skill) is None:
            raise ValueError(f"{p}: no speed.{mode} or groups.{group}.skill.{skill} (evaluate with "
                             f"--speed-scenes > 0)")
        out.append({"report": str(p), "frame_dt": r.get("frame_dt"), "speedup": sp["speedup"],
                    "skill": g["skill"][skill], "fluid_per_scene": sp["fluid_particles"] / sp["num_scenes"],
                    "device": sp["device"]})
    return out


def main(argv=None) -> int:
    a = argparse.ArgumentParser(prog="python -m surrogate.frontier", description=__doc__.split("\n\n")[0])
    a.add_argument("reports", nargs="+")
    a.add_argument("--out", default="frontier.png")
    a.add_argument("--skill", default="skill_mse20")
    a.add_argument("--mode", default="single", choices=("single", "batch"))
    a.add_argument("--group", default="all")
    a.add_argument("--labels", default=None, help="comma-separated point labels, one per report")
    args = a.parse_args(argv)
    labels = args.labels.split(",") if args.labels else None
    if labels is not None and len(labels) != len(args.reports):
        print(f"surrogate frontier: error: {len(labels)} labels for {len(args.reports)} reports", file=sys.stderr)
        return 2
    try:
        pts = frontier_points(args.reports, args.skill, args.mode, args.group)
    except (OSError, ValueError, KeyError) as exc:
        print(f"surrogate frontier: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for i, p in enumerate(pts):
        p["label"] = labels[i] if labels else f"{1e3 * p['frame_dt']:.0f} ms, {p['fluid_per_scene']:.0f} fl."
        ax.scatter(p["speedup"], p["skill"])
        ax.annotate(p["label"], (p["speedup"], p["skill"]),
                    fontsize=8, xytext=(4, 4), textcoords="offset points")
    ax.set_xscale("log")
    ax.axvline(10, color="0.7", ls="--", lw=1)
    ax.axhline(0.9, color="0.7", ls="--", lw=1)
    ax.set_xlabel(f"speedup over the solver ({args.mode}, {pts[0]['device']})")
    ax.set_ylabel(f"{args.skill} over the best trivial baseline")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print("| point | report | frame_dt | fluid/scene | speedup | skill |\n| --- | --- | --- | --- | --- | --- |")
    for p in pts:
        print(f"| {p['label']} | {p['report']} | {p['frame_dt']} | {p['fluid_per_scene']:.0f} | {p['speedup']:.3g} | "
              f"{p['skill']:.3g} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
