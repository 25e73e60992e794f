"""Measured values of the physics.md §D tests, for the table of docs/test_plan.md.

``report(item, **values)`` prints one line ``MEASURED <item> k=v ...`` (seen with ``pytest -s``) and, when
the environment variable TORCHSPH_MEASURE names a file, appends the same as one JSON line there. It never
changes what a test asserts.
"""
import json
import os


def _plain(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return str(v)


def report(item: str, **values) -> None:
    vals = {k: _plain(v) for k, v in values.items()}
    print("MEASURED", item, " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                     for k, v in vals.items()))
    path = os.environ.get("TORCHSPH_MEASURE")
    if path:
        with open(path, "a") as fh:
            fh.write(json.dumps({"item": item, **vals}) + "\n")
