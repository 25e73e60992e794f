"""benchmarks/paper/paper_figures.py: the figure metrics on hand-made series (no simulation)."""
import numpy as np

from benchmarks.paper.paper_figures import _spearman, figure_metric, rebound_ratio


def test_rebound_ratio_of_a_damped_bounce():
    # drop from y_c = 1.0 to the impact minimum 0.2, rebound to 0.6: (0.6 - 0.2) / (1.0 - 0.2) = 0.5
    t = np.linspace(0, 1, 101)
    yc = np.where(t < 0.4, 1.0 - 0.8 * (t / 0.4) ** 2, 0.2 + 0.4 * np.sin(np.pi * np.clip((t - 0.4) / 0.4, 0, 1)))
    r, k = rebound_ratio(yc)
    assert abs(t[k] - 0.4) < 0.011
    assert abs(r - 0.5) < 1e-3
    # a slump that never rises again has ratio 0
    assert rebound_ratio(np.linspace(1.0, 0.2, 50))[0] == 0.0


def test_footprint_order_and_v4_orderings():
    assert _spearman([3, 2, 1], [10, 20, 30]) == -1.0

    def series(widths, yc):
        return {"t": np.arange(len(yc), dtype=float),
                "groups": {"all": [{"t": float(i), "width": w, "y_c": y} for i, (w, y) in enumerate(zip(widths, yc))]}}

    drop = [1.0, 0.5, 0.2, 0.3, 0.25]
    data = {"eta1": series([0.5, 0.8, 1.0, 1.1, 1.2], drop), "eta5": series([0.5, 0.7, 0.8, 0.9, 1.0], drop),
            "eta15": series([0.5, 0.6, 0.7, 0.7, 0.7], drop),
            "lambda0.005": series([0.5] * 5, [1.0, 0.5, 0.2, 0.2, 0.2]),
            "lambda0.05": series([0.5] * 5, [1.0, 0.5, 0.2, 0.28, 0.2]),
            "lambda0.3": series([0.5] * 5, [1.0, 0.5, 0.2, 0.36, 0.2])}
    res, md = figure_metric("fig06", data, {}, 2.0, 0.01)
    assert res["R_decreases_with_eta"] is True
    assert res["rebound_increases_with_lambda"] is True
    assert abs(res["lambda0.3"]["rebound_ratio"] - 0.2) < 1e-9


def _jet(foot_x, n_frames=40, fdt=0.02, width=0.04, s=0.01):
    """A fake trajectory group: a falling column of width ``width`` above y = 0 whose lowest particles sit at
    the lateral offsets ``foot_x(k)`` (a list of x per frame: one foot, or several strands)."""
    import h5py

    rng = np.random.default_rng(0)
    pos, vel = [], []
    for k in range(n_frames):
        col = np.stack([0.3 + rng.uniform(-width / 2, width / 2, 200), rng.uniform(0.1, 1.0, 200)], 1)
        feet = np.concatenate([np.stack([np.full(10, xk) + rng.uniform(-0.002, 0.002, 10),
                                         rng.uniform(0.0, 0.01, 10)], 1) for xk in foot_x(k)])
        pos.append(np.concatenate([col, feet]))
        vel.append(np.tile([0.0, -1.0], (len(pos[-1]), 1)))
    f = h5py.File(f"coil{id(foot_x)}.h5", "w", driver="core", backing_store=False)  # in memory only
    f.attrs["frame_dt"] = fdt
    g = f.create_group("jet")
    g["position"], g["velocity"] = np.asarray(pos), np.asarray(vel)
    g["particle_type"] = np.zeros(len(pos[0]), int)
    return f, g


def test_coiling_needs_one_periodic_foot():
    from benchmarks.paper.paper_figures import coiling

    # one foot swinging ±3 cm at 5 Hz (frames every 0.02 s, so 10 frames per period): coiling at 5 Hz
    f, g = _jet(lambda k: [0.3 + 0.03 * np.sin(2 * np.pi * 5.0 * 0.02 * k)])
    c = coiling(g, f, y_floor=0.0, s=0.01)
    assert c["coiling"] and c["periodic"]
    assert abs(c["frequency_hz"] - 5.0) < 1.0 / (40 * 0.02) + 1e-9  # within one FFT bin (1.25 Hz)
    assert c["foot_spread_m"] < c["jet_width_m"]
    # a heap: strands on both flanks, 0.25 m apart, one side lower in turn: periodic mean, but no single foot
    f, g = _jet(lambda k: [0.3] * 3 if k == 0 else [0.175, 0.175, 0.425] if k % 10 < 5 else [0.175, 0.425, 0.425])
    c = coiling(g, f, y_floor=0.0, s=0.01)
    assert c["periodic"]  # the FFT alone would call it coiling
    assert c["foot_spread_m"] > c["jet_width_m"] and not c["coiling"]


def test_fig01_footprint_order_raw_and_relative_to_the_start():
    # three glyphs of different initial widths; final widths 1.0 / 0.9 / 0.5 against viscosities 5 / 10 / 20:
    # raw widths fall with η (ρ = −1, ordered); relative to the start (1.0/0.2, 0.9/0.6, 0.5/0.125 = 5, 1.5, 4)
    # they do not: ranks (3, 1, 2) against (1, 2, 3), d = (2, −1, −1), ρ = 1 − 6·6/(3·8) = −0.5
    def body(w0, w1, visc):
        return [{"t": 0.0, "width": w0, "visc": visc}, {"t": 1.0, "width": w1, "visc": visc}]

    data = {"side": {"groups": {"all": [], "g1": body(0.2, 1.0, 5.0), "g2": body(0.6, 0.9, 10.0),
                                "g3": body(0.125, 0.5, 20.0)}}}
    res, md = figure_metric("fig01", data, {}, 1.0, 0.01)
    r = res["side"]
    assert r["spearman"] == -1.0 and r["ordered"]
    assert abs(r["growth"]["g2"] - 1.5) < 1e-12 and abs(r["growth"]["g3"] - 4.0) < 1e-12
    assert abs(r["spearman_growth"] + 0.5) < 1e-12 and not r["ordered_growth"]


def test_coiling_rejects_a_narrow_heap_too():
    # flanks only 6 cm apart (jet width 4 cm + s = 5 cm): the foot's width, not its std (≈ D/2), is compared
    from benchmarks.paper.paper_figures import coiling

    f, g = _jet(lambda k: [0.3] * 3 if k == 0 else [0.27, 0.27, 0.33] if k % 10 < 5 else [0.27, 0.33, 0.33])
    c = coiling(g, f, y_floor=0.0, s=0.01)
    assert c["foot_spread_m"] > c["jet_width_m"] and not c["coiling"]


def test_coiling_of_a_poured_jet_skips_padding_rows_and_takes_the_nozzle():
    """An emitter's file has NaN rows for its inactive slots; the jet's axis and width are the nozzle's."""
    import h5py

    from benchmarks.paper.paper_figures import coiling

    f, g = _jet(lambda k: [0.3 + 0.03 * np.sin(2 * np.pi * 5.0 * 0.02 * k)])
    pos, vel = g["position"][:], g["velocity"][:]
    pad = np.full((pos.shape[0], 30, 2), np.nan)
    pos = np.concatenate([pos, pad], 1)
    pos[0] = np.nan  # nothing emitted in the first frame
    f2 = h5py.File("coil_pad.h5", "w", driver="core", backing_store=False)
    f2.attrs["frame_dt"] = 0.02
    g2 = f2.create_group("jet")
    g2["position"], g2["velocity"] = pos, np.concatenate([vel, np.zeros_like(pad)], 1)
    g2["particle_type"] = np.zeros(pos.shape[1], int)
    c = coiling(g2, f2, y_floor=0.0, s=0.01, nozzle=(0.3, 0.05))
    assert c["jet_width_m"] == 0.05 and c["coiling"] and c["periodic"]
    assert abs(c["frequency_hz"] - 5.0) < 1.25 + 1e-9
