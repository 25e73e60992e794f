"""Forwards to ``benchmarks/lib/splishsplash.py`` (moved in issue 24; issues name this path).

Imported, it re-exports that module's names."""
import importlib

MOVED_TO = "benchmarks.lib.splishsplash"
globals().update({k: v for k, v in vars(importlib.import_module(MOVED_TO)).items() if not k.startswith("__")})
