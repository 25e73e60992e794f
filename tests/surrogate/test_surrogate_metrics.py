"""Every surrogate metric against a value computed by hand (issue 13 item 2)."""
import math

import numpy as np
import pytest
import torch

from surrogate import metrics as M
from surrogate.evaluate import aggregate
from surrogate.protocol import speed_entry


def _two_particle_rollout():
    # 2 predicted frames, 2 real rows (D = 2); errors (0.1, 0.2) and (0, 0) at frame 0,
    # (0.3, 0) and (0, 0.4) at frame 1
    true = torch.zeros(2, 2, 2)
    pred = true.clone()
    pred[0, 0] = torch.tensor([0.1, 0.2])
    pred[1, 0] = torch.tensor([0.3, 0.0])
    pred[1, 1] = torch.tensor([0.0, 0.4])
    return pred, true


def test_position_mse_ours_sums_axes_means_particles():
    pred, true = _two_particle_rollout()
    # frame 0: (0.01 + 0.04 + 0) / 2 = 0.025; frame 1: (0.09 + 0.16) / 2 = 0.125
    torch.testing.assert_close(M.position_mse(pred, true), torch.tensor([0.025, 0.125]))


def test_lagrangebench_mse_means_all_rows_and_axes_padding_included():
    pred, true = _two_particle_rollout()
    # no padding: frame 0 = 0.05 / (2 rows · 2 axes) = 0.0125; frame 1 = 0.25 / 4 = 0.0625
    torch.testing.assert_close(M.lagrangebench_mse(pred, true), torch.tensor([0.0125, 0.0625]))
    # 3 padding rows (error 0): divide by 5 rows · 2 axes
    torch.testing.assert_close(M.lagrangebench_mse(pred, true, num_rows=5),
                               torch.tensor([0.005, 0.025]))
    with pytest.raises(ValueError):
        M.lagrangebench_mse(pred, true, num_rows=1)


def test_lagrangebench_horizons_only_below_the_rollout_length():
    per = torch.tensor([1.0, 2.0, 3.0, 6.0])
    assert M.lagrangebench_horizon(per, 2) == pytest.approx(1.5)
    assert M.lagrangebench_horizon(per, 3) == pytest.approx(2.0)
    assert M.lagrangebench_horizon(per, 4) is None      # LagrangeBench: only if i < length


def test_lagrangebench_ekin():
    # one moving row: x = 0, 0.1, 0.3 (frame_dt 0.5 → v = 0.2, 0.4); a second row at rest
    x = torch.zeros(3, 2, 2)
    x[1, 0, 0], x[2, 0, 0] = 0.1, 0.3
    y = torch.zeros(3, 2, 2)                     # the truth does not move
    e = M.lagrangebench_ekin(x, y, frame_dt=0.5, dx=0.1, dim=2)
    # e = dx² Σ |v|² = 0.01 · (0.04, 0.16); MSE against 0 = (0.0004² + 0.0016²) / 2
    torch.testing.assert_close(e["predicted"], torch.tensor([0.0004, 0.0016], dtype=torch.float64))
    assert e["mse"] == pytest.approx((0.0004 ** 2 + 0.0016 ** 2) / 2, rel=1e-9)


def test_kinetic_energy_ours():
    x = torch.tensor([[[0.0, 0.0]], [[0.3, 0.4]]])           # |Δx| = 0.5 over 0.25 s → |v| = 2
    torch.testing.assert_close(M.kinetic_energy(x, 0.25), torch.tensor([2.0]))


def test_sinkhorn_single_points_and_rigid_shift():
    """S_ε between Dirac masses is |x − y|² (the coupling is 1, KL 0, self terms 0); for the squared
    Euclidean cost a rigid shift τ of a whole cloud gives S_ε = |τ|² (the cross terms vanish under
    equal marginals), whatever ε."""
    x = torch.tensor([[0.0, 0.0]])
    y = torch.tensor([[0.3, 0.4]])
    torch.testing.assert_close(M.lagrangebench_sinkhorn(x[None], y[None]),
                               torch.tensor([0.25], dtype=torch.float64), rtol=1e-6, atol=1e-9)
    g = torch.Generator().manual_seed(0)
    cloud = torch.rand(40, 2, generator=g)
    tau = torch.tensor([0.05, -0.02])
    sk = M.lagrangebench_sinkhorn(torch.stack([cloud, cloud]), torch.stack([cloud + tau, cloud]))
    torch.testing.assert_close(sk, torch.tensor([0.0029, 0.0], dtype=torch.float64), rtol=1e-3, atol=1e-7)
    assert float(M.sinkhorn_divergence(cloud, cloud + tau)) == pytest.approx(0.0029, rel=1e-3)
    # stride: frames 0::2 of 3
    assert M.lagrangebench_sinkhorn(torch.stack([cloud] * 3), torch.stack([cloud] * 3), stride=2).shape == (2,)


def test_baselines_constant_velocity_and_exact_free_fall():
    dt, g = 0.1, torch.tensor([0.0, -10.0])
    t = torch.arange(6, dtype=torch.float64) * dt
    v0 = torch.tensor([1.0, 2.0], dtype=torch.float64)
    ball = (v0 * t[:, None] + 0.5 * g.double() * t[:, None] ** 2)          # (T, D)
    wall = torch.tensor([[5.0, 5.0]], dtype=torch.float64).expand(6, 1, 2) + t[:, None, None]
    pos = torch.cat([ball[:, None], wall], dim=1).transpose(0, 1)          # (N=2, T, D)
    pt = torch.tensor([0, 2])
    ff = M.baseline_positions(pos, pt, c1=2, num_steps=4, accel=g.double() * dt ** 2)
    torch.testing.assert_close(ff, pos)                                    # exact for a parabola
    cv = M.baseline_positions(pos, pt, c1=2, num_steps=4)
    vel = pos[0, 1] - pos[0, 0]
    torch.testing.assert_close(cv[0, 5], pos[0, 1] + 4 * vel)
    torch.testing.assert_close(cv[1], pos[1])                              # kinematic: ground truth


def test_phase_volume_drift_alpha_activity_and_skill():
    a = torch.tensor([[[0.2, 0.8], [1.0, 0.0]],
                      [[0.3, 0.7], [1.0, 0.0]],          # phase 0 gains 0.1 over N = 2 rows
                      [[0.25, 0.75], [0.95, 0.05]]])     # conserved again
    torch.testing.assert_close(M.phase_volume_drift(a), torch.tensor([0.0, 0.05, 0.0]))
    # activity: mean over rows and phases of |α(t) − α(0)|: (0.1+0.1+0+0)/4, (0.05+0.05+0.05+0.05)/4
    torch.testing.assert_close(M.alpha_activity(a), torch.tensor([0.0, 0.05, 0.05]))
    assert M.skill(0.25, [1.0, 0.5]) == pytest.approx(0.5)
    assert M.skill(None, [1.0]) is None and M.skill(0.1, [None]) is None


def _row(key, fam, held, s, cv, ff, sa, ua, act, mixing=True):
    def pos(v):
        return {k: v for k in ("mse_fluid5", "mse_fluid20", "mse_fluid_full", "mse_lb5", "mse_lb20",
                               "mse_lb_full", "sinkhorn_fluid20", "sinkhorn_lb", "ekin_fluid_mse",
                               "ekin_lb_mse", "volume_error")}
    r = {"key": key, "family": fam, "held_out": held,
         "surrogate": {**pos(s), "alpha_mae20": sa[0], "alpha_mae_full": sa[0], "phase_volume_drift": 0.0,
                       "alpha_mae_per_step": sa},
         "constant_velocity": pos(cv), "free_fall": pos(ff),
         "alpha_unchanged": {"alpha_mae20": ua[0], "alpha_mae_full": ua[0], "phase_volume_drift": 0.0,
                             "alpha_mae_per_step": ua},
         "solver": {"phase_volume_drift": 0.0, "volume_error": 0.1},
         "alpha_activity": {"mixing": mixing, "contrast": 0.3, "initial_spread": 0.5 if mixing else 0.1,
                            "per_step": act, "rate_per_step": act, "max": max(act), "max20": max(act)}}
    return r


def test_aggregate_skills_best_baseline_and_alpha_goal():
    # the two baselines' means differ (constant velocity 4, free fall 5), so the best one is
    # determined and a wrong pick (max instead of min, or the wrong name) changes both assertions
    rows = [_row("a", "f", 0, 1.0, 4.0, 2.0, [0.1, 0.2], [0.2, 0.8], [0.01, 0.06]),
            _row("b", "f", 0, 3.0, 4.0, 8.0, [0.3, 0.1], [0.3, 0.2], [0.07, 0.01])]
    agg = aggregate(rows)
    # means: surrogate 2, constant velocity 4, free fall 5 → skill 1 − 2/4 against constant velocity
    assert agg["skill"]["skill_mse20"] == pytest.approx(0.5)
    assert agg["skill"]["best_baseline_mse20"] == "constant_velocity"
    # the other way round: free fall best (mean 1.5 < 4) → skill 1 − 2/1.5 and its name
    rows_ff = [_row("a", "f", 0, 1.0, 4.0, 1.0, [0.1], [0.2], [0.0]),
               _row("b", "f", 0, 3.0, 4.0, 2.0, [0.1], [0.2], [0.0])]
    agg_ff = aggregate(rows_ff)
    assert agg_ff["skill"]["skill_mse20"] == pytest.approx(1 - 2.0 / 1.5)
    assert agg_ff["skill"]["best_baseline_mse20"] == "free_fall"
    # α: surrogate 0.2, unchanged 0.25 → 0.2
    assert agg["skill"]["skill_alpha_mae20"] == pytest.approx(0.2)
    # α on every frame of the mixing scenes (chosen by their initial contrast, not by any error): row a
    # 0.1 + 0.2 vs 0.2 + 0.8, row b 0.3 + 0.1 vs 0.3 + 0.2 → 1 − 0.7/1.5; a non-mixing row is left out
    aa = aggregate(rows + [_row("c", "f", 0, 1.0, 4.0, 2.0, [0.9, 0.9], [0.0, 0.0], [0.0, 0.0],
                                mixing=False)])["alpha_mixing"]
    assert aa["frames"] == 4 and aa["mixing_trajectories"] == 2
    assert aa["skill"] == pytest.approx(1 - 0.7 / 1.5)


def test_speed_entry_figures():
    e = speed_entry("batch", ["a", "b"], [100, 300], num_frames=10, start_frame=5, solver_s=8.0,
                    surrogate_s=2.0, device="cpu")
    assert e["speedup"] == pytest.approx(4.0)
    assert e["solver"]["s_per_frame"] == pytest.approx(0.8)          # one batch frame
    assert e["solver"]["s_per_scene_frame"] == pytest.approx(0.4)
    assert e["surrogate"]["particle_frames_per_s"] == pytest.approx(400 * 10 / 2.0)
    s = speed_entry("single", ["a", "b"], [100, 300], 10, 5, 8.0, 2.0, "cpu")
    assert s["solver"]["s_per_frame"] == pytest.approx(0.4)          # per scene-frame
    assert math.isclose(s["speedup"], 4.0)


def test_frontier_points_read_speedup_and_skill(tmp_path):
    import json

    from surrogate.frontier import frontier_points, main

    rep = {"frame_dt": 0.01, "speed": {"single": {"speedup": 12.0, "fluid_particles": 300, "num_scenes": 2,
                                                  "device": "cpu"}},
           "groups": {"all": {"skill": {"skill_mse20": 0.93}}}}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(rep))
    pts = frontier_points([p])
    assert pts[0]["speedup"] == 12.0 and pts[0]["skill"] == 0.93 and pts[0]["fluid_per_scene"] == 150
    assert main([str(p), "--out", str(tmp_path / "f.png")]) == 0 and (tmp_path / "f.png").is_file()
    assert main([str(p), str(p), "--out", str(tmp_path / "h.png"), "--labels", "big,small"]) == 0
    assert main([str(p), "--out", str(tmp_path / "i.png"), "--labels", "a,b"]) == 2
    q = tmp_path / "nospeed.json"
    q.write_text(json.dumps({**rep, "speed": {}}))
    assert main([str(q), "--out", str(tmp_path / "g.png")]) == 2


def _urow(key, sur, cv, ff, sa=(0.1,), ua=(0.2,), spread=0.5, rate=(0.0,), dx=0.04):
    """A row for surrogate.uncertainty: per-step position MSEs and α MAEs."""
    return {"key": key, "dx": dx, "frame_dt": 0.01,
            "surrogate": {"mse_fluid_per_step": list(sur), "alpha_mae_per_step": list(sa)},
            "constant_velocity": {"mse_fluid_per_step": list(cv)},
            "free_fall": {"mse_fluid_per_step": list(ff)},
            "alpha_unchanged": {"alpha_mae_per_step": list(ua)},
            "alpha_activity": {"initial_spread": spread, "rate_per_step": list(rate)}}


def test_horizon_one_spacing_interpolates_between_frames():
    from surrogate.uncertainty import horizon_one_spacing

    # RMS 0.5, 0.9, 1.2 spacings: crosses 1 a third of the way from frame 2 to frame 3
    assert horizon_one_spacing(np.array([0.25, 0.81, 1.44])) == pytest.approx(2 + 1 / 3)
    assert horizon_one_spacing(np.array([0.25, 0.5])) == math.inf
    assert horizon_one_spacing(np.array([4.0, 9.0])) == pytest.approx(0.5)     # 2 spacings at frame 1


def test_uncertainty_point_values_and_nested_intervals():
    from surrogate.uncertainty import uncertainty_of

    T = 25
    steps = np.arange(1, T + 1, dtype=float)
    cv = (steps * 0.01) ** 2 * 4            # constant velocity worse than free fall everywhere
    ff = (steps * 0.01) ** 2
    # three identical scenes; two seeds: seed 0 at half the free-fall error, seed 1 at 0.7 of it
    seeds = [[_urow(f"s{i}", 0.5 * ff, cv, ff) for i in range(3)], [_urow(f"s{i}", 0.7 * ff, cv, ff) for i in range(3)]]
    u = uncertainty_of(seeds, [0, 1, 2], resamples=400)
    for name in ("skill_mse1", "skill_mse5", "skill_mse20", "skill_mse_full"):
        assert u[name]["value"] == pytest.approx(1 - 0.6)                  # mean of 0.5 and 0.7 vs free fall
        assert u[name]["per_seed"] == pytest.approx([0.5, 0.3])
        # only the seeds vary: the interval lies within [0.3, 0.5] and is not a point
        assert 0.3 - 1e-9 <= u[name]["lo"] < u[name]["hi"] <= 0.5 + 1e-9
    # one seed only: identical scenes leave no spread at all
    one = uncertainty_of(seeds[:1], [0, 1, 2], resamples=200)
    assert one["skill_mse20"]["lo"] == pytest.approx(0.5) and one["skill_mse20"]["hi"] == pytest.approx(0.5)
    # horizon: the mean MSE 0.6 ff = 0.6 (0.01 t)² reaches dx² = 0.0016 where t = 4 / sqrt(0.6) = 5.164
    h = u["horizon_one_spacing"]
    assert h["value"] == pytest.approx(4 / math.sqrt(0.6), rel=2e-2) and h["seconds"] == pytest.approx(h["value"] * 0.01)
    assert not h["censored"]


def test_alpha_mixing_is_chosen_by_contrast_and_rate_frames_by_the_solver():
    from surrogate.uncertainty import uncertainty_of

    z = [0.0] * 3
    rows = [_urow("mix", z, [1.0] * 3, [1.0] * 3, sa=[0.1, 0.1, 0.1], ua=[0.2, 0.4, 0.6], spread=0.8,
                  rate=[0.0, 0.01, 0.0]),
            _urow("quiet", z, [1.0] * 3, [1.0] * 3, sa=[0.5, 0.5, 0.5], ua=[0.0, 0.0, 0.0], spread=0.1,
                  rate=[0.0, 0.0, 0.0])]
    u = uncertainty_of([rows], [0, 1], resamples=100)
    am = u["alpha_mixing"]
    assert am["scenes"] == ["mix"] and am["value"] == pytest.approx(1 - 0.3 / 1.2)
    ar = u["alpha_rate_active"]                  # only frame 1 of "mix" moved in the solver: 0.1 vs 0.4
    assert ar["frames"] == 1 and ar["value"] == pytest.approx(1 - 0.1 / 0.4)
