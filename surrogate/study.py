"""``python -m surrogate.study [configs/surrogate/study.yaml]``: every run behind
``docs/surrogate_frontier.md`` and the page itself, by one command (issue 22 item 7).

Stages, per model of the study file (each skipped when its output exists; a killed run resumes):

1. ``data``: ``datagen generate SWEEP --out OUT/data/<sweep>`` (datagen resumes a killed run itself);
   a model's ``sweep_set`` (scene overrides, e.g. ``frame_dt=0.04``) gives it a derived sweep file
   ``OUT/sweeps/<model>.yaml`` used for its data and its evaluation alike;
2. ``fit``: ``surrogate fit --config CONFIG --data.root … --seed_everything S`` per seed into
   ``OUT/fit/<model>/seed<S>`` (``--ckpt_path last`` when a killed fit left a checkpoint; ``done.json``
   names the best checkpoint once the fit has ended);
3. ``evaluate``: ``surrogate evaluate --ckpt <seed 0> --ckpt <seed 1> … --sweep SWEEP`` (fresh solver
   rollouts of the test split, intervals over scenes with seeds nested, bands, counterfactual swaps, speed
   with interleaved repeats) → ``OUT/eval/<model>.json``;
4. ``lagrangebench`` (models with a ``lagrangebench`` entry): LagrangeBench 0.2.0's own GNS trained on the
   same dataset for the same number of steps through ``benchmarks/validation/lagrangebench_roundtrip.sh``
   (its own JAX venv) → ``OUT/lagrangebench/<model>/``; then its test rollouts and ours on the stored test
   split scored by the same code (:mod:`surrogate.lagrangebench_ref`) → ``OUT/eval/<model>_lb.json``;
5. ``ship`` (only with ``--ship``): seed 0's best checkpoint stripped to the model's ``ship`` path;
6. ``doc``: the page, from the stored results only (:mod:`surrogate.frontier_doc`).

``--only doc`` rewrites the page from what is stored; ``--stages a,b`` and ``--models m1,m2`` select.
Every stage runs as its own process (the commands a user types), logging to ``OUT/logs/``.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import yaml

__all__ = ["main", "load_study", "STAGES"]

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("data", "fit", "evaluate", "lagrangebench", "ship", "doc")


class StudyError(Exception):
    pass


def load_study(path) -> dict:
    """The study file, checked (one-line StudyError)."""
    p = Path(path)
    try:
        raw = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise StudyError(f"{p}: {' '.join(str(exc).split())[:200]}") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("models"), list) or not raw["models"]:
        raise StudyError(f"{p}: expected a mapping with a non-empty 'models' list")
    allowed = {"name", "label", "sweep", "sweep_set", "config", "seeds", "fit_args", "ship", "counterfactual",
               "counterfactual_scenes", "lagrangebench"}
    names = set()
    for i, m in enumerate(raw["models"]):
        if not isinstance(m, dict) or not {"name", "sweep", "config"} <= set(m):
            raise StudyError(f"{p}: models[{i}] needs name, sweep and config")
        extra = set(m) - allowed
        if extra:
            raise StudyError(f"{p}: models[{i}].{sorted(extra)[0]}: unknown key; allowed: {', '.join(sorted(allowed))}")
        if m["name"] in names:
            raise StudyError(f"{p}: model {m['name']!r} given twice")
        names.add(m["name"])
        m.setdefault("seeds", [0])
        m.setdefault("label", m["name"])
    raw.setdefault("out", "runs/study")
    raw.setdefault("doc", "docs/surrogate_frontier.md")
    raw.setdefault("threads", 1)
    raw.setdefault("evaluate", {})
    return raw


class Study:
    def __init__(self, cfg: dict, source: str):
        self.cfg, self.source = cfg, source
        self.out = Path(cfg["out"])
        self.logs = self.out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.py = sys.executable
        t = str(cfg["threads"])
        self.env = dict(os.environ, OMP_NUM_THREADS=t, OMP_WAIT_POLICY="PASSIVE",
                        PYTHONPATH=str(ROOT) + (os.pathsep + os.environ["PYTHONPATH"]
                                                if os.environ.get("PYTHONPATH") else ""))

    # ------------------------------------------------------------------ running
    def run(self, stage: str, name: str, cmd: list, env: dict | None = None) -> float:
        log = self.logs / f"{stage}-{name}.log"
        print(f"[{stage} {name}] {' '.join(shlex.quote(str(c)) for c in cmd)}  (log {log})", flush=True)
        t0 = time.perf_counter()
        with open(log, "a") as fh:
            fh.write(f"\n== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(map(str, cmd))}\n")
            fh.flush()
            r = subprocess.run([str(c) for c in cmd], stdout=fh, stderr=subprocess.STDOUT, env=env or self.env,
                               cwd=ROOT)
        dt = time.perf_counter() - t0
        if r.returncode != 0:
            tail = log.read_text().strip().splitlines()[-1:] or ["(no output)"]
            raise StudyError(f"{stage} {name} failed (exit {r.returncode}): {tail[0][:300]} — log {log}")
        print(f"[{stage} {name}] done in {dt:.0f} s", flush=True)
        return dt

    # ------------------------------------------------------------------ paths
    def sweep_of(self, m: dict) -> Path:
        """The model's sweep file (a derived one when it has scene overrides)."""
        src = ROOT / m["sweep"]
        if not m.get("sweep_set"):
            return src
        raw = yaml.safe_load(src.read_text())
        fams = raw.get("families") or [raw]
        for f in fams:
            f["set"] = list(f.get("set") or []) + list(m["sweep_set"])
        dst = self.out / "sweeps" / f"{m['name']}.yaml"
        dst.parent.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(raw, sort_keys=False)
        if not dst.exists() or dst.read_text() != text:
            dst.write_text(text)
        return dst

    def data_of(self, m: dict) -> Path:
        key = Path(m["sweep"]).stem + ("" if not m.get("sweep_set") else "_" + m["name"])
        return self.out / "data" / key

    def fit_dir(self, m: dict, seed) -> Path:
        return self.out / "fit" / m["name"] / f"seed{seed}"

    def eval_json(self, m: dict, suffix: str = "") -> Path:
        return self.out / "eval" / f"{m['name']}{suffix}.json"

    def best(self, m: dict, seed) -> Path:
        done = self.fit_dir(m, seed) / "done.json"
        if not done.exists():
            raise StudyError(f"model {m['name']} seed {seed} is not fitted yet (stage fit)")
        return Path(json.loads(done.read_text())["best"])

    # ------------------------------------------------------------------ stages
    def data(self, m: dict):
        d = self.data_of(m)
        if (d / "metadata.json").exists() and json.loads((d / "manifest.json").read_text()).get("complete"):
            return
        self.run("data", m["name"], [self.py, "-m", "datagen", "generate", self.sweep_of(m), "--out", d, "--quiet",
                                     "--threads", str(self.cfg["threads"])])

    def fit(self, m: dict):
        for s in m["seeds"]:
            d = self.fit_dir(m, s)
            if (d / "done.json").exists():
                continue
            ck = d / "checkpoints"
            cmd = [self.py, "-m", "surrogate", "fit", "--config", ROOT / m["config"], "--data.root", self.data_of(m),
                   "--seed_everything", str(s), "--trainer.default_root_dir", d,
                   "--trainer.logger.init_args.save_dir", d, "--checkpoint.dirpath", ck] + list(m.get("fit_args") or [])
            if (ck / "last.ckpt").exists():
                cmd += ["--ckpt_path", ck / "last.ckpt"]
            self.run("fit", f"{m['name']}-seed{s}", cmd)
            bests = sorted(ck.glob("best-*.ckpt"), key=lambda p: p.stat().st_mtime)
            if not bests:
                raise StudyError(f"fit {m['name']} seed {s}: no best-*.ckpt in {ck}")
            (d / "done.json").write_text(json.dumps({"best": str(bests[-1]), "seed": s}, indent=2))

    def evaluate(self, m: dict):
        out = self.eval_json(m)
        if out.exists():
            return
        e = self.cfg["evaluate"]
        cmd = [self.py, "-m", "surrogate", "evaluate"]
        for s in m["seeds"]:
            cmd += ["--ckpt", self.best(m, s)]
        cmd += ["--sweep", self.sweep_of(m), "--split", "test", "--out", out, "--plots",
                self.out / "eval" / f"{m['name']}_plots"]
        for k in ("speed_scenes", "speed_repeats", "speed_frames", "sinkhorn_stride", "resamples"):
            if k in e:
                cmd += [f"--{k.replace('_', '-')}", str(e[k])]
        for c in m.get("counterfactual") or []:
            cmd += ["--counterfactual", c]
        if m.get("counterfactual_scenes"):
            cmd += ["--counterfactual-scenes", str(m["counterfactual_scenes"])]
        self.run("evaluate", m["name"], cmd)

    def lagrangebench(self, m: dict):
        lb = m.get("lagrangebench")
        if not lb:
            return
        d = self.out / "lagrangebench" / m["name"]
        if not (d / "lb_metrics.json").exists():
            steps = fit_steps(ROOT / m["config"], m.get("fit_args"))
            env = dict(self.env, LB_DATA=str(self.data_of(m).resolve()), LB_OUT=str(d.resolve()),
                       LB_LATENT=str(lb.get("latent", 64)), LB_MP_STEPS=str(lb.get("mp_steps", 6)),
                       LB_MLP_LAYERS=str(lb.get("mlp_layers", 1)), LB_ROLLOUT_STEPS="-1",
                       TORCHSPH_PY=self.py)
            self.run("lagrangebench", m["name"], ["bash", ROOT / "benchmarks/validation/lagrangebench_roundtrip.sh",
                                                  str(steps)], env=env)
        out = self.eval_json(m, "_lb")
        if not out.exists():
            cmd = [self.py, "-m", "surrogate.lagrangebench_ref", "--data", self.data_of(m), "--rollouts", d,
                   "--out", out]
            for s in m["seeds"]:
                cmd += ["--ckpt", self.best(m, s)]
            self.run("lagrangebench", f"{m['name']}-compare", cmd)

    def ship(self, m: dict):
        """Every seed's best checkpoint stripped: seed 0 to the model's ``ship`` path, the others next to it
        (``<stem>_seed<S>.ckpt``, ``--ckpt pretrained_seed<S>``); the LagrangeBench comparison beside them."""
        if not m.get("ship"):
            return
        dst = ROOT / m["ship"]
        for i, seed in enumerate(m["seeds"]):
            to = dst if i == 0 else dst.with_name(f"{dst.stem}_seed{seed}.ckpt")
            self.run("ship", f"{m['name']}-seed{seed}", [self.py, "-m", "surrogate.checkpoint", "strip",
                                                         self.best(m, seed), to, "--note",
                                                         f"surrogate.study {self.source}: model {m['name']}, seed {seed}"])
        from .checkpoint import PRETRAINED_SWEEP

        if Path(m["sweep"]) != Path(PRETRAINED_SWEEP):
            print(f"[ship {m['name']}] note: surrogate.checkpoint.PRETRAINED_SWEEP is {PRETRAINED_SWEEP}, this "
                  f"model's sweep {m['sweep']}: point it there so make demo evaluates the shipped model on its "
                  "own test scenes", flush=True)
        lb = self.eval_json(m, "_lb")
        if lb.exists():
            from .checkpoint import LAGRANGEBENCH_REFERENCE

            res = json.loads(lb.read_text())
            res.pop("per_trajectory", None)
            (dst.parent / LAGRANGEBENCH_REFERENCE).write_text(json.dumps(res, indent=1))

    def doc(self):
        from .frontier_doc import write_doc

        path = write_doc(self.cfg, self.source, ROOT / self.cfg["doc"], self.out)
        print(f"[doc] wrote {path}")


def fit_steps(config: Path, fit_args) -> int:
    """trainer.max_steps of a fit config, with ``--trainer.max_steps N`` in ``fit_args`` taking precedence."""
    args = list(fit_args or [])
    if "--trainer.max_steps" in args:
        return int(args[args.index("--trainer.max_steps") + 1])
    return int(yaml.safe_load(Path(config).read_text())["trainer"]["max_steps"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m surrogate.study", description=__doc__.split("\n\n")[0])
    p.add_argument("study", nargs="?", default=str(ROOT / "configs/surrogate/study.yaml"))
    p.add_argument("--stages", default=None, help=f"comma-separated subset of {','.join(STAGES)} (default: all "
                                                  f"but ship)")
    p.add_argument("--only", default=None, help="one stage only (e.g. doc)")
    p.add_argument("--models", default=None, help="comma-separated model names (default: all)")
    p.add_argument("--ship", action="store_true", help="also strip seed 0's best checkpoint to the model's ship path")
    p.add_argument("--out", default=None, help="override the study's out folder")
    a = p.parse_args(argv)
    try:
        cfg = load_study(a.study)
        if a.out:
            cfg["out"] = a.out
        stages = ([a.only] if a.only else a.stages.split(",") if a.stages else [s for s in STAGES if s != "ship"])
        if a.ship and "ship" not in stages:
            stages.insert(stages.index("doc") if "doc" in stages else len(stages), "ship")
        bad = [s for s in stages if s not in STAGES]
        if bad:
            raise StudyError(f"unknown stage {bad[0]!r}; stages: {', '.join(STAGES)}")
        models = cfg["models"]
        if a.models:
            want = a.models.split(",")
            unknown = [w for w in want if w not in {m["name"] for m in models}]
            if unknown:
                raise StudyError(f"unknown model {unknown[0]!r}")
            models = [m for m in models if m["name"] in want]
        st = Study(cfg, str(a.study))
        for stage in stages:
            if stage == "doc":
                st.doc()
                continue
            for m in models:
                getattr(st, stage)(m)
    except StudyError as exc:
        print(f"surrogate study: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
