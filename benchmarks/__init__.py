"""Benchmarks of torchsph, one script per measurement; each prints a table and most write ``--json PATH``.

* :mod:`benchmarks.lib` — the code the scripts share (scenes and stability protocol, SPlisHSPlasH plumbing,
  per-scene trajectory metrics);
* :mod:`benchmarks.paper` — the paper's tables and figures;
* :mod:`benchmarks.validation` — torchsph against experiments, a peer solver or itself;
* :mod:`benchmarks.speed` — throughput, neighbour search, the GPU check;
* :mod:`benchmarks.experiments` — one-off investigations kept with their results in the docs.

Run a script by its path (``python benchmarks/paper/table3_max_dt.py``) or as a module
(``python -m benchmarks.paper.table3_max_dt``); either needs ``benchmarks`` importable (``make venv``
installs it editable). The scripts' former paths ``benchmarks/<name>.py`` forward to them.
"""
