"""benchmarks/lib/figure_verdicts.py: each figure's criteria on hand-made series (no simulation)."""
import numpy as np
import pytest

from benchmarks.lib import figure_verdicts as fv


def test_ball_bounce_on_a_hand_made_drop():
    # floor surface at 0, s = 0.1; the lowest particle reaches 0.05 (within s) at frame 2 = contact;
    # the centroid falls 1.0 -> 0.6 by contact, reaches its lowest 0.5 at frame 3, then rises to 0.7:
    # rise 0.2 / fall 0.4 = 0.5; the lowest particle lifts from 0.05 to 0.2: lift 0.15
    t = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    y_min = [0.6, 0.3, 0.05, 0.02, 0.1, 0.2]
    y_c = [1.0, 0.8, 0.6, 0.5, 0.6, 0.7]
    b = fv.ball_bounce(t, y_min, y_c, floor_surface=0.0, s=0.1)
    assert b["contact_t"] == 0.2
    assert b["fall"] == pytest.approx(0.4) and b["rise"] == pytest.approx(0.2)
    assert b["rise_ratio"] == pytest.approx(0.5)
    assert b["lift"] == pytest.approx(0.15)
    # a body that never comes within s of the floor has no contact and no bounce
    assert fv.ball_bounce(t, [1.0] * 6, y_c, 0.0, 0.1)["rise_ratio"] == 0.0


def test_fig06_criteria_thresholds():
    s = 0.08
    ball = {"rise_ratio": 0.3, "lift": 0.1}
    # widths 2.0 > 1.9 > 1.81: steps 0.10 and 0.09 (both ≥ s = 0.08)
    crit = fv.fig06_criteria(ball, {"eta1": 2.0, "eta5": 1.9, "eta15": 1.81}, {"eta1": 0.5, "ball": 0.2}, s)
    assert [c["pass"] for c in crit] == [True, True, True, True]
    assert crit[2]["value"] == pytest.approx([0.1, 0.09])
    assert fv.verdict(crit)
    # a step of 0.07 < s fails the row; a clearance of 0.05 < s means a body touched a wall
    crit = fv.fig06_criteria({"rise_ratio": 0.2, "lift": 0.07}, {"eta1": 2.0, "eta5": 1.93, "eta15": 1.8},
                             {"eta1": 0.05}, s)
    assert [c["pass"] for c in crit] == [False, False, False, False]
    assert not fv.verdict(crit)


def test_fig12_criteria_read_the_frame_at_the_stop():
    t = np.arange(0, 4.01, 0.5)            # 0 .. 4 s
    M = np.array([0.0, 0.3, 0.6, 0.8, 0.85, 0.9, 0.88, 0.86, 0.84])  # M(2.5 s) = 0.9, M(4) = 0.84
    crit = fv.fig12_criteria(t, M, t_s=2.5)
    assert crit[0]["value"] == pytest.approx(1.5) and crit[0]["pass"]
    assert crit[1]["value"] == pytest.approx(0.9) and crit[1]["pass"]
    assert crit[2]["value"] == pytest.approx(-0.06) and not crit[2]["pass"]   # lost more than 0.05
    assert not fv.fig12_criteria(t, M, None)[0]["pass"]


def test_fig01_spearman_bound():
    # growth falls with ν except one swap: ranks of growth (4, 3, 1, 2) against ν (1, 2, 3, 4):
    # d = (3, 1, -2, -2), Σd² = 18, ρ = 1 − 6·18/(4·15) = −0.8 > −0.9: not ordered
    growth = {"a": 4.0, "b": 3.0, "c": 1.0, "d": 2.0}
    nu = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0}
    crit = fv.fig01_criteria(growth, nu)
    assert crit[0]["value"] == pytest.approx(-0.8) and not crit[0]["pass"]
    growth["c"], growth["d"] = 2.0, 1.0
    assert fv.fig01_criteria(growth, nu)[0]["pass"]


def test_fig07_and_fig11_criteria():
    crit = fv.fig07_criteria({"thinning": 3.0, "newtonian": 2.0, "thickening": 1.0},
                             {"thinning": 9.0, "newtonian": 8.0, "thickening": 7.0}, plate_end=10.0,
                             plate_over_block=21.2)
    assert crit[0]["pass"] and crit[1]["pass"] and crit[1]["value"] == pytest.approx(-1.0)
    crit = fv.fig07_criteria({"thinning": 2.0, "newtonian": 2.5, "thickening": 1.0},
                             {"thinning": 11.0, "newtonian": 8.0, "thickening": 7.0}, 10.0, 21.2)
    assert not crit[0]["pass"] and not crit[1]["pass"]
    ok = fv.fig11_criteria("unstable: speed", "ok", 0.95)
    assert fv.verdict(ok)
    assert [c["pass"] for c in fv.fig11_criteria("ok", "ok", 0.85)] == [False, True, False]


def test_fig09_needs_two_periods():
    c = {"coiling": True, "foot_spread_m": 0.3, "jet_width_m": 0.4, "frequency_hz": 1.5, "t_from": 1.0,
         "t_to": 2.0}
    crit = fv.fig09_criteria(c)
    assert crit[2]["value"] == pytest.approx(1.5) and not crit[2]["pass"]  # 1.5 Hz over 1 s: 1.5 periods
    c["t_to"] = 3.0
    assert fv.verdict(fv.fig09_criteria(c))


def test_paper_reading_configs_are_generated_from_their_variants():
    """configs/scenes/<fig>_2d.yaml is what benchmarks/paper/paper_scale.py makes of <fig>_2d_pas.yaml: every
    scene kinematic, s = 8 cm, lengths × 0.08/s_variant."""
    import yaml

    from benchmarks.lib import ROOT
    from benchmarks.paper import paper_scale

    assert paper_scale.main(["--check"]) == 0
    for fig, (stem, _, _) in paper_scale.FIGURES.items():
        doc = yaml.safe_load((ROOT / "configs" / "scenes" / f"{stem}.yaml").read_text())
        var = yaml.safe_load((ROOT / "configs" / "scenes" / f"{stem}_pas.yaml").read_text())
        scenes = paper_scale._scenes(doc)
        assert all(sc["material"]["viscosity_units"] == "kinematic" for sc in scenes), fig
        assert paper_scale.spacing_of(doc) == pytest.approx(0.08), fig
        f = 0.08 / paper_scale.spacing_of(var)
        d0, d1 = paper_scale._scenes(var)[0]["domain"], scenes[0]["domain"]
        assert np.allclose(np.asarray(d1["max"]), f * np.asarray(d0["max"])), fig
        # the viscosity numbers are the paper's, unchanged
        assert scenes[0]["phases"] == paper_scale._scenes(var)[0]["phases"], fig


def test_froude_scaling_keeps_a_moving_wall_in_step_with_the_run():
    """With time factor √f a wall's velocity scales by f/√f and its angular velocity by 1/√f: it sweeps the same
    fraction of the scene in the same fraction of the run (Froude similarity)."""
    from benchmarks.paper import paper_scale

    doc = {"particle_radius": 0.005, "t_end": 2.0,
           "boundaries": [{"shape": "polygon", "vertices": [[0.1, 0.1], [0.2, 0.1], [0.2, 0.2]],
                           "motion": {"rotate": {"center": [0.15, 0.15], "omega": 6.0, "start": 0.3, "stop": 2.5}}},
                          {"shape": "box", "min": [0, 0], "max": [1, 1],
                           "motion": {"translate": {"velocity": [0.5, 0.0], "start": 0.0, "stop": 1.0}}}]}
    f, tf = 16.0, 4.0
    out = paper_scale.scale_doc(doc, f, tf)
    rot, tra = out["boundaries"][0]["motion"]["rotate"], out["boundaries"][1]["motion"]["translate"]
    assert rot["omega"] == pytest.approx(6.0 / tf) and rot["center"] == [2.4, 2.4]
    assert (rot["start"], rot["stop"], out["t_end"]) == pytest.approx((0.3 * tf, 2.5 * tf, 2.0 * tf))
    assert tra["velocity"] == pytest.approx([0.5 * f / tf, 0.0])
    # the angle turned and the distance moved, in units of the scene, are those of the variant
    assert rot["omega"] * (rot["stop"] - rot["start"]) == pytest.approx(6.0 * 2.2)
    assert tra["velocity"][0] * tra["stop"] / f == pytest.approx(0.5 * 1.0)
    # time factor 1 (every figure but Fig. 9): angular velocities unchanged, velocities × f
    same = paper_scale.scale_doc(doc, f, 1.0)["boundaries"]
    assert same[0]["motion"]["rotate"]["omega"] == 6.0 and same[1]["motion"]["translate"]["velocity"][0] == 8.0


def test_cross_inversion_recovers_the_shear_rate():
    """benchmarks/experiments/shear_rates_from_trajectory.py inverts eq. 31 exactly in the thickening interval."""
    import torch

    from benchmarks.experiments.shear_rates_from_trajectory import invert_cross
    from torchsph.rheology import effective_viscosity

    a2 = torch.full((5,), 0.9, dtype=torch.float64)
    g = torch.tensor([0.05, 0.5, 2.0, 7.0, 40.0], dtype=torch.float64)
    eta = effective_viscosity(a2, g, 2.0, 5.0, 0.65, 0.5, 1.0).numpy()
    A = effective_viscosity(a2, torch.zeros_like(g), 2.0, 5.0, 0.65, 0.5, 1.0).numpy()
    B = effective_viscosity(a2, torch.full_like(g, 1e12), 2.0, 5.0, 0.65, 0.5, 1.0).numpy()
    assert np.allclose(invert_cross(eta, A, B, 0.5, 1.0), g.numpy(), rtol=1e-6)
