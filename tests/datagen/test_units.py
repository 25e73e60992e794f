"""Units in a datagen split (issue 26 item 3): every dataset of every trajectory group carries the SI ``units``
attribute the solver's file gave it, and the group attributes carry ``viscosity_units``; the split stays
readable by the LagrangeBench-layout reader (extra attributes only)."""
import h5py

from datagen import lagrangebench as lb


def _datasets(g, prefix=""):
    out = {}
    for k, v in g.items():
        if isinstance(v, h5py.Dataset):
            out[prefix + k] = v
        elif isinstance(v, h5py.Group):
            out.update(_datasets(v, prefix + k + "/"))
    return out


def test_every_dataset_of_a_split_carries_its_units(smoke_reference):
    for split in ("train", "valid", "test"):
        with h5py.File(smoke_reference / f"{split}.h5", "r") as f:
            for name, g in f.items():
                ds = _datasets(g)
                missing = [p for p, d in ds.items() if "units" not in d.attrs]
                assert not missing, (split, name, missing)
                u = {p: d.attrs["units"] for p, d in ds.items()}
                assert u["position"] == "m" and u["velocity"] == "m/s" and u["alpha"] == "1"
                assert u["diagnostics/time"] == "s" and u["particle_type"] == "1"
                reading = g.attrs["viscosity_units"]
                assert reading in ("dynamic", "kinematic")
                if "viscosity" in u:
                    assert u["viscosity"] == {"dynamic": "Pa s", "kinematic": "m^2/s"}[reading]
                lb.real_count(g["particle_type"][()])  # the layout's reader still reads it
