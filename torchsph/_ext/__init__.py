"""The fused pair passes (issue 23): a C++/OpenMP extension, ``torchsph._ext._C``, built at install time.

One op per physics sum (``torch.ops.torchsph_ext.*``, registered with ``torch.library``; :mod:`.ops` gives each a
fake implementation, so ``torch.compile`` and the tensor API see one op): the step's cell list and pair CSR
(``cell_pairs``), the pressure solve's Jacobi iterations, and one loop over the pairs for each single-use sum
(viscosity, velocity gradient, stress divergence, phase fluxes, the blocking factor). :mod:`.pairs` turns them into
the :class:`~torchsph.pairs.StepPairs` of a step, :mod:`.passes` into the physics functions they replace.

The pure-PyTorch path (:class:`torchsph.pairs.PairBuilder` and the edge operators) stays the reference:
``solver.pair_backend: reference``, or ``TORCHSPH_PAIR_BACKEND=reference`` for ``auto``. The fused path is the
default (``auto``) where it applies: the extension is built, the device is a CPU, the step is not compiled, and the
neighbour layout is left to ``auto``. Without the built extension (a fresh clone, no compiler) ``auto`` runs the
reference path after one warning. The passes are forward-only: inputs that require grad go to the reference
operators.
"""
from __future__ import annotations

import os
import warnings

__all__ = ["available", "unavailable_reason", "resolve_pair_backend", "BACKENDS"]

#: the values of ``solver.pair_backend``
BACKENDS = ("auto", "reference", "fused")

_STATE: dict = {}


def _load() -> bool:
    if "ok" not in _STATE:
        try:
            import torch  # noqa: F401  (loads libc10 / libtorch, which _C links against without an rpath)

            from . import _C  # noqa: F401  (registers torch.ops.torchsph_ext.*)
            from . import ops  # noqa: F401  (their fake implementations)
            _STATE["ok"], _STATE["why"] = True, None
        except (ImportError, OSError) as exc:
            _STATE["ok"], _STATE["why"] = False, f"{type(exc).__name__}: {exc}"
    return _STATE["ok"]


def available() -> bool:
    """Whether the C++ extension is built and loads."""
    return _load()


def unavailable_reason() -> str | None:
    """Why :func:`available` is false (None when it is true)."""
    _load()
    return _STATE["why"]


def _warn_once(msg: str) -> None:
    if not _STATE.get("warned"):
        _STATE["warned"] = True
        warnings.warn(msg, stacklevel=3)


def resolve_pair_backend(setting: str, device, compiled: bool, layout: str, dim: int,
                         unsupported: str | None = None) -> str:
    """``"fused"`` or ``"reference"`` for ``solver.pair_backend`` (``auto | reference | fused``).

    ``auto`` (overridden by ``TORCHSPH_PAIR_BACKEND=reference|fused``): fused on CPU when the extension is built, the
    step is eager and ``neighbors.layout`` is ``auto``; else reference (CUDA: the Triton kernels are not wired yet,
    docs/performance.md). ``fused`` where it cannot run is a one-line error; ``auto`` without the extension warns
    once and runs the reference path. ``unsupported`` names an option of the batch the fused passes do not
    implement (e.g. ``material.artificial_stress``): ``auto`` then runs the reference path, ``fused`` refuses.
    """
    if setting not in BACKENDS:
        raise ValueError(f"solver.pair_backend must be one of {', '.join(BACKENDS)}, got {setting!r}")
    env = os.environ.get("TORCHSPH_PAIR_BACKEND")
    if setting == "auto" and env in ("reference", "fused"):
        setting = env
    if setting == "reference":
        return "reference"
    why = None
    if getattr(device, "type", str(device)) != "cpu":
        why = f"device {device} (the fused passes run on CPU; CUDA uses the reference path)"
    elif compiled:
        why = "the compiled step (solver.compile resolved on) uses the reference pair layouts"
    elif layout != "auto":
        why = f"neighbors.layout: {layout} is a layout of the reference path"
    elif unsupported is not None:
        why = f"{unsupported} is not in the fused passes"
    elif dim not in (2, 3):
        why = f"dim = {dim} (the fused passes are 2D and 3D)"
    elif not available():
        why = f"the C++ extension is not built ({unavailable_reason()})"
        if setting == "auto":
            _warn_once(f"torchsph: {why}; using the pure-PyTorch pair path (build the extension with "
                       "`pip install --no-build-isolation -e .`, or set solver.pair_backend: reference to silence this)")
            return "reference"
    if why is None:
        return "fused"
    if setting == "fused":
        raise ValueError(f"solver.pair_backend: fused cannot run here: {why}")
    return "reference"
