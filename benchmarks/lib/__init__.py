"""Code shared by the benchmark scripts: :mod:`.scenes`, :mod:`.splishsplash`, :mod:`.scene_metrics`."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

#: the repository root (configs/, runs/ and the scripts' default paths are relative to it)
ROOT = Path(__file__).resolve().parents[2]


def repo_tests():
    """The repository's ``tests`` package, for a benchmark that reuses a test's scene (``tests.torchsph.scenes``).

    ``tests`` is not installed: it is loaded from ``ROOT/tests`` by file (sys.path is left alone), once per process;
    another package of that name already imported is an error.
    """
    where = ROOT / "tests"
    mod = sys.modules.get("tests")
    if mod is not None:
        if [Path(p).resolve() for p in getattr(mod, "__path__", [])] != [where]:
            raise ImportError(f"a package 'tests' other than {where} is already imported ({mod!r})")
        return mod
    spec = importlib.util.spec_from_file_location("tests", where / "__init__.py", submodule_search_locations=[str(where)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["tests"] = mod
    spec.loader.exec_module(mod)
    return mod
