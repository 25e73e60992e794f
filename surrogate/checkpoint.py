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

__all__ = ["SAFE_GLOBALS", "load_checkpoint_dict"]

#: Types (beyond tensors and plain containers) a checkpoint may contain; see the module docstring.
SAFE_GLOBALS: tuple = ()

_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


def load_checkpoint_dict(path, map_location="cpu") -> dict[str, Any]:
    """The checkpoint at ``path`` as a dict, loaded with ``weights_only=True``.

    Raises:
        SurrogateError: one line, if the file is missing, unreadable, not a checkpoint dict, or
            needs a type that is not allow-listed (the message names the type).
    """
    path = Path(path)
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
