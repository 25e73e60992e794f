"""The observed convergence order of benchmarks/paper/convergence.py against hand-computed values (issue 21 item 5)."""
import math

import pytest

from benchmarks.paper.convergence import check_sets, observed_order, scalars, sets_for, study, variant_key


def test_second_order_values_give_order_two_and_the_limit():
    # f(h) = 3 + 0.4 h^2 at h = 1, 1/sqrt2, 1/2: 3.4, 3.2, 3.1 -> differences 0.2, 0.1 -> p = ln 2 / ln sqrt2 = 2
    r = observed_order(3.4, 3.2, 3.1)
    assert r["order"] == pytest.approx(2.0, abs=1e-12)
    assert r["extrapolated"] == pytest.approx(3.0, abs=1e-12)  # 3.1 - 0.1/(2 - 1)


def test_first_order_and_decreasing_values():
    # f(h) = 1 - h: 0, 1 - 1/sqrt2, 0.5 -> ratio of differences sqrt2 -> p = 1, limit 1
    r = observed_order(0.0, 1 - 1 / math.sqrt(2), 0.5)
    assert r["order"] == pytest.approx(1.0, abs=1e-12)
    assert r["extrapolated"] == pytest.approx(1.0, abs=1e-12)


def test_oscillating_or_flat_values_have_no_order():
    assert observed_order(1.0, 2.0, 1.5) == {"order": None, "extrapolated": None}
    assert observed_order(1.0, 1.0, 1.0) == {"order": None, "extrapolated": None}
    assert observed_order(1.0, float("nan"), 1.0)["order"] is None


def test_scalars_flatten_lists_and_dicts_and_skip_statuses():
    crit = [{"name": "a", "value": 1.5}, {"name": "steps", "value": [0.2, 0.3]},
            {"name": "x_f", "value": {"thinning": -1.0}}, {"name": "status", "value": "ok"},
            {"name": "flag", "value": True}, {"name": "front (plate / block = 21.2) [m]", "value": -44.8}]
    assert scalars(crit) == {"a": 1.5, "steps[0]": 0.2, "steps[1]": 0.3, "x_f[thinning]": -1.0, "front [m]": -44.8}


def test_a_verdict_that_flips_between_the_two_finest_sizes_is_unresolved():
    def row(v, ok, status="ok"):
        return {"criteria": [{"name": "m", "value": v}], "verdict": ok, "status": {"a": status}}
    assert study("f", [row(1.0, False), row(0.9, True), row(0.85, False)])["verdict"] == "unresolved"
    assert study("f", [row(1.0, False), row(0.9, True), row(0.85, True)])["verdict"] == "reproduced"
    assert study("f", [row(1.0, True), row(0.9, False), row(0.85, False)])["verdict"] == "not reproduced"
    # a verdict at a size where a run ended unstable names it
    v = study("f", [row(1.0, True), row(0.9, True, "unstable: speed"), row(0.85, True)])["verdict"]
    assert v == "reproduced (unstable runs: s/√2: a)"


def test_overrides_apply_to_every_config_or_to_the_one_named():
    sets = ["material.artificial_stress=true", "fig06_viscoelastic_2d:material.ct_integrator=semi_implicit"]
    assert sets_for("fig06_viscoelastic_2d", sets) == ["material.artificial_stress=true",
                                                       "material.ct_integrator=semi_implicit"]
    assert sets_for("fig06_ball_2d", sets) == ["material.artificial_stress=true"]
    assert sets_for("fig06_ball_2d", ["fig06_viscoelastic_2d:t_end=1"]) == []


def test_overrides_that_name_no_config_or_a_size_are_refused_and_keys_name_only_what_applied():
    assert check_sets(["fig06"], ["fig06_viscoelastic_2d:material.ct_integrator=semi_implicit"]) is None
    assert "no config" in check_sets(["fig06"], ["fig6_viscoelastic_2d:material.ct_integrator=semi_implicit"])
    assert "particle_radius" in check_sets(["fig07"], ["particle_radius=0.01"])
    sets = ["fig06_viscoelastic_2d:material.ct_integrator=semi_implicit"]
    assert variant_key("fig07", sets) == "fig07"  # the override never touched Fig. 7's config
    assert variant_key("fig06", sets) == "fig06[fig06_viscoelastic_2d:material.ct_integrator=semi_implicit]"
    assert variant_key("fig06", ["b=1", "a=2"]) == variant_key("fig06", ["a=2", "b=1"]) == "fig06[a=2,b=1]"
