"""Scene configuration: defaults, batching, overrides and one-line errors naming key and value."""
import copy
from pathlib import Path

import pytest
import yaml

from torchsph.config import ConfigError, load_config
from torchsph.scene import build_batch

from ..helpers import dam_scene

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["dam_break_2d", "dam_break_3d", "tank_2d"])
def test_shipped_scenes_load_and_sample(name):
    cfg = load_config(ROOT / "configs" / "scenes" / f"{name}.yaml")
    b = build_batch(cfg)
    assert b.fluid.x.shape[0] > 100 and b.walls.num > 100


def test_embedded_demo_equals_shipped_scene():
    assert (ROOT / "torchsph" / "data" / "dam_break_2d.yaml").read_text() == \
        (ROOT / "configs" / "scenes" / "dam_break_2d.yaml").read_text()


def test_design_example_keys_are_accepted():
    """The keys architecture.md §8 lists work as written (method ours, material block, motions, shapes)."""
    raw = {
        "dim": 2, "method": "ours", "particle_radius": 0.01, "dt": 0.001, "t_end": 1.0, "frame_dt": 0.01,
        "gravity": [0.0, -9.81], "seed": 0, "periodic": [False, False], "domain": {"min": [0, 0], "max": [4, 3]},
        "solver": {"max_volume_error": 5.0e-4, "max_divergence_error": 1.0e-3, "min_iterations": 2,
                   "max_iterations": 100},
        "phases": [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                   {"name": "polymer", "density": 1000.0, "viscosity": 1.0}],
        "material": {"C_d0": 0.6, "C_f": 0.015, "beta0": 0.25, "alpha0": 0.55, "eta0": 6.0, "eta_max": 10.0,
                     "relaxation_time": 0.006, "cross_l": 1.0, "cross_N": 2.0, "kappa_n": 1.2, "epsilon": 1.0e-6,
                     "dynamic_drag": True},
        "viscosity": 0.01,
        "boundaries": [
            {"shape": "box", "min": [0.1, 0.1], "max": [3.9, 2.9], "open_top": True},
            {"shape": "plate", "center": [2, 1], "size": [1.0, 0.05], "angle_deg": -30},
            {"shape": "polygon", "vertices": [[3.0, 2.0], [3.4, 2.0], [3.4, 2.1]],
             "motion": {"rotate": {"center": [3.2, 2.05], "omega": 6.28}}},
            {"shape": "box", "min": [0.5, 2.5], "max": [0.7, 2.7],
             "motion": {"translate": {"velocity": [0.5, 0.0], "start": 0.2, "stop": 1.5}}},
        ],
        "fluids": [
            {"shape": "box", "min": [0.2, 0.1], "max": [0.6, 1.0], "alpha": [1.0, 0.0], "velocity": [0, 0]},
            {"shape": "sphere", "center": [2, 2], "radius": 0.3, "alpha": [0.3, 0.7]},
            {"shape": "text", "text": "SCA", "origin": [1.0, 1.6], "height": 0.3, "alpha": [0.1, 0.9]},
        ],
    }
    cfg = load_config(raw)
    assert cfg[0]["material"]["C_d0"] == 0.6 and cfg[0]["material"]["convected_form"] == "upper"
    b = build_batch(cfg)
    assert (b.walls.ptype == 2).any()
    assert b.fluid.alpha.shape[1] == 2


BAD = [
    ({"bogus": 1}, "bogus"),
    ({"particle_radius": -0.01}, "particle_radius = -0.01"),
    ({"particle_radius": "big"}, "particle_radius = 'big'"),
    ({"dt": 0}, "dt = 0"),
    ({"dt": "sometimes"}, "dt = 'sometimes'"),
    ({"method": "magic"}, "method = 'magic'"),
    ({"solver": {"max_iterations": 0}}, "solver.max_iterations = 0"),
    ({"solver": {"tolerance": 1}}, "solver.tolerance"),
    ({"material": {"C_d0": 1.5}}, "material.C_d0 = 1.5"),
    ({"fluids": []}, "fluids = []"),
    ({"fluids": [{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "alpha": [0.5, 0.6]}]}, "alpha"),
    ({"fluids": [{"shape": "cube", "min": [0, 0], "max": [1, 1]}]}, "fluids[0].shape = 'cube'"),
    ({"fluids": [{"shape": "box", "min": [0, 0], "max": [-1, 1]}]}, "fluids[0].max[0]"),
    ({"fluids": [{"shape": "box", "min": [0, 0], "max": [0.3, 0.3], "colour": 1}]}, "fluids[0].colour"),
    ({"gravity": [0, -9.81, 0]}, "gravity"),
    ({"domain": {"min": [0, 0]}}, "domain"),
    ({"frame_dt": 10.0}, "frame_dt = 10.0"),
    ({"boundaries": [{"shape": "sphere", "center": [0.5, 0.5], "radius": -1}]}, "boundaries[0].radius = -1"),
    ({"boundaries": [{"shape": "box", "min": [0, 0], "max": [1, 1], "motion": {"spin": {}}}]}, "motion.spin"),
]


@pytest.mark.parametrize("patch,needle", BAD)
def test_bad_values_give_one_line_errors(patch, needle):
    raw = dam_scene()
    raw.update(copy.deepcopy(patch))
    with pytest.raises(ConfigError) as e:
        load_config(raw)
    msg = str(e.value)
    assert "\n" not in msg
    assert needle in msg, msg


def test_fluid_outside_domain_and_overlapping_wall():
    raw = dam_scene(domain={"min": [-0.1, -0.1], "max": [0.25, 1.0]})
    with pytest.raises(ConfigError, match="outside the domain"):
        build_batch(load_config(raw))
    raw = dam_scene(boundaries=[{"shape": "plate", "center": [0.15, 0.15], "size": [0.2, 0.04], "angle_deg": 0}])
    with pytest.raises(ConfigError, match=r"boundaries\[0\] overlaps the fluid"):
        build_batch(load_config(raw))


def test_overrides_and_scenes_batching(tmp_path):
    a, b = dam_scene(name="a"), dam_scene(name="b", viscosity=0.1)
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump({"scenes": [a, b]}))
    cfg = load_config(path, ["t_end=0.05", "scenes.1.material.C_d0=0.25", "fluids.0.velocity=[0.5, 0.0]"])
    assert [c["t_end"] for c in cfg] == [0.05, 0.05]
    assert cfg[1]["material"]["C_d0"] == 0.25 and cfg[0]["material"]["C_d0"] == 0.6
    assert cfg[0]["fluids"][0]["velocity"] == [0.5, 0.0]
    with pytest.raises(ConfigError, match="key=value"):
        load_config(path, ["t_end"])
    c = dam_scene(name="c", dim=2, particle_radius=0.02)
    path.write_text(yaml.safe_dump({"scenes": [a, c]}))
    with pytest.raises(ConfigError, match=r"scenes\[1\]\.particle_radius"):
        load_config(path)


def test_embedded_scenes_are_tracked_and_load():
    """Every scene the commands embed (torchsph demo, surrogate pipeline) ships with the package."""
    for name in ("dam_break_2d", "mixing_2d"):
        p = ROOT / "torchsph" / "data" / f"{name}.yaml"
        assert p.is_file(), p
        cfg = load_config(p)
        assert build_batch(cfg).fluid.x.shape[0] > 100
    assert (ROOT / "torchsph" / "data" / "mixing_2d.yaml").read_text() == \
        (ROOT / "configs" / "scenes" / "mixing_2d.yaml").read_text()
