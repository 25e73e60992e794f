"""Units in the files (issue 26 item 3): every dataset of a trajectory file carries its SI ``units`` attribute,
the scene attributes carry ``viscosity_units``, the viscosity dataset says how the scene read its numbers (per
scene of a batch), ``torchsph repair`` keeps the attributes, and ``render --color viscosity`` labels by them."""
import warnings

import h5py
import pytest

from torchsph.config import load_config
from torchsph.io import read_trajectory, repair_trajectory
from torchsph.io.layout import DATASET_UNITS
from torchsph.simulate import simulate

from ..helpers import dam_scene


def _scene(name, units, dim=2):
    raw = dam_scene(method="ours", r=0.02, col=(0.2, 0.2), dt=1e-3, t_end=0.02, frame_dt=0.01, name=name,
                    phases=[{"name": "water", "density": 1000.0, "viscosity": 0.001},
                            {"name": "polymer", "density": 1000.0, "viscosity": 0.01}],
                    material={"viscosity_units": units, "eta0": 0.01, "eta_max": 0.01, "alpha0": 0.0},
                    fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.2], "alpha": [0.0, 1.0]}])
    return raw


def _datasets(g, prefix=""):
    out = {}
    for k, v in g.items():
        if isinstance(v, h5py.Dataset):
            out[prefix + k] = v
        elif isinstance(v, h5py.Group):
            out.update(_datasets(v, prefix + k + "/"))
    return out


def _units(path):
    with h5py.File(path, "r") as f:
        return {name: {p: ds.attrs.get("units") for p, ds in _datasets(f[name]).items()}
                for name in f if isinstance(f[name], h5py.Group)}, \
            {name: f[name].attrs.get("viscosity_units") for name in f if isinstance(f[name], h5py.Group)}


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """A batch of a kinematic and a dynamic `ours` scene, written by ``torchsph run``'s writer."""
    path = tmp_path_factory.mktemp("units") / "run.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(load_config({"scenes": [_scene("kin", "kinematic"), _scene("dyn", "dynamic")]}), out=path)
    assert res.status == ["ok", "ok"]
    return path


def test_every_dataset_of_a_run_carries_its_units(run_file):
    units, readings = _units(run_file)
    assert readings == {"kin": "kinematic", "dyn": "dynamic"}
    for name, u in units.items():
        missing = [p for p, v in u.items() if v is None]
        assert not missing, (name, missing)
        assert u["position"] == "m" and u["velocity"] == "m/s" and u["alpha"] == "1" and u["conformation"] == "1"
        assert u["diagnostics/time"] == "s" and u["diagnostics/kinetic_energy"] == "J/m"  # 2D: per unit depth
        assert u["diagnostics/phase_volume"] == "m^2" and u["diagnostics/dt"] == "s"
    assert units["kin"]["viscosity"] == "m^2/s" and units["dyn"]["viscosity"] == "Pa s"
    # the two scenes read the same numbers differently: the kinematic polymer is ρ = 1000 times stiffer, and its
    # viscosity dataset holds the number as read (ν, m²/s)
    t = read_trajectory(run_file)
    fl = t["kin"].particle_type == 0
    assert abs(float(t["kin"]["viscosity"][-1][fl].mean()) - 0.01) < 1e-6
    assert abs(float(t["dyn"]["viscosity"][-1][fl].mean()) - 0.01) < 1e-6
    assert t["kin"].dataset_attrs["viscosity"]["units"] == "m^2/s"


def test_every_declared_dataset_has_a_unit():
    from torchsph.schema import DIAGNOSTICS, FIELDS

    assert set(FIELDS) | {f"diagnostics/{k}" for k in DIAGNOSTICS} <= set(DATASET_UNITS)


def test_repair_keeps_the_dataset_attributes(run_file, tmp_path):
    out = repair_trajectory(run_file, out=tmp_path / "repaired.h5")
    assert _units(out) == _units(run_file)


def test_render_labels_viscosity_by_the_files_units(run_file, tmp_path):
    pytest.importorskip("matplotlib")
    from torchsph import render as R

    for scene, label in (("kin", "m²/s"), ("dyn", "Pa s")):
        with h5py.File(run_file, "r") as f:
            assert label in R.viscosity_label([f[scene]])
    with h5py.File(run_file, "r") as f, pytest.raises(ValueError, match="render them one at a time"):
        R.viscosity_label([f["kin"], f["dyn"]])
    R.render(run_file, tmp_path / "k.png", color="viscosity", scene="kin")
