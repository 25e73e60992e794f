"""The inverse-rheology benchmark's set-up (benchmarks/experiments/inverse_rheology.py, docs/inverse.md §4): the
channel puts its no-slip walls at y = 0 and H at every particle size, so the fit's coarse flow and the finer
observed one are the same continuum problem; the shear wave starts as one sine mode; and the cost-to-target
report reads the fit's path as stated."""
import math

import torch

from benchmarks.experiments import inverse_rheology as ir


def test_walls_sit_at_0_and_H_at_every_particle_size():
    """The first wall rows are at y + s/2 = 0 and H (the no-slip walls, half a spacing outside the fluid) and
    the fluid is symmetric about H/2, for the fit's and the observation's spacings."""
    for n in (24, 36):
        ro = ir.make_rollout(n, 1e-3, 0.01, 2)
        s = ir.H / n
        y_f = ro.start.fluid.x[:, 1] + s / 2
        y_b = ro.start.boundary.x[:, 1] + s / 2
        below, above = y_b[y_b < ir.H / 2], y_b[y_b > ir.H / 2]
        assert abs(float(below.max())) < 1e-12 and abs(float(above.min()) - ir.H) < 1e-12, (n, below.max(), above.min())
        assert abs(float(y_f.min() + y_f.max()) - ir.H) < 1e-12 and abs(float(y_f.min()) - s) < 1e-12
        assert int((ro.start.fluid.scene == 0).sum()) == ir.COLUMNS * (n - 1)


def test_the_shear_wave_starts_as_one_sine_mode():
    """The projections of the start's velocity on the sine modes: A1 = U and A3 = 0 at both sizes (the
    discrete modes are orthogonal on the fluid rows only if the rows sit where the walls say)."""
    for n in (24, 36):
        ro = ir.make_rollout(n, 1e-3, 0.01, 2)
        o = ir.Observables(n)(ro.start, 1)[0]
        assert abs(float(o[0]) - ir.U) < 1e-12 and abs(float(o[1])) < 1e-12, o  # A1 = U, A3 = 0


def test_cost_to_target_is_the_first_evaluation_with_every_parameter_within_5_percent():
    """Hand values: θ = log(p/p_start); the second entry has η0 4 % and λ 6 % off, the third all within 5 %."""
    def theta(p):
        return [math.log(p[n] / ir.START[n]) for n in ir.NAMES]

    T = ir.TRUTH
    hist = [{"theta": theta(ir.START), "cost": 100.0},
            {"theta": theta({"eta0": 1.04 * T["eta0"], "relaxation_time": 1.06 * T["relaxation_time"],
                             "C_d0": T["C_d0"]}), "cost": 250.0},
            {"theta": theta({"eta0": 0.96 * T["eta0"], "relaxation_time": 1.049 * T["relaxation_time"],
                             "C_d0": 1.01 * T["C_d0"]}), "cost": 400.0}]
    assert ir.cost_to_target(hist) == 400.0
    assert ir.cost_to_target(hist[:2]) is None
    err = ir.rel_errors(hist[2]["theta"])
    assert abs(err["eta0"] - 0.04) < 1e-12 and abs(err["relaxation_time"] - 0.049) < 1e-12


def test_group_noise_levels_share_the_velocity_modes():
    o = torch.tensor([[0.05, 0.001, 0.2, -0.3], [-0.02, -0.004, 0.1, 0.6]], dtype=torch.float64)
    g = ir.group_scale(o)
    assert g[:, 0].eq(0.05).all() and g[:, 1].eq(0.05).all() and g[:, 2].eq(0.2).all() and g[:, 3].eq(0.6).all()
