"""Held-out regions and bands: what train, valid and in-distribution test scenes never see (issue 13
item 4, issue 22 item 2).

Checked on the scenes the sweeps build (no solver run): no train, valid or in-distribution test scene
has a value in any held-out band, and every band's test scenes have their band's value(s) inside it and
every other variable in its regular range (so a band varies one thing).
"""
import math
from pathlib import Path

import pytest

from datagen.errors import DatagenError
from datagen.sweep import load_sweep

REPO = Path(__file__).resolve().parents[2]
BAND = (0.45, 0.55)
PRETRAINED = REPO / "configs/surrogate/pretrained_2d_sweep.yaml"


@pytest.mark.parametrize("sweep", ["configs/datagen/alpha_sweep_2d.yaml"])
def test_held_out_band_is_removed_for_every_body(sweep):
    sw = load_sweep(REPO / sweep)
    held_seen = 0
    for split in ("train", "valid", "test"):
        for i in range(sw.totals[split]):
            sc, info = sw.scene(split, i)
            fam = sw.families[info["family_index"]]
            if fam.num_held_out == 0:
                continue
            fr = [float(f.alpha[1]) for f in sc.fluids]
            inside = [BAND[0] <= a <= BAND[1] for a in fr]
            if info["held_out"]:
                held_seen += 1
                assert split == "test" and all(inside), (split, i, fr)
                assert info["band"] == "held_out"
            else:
                # a family whose bodies are all held out: none may sit in the band
                assert not any(inside), (split, i, info["family"], fr)
    assert held_seen >= 2


def _bands_of_scene(sc, info):
    """Which of the pretrained sweep's bands a scene's values fall into."""
    v = info["values"]
    a = [float(f.alpha[1]) for f in sc.fluids]
    got = set()
    if abs(a[0] - a[1]) >= 0.6:
        got.add("contrast")
    if v["eta0"] >= 5.657:
        got.add("eta0_top")
    if info["family"] == "collapse" and v["size_0_1"] > 0.48:
        got.add("tall")
    if info["family"] == "drop" and v["offset_0_1"] > 0.075:
        got.add("high_drop")
    if info["family"] == "drop" and v["C_d0"] > 0.7:
        got.add("C_d0_top")
    return got


def test_pretrained_sweep_bands_vary_one_thing_each():
    sw = load_sweep(PRETRAINED)
    seen = {}
    for split in ("train", "valid", "test"):
        for i in range(sw.totals[split]):
            sc, info = sw.scene(split, i)
            got = _bands_of_scene(sc, info)
            if info["held_out"]:
                assert split == "test"
                assert got == {info["band"]}, (i, info["band"], got)
                seen.setdefault((info["family"], info["band"]), 0)
                seen[(info["family"], info["band"])] += 1
            else:
                assert not got, (split, i, got)
    assert seen == {("collapse", b): 4 for b in ("contrast", "eta0_top", "tall")} | \
        {("drop", b): 4 for b in ("contrast", "eta0_top", "high_drop", "C_d0_top")}
    assert sw.totals["test"] >= 32 and sum(seen.values()) >= 16


def test_contrast_band_draws_are_reproducible_and_cover_the_band():
    sw = load_sweep(PRETRAINED)
    again = load_sweep(PRETRAINED)
    cs = []
    for i in range(sw.totals["test"]):
        sc, info = sw.scene("test", i)
        assert again.scene("test", i)[0].to_dict() == sc.to_dict()
        if info["band"] == "contrast":
            cs.append(abs(sc.fluids[0].alpha[1] - sc.fluids[1].alpha[1]))
    assert len(cs) == 8 and min(cs) >= 0.6 and max(cs) > 0.75
    # the regular draws use contrasts all the way up to the band
    reg = [abs(s.fluids[0].alpha[1] - s.fluids[1].alpha[1]) for s, _ in (sw.scene("train", i) for i in range(64))]
    assert max(reg) < 0.6 and max(reg) > 0.45


def _sweep_with(held_out, alpha=None):
    raw = {"splits": {"train": 2, "valid": 1, "test": 2},
           "scene": {"dim": 2, "particle_radius": 0.02, "dt": 0.002, "t_end": 0.1, "frame_dt": 0.01,
                     "domain": {"min": [-0.2, -0.2], "max": [1.0, 1.0]},
                     "boundaries": [{"shape": "box", "min": [0, 0], "max": [0.8, 0.6], "open_top": True}],
                     "phases": [{"name": "a", "density": 1000.0, "viscosity": 0.01},
                                {"name": "b", "density": 1000.0, "viscosity": 1.0}],
                     "fluids": [{"shape": "box", "min": [0, 0], "max": [0.2, 0.2], "alpha": [1.0, 0.0]},
                                {"shape": "box", "min": [0.4, 0], "max": [0.6, 0.2], "alpha": [1.0, 0.0]}]},
           "alpha": alpha or [{"body": 0, "low": 0.0, "high": 1.0}, {"body": 1, "low": 0.0, "high": 1.0}],
           "params": {"eta0": {"low": 2.0, "high": 8.0}},
           "held_out": held_out}
    return load_sweep(raw)


def test_band_declaration_errors_are_one_line():
    with pytest.raises(DatagenError, match=r"held_out\[1\]\.name = 'x': band named twice"):
        _sweep_with([{"name": "x", "num_test": 1, "params": {"eta0": {"low": 6, "high": 8}}},
                     {"name": "x", "num_test": 1, "params": {"eta0": {"low": 2, "high": 3}}}])
    with pytest.raises(DatagenError, match="more than the 2 test"):
        _sweep_with([{"num_test": 2, "params": {"eta0": {"low": 6, "high": 8}}},
                     {"num_test": 1, "contrast": [{"bodies": [0, 1], "low": 0.5}]}])
    with pytest.raises(DatagenError, match=r"contrast\[0\]\.bodies"):
        _sweep_with({"num_test": 1, "contrast": [{"bodies": [0, 0], "low": 0.5}]})
    with pytest.raises(DatagenError, match="body 1 needs a continuous fraction"):
        _sweep_with({"num_test": 1, "contrast": [{"bodies": [0, 1], "low": 0.5}]},
                    alpha=[{"body": 0, "low": 0.0, "high": 1.0}, {"body": 1, "values": [0.0, 0.5]}])
    with pytest.raises(DatagenError, match=r"held_out\[0\]\.params\.eta0.*covers the whole sweep range"):
        _sweep_with([{"num_test": 1, "params": {"eta0": {"low": 1, "high": 9}}}])
    sw = _sweep_with([{"name": "hi", "num_test": 1, "params": {"eta0": {"low": 6, "high": 8}}},
                      {"name": "far", "num_test": 1, "contrast": [{"bodies": [0, 1], "low": 0.7}]}])
    (s0, i0), (s1, i1) = sw.scene("test", 0), sw.scene("test", 1)
    assert (i0["band"], i1["band"]) == ("hi", "far") and 6 <= s0.material.eta0 <= 8
    assert abs(s1.fluids[0].alpha[1] - s1.fluids[1].alpha[1]) >= 0.7 and s1.material.eta0 <= 6
    assert all(math.isfinite(x) for x in (s0.material.eta0, s1.material.eta0))
