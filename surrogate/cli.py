"""The ``surrogate`` command.

* ``surrogate fit|validate|test|predict --config configs/surrogate/X.yaml --data.root DIR
  [--trainer.* …]`` — Lightning's own :class:`~lightning.pytorch.cli.LightningCLI` (devices,
  strategy=ddp, loggers, checkpoints, ``--ckpt_path`` to resume, ``--print_config``);
  the dataset facts reach the model once, through ``link_arguments`` from ``data`` to
  ``model.dataset_info``. A :class:`ModelCheckpoint` on ``val/rollout_mse`` is configured under
  ``--checkpoint.*`` (``save_last`` too).
* ``surrogate rollout --ckpt C --data DIR [--split test] --out R.h5``
* ``surrogate rollout --ckpt C --scene SCENE.yaml --out R.h5 [--compare]`` (:mod:`surrogate.scene`)
* ``surrogate evaluate --ckpt C [--ckpt C2 …] (--data DIR | --sweep SWEEP.yaml) --out M.json [--plots DIR]
  [--rollout-out R.h5] [--speed-scenes N --speed-frames F --speed-batch B --speed-repeats R]
  [--counterfactual eta0=2:8 …]`` (:mod:`surrogate.evaluate`; speed under :mod:`surrogate.protocol`,
  intervals :mod:`surrogate.uncertainty`, swaps :mod:`surrogate.counterfactual`)

Bad input (not a dataset, incompatible checkpoint, empty split, unknown config key) ends
with one line ``surrogate: error: …`` on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import sys
from typing import Optional

from .errors import SurrogateError

OWN_COMMANDS = ("rollout", "evaluate")


def _one_line(text: str, limit: int = 400) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _surrogate_error_in_chain(exc: BaseException) -> Optional[SurrogateError]:
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, SurrogateError):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _make_cli_class():
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.cli import LightningCLI

    class SurrogateCLI(LightningCLI):
        """LightningCLI with the data → model link and a rollout-error checkpoint."""

        def add_arguments_to_parser(self, parser):
            parser.link_arguments("data.dataset_info", "model.dataset_info",
                                  apply_on="instantiate")
            parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
            parser.set_defaults({"checkpoint.monitor": "val/rollout_mse",
                                 "checkpoint.mode": "min", "checkpoint.save_last": True,
                                 "checkpoint.filename": "best-{step}"})

        def parse_arguments(self, parser, args):
            buf = io.StringIO()
            try:
                with contextlib.redirect_stderr(buf):
                    super().parse_arguments(parser, args)
            except SystemExit as exc:
                text = buf.getvalue()
                if exc.code in (0, None):
                    sys.stderr.write(text)
                    raise
                msg = text.split("error:", 1)[1] if "error:" in text else text
                raise SurrogateError(_one_line(msg) or "invalid arguments") from None
            sys.stderr.write(buf.getvalue())
            _precheck(self.config)

    return SurrogateCLI


STAGE_SPLITS = {"fit": ("train", "valid"), "validate": ("valid",), "test": ("test",),
                "predict": ()}


def _precheck(config) -> None:
    """Check data root, needed splits and a resumed checkpoint before Lightning starts.

    The DataModule and the module check the same things again; doing it here first keeps
    the error the only line on stderr (Lightning logs seeds and devices before ``setup``).
    """
    from .data import SPLITS, TrajectoryFile, load_metadata
    from .module import check_compatible

    sub = config.get("subcommand")
    cfg = config.get(sub) if sub else config
    if cfg is None:
        return
    if "weights_only" in cfg:  # Lightning's own restore path loads safely too, whatever was asked
        if cfg.get("weights_only") is False:
            raise SurrogateError("--weights_only false is refused: checkpoints are always loaded with "
                                 "weights_only=True (a checkpoint must not be able to run code)")
        cfg["weights_only"] = True
    if cfg.get("data") is None:
        return
    data = cfg["data"]
    root = data.get("root") if hasattr(data, "get") else None
    if root is None and hasattr(data, "init_args"):
        root = data.init_args.get("root")
    if root is None:
        return
    meta = load_metadata(root)
    from pathlib import Path

    for split in STAGE_SPLITS.get(sub, SPLITS):
        if len(TrajectoryFile(Path(root) / f"{split}.h5", meta["param_names"])) == 0:
            raise SurrogateError(f"split {split!r} of {str(root)!r} holds no trajectories")
    ckpt = cfg.get("ckpt_path")
    if ckpt and ckpt not in ("last", "best", "hpc", "registry"):
        from .checkpoint import load_checkpoint_dict

        hp = load_checkpoint_dict(ckpt).get("hyper_parameters", {})  # safe: weights_only=True
        trained = hp.get("dataset_info")
        if trained:
            history = data.get("history") if hasattr(data, "get") else None
            check_compatible(trained, {"dim": int(meta["dim"]),
                                       "num_phases": int(meta["num_phases"]),
                                       "param_names": list(meta["param_names"]),
                                       "history": history})


class _ArgParser(argparse.ArgumentParser):
    def error(self, message):
        raise SurrogateError(f"{self.prog}: {message}")


def _own_command(argv: list[str]) -> int:
    cmd = argv[0]
    p = _ArgParser(prog=f"surrogate {cmd}",
                   description="roll a checkpoint out on a dataset split or on a scene of yours"
                   if cmd == "rollout" else
                   "roll out, compare with the solver and trivial baselines, time both sides")
    if cmd == "rollout":
        p.add_argument("--ckpt", required=True, help="checkpoint (.ckpt) written by surrogate fit")
    else:
        p.add_argument("--ckpt", required=True, action="append",
                       help="checkpoint (.ckpt) written by surrogate fit; repeat it for the training seeds of "
                            "one model (intervals: bootstrap over scenes with the seeds nested)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="dataset directory (datagen generate output)")
    if cmd == "rollout":
        src.add_argument("--scene", help="a scene YAML (torchsph run format): the solver builds the "
                                         "input window, the surrogate rolls out to t_end")
    else:
        src.add_argument("--sweep", help="a datagen sweep YAML: evaluate on fresh solver rollouts "
                                         "of its --split scenes")
    p.add_argument("--split", default="test", choices=("train", "valid", "test"))
    p.add_argument("--out", required=True,
                   help="output trajectory .h5" if cmd == "rollout" else "metrics .json")
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-steps", type=int, default=None,
                   help="predicted frames per trajectory (default: as many as the data has)")
    p.add_argument("--sinkhorn-stride", type=int, default=1,
                   help="LagrangeBench Sinkhorn on predicted frames 0::N (1: LagrangeBench's "
                        "inference default; 0: skip it)")
    if cmd == "rollout":
        p.add_argument("--trajectories", default=None,
                       help="with --data: comma-separated trajectory indices (default: all)")
        p.add_argument("--compare", action="store_true",
                       help="with --scene: also run the solver; print metrics, baselines, speed")
        p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="with --scene: scene overrides, as torchsph run --set")
        p.add_argument("--speed-batch", type=int, default=1,
                       help="with --compare: also time B copies of the scene as one batch")
        p.add_argument("--metrics-out", default=None, help="with --scene: verdict/metrics JSON")
    else:
        p.add_argument("--plots", default=None, help="plot directory (default: next to --out)")
        p.add_argument("--rollout-out", default=None, help="also write the rollouts here")
        p.add_argument("--num-scenes", type=int, default=None,
                       help="with --sweep: the first N scenes of the split (default: all)")
        p.add_argument("--speed-scenes", type=int, default=2,
                       help="scenes timed one at a time under the speed protocol (solver re-run "
                            "for each; 0: no speed figures)")
        p.add_argument("--speed-frames", type=int, default=20,
                       help="output frames timed on both sides, after the input window")
        p.add_argument("--speed-batch", type=int, default=None,
                       help="scenes in the timed batch (default: the dataset's datagen batch size)")
        p.add_argument("--speed-repeats", type=int, default=5,
                       help="interleaved timings of each side; the medians are reported with their range")
        p.add_argument("--alpha-contrast", type=float, default=0.3,
                       help="mixing scenes (chosen before any error is seen): initial alpha contrast "
                            "(max - min over the fluid) >= this")
        p.add_argument("--alpha-rate-threshold", type=float, default=1e-3,
                       help="alpha-active frames: the solver's own mean |alpha(t) - alpha(t-1)| >= this")
        p.add_argument("--resamples", type=int, default=2000,
                       help="bootstrap resamples of the 90 %% intervals (scenes, seeds nested)")
        p.add_argument("--counterfactual", action="append", default=[], metavar="NAME=A:B[,NAME=A:B]",
                       help="a counterfactual swap (e.g. eta0=2:8): the solver and the surrogate run each "
                            "scene with the parameter at A and at B; repeatable")
        p.add_argument("--counterfactual-scenes", type=int, default=8,
                       help="scenes of each counterfactual swap (the first N)")
        p.add_argument("--alpha-threshold", type=float, default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv[1:])
    if getattr(a, "alpha_threshold", None) is not None:
        raise SurrogateError("--alpha-threshold was removed (issue 22: it selected frames by the 'alpha "
                             "unchanged' baseline's own error); use --alpha-contrast (mixing scenes chosen "
                             "in advance) or --alpha-rate-threshold (the solver's |alpha(t) - alpha(t-1)|)")
    from .evaluate import evaluate, run_rollout

    if cmd == "rollout":
        if a.scene:
            if a.trajectories:
                raise SurrogateError("--trajectories goes with --data, not --scene")
            from .scene import rollout_scene

            rollout_scene(a.ckpt, a.scene, a.out, a.compare, a.device, a.overrides, a.speed_batch,
                          a.metrics_out, a.sinkhorn_stride)
            return 0
        if a.compare or a.overrides or a.metrics_out:
            raise SurrogateError("--compare, --set and --metrics-out go with --scene")
        sel = None
        if a.trajectories:
            try:
                sel = [int(s) for s in a.trajectories.split(",")]
            except ValueError:
                raise SurrogateError(f"--trajectories must be integers, got {a.trajectories!r}")
        run_rollout(a.ckpt, a.data, a.out, a.split, a.device, a.num_steps, sel)
    else:
        evaluate(a.ckpt, a.data, a.out, a.split, a.device, a.plots, a.num_steps, a.rollout_out,
                 sweep=a.sweep, num_scenes=a.num_scenes, speed_scenes=a.speed_scenes,
                 speed_frames=a.speed_frames, speed_batch=a.speed_batch,
                 sinkhorn_stride=a.sinkhorn_stride, alpha_contrast=a.alpha_contrast,
                 alpha_rate_threshold=a.alpha_rate_threshold, resamples=a.resamples,
                 speed_repeats=a.speed_repeats, counterfactuals=a.counterfactual,
                 counterfactual_scenes=a.counterfactual_scenes)
    return 0


def main(argv: Optional[list[str]] = None) -> int:
    argv0 = sys.argv[1:] if argv is None else argv
    if argv0 and argv0[0] == "pipeline":
        from .pipeline import main as pipeline_main

        return pipeline_main(argv0[1:])
    cli_args = None if argv is None else list(argv)   # None: LightningCLI reads sys.argv
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if argv and argv[0] in OWN_COMMANDS:
            return _own_command(argv)
        from .data import SurrogateDataModule
        from .module import SurrogateModule

        _make_cli_class()(SurrogateModule, SurrogateDataModule, args=cli_args,
                          save_config_kwargs={"overwrite": True})
        return 0
    except SurrogateError as exc:
        print(f"surrogate: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001
        inner = _surrogate_error_in_chain(exc)
        if inner is None:
            raise
        print(f"surrogate: error: {inner}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
