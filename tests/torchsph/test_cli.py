"""The torchsph command: a smoke run, render, export, and one-line errors without tracebacks."""
import subprocess
import sys

import yaml

from torchsph.cli import main
from torchsph.io import read_trajectory

from ..helpers import dam_scene


def _scene_file(tmp_path, **over):
    raw = dam_scene(r=0.02, t_end=0.1, **over)
    p = tmp_path / "scene.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def test_run_render_export(tmp_path):
    cfg = _scene_file(tmp_path)
    out = tmp_path / "run.h5"
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--set", "t_end=0.1"]) == 0
    tr = read_trajectory(out)
    sc = tr[0]
    assert sc.status == "ok"
    assert sc["position"].shape[0] == 3  # frames at 0, 0.05, 0.1
    assert (sc.particle_type == 0).sum() > 0 and (sc.particle_type == 1).sum() > 0
    assert tr.attrs["method"] == "dfsph_ev"
    assert main(["render", str(out), "--out", str(tmp_path / "a.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 1000
    assert main(["render", str(out), "--out", str(tmp_path / "a.gif")]) == 0
    assert main(["export", str(out), "--vtk", str(tmp_path / "vtk")]) == 0
    assert any((tmp_path / "vtk").rglob("*.pvd"))


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    cfg = _scene_file(tmp_path)
    assert main(["run", str(cfg), "--out", str(tmp_path / "o.h5"), "--set", "particle_radius=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchsph: config error: particle_radius = -1") and "\n" not in err
    assert main(["run", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o.h5")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["render", str(cfg), "--out", str(tmp_path / "x.png")]) == 2
    assert "\n" not in capsys.readouterr().err.strip()


def test_console_script_entry_point(tmp_path):
    """`python -m torchsph` exits non-zero with one line on stderr and no traceback."""
    r = subprocess.run([sys.executable, "-m", "torchsph", "run", str(tmp_path / "nope.yaml"), "--out",
                        str(tmp_path / "o.h5")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
