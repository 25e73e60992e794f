"""The shipped checkpoint, ``surrogate rollout --scene`` and the speed protocol, on real solver runs.

Everything here uses the shipped checkpoint (``--ckpt pretrained``) on tiny scenes of its own sweep
(``surrogate.checkpoint.PRETRAINED_SWEEP``, t_end cut to a few frames), so no training runs.
"""
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml

from surrogate import evaluate as E
from surrogate.checkpoint import PRETRAINED_SWEEP, pretrained_path
from surrogate.cli import main

REPO = Path(__file__).resolve().parents[2]
SWEEP = REPO / PRETRAINED_SWEEP        # the shipped checkpoint's own sweep


@pytest.fixture(scope="module")
def module():
    return E.load_checkpoint("pretrained")


@pytest.fixture(scope="module")
def scene_yaml(tmp_path_factory):
    """The sweep's collapse template as a user's scene, 0.12 s (13 frames: 6 from the solver)."""
    raw = yaml.safe_load(SWEEP.read_text())
    sc = dict(raw["families"][0]["scene"])
    sc["t_end"] = 0.12
    sc["fluids"] = [dict(sc["fluids"][0], alpha=[0.2, 0.8]), dict(sc["fluids"][1], alpha=[0.9, 0.1])]
    p = tmp_path_factory.mktemp("scene") / "my_scene.yaml"
    p.write_text(yaml.safe_dump(sc))
    return p


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    from datagen.generate import generate

    out = tmp_path_factory.mktemp("ds") / "pre"
    generate(str(SWEEP), out, sweep_set=["splits.train=1", "splits.valid=1", "splits.test=3"],
             scene_set=["t_end=0.12"], progress=False, log=lambda m: None)
    return out


def test_shipped_checkpoint_is_small_and_loads_safely(module):
    p = pretrained_path()
    assert p.is_file() and p.stat().st_size < 5e6
    info = module.hparams["dataset_info"]
    assert info["dataset_name"] == "pretrained_2d" and info["frame_dt"] == pytest.approx(0.01)


def test_shipped_checkpoint_beats_the_baselines_on_a_fresh_rollout(module):
    """Fresh solver runs of two unseen test scenes (one per family), 10 predicted frames."""
    pick, _, _ = E.sweep_trajectories(module, SWEEP, "test", num_frames=10, indices=[0, 4])
    assert [t["family"] for t in pick] == ["collapse", "drop"] and not any(t["held_out"] for t in pick)
    rows = [E.trajectory_metrics(t, E.predict(module, t, 10), sinkhorn_stride=0) for t in pick]
    agg = E.aggregate(rows)
    best = min(agg[b]["mse_fluid_full"] for b in E.POSITION_BASELINES)
    assert agg["surrogate"]["mse_fluid_full"] < 0.5 * best, agg
    assert agg["surrogate"]["phase_volume_drift"] < 1e-5


def test_rollout_scene_writes_a_renderable_trajectory_with_a_verdict(scene_yaml, tmp_path, capsys):
    out = tmp_path / "r.h5"
    assert main(["rollout", "--scene", str(scene_yaml), "--ckpt", "pretrained", "--out", str(out),
                 "--metrics-out", str(tmp_path / "v.json")]) == 0
    text = capsys.readouterr().out
    assert "verdict:" in text
    for check in ("alpha_bounds", "phase_volume_drift", "volume_error", "leaving_domain"):
        assert check in text
    v = json.loads((tmp_path / "v.json").read_text())["verdict"]
    assert {c["name"] for c in v["checks"]} == {"alpha_bounds", "phase_volume_drift", "volume_error",
                                               "leaving_domain"}
    with h5py.File(out, "r") as f:
        g = f[list(f.keys())[0]]
        pos = g["position"][()]
        pt = g["particle_type"][()]
        assert pos.shape[0] == 13
        # scene coordinates: the tank's floor walls sit below y = 0, its fluid starts at y >= 0
        assert pos[0, pt == 0, 1].min() >= 0.0 and pos[0, pt == 1, 1].min() < 0.0
        a = g["alpha"][()][:, pt == 0]
        np.testing.assert_allclose(a.sum(-1), 1.0, atol=1e-5)
    from torchsph.render import render

    png = render(out, tmp_path / "r.png", color="alpha")
    assert Path(png).stat().st_size > 1000


def test_rollout_scene_compare_reports_metrics_and_speed(scene_yaml, tmp_path, capsys):
    m = tmp_path / "m.json"
    assert main(["rollout", "--scene", str(scene_yaml), "--ckpt", "pretrained", "--out",
                 str(tmp_path / "r.h5"), "--compare", "--metrics-out", str(m)]) == 0
    r = json.loads(m.read_text())
    agg = r["metrics"]
    for p in ("surrogate", "constant_velocity", "free_fall"):
        assert np.isfinite(agg[p]["mse_lb_full"]) and np.isfinite(agg[p]["mse_fluid_full"])
    assert "skill_mse_full" in agg["skill"]
    s = r["speed"]["single"]
    assert s["frames"] == 7 and s["start_frame"] == 5
    assert s["solver"]["seconds"] > 0 and s["surrogate"]["seconds"] > 0 and s["speedup"] > 0
    assert "speedup" in capsys.readouterr().out


def test_rollout_scene_refuses_another_particle_radius(scene_yaml, tmp_path, capsys):
    assert main(["rollout", "--scene", str(scene_yaml), "--ckpt", "pretrained", "--out",
                 str(tmp_path / "r.h5"), "--set", "particle_radius=0.025"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "particle radius" in err[0], err


def test_evaluate_reruns_the_solver_for_every_timed_scene(module, tiny_dataset, tmp_path, monkeypatch):
    calls = []
    real = E.solver_run

    def spy(scenes, *a, **kw):
        calls.append(len(scenes))
        return real(scenes, *a, **kw)
    monkeypatch.setattr(E, "solver_run", spy)
    # a recorded time that would be absurd if it were used
    with h5py.File(tiny_dataset / "test.h5", "a") as f:
        for k in f:
            f[k].attrs["solver_s_per_frame"] = 1.0e6
    rep = E.evaluate("pretrained", str(tiny_dataset), tmp_path / "m.json", speed_scenes=2,
                     speed_frames=4, speed_batch=3, sinkhorn_stride=0, quiet=True, speed_repeats=2)
    assert calls == [1, 1, 3] * 2                 # two single scenes, one batch of three; twice, interleaved
    for mode, n in (("single", 2), ("batch", 3)):
        e = rep["speed"][mode]
        assert e["num_scenes"] == n and e["frames"] == 4 and e["start_frame"] == module.history
        assert e["repeats"] == 2 and len(e["speedup_repeats"]) == 2
        assert e["speedup_min"] <= e["speedup"] <= e["speedup_max"]
        assert e["solver"]["s_per_frame"] < 1.0e3 and e["speedup"] > 0
    assert set(rep["groups"]) >= {"all", "in_distribution", "held_out", "family:collapse", "family:drop"}
    # LagrangeBench's MSE over the trajectory's rows (walls included, the dataset's padding not):
    # per trajectory it is ours x N_fluid / (N_rows D)
    for r in rep["per_trajectory"]:
        assert r["padded_rows"] >= r["num_rows"]
        ratio = r["num_fluid"] / (r["num_rows"] * 2)
        assert r["surrogate"]["mse_lb_full"] == pytest.approx(r["surrogate"]["mse_fluid_full"] * ratio,
                                                              rel=1e-4)
        assert r["num_rows"] > r["num_fluid"]


def test_rollout_data_writes_scene_coordinates(module, tiny_dataset, tmp_path):
    out = tmp_path / "roll.h5"
    assert main(["rollout", "--ckpt", "pretrained", "--data", str(tiny_dataset), "--out", str(out),
                 "--trajectories", "0"]) == 0
    with h5py.File(tiny_dataset / "test.h5", "r") as src, h5py.File(out, "r") as f:
        g0 = src[sorted(src.keys())[0]]
        n = int(g0.attrs["num_particles"])
        off = np.asarray(g0.attrs["coordinate_offset"])
        g = f[list(f.keys())[0]]
        np.testing.assert_allclose(g["position"][0], g0["position"][0, :n] + off, atol=1e-6)
        assert not np.allclose(off, 0)


def test_lagrangebench_metrics_do_not_depend_on_the_entry_point(tmp_path):
    """One trajectory, one ``mse_lb``: the stored split (``--data``, whose rows carry LagrangeBench's
    trailing padding) and a fresh solver run of the same sweep scenes (``--sweep``, no padding) give the
    same LagrangeBench figures; they used to differ by N_padded / N_real (issue 22)."""
    from datagen.generate import generate

    raw = yaml.safe_load(SWEEP.read_text())
    raw["splits"] = {"train": 1, "valid": 1, "test": 1}       # per family: two test scenes
    for fam in raw["families"]:
        fam["set"] = ["t_end=0.12"]
        fam.pop("held_out", None)
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(raw))
    data = tmp_path / "data"
    generate(str(sweep), data, progress=False, log=lambda m: None)
    kw = dict(speed_scenes=0, sinkhorn_stride=3, quiet=True)
    by_data = E.evaluate("pretrained", str(data), tmp_path / "d.json", **kw)["per_trajectory"]
    by_sweep = E.evaluate("pretrained", sweep=str(sweep), out=tmp_path / "s.json", **kw)["per_trajectory"]
    with h5py.File(data / "test.h5", "r") as f:
        padded = [f[k]["position"].shape[1] for k in sorted(f.keys())]
    assert len(by_data) == len(by_sweep) == 2
    assert any(p > r["num_rows"] for p, r in zip(padded, by_data)), "no trajectory carries padding"
    for d, s in zip(by_data, by_sweep):
        assert d["num_rows"] == s["num_rows"]
        for key in ("mse_fluid_full", "mse_lb5", "mse_lb_full", "sinkhorn_lb", "ekin_lb_mse"):
            assert d["surrogate"][key] == pytest.approx(s["surrogate"][key], rel=2e-2), key
            assert d["constant_velocity"][key] == pytest.approx(s["constant_velocity"][key], rel=2e-2), key


@pytest.mark.parametrize("policy", ["redraw", "drop"])
def test_evaluate_sweep_applies_the_unstable_policy(tmp_path, capsys, policy):
    """A scene that leaves the domain no longer aborts ``evaluate --sweep`` (issue 22): it is re-drawn
    as datagen re-draws it, then skipped, and the report names it; the other scene is evaluated."""
    raw = yaml.safe_load(SWEEP.read_text())
    fam = raw["families"][0]
    fam["set"] = ["t_end=0.12"]
    fam.pop("held_out", None)
    # test scene 1 starts with its column shot upwards at 25 m/s: out of the domain within 0.05 s
    fam["params"] = {**fam["params"], "fluids.0.velocity.1": {"values": [0.0, 25.0]}}
    raw["families"] = [fam]
    raw["splits"] = {"train": 1, "valid": 1, "test": 2}
    raw["unstable"] = {"policy": policy, "max_redraws": 1, "max_capped_steps": 50}
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(raw))
    rep = E.evaluate("pretrained", sweep=str(sweep), out=tmp_path / "m.json", speed_scenes=0,
                     sinkhorn_stride=0, quiet=True)
    assert [r["key"] for r in rep["per_trajectory"]] == ["test/00000"]
    u = rep["unstable"]
    assert [e["key"] for e in u["skipped"]] == ["test/00001"]
    assert "domain" in u["skipped"][0]["status"] or "unstable" in u["skipped"][0]["status"]
    if policy == "redraw":
        assert [(e["key"], e["draw"]) for e in u["redrawn"]] == [("test/00001", 0)]
        assert u["skipped"][0]["draws"] == 2
    else:
        assert u["redrawn"] == [] and u["skipped"][0]["draws"] == 1
    err = capsys.readouterr().err
    assert "test/00001" in err and "skipped" in err
    assert json.loads((tmp_path / "m.json").read_text())["unstable"]["skipped"][0]["key"] == "test/00001"


def test_counterfactual_swaps_compare_the_surrogate_response_with_the_solvers(tmp_path, monkeypatch):
    """``evaluate --counterfactual`` (issue 22 item 4) on the shipped (small) model: η0 2 → 8 moves the
    solver and the surrogate; C_d0 0.4 → 0.8 at equal phase densities is ignored by the solver; a model whose
    material inputs are cut off does not respond at all (ratio 0, target missed)."""
    raw = yaml.safe_load(SWEEP.read_text())
    fam = raw["families"][0]
    fam["set"] = ["t_end=0.16"]
    fam.pop("held_out", None)
    raw["families"], raw["splits"] = [fam], {"train": 1, "valid": 1, "test": 2}
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(raw))
    kw = dict(sweep=str(sweep), speed_scenes=0, sinkhorn_stride=0, quiet=True, resamples=50,
              counterfactuals=["eta0=2:8", "C_d0=0.4:0.8"], counterfactual_scenes=2)
    rep = E.evaluate("pretrained", out=tmp_path / "m.json", **kw)
    eta, cd = rep["counterfactual"]["swaps"]
    assert eta["n_scenes"] == cd["n_scenes"] == 2
    assert eta["solver_response"] > 1e-4 and not eta["ignored"]
    for p in eta["per_scene"]:
        assert p["ratio"] == pytest.approx(p["surrogate_response"] / p["solver_response"])
    assert eta["surrogate_response"] > 0 and eta["target"].startswith("ratio in")
    assert cd["ignored"] and cd["solver_response"] < 0.1 * cd["model_error"]
    assert cd["met"] == (cd["shift_over_error"] <= 0.1)

    real = E.load_checkpoint

    def deaf(path, device="cpu"):          # the network cannot see the material parameters
        m = real(path, device)
        with torch.no_grad():
            P = m.model.num_params
            m.model.node_encoder[0].weight[:, -P:] = 0.0
        return m
    monkeypatch.setattr(E, "load_checkpoint", deaf)
    rep = E.evaluate("pretrained", out=tmp_path / "d.json", **{**kw, "counterfactuals": ["eta0=2:8"]})
    sw = rep["counterfactual"]["swaps"][0]
    assert sw["surrogate_response"] < 1e-6 * sw["solver_response"] + 1e-9     # the same window: no response
    assert sw["ratio"] < 1e-3 and not sw["met"]
    assert sw["surrogate_response_own_windows"] > 0    # from its own (solver-made) window it would seem to respond


def test_fresh_test_scenes_judge_the_container_frame_as_datagen_does(module, tmp_path):
    """``evaluate --sweep``'s fresh runs apply datagen's container-frame rule (surrogate.truth passes the
    sweep's frame to solver_run): a block beside the tank (x in [0.9, 0.98] m, the frame ends at 0.88 m) makes
    every draw fail, so the one scene asked for is skipped after its redraws, with the reason."""
    from surrogate.errors import SurrogateError

    raw = yaml.safe_load(SWEEP.read_text())
    fam = raw["families"][0]
    fam["scene"] = dict(fam["scene"], fluids=list(fam["scene"]["fluids"]) + [
        {"shape": "box", "min": [0.9, 0.3], "max": [0.98, 0.42], "alpha": [1.0, 0.0]}])
    p = tmp_path / "outside.yaml"
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    with pytest.raises(SurrogateError, match="left the dataset's bounds"):
        E.sweep_trajectories(module, p, "test", num_frames=1, indices=[0])
