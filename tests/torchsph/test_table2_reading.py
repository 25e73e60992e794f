"""benchmarks/paper/table2_capabilities.py's readings: ``--reading paper`` builds every check's scenes with the
viscosity numbers as ν (``viscosity_units: kinematic``) at s = 8 cm, ``pas`` leaves them as they were."""
import copy
import math

import pytest

from benchmarks.paper import table2_capabilities as T
from torchsph.config import load_config


def _scenes(m, reading):
    raws, relax, _ = T.high_viscosity_scenes(m, 0.008, reading)
    raws = raws + [T.reading_columns(m, reading), T.reading_rheology(m, reading)]
    raws += [T.separation_scene(m, rho=rho, reading=reading) for rho in T.SEP_RHO]
    return raws, relax


def _resolved(raw):
    return load_config({"scenes": [copy.deepcopy(raw)]})[0]


@pytest.mark.parametrize("m", T.METHODS)
def test_paper_reading_builds_every_check_kinematic_at_8_cm(m):
    raws, relax = _scenes(m, T.Reading("paper"))
    pas, _ = _scenes(m, T.PAS)
    assert len(raws) == 6
    for raw, r0 in zip(raws, pas):
        sc = _resolved(raw)
        assert sc.material.viscosity_units == "kinematic", raw["name"]
        assert math.isclose(2 * sc.particle_radius, 0.08, rel_tol=1e-9), raw["name"]
        assert sc.material.ct_integrator == ("semi_implicit" if m == "ours" else _resolved(r0).material.ct_integrator)
        assert sc.material.bonded_drag is False
        # the numbers are the Pa s reading's, times kept, lengths by one factor per check
        assert raw["dt"] == r0["dt"]
        assert raw["t_end"] == (pytest.approx(0.948) if "eta10" in raw["name"] else r0["t_end"])
        assert raw["phases"] == r0["phases"] and raw.get("viscosity") == r0.get("viscosity")
        f = 0.08 / (2 * r0["particle_radius"])
        assert math.isclose(raw["boundaries"][0]["max"][0], f * r0["boundaries"][0]["max"][0], rel_tol=1e-9)
        # the fall (and so the speed bound) is the scaled one
        assert raw["solver"]["stability"]["max_speed"] > 2.5 * r0["solver"]["stability"]["max_speed"]
    for r in relax:  # the relaxation scenes of check 1 share its geometry
        assert math.isclose(2 * r["particle_radius"], 0.08, rel_tol=1e-9)


def test_pas_reading_is_unchanged_and_bonded_drag_is_ours_only():
    """``pas`` is today's scenes (the Reading is a no-op); ``--bonded-drag`` reaches ours' material only."""
    assert T.PAS.apply(T.columns_scene("ours"), 0.01) == T.columns_scene("ours")
    bd = T.Reading("pas", bonded_drag=True)
    assert _resolved(T.reading_columns("ours", bd)).material.bonded_drag is True
    assert _resolved(T.reading_columns("imm", bd)).material.bonded_drag is False
    with pytest.raises(ValueError, match="reading must be one of"):
        T.Reading("si")
