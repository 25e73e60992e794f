"""Safe checkpoint loading: never unpickle arbitrary objects from a checkpoint file.

A Lightning ``.ckpt`` is a pickle. ``torch.load(..., weights_only=False)`` runs whatever the
pickle asks for, so opening a checkpoint someone shared could run code on this machine. Every
checkpoint the surrogate opens goes through :func:`load_checkpoint_dict`, which loads with
``weights_only=True``: only tensors, containers, numbers, strings and the types listed in
:data:`SAFE_GLOBALS` may appear. A checkpoint that needs anything else is refused with a
one-line :class:`SurrogateError` naming the type.

What our checkpoints hold (checked on checkpoints written by ``surrogate fit``): tensors,
dicts, lists, numbers and strings — the hyperparameters are plain values and ``dataset_info``
is a dict — so :data:`SAFE_GLOBALS` is empty. Add a type there only with a test showing that a
checkpoint written by ``surrogate fit`` needs it.
"""
from __future__ import annotations

import pickle
import re
from pathlib import Path
from typing import Any

import torch

from .errors import SurrogateError

__all__ = ["SAFE_GLOBALS", "load_checkpoint_dict", "strip_checkpoint", "pretrained_path",
           "resolve_checkpoint_path", "pretrained_seeds", "PRETRAINED_NAME", "PRETRAINED_SWEEP",
           "LAGRANGEBENCH_REFERENCE"]

#: Types (beyond tensors and plain containers) a checkpoint may contain; see the module docstring.
SAFE_GLOBALS: tuple = ()

_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")

#: ``--ckpt pretrained`` names the shipped checkpoint (package data, under 5 MB; trained by the
#: commands in ``configs/surrogate/pretrained_2d.yaml`` on :data:`PRETRAINED_SWEEP`).
PRETRAINED_NAME = "pretrained"
PRETRAINED_FILE = "pretrained_2d.ckpt"
#: The sweep the shipped checkpoint was trained on (its test split is what ``make demo`` evaluates). The
#: checkpoint shipped now predates issue 22 (pair-flux α head): its sweep is ``pretrained_2d_sweep_v1.yaml``
#: until it is retrained on ``pretrained_2d_sweep.yaml`` (held-out bands, a density-contrast family).
PRETRAINED_SWEEP = "configs/surrogate/pretrained_2d_sweep_v1.yaml"
#: LagrangeBench's GNS on the shipped checkpoint's data (:mod:`surrogate.lagrangebench_ref`), package data
#: written by ``python -m surrogate.study --ship``; ``make demo`` shows it when present.
LAGRANGEBENCH_REFERENCE = "lagrangebench_reference.json"


def pretrained_path() -> Path:
    """Path of the shipped checkpoint inside the installed ``surrogate`` package."""
    from importlib import resources

    return Path(str(resources.files("surrogate") / "data" / PRETRAINED_FILE))


def pretrained_seeds() -> list:
    """The names of the shipped checkpoints: ``pretrained`` and, where shipped, the other training seeds of
    the same model (``pretrained_seed1`` … → ``surrogate/data/pretrained_2d_seed1.ckpt`` …)."""
    base = pretrained_path()
    extra = sorted(base.parent.glob(base.stem + "_seed*.ckpt"), key=lambda p: int(p.stem.rsplit("seed", 1)[1]))
    return [PRETRAINED_NAME] + [f"{PRETRAINED_NAME}_seed{p.stem.rsplit('seed', 1)[1]}" for p in extra]


def resolve_checkpoint_path(path) -> Path:
    """``path``, or a shipped checkpoint for the names ``pretrained`` and ``pretrained_seedN`` (when no such
    file exists)."""
    p = Path(path)
    if p.exists():
        return p
    if str(path) == PRETRAINED_NAME:
        return pretrained_path()
    if str(path).startswith(PRETRAINED_NAME + "_seed") and str(path).rsplit("seed", 1)[1].isdigit():
        base = pretrained_path()
        return base.with_name(f"{base.stem}_seed{str(path).rsplit('seed', 1)[1]}.ckpt")
    return p


def load_checkpoint_dict(path, map_location="cpu") -> dict[str, Any]:
    """The checkpoint at ``path`` as a dict, loaded with ``weights_only=True``.

    Raises:
        SurrogateError: one line, if the file is missing, unreadable, not a checkpoint dict, or
            needs a type that is not allow-listed (the message names the type).
    """
    path = resolve_checkpoint_path(path)
    if not path.is_file():
        raise SurrogateError(f"checkpoint {str(path)!r} does not exist")
    try:
        with torch.serialization.safe_globals(list(SAFE_GLOBALS)):
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        found = _GLOBAL.search(str(exc))
        if found is None:
            raise SurrogateError(f"cannot load checkpoint {str(path)!r}: not a torch checkpoint file") from None
        what = found.group(1)
        raise SurrogateError(f"checkpoint {str(path)!r} refused: it needs {what}, which safe loading "
                             f"(weights_only=True) does not allow; only load checkpoints you trust the "
                             f"origin of, and only after adding the type to surrogate.checkpoint.SAFE_GLOBALS"
                             ) from None
    except Exception as exc:  # noqa: BLE001 - any other failure is a bad file for the user
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SurrogateError(f"cannot load checkpoint {str(path)!r}: {msg[:200]}") from None
    if not isinstance(ckpt, dict):
        raise SurrogateError(f"checkpoint {str(path)!r} is not a Lightning checkpoint (a {type(ckpt).__name__})")
    return ckpt


#: What :func:`strip_checkpoint` keeps: enough to run the model (``surrogate.evaluate.load_checkpoint``)
#: and to say where it came from; optimiser and loop states are dropped.
KEEP_KEYS = ("state_dict", "hyper_parameters", "global_step", "epoch", "pytorch-lightning_version")


def strip_checkpoint(src, dst, note: str = "") -> dict:
    """Write ``src`` (a checkpoint written by ``surrogate fit``, loaded safely) to ``dst`` with only
    :data:`KEEP_KEYS` (plus ``note`` under ``"provenance"``): an inference checkpoint several times
    smaller, for shipping."""
    ck = load_checkpoint_dict(src)
    out = {k: ck[k] for k in KEEP_KEYS if k in ck}
    if "state_dict" not in out or "hyper_parameters" not in out:
        raise SurrogateError(f"checkpoint {str(src)!r} has no state_dict/hyper_parameters")
    out["provenance"] = {"source": Path(src).name, "note": str(note)}
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, dst)
    return out


def _main(argv=None) -> int:
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m surrogate.checkpoint",
                                description="strip a training checkpoint to an inference one")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("strip")
    s.add_argument("src")
    s.add_argument("dst")
    s.add_argument("--note", default="")
    a = p.parse_args(argv)
    try:
        strip_checkpoint(a.src, a.dst, a.note)
    except SurrogateError as exc:
        print(f"surrogate: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.dst} ({Path(a.dst).stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
