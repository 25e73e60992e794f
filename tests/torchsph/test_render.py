"""Rendering (PNG, GIF) and VTK export of small synthetic trajectories."""

from __future__ import annotations

import base64
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image

from torchsph.export import export_vtk
from torchsph.io import SceneInfo, TrajectoryWriter, read_trajectory
from torchsph.render import estimate_radius, render

R = 0.02  # particle radius


def _lattice(lo, hi, spacing):
    axes = [np.arange(a + spacing / 2, b, spacing) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))


def _box_walls(lo, hi, spacing):
    """A one-layer hull of the box (points of the lattice on its faces)."""
    pts = _lattice(np.asarray(lo) - spacing, np.asarray(hi) + spacing, spacing)
    inside = np.all((pts > lo) & (pts < hi), axis=1)
    return pts[~inside]


def _write_traj(path, dim=2, scenes=2, frames=5, optional=("viscosity",), radius_attr=True):
    lo, hi = np.zeros(dim), np.ones(dim)
    fluid = _lattice(lo, np.r_[0.4, np.full(dim - 1, 0.5)], 2 * R)
    walls = _box_walls(lo, hi, 2 * R)
    paddle = _lattice(np.r_[0.7, np.full(dim - 1, 0.1)], np.r_[0.74, np.full(dim - 1, 0.3)], 2 * R)
    x0 = np.concatenate([fluid, walls, paddle])
    ptype = np.r_[np.zeros(len(fluid)), np.ones(len(walls)), np.full(len(paddle), 2)].astype(int)
    infos = [
        SceneInfo(f"{s:05d}", ptype, 2, {"alpha0": 0.5, "domain": {"min": [-0.1] * dim, "max": [1.1] * dim}})
        for s in range(scenes)
    ]
    cfg = f"dim: {dim}\nparticle_radius: {R}\n" if radius_attr else ""
    with TrajectoryWriter(path, dim=dim, dt=1e-3, frame_dt=0.05, method="ours", config_yaml=cfg,
                          seed=0, scenes=infos, optional_fields=optional) as w:
        for t in range(frames):
            out, diags = [], []
            for s in range(scenes):
                x = x0.copy()
                x[ptype == 0, 0] += 0.05 * t * (s + 1)
                x[ptype == 2, 0] -= 0.02 * t
                v = np.zeros_like(x)
                v[ptype == 0, 0] = 0.5 * (s + 1) + 0.1 * x[ptype == 0, 1]
                a2 = np.clip(x[:, 0], 0, 1)
                fr = {"position": x, "velocity": v, "alpha": np.stack([1 - a2, a2], 1)}
                if "viscosity" in optional:
                    fr["viscosity"] = 0.01 + a2
                out.append(fr)
                diags.append({"time": 0.05 * t, "kinetic_energy": float(t)})
            w.write_frame(out, diags)
    return path, ptype


@pytest.fixture(scope="module")
def traj2d(tmp_path_factory):
    return _write_traj(tmp_path_factory.mktemp("r") / "t2.h5")


def test_png_last_frame(traj2d, tmp_path):
    path, _ = traj2d
    out = render(path, tmp_path / "a.png")
    img = Image.open(out)
    img.load()
    assert img.format == "PNG" and img.size[0] > 300 and img.size[1] > 100
    arr = np.asarray(img.convert("RGB"), dtype=float)
    assert arr.std() > 10  # not a blank canvas
    out2 = render(path, tmp_path / "b.png", frame=0, scene="00001", color="alpha", size=(640, 480))
    assert Image.open(out2).size == (640, 480)
    render(path, tmp_path / "c.png", frame=-2, color="viscosity", dpi=60)


def test_gif_all_frames(traj2d, tmp_path):
    path, _ = traj2d
    out = render(path, tmp_path / "run.gif", color="alpha", fps=10, dpi=50)
    img = Image.open(out)
    assert img.format == "GIF" and img.n_frames == 5
    assert out.stat().st_size > 2000
    sub = render(path, tmp_path / "sub.gif", max_frames=3, dpi=40, scene=0)
    assert Image.open(sub).n_frames == 3


def test_render_errors(traj2d, tmp_path):
    path, _ = traj2d
    with pytest.raises(ValueError, match=r"needs dataset 'drag'.*it has: .*alpha.*viscosity"):
        render(path, tmp_path / "x.png", color="drag")
    with pytest.raises(ValueError, match="unknown color"):
        render(path, tmp_path / "x.png", color="pressure")
    with pytest.raises(ValueError, match="out of range"):
        render(path, tmp_path / "x.png", frame=5)
    with pytest.raises(ValueError, match="cannot render"):
        render(path, tmp_path / "x.bmp")
    if shutil.which("ffmpeg") is None:
        with pytest.raises(ValueError, match="ffmpeg.*gif"):
            render(path, tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="not a torchsph trajectory|not a readable"):
        bad = tmp_path / "bad.h5"
        bad.write_bytes(b"nothing")
        render(bad, tmp_path / "x.png")


def test_3d_and_estimated_radius(tmp_path):
    path, _ = _write_traj(tmp_path / "t3.h5", dim=3, scenes=1, frames=2, optional=(), radius_attr=False)
    out = render(path, tmp_path / "three.png", dpi=50)
    assert Image.open(out).size[0] > 100
    gif = render(path, tmp_path / "three.gif", dpi=40)
    assert Image.open(gif).n_frames == 2
    x = _lattice(np.zeros(2), np.ones(2), 0.1)
    assert estimate_radius(x) == pytest.approx(0.05)


def _decode(el, dtype):
    if el.get("format") == "ascii":
        return np.array(el.text.split(), dtype=dtype)
    raw = base64.b64decode(el.text)
    size = int(np.frombuffer(raw[:8], "<u8")[0])
    assert size == len(raw) - 8
    return np.frombuffer(raw[8:], dtype)


@pytest.mark.parametrize("binary", [True, False])
def test_export_vtk(traj2d, tmp_path, binary):
    path, ptype = traj2d
    files = export_vtk(path, tmp_path / "vtk", binary=binary)
    traj = read_trajectory(path)
    pvds = [p for p in files if p.suffix == ".pvd"]
    vtps = [p for p in files if p.suffix == ".vtp"]
    assert [p.name for p in pvds] == ["00000.pvd", "00001.pvd"]
    assert len(vtps) == 2 * 5 and all(p.exists() for p in files)
    coll = ET.parse(pvds[1]).getroot()
    steps = coll.findall("./Collection/DataSet")
    assert len(steps) == 5
    np.testing.assert_allclose([float(s.get("timestep")) for s in steps], traj["00001"].time)
    first = tmp_path / "vtk" / steps[3].get("file")
    root = ET.parse(first).getroot()
    assert root.get("type") == "PolyData"
    piece = root.find("./PolyData/Piece")
    n = len(ptype)
    assert int(piece.get("NumberOfPoints")) == n and int(piece.get("NumberOfVerts")) == n
    arrays = {a.get("Name"): a for a in piece.find("PointData")}
    assert {"velocity", "speed", "alpha", "alpha_0", "alpha_1", "particle_type", "viscosity"} <= set(arrays)
    assert arrays["velocity"].get("NumberOfComponents") == "3"
    assert arrays["alpha"].get("NumberOfComponents") == "2"
    sc = traj["00001"]
    pts = _decode(piece.find("./Points/DataArray"), "<f4").reshape(n, 3)
    np.testing.assert_allclose(pts[:, :2], sc["position"][3], rtol=1e-6)
    assert np.all(pts[:, 2] == 0)
    vel = _decode(arrays["velocity"], "<f4").reshape(n, 3)
    np.testing.assert_allclose(vel[:, :2], sc["velocity"][3], rtol=1e-6)
    speed = _decode(arrays["speed"], "<f4")
    np.testing.assert_allclose(speed, np.linalg.norm(sc["velocity"][3], axis=1), rtol=1e-5)
    np.testing.assert_array_equal(_decode(arrays["particle_type"], "<i4"), ptype)
    np.testing.assert_allclose(_decode(arrays["alpha_1"], "<f4"), sc["alpha"][3][:, 1], rtol=1e-6)
    conn = piece.find("./Verts/DataArray[@Name='connectivity']")
    np.testing.assert_array_equal(_decode(conn, "<i8"), np.arange(n))
    one = export_vtk(path, tmp_path / "one", scene=0, frames=slice(None, None, 2))
    assert len(one) == 1 + 3


def test_stopped_scene_renders(tmp_path):
    """A scene that went unstable keeps its last frame and shows why in the title."""
    rng = np.random.default_rng(0)
    infos = [SceneInfo(f"{s:05d}", np.zeros(30, int), 1) for s in range(2)]
    path = tmp_path / "stop.h5"
    with TrajectoryWriter(path, dim=2, dt=1e-3, frame_dt=0.1, method="ours", config_yaml="",
                          seed=0, scenes=infos) as w:
        for t in range(3):
            fr = {"position": rng.random((30, 2)), "velocity": rng.random((30, 2)),
                  "alpha": np.ones((30, 1))}
            if t == 0:
                w.write_frame([fr, fr], [{"time": 0.0}] * 2)
                w.set_status(0, "unstable: NaN at t=0.1")
            else:
                w.write_frame([None, fr], [None, {"time": 0.1 * t}])
    gif = render(path, tmp_path / "s.gif", dpi=40, color="alpha")
    assert Image.open(gif).n_frames == 3
    render(path, tmp_path / "s.png", dpi=40)


def test_export_reads_in_vtk(traj2d, tmp_path):
    """VTK's own XML reader accepts the files (skipped where the vtk package is absent)."""
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    path, ptype = traj2d
    files = export_vtk(path, tmp_path / "vtk", scene=1)
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(files[-1]))
    reader.Update()
    poly = reader.GetOutput()
    assert poly.GetNumberOfPoints() == len(ptype) == poly.GetNumberOfVerts()
    sc = read_trajectory(path)["00001"]
    np.testing.assert_allclose(vtk_to_numpy(poly.GetPoints().GetData())[:, :2], sc["position"][-1])
    np.testing.assert_allclose(vtk_to_numpy(poly.GetPointData().GetArray("viscosity")), sc["viscosity"][-1])
