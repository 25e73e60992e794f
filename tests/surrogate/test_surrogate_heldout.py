"""The held-out split removes a whole region of mixture space for every body (issue 13 item 4).

Checked on the scenes the sweeps build (no solver run): no train, valid or in-distribution test
scene has any fluid body with a polymer fraction in the held-out band, and every held-out test
scene has all its bodies in it.
"""
from pathlib import Path

import pytest

from datagen.sweep import load_sweep

REPO = Path(__file__).resolve().parents[2]
BAND = (0.45, 0.55)


@pytest.mark.parametrize("sweep", ["configs/datagen/alpha_sweep_2d.yaml",
                                   "configs/surrogate/pretrained_2d_sweep.yaml"])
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
            else:
                # a family whose bodies are all held out: none may sit in the band
                assert not any(inside), (split, i, info["family"], fr)
    assert held_seen >= 2
