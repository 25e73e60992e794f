"""benchmarks/paper/table3_max_dt.py at the paper's reading (issue 21 item 4): the viscosity numbers as ν in m²/s."""
import copy
import json

import pytest

from benchmarks.paper import table3_max_dt as t3


def test_at_reading_marks_every_scene_kinematic_and_ours_semi_implicit():
    for m in ("ours", "imm", "dfsph_ev", "dfsph_iv"):
        raw = {"method": m, "material": {"C_d0": 1.0}} if m in ("ours", "imm") else {"method": m}
        out = t3.at_reading(copy.deepcopy(raw), "paper")
        assert out["material"]["viscosity_units"] == "kinematic"
        assert ("ct_integrator" in out["material"]) == (m == "ours")
        assert "material" not in raw or "viscosity_units" not in raw["material"]  # the input is the caller's copy
        assert t3.at_reading(copy.deepcopy(raw), "pas") == raw


def test_predicted_explicit_viscous_bound_at_the_paper_size():
    # 0.140 s²/ν in 3D: s = 8.5 cm, ν = 5 m²/s -> 0.140 * 0.085**2 / 5 = 2.023e-4 s
    b = t3.predicted_bound("dfsph_ev", 5000.0, 0.085, 0.006, 1000.0, 3, 10.0, 2.89)
    assert b["viscous_monaghan"] == pytest.approx(2.023e-4, rel=1e-3)
    assert b["predicted"] == pytest.approx(2.023e-4, rel=1e-3)
    o = t3.predicted_bound("ours", 5000.0, 0.085, 0.006, 1000.0, 3, 10.0, 2.89, semi_implicit=True)
    assert "oldroyd_b_alg1" not in o and "euler_ct_lambda" not in o


def test_explicit_viscosity_fails_far_above_its_bound_and_implicit_does_not(tmp_path):
    """2D, 6×6 block at s = 8.5 cm, ν = 5 m²/s, 50 steps of one 10 ms rung (through the impact at 0.29 s) (50× the explicit bound 0.153 s²/ν = 0.22 ms):
    DFSPH with explicit viscosity goes unstable, with implicit viscosity it stays stable."""
    out = tmp_path / "t3.json"
    t3.main(["--reading", "paper", "--n", "6", "--ladder-ms", "10", "--t-end", "0.5", "--seeds", "1",
             "--methods", "dfsph_ev,dfsph_iv", "--etas", "5", "--json", str(out)])
    res = json.loads(out.read_text())
    assert res["protocol"]["reading"] == "paper" and res["protocol"]["s"] == pytest.approx(0.085)
    assert res["dfsph_ev"]["1-10"] is None and res["dfsph_iv"]["1-10"] == 10
    cell = res["details"]["dfsph_ev"]["1-10"]["cells"][0]
    assert cell["nu_m2_s"] == 5.0 and cell["predicted_bound_ms"]["viscous_monaghan"] == pytest.approx(0.221, rel=1e-2)
