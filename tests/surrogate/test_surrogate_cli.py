"""Surrogate CLI end to end (fit → rollout → evaluate) and its one-line errors."""
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml

from surrogate.cli import main
from surrogate.synthetic import make_synthetic_dataset

REPO = Path(__file__).resolve().parents[2]
SMOKE = str(REPO / "configs" / "surrogate" / "smoke.yaml")




@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """Fit the smoke config briefly on a tiny synthetic dataset; return (root, ckpt, workdir)."""
    work = tmp_path_factory.mktemp("cli")
    root = make_synthetic_dataset(work / "data", n_train=2, n_valid=1, n_test=2, n_frames=20)
    rc = main(["fit", "--config", SMOKE, "--data.root", str(root),
               "--trainer.max_steps", "40", "--trainer.val_check_interval", "20",
               "--trainer.default_root_dir", str(work / "run"),
               "--trainer.logger.init_args.save_dir", str(work / "run"),
               "--checkpoint.dirpath", str(work / "ckpt"),
               "--data.val_rollout_steps", "5"])
    assert rc == 0
    ckpts = sorted((work / "ckpt").glob("best-*.ckpt"))
    assert ckpts and (work / "ckpt" / "last.ckpt").is_file()
    assert list((work / "run" / "logs").glob("version_*/metrics.csv"))
    return root, ckpts[0], work


def test_rollout_writes_solver_trajectory_format(fitted):
    root, ckpt, work = fitted
    out = work / "roll.h5"
    assert main(["rollout", "--ckpt", str(ckpt), "--data", str(root), "--split", "test",
                 "--out", str(out)]) == 0
    with h5py.File(out, "r") as f:
        assert f.attrs["format"] == "torchsph-trajectory"
        assert sorted(f.keys()) == ["00000", "00001"]
        g = f["00000"]
        t, n, d = g["position"].shape
        assert t == 20 and d == 2
        assert g["velocity"].shape == (t, n, d) and g["alpha"].shape == (t, n, 2)
        assert g["particle_type"].shape == (n,)
        assert len(g["diagnostics/time"]) == t
        a = g["alpha"][()][:, g["particle_type"][()] == 0]
        assert a.min() >= -1e-6 and a.max() <= 1 + 1e-6
        np.testing.assert_allclose(a.sum(-1), 1.0, atol=1e-5)


def test_evaluate_writes_all_metric_keys_and_plots(fitted):
    root, ckpt, work = fitted
    out = work / "metrics.json"
    assert main(["evaluate", "--ckpt", str(ckpt), "--data", str(root), "--out", str(out),
                 "--plots", str(work / "plots"), "--speed-scenes", "0"]) == 0
    m = json.loads(out.read_text())
    for group in ("all", "held_out", "in_distribution", "family:all"):
        g = m["groups"][group]
        for pred in ("surrogate", "constant_velocity", "free_fall"):
            for key in ("mse_fluid5", "mse_fluid20", "mse_fluid_full", "mse_lb_full", "sinkhorn_lb",
                        "sinkhorn_fluid20", "ekin_lb_mse", "ekin_fluid_mse", "volume_error"):
                assert np.isfinite(g[pred][key]), (group, pred, key)
        for pred in ("surrogate", "alpha_unchanged"):
            for key in ("alpha_mae20", "alpha_mae_full", "phase_volume_drift"):
                assert np.isfinite(g[pred][key]), (group, pred, key)
        for key in ("skill_mse20", "skill_mse_full", "skill_mse_lb_full", "skill_alpha_mae20"):
            assert key in g["skill"]
        assert g["surrogate"]["phase_volume_drift"] < 1e-5          # conservative α fluxes
    assert m["groups"]["held_out"]["num_trajectories"] == 1
    assert m["groups"]["in_distribution"]["num_trajectories"] == 1
    assert m["speed"] == {}
    for png in ("error_vs_step.png", "alpha_error_vs_step.png", "frames.png"):
        assert (work / "plots" / png).stat().st_size > 1000


def test_recorded_solver_times_are_gone(fitted, capsys):
    """The speed protocol re-runs the solver; the recorded-times option no longer exists."""
    root, ckpt, work = fitted
    assert main(["evaluate", "--ckpt", str(ckpt), "--data", str(root), "--out",
                 str(work / "m.json"), "--solver-timing", "attr"]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "--solver-timing" in err[0]


def test_speed_protocol_needs_a_runnable_config(fitted, capsys):
    root, ckpt, work = fitted      # synthetic trajectories: their config is not a scene
    assert main(["evaluate", "--ckpt", str(ckpt), "--data", str(root), "--out",
                 str(work / "m.json"), "--speed-scenes", "1"]) == 2
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith("surrogate: error:"), err


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    return err


def test_not_a_dataset(tmp_path, capsys):
    assert main(["fit", "--config", SMOKE, "--data.root", str(tmp_path)]) == 2
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith("surrogate: error:") and "not a dataset" in err[0]


def test_unknown_config_key(fitted, tmp_path, capsys):
    root, _, _ = fitted
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(SMOKE).read_text() + "\nbogus_key: 1\n")
    assert main(["fit", "--config", str(bad), "--data.root", str(root)]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "bogus_key" in err[0]
    assert main(["fit", "--config", SMOKE, "--data.root", str(root),
                 "--model.no_such_option", "3"]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "no_such_option" in err[0]


def test_checkpoint_of_other_dimension_or_phase_count(fitted, tmp_path, capsys):
    _, ckpt, _ = fitted
    d3 = make_synthetic_dataset(tmp_path / "d3", dim=3, n_train=1, n_valid=1, n_test=1,
                                n_frames=8, particle_radius=0.05, fluid_hi=[0.3, 0.3, 0.3])
    assert main(["evaluate", "--ckpt", str(ckpt), "--data", str(d3),
                 "--out", str(tmp_path / "m.json")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "dimension" in err[0]
    k3 = make_synthetic_dataset(tmp_path / "k3", n_train=1, n_valid=1, n_test=1, n_frames=8)
    meta = json.loads((k3 / "metadata.json").read_text())
    meta["num_phases"] = 3
    (k3 / "metadata.json").write_text(json.dumps(meta))
    assert main(["rollout", "--ckpt", str(ckpt), "--data", str(k3),
                 "--out", str(tmp_path / "r.h5")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "phase count" in err[0]


def test_empty_split(fitted, tmp_path, capsys):
    _, ckpt, _ = fitted
    root = make_synthetic_dataset(tmp_path / "e", n_train=1, n_valid=1, n_test=0, n_frames=8)
    assert main(["rollout", "--ckpt", str(ckpt), "--data", str(root),
                 "--out", str(tmp_path / "r.h5")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "no trajectories" in err[0]


def test_missing_checkpoint(fitted, tmp_path, capsys):
    root, _, _ = fitted
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    assert main(["evaluate", "--ckpt", str(junk), "--data", str(root),
                 "--out", str(tmp_path / "m.json")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "cannot load checkpoint" in err[0]


def test_python_m_surrogate_bad_root_no_traceback(tmp_path):
    """Through LightningCLI in a fresh process: the error is the only line on stderr."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-m", "surrogate", "fit", "--config", SMOKE,
                        "--data.root", str(tmp_path)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "not a dataset" in lines[0]


def test_fit_with_empty_valid_split(tmp_path, capsys):
    root = make_synthetic_dataset(tmp_path / "nv", n_train=1, n_valid=0, n_test=1, n_frames=8)
    assert main(["fit", "--config", SMOKE, "--data.root", str(root)]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "'valid'" in err[0] and "no trajectories" in err[0]


class _WritesAFile:
    """A pickle payload: unpickling it calls open(path, "w") (pickled as io.open), creating a file."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.parametrize("how", ["evaluate", "rollout", "resume"])
def test_checkpoint_with_pickle_payload_is_refused_and_runs_nothing(fitted, tmp_path, capsys, how):
    root, ckpt, work = fitted
    good = torch.load(ckpt, map_location="cpu", weights_only=True)
    marker = tmp_path / "pwned.txt"
    good["hyper_parameters"]["latent_size"] = _WritesAFile(marker)
    evil = tmp_path / "evil.ckpt"
    torch.save(good, evil)
    if how == "resume":
        args = ["fit", "--config", SMOKE, "--data.root", str(root), "--ckpt_path", str(evil),
                "--trainer.max_steps", "41", "--trainer.default_root_dir", str(tmp_path / "run")]
    else:
        args = [how, "--ckpt", str(evil), "--data", str(root), "--out", str(tmp_path / "o.json")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert not marker.exists(), "the checkpoint's payload ran"
    assert len(err) == 1 and "refused" in err[0] and "io.open" in err[0], err


def test_weights_only_false_is_refused(fitted, tmp_path, capsys):
    root, ckpt, work = fitted
    assert main(["fit", "--config", SMOKE, "--data.root", str(root), "--ckpt_path", str(ckpt),
                 "--weights_only", "false", "--trainer.default_root_dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "weights_only" in err[0], err


def test_evaluate_several_seeds_gives_intervals(fitted, capsys):
    """Two checkpoints as two seeds: every headline figure with its bootstrap interval (issue 22 item 1)."""
    root, ckpt, work = fitted
    out = work / "m2.json"
    assert main(["evaluate", "--ckpt", str(ckpt), "--ckpt", str(work / "ckpt" / "last.ckpt"), "--data", str(root),
                 "--out", str(out), "--speed-scenes", "0", "--resamples", "200", "--sinkhorn-stride", "0"]) == 0
    m = json.loads(out.read_text())
    assert len(m["checkpoints"]) == 2 and len(m["per_seed"]) == 2
    u = m["uncertainty"]["groups"]["all"]
    assert u["n_seeds"] == 2 and u["n_scenes"] == 2
    for key in ("skill_mse1", "skill_mse5", "skill_mse20", "skill_mse_full"):
        d = u[key]
        assert d["lo"] <= d["value"] <= d["hi"] and len(d["per_seed"]) == 2, (key, d)
    assert "horizon_one_spacing" in u and "alpha_mixing" in u and "alpha_rate_active" in u
    # the group means are the seed means of the per-trajectory metrics
    a, b = (s[0]["surrogate"]["mse_fluid_full"] for s in m["per_seed"])
    assert m["per_trajectory"][0]["surrogate"]["mse_fluid_full"] == pytest.approx((a + b) / 2)
    cap = capsys.readouterr()
    text = cap.out
    assert "90 % interval" in text and "held-out scene" in text
    # one progress bar per stage and seed on stderr (the developer guide: progress on long work)
    for stage in ("rollout (seed 1/2)", "metrics (seed 1/2)", "rollout (seed 2/2)", "metrics (seed 2/2)"):
        assert f"surrogate evaluate: {stage}" in cap.err, cap.err[-2000:]


def test_removed_alpha_threshold_is_a_one_line_error(tmp_path, capsys):
    """--alpha-threshold (frames selected by the "α unchanged" baseline's own error) is gone: one line
    naming its replacements, before anything is loaded."""
    assert main(["evaluate", "--ckpt", str(tmp_path / "none.ckpt"), "--data", str(tmp_path), "--out",
                 str(tmp_path / "m.json"), "--alpha-threshold", "0.05"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--alpha-threshold was removed" in err[0] and "--alpha-contrast" in err[0], err
    assert not (tmp_path / "m.json").exists()


def test_lagrangebench_reference_is_scored_by_our_code(fitted, tmp_path):
    """Rollouts in the layout the roundtrip script keeps (LB_OUT): a perfect one scores 0 on every metric, a
    shifted one its shift², and the comparison puts both models on the same trajectories (issue 22 item 5)."""
    from surrogate.lagrangebench_ref import compare, score_rollouts, table

    root, ckpt, work = fitted
    lb = tmp_path / "lb"
    (lb / "rollouts").mkdir(parents=True)
    with h5py.File(root / "test.h5", "r") as f:
        keys = sorted(f.keys())
        for i, k in enumerate(keys):
            x = f[k]["position"][()]
            pred = x.copy()
            if i == 1:
                pred[4:, f[k]["particle_type"][()] == 0, 0] += 0.01       # fluid shifted by 1 cm after the window
            np.savez(lb / "rollouts" / f"rollout_{i}.npz", predicted=pred, true=x)
    (lb / "lb_metrics.json").write_text(json.dumps({"lagrangebench": "0.2.0", "steps": 40, "input_seq_length": 4,
                                                    "per_rollout": {"rollout_0": {"mse": [0.0]}}}))
    s = score_rollouts(root, lb, "test", stride=0)
    r0, r1 = (r["lagrangebench_gns"] for r in s["rows"])
    assert r0["mse_lb_full"] == 0 and r0["mse_fluid_full"] == 0
    assert r1["mse_fluid_full"] == pytest.approx(1e-4, rel=1e-4)
    res = compare(root, lb, [str(ckpt)], tmp_path / "cmp.json", stride=0)
    assert res["trajectories"] == 2 and set(res["groups"]) >= {"all"}
    assert "positions" in res["inputs"]["lagrangebench_gns"]
    assert res["groups"]["all"]["lagrangebench_gns"]["mse_fluid_full"] == pytest.approx(0.5e-4, rel=1e-4)
    assert "LagrangeBench GNS" in table(res)


def test_frontier_doc_renders_every_table_from_stored_results(fitted, tmp_path):
    """The page is written from stored reports alone, and names what has not run (issue 22 item 7)."""
    from surrogate.frontier_doc import render_doc
    from surrogate.study import load_study

    root, ckpt, work = fitted
    out = tmp_path / "study"
    (out / "eval").mkdir(parents=True)
    assert main(["evaluate", "--ckpt", str(ckpt), "--ckpt", str(ckpt), "--data", str(root), "--out",
                 str(out / "eval" / "shipped.json"), "--speed-scenes", "0", "--resamples", "100",
                 "--sinkhorn-stride", "0"]) == 0
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({"out": str(out), "models": [
        {"name": "shipped", "label": "tiny", "sweep": "s.yaml", "config": "c.yaml", "seeds": [0, 1], "ship": "x.ckpt"},
        {"name": "other", "sweep": "s.yaml", "config": "c.yaml"}]}))
    text = render_doc(load_study(study), str(study), out)
    for needle in ("90 % intervals", "Held-out bands", "horizon", "Not run yet: `other`",
                   "LagrangeBench's GNS on the same data", "Not run yet (`python -m surrogate.study --stages "
                   "lagrangebench"):
        assert needle in text, needle
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"models": [{"name": "a", "sweep": "s", "config": "c", "colour": 1}]}))
    from surrogate.study import StudyError

    with pytest.raises(StudyError, match="colour"):
        load_study(bad)
