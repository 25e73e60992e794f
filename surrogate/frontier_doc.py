"""``docs/surrogate_frontier.md`` from the stored results of ``python -m surrogate.study`` (issue 22 item 7).

Nothing is measured here: every number comes from the JSON reports under the study's ``out`` folder
(``eval/<model>.json`` from ``surrogate evaluate``, ``eval/<model>_lb.json`` from
:mod:`surrogate.lagrangebench_ref`), every table says which command made it, and a model or stage that has
not run yet is named with the command that runs it. ``python -m surrogate.study --only doc`` rewrites the page.
"""
from __future__ import annotations

import json
import platform
import subprocess
import time
from pathlib import Path

from .uncertainty import interval_text

__all__ = ["write_doc", "render_doc"]

ROOT = Path(__file__).resolve().parents[1]


def _f(v, fmt="{:.3g}") -> str:
    return "–" if v is None else (str(v) if isinstance(v, (bool, str)) else fmt.format(v))


def _load(p: Path):
    return json.loads(p.read_text()) if p.exists() else None


def _git(*args) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001 - no git: say so
        return "unknown"


def _headline(rep: dict) -> list:
    u = rep["uncertainty"]["groups"]
    lines = ["| group | scenes | seeds | skill mse1 | skill mse5 | skill mse20 | skill mse full | horizon to 1 "
             "spacing [frames] | [s] | α skill, mixing scenes, all frames (scenes) | α skill, mixing, 20 frames | "
             "α skill, frames the solver changes (frames) |", "|" + " --- |" * 12]
    for g, d in u.items():
        if g.startswith("band:"):
            continue
        h = d["horizon_one_spacing"]
        sec = dict(value=h.get("seconds"), lo=h.get("seconds_lo"), hi=h.get("seconds_hi"), beyond=h.get("beyond"),
                   censored=h.get("censored"), frames=h.get("frames"))
        am, ar = d["alpha_mixing"], d["alpha_rate_active"]
        lines.append(f"| {g} | {d['n_scenes']} | {d['n_seeds']} | {interval_text(d['skill_mse1'])} | "
                     f"{interval_text(d['skill_mse5'])} | {interval_text(d['skill_mse20'])} | "
                     f"{interval_text(d['skill_mse_full'])} | {interval_text(h, '{:.1f}')} | {interval_text(sec, '{:.2f}')} | "
                     f"{interval_text(am)} ({am.get('n_scenes', 0)}) | {interval_text(d['alpha_mixing20'])} | "
                     f"{interval_text(ar)} ({ar.get('frames', 0)}) |")
    return lines


def _bands(rep: dict) -> list:
    u = rep["uncertainty"]["groups"]
    g = rep["groups"]
    lines = ["| held-out band | scenes | skill mse20 | skill mse full | horizon [frames] | α skill, mixing scenes "
             "(scenes) | α-MAE20 surrogate / unchanged | volume error surrogate / solver |", "|" + " --- |" * 8]
    for name in ["in_distribution"] + sorted(k for k in u if k.startswith("band:")):
        d, a = u[name], g[name]
        am = d["alpha_mixing"]
        lines.append(f"| {name.removeprefix('band:')} | {d['n_scenes']} | {interval_text(d['skill_mse20'])} | "
                     f"{interval_text(d['skill_mse_full'])} | {interval_text(d['horizon_one_spacing'], '{:.1f}')} | "
                     f"{interval_text(am)} ({am.get('n_scenes', 0)}) | {_f(a['surrogate']['alpha_mae20'])} / "
                     f"{_f(a['alpha_unchanged']['alpha_mae20'])} | {_f(a['surrogate']['volume_error'])} / "
                     f"{_f(a['solver']['volume_error'])} |")
    return lines


def _speed(reports: list) -> list:
    lines = ["| model | mode | device | fluid particles / scene | frame stride | repeats | solver s/frame | "
             "surrogate s/frame | speedup median [min, max] | skill mse20 | volume error surrogate / solver |",
             "|" + " --- |" * 11]
    for m, rep in reports:
        for mode, e in (rep.get("speed") or {}).items():
            a = rep["groups"]["all"]
            lines.append(f"| {m['label']} | {mode} | {e['device']} | {e['fluid_particles'] / e['num_scenes']:.0f} | "
                         f"{1e3 * rep['frame_dt']:.0f} ms | {e.get('repeats', 1)} | {_f(e['solver']['s_per_frame'])} | "
                         f"{_f(e['surrogate']['s_per_frame'])} | {_f(e['speedup'])} [{_f(e.get('speedup_min'))}, "
                         f"{_f(e.get('speedup_max'))}] | "
                         f"{interval_text(rep['uncertainty']['groups']['all']['skill_mse20'])} | "
                         f"{_f(a['surrogate']['volume_error'])} / {_f(a['solver']['volume_error'])} |")
    return lines


def _shown(source) -> str:
    """The study file as a user types it: relative to the repository when it lies inside."""
    try:
        return str(Path(source).resolve().relative_to(ROOT))
    except ValueError:
        return str(source)


def render_doc(cfg: dict, source: str, out: Path, figure=None) -> str:
    out = Path(out)
    models = cfg["models"]
    reps = [(m, _load(out / "eval" / f"{m['name']}.json")) for m in models]
    done = [(m, r) for m, r in reps if r is not None]
    missing = [m for m, r in reps if r is None]
    shipped = next(((m, r) for m, r in done if m.get("ship")), done[0] if done else None)
    rev = _git("rev-parse", "--short", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--", "torchsph", "surrogate", "datagen", "configs"))
    L = ["# The shipped surrogate: accuracy with its uncertainty, held-out bands, conditioning, an external "
         "reference and speed (issues 13, 22)", "",
         f"Generated {time.strftime('%Y-%m-%d')} by `python -m surrogate.study {_shown(source)}` from the results "
         f"under `{cfg['out']}` (git {rev}{' with local changes' if dirty else ''}; {platform.machine()}, "
         f"{cfg['threads']} torch thread(s)). Rewrite it from the stored results: "
         "`python -m surrogate.study --only doc`.", ""]
    if missing:
        L += ["Not run yet: " + ", ".join(f"`{m['name']}`" for m in missing) +
              f" (`python -m surrogate.study --models {','.join(m['name'] for m in missing)}`).", ""]
    L += ["## How it was made", "", "```bash", "export OMP_NUM_THREADS=1", "python -m surrogate.study "
          + _shown(source) + "      # everything below, resumable; per model:"]
    for m in models:
        seeds = " ".join(str(s) for s in m["seeds"])
        L += [f"#  {m['name']}: datagen generate {m['sweep']} --out {cfg['out']}/data/... "
              f"{'(scene overrides ' + ' '.join(m['sweep_set']) + ')' if m.get('sweep_set') else ''}",
              f"#    surrogate fit --config {m['config']} {' '.join(m.get('fit_args') or [])} --seed_everything S "
              f"(S = {seeds})",
              "#    surrogate evaluate --ckpt <each seed's best> --sweep <the sweep> --split test"
              + "".join(f" --counterfactual {c}" for c in m.get("counterfactual") or [])]
    L += ["```", ""]
    if shipped is None:
        L += ["No model has been evaluated yet.", ""]
        return "\n".join(L)
    m, rep = shipped
    u = rep["uncertainty"]
    L += [f"## {m['label']}: metrics with 90 % intervals", "",
          f"`surrogate evaluate` on fresh solver rollouts of the {rep['groups']['all']['num_trajectories']} test scenes "
          f"of `{m['sweep']}` (never trained on), {len(rep['checkpoints'])} training seed(s). Intervals: bootstrap over "
          f"scenes with the seeds nested ({u['resamples']} resamples, `surrogate/uncertainty.py`); skill = 1 − "
          "surrogate / best trivial baseline (constant velocity, free fall) of the mean position MSE over the first "
          "1/5/20 predicted frames and the whole rollout. Horizon: the first predicted frame at which the fluid RMS "
          "error reaches one particle spacing. α skill against \"α unchanged\" on every frame of the mixing scenes "
          f"(initial contrast ≥ {u['contrast']:g}, chosen before any error is seen) and on the frames where the "
          f"solver's own |α(t) − α(t−1)| ≥ {u['rate_threshold']:g}.", ""]
    L += _headline(rep) + [""]
    if rep.get("unstable"):
        from .report import unstable_line
        L += [unstable_line(rep["unstable"]), ""]
    L += ["### Held-out bands", "",
          "Each band is cut out of every training, validation and in-distribution test scene and varies one thing "
          "(`held_out` bands of the sweep, `datagen/variables.py`):", ""] + _bands(rep) + [""]
    if rep.get("alpha_targets"):
        from .report import alpha_targets_table
        L += ["### α on the held-out scenes (issue 22 item 3 targets)", "", alpha_targets_table(rep["alpha_targets"]), ""]
    if rep.get("counterfactual"):
        from .report import counterfactual_table
        L += ["### Faithful conditioning: counterfactual swaps", "",
              "Each scene run by the solver and rolled out by the surrogate with the parameter at A and at B "
              "(`surrogate evaluate --counterfactual NAME=A:B`, `surrogate/counterfactual.py`); response = RMS "
              "displacement between the two versions on the predicted frames; medians over the scenes.", "",
              counterfactual_table(rep["counterfactual"]), ""]
    lbref = _load(out / "eval" / f"{m['name']}_lb.json")
    L += ["## LagrangeBench's GNS on the same data", ""]
    if lbref is None:
        L += ["Not run yet (`python -m surrogate.study --stages lagrangebench --models " + m["name"] + "`: builds "
              "LagrangeBench 0.2.0's own JAX venv once).", ""]
    else:
        from .lagrangebench_ref import table
        run = lbref.get("lb_run") or {}
        L += [f"LagrangeBench {run.get('lagrangebench')} GNS ({run.get('model')}), {run.get('steps')} training steps "
              f"(ours: the same budget), on the dataset of `{m['sweep']}`; both scored by `surrogate/metrics.py` on "
              f"the stored test split ({lbref['trajectories']} trajectories, full rollouts, the trajectory's own rows). "
              "**Its inputs are positions only (and the particle type): no phase fractions, no material "
              "parameters**; ours sees both.", "", table(lbref), "",
              "LagrangeBench's own figures (its padded rows): " + ", ".join(
                  f"{k} {v:.3g}" for k, v in sorted(lbref.get("lagrangebench_own", {}).items())) + ".", ""]
    L += ["## Speed (interleaved repeats, medians)", "",
          "`surrogate evaluate` times both sides on the same scenes, device and threads (`surrogate/protocol.py`: "
          "the solver re-run from t = 0, its warm-up excluded; the surrogate after one untimed step, neighbour "
          f"search included), {cfg['evaluate'].get('speed_repeats', 5)} repeats interleaved.", ""]
    L += _speed(done) + [""]
    if any(mm["name"].startswith("large") for mm, _ in done):
        L += ["The large family (`configs/surrogate/large_2d_sweep.yaml`) is where the per-frame cost of the "
              "network is amortised: its solver frame is a stride of many solver steps.", ""]
    if figure is not None and Path(figure).exists():
        L += ["Position skill over 20 frames against the single-scene speedup (`python -m surrogate.frontier`):", "",
              f"![speed/accuracy frontier](figures/{Path(figure).name})", ""]
    return "\n".join(L)


def frontier_figure(cfg: dict, out: Path, figure: Path):
    """The skill/speedup plot of every evaluated model with a speed figure (None if fewer than one)."""
    from .frontier import main as frontier_main

    have = [(m, out / "eval" / f"{m['name']}.json") for m in cfg["models"]]
    have = [(m, p) for m, p in have if p.exists() and (json.loads(p.read_text()).get("speed") or {}).get("single")]
    if not have:
        return None
    figure.parent.mkdir(parents=True, exist_ok=True)
    frontier_main([str(p) for _, p in have] + ["--labels", ",".join(m["label"].replace(",", " ") for m, _ in have),
                                               "--out", str(figure)])
    return figure


def write_doc(cfg: dict, source: str, path: Path, out: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = frontier_figure(cfg, Path(out), path.parent / "figures" / "surrogate_frontier.png")
    path.write_text(render_doc(cfg, source, out, fig) + "\n")
    return path
