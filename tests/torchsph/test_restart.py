"""Restart (issue 26 item 2): ``torchsph run CONFIG --resume FILE`` continues a trajectory from its last finished
frame — bit for bit the uninterrupted run on CPU in float64 — also after kill -9 + repair, and to a later t_end;
a config that differs from the file's is refused in one line."""
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml

from torchsph.cli import main
from torchsph.config import load_config
from torchsph.io import TrajectoryWriter, num_frames, open_trajectory, read_trajectory
from torchsph.resume import resume
from torchsph.simulate import simulate

from ..helpers import dam_scene

REPO = Path(__file__).resolve().parents[2]


def _scene(method: str, dt, t_end=0.3, **over) -> dict:
    raw = dam_scene(r=0.02, dt=dt, t_end=t_end, method=method)
    if method == "ours":
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.02},
                         {"name": "polymer", "density": 1100.0, "viscosity": 1.0}]
        raw["fluids"][0]["alpha"] = [0.4, 0.6]
        raw["material"] = {"eta0": 2.0, "eta_max": 3.0, "relaxation_time": 0.02}
    raw["solver"] = {"warm_start": True}
    raw.update(over)
    return raw


def _quiet_simulate(raw, out, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(load_config(raw), out=out, dtype=torch.float64, **kw)


def _cut(src: Path, dst: Path, frames: int) -> None:
    """A copy of ``src`` with only its first ``frames`` frames (as a run stopped there leaves it)."""
    shutil.copy(src, dst)
    TrajectoryWriter.append(dst, frames).close()


def _assert_same_file(a: Path, b: Path) -> None:
    """Every dataset of every scene group of ``a`` (restart data included) equals ``b``'s, bit for bit."""
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and name.split("/")[-1] != "status":
                assert name in fb, name
                x, y = obj[()], fb[name][()]
                assert x.dtype == y.dtype and x.shape == y.shape, name
                if x.dtype.kind == "f":
                    assert np.array_equal(x, y, equal_nan=True), name
                else:
                    assert np.array_equal(x, y), name
        fa.visititems(visit)
        for g in fa:
            assert fa[g].attrs["status"] == fb[g].attrs["status"]
            assert int(fa[g].attrs["num_frames"]) == int(fb[g].attrs["num_frames"])


@pytest.mark.parametrize("method", ["ours", "dfsph_ev"])
@pytest.mark.parametrize("dt", [0.002, "cfl"])
def test_restart_at_frame_k_equals_the_uninterrupted_run(tmp_path, method, dt):
    raw = _scene(method, dt)
    full = tmp_path / "full.h5"
    res = _quiet_simulate(raw, full)
    assert res.status == ["ok"] and res.num_frames == 7
    for k in (1, 4):
        part = tmp_path / f"part{k}.h5"
        _cut(full, part, k)
        again = resume(load_config(raw), part)
        assert again.status == ["ok"] and again.num_frames == 7
        _assert_same_file(full, part)


def test_restart_data_is_float64_per_scene_and_readers_ignore_it(tmp_path):
    out = tmp_path / "run.h5"
    _quiet_simulate(_scene("ours", "cfl", t_end=0.1), out)
    with h5py.File(out, "r") as f:
        r = f["00000"]["restart"]
        assert r["x"].dtype == np.float64 and r["v_phase"].shape[1:] == f["00000/restart/x"].shape[1:2] + (2, 2)
        assert r["x"].shape[0] == f["00000/diagnostics/time"].shape[0] == 3
        assert r["pressure"].dtype == np.float64 and r["alive"].dtype == np.bool_
    traj = read_trajectory(out)  # the reader sees the scene datasets only
    assert set(traj["00000"].fields) == {"position", "velocity", "alpha", "conformation", "viscosity", "drag"}


def test_resume_to_a_later_t_end_via_the_cli(tmp_path):
    raw = _scene("dfsph_ev", "cfl", t_end=0.3)
    ref = tmp_path / "ref.h5"
    _quiet_simulate(raw, ref)
    cfg = tmp_path / "scene.yaml"
    cfg.write_text(yaml.safe_dump(dict(raw, t_end=0.15)))
    out = tmp_path / "run.h5"
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--dtype", "float64"]) == 0
    assert read_trajectory(out)["00000"].num_frames == 4
    assert main(["run", str(cfg), "--resume", str(out), "--quiet", "--set", "t_end=0.3"]) == 0  # dtype: the file's
    _assert_same_file(ref, out)
    with h5py.File(out, "r") as f:
        assert yaml.safe_load(f.attrs["config"])["t_end"] == 0.3


def test_resume_refuses_a_different_config(tmp_path, capsys):
    raw = _scene("dfsph_ev", 0.002, t_end=0.1)
    out = tmp_path / "run.h5"
    _quiet_simulate(raw, out)
    cfg = tmp_path / "scene.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    cases = [(["--set", "viscosity=0.5"], "config differs: viscosity.eta is 0.01 in the file, 0.5 in the config"),
             (["--set", "dt=0.001"], "dt settings differ: dt is 0.002 in the file, 0.001 in the config"),
             (["--set", "method=dfsph_iv"], "method differs"),
             (["--set", "fluids.0.max=[0.2,0.3]"], "config differs: fluids[0].max"),
             (["--dtype", "float32"], "the file was run in float64; resume with --dtype float64"),
             ([], "holds 3 frames, all of t_end = 0.1 s; raise t_end"),
             (["--out", str(tmp_path / "x.h5")], "not both")]
    for extra, msg in cases:
        assert main(["run", str(cfg), "--resume", str(out), "--quiet"] + extra) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, (extra, err)
    two = tmp_path / "two.yaml"
    two.write_text(yaml.safe_dump({"scenes": [dict(raw, name="00000"), dict(raw, name="b")]}))
    assert main(["run", str(two), "--resume", str(out), "--quiet", "--set", "t_end=0.2"]) == 2
    assert "scenes: the file has ['00000'], the config ['00000', 'b']" in capsys.readouterr().err


def test_resume_needs_restart_data(tmp_path):
    from torchsph.simulate import Simulator, TrajectoryOutput, run

    raw = _scene("dfsph_ev", 0.002, t_end=0.1)
    out = tmp_path / "plain.h5"
    sim = Simulator(load_config(raw), dtype=torch.float64)
    run(sim, hooks=[TrajectoryOutput(out, sim)], handle_signals=False)  # restart=False: a datagen-style part
    with pytest.raises(ValueError, match="no restart data"):
        resume(load_config(dict(raw, t_end=0.2)), out)


def _frames_on_disk(path: Path) -> int:
    try:
        with open_trajectory(path) as f:
            return num_frames(f["00000"])
    except (ValueError, OSError, KeyError):
        return 0


def test_resume_after_kill9_and_repair_equals_the_uninterrupted_run(tmp_path):
    """`torchsph run` (its own session) killed with SIGKILL once 3 frames are on disk; the file refuses to
    resume until repaired, then the resumed run equals an uninterrupted one bit for bit (float64)."""
    raw = _scene("ours", "cfl", t_end=5.0)
    raw["frame_dt"] = 0.01
    cfg = tmp_path / "scene.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "run.h5"
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "torchsph.cli", "run", str(cfg), "--out", str(out), "--quiet",
                             "--threads", "1", "--dtype", "float64"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while _frames_on_disk(out) < 3:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    k = _frames_on_disk(out)
    t_end = 0.01 * (k + 3)
    with pytest.raises(ValueError, match="torchsph repair"):
        resume(load_config(dict(raw, t_end=t_end)), out)
    assert main(["repair", str(out)]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = resume(load_config(dict(raw, t_end=t_end)), out)
    assert res.status == ["ok"] and res.num_frames == k + 4
    ref = tmp_path / "ref.h5"
    _quiet_simulate(dict(raw, t_end=t_end), ref)
    _assert_same_file(ref, out)


def test_resume_an_emitter_scene(tmp_path):
    from .test_emitter import jet

    raw = jet("ours", dt="cfl", t_end=0.2, phases=[{"name": "water", "density": 1000.0, "viscosity": 0.02},
                                                  {"name": "polymer", "density": 1000.0, "viscosity": 1.0}])
    raw["boundaries"][1].update(alpha=[0.3, 0.7], stop=0.2)
    full = tmp_path / "full.h5"
    assert _quiet_simulate(raw, full).status == ["ok"]
    part = tmp_path / "part.h5"
    _cut(full, part, 5)
    resume(load_config(raw), part)
    _assert_same_file(full, part)
    raw2 = dict(raw, t_end=0.24)  # a later t_end: the emitter's capacity is its stop's, the counts agree
    resume(load_config(raw2), part)
    assert read_trajectory(part)["00000"].num_frames == 13
    no_stop = dict(raw, t_end=0.1)
    no_stop["boundaries"] = [dict(b) for b in raw["boundaries"]]
    no_stop["boundaries"][1].pop("stop")
    short = tmp_path / "short.h5"
    _quiet_simulate(no_stop, short)
    with pytest.raises(ValueError, match="particle counts differ.*give it stop"):  # capacity from t_end
        resume(load_config(dict(no_stop, t_end=0.2)), short)
