"""Strict parsing of scene files and --set overrides (issue 10 item 5): numbers, booleans, duplicate
keys, non-finite and non-integral values, --set type errors — all one-line ConfigErrors."""
import pytest

from torchsph.config import ConfigError, load_config

from ..helpers import dam_scene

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


# ----------------------------------------------------------------------------- time grid (issue 10 item 5)
@pytest.mark.parametrize("dt,frame_dt,nearest", [(0.003, 0.01, "0.009 or 0.012"), (0.002, 0.003, "0.002 or 0.004"),
                                                  (0.0015, 0.01, "0.009 or 0.0105")])
def test_frame_dt_that_is_not_a_whole_number_of_steps_is_an_error(tmp_path, dt, frame_dt, nearest):
    """The run loop would shorten every step to land on the frame times (a dt nobody asked for)."""
    p = _write(tmp_path, dt=str(dt))
    _one_line_error(lambda: load_config(p, [f"frame_dt={frame_dt}", "t_end=0.06"]), "frame_dt =",
                    f"not a whole number of steps dt = {dt:g}", nearest)


@pytest.mark.parametrize("dt,frame_dt", [(0.002, 0.02), (0.001, 0.1), (1e-4, 0.03), (3e-4, 0.0012)])
def test_whole_numbers_of_steps_are_accepted_despite_rounding(tmp_path, dt, frame_dt):
    cfg = load_config(_write(tmp_path, dt=str(dt)), [f"frame_dt={frame_dt}", f"t_end={10 * frame_dt}"])
    assert cfg[0].frame_dt == frame_dt


def test_adaptive_dt_needs_no_whole_number_of_steps(tmp_path):
    assert load_config(_write(tmp_path, dt="cfl"), ["frame_dt=0.0137", "t_end=0.0548"])[0].dt == "cfl"


def test_t_end_that_is_not_a_whole_number_of_frames_is_rounded_down_with_a_warning(tmp_path):
    with pytest.warns(UserWarning, match=r"t_end = 0.055 is not a whole number of frames .* the run ends at the "
                                         r"last frame, t = 0.05 \(6 frames\)"):
        cfg = load_config(_write(tmp_path), ["t_end=0.055"])
    from torchsph.schema import n_frames
    assert n_frames(cfg[0].t_end, cfg[0].frame_dt) == 6


# ----------------------------------------------------------------------------- periodic walls (issue 10 item 5)
def _smoke_tank(**over):
    from pathlib import Path

    import yaml

    smoke = Path(__file__).resolve().parents[2] / "configs" / "datagen" / "smoke.yaml"
    raw = yaml.safe_load(smoke.read_text())["scene"]
    raw.update(t_end=0.1, frame_dt=0.02, periodic=[True, False], **over)
    return raw


@pytest.mark.parametrize("xmin,xmax", [(0.0, 0.8), (-0.04, 0.84), (-0.05, 0.85)])
def test_walls_that_cross_a_periodic_axis_are_refused(xmin, xmax):
    """The smoke tank (box walls 2 layers of 0.04 outside [0, 0.8]) periodic in x with the domain cut inside its
    walls: wall particles land on each other through the periodic images (measured: unstable in the first step
    for [0, 0.8] and [-0.04, 0.84])."""
    raw = _smoke_tank(domain={"min": [xmin, -0.16], "max": [xmax, 0.92]})
    _one_line_error(lambda: load_config(raw), "boundaries[0] = 'box'", "[-0.08, 0.88] on periodic axis 0",
                    "walls may not cross a periodic axis")


def test_walls_inside_a_periodic_axis_and_channel_plates_are_accepted():
    load_config(_smoke_tank())  # the shipped domain holds the tank's walls
    load_config(_smoke_tank(domain={"min": [-0.08, -0.16], "max": [0.88, 0.92]}))  # walls end at the domain's ends
    from ..flows import channel_scene

    load_config(channel_scene("dfsph_ev", nx=8, ny=10, t_end=0.01, dt=0.001))  # plates spanning the period exactly
    raw = channel_scene("dfsph_ev", nx=8, ny=10, t_end=0.01, dt=0.001)
    raw["boundaries"][0]["size"][0] *= 1.25  # a plate longer than the period overlaps itself
    _one_line_error(lambda: load_config(raw), "boundaries[0] = 'plate'", "walls may not cross a periodic axis")


# ----------------------------------------------------------------------------- scene names (issue 10 item 4)
@pytest.mark.parametrize("name", ["a/b", "/abs", ".", "..", "x\0y"])
def test_scene_names_must_be_single_hdf5_names(name):
    _one_line_error(lambda: load_config(dam_scene(name=name)), "name =", "single HDF5 name")


def test_scene_names_are_unique_in_a_batch():
    raw = {"scenes": [dam_scene(name="a"), dam_scene(name="a")]}
    _one_line_error(lambda: load_config(raw), "scenes[1].name = 'a'", "must be unique")
    raw = {"scenes": [dam_scene(), dam_scene(name="00000")]}  # an explicit name equal to a default one
    _one_line_error(lambda: load_config(raw), "scenes[1].name = '00000'")
    assert [s.name for s in load_config({"scenes": [dam_scene(name="a b"), dam_scene()]})] == ["a b", "00001"]
