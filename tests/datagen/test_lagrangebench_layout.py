"""A fresh datagen dataset in LagrangeBench 0.2.0's layout, read the way LagrangeBench reads it.

The reader below is written from LagrangeBench's published layout and code
(``lagrangebench/data/data.py`` ``H5Dataset``, ``case_setup/case.py`` ``case_builder``,
``runner.py``, ``evaluate/metrics.py``, ``models/utils.py``), without importing jax:

* ``H5Dataset`` takes ``list(f.keys())`` of ``{split}.h5`` as the trajectories, the sequence
  length from ``f["00000/position"].shape[0]``, and per sample ``position[t0:t1]`` (T, N, D)
  and ``particle_type[:]`` (N,); its default neighbour backend vmaps over a batch, so every
  trajectory must have the same N; type −1 is padding (kinematic in its loss and rollouts).
* ``case_builder``/``runner``: box = ``bounds[:, 1] − bounds[:, 0]`` for its cell list over
  ``[0, box)``; wall-distance features from ``bounds``; radius ``default_connectivity_radius``.
* metrics: ``dt * write_every`` and ``dx ** dim`` in the kinetic energy.
"""
from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from datagen.cli import main
from datagen.errors import DatagenError
from datagen.generate import generate
from datagen.sweep import load_sweep
from torchsph import geometry
from torchsph import methods as _m  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "datagen" / "smoke.yaml"
METHOD = "ours" if "ours" in _m.METHODS else "dfsph_ev"
SPLITS = ("train", "valid", "test")
PAD = -1

# metadata keys LagrangeBench 0.2.0's code reads (grep 'metadata["' in lagrangebench/) ...
LB_READS = ("acc_mean", "acc_std", "bounds", "default_connectivity_radius", "dim", "dt", "dx",
            "num_particles_max", "periodic_boundary_conditions", "vel_mean", "vel_std", "write_every")
# ... and the rest of its published metadata layout
LB_LAYOUT = ("sequence_length_train", "num_trajs_train", "sequence_length_test", "num_trajs_test")


def read_lagrangebench_split(path: Path) -> list[dict]:
    """One split file as LagrangeBench's H5Dataset sees it (no jax, no lagrangebench import)."""
    out = []
    with h5py.File(path, "r") as f:
        for key in list(f.keys()):  # H5Dataset: self.traj_keys = list(f.keys())
            g = f[key]
            assert isinstance(g, h5py.Group), f"{path.name}: top-level key {key!r} is not a trajectory group"
            pos, pt = g["position"], g["particle_type"]
            out.append({"key": key, "position_dtype": pos.dtype, "position": pos[()],
                        "particle_type_dtype": pt.dtype, "particle_type": pt[:]})
    return out


def _generate(out: Path, sweep=SMOKE, scene_set=(f"method={METHOD}", "t_end=0.2"), **kw) -> Path:
    s = generate(sweep, out, scene_set=list(scene_set), progress=False, log=lambda m: None, **kw)
    assert s["kept"] > 0 and not s["left_out"], s
    return out


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> Path:
    return _generate(tmp_path_factory.mktemp("lb") / "smoke")


@pytest.fixture(scope="module")
def meta(ds) -> dict:
    return json.loads((ds / "metadata.json").read_text())


@pytest.fixture(scope="module")
def splits(ds) -> dict:
    return {s: read_lagrangebench_split(ds / f"{s}.h5") for s in SPLITS}


def test_groups_and_arrays_are_lagrangebench_shaped(splits, meta):
    dim = meta["dim"]
    for split, trajs in splits.items():
        assert [t["key"] for t in trajs] == [f"{k:05d}" for k in range(len(trajs))]
        assert len(trajs) == meta[f"num_trajs_{split}"] > 0
        T = trajs[0]["position"].shape[0]  # H5Dataset: f["00000/position"].shape[0]
        assert T == meta[f"sequence_length_{split}"]
        for t in trajs:
            x, pt = t["position"], t["particle_type"]
            assert t["position_dtype"] == np.float32 and x.ndim == 3 and x.shape[0] == T and x.shape[2] == dim
            assert np.issubdtype(t["particle_type_dtype"], np.integer) and pt.shape == (x.shape[1],)
            assert np.isfinite(x).all()
            assert set(np.unique(pt).tolist()) <= {PAD, 0, 1, 2}


def test_one_particle_count_and_padding_farther_than_the_radius(splits, meta):
    R = float(meta["default_connectivity_radius"])
    counts = {t["position"].shape[1] for trajs in splits.values() for t in trajs}
    assert counts == {meta["num_particles_max"]}
    real_counts = {int((t["particle_type"] != PAD).sum()) for trajs in splits.values() for t in trajs}
    assert len(real_counts) > 1, "the smoke sweep varies the particle count: padding must be exercised"
    n_pad = 0
    for trajs in splits.values():
        for t in trajs:
            x, pad = t["position"].astype(np.float64), t["particle_type"] == PAD
            n_pad += int(pad.sum())
            if not pad.any():
                continue
            assert not pad[: int((~pad).sum())].any(), "padding rows trail the real particles"
            for frame in x:
                d = np.linalg.norm(frame[pad][:, None, :] - frame[None, :, :], axis=-1)
                d[np.arange(int(pad.sum())), np.flatnonzero(pad)] = np.inf  # not itself
                assert d.min() > R
    assert n_pad > 0


def test_container_frame_bounds_and_offset(splits, meta, ds):
    b = np.asarray(meta["bounds"], np.float64)
    assert b.shape == (meta["dim"], 2) and (b[:, 0] == 0).all() and (b[:, 1] > 0).all()
    for trajs in splits.values():
        for t in trajs:
            real = t["position"][:, t["particle_type"] != PAD].astype(np.float64)
            assert (real >= b[:, 0]).all() and (real <= b[:, 1]).all()
    # bounds = the tank's walls (outer extent), the domain above its open top; scene = stored + offset
    off = np.asarray(meta["coordinate_offset"], np.float64)
    with h5py.File(ds / "train.h5", "r") as f:
        g = f["00000"]
        sc = yaml.safe_load(g.attrs["config"])
        np.testing.assert_array_equal(g.attrs["coordinate_offset"], off)
        walls = np.asarray(g["position"][0], np.float64)[g["particle_type"][()] == 1] + off
    box = sc["boundaries"][0]
    s, L = 2 * sc["particle_radius"], box["layers"]
    assert box["shape"] == "box" and box["open_top"] and len(sc["boundaries"]) == 1
    np.testing.assert_allclose(off, np.asarray(box["min"]) - L * s, atol=1e-12)
    np.testing.assert_allclose(off + b[:, 1], [box["max"][0] + L * s, sc["domain"]["max"][1]], atol=1e-12)
    want = geometry.container_walls(box["min"], box["max"], s, L, True)
    key = lambda a: a[np.lexsort(a.T[::-1])]  # noqa: E731
    np.testing.assert_allclose(key(walls), key(want), atol=1e-6)


def test_metadata_has_every_key_lagrangebench_reads(meta):
    for k in LB_READS + LB_LAYOUT:
        assert k in meta, k
    dim = meta["dim"]
    for k in ("vel_mean", "vel_std", "acc_mean", "acc_std"):
        assert len(meta[k]) == dim and all(np.isfinite(meta[k])), k
    assert len(meta["periodic_boundary_conditions"]) == dim
    assert meta["dx"] == pytest.approx(2 * meta["particle_radius"])
    assert meta["dt"] * meta["write_every"] == pytest.approx(meta["frame_dt"])
    # the radius is off the lattice: 1.5 spacings (√2 < 1.5 < √3, 2)
    assert meta["default_connectivity_radius"] == pytest.approx(1.5 * meta["dx"])
    assert meta["version"] == 2 and "padding" in meta["layout_changes"]["2"]


def _hand_stats(trajs, periodic, bounds):
    L = np.asarray(bounds, np.float64)[:, 1] - np.asarray(bounds, np.float64)[:, 0]
    vs, accs = [], []
    for t in trajs:
        x = t["position"][:, t["particle_type"] == 0].astype(np.float64)
        v = x[1:] - x[:-1]
        for a, p in enumerate(periodic):
            if p:
                v[..., a] -= L[a] * np.round(v[..., a] / L[a])
        vs.append(v.reshape(-1, x.shape[-1]))
        accs.append((v[1:] - v[:-1]).reshape(-1, x.shape[-1]))
    v, a = np.concatenate(vs), np.concatenate(accs)
    return v.mean(0), v.std(0), a.mean(0), a.std(0)


def _assert_stats(meta, trajs):
    vm, vs, am, as_ = _hand_stats(trajs, meta["periodic_boundary_conditions"], meta["bounds"])
    for k, want in (("vel_mean", vm), ("vel_std", vs), ("acc_mean", am), ("acc_std", as_)):
        np.testing.assert_allclose(meta[k], want, rtol=1e-6, atol=1e-12, err_msg=k)


def test_statistics_equal_a_hand_computation_on_train(splits, meta):
    _assert_stats(meta, splits["train"])


def _periodic_sweep() -> dict:
    """A 2D channel, periodic along x, moving at 0.5 m/s between two plates: fluid crosses x = L."""
    raw = yaml.safe_load(SMOKE.read_text())
    sc = raw["scene"]
    sc.update(method=METHOD, t_end=0.1, gravity=[0.0, 0.0], periodic=[True, False],
              domain={"min": [0.0, -0.12], "max": [0.4, 0.52]})
    sc["boundaries"] = [{"shape": "plate", "center": [0.2, -0.04], "size": [0.4, 0.08]},
                        {"shape": "plate", "center": [0.2, 0.44], "size": [0.4, 0.08]}]
    sc["fluids"] = [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.4], "alpha": [0.5, 0.5],
                     "velocity": [0.5, 0.0]}]
    raw.update(name="periodic_channel", splits={"train": 2, "valid": 1, "test": 1},
               alpha=[{"body": 0, "phase": 1, "values": [0.0, 0.5]}], held_out={"num_test": 0, "alpha": []})
    for k in ("params", "geometry"):
        raw.pop(k)
    return raw


def test_periodic_statistics_use_the_minimum_image(tmp_path):
    d = _generate(tmp_path / "per", sweep=_periodic_sweep(), scene_set=())
    meta = json.loads((d / "metadata.json").read_text())
    assert meta["periodic_boundary_conditions"] == [True, False]
    b = np.asarray(meta["bounds"])
    assert b[0].tolist() == [0.0, 0.4] and meta["coordinate_offset"][0] == 0.0
    train = read_lagrangebench_split(d / "train.h5")
    raw_jump = max(np.abs(np.diff(t["position"][:, t["particle_type"] == 0, 0], axis=0)).max() for t in train)
    assert raw_jump > b[0, 1] / 2, "no particle crossed the periodic boundary: the test would prove nothing"
    _assert_stats(meta, train)
    # 0.5 m/s × 0.02 s = 0.01 per frame: a velocity std polluted by wrap jumps would be ~ L = 0.4
    assert max(meta["vel_std"]) < 0.01
    # every real particle inside [0, bounds); the walls 2R apart across the wrap of the other axis
    R = meta["default_connectivity_radius"]
    for t in train:
        y = t["position"][..., 1]
        assert (t["position"] >= 0).all() and (t["position"] <= b[:, 1]).all()
        assert y.min() + (b[1, 1] - y.max()) > R


def test_surrogate_reads_only_real_particles(ds, splits, meta):
    from surrogate.data import TrajectoryFile

    tf = TrajectoryFile(ds / "train.h5", meta["param_names"])
    for i, t in enumerate(splits["train"]):
        n = int((t["particle_type"] != PAD).sum())
        item = tf.read(i, 0, 3)
        assert tf.num_particles[i] == n and item["position"].shape == (n, 3, meta["dim"])
        assert (item["particle_type"] >= 0).all()
        np.testing.assert_array_equal(item["position"].numpy(), t["position"][:3, :n].transpose(1, 0, 2))


def test_validate_flags_a_moved_padding_particle(ds, tmp_path, capsys):
    d = tmp_path / "bad"
    shutil.copytree(ds, d)
    with h5py.File(d / "train.h5", "r+") as f:
        g = next(f[k] for k in f if (f[k]["particle_type"][()] == PAD).any())
        x = g["position"][()]
        x[:, -1] = x[:, 0]  # a padding particle on top of a fluid particle
        g["position"][...] = x
    assert main(["validate", str(d)]) == 1
    assert "padding rows are not at the padding positions" in capsys.readouterr().out


def test_padding_positions_in_3d_are_apart_and_beyond_the_bounds():
    from datagen.lagrangebench import padding_positions

    bounds, R = [[0.0, 0.5], [0.0, 0.3], [0.0, 0.4]], 0.05
    p = padding_positions(40, bounds, [False] * 3, R)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(40) * 1e9
    assert p.shape == (40, 3) and d.min() >= 2 * R - 1e-12
    assert (p[:, 2] >= bounds[2][1] + 2 * R - 1e-12).all()
    assert (p[:, :2] > 0).all() and (p[:, 0] < 0.5).all() and (p[:, 1] < 0.3).all()
    np.testing.assert_array_equal(padding_positions(10, bounds, [False] * 3, R), p[:10])
    with pytest.raises(DatagenError, match="periodic"):
        padding_positions(3, bounds, [True, False, False], R)


@pytest.mark.parametrize("factor", [4.0, 2.0, 2.83])
def test_a_connectivity_radius_on_the_lattice_is_refused(factor):
    raw = yaml.safe_load(SMOKE.read_text())
    raw["scene"]["method"] = METHOD
    raw["connectivity_radius"] = factor
    with pytest.raises(DatagenError) as e:
        load_sweep(copy.deepcopy(raw), base_dir=SMOKE.parent)
    assert "lattice neighbours" in str(e.value) and "\n" not in str(e.value)


def test_emitter_scenes_in_the_lagrangebench_layout(tmp_path):
    """configs/datagen/smoke_emitter.yaml (a jet from an emitter): every trajectory has num_particles_max rows
    with one static type; an emitter's rows are fluid, parked at their own padding slot (2R from everything,
    outside the container, at rest, α of the jet) until emitted, inside the container after; the split files
    keep frame_particle_type; statistics come from placed frames only; validate passes."""
    import json

    from datagen.dataset import validate_dataset
    from datagen.generate import generate

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "ds"
    generate(root / "configs" / "datagen" / "smoke_emitter.yaml", out, scene_set=["t_end=0.2"], progress=False,
             log=lambda m: None)
    assert validate_dataset(out) == []
    meta = json.loads((out / "metadata.json").read_text())
    b = np.asarray(meta["bounds"])
    R = float(meta["default_connectivity_radius"])
    with h5py.File(out / "train.h5", "r") as f:
        for name in f:
            g = f[name]
            x, pt, ft = g["position"][()], g["particle_type"][()], g["frame_particle_type"][()]
            assert x.shape[1] == meta["num_particles_max"] and ft.shape == x.shape[:2]
            placed = ft != -1
            parked = placed.any(0)[None] & ~placed
            assert parked[0].any() and not parked[-1].any()  # the jet grows
            assert (pt[parked.any(0)] == 0).all()
            inside = ((x >= b[:, 0]) & (x <= b[:, 1])).all(-1)
            assert inside[placed].all() and not inside[~placed].any()
            for t in (0, x.shape[0] // 2):  # parked and padding rows 2R from every other row
                d = np.linalg.norm(x[t][:, None] - x[t][None], axis=-1)
                np.fill_diagonal(d, np.inf)
                assert d[~placed[t]].min() > 2 * R - 1e-6
            assert (g["velocity"][()][parked] == 0).all()
            np.testing.assert_allclose(g["alpha"][()][parked].sum(-1), 1.0, atol=1e-6)
