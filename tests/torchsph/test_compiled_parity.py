"""The compiled step (``solver.compile: on``, issue 12) against the eager reference path, float64.

The smallest scene of the suite (the two-phase dam break of ``test_method_smoke``, 72 particles) runs
``ours`` — every phase of Algorithm 1: pairs, precompute, both pressure passes, solvent viscosity,
conformation update with its SPD check, polymer stress, transport, stability checks — for 15 steps
on both paths. Positions, velocities, α and C agree to 1e-5 relative (the issue's tolerance; inductor
reorders sums, so the two differ by round-off only, ~1e-13 here), the pressure iterations per step
are equal, and the compiled run really compiled (pair layout dense, compiled graphs in the profile).
The only compiled test of the suite (CI runs eager everywhere else).
"""
import copy

from .scenes import make_sim
from .test_method_smoke import _tiny

TOL = 1e-5


def _run(path, device):
    raw = copy.deepcopy(_tiny("ours"))
    raw["solver"] = {"compile": path}
    sim = make_sim(raw, device=device)
    iters = []
    for _ in range(15):
        info = sim.step(sim.stable_dt())
        iters.append(int(info.inc.iterations.sum()))
    return sim, iters


def test_compiled_matches_eager(device):
    eager, it_e = _run("off", device)
    comp, it_c = _run("on", device)
    assert not eager.fuser.enabled and comp.fuser.enabled and comp.pairs.pair_layout == "dense"
    fe, fc = eager.state.fluid, comp.state.fluid
    assert float(fe.v.abs().max()) > 1e-2, "the scene did not move"
    for name in ("x", "v_phase", "alpha", "C"):
        a, b = getattr(fe, name), getattr(fc, name)
        err = float((a - b).abs().max()) / max(float(a.abs().max()), 1e-30)
        assert err <= TOL, f"{name}: compiled vs eager differ by {err:.3g} (relative)"
    assert it_e == it_c
    assert eager.status() == comp.status() == ["ok"]
    from torch.profiler import ProfilerActivity, profile
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        comp.step(comp.stable_dt())
    assert any(e.name.startswith("Torch-Compiled Region") for e in prof.events())


def test_auto_compiles_where_it_measured_faster(monkeypatch):
    """``compile: auto``: CUDA on; CPU on only for a method that declares a size from which it is faster."""
    import torch

    from torchsph.fuse import resolve

    monkeypatch.delenv("TORCHSPH_COMPILE", raising=False)
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert resolve("auto", cuda) and not resolve("auto", cpu)
    assert not resolve("auto", cpu, 30_000, 29_999) and resolve("auto", cpu, 30_000, 30_000)
    assert resolve("on", cpu) and not resolve("off", cuda)
    monkeypatch.setenv("TORCHSPH_COMPILE", "0")
    assert not resolve("auto", cuda, 30_000, 10 ** 6)
