"""Output paths, scene size and the pipeline's reruns (issue 10 item 4): ``torchsph run`` refuses an --out
that is its input or that exists (without --overwrite); a scene too big for the memory is refused with its
estimate before anything is allocated (25 M particles gave a MemoryError traceback after growing past 5 GB)."""
from __future__ import annotations

import h5py
import pytest
import torch
import yaml

from torchsph import scene as tscene
from torchsph.cli import main
from torchsph.config import ConfigError, load_config
from torchsph.scene import build_batch, check_size, estimate_particles

from ..helpers import dam_scene

BIG = dam_scene(r=0.0005, tank=(5.0, 5.0), col=(5.0, 5.0), t_end=0.05)  # 5 m x 5 m of fluid at s = 1 mm: 25 M


@pytest.fixture(autouse=True)
def _limit_restored(monkeypatch):
    """``--max-particles`` sets a process-wide limit; undo it after each test."""
    monkeypatch.setattr(tscene, "MAX_PARTICLES", None)


def _file(tmp_path, raw=None, name="scene.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(raw or dam_scene(r=0.02, t_end=0.05)))
    return p


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


def test_an_existing_out_needs_overwrite(tmp_path, capsys):
    cfg, out = _file(tmp_path), tmp_path / "run.h5"
    out.write_bytes(b"precious")
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 2
    assert "exists; pass --overwrite to replace it" in _err_line(capsys)
    assert out.read_bytes() == b"precious"
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--overwrite"]) == 0
    with h5py.File(out, "r") as f:
        assert f.attrs["format"] == "torchsph-trajectory"


def test_out_equal_to_an_input_is_refused(tmp_path, capsys):
    cfg = _file(tmp_path)
    before = cfg.read_bytes()
    for args in (["run", str(cfg), "--out", str(cfg)], ["run", str(cfg), "--out", str(cfg), "--overwrite"],
                 ["run", str(cfg), "--out", str(tmp_path / "." / cfg.name), "--overwrite"]):
        assert main(args + ["--quiet"]) == 2
        assert "is the input config" in _err_line(capsys)
    assert cfg.read_bytes() == before
    traj = tmp_path / "t.h5"
    assert main(["run", str(cfg), "--out", str(traj), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["render", str(traj), "--out", str(traj)]) == 2
    assert "is the input trajectory" in _err_line(capsys)
    assert main(["repair", str(traj), "--out", str(traj)]) == 2
    assert "omit --out to repair it in place" in _err_line(capsys)


def test_25_million_particles_are_refused_with_the_estimate_before_allocating(tmp_path, capsys):
    cfg, out = _file(tmp_path, BIG), tmp_path / "big.h5"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = _err_line(capsys)
    assert "about 25,0" in err and "particles (estimated from the geometry" in err and "GB" in err, err
    assert "of memory available" in err and "--max-particles" in err
    assert not out.exists()  # refused before the output (or any particle) was made
    with pytest.raises(ConfigError, match="about 25,0"):  # the Python API refuses too, not a MemoryError
        build_batch(load_config(BIG), dtype=torch.float32)


def test_max_particles_sets_the_limit(tmp_path, capsys):
    cfg, out = _file(tmp_path), tmp_path / "o.h5"
    n = estimate_particles(load_config(dam_scene(r=0.02, t_end=0.05)))
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--max-particles", str(n - 1)]) == 2
    assert f"about {n:,} particles" in (e := _err_line(capsys)) and f"above --max-particles {n - 1:,}" in e
    assert not out.exists()
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--max-particles", str(n)]) == 0
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--overwrite", "--max-particles", "0"]) == 2
    assert "must be >= 1" in _err_line(capsys)
    check_size(load_config(BIG), max_particles=10 ** 8)  # an explicit limit above the memory's is the user's call


@pytest.mark.parametrize("raw", [
    dam_scene(),
    dam_scene(fluids=[{"shape": "sphere", "center": [0.4, 0.3], "radius": 0.2}]),
    dam_scene(fluids=[{"shape": "polygon", "vertices": [[0.0, 0.0], [0.6, 0.0], [0.3, 0.4]]}]),
    dam_scene(fluids=[{"shape": "text", "text": "SCA", "origin": [0.05, 0.05], "height": 0.2}]),
    dam_scene(boundaries=[{"shape": "box", "min": [0, 0], "max": [0.8, 0.5], "open_top": True},
                          {"shape": "plate", "center": [0.6, 0.35], "size": [0.3, 0.03], "angle_deg": -30},
                          {"shape": "sphere", "center": [0.6, 0.15], "radius": 0.05},
                          {"shape": "polygon", "vertices": [[0.4, 0.4], [0.5, 0.4], [0.45, 0.48]]}]),
    dam_scene(dim=3, r=0.02, gravity=[0, -9.81, 0], domain={"min": [-0.1] * 3, "max": [0.9, 1.0, 0.5]},
              boundaries=[{"shape": "box", "min": [0, 0, 0], "max": [0.8, 0.5, 0.4], "open_top": True},
                          {"shape": "sphere", "center": [0.6, 0.2, 0.2], "radius": 0.08}],
              fluids=[{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.4]}]),
], ids=["boxes", "sphere", "polygon", "text", "walls", "3d"])
def test_the_estimate_is_close_to_the_sampled_count(raw):
    cfg = load_config(raw)
    b = build_batch(cfg, dtype=torch.float32)
    n = sum(b.layout.fluid_counts) + sum(b.layout.boundary_counts)
    assert 0.95 * n <= estimate_particles(cfg) <= 1.15 * n + 10


def test_the_pipeline_reruns_an_unfinished_solve_with_overwrite(tmp_path, monkeypatch):
    """`make demo` reruns: a trajectory left by an interrupted solve is solved again (torchsph run needs
    --overwrite for that); a finished one is kept."""
    from surrogate import pipeline

    traj = tmp_path / "mixing_2d.h5"
    with h5py.File(traj, "w") as f:
        g = f.create_group("00000")
        g["status"] = b"running"
    calls = []

    def fake_run(stage, cmd, log):
        calls.append((stage, cmd))
        raise RuntimeError("stop here")
    monkeypatch.setattr(pipeline, "_run", fake_run)
    with pytest.raises(RuntimeError, match="stop here"):
        pipeline.run_pipeline(tmp_path)
    assert calls[0][0] == "solve" and "--overwrite" in calls[0][1]
    with h5py.File(traj, "r+") as f:
        f["00000/status"][()] = b"ok"
    calls.clear()
    with pytest.raises(RuntimeError, match="stop here"):
        pipeline.run_pipeline(tmp_path)
    assert calls[0][0] == "render"
