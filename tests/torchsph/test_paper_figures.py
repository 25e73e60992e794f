"""benchmarks/paper_figures.py: the figure metrics on hand-made series (no simulation)."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from paper_figures import _spearman, figure_metric, rebound_ratio  # noqa: E402


def test_rebound_ratio_of_a_damped_bounce():
    # drop from y_c = 1.0 to the impact minimum 0.2, rebound to 0.6: (0.6 - 0.2) / (1.0 - 0.2) = 0.5
    t = np.linspace(0, 1, 101)
    yc = np.where(t < 0.4, 1.0 - 0.8 * (t / 0.4) ** 2, 0.2 + 0.4 * np.sin(np.pi * np.clip((t - 0.4) / 0.4, 0, 1)))
    r, k = rebound_ratio(yc)
    assert abs(t[k] - 0.4) < 0.011
    assert abs(r - 0.5) < 1e-3
    # a slump that never rises again has ratio 0
    assert rebound_ratio(np.linspace(1.0, 0.2, 50))[0] == 0.0


def test_footprint_order_and_v4_orderings():
    assert _spearman([3, 2, 1], [10, 20, 30]) == -1.0

    def series(widths, yc):
        return {"t": np.arange(len(yc), dtype=float),
                "groups": {"all": [{"t": float(i), "width": w, "y_c": y} for i, (w, y) in enumerate(zip(widths, yc))]}}

    drop = [1.0, 0.5, 0.2, 0.3, 0.25]
    data = {"eta1": series([0.5, 0.8, 1.0, 1.1, 1.2], drop), "eta5": series([0.5, 0.7, 0.8, 0.9, 1.0], drop),
            "eta15": series([0.5, 0.6, 0.7, 0.7, 0.7], drop),
            "lambda0.005": series([0.5] * 5, [1.0, 0.5, 0.2, 0.2, 0.2]),
            "lambda0.05": series([0.5] * 5, [1.0, 0.5, 0.2, 0.28, 0.2]),
            "lambda0.3": series([0.5] * 5, [1.0, 0.5, 0.2, 0.36, 0.2])}
    res, md = figure_metric("fig06", data, {}, 2.0, 0.01)
    assert res["R_decreases_with_eta"] is True
    assert res["rebound_increases_with_lambda"] is True
    assert abs(res["lambda0.3"]["rebound_ratio"] - 0.2) < 1e-9
