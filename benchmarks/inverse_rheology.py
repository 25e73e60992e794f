"""Forwards to ``benchmarks/experiments/inverse_rheology.py`` (the path issue 25 names).

Run, it runs that script with the same arguments; imported, it re-exports that module's names."""
import importlib
import runpy

MOVED_TO = "benchmarks.experiments.inverse_rheology"
if __name__ == "__main__":
    runpy.run_module(MOVED_TO, run_name="__main__", alter_sys=True)
else:
    globals().update({k: v for k, v in vars(importlib.import_module(MOVED_TO)).items() if not k.startswith("__")})
