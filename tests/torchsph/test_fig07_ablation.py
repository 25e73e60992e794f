"""benchmarks/paper/fig07_ablation.py measures the current state: a block in free fall moves as ½ g t² says."""
import math

import torch

from benchmarks.paper import fig07_ablation as ab


def test_run_batch_follows_the_state_a_falling_block_moves_as_free_fall():
    """The Newtonian block of Fig. 7 (paper reading, s = 8 cm), dropped 2.4 m above the plate: before it lands,
    its front moves along the slope by ½ g t² sin 30° (gravity has that component along ξ = x cos 30° − y sin 30°),
    within 5 %, and λγ̇ of a rigidly translating block is ~0. (The first version read a snapshot of the
    initial state and returned x_f = 0 at every time.)"""
    base = ab.base_scenes(0.04, 0.06)
    raws = ab.variant_scenes(base, "full", cross=(2.0, 1.0), seeds=(0,), jitter=0.0, blocks=("newtonian",))
    out = ab.run_batch(raws, [0.03, 0.06], "cpu", torch.float32, 0.001)
    r = out["records"]["full|newtonian|0"]
    for t, x_f in zip((0.03, 0.06), r["x_f"]):
        expect = 0.5 * 9.81 * t * t * math.sin(math.radians(30.0))
        assert abs(x_f - expect) < 0.05 * expect, (t, x_f, expect)
    assert r["status"] == "ok"
    assert max(r["wi_flowing"][-1]) < 1e-3  # λγ̇: no shear in free fall
