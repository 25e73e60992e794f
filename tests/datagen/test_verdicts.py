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


def test_fluid_outside_the_container_frame_is_left_out_and_the_dataset_validates(tmp_path):
    """A block placed beside the tank, outside the outer wall extent (the container frame of metadata.json,
    x ≤ 0.88 m here) but inside the domain: the solver keeps it, but LagrangeBench's neighbour search and
    ``datagen validate`` need every particle inside the bounds, so datagen leaves such a scene out (redrawn
    under ``policy: redraw``) with the frame and coordinate in the reason. Before, the dataset was written
    and failed its own validation ("particle … lies outside bounds")."""
    from datagen.dataset import validate_dataset

    s = _gen(tmp_path / "o", ONE + ["unstable.max_redraws=1"], ["fluids.1.min=[0.88,0.3]", "fluids.1.max=[0.96,0.42]"])
    assert s["kept"] == 0 and len(s["left_out"]) == 2
    for row in s["left_out"]:
        assert row["status"].startswith("left out: a fluid particle left the dataset's bounds at frame 0: x = 0.9 m"), row
        assert "container frame [-0.08, 0.88] m" in row["status"], row
        assert [f["draw"] for f in row["failed_draws"]] == [0, 1]
    d = tmp_path / "in"
    splits = ["splits.train=1", "splits.valid=1", "splits.test=1", "held_out.num_test=0", "held_out.alpha=[]"]
    assert _gen(d, splits)["kept"] == 3
    assert validate_dataset(d) == []


def test_evaluate_runs_apply_the_container_frame_as_datagen_does():
    """``surrogate evaluate --sweep`` judges its fresh runs by datagen's rule (surrogate.truth.sweep_trajectories
    passes the frame to solver_run): a scene with fluid outside the frame gets its reason, one inside None."""
    import copy

    from datagen.assemble import container_frame
    from datagen.sweep import load_sweep
    from surrogate.protocol import solver_run
    import yaml

    from torchsph.config import load_config

    raw = yaml.safe_load(SMOKE.read_text())["scene"]
    raw["t_end"] = 0.04
    out = copy.deepcopy(raw)
    out["fluids"][1].update(min=[0.88, 0.3], max=[0.96, 0.42])
    scenes = load_config({"scenes": [raw, out]})
    run = solver_run(scenes, 0, 1, keep_going=True, frame=container_frame(load_sweep(SMOKE)))
    assert run["left"][0] is None
    assert run["left"][1].startswith("a fluid particle left the dataset's bounds at frame 0: x = 0.9 m"), run["left"]


def test_frame_bounds_reports_the_first_frame_per_scene_and_skips_parked_rows_and_wrapped_axes():
    """datagen.jobs.FrameBounds on hand-made states (no solver): frame [0, 1] x [0, 2] with x periodic. Scene 0
    stays inside until frame 3 (y = 2.5), scene 1's only outside row is a parked emitter slot, scene 2 is
    outside on the wrapped x axis only (never flagged), scene 3 leaves at frame 1 and again at frame 3
    (the first one is kept)."""
    from types import SimpleNamespace

    import torch

    from datagen.jobs import FrameBounds

    fb = FrameBounds({"offset": [0.0, 0.0], "bounds": [[0.0, 1.0], [0.0, 2.0]], "periodic": [True, False]}, 4)
    scene = torch.tensor([0, 0, 1, 1, 2, 3])
    active = torch.tensor([True, True, True, False, True, True])

    def step(k, x):
        fb.on_frame(SimpleNamespace(state=SimpleNamespace(fluid=SimpleNamespace(
            x=torch.tensor(x, dtype=torch.float32), scene=scene, active=active))), k)

    inside = [[0.5, 1.0], [0.2, 0.1], [0.3, 0.3], [5.0, 9.0], [1.5, 1.0], [0.5, 0.5]]
    step(0, inside)
    assert fb.left == [None] * 4
    step(1, [r if n != 5 else [0.5, -0.25] for n, r in enumerate(inside)])
    step(2, inside)
    step(3, [r if n not in (0, 5) else [0.5, 2.5] for n, r in enumerate(inside)])
    assert fb.left[1] is None and fb.left[2] is None
    assert fb.left[0].startswith("a fluid particle left the dataset's bounds at frame 3: y = 2.5 m"), fb.left[0]
    assert fb.left[3].startswith("a fluid particle left the dataset's bounds at frame 1: y = -0.25 m"), fb.left[3]
