"""Figure metrics at three particle sizes, s, s/√2 and s/2 (2D), with their observed convergence order.

For Figs. 6, 7 and 12 at the paper's reading (``configs/scenes/<fig>_2d.yaml``, s = 8 cm) and for the
Martin & Moyce dam break (``configs/scenes/dam_break_martin_moyce_2d.yaml``, s = 1 cm), every run keeps the
scene's geometry and changes only ``particle_radius`` (so the bodies have √2× and 2× as many particles
across). Per size it prints each criterion's measured value (``benchmarks/lib/figure_verdicts.py``; the dam
break: the RMS error of the surge front against the experiment, ``benchmarks/validation/dam_break_front.py``,
threshold 5 % as in ``tests/torchsph/test_dam_break_front.py``) and the figure's verdict.

* **Thresholds at the figure's own s.** The criteria that are stated in spacings (Fig. 6: the ball's lift
  ≥ s, the η-row step ≥ s, the wall clearance > s; the ball's contact distance) are evaluated with the s of
  the figure's config at every size, so that a finer run is held to the same physical claim.
* **Observed order** of a scalar f at h, h/√2, h/2: p = ln(|f₁ − f₂| / |f₂ − f₃|) / ln √2 when the two
  differences have the same sign (monotone convergence), with the Richardson estimate
  f₃ − (f₂ − f₃)/(√2^p − 1) where p > 0 (p ≤ 0: the changes do not shrink); otherwise "not monotone" (no order). The change between the two finest sizes,
  |f₂ − f₃|, is given in every case.
* **Verdict:** the figure's verdict at the finest size, or **unresolved** where it differs between the two
  finest sizes (s/√2 and s/2).

    python benchmarks/paper/convergence.py [--only fig06 fig07 fig12 dam_break] [--runs runs/convergence]
        [--reuse] [--threads 1] [--json docs/data/physics_decisions/convergence.json] [--set KEY=VALUE ...]

Runs go to ``--runs`` (one trajectory per config and size); ``--reuse`` reads a finished trajectory of the same
physics again (``paper_figures.run_scene``). ``--json`` is written after each figure; an existing file keeps the
figures this run does not redo. The dam break is run in-process at 5, 3.54 and 2.5 mm (its own
config's size is 5 mm).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import re
import sys
from pathlib import Path

import h5py
import numpy as np
import yaml

from benchmarks.lib import ROOT
from benchmarks.lib import figure_verdicts as fv
from benchmarks.paper.paper_scale import spacing_of

RATIO = math.sqrt(2.0)
SIZES = (1.0, 1.0 / RATIO, 0.5)  # particle radius / the config's
SIZE_LABEL = {SIZES[0]: "s", SIZES[1]: "s/√2", SIZES[2]: "s/2"}
#: figure → (the config whose verdict it is, companion configs the verdict also reads)
FIGURES = {"fig06": ("fig06_viscoelastic_2d", ("fig06_ball_2d",)), "fig07": ("fig07_incline_2d", ()),
           "fig12": ("fig12_cement_2d", ())}
DAM_BREAK_RMS = 0.05  # tests/torchsph/test_dam_break_front.py
DAM_BREAK_RADIUS = 0.005


def observed_order(f1: float, f2: float, f3: float, ratio: float = RATIO) -> dict:
    """The observed order p and the Richardson estimate of f from values at h, h/ratio, h/ratio² (None for
    both when the differences change sign or vanish)."""
    d1, d2 = f1 - f2, f2 - f3
    if not all(map(math.isfinite, (f1, f2, f3))) or d1 * d2 <= 0.0:
        return {"order": None, "extrapolated": None}
    p = math.log(abs(d1 / d2)) / math.log(ratio)
    return {"order": p, "extrapolated": f3 - d2 / (ratio ** p - 1.0) if p > 0 else None}


def scalars(criteria: list[dict]) -> dict:
    """Each criterion's numeric value(s) by name (a list's items as ``name[i]``, a dict's as ``name[key]``)."""
    out = {}
    for c in criteria:
        v = c["value"]
        items = list(enumerate(v)) if isinstance(v, list) else list(v.items()) if isinstance(v, dict) else [(None, v)]
        for k, x in items:
            if isinstance(x, (int, float)) and not isinstance(x, bool):
                name = re.sub(r" \([^)]*\d[^)]*\)", "", c["name"])  # a number in the name (a size's ratio) goes
                out[name if k is None else f"{name}[{k}]"] = float(x)
    return out


def config_spacing(stem: str) -> float:
    """The particle spacing 2r of ``configs/scenes/<stem>.yaml`` (:func:`paper_scale.spacing_of`)."""
    return spacing_of(yaml.safe_load((ROOT / "configs" / "scenes" / f"{stem}.yaml").read_text()))


def _nominal_s(data: dict, s: float) -> None:
    """Every scene's walls read the figure's s (the criteria's thresholds and contact distance), in place."""
    for d in data.values():
        d["walls"]["s"] = s


def _stem(x: str) -> str | None:
    """The STEM of a ``STEM:KEY=VALUE`` override, None for ``KEY=VALUE``."""
    key = x.split("=", 1)[0]
    return x.split(":", 1)[0] if ":" in key else None


def sets_for(config: str, sets) -> list[str]:
    """The overrides of ``sets`` that apply to ``config`` (a config stem): ``KEY=VALUE`` to every config,
    ``STEM:KEY=VALUE`` to that one only; sorted, so that a run's tag does not depend on their order."""
    return sorted(x if _stem(x) is None else x.split(":", 1)[1] for x in sets if _stem(x) in (None, config))


def check_sets(figs, sets) -> str | None:
    """A one-line error for overrides the study cannot take: a size (``particle_radius``, the study's own knob), or
    a ``STEM:`` that names no config of the figures run; None if they are fine."""
    stems = {c for f in figs if f in FIGURES for c in (FIGURES[f][0], *FIGURES[f][1])}
    for x in sets:
        if "=" not in x:
            return f"--set {x!r}: expected KEY=VALUE or STEM:KEY=VALUE"
        if x.split("=", 1)[0].rsplit(":", 1)[-1] == "particle_radius":
            return f"--set {x!r}: the study sets particle_radius itself (s, s/sqrt2, s/2)"
        if _stem(x) is not None and _stem(x) not in stems:
            return f"--set {x!r}: {_stem(x)!r} is no config of {', '.join(figs)} (configs: {', '.join(sorted(stems))})"
    return None


def variant_key(fig: str, sets) -> str:
    """The JSON key of a figure's study: ``fig``, or ``fig[sets that apply to its configs]``."""
    stems = (FIGURES[fig][0], *FIGURES[fig][1]) if fig in FIGURES else ()
    mine = sorted(x for x in sets if _stem(x) is None or _stem(x) in stems)
    return fig + (f"[{','.join(mine)}]" if mine else "")


def figure_run(fig: str, k: float, runs: Path, threads: int, reuse: bool, sets: tuple = ()) -> dict:
    """``fig``'s configs at particle radius × ``k`` (with the ``sets`` overrides, KEY=VALUE): the criteria
    (thresholds at the config's s) and statuses."""
    from benchmarks.paper import paper_figures as pf

    stem, companions = FIGURES[fig]
    cfgp = ROOT / "configs" / "scenes" / f"{stem}.yaml"
    data, variants, info = {}, {}, {}
    for i, name in enumerate((stem,) + companions):
        cp = ROOT / "configs" / "scenes" / f"{name}.yaml"
        r0 = config_spacing(name) / 2.0
        mine = sets_for(name, sets)
        tag = "__" + hashlib.sha1(";".join(mine).encode()).hexdigest()[:8] if mine else ""
        out = runs / f"{name}__r{1e3 * r0 * k:.3f}mm{tag}.h5"
        info[name] = pf.run_scene(cp, out, None, [f"particle_radius={r0 * k:.6g}", *mine], threads, reuse, "cpu")
        with h5py.File(out, "r") as f:
            series = {n: pf.scene_series(f[n], f, pf.SLOPE.get(fig)) for n in pf._scenes(f)}
        _nominal_s(series, 2.0 * r0)
        if i == 0:
            data = series
        else:
            variants["companion"] = series
    crit = pf.figure_criteria(fig, data, variants, cfgp)
    status = {n: d["status"] for n, d in data.items()}
    status.update({f"companion {n}": d["status"] for n, d in variants.get("companion", {}).items()})
    return {"criteria": crit, "verdict": fv.verdict(crit), "status": status,
            "seconds": None if any(i["reused"] for i in info.values()) else sum(i["seconds"] for i in info.values()),
            "commands": [i["command"] for i in info.values()]}


def dam_break_run(k: float, threads: int) -> dict:
    """The Martin & Moyce column at radius 5 mm × ``k`` (dfsph_ev, as the validation script runs it)."""
    import torch

    from benchmarks.validation import dam_break_front as db

    torch.set_num_threads(threads)
    run = db.analyse(db.run_torchsph(DAM_BREAK_RADIUS * k))
    rms = run["rms_pct"] / 100.0
    T, Z = np.asarray(run["curve"]).T
    crit = [fv.criterion("surge front RMS error against Martin & Moyce", rms, f"≤ {DAM_BREAK_RMS:g}",
                         run["covered"] and rms <= DAM_BREAK_RMS),
            fv.criterion("start-time shift (T)", run["shift"], "in [0, 1]", True),
            # the front itself, unshifted: the solver's own convergence, apart from the experiment
            fv.criterion("Z = x_front/a at T = 1, 2, 3 (unshifted)", [float(np.interp(x, T, Z)) for x in (1.0, 2.0, 3.0)],
                         "(reported)", True)]
    return {"criteria": crit, "verdict": fv.verdict(crit), "status": {"dam_break": run["status"]},
            "seconds": run["run_s"], "commands": [f"python benchmarks/validation/dam_break_front.py --radius "
                                                  f"{DAM_BREAK_RADIUS * k:.6g} --splishsplash-radius 0"]}


def study(fig: str, rows: list[dict]) -> dict:
    """Per scalar its values at the three sizes and its observed order; the figure's verdict over the sizes."""
    vals = [scalars(r["criteria"]) for r in rows]
    names = [n for n in vals[0] if all(n in v for v in vals)]
    order = {n: dict(values=[v[n] for v in vals], finest_change=abs(vals[1][n] - vals[2][n]),
                     **observed_order(*(v[n] for v in vals))) for n in names}
    verdicts = [r["verdict"] for r in rows]
    final = "unresolved" if verdicts[1] != verdicts[2] else ("reproduced" if verdicts[2] else "not reproduced")
    # the criteria say nothing of stability; a verdict at a size where a run ended unstable says so
    unstable = [f"{SIZE_LABEL[k]}: {n}" for k, r in zip(SIZES, rows) for n, st in r["status"].items() if st != "ok"]
    if unstable:
        final += " (unstable runs: " + "; ".join(unstable) + ")"
    return {"figure": fig, "sizes": list(SIZES), "verdicts": verdicts, "verdict": final, "metrics": order,
            "runs": rows}


def markdown(res: dict, s0: float) -> list[str]:
    def f(x):
        return "—" if x is None else f"{x:.4g}"
    hs = [f"s = {100 * s0 * k:.3g} cm" if s0 >= 0.02 else f"s = {1e3 * s0 * k:.3g} mm" for k in res["sizes"]]
    md = [f"#### {res['figure']}: verdict **{res['verdict']}**", "",
          "| metric | " + " | ".join(hs) + " | change between the two finest | observed order | Richardson |",
          "|---|" + "---|" * (len(hs) + 3)]
    for n, m in res["metrics"].items():
        md.append(f"| {n} | " + " | ".join(f(x) for x in m["values"]) + f" | {f(m['finest_change'])}"
                  + f" | {'not monotone' if m['order'] is None else f(m['order'])} | {f(m['extrapolated'])} |")
    md.append("| verdict | " + " | ".join("✓" if v else "✗" for v in res["verdicts"]) + " | | | |")
    md.append("| status | " + " | ".join("; ".join(f"{k}: {v}" for k, v in r["status"].items()) for r in res["runs"])
              + " | | | |")
    md.append("| run [s] | " + " | ".join("reused" if r["seconds"] is None else f"{r['seconds']:.0f}"
                                         for r in res["runs"]) + " | | | |")
    return md + [""]


def _companion_note(fig: str) -> list[str]:
    """A line naming the companion configs, which run at the same ratios of their own s."""
    comps = FIGURES.get(fig, (None, ()))[1]
    if not comps:
        return []
    own = [f"`{c}` at s = {100 * config_spacing(c):g} cm" for c in comps]
    return ["The sizes are those of the verdict's config; its companion runs (" + ", ".join(own)
            + ") at the same ratios of their own s.", ""]


def _spacing(fig: str) -> float:
    if fig == "dam_break":
        return 2.0 * DAM_BREAK_RADIUS
    return config_spacing(FIGURES[fig][0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", choices=[*FIGURES, "dam_break"], default=[*FIGURES, "dam_break"])
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "convergence")
    ap.add_argument("--reuse", action="store_true", help="reuse finished trajectories of the same physics")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override for every config of the figures (e.g. material.artificial_stress=true), or with "
                         "STEM:KEY=VALUE for one config (e.g. fig06_viscoelastic_2d:material.ct_integrator=semi_implicit); "
                         "the runs get a tag of their overrides in their names, and the JSON key is FIG[KEY=VALUE,...]")
    args = ap.parse_args(argv)
    if args.set and "dam_break" in args.only:
        ap.error("--set applies to the figure configs; run the dam break without it")
    bad = check_sets(args.only, args.set)
    if bad:
        ap.error(bad)
    print(f"threads: {args.threads}; sizes: particle radius x {', '.join(f'{k:.4g}' for k in SIZES)}", flush=True)
    # a run of some figures updates theirs in an existing --json file and keeps the others
    out = json.loads(args.json.read_text()) if args.json and args.json.exists() else {}
    for fig in args.only:
        rows = []
        for k in SIZES:
            print(f"== {fig} at radius x {k:.4g}", flush=True)
            rows.append(dam_break_run(k, args.threads) if fig == "dam_break"
                        else figure_run(fig, k, args.runs, args.threads, args.reuse, tuple(args.set)))
            print("\n".join(fv.markdown(rows[-1]["criteria"])), flush=True)
        key = variant_key(fig, args.set)
        out[key] = study(key, rows)
        print("\n".join(markdown(out[key], _spacing(fig)) + _companion_note(fig)), flush=True)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
