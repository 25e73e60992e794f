"""datagen keeps only trajectories with a clean stability verdict (issue 9 item 3): a crafted blow-up is
redrawn, then left out, and the manifest says why; kept trajectories carry their verdict figures; SIGTERM
ends a run that resumes to the same dataset."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from datagen.generate import generate

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "datagen" / "smoke.yaml"
ONE = ["splits.valid=0", "splits.test=0", "splits.train=2", "held_out.num_test=0", "held_out.alpha=[]"]


def _gen(d, sweep_set=(), scene_set=()):
    return generate(SMOKE, d, progress=False, log=lambda m: None, sweep_set=list(sweep_set),
                    scene_set=["t_end=0.1"] + list(scene_set))


def test_blow_up_is_redrawn_then_left_out_and_recorded(tmp_path):
    """dt = 20 ms (ten times the sweep's own): every draw goes unstable on a physics.md §B criterion."""
    s = _gen(tmp_path / "b", ONE + ["unstable.max_redraws=1"], ["dt=0.02", "frame_dt=0.02"])
    assert s["kept"] == 0 and len(s["left_out"]) == 2
    man = json.loads((tmp_path / "b" / "manifest.json").read_text())
    for row in man["trajectories"]:
        assert not row["ok"] and row["status"].startswith("unstable: ")
        crit = row["status"].split(": ", 1)[1].split(" ", 1)[0]
        assert crit in ("speed", "volume_max", "energy", "conformation", "finite", "domain"), row["status"]
        assert [f["draw"] for f in row["failed_draws"]] == [0, 1]
        assert all(f["status"].startswith("unstable: ") for f in row["failed_draws"])


def test_kept_trajectories_carry_their_verdict(tmp_path):
    d = tmp_path / "ok"
    s = _gen(d, ONE)
    assert s["kept"] == 2
    with h5py.File(d / "train.h5", "r") as f:
        for name in f:
            a = f[name].attrs
            assert a["status"] == "ok"
            assert 0.0 <= a["verdict_capped_fraction"] <= 0.01
            assert a["verdict_max_volume_error"] <= 0.05
            assert a["verdict_energy_ratio"] <= 0.05
            assert a["verdict_dt_limit"] == "fixed"


def test_sigterm_stops_generation_and_a_resume_completes_it(tmp_path):
    d = tmp_path / "t"
    args = [sys.executable, "-m", "datagen", "generate", str(SMOKE), "--out", str(d), "--quiet",
            "--scene-set", "t_end=0.1"]
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    p = subprocess.Popen(args, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            man = d / "manifest.json"
            if man.is_file() and json.loads(man.read_text()).get("jobs"):
                break
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(p.pid, signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)
    if p.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert p.returncode == 143 and "interrupted by SIGTERM" in err, (p.returncode, err)
    man = json.loads((d / "manifest.json").read_text())
    assert not man["complete"]
    s = _gen(d)
    ref = _gen(tmp_path / "ref")
    assert s["kept"] == ref["kept"]
    with h5py.File(d / "train.h5", "r") as a, h5py.File(tmp_path / "ref" / "train.h5", "r") as b:
        assert sorted(a) == sorted(b)
        for name in a:
            assert (a[name]["position"][()] == b[name]["position"][()]).all()
