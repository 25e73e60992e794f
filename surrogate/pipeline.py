"""The main job end to end on its embedded default (``make demo``, ``surrogate pipeline``):

1. solve a paper-style scene with the paper's method (``ours``: a polymer-rich column collapsing
   into water, the mixture model transporting α) → trajectory HDF5, GIF and PNG coloured by α;
2. generate the smoke α-sweep dataset (``datagen generate configs/datagen/smoke.yaml``);
3. train the smoke surrogate (``surrogate fit --config configs/surrogate/smoke.yaml``, ~1 min: it
   checks the training machinery, it is not a useful model);
4. evaluate it against the solver and the trivial baselines (``surrogate evaluate``: ours and
   LagrangeBench's metrics, constant velocity / free fall / α unchanged, skills, speed under the
   one protocol of :mod:`surrogate.protocol`);
5. evaluate the **shipped pretrained checkpoint** (``--ckpt pretrained``, trained by the command in
   ``configs/surrogate/pretrained_2d.yaml``) on fresh solver rollouts of the test scenes of its
   sweep (``surrogate evaluate --sweep`` :data:`surrogate.checkpoint.PRETRAINED_SWEEP`), with the same
   baselines and speed protocol, and render its rollout next to the solver's;
6. write ``report.md`` with both metric tables, the speed tables and the plots.

Each stage runs as its own process (the same commands a user types), so a failure names the
stage and the command; finished stages are skipped when their outputs exist (rerun to resume; a
trajectory left unfinished by an interrupted solve is solved again with ``torchsph run --overwrite``).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

__all__ = ["main", "run_pipeline"]

ROOT = Path(__file__).resolve().parents[1]


def _cfg(rel: str) -> Path:
    """A shipped config: ``configs/...`` next to the package (source checkout)."""
    p = ROOT / rel
    if not p.is_file():
        raise FileNotFoundError(f"{p}: shipped config not found (run from a source checkout)")
    return p


_ENV: dict = {}


def _run(stage: str, cmd: list[str], log: Path) -> float:
    print(f"[{stage}] {' '.join(shlex.quote(c) for c in cmd)}", flush=True)
    t0 = time.perf_counter()
    env = dict(os.environ, **_ENV)
    with open(log, "w") as fh:
        r = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        tail = log.read_text().strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"stage {stage} failed (exit {r.returncode}): {tail[0]} — full log: {log}")
    print(f"[{stage}] done in {dt:.0f} s", flush=True)
    return dt


def _solved(traj: Path) -> bool:
    """Whether a solve stage finished ``traj``: it opens and no scene is still "running" or "interrupted"
    (a file left by a killed or interrupted run is solved again, with ``torchsph run --overwrite``)."""
    if not traj.exists():
        return False
    try:
        import h5py

        from torchsph.io import scene_names, scene_status

        with h5py.File(traj, "r") as f:
            status = [scene_status(f[n]) for n in scene_names(f)]
    except Exception:  # noqa: BLE001 - unreadable (e.g. left open by kill -9): solve again
        return False
    return bool(status) and not any(st == "running" or st.startswith("interrupted") for st in status)


def run_pipeline(out: Path, device: str = "cpu", threads: int = 1, fit_steps: int | None = None) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    py = sys.executable
    times = {}
    env_threads = ["--threads", str(threads)] if threads else []
    if threads:
        # every stage's OpenMP pool: small models and small scenes are fastest on one thread, and a
        # busy 2-core machine slows spinning OpenMP threads by 10x or more
        _ENV.update(OMP_NUM_THREADS=str(threads), OMP_WAIT_POLICY="PASSIVE")

    # 1. a paper scene with `ours`
    scene = resources.files("torchsph") / "data" / "mixing_2d.yaml"
    traj = out / "mixing_2d.h5"
    if not _solved(traj):
        # --overwrite: the stage reruns over a file left by an earlier, interrupted attempt
        times["solve"] = _run("solve", [py, "-m", "torchsph", "run", str(scene), "--out", str(traj), "--quiet",
                                        "--overwrite", "--device", device] + env_threads, logs / "solve.log")
    for color in ("alpha", "viscosity"):
        png = out / f"mixing_2d_{color}.png"
        if not png.exists():
            _run("render", [py, "-m", "torchsph", "render", str(traj), "--out", str(png), "--color", color],
                 logs / f"render_{color}.log")
    gif = out / "mixing_2d_alpha.gif"
    if not gif.exists():
        _run("render", [py, "-m", "torchsph", "render", str(traj), "--out", str(gif), "--color", "alpha",
                        "--max-frames", "60"], logs / "render_gif.log")

    # 2. the smoke α-sweep
    data = out / "smoke_dataset"
    if not (data / "metadata.json").exists():
        times["datagen"] = _run("datagen", [py, "-m", "datagen", "generate", str(_cfg("configs/datagen/smoke.yaml")),
                                            "--out", str(data), "--device", device, "--quiet"] + env_threads,
                                logs / "datagen.log")
    _run("validate", [py, "-m", "datagen", "validate", str(data)], logs / "validate.log")

    # 3. train the smoke surrogate
    fit_dir = out / "surrogate"
    ckpt = fit_dir / "checkpoints" / "last.ckpt"
    if not ckpt.exists():
        cmd = [py, "-m", "surrogate", "fit", "--config", str(_cfg("configs/surrogate/smoke.yaml")),
               "--data.root", str(data), "--trainer.default_root_dir", str(fit_dir),
               "--trainer.logger.init_args.save_dir", str(fit_dir),
               "--checkpoint.dirpath", str(fit_dir / "checkpoints")]
        if fit_steps:
            cmd += ["--trainer.max_steps", str(fit_steps)]
        times["fit"] = _run("fit", cmd, logs / "fit.log")

    # 4. evaluate the smoke fit against the solver and the baselines
    metrics = out / "metrics.json"
    plots = out / "plots"
    times["evaluate"] = _run("evaluate", [py, "-m", "surrogate", "evaluate", "--ckpt", str(ckpt), "--data", str(data),
                                          "--out", str(metrics), "--plots", str(plots), "--device", device,
                                          "--rollout-out", str(out / "rollout_test.h5")], logs / "evaluate.log")

    # 5. the shipped pretrained checkpoint on fresh solver rollouts of its sweep's test scenes
    pre_metrics = out / "pretrained_metrics.json"
    pre_plots = out / "plots_pretrained"
    pre_roll = out / "rollout_pretrained.h5"
    from .checkpoint import pretrained_seeds

    seeds = [a for name in pretrained_seeds() for a in ("--ckpt", name)]
    times["pretrained"] = _run("pretrained", [py, "-m", "surrogate", "evaluate", *seeds,
                                              "--sweep", str(_cfg(PRETRAINED_SWEEP)), "--split", "test",
                                              "--out", str(pre_metrics), "--plots", str(pre_plots),
                                              "--device", device, "--rollout-out", str(pre_roll)],
                               logs / "pretrained.log")
    gif = out / "rollout_pretrained.gif"
    _run("render", [py, "-m", "torchsph", "render", str(pre_roll), "--out", str(gif), "--color", "alpha",
                    "--max-frames", "40"], logs / "render_pretrained.log")

    # 6. the report
    report = out / "report.md"
    report.write_text(_report(out, json.loads(metrics.read_text()), plots, json.loads(pre_metrics.read_text()),
                              pre_plots, times))
    print(f"report: {report}")
    return report


from .checkpoint import PRETRAINED_SWEEP  # noqa: E402  (the shipped checkpoint's own sweep)


def _plots(out: Path, plots: Path) -> list[str]:
    pngs = sorted(p.name for p in plots.glob("*.png")) if plots.exists() else []
    return [f"![{p}]({plots.relative_to(out)}/{p})" for p in pngs]


def _report(out: Path, m: dict, plots: Path, pre: dict, pre_plots: Path, times: dict) -> str:
    from .report import format_table

    lines = ["# torchsph main job — report", "",
             "Solver scene (`ours`, polymer-rich column collapsing into water), coloured by polymer fraction α "
             "and by the effective viscosity η_s:", "",
             "![alpha](mixing_2d_alpha.png) ![viscosity](mixing_2d_viscosity.png)", "",
             "Animation: [mixing_2d_alpha.gif](mixing_2d_alpha.gif)", "",
             "## The shipped pretrained surrogate on fresh solver rollouts", "",
             f"Checkpoint(s) {', '.join(f'`{c}`' for c in pre.get('checkpoints') or [pre['checkpoint']])} (training "
             "seeds of one model, trained by the commands in `configs/surrogate/pretrained_2d.yaml`; intervals: "
             "bootstrap over the scenes with the seeds nested), "
             f"evaluated on the {pre['groups']['all']['num_trajectories']} test scenes of `{PRETRAINED_SWEEP}`, each "
             "re-run now with the solver (never seen in training; the held-out ones come from bands removed "
             "from training: see the sweep file and the band groups below). Each metric sits next to the trivial "
             "baselines of the same rollouts (constant velocity, free fall, α unchanged); skill = 1 − surrogate / "
             "best baseline. `mse_fluid*` are ours (fluid particles, |Δx|² summed over axes), `mse_lb*` "
             "LagrangeBench's (the trajectory's rows and axes).", "",
             format_table(pre), "",
             "Rollout of the pretrained surrogate: [rollout_pretrained.gif](rollout_pretrained.gif)", ""]
    lines += _lagrangebench_section()
    lines += _plots(out, pre_plots) + [""]
    lines += ["## The smoke fit on the smoke dataset (test split)", "",
              "The smoke surrogate is tiny and trained for a few hundred steps on 4 trajectories: these figures "
              "check the training pipeline, not the model; compare its skills with the pretrained model's above.", "",
              format_table(m), ""]
    lines += _plots(out, plots) + [""]
    if times:
        lines += ["## Wall time per stage (s)", "", "| stage | s |", "| --- | --- |"]
        lines += [f"| {k} | {v:.0f} |" for k, v in times.items()] + [""]
    return "\n".join(lines)


def _lagrangebench_section() -> list[str]:
    """LagrangeBench's own GNS on the shipped checkpoint's data (stored by ``python -m surrogate.study --ship``)."""
    from importlib import resources

    from .checkpoint import LAGRANGEBENCH_REFERENCE

    p = Path(str(resources.files("surrogate") / "data" / LAGRANGEBENCH_REFERENCE))
    head = ["## LagrangeBench's GNS on the same data (stored reference)", ""]
    if not p.is_file():
        return head + ["Not measured for the shipped checkpoint yet (`python -m surrogate.study --stages "
                       "lagrangebench,ship --ship`; docs/surrogate_frontier.md).", ""]
    from .lagrangebench_ref import table

    ref = json.loads(p.read_text())
    run = ref.get("lb_run") or {}
    return head + [f"LagrangeBench {run.get('lagrangebench')} GNS, {run.get('steps')} training steps, scored by the "
                   f"same code as ours on the stored test split ({ref.get('trajectories')} trajectories). Its inputs "
                   "are positions only: no phase fractions, no material parameters.", "", table(ref), ""]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="surrogate pipeline", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch threads per stage on CPU (default 1)")
    p.add_argument("--fit-steps", type=int, default=None, help="override the smoke training steps")
    a = p.parse_args(argv)
    try:
        run_pipeline(Path(a.out), a.device, a.threads, a.fit_steps)
    except (RuntimeError, FileNotFoundError) as e:
        print(f"surrogate pipeline: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
