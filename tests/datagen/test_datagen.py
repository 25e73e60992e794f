"""datagen: sweep sampling, generation format, validation, crash safety (kill -9 + resume), shards."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import h5py
import numpy as np
import pytest
import torch

from datagen.cli import main
from datagen.errors import DatagenError
from datagen.generate import generate, merge
from datagen.sweep import load_sweep, lhs_points, sobol_points
from torchsph import methods as _m  # noqa: F401


ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "datagen" / "smoke.yaml"
METHOD = "ours" if "ours" in _m.METHODS else "dfsph_ev"
# short trajectories keep the tests fast; the sweep itself is the shipped smoke.yaml
SCENE_SET = [f"method={METHOD}", "t_end=0.2"]


def _cli(args, cwd=ROOT, env=None, crash_at=None):
    """``datagen ARGS`` as a child; with ``crash_at`` (POINT:N) it SIGKILLs itself there (tests/datagen/crashing.py)."""
    e = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    cmd = ["tests.datagen.crashing", crash_at] if crash_at else ["datagen"]
    return subprocess.Popen([sys.executable, "-m", *cmd] + args, cwd=cwd, env=e,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _gen_args(out):
    a = ["generate", str(SMOKE), "--out", str(out), "--quiet"]
    for s in SCENE_SET:
        a += ["--scene-set", s]
    return a


def _gen(out, **kw):
    return generate(SMOKE, out, scene_set=SCENE_SET, progress=False, log=lambda m: None, **kw)


DATASET_FILES = ("train.h5", "valid.h5", "test.h5", "metadata.json")


def _assert_same(a: Path, b: Path):
    """The same dataset, byte for byte: split files and metadata.json (wall-clock figures are in the
    manifest only, issue 10 item 6)."""
    for name in DATASET_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref") / "ds"
    s = _gen(d)
    assert s["kept"] == 7 and not s["left_out"]
    return d


# ----------------------------------------------------------------------------- sweep
def test_sweep_is_deterministic_and_holds_out_mixtures():
    a, b = load_sweep(SMOKE), load_sweep(SMOKE)
    assert a.hash == b.hash
    lo, hi = 0.45, 0.55
    for split in ("train", "valid", "test"):
        for g in range(a.totals[split]):
            sa, ia = a.scene(split, g)
            sb, ib = b.scene(split, g)
            assert sa == sb and ia == ib
            al = sa["fluids"][0]["alpha"][1]
            if ia["held_out"]:
                assert split == "test" and lo <= al <= hi
            else:
                assert not lo < al < hi
            assert abs(sum(sa["fluids"][0]["alpha"]) - 1) < 1e-12
    # redraws differ from the first draw and are reproducible
    assert a.scene("train", 0, 1)[0] != a.scene("train", 0, 0)[0]
    assert a.scene("train", 0, 1)[0] == b.scene("train", 0, 1)[0]
    # body 1 cycles through its grid of mixtures: >= 3 distinct mixtures in train
    mixes = {tuple(a.scene("train", g)[0]["fluids"][k]["alpha"][1] for k in (0, 1)) for g in range(4)}
    assert len(mixes) >= 3


def test_samplers_cover_the_unit_cube():
    p = lhs_points(3, 7, 16)
    for k in range(3):  # one point per stratum on each axis
        assert sorted(np.floor(p[:, k] * 16).astype(int).tolist()) == list(range(16))
    s = sobol_points(2, 3, 0, 8)
    assert s.shape == (8, 2) and (s >= 0).all() and (s < 1).all()
    assert np.allclose(sobol_points(2, 3, 4, 4), s[4:])


def _smoke_raw():
    import yaml

    raw = yaml.safe_load(SMOKE.read_text())
    raw["scene"]["method"] = METHOD
    return raw


@pytest.mark.parametrize("edit, needle", [
    (lambda r: r["alpha"][0].update(low=-0.1), "must be >= 0"),
    (lambda r: r["alpha"][1].update(values=[0.2, 1.5]), "must be <= 1"),
    (lambda r: r["alpha"].__setitem__(1, {"body": 1, "mixture": [0.5, 0.6]}), "sum to 1"),
    (lambda r: r["params"].update(C_d0={"low": 0.8, "high": 0.4}), "range inverted"),
    (lambda r: r.update(splits={"train": 0, "valid": 0, "test": 0}), "zero trajectories"),
    (lambda r: r["held_out"].update(num_test=5), "more than the 2 test"),
    (lambda r: r["params"].update(C_d0={"low": 0.5, "high": 1.5}), "must be <= 1"),
    (lambda r: r["geometry"][0].update(size=[{"low": 0.2, "high": 2.0}, 0.4]), "outside the domain"),
    (lambda r: r.update(colour="red"), "unknown key"),
])
def test_impossible_sweeps_are_refused(edit, needle):
    raw = _smoke_raw()
    edit(raw)
    with pytest.raises(DatagenError) as e:
        load_sweep(raw, base_dir=SMOKE.parent)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_holding_out_another_family_key_is_one_declaration(monkeypatch):
    """A held-out band of a parameter (issue 24: later issues hold out eta0 and C_d0 bands) needs one more
    key in datagen.variables.HeldOut and nothing else: declared here, its C_d0 band is cut out of every
    train, valid and in-distribution test scene and drawn by the held-out ones."""
    from datagen import variables as V

    @dataclass
    class HeldOut(V.HeldOut):
        params: Optional[dict] = V.key(None, kind="raw", of="params", desc="held-out parameter bands")
    monkeypatch.setattr(V, "HeldOut", HeldOut)
    lo, hi = 0.55, 0.65
    raw = _smoke_raw()
    raw["held_out"]["params"] = {"C_d0": {"low": lo, "high": hi}}
    sw = load_sweep(raw, base_dir=SMOKE.parent)
    seen = {0: 0, 1: 0}
    for split in ("train", "valid", "test"):
        for g in range(sw.totals[split]):
            sc, info = sw.scene(split, g)
            c = sc.material.C_d0
            assert (lo <= c <= hi) if info["held_out"] else not lo < c < hi, (split, g, c)
            seen[info["held_out"]] += 1
    assert seen[0] >= 6 and seen[1] == 1
    raw["held_out"]["params"] = {"C_f": {"low": 0.01, "high": 0.02}}
    with pytest.raises(DatagenError, match="held_out.params: C_f has no entry in params"):
        load_sweep(raw, base_dir=SMOKE.parent)


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    assert main(["generate", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")]) == 1
    assert main(["generate", str(SMOKE), "--out", "/proc/datagen-test/x", "--scene-set", f"method={METHOD}"]) == 1
    assert main(["generate", str(SMOKE), "--out", str(tmp_path / "o"), "--shard", "3/2"]) == 1
    assert main(["validate", str(tmp_path)]) == 1
    assert main(["merge", str(tmp_path / "missing"), "--out", str(tmp_path / "m")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("datagen: ") for line in err)
    assert "not writable" in err[1] or "cannot create" in err[1]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_readonly_dir_is_refused(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        with pytest.raises(DatagenError, match="not writable"):
            _gen(d)
    finally:
        d.chmod(0o700)


# ----------------------------------------------------------------------------- format
def test_format_metadata_and_validate(reference, tmp_path, capsys):
    d = reference
    meta = json.loads((d / "metadata.json").read_text())
    for k in ("dim", "dt", "write_every", "bounds", "periodic_boundary_conditions", "default_connectivity_radius",
              "vel_mean", "vel_std", "acc_mean", "acc_std", "sequence_length_train", "num_trajs_train",
              "sequence_length_test", "num_trajs_test", "num_particles_max", "num_phases", "phase_names",
              "param_names", "param_mean", "param_std", "alpha_mean", "alpha_std", "frame_dt"):
        assert k in meta, k
    assert meta["dim"] == 2 and meta["num_phases"] == 2
    assert abs(meta["dt"] * meta["write_every"] - meta["frame_dt"]) < 1e-12
    assert meta["num_trajs_train"] == 4 and meta["num_trajs_test"] == 2 and meta["num_trajs_held_out"] == 1
    assert meta["default_connectivity_radius"] == pytest.approx(3 * 0.02)  # smoke.yaml: 3 r, off the lattice
    T = meta["sequence_length_train"]
    assert T == 11
    vels, Ns = [], []
    with h5py.File(d / "train.h5", "r") as f:
        assert sorted(f) == ["00000", "00001", "00002", "00003"]
        for name in f:
            g = f[name]
            x, a, pt = g["position"], g["alpha"], g["particle_type"][()]
            N = pt.shape[0]
            Ns.append(N)
            assert x.shape == (T, N, 2) and x.dtype == np.float32 and x.chunks == (1, N, 2)
            assert x.compression == "gzip" and a.shape == (T, N, 2) and g["velocity"].shape == (T, N, 2)
            real = int((pt != -1).sum())  # layout v2: trailing padding rows of type -1 (datagen.lagrangebench)
            assert set(np.unique(pt[:real])) <= {0, 1, 2} and (pt[real:] == -1).all()
            assert (pt[: (pt == 0).sum()] == 0).all()
            for k in meta["param_names"] + ["held_out", "config", "alpha_init_0", "alpha_init_1"]:
                assert k in g.attrs, k
            assert g.attrs["held_out"] == 0 and "solver_s_per_frame" not in g.attrs  # wall clock: manifest
            assert "method: " + METHOD in g.attrs["config"]
            fl = pt == 0
            xx = x[()].astype(np.float64)[:, fl]
            vels.append((xx[1:] - xx[:-1]).reshape(-1, 2))
    assert np.allclose(np.concatenate(vels).mean(0), meta["vel_mean"], rtol=1e-6, atol=1e-12)
    assert meta["num_particles_max"] >= max(Ns)
    with h5py.File(d / "test.h5", "r") as f:
        assert [int(f[n].attrs["held_out"]) for n in sorted(f)] == [0, 1]
    assert main(["validate", str(d)]) == 0
    assert main(["info", str(d), "--png", str(tmp_path / "cov.png")]) == 0
    out = capsys.readouterr().out
    assert "train" in out and "C_d0" in out and (tmp_path / "cov.png").stat().st_size > 1000


def test_validate_lists_problems(reference, tmp_path, capsys):
    d = tmp_path / "bad"
    shutil.copytree(reference, d)
    with h5py.File(d / "valid.h5", "r+") as f:
        a = f["00000/alpha"]
        bad = a[()]
        bad[3, 0] = [0.9, 0.9]
        a[...] = bad
        x = f["00000/position"]
        p = x[()]
        p[2, 0, 0] = np.nan
        x[...] = p
    meta = json.loads((d / "metadata.json").read_text())
    meta["vel_std"] = [1.0, 1.0]
    (d / "metadata.json").write_text(json.dumps(meta))
    assert main(["validate", str(d)]) == 1
    out = capsys.readouterr().out
    assert "sum of alpha" in out and "non-finite" in out
    assert "vel_std" in out and out.count("  - ") >= 3


def test_resume_refuses_other_config_and_finished_run_is_kept(reference, tmp_path, capsys):
    d = tmp_path / "ds"
    shutil.copytree(reference, d)
    with pytest.raises(DatagenError, match="different sweep config"):
        generate(SMOKE, d, scene_set=SCENE_SET + ["t_end=0.1"], progress=False, log=lambda m: None)
    s = _gen(d)  # complete: nothing re-run
    assert s["kept"] == 7
    _assert_same(reference, d)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "stuff.txt").write_text("x")
    with pytest.raises(DatagenError, match="not empty"):
        _gen(tmp_path / "other")


# ----------------------------------------------------------------------------- crash safety
@pytest.mark.parametrize("point", ["part:1", "job:2", "split:2", "meta:1", "running"])
def test_kill9_then_resume_is_identical(reference, tmp_path, point):
    d = tmp_path / "ds"
    if point == "running":  # kill -9 from outside while the second batch simulates
        p = _cli(_gen_args(d))
        t0 = time.time()
        while time.time() - t0 < 60:
            man = d / "manifest.json"
            if man.is_file() and json.loads(man.read_text()).get("jobs"):
                break
            time.sleep(0.02)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    else:
        p = _cli(_gen_args(d), crash_at=point)
        p.communicate()
    assert p.returncode == -signal.SIGKILL
    man = json.loads((d / "manifest.json").read_text())
    assert not man["complete"]
    for split in ("train", "valid", "test"):  # whatever split file exists holds only complete trajectories
        if (d / f"{split}.h5").is_file():
            with h5py.File(d / f"{split}.h5", "r") as f:
                for name in f:
                    assert f[name]["position"].shape[0] == 11
    s = _gen(d)
    assert s["kept"] == 7
    _assert_same(reference, d)
    assert not (d / "parts").exists()


# ----------------------------------------------------------------------------- shards, redraws
def test_shards_merge_to_the_unsharded_dataset(reference, tmp_path, monkeypatch):
    d = tmp_path / "sh"
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    _gen(d)  # shard 1 from the torchrun environment
    monkeypatch.delenv("WORLD_SIZE")
    monkeypatch.delenv("RANK")
    assert (d / "shard-001-of-002" / "train.h5").is_file() and not (d / "train.h5").exists()
    _gen(d, shard=(0, 2))  # the last shard to finish merges into d
    _assert_same(reference, d)
    m = tmp_path / "m"
    merge([d / "shard-001-of-002", d / "shard-000-of-002"], m, log=lambda x: None)
    _assert_same(reference, m)
    assert main(["validate", str(m)]) == 0
    with pytest.raises(DatagenError, match="in both"):
        merge([d / "shard-000-of-002", d / "shard-000-of-002"], tmp_path / "m2", log=lambda x: None)


def test_unstable_scenes_are_redrawn_then_left_out_and_recorded(tmp_path):
    d = tmp_path / "u"
    s = generate(SMOKE, d, progress=False, log=lambda m: None,
                 sweep_set=["splits.valid=0", "splits.test=0", "splits.train=2", "held_out.num_test=0",
                            "held_out.alpha=[]", "unstable.max_redraws=1"],
                 scene_set=[f"method={METHOD}", "t_end=0.06", "solver.max_speed=0.3"])
    assert s["kept"] == 0 and len(s["left_out"]) == 2
    man = json.loads((d / "manifest.json").read_text())
    for row in man["trajectories"]:
        assert not row["ok"] and row["status"].startswith("unstable: speed (")
        assert [f["draw"] for f in row["failed_draws"]] == [0, 1]
    assert set(man["jobs"]) == {"train-00000-d0", "train-00000-d1"}
    d2 = tmp_path / "c"
    s = generate(SMOKE, d2, progress=False, log=lambda m: None,
                 sweep_set=["splits.valid=0", "splits.test=0", "splits.train=1", "held_out.num_test=0",
                            "held_out.alpha=[]", "unstable.policy=drop", "unstable.max_capped_steps=0"],
                 scene_set=[f"method={METHOD}", "t_end=0.04", "solver.max_iterations=1", "solver.min_iterations=1",
                            "solver.max_volume_error=1.0e-7"])
    assert s["kept"] == 0 and "max_iterations" in s["left_out"][0]["status"]


@pytest.mark.parametrize("name", ["smoke", "alpha_sweep_2d", "alpha_sweep_3d"])
def test_shipped_sweeps_load(name):
    s = load_sweep(ROOT / "configs" / "datagen" / f"{name}.yaml")
    assert s.totals["train"] > 0 and s.num_phases == 2
    assert all(f.template["method"] == "ours" for f in s.families)
    held = [s.scene("test", g)[1]["held_out"] for g in range(s.totals["test"])]
    assert sum(held) == sum(f.num_held_out for f in s.families) > 0
