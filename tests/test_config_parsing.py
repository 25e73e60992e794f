"""Strict parsing of scene files and --set overrides (issue 10 item 5): numbers, booleans, duplicate
keys, non-finite and non-integral values, --set type errors — all one-line ConfigErrors."""
import pytest

from torchsph.config import ConfigError, load_config

from .helpers import dam_scene

SCENE = """\
dim: 2
method: dfsph_ev
particle_radius: 0.01
dt: {dt}
t_end: 0.05
frame_dt: 0.01
domain: {{min: [-0.1, -0.1], max: [0.9, 1.0]}}
boundaries:
  - {{shape: box, min: [0.0, 0.0], max: [0.8, 0.5], open_top: {open_top}}}
fluids:
  - {{shape: box, min: [0.0, 0.0], max: [0.3, 0.3]}}
{extra}"""


def _write(tmp_path, dt="1.0e-3", open_top="true", extra=""):
    p = tmp_path / "scene.yaml"
    p.write_text(SCENE.format(dt=dt, open_top=open_top, extra=extra))
    return p


def _one_line_error(fn, *needles):
    with pytest.raises(ConfigError) as e:
        fn()
    msg = str(e.value)
    assert "\n" not in msg, msg
    for n in needles:
        assert n in msg, msg
    return msg


@pytest.mark.parametrize("text,value", [("2e-3", 2e-3), ("1e-3", 1e-3), (".001", 1e-3), ("1.e-3", 1e-3)])
def test_exponent_numbers_are_numbers(tmp_path, text, value):
    """YAML 1.1 reads 2e-3 as a string; scene files read it as the number it is."""
    cfg = load_config(_write(tmp_path, dt=text))
    assert cfg[0].dt == pytest.approx(value)


def test_duplicate_key_is_an_error(tmp_path):
    p = _write(tmp_path, extra="t_end: 0.1\n")
    _one_line_error(lambda: load_config(p), "duplicate key 't_end'")


@pytest.mark.parametrize("word", ["no", "yes", "off", "'no'", '"false"'])
def test_booleans_are_strict(tmp_path, word):
    """Only true/false are booleans: `no` (YAML 1.1 false) and the string "no" are refused, not read as true."""
    p = _write(tmp_path, open_top=word)
    _one_line_error(lambda: load_config(p), "boundaries[0].open_top", "expected true or false")


def test_sphere_solid_string_is_refused():
    raw = dam_scene(boundaries=[{"shape": "sphere", "center": [0.6, 0.6], "radius": 0.05, "solid": "no"}])
    _one_line_error(lambda: load_config(raw), "boundaries[0].solid", "expected true or false")


@pytest.mark.parametrize("key,value", [("solver.max_iterations", ".inf"), ("seed", ".nan"), ("t_end", ".inf"),
                                       ("solver.max_iterations", "2.5"), ("material.C_d0", ".nan")])
def test_non_finite_and_non_integral_values(tmp_path, key, value):
    p = _write(tmp_path)
    _one_line_error(lambda: load_config(p, [f"{key}={value}"]), key)


@pytest.mark.parametrize("override,needle", [("dim.a.b=1", "--set dim.a.b"), ("fluids.7.alpha=[1]", "--set fluids.7"),
                                             ("noequals", "key=value")])
def test_set_type_errors_are_one_line(tmp_path, override, needle):
    p = _write(tmp_path)
    _one_line_error(lambda: load_config(p, [override]), needle)


def test_set_on_a_file_that_is_not_a_mapping(tmp_path):
    p = tmp_path / "n.yaml"
    p.write_text("42\n")
    _one_line_error(lambda: load_config(p, ["t_end=1"]), "top level = 42")
