"""The paper's 2D figure scenes at the paper's reading (physics.md A6): viscosities in m²/s, at its implied size.

The paper gives no unit for the viscosities of Figs. 1, 6, 7, 9, 10 and 12, and its time-step statements
imply ν(η = 1)/s² ≈ 93–140 s⁻¹ (physics.md A6): with the numbers read as ν in m²/s that is a particle
spacing s ≈ 8.5–10 cm. Figs. 6 and 11 bound it from their own statements: explicit viscosity cannot reach
Fig. 6's 1.5 ms if s < 9.9 cm, and the IMM fails at Fig. 11's 0.1 ms only if s ≤ 8 cm. We run every figure
at s = 8 cm, the one size that satisfies both.

This script writes ``configs/scenes/<fig>_2d.yaml`` from the Pa·s variant ``configs/scenes/<fig>_2d_pas.yaml``
(the numbers as written by the paper, at s ≈ 1 cm, read as Pa·s): every length is multiplied by
``factor = 0.08 m / s_variant`` (particle radius, domain, boundary and fluid geometry, the centres of moving
walls), times by ``time_factor``, every prescribed velocity by factor / time_factor and every angular velocity
by 1 / time_factor (so a wall sweeps the same fraction of the scene in the same fraction of the run).
``time_factor`` is 1 (the paper's times are at its own size) unless a figure sets it (a falling column with no
paper time scales its times by √factor, Froude). Every scene gets ``material.viscosity_units: kinematic``. The numbers are not changed: they are the
paper's, now read as ν.

    python benchmarks/paper/paper_scale.py [--only fig06 ...] [--check]

``--check`` fails (exit 1) when a written config differs from what the variant gives (CI-friendly).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import yaml

from benchmarks.lib import ROOT

TARGET_S = 0.08  # m, the paper's implied spacing (module docstring)

#: figure → (config stem, reason line for the header, time factor rule)
FIGURES = {
    "fig01": ("fig01_sca2024_2d", "no time-step statement of its own; s from Table 3 and Fig. 11 (A6)", 1.0),
    "fig06": ("fig06_viscoelastic_2d", "Fig. 6: explicit viscosity cannot reach 1.5 ms, so s < 9.9 cm (A6)", 1.0),
    "fig07": ("fig07_incline_2d", "no time-step statement of its own; s from Table 3 and Fig. 11 (A6)", 1.0),
    "fig09": ("fig09_buckling_2d", "no time-step statement of its own; s from Table 3 and Fig. 11 (A6); the "
                                   "paper gives no times, so times scale by sqrt(factor) (Froude)", "froude"),
    "fig10": ("fig10_bonding_2d", "no time-step statement of its own; s from Table 3 and Fig. 11 (A6)", 1.0),
    "fig11": ("fig11_stirring_2d", "Fig. 11: the IMM fails at 0.1 ms at eta = 10 only if s <= 8 cm (A6)", 1.0),
    "fig12": ("fig12_cement_2d", "no time-step statement of its own; s from Table 3 and Fig. 11 (A6)", 1.0),
}

#: keys whose values are lengths (numbers or lists of numbers, or lists of points), wherever they appear in a
#: boundary, fluid, domain or motion block
LENGTH_KEYS = {"particle_radius", "min", "max", "center", "radius", "vertices", "size", "origin", "height",
               "width", "length", "thickness", "position", "points", "start_point", "end_point"}
#: keys whose values are velocities (scaled by length factor / time factor: the same motion per run time)
VELOCITY_KEYS = {"velocity"}
#: keys whose values are angular velocities (scaled by 1 / the time factor)
ANGULAR_KEYS = {"omega"}
#: keys whose values are times (scaled by the time factor)
TIME_KEYS = {"t_end", "frame_dt", "start", "stop"}
#: blocks in which lengths live (the material and solver blocks hold none)
GEOMETRY_BLOCKS = {"domain", "boundaries", "fluids", "motion", "translate", "rotate", "emitters"}


def _scale(v, f):
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, (int, float)):
        return float(f"{float(v) * f:.10g}")
    if isinstance(v, list):
        return [_scale(x, f) for x in v]
    raise ValueError(f"cannot scale {v!r}")


def _walk(node, fl, fv, ft, in_geometry):
    if isinstance(node, list):
        return [_walk(x, fl, fv, ft, in_geometry) for x in node]
    if not isinstance(node, dict):
        return node
    out = {}
    for k, v in node.items():
        if k in LENGTH_KEYS and (in_geometry or k == "particle_radius"):
            out[k] = _scale(v, fl)
        elif k in VELOCITY_KEYS and in_geometry:
            out[k] = _scale(v, fv)
        elif k in ANGULAR_KEYS and in_geometry:
            out[k] = _scale(v, 1.0 / ft)
        elif k in TIME_KEYS and (not in_geometry or k in ("start", "stop")):
            out[k] = _scale(v, ft)
        elif k == "dt" and isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v) * ft
        else:
            out[k] = _walk(v, fl, fv, ft, in_geometry or k in GEOMETRY_BLOCKS)
    return out


def _scenes(doc):
    return doc["scenes"] if "scenes" in doc else [doc]


#: Cross l of eq. 31 at this reading: the rule of docs/physics_decisions.md §1.3 on the paper-reading runs of
#: Figs. 7 and 1 (pooled median γ̇ 0.34 1/s → l = 2 s; docs/physics_decisions.md §10), where the variant carries l at all
CROSS_L_PAPER = 2.0


def scale_doc(doc: dict, factor: float, time_factor: float) -> dict:
    """The variant's document with lengths × ``factor``, velocities × ``factor / time_factor``, angular velocities
    × ``1 / time_factor``, times × ``time_factor``,
    ``material.viscosity_units: kinematic`` in every scene, and the paper reading's Cross l where the variant
    sets one."""
    out = _walk(doc, factor, factor / time_factor, time_factor, False)
    for sc in _scenes(out):
        m = sc.setdefault("material", {})
        m["viscosity_units"] = "kinematic"
        if "cross_l" in m:
            m["cross_l"] = CROSS_L_PAPER
    return out


def spacing_of(doc: dict) -> float:
    r = {float(sc.get("particle_radius", 0.005)) for sc in _scenes(doc)}
    if len(r) != 1:
        raise ValueError(f"scenes of one config differ in particle_radius: {sorted(r)}")
    return 2.0 * r.pop()


def header(fig: str, variant: Path, factor: float, time_factor: float, s: float, reason: str,
           edit: str | None = None) -> str:
    old = [ln for ln in variant.read_text().splitlines() if ln.startswith("#")]
    return "\n".join([
        f"# {fig}, at the paper's reading: every viscosity number as nu in m^2/s (viscosity_units: kinematic, eta_dyn = rho nu)",
        f"# at s = {100 * s:.0f} cm (particle_radius {s / 2:g} m). Why this s: {reason}.",
        f"# GENERATED by benchmarks/paper/paper_scale.py from {variant.name} (do not edit by hand; edit the variant):",
        f"# lengths x {factor:g}, times x {time_factor:.4g}, velocities x {factor / time_factor:.4g}, angular velocities "
        f"x {1 / time_factor:.4g}, the numbers unchanged but Cross l "
        f"(= {CROSS_L_PAPER:g} s at this reading, docs/physics_decisions.md §10)"
        + (f"; then {edit}." if edit else "."),
        "# The dimensionless groups at this size (Re, El, De, t_v, drift, dt limits):",
        f"#   python benchmarks/paper/figure_scales.py configs/scenes/{FIGURES[fig][0]}.yaml",
        "# The Pa s reading at s ~ 1 cm is the variant; its header follows (its lengths are the variant's):",
        "#", *["#  " + ln[1:] for ln in old], ""])


def _fig06_ball(doc: dict) -> str:
    """Fig. 6's ball: 20 particles across at s = 8 cm (R = 0.8 m; scaled it would be 0.4 m, 10 across)."""
    for sc in _scenes(doc):
        for fl in sc.get("fluids", []):
            if fl.get("name") == "ball":
                fl["radius"] = 0.8
    return "the ball's radius set to 0.8 m (20 particles across; scaled it would have 10)"


def _use_semi_implicit(doc: dict) -> None:
    """Every scene of ``doc`` takes the semi-implicit conformation update (physics.md Step 4.3), in place."""
    for sc in _scenes(doc):
        sc["material"]["ct_integrator"] = "semi_implicit"


def _fig06(doc: dict) -> str:
    """Fig. 6: the ball's size (:func:`_fig06_ball`) and the semi-implicit conformation update for every body. With
    ``split_exact`` the η = 15 diamond trips the speed criterion at s/√2 and s/2 (at 0.81 and 0.77 s) in the
    convergence study; semi-implicit keeps every body ``ok`` at the three sizes and its η-row steps converge."""
    ball = _fig06_ball(doc)
    _use_semi_implicit(doc)
    return (ball + "; ct_integrator: semi_implicit (with split_exact the eta = 15 diamond trips the speed criterion at "
            "s/sqrt2 and s/2; docs/physics_decisions.md §11)")


def _fig12_semi_implicit(doc: dict) -> str:
    """Fig. 12 at ν = 6–218 m²/s: the pure polymer's modulus G = ρν/λ reaches 3.6e7 Pa, the explicit
    conformation update blows up (speed) 0.09 s after the paddle starts; the semi-implicit one runs."""
    _use_semi_implicit(doc)
    return ("ct_integrator: semi_implicit (with split_exact the stiff polymer, G up to 3.6e7 Pa, blows up 0.09 s "
            "after the paddle starts; docs/physics_decisions.md §10)")


def _semi_implicit(doc: dict) -> str:
    """Every figure but Fig. 6 (:func:`_fig06`) has λ ≈ 6 ms and ν up to 10–218 m²/s at this reading: G = c ρ ν/λ of 1e6–4e7 Pa,
    elastic waves of 30–190 m/s, and the explicit conformation update's elastic limit (physics.md §B.3b) at
    0.05–0.5 ms; the semi-implicit update (physics.md Step 4.3) has none."""
    _use_semi_implicit(doc)
    return ("ct_integrator: semi_implicit (G = c rho nu / lambda reaches 1e6-4e7 Pa here: the explicit update's "
            "elastic limit is 0.05-0.5 ms; docs/physics_decisions.md §10)")


#: figures whose C_f is not the paper's but ours (Fig. 11's mixing paragraph gives only the two viscosities):
#: a diffusivity in m²/s chosen at the variant's size, so it scales like one, × factor² / time factor (Fig. 11:
#: 0.015 → 0.96, inside Table 1's [0, 1]). Kept at 0.015 at s = 8 cm, the diffusion time over one spacing, s²/C_f,
#: is 64× the variant's and the stirred stripes stay unmixed (M(3 s) = 0.44; docs/physics_decisions.md §10).
#: The figures whose C_f the paper gives (1, 10, 12) keep its number; the others have C_f = 0.
CHOSEN_DIFFUSIVITY = {"fig11"}


def scale_diffusivity(doc: dict, k: float) -> str:
    """Every scene's ``material.C_f`` × ``k`` (:data:`CHOSEN_DIFFUSIVITY`); the header's line."""
    for sc in _scenes(doc):
        m = sc.setdefault("material", {})
        m["C_f"] = float(f"{float(m.get('C_f', 0.0)) * k:.6g}")
    return (f"C_f x {k:g} (ours, not the paper's: a diffusivity chosen at the variant's size scales with "
            "length^2/time; docs/physics_decisions.md §10)")


#: figure → an edit after scaling (what it changes, for the header)
AFTER = {"fig06": _fig06, "fig12": _fig12_semi_implicit, "fig01": _semi_implicit, "fig07": _semi_implicit,
         "fig09": _semi_implicit, "fig10": _semi_implicit, "fig11": _semi_implicit}


def build(fig: str) -> tuple[Path, str]:
    stem, reason, tf = FIGURES[fig]
    variant = ROOT / "configs" / "scenes" / f"{stem}_pas.yaml"
    doc = yaml.safe_load(variant.read_text())
    s0 = spacing_of(doc)
    factor = TARGET_S / s0
    time_factor = math.sqrt(factor) if tf == "froude" else float(tf)
    new = scale_doc(doc, factor, time_factor)
    edits = [AFTER[fig](new)] if fig in AFTER else []
    if fig in CHOSEN_DIFFUSIVITY:
        edits.append(scale_diffusivity(new, factor ** 2 / time_factor))
    edit = "; ".join(edits) or None
    body = yaml.safe_dump(new, sort_keys=False, default_flow_style=None, width=120)
    return ROOT / "configs" / "scenes" / f"{stem}.yaml", header(fig, variant, factor, time_factor, TARGET_S, reason, edit) + body


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", choices=sorted(FIGURES), default=sorted(FIGURES))
    ap.add_argument("--check", action="store_true", help="exit 1 if a written config is out of date")
    args = ap.parse_args(argv)
    stale = []
    for fig in args.only:
        path, text = build(fig)
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(path.name)
            continue
        path.write_text(text)
        print(f"wrote {path.relative_to(ROOT)}")
    if stale:
        print("out of date (run benchmarks/paper/paper_scale.py): " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
