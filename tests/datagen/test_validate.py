"""``datagen validate`` checks what loaders rely on (issue 10 item 3); each detection on a deliberately
broken copy of a fresh smoke dataset. Before, validate reported "valid" for every one of these, and flipped
bytes stopped it with a one-line error naming neither file nor group."""
from __future__ import annotations

import json
import shutil

import h5py
import pytest

from datagen.cli import main
from datagen.dataset import validate_dataset

from .conftest import flip_chunk


@pytest.fixture
def copy(smoke_reference, tmp_path):
    d = tmp_path / "broken"
    shutil.copytree(smoke_reference, d)
    return d


def _edit_meta(d, **kv):
    meta = json.loads((d / "metadata.json").read_text())
    meta.update(kv)
    (d / "metadata.json").write_text(json.dumps(meta, indent=2))
    return meta


def _problems(d) -> list[str]:
    p = validate_dataset(d)
    assert p, "validate found nothing"
    return p


def test_the_fresh_dataset_is_valid(smoke_reference, capsys):
    assert validate_dataset(smoke_reference) == []
    assert main(["validate", str(smoke_reference)]) == 0


def test_a_cut_trajectory_is_found(copy):
    """A test trajectory cut to 6 of 11 frames (its sibling keeps 11, so the split's maximum still agrees)."""
    with h5py.File(copy / "test.h5", "r+") as f:
        g = f["00000"]
        for k in list(g):
            if isinstance(g[k], h5py.Dataset) and g[k].ndim >= 2:
                g[k].resize(6, axis=0)
    p = _problems(copy)
    assert any("test.h5:00000: 6 frames, but the split's sequence_length_test is 11" in x for x in p), p
    assert any("test.h5:00000: 6 frames, but its config" in x and "gives 11: a cut trajectory" in x for x in p), p


def test_a_renamed_first_group_is_found(copy):
    with h5py.File(copy / "train.h5", "r+") as f:
        f.move("00000", "00004")
    p = _problems(copy)
    assert any(x.startswith("train.h5: trajectory groups must be exactly 00000 … 00003") and "00004" in x for x in p), p


def test_a_stray_root_key_is_found(copy):
    with h5py.File(copy / "valid.h5", "r+") as f:
        f["notes"] = [1, 2, 3]
    p = _problems(copy)
    assert any("valid.h5: root key 'notes' is not a trajectory group" in x for x in p), p


@pytest.mark.parametrize("empty", ["groups", "file"])
def test_an_empty_or_missing_split_is_found(copy, empty):
    if empty == "file":
        (copy / "valid.h5").unlink()
    else:
        with h5py.File(copy / "valid.h5", "r+") as f:
            del f["00000"]
    p = _problems(copy)
    needle = "valid.h5: empty split" if empty == "groups" else "valid.h5 is missing"
    assert any(needle in x for x in p), p


@pytest.mark.parametrize("key, value, needle", [
    ("dt", 0.004, "metadata dt = 0.004 but its config gives 0.002"),
    ("write_every", 5, "metadata write_every = 5 but its config gives 10"),
    ("particle_radius", 0.025, "metadata particle_radius = 0.025 but its config gives 0.02"),
    ("dx", 0.05, "metadata dx = 0.05 but its config gives 0.04"),
    ("default_connectivity_radius", 0.08, "puts lattice neighbours"),
])
def test_metadata_that_disagrees_with_the_configs_is_found(copy, key, value, needle):
    kv = {key: value}
    if key in ("dt", "write_every"):  # keep dt × write_every = frame_dt, so only the config can tell
        kv = {"dt": 0.004, "write_every": 5}
    _edit_meta(copy, **kv)
    p = _problems(copy)
    assert any(needle in x for x in p), p
    if key not in ("default_connectivity_radius",):
        assert sum("train.h5:" in x and key in x for x in p) == 4  # every group of train says so


def test_unreadable_chunks_are_reported_per_file_and_group_and_validate_goes_on(copy, capsys):
    flip_chunk(copy / "test.h5", "00001", "position", 3)
    flip_chunk(copy / "train.h5", "00002", "alpha", 5)
    with h5py.File(copy / "valid.h5", "r+") as f:  # an independent problem after them
        f.move("00000", "00009")
    assert main(["validate", str(copy)]) == 1
    out = capsys.readouterr().out
    assert "test.h5:00001/position: unreadable (" in out
    assert "train.h5:00002/alpha: unreadable (" in out
    assert "valid.h5: trajectory groups must be exactly" in out  # it went on
    assert "statistics not checked: train.h5 has unreadable trajectories (00002)" in out
    assert "Traceback" not in out


def test_an_unfinished_run_is_found(copy):
    man = json.loads((copy / "manifest.json").read_text())
    man["complete"] = False
    (copy / "manifest.json").write_text(json.dumps(man))
    assert any("unfinished" in x for x in _problems(copy))
