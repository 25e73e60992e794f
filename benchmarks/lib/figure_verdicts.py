"""The verdict of each paper figure: the paper's claim, a metric, a threshold, pass or fail (issue 20).

Every figure's verdict is a list of criteria ``{"name", "value", "threshold", "pass"}``; the figure is
reproduced iff every criterion passes. The criteria, each a function of plain arrays (tested on hand-made
series in ``tests/torchsph/test_figure_verdicts.py``):

* **Fig. 6** (:func:`fig06_criteria`): the ball bounces: contact is the first frame at which its lowest
  particle is within one spacing s of the floor's surface (the top wall layer + s/2); after contact the
  centroid rises from its lowest point by ≥ 25 % of its fall to contact, and the lowest particle lifts ≥ s
  above where it was at contact. The η-row widths at 1 s decrease by ≥ s per η step (eta1 → eta5 → eta15).
  No body touches a side wall: its particles stay more than one spacing from the walls' surfaces.
* **Fig. 9** (:func:`fig09_criteria`): the foot of the jet coils (``paper_figures.coiling``: one periodic foot
  no wider than the jet), with the FFT peak at ≥ 2 periods in the analysed window (not the lowest bin).
* **Fig. 12** (:func:`fig12_criteria`): the paddle stops at t_s and the run goes on ≥ 1.5 s more;
  M(t_s) ≥ 0.8 and M(end) ≥ M(t_s) − 0.05, M = 1 − S.
* **Fig. 1** (:func:`fig01_criteria`, side view): the Spearman ρ of the footprint growth (final width over
  initial width) per glyph against the glyph's prescribed zero-shear viscosity is ≤ −0.9.
* **Fig. 7** (:func:`fig07_criteria`): x_f,thinning > x_f,Newtonian > x_f,thickening at 1.5 s, and every
  front stays on the plate (x_f below the plate's lower end, along the slope) for the whole run.
* **Fig. 11** (:func:`fig11_criteria`): the IMM at 0.1 ms ends unstable; ours at 1 ms ends ``ok`` with
  M(3 s) ≥ 0.9.
"""
from __future__ import annotations

import numpy as np

BOUNCE_RISE = 0.25      # centroid rise after contact / fall to contact
ROW_STEP = 1.0          # width decrease per η step, in spacings
WALL_GAP = 1.0          # clearance to a wall's surface, in spacings
JET_PERIODS = 2.0       # periods of the foot's oscillation in the analysed window
MIX_AT_STOP = 0.8       # M(t_s)
MIX_KEEP = 0.05         # M(end) ≥ M(t_s) − this
REST_AFTER_STOP = 1.5   # s of the run after the paddle stops
FIG01_RHO = -0.9        # Spearman bound
FIG11_MIX = 0.9         # M(3 s) of ours


def criterion(name: str, value, threshold: str, ok: bool) -> dict:
    return {"name": name, "value": value, "threshold": threshold, "pass": bool(ok)}


def spearman(a, b) -> float:
    """Spearman's rank correlation (no ties expected; NaN for fewer than 2 values or constant ranks)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2:
        return float("nan")
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    if np.std(ra) == 0 or np.std(rb) == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def ball_bounce(t, y_min, y_c, floor_surface: float, s: float) -> dict:
    """The bounce of a dropped body (Fig. 6's ball): see the module docstring.

    ``y_min``/``y_c`` per frame: the lowest particle's height and the centroid's; ``floor_surface`` the
    floor's surface height (top wall layer + s/2)."""
    t, y_min, y_c = (np.asarray(a, float) for a in (t, y_min, y_c))
    near = np.nonzero(y_min - floor_surface <= s)[0]
    out = {"contact_t": None, "fall": None, "rise": None, "rise_ratio": 0.0, "lift": 0.0}
    if len(near) == 0:
        return out
    k = int(near[0])
    fall = float(y_c[0] - y_c[k])
    after = y_c[k:]
    j = k + int(np.argmin(after))
    rise = float(y_c[j:].max() - y_c[j])
    out.update(contact_t=float(t[k]), fall=fall, rise=rise, rise_ratio=rise / fall if fall > 0 else 0.0,
               lift=float(y_min[k:].max() - y_min[k]))
    return out


def fig06_criteria(ball: dict, widths_1s: dict, clearance: dict, s: float, ball_s: float | None = None) -> list[dict]:
    """``ball``: :func:`ball_bounce`; ``widths_1s``: width at 1 s of eta1, eta5, eta15 (those present);
    ``clearance``: per scene the smallest distance of any fluid particle to a side wall's surface, m; ``s`` the
    diamonds' spacing, ``ball_s`` the ball's where it runs at its own size (default ``s``)."""
    bs = s if ball_s is None else ball_s
    out = [criterion("ball: centroid rise after contact / fall to contact", ball["rise_ratio"],
                     f"≥ {BOUNCE_RISE}", ball["rise_ratio"] >= BOUNCE_RISE),
           criterion("ball: lowest particle's lift after contact [m]", ball["lift"], f"≥ s = {bs:g}",
                     ball["lift"] >= bs)]
    names = [n for n in ("eta1", "eta5", "eta15") if n in widths_1s]
    steps = [widths_1s[a] - widths_1s[b] for a, b in zip(names, names[1:])]
    out.append(criterion("η row: width decrease per η step at 1 s [m]", steps,
                         f"each ≥ {ROW_STEP:g} s = {ROW_STEP * s:g}", len(steps) == 2 and min(steps) >= ROW_STEP * s))
    worst = min(clearance.values()) if clearance else float("nan")
    out.append(criterion("smallest clearance of any body to a side wall [m]", worst, f"> {WALL_GAP:g} s",
                         bool(clearance) and worst > WALL_GAP * s))
    return out


def fig09_criteria(c: dict) -> list[dict]:
    """``c``: :func:`benchmarks.paper.paper_figures.coiling`."""
    span = (c["t_to"] - c["t_from"]) if c.get("t_from") is not None else 0.0
    periods = (c["frequency_hz"] or 0.0) * span
    return [criterion("coiling (one periodic foot, FFT peak > 3× median)", bool(c["coiling"]), "yes",
                      bool(c["coiling"])),
            criterion("foot spread / jet width", (c["foot_spread_m"] or np.inf) / c["jet_width_m"], "≤ 1",
                      c["foot_spread_m"] is not None and c["foot_spread_m"] <= c["jet_width_m"]),
            criterion("periods of the foot in the window", periods, f"≥ {JET_PERIODS:g}", periods >= JET_PERIODS)]


def fig12_criteria(t, M, t_s: float | None) -> list[dict]:
    """``M`` = 1 − S per frame; ``t_s`` the paddle's stop time (None: it never stops)."""
    t, M = np.asarray(t, float), np.asarray(M, float)
    if t_s is None:
        return [criterion("the paddle stops", None, "a stop time", False)]
    ks = int(np.argmin(np.abs(t - t_s)))
    rest = float(t[-1] - t_s)
    return [criterion("run after the paddle stops [s]", rest, f"≥ {REST_AFTER_STOP:g}", rest >= REST_AFTER_STOP - 1e-9),
            criterion("M(t_s)", float(M[ks]), f"≥ {MIX_AT_STOP:g}", M[ks] >= MIX_AT_STOP),
            criterion("M(end) − M(t_s)", float(M[-1] - M[ks]), f"≥ −{MIX_KEEP:g}", M[-1] >= M[ks] - MIX_KEEP)]


def fig01_criteria(growth: dict, nu0: dict) -> list[dict]:
    """``growth``: per glyph final/initial width (side view); ``nu0``: its prescribed zero-shear viscosity."""
    names = sorted(growth)
    rho = spearman([growth[n] for n in names], [nu0[n] for n in names])
    return [criterion("Spearman ρ(footprint growth, zero-shear viscosity), side view", rho, f"≤ {FIG01_RHO:g}",
                      rho <= FIG01_RHO)]


def fig07_criteria(xf_15: dict, xf_max: dict, plate_end: float, plate_over_block: float) -> list[dict]:
    """``xf_15``: x_f per block at 1.5 s; ``xf_max``: its largest x_f over the run; ``plate_end``: the plate's
    lower end in the same along-slope coordinate."""
    order = all(k in xf_15 for k in ("thinning", "newtonian", "thickening")) and \
        xf_15["thinning"] > xf_15["newtonian"] > xf_15["thickening"]
    worst = max(xf_max.values()) if xf_max else float("nan")
    return [criterion("x_f at 1.5 s: thinning > Newtonian > thickening",
                      {k: round(v, 3) for k, v in xf_15.items()}, "ordered", order),
            criterion(f"largest front − plate end, along the slope [m] (plate / block = {plate_over_block:.1f})",
                      worst - plate_end, "< 0", worst < plate_end)]


def fig11_criteria(imm_status: str | None, ours_status: str, M_3s: float) -> list[dict]:
    return [criterion("IMM at 0.1 ms: status", imm_status, "unstable",
                      imm_status is not None and imm_status.startswith("unstable")),
            criterion("ours at 1 ms: status", ours_status, "ok", ours_status == "ok"),
            criterion("ours: M(3 s)", M_3s, f"≥ {FIG11_MIX:g}", M_3s >= FIG11_MIX)]


def verdict(criteria: list[dict]) -> bool:
    return bool(criteria) and all(c["pass"] for c in criteria)


def markdown(criteria: list[dict]) -> list[str]:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        if isinstance(v, list):
            return ", ".join(fmt(x) for x in v)
        return str(v)
    lines = ["| criterion | measured | threshold | |", "|---|---|---|---|"]
    lines += [f"| {c['name']} | {fmt(c['value'])} | {c['threshold']} | {'✓' if c['pass'] else '✗'} |" for c in criteria]
    return lines
