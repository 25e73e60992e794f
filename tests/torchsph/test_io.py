"""Trajectory HDF5: round trips, optional fields, diagnostics, crash safety, bad files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from torchsph.io import (
    FORMAT,
    SceneInfo,
    TrajectoryWriter,
    num_frames,
    open_trajectory,
    read_trajectory,
    scene_status,
)

REPO = Path(__file__).resolve().parents[2]


def _scene_infos(sizes=((30, 10), (50, 5), (12, 0)), k=2):
    infos = []
    for s, (n_fluid, n_wall) in enumerate(sizes):
        ptype = np.r_[np.zeros(n_fluid, int), np.ones(n_wall, int)]
        if n_wall:
            ptype[-1] = 2
        infos.append(
            SceneInfo(
                name=f"{s:05d}",
                particle_type=ptype,
                num_phases=k,
                attrs={
                    "alpha0": 0.55 + s,
                    "label": f"scene {s}",
                    "gravity": [0.0, -9.81],
                    "material": {"C_d0": 0.6, "eta0": 6.0},
                    "dynamic_drag": True,
                    "nothing": None,
                },
            )
        )
    return infos


def _frame(rng, n, dim=2, k=2, optional=()):
    a = rng.random((n, k))
    fr = {
        "position": rng.standard_normal((n, dim)),
        "velocity": rng.standard_normal((n, dim)),
        "alpha": a / a.sum(1, keepdims=True),
    }
    if "conformation" in optional:
        fr["conformation"] = rng.standard_normal((n, dim, dim))
    for key in ("viscosity", "drag", "volume_ratio"):
        if key in optional:
            fr[key] = rng.random(n)
    return fr


def _diag(t, k=2, extra=False):
    d = {
        "time": t,
        "mean_volume_error": 1e-4 * t,
        "max_volume_error": 2e-4,
        "pressure_iterations": 3,
        "divergence_iterations": 2,
        "kinetic_energy": 0.5 + t,
        "max_speed": 1.0,
        "phase_volume": np.arange(k, dtype=float) + t,
    }
    if extra:
        d["custom_vector"] = np.array([t, 2 * t, 3 * t])
    return d


def _write(path, num_frames=4, optional=(), extra=False, seed=0):
    rng = np.random.default_rng(seed)
    infos = _scene_infos()
    written = []
    with TrajectoryWriter(
        path,
        dim=2,
        dt=1e-3,
        frame_dt=1e-2,
        method="ours",
        config_yaml="dim: 2\nmethod: ours\n",
        seed=7,
        scenes=infos,
        optional_fields=optional,
    ) as w:
        for t in range(num_frames):
            frames = [_frame(rng, len(i.particle_type), optional=optional) for i in infos]
            w.write_frame(frames, [_diag(0.01 * t, extra=extra) for _ in infos])
            written.append(frames)
        w.set_status(1, "unstable: NaN at t=0.31")
    return infos, written


def test_round_trip(tmp_path):
    path = tmp_path / "traj.h5"
    infos, written = _write(path)
    traj = read_trajectory(path)
    assert traj.attrs["format"] == FORMAT
    assert traj.attrs["version"] == 1
    assert traj.dim == 2 and traj.attrs["method"] == "ours" and traj.attrs["seed"] == 7
    assert traj.attrs["config"].startswith("dim: 2")
    assert isinstance(traj.attrs["torchsph_version"], str)
    assert list(traj.scenes) == ["00000", "00001", "00002"]
    for s, info in enumerate(infos):
        sc = traj.scenes[info.name]
        n = len(info.particle_type)
        assert sc.num_frames == 4
        np.testing.assert_array_equal(sc.particle_type, info.particle_type)
        assert sc["position"].shape == (4, n, 2) and sc["position"].dtype == np.float32
        assert sc["alpha"].shape == (4, n, 2)
        for t in range(4):
            for key in ("position", "velocity", "alpha"):
                np.testing.assert_array_equal(
                    sc[key][t], written[t][s][key].astype(np.float32)
                )
        assert sc.attrs["alpha0"] == pytest.approx(0.55 + s)
        assert sc.attrs["material.C_d0"] == pytest.approx(0.6)
        assert sc.attrs["label"] == f"scene {s}"
        np.testing.assert_allclose(sc.attrs["gravity"], [0.0, -9.81])
        assert sc.params["material"]["eta0"] == 6.0
        assert sc.attrs["num_frames"] == 4
        np.testing.assert_allclose(sc.time, 0.01 * np.arange(4))
        assert sc.diagnostics["phase_volume"].shape == (4, 2)
        assert set(sc.fields) == {"position", "velocity", "alpha"}
    assert traj.scenes["00000"].status == "ok"
    assert traj.scenes["00001"].status == "unstable: NaN at t=0.31"
    with h5py.File(path, "r") as f:  # after a clean close, the attrs are set too
        assert f["00001"].attrs["status"] == "unstable: NaN at t=0.31"
        assert f["00000"].attrs["num_frames"] == 4
    one = read_trajectory(path, scene=1)
    assert list(one.scenes) == ["00001"]
    part = read_trajectory(path, scene="00002", frames=slice(1, None, 2))
    assert part["00002"]["position"].shape == (2, 12, 2)
    np.testing.assert_allclose(part["00002"].time, [0.01, 0.03])


def test_optional_fields_and_extra_diagnostics(tmp_path):
    path = tmp_path / "opt.h5"
    opt = ("conformation", "viscosity", "drag", "volume_ratio")
    infos, written = _write(path, num_frames=3, optional=opt, extra=True)
    traj = read_trajectory(path)
    sc = traj["00001"]
    n = len(infos[1].particle_type)
    assert sc["conformation"].shape == (3, n, 2, 2)
    for key in ("viscosity", "drag", "volume_ratio"):
        assert sc[key].shape == (3, n)
        np.testing.assert_allclose(sc[key][2], written[2][1][key], rtol=1e-6)
    assert sc.diagnostics["custom_vector"].shape == (3, 3)
    np.testing.assert_allclose(sc.diagnostics["custom_vector"][2], [0.02, 0.04, 0.06])
    assert sc.diagnostics["pressure_iterations"].shape == (3,)


def test_declared_extra_dataset_and_dataset_attrs(tmp_path, monkeypatch):
    """An extra per-frame dataset declared as a FrameDataset (float64, own attributes) is streamed, checked and
    read back; the attributes of DATASET_ATTRS reach every dataset of both writers (streamed and write_scene)."""
    from torchsph.io import FrameDataset, write_scene
    from torchsph.io import layout

    monkeypatch.setattr(layout, "DATASET_ATTRS", {"position": {"units": "m"}, "diagnostics/time": {"units": "s"},
                                                  "particle_type": {"units": "-"}})
    rng = np.random.default_rng(3)
    infos = _scene_infos(sizes=((5, 2),))
    path = tmp_path / "extra.h5"
    extra = {"v_phase": FrameDataset("v_phase", ("K", "D"), np.float64, {"units": "m/s"})}
    v = rng.standard_normal((2, 7, 2, 2))
    with TrajectoryWriter(path, dim=2, dt=1e-3, frame_dt=0.01, method="ours", config_yaml="", seed=0,
                          scenes=infos, optional_fields=extra) as w:
        for t in range(2):
            w.write_frame([{**_frame(rng, 7), "v_phase": v[t]}], [_diag(0.01 * t)])
        with pytest.raises(ValueError, match="'v_phase' has shape"):
            w.write_frame([{**_frame(rng, 7), "v_phase": v[0, :, 0]}], [_diag(0.02)])
    sc = read_trajectory(path)["00000"]
    assert sc["v_phase"].dtype == np.float64
    np.testing.assert_array_equal(sc["v_phase"], v)  # float64 kept, not cast to float32
    with h5py.File(path, "r") as f:
        g = f["00000"]
        assert g["v_phase"].attrs["units"] == "m/s" and g["position"].attrs["units"] == "m"
        assert g["diagnostics/time"].attrs["units"] == "s" and g["particle_type"].attrs["units"] == "-"
        assert "units" not in g["velocity"].attrs and "units" not in g["diagnostics/kinetic_energy"].attrs
    whole = tmp_path / "whole.h5"
    with h5py.File(whole, "w") as f:
        write_scene(f, "00000", {"position": sc["position"]}, sc.particle_type, {}, {"time": sc.time})
        assert f["00000/position"].attrs["units"] == "m" and f["00000/diagnostics/time"].attrs["units"] == "s"


def test_stopped_scene_and_shape_errors(tmp_path):
    rng = np.random.default_rng(1)
    infos = _scene_infos(sizes=((5, 2), (4, 0)))
    path = tmp_path / "stop.h5"
    with TrajectoryWriter(path, dim=2, dt="cfl", frame_dt=0.1, method="imm",
                          config_yaml="", seed=0, scenes=infos) as w:
        w.write_frame([_frame(rng, 7), _frame(rng, 4)], [_diag(0.0), _diag(0.0)])
        with pytest.raises(ValueError, match="shape"):
            w.write_frame([_frame(rng, 6), _frame(rng, 4)], [_diag(0.1), _diag(0.1)])
        with pytest.raises(ValueError, match="lacks field"):
            w.write_frame([{"position": np.zeros((7, 2))}, _frame(rng, 4)], [_diag(0.1)] * 2)
        w.set_status(0, "unstable: NaN at t=0.05")
        w.write_frame([None, _frame(rng, 4)], [None, _diag(0.1)])
        w.write_frame([None, _frame(rng, 4)], [None, _diag(0.2)])
    traj = read_trajectory(path)
    assert traj["00000"].num_frames == 1 and traj["00000"].status.startswith("unstable")
    assert traj["00001"].num_frames == 3 and traj["00001"].status == "ok"
    assert traj.attrs["dt"] == "cfl"


_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    sys.path.insert(0, {repo!r})
    from torchsph.io import SceneInfo, TrajectoryWriter
    scenes = [SceneInfo("00000", np.zeros(200, int), 2), SceneInfo("00001", np.ones(50, int), 2)]
    w = TrajectoryWriter({path!r}, dim=3, dt=1e-3, frame_dt=1e-2, method="ours",
                         config_yaml="", seed=0, scenes=scenes, optional_fields=("drag",))
    t = 0
    while True:
        frames = []
        for s in scenes:
            n = len(s.particle_type)
            frames.append({{"position": np.full((n, 3), t, np.float32),
                            "velocity": np.full((n, 3), -t, np.float32),
                            "alpha": np.full((n, 2), 0.5, np.float32),
                            "drag": np.full(n, t + 0.5, np.float32)}})
        w.write_frame(frames, [{{"time": 0.01 * t, "kinetic_energy": t}}] * 2)
        print("flushed", t, flush=True)
        t += 1
        time.sleep(0.01)
    """
)


def test_crash_safety_sigkill(tmp_path):
    path = tmp_path / "crash.h5"
    code = _CHILD.format(repo=str(REPO), path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    reported = -1
    try:
        for line in proc.stdout:
            if line.startswith("flushed"):
                reported = int(line.split()[1])
                if reported >= 6:
                    break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert reported >= 6, "child never reported its frames"
    with open_trajectory(path) as f:
        for name in ("00000", "00001"):
            g = f[name]
            t = num_frames(g)
            assert t >= reported + 1
            assert scene_status(g) == "running"
            for i in range(t):
                assert np.all(g["position"][i] == i)
                assert np.all(g["velocity"][i] == -i)
                assert np.all(g["drag"][i] == i + 0.5)
    traj = read_trajectory(path)
    t = traj["00000"].num_frames
    np.testing.assert_allclose(traj["00000"].time, 0.01 * np.arange(t))
    np.testing.assert_array_equal(traj["00001"]["position"][:, 0, 0], np.arange(t))


def test_read_while_writing(tmp_path):
    rng = np.random.default_rng(2)
    infos = _scene_infos(sizes=((6, 0),))
    path = tmp_path / "live.h5"
    w = TrajectoryWriter(path, dim=2, dt=1e-3, frame_dt=0.01, method="ours",
                         config_yaml="", seed=0, scenes=infos)
    w.write_frame([_frame(rng, 6)], [_diag(0.0)])
    w.write_frame([_frame(rng, 6)], [_diag(0.01)])
    live = read_trajectory(path)
    assert live["00000"].num_frames == 2 and live["00000"].status == "running"
    w.close()
    assert read_trajectory(path)["00000"].status == "ok"


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_trajectory(tmp_path / "missing.h5")
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        read_trajectory(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="not a torchsph trajectory .no 'format'"):
        read_trajectory(other)
    with h5py.File(other, "a") as f:
        f.attrs["format"] = "lagrangebench"
    with pytest.raises(ValueError, match="format='lagrangebench'"):
        open_trajectory(other)
    good = tmp_path / "good.h5"
    _write(good, num_frames=1)
    with pytest.raises(ValueError, match="no scene 'nope'"):
        read_trajectory(good, scene="nope")
    with h5py.File(good, "a") as f:  # corrupt a shape
        del f["00000/alpha"]
        f["00000"].create_dataset("alpha", data=np.zeros((1, 40, 3), np.float32))
    with pytest.raises(ValueError, match="'alpha' has shape"):
        read_trajectory(good)


_LIVE_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    sys.path.insert(0, {repo!r})
    from torchsph.io import SceneInfo, TrajectoryWriter
    w = TrajectoryWriter({path!r}, dim=2, dt=1e-3, frame_dt=1e-2, method="ours",
                         config_yaml="", seed=0, scenes=[SceneInfo("00000", np.zeros(500, int), 2)])
    for t in range(40):
        w.write_frame([{{"position": np.full((500, 2), t), "velocity": np.zeros((500, 2)),
                         "alpha": np.full((500, 2), 0.5)}}], [{{"time": 0.01 * t}}])
        if t == 0:
            print("started", flush=True)
        time.sleep(0.005)
    w.close()
    """
)


def test_concurrent_reader_in_other_process(tmp_path):
    """A reader polling the file while another process writes and closes it."""
    path = tmp_path / "live.h5"
    code = _LIVE_CHILD.format(repo=str(REPO), path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("started")
    seen = []
    while proc.poll() is None:
        sc = read_trajectory(path)["00000"]
        np.testing.assert_array_equal(sc["position"][:, 0, 0], np.arange(sc.num_frames))
        assert sc.status == "running" or sc.num_frames == 40
        seen.append(sc.num_frames)
        time.sleep(0.02)  # a polling reader; a tight loop would starve the writer's close
    assert proc.wait(timeout=30) == 0, proc.stderr.read()
    assert seen == sorted(seen)
    sc = read_trajectory(path)["00000"]
    assert sc.num_frames == 40 and sc.status == "ok" and sc.attrs["num_frames"] == 40
    with h5py.File(path, "r") as f:
        assert f["00000"].attrs["status"] == "ok"
