"""The ``surrogate`` command.

* ``surrogate fit|validate|test|predict --config configs/surrogate/X.yaml --data.root DIR
  [--trainer.* …]`` — Lightning's own :class:`~lightning.pytorch.cli.LightningCLI` (devices,
  strategy=ddp, loggers, checkpoints, ``--ckpt_path`` to resume, ``--print_config``);
  the dataset facts reach the model once, through ``link_arguments`` from ``data`` to
  ``model.dataset_info``. A :class:`ModelCheckpoint` on ``val/rollout_mse`` is configured under
  ``--checkpoint.*`` (``save_last`` too).
* ``surrogate rollout --ckpt C --data DIR [--split test] --out R.h5``
* ``surrogate evaluate --ckpt C --data DIR --out M.json [--plots DIR] [--rollout-out R.h5]``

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
                   description="roll a checkpoint out on a dataset split" if cmd == "rollout"
                   else "roll out the test split and compare with the solver")
    p.add_argument("--ckpt", required=True, help="checkpoint (.ckpt) written by surrogate fit")
    p.add_argument("--data", required=True, help="dataset directory (datagen generate output)")
    p.add_argument("--split", default="test", choices=("train", "valid", "test"))
    p.add_argument("--out", required=True,
                   help="output trajectory .h5" if cmd == "rollout" else "metrics .json")
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-steps", type=int, default=None,
                   help="predicted frames per trajectory (default: as many as the data has)")
    if cmd == "rollout":
        p.add_argument("--trajectories", default=None,
                       help="comma-separated trajectory indices (default: all)")
    else:
        p.add_argument("--plots", default=None, help="plot directory (default: next to --out)")
        p.add_argument("--rollout-out", default=None, help="also write the rollouts here")
        p.add_argument("--solver-timing", default="auto", choices=("auto", "api", "attr", "none"),
                       help="auto: re-run the solver via torchsph.api if importable, else use "
                            "the trajectory attr solver_s_per_frame recorded by datagen")
        p.add_argument("--solver-t-end", type=float, default=None,
                       help="simulated time of the solver re-run (default: 20 frame intervals)")
        p.add_argument("--solver-scenes", type=int, default=2,
                       help="re-run the solver on this many test scenes (others use the attr)")
    a = p.parse_args(argv[1:])
    from .evaluate import evaluate, run_rollout

    if cmd == "rollout":
        sel = None
        if a.trajectories:
            try:
                sel = [int(s) for s in a.trajectories.split(",")]
            except ValueError:
                raise SurrogateError(f"--trajectories must be integers, got {a.trajectories!r}")
        run_rollout(a.ckpt, a.data, a.out, a.split, a.device, a.num_steps, sel)
    else:
        evaluate(a.ckpt, a.data, a.out, a.split, a.device, a.plots, a.solver_timing,
                 a.solver_t_end, a.solver_scenes, a.num_steps, a.rollout_out)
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
