"""Honest run status (issue 9 item 5): SIGINT/SIGTERM end a run as "interrupted" with distinct exit codes,
a full disk stops it cleanly with every finished frame readable, a file left by kill -9 opens with plain
h5py after ``torchsph repair``."""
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
import yaml

from torchsph.config import load_config
from torchsph.io import num_frames, open_trajectory, read_trajectory, repair_trajectory
from torchsph.simulate import simulate

from ..helpers import dam_scene

REPO = Path(__file__).resolve().parents[2]


def _scene_file(tmp_path, **over) -> Path:
    raw = dam_scene(r=0.02, t_end=5.0, **over)
    raw["frame_dt"] = 0.01
    p = tmp_path / "scene.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def _frames_on_disk(path: Path) -> int:
    try:
        with open_trajectory(path) as f:
            return num_frames(f["00000"])
    except (ValueError, OSError, KeyError):
        return 0


def _run_and_signal(tmp_path, sig):
    """`torchsph run` in its own session; once 3 frames are on disk, send ``sig``; returns (rc, out path)."""
    out = tmp_path / "run.h5"
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "torchsph.cli", "run", str(_scene_file(tmp_path)), "--out",
                             str(out), "--quiet", "--threads", "1"], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while _frames_on_disk(out) < 3:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no frames written within 120 s"
            time.sleep(0.05)
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    return proc.returncode, out, err


@pytest.mark.parametrize("sig,rc", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_ends_the_run_as_interrupted(tmp_path, sig, rc):
    code, out, err = _run_and_signal(tmp_path, sig)
    assert code == rc, err
    with h5py.File(out, "r") as f:  # closed properly: plain h5py opens it
        g = f["00000"]
        k = int(g.attrs["num_frames"])
        status = g.attrs["status"]
        status = status.decode() if isinstance(status, bytes) else status
    assert k >= 3
    assert status.startswith(f"interrupted by {signal.Signals(sig).name} at t=") and f"({k} of 501 frames)" in status, status
    assert read_trajectory(out)["00000"]["position"].shape[0] == k


def test_full_disk_stops_cleanly_and_keeps_the_frames(tmp_path, monkeypatch):
    """An injected full disk after 4 frames: the fifth is refused before HDF5 writes it, the run ends with
    an error status and exit code 3, and the file opens with plain h5py holding the 4 frames."""
    import torchsph.io.writer as tio  # the module whose disk-space check calls _free_bytes

    calls = {"n": 0}
    real = tio._free_bytes

    def filling(path):
        calls["n"] += 1
        return real(path) if calls["n"] <= 4 else 0
    monkeypatch.setattr(tio, "_free_bytes", filling)
    out = tmp_path / "full.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(load_config(dam_scene(r=0.02, t_end=0.2)), out=out)
    assert res.error is not None and "no space left on device" in res.error
    assert res.status[0].startswith("error: no space left on device") and "(4 of 5 frames)" in res.status[0]
    with h5py.File(out, "r") as f:
        assert f["00000"]["diagnostics/time"].shape[0] == 4 and f["00000"]["position"].shape[0] == 4
    from torchsph.cli import main

    monkeypatch.setattr(tio, "_free_bytes", lambda path: 0)
    assert main(["run", str(_scene_file(tmp_path)), "--out", str(tmp_path / "cli.h5"), "--quiet",
                 "--set", "t_end=0.05"]) == 3


def test_full_tmpfs_when_mounting_is_allowed(tmp_path):
    """The same on a real 1 MB tmpfs (skipped where this process may not mount one)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if shutil.which("mount") is None or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                                                       capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        out = mnt / "run.h5"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = simulate(load_config(dict(dam_scene(r=0.01, t_end=3.0), frame_dt=0.005)), out=out)
        assert res.error is not None and res.num_frames > 1
        with h5py.File(out, "r") as f:
            assert f["00000"]["position"].shape[0] == res.num_frames
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_kill9_file_opens_with_plain_h5py_after_repair(tmp_path):
    out = tmp_path / "run.h5"
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "torchsph.cli", "run", str(_scene_file(tmp_path)), "--out",
                             str(out), "--quiet", "--threads", "1"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while _frames_on_disk(out) < 3:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    k = _frames_on_disk(out)
    with pytest.raises(OSError):
        h5py.File(out, "r")  # HDF5 still marks it open for SWMR write
    before = read_trajectory(out)["00000"]
    from torchsph.cli import main

    assert main(["repair", str(out)]) == 0
    with h5py.File(out, "r") as f:
        g = f["00000"]
        assert g["position"].shape[0] == k and int(g.attrs["num_frames"]) == k
        assert g.attrs["status"].startswith("interrupted (writer killed after")
        np.testing.assert_array_equal(g["position"][()], before["position"])
    assert (tmp_path / "run.h5.unrepaired").is_file()  # the original is kept
    with pytest.raises(ValueError, match="exists"):
        repair_trajectory(out, tmp_path / "run.h5.unrepaired")
