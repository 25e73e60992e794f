"""Typed, validated scene configuration (DESIGN §8).

Each parameter is declared once in :data:`SCHEMA` with its type, default, allowed range or
choices and a one-line description (STYLE §8). :func:`load_config` reads a YAML file (one
scene, or ``scenes: [...]``), applies ``--set a.b=value`` overrides, fills defaults and
validates; every problem raises :class:`ConfigError` with a one-line message naming the key,
the value and what is allowed.

Ranges follow the paper's Table 1 where it gives one (C_f, C_d0, β0, α0 ∈ [0, 1];
η_f ∈ [0, 0.02]·10 is relaxed to [0, 1] so that the baselines' tests can use other solvents;
η0, η_max ∈ (0, 20] relaxed to (0, 1e4]; λ ∈ (0, 1] relaxed to (0, 100]) — wider than the
paper on purpose, so the Table-3 sweeps can leave the paper's range, but never unphysical.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "load_config", "read_yaml", "resolve_scene", "resolve_batch", "apply_overrides",
           "SCHEMA", "METHODS", "to_yaml"]

METHODS = ("ours", "imm", "dfsph_ev", "dfsph_iv")


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming key, value and allowed set."""


@dataclass
class F:
    """One declared parameter."""

    kind: str  # float | int | bool | str | vec | list | any | float_or_cfl | visc
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    desc: str = ""
    required: bool = False


def _num(lo=None, hi=None, default=None, lo_open=False, desc="", kind="float", required=False):
    return F(kind, default, lo, hi, lo_open, None, desc, required)


SOLVER = {
    "max_volume_error": _num(1e-7, 0.1, 5e-4, desc="incompressibility tolerance: mean (φ−1)+ (η_inc)"),
    "max_divergence_error": _num(1e-7, 1.0, 1e-3, desc="divergence tolerance: mean (dt Dφ/Dt)+ (η_div)"),
    "min_iterations": _num(0, 1000, 2, kind="int", desc="minimum Jacobi iterations of the incompressibility pass"),
    "min_iterations_div": _num(0, 1000, 1, kind="int", desc="minimum Jacobi iterations of the divergence pass (PHYSICS Step 2: ℓ ≥ 1)"),
    "max_iterations": _num(1, 100000, 100, kind="int", desc="maximum Jacobi iterations per pass"),
    "warm_start": F("bool", False, desc="start each pass from 0.5 x the previous step's pressure"),
    "divergence_solve": F("bool", True, desc="run the divergence-free pass (Step 2)"),
    "div_pass": F("str", "dfsph", choices=("dfsph", "imm_code"), desc="PHYSICS A16"),
    "mobility_correction": F("bool", True, desc="PHYSICS A14 (phase mobility ζ in the factor)"),
    "wall_bc": F("str", "noslip", choices=("noslip", "slip"), desc="PHYSICS A17"),
    "transport_limiter": F("str", "pairwise_theta", choices=("pairwise_theta", "imm_exclusion", "none"),
                           desc="α positivity limiter (PHYSICS Step 6.3)"),
    "visc_operator": F("str", "monaghan", choices=("monaghan", "morris"), desc="explicit Laplacian (§1.2)"),
    "grad_correction": F("bool", False, desc="kernel-gradient correction of the velocity gradient"),
    "cg_tolerance": _num(1e-12, 1.0, 1e-4, desc="relative residual of the implicit-viscosity CG (dfsph_iv)"),
    "cg_max_iterations": _num(1, 100000, 100, kind="int", desc="maximum CG iterations (dfsph_iv)"),
    "max_speed": _num(0.0, 1e6, 100.0, lo_open=True, desc="a scene faster than this (m/s) is marked unstable"),
    "n_min": _num(0, 1000, None, kind="int", desc="neighbour count below which the divergence residual is 0 (default 7 in 2D, 20 in 3D)"),
}

MATERIAL = {
    "C_d0": _num(0.0, 1.0, 0.6, desc="rest drag coefficient (Table 1)"),
    "C_f": _num(0.0, 1.0, 0.015, desc="diffusion coefficient, m²/s (Table 1, eq. 14)"),
    "beta0": _num(0.0, 1.0e3, 0.25, desc="rest shear-thinning factor, 1/s (eq. 27)"),
    "alpha0": _num(0.0, 1.0, 0.55, desc="phase volume fraction threshold (eqs. 27, 31)"),
    "eta0": _num(0.0, 1.0e4, 6.0, lo_open=True, desc="basic viscosity of the solution, Pa s (eq. 30)"),
    "eta_max": _num(0.0, 1.0e4, 10.0, lo_open=True, desc="max viscosity of the solution, Pa s (eq. 31)"),
    "relaxation_time": _num(0.0, 100.0, 0.006, lo_open=True, desc="λ, s (eq. 18)"),
    "cross_l": _num(0.0, 1.0e6, 10.0, desc="l in eqs. 28/31, s"),
    "cross_N": _num(0.0, 100.0, 5.0, desc="N in eqs. 28/31"),
    "kappa_n": _num(0.0, 10.0, 1.2, desc="n in eq. 29"),
    "kappa_delta": _num(1e-6, 1.0, 0.05, desc="clamp of 1−α2 in eq. 29 (PHYSICS A13)"),
    "epsilon": _num(0.0, 1.0, 1e-6, desc="ε of eqs. 27, 31"),
    "dynamic_drag": F("bool", True, desc="bonding-effects network (eq. 32); false = constant C_d0"),
    "convected_form": F("str", "upper", choices=("upper", "paper_literal"), desc="PHYSICS A1"),
    "stress_time_scale": F("any", "lambda", desc="'lambda' or a time in seconds (PHYSICS A2)"),
    "beta_scaling": F("str", "rate", choices=("rate", "giesekus"), desc="PHYSICS A4"),
    "rheology_variant": F("str", "paper", choices=("paper", "vtphysics"), desc="PHYSICS A5"),
    "bond_normalise": F("bool", True, desc="PHYSICS A12"),
    "ct_integrator": F("str", "euler", choices=("euler", "split_exact"), desc="conformation update"),
    "stress_form": F("str", "symmetric", choices=("symmetric", "difference"),
                     desc="SPH divergence of the polymer stress: momentum-conserving symmetric (eq. 25, PHYSICS §1.2) "
                          "or the consistent difference form"),
    "solvent_visc": F("str", "imm", choices=("imm", "none"), desc="solvent viscosity term (§3.3b)"),
    "viscosity_units": F("str", "dynamic", choices=("dynamic", "kinematic"), desc="PHYSICS A6"),
}

PHASE = {
    "name": F("str", None, required=True, desc="phase name"),
    "density": _num(1.0, 1.0e5, 1000.0, desc="rest density ρ_k, kg/m³"),
    "viscosity": _num(0.0, 1.0e5, 0.01, desc="phase viscosity, Pa s (η_f for phase 0 in `ours`; μ_k in `imm`)"),
}

VISC_BLOCK = {
    "model": F("str", "newtonian", choices=("newtonian", "cross"), desc="viscosity law"),
    "eta": _num(0.0, 1.0e5, 0.01, desc="Newtonian viscosity, Pa s"),
    "eta_zero": _num(0.0, 1.0e5, 1.0, desc="Cross: viscosity at zero shear, Pa s"),
    "eta_inf": _num(0.0, 1.0e5, 0.01, desc="Cross: viscosity at infinite shear, Pa s"),
    "cross_l": _num(0.0, 1.0e6, 1.0, desc="Cross: l, s"),
    "cross_N": _num(0.0, 100.0, 1.0, desc="Cross: N"),
}

NEIGHBORS = {
    "backend": F("str", "auto", choices=("auto", "cell", "torch_cluster"), desc="pair search backend"),
    "skin": _num(0.0, 10.0, 0.25, desc="Verlet skin as a fraction of the support radius h (pairs are exact for any skin; larger = fewer rebuilds, more candidates)"),
}

TOP = {
    "dim": _num(2, 3, 2, kind="int", desc="spatial dimension"),
    "method": F("str", "dfsph_ev", choices=METHODS, desc="solver"),
    "particle_radius": _num(0.0, 10.0, 0.01, lo_open=True, desc="r; spacing 2r; support h = 4r"),
    "dt": F("float_or_cfl", 0.001, lo=0.0, hi=1.0, lo_open=True, desc="time step, s, or 'cfl'"),
    "cfl_factor": _num(0.0, 1.0, 0.4, lo_open=True, desc="CFL number: dt ≤ cfl_factor·2r/v_max"),
    "dt_max": _num(0.0, 1.0, 5e-3, lo_open=True, desc="largest CFL step, s"),
    "dt_min": _num(0.0, 1.0, 1e-5, lo_open=True, desc="smallest CFL step, s"),
    "t_end": _num(0.0, 1.0e5, 1.0, lo_open=True, desc="simulated time, s"),
    "frame_dt": _num(0.0, 1.0e5, 0.01, lo_open=True, desc="output interval, s"),
    "gravity": F("vec", None, desc="gravity vector, m/s² (default (0, −9.81[, 0]))"),
    "seed": _num(0, 2 ** 31 - 1, 0, kind="int", desc="random seed"),
    "periodic": F("boolvec", None, desc="periodic axes"),
    "domain": F("domain", None, required=True, desc="{min, max}: particles leaving it are an error"),
    "solver": F("block", SOLVER),
    "phases": F("phases", None, desc="list of phases {name, density, viscosity}"),
    "material": F("block", MATERIAL),
    "viscosity": F("visc", 0.01, desc="dfsph_ev/dfsph_iv viscosity: Pa s or a {model: cross, ...} block"),
    "boundaries": F("list", [], desc="boundary bodies"),
    "fluids": F("list", None, required=True, desc="fluid bodies"),
    "neighbors": F("block", NEIGHBORS),
    "calibrate_V0": F("bool", None, desc="2D: V0 := 1/Σ W on an interior lattice (default true in 2D)"),
    "name": F("str", "", desc="scene label"),
    "jitter": _num(0.0, 0.5, 0.0, desc="uniform random jitter of fluid particles, fraction of spacing"),
}

SCHEMA = TOP

SHAPES_FLUID = ("box", "sphere", "polygon", "text")
SHAPES_BOUNDARY = ("box", "plate", "sphere", "polygon", "text")


def _fmt(v) -> str:
    s = repr(v)
    return s if len(s) < 60 else s[:57] + "..."


def _err(key: str, value, allowed: str) -> ConfigError:
    return ConfigError(f"config error: {key} = {_fmt(value)}: {allowed}")


def _check_number(key: str, v, spec: F):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(key, v, f"expected a number ({spec.desc})" if spec.desc else "expected a number")
    if spec.kind == "int":
        if float(v) != int(v):
            raise _err(key, v, "expected an integer")
        v = int(v)
    else:
        v = float(v)
    if not math.isfinite(v):
        raise _err(key, v, "must be finite")
    lo, hi = spec.lo, spec.hi
    if lo is not None and (v < lo or (spec.lo_open and v == lo)):
        br = "(" if spec.lo_open else "["
        raise _err(key, v, f"allowed range {br}{lo}, {hi}]")
    if hi is not None and v > hi:
        br = "(" if spec.lo_open else "["
        raise _err(key, v, f"allowed range {br}{lo}, {hi}]")
    return v


def _check_vec(key: str, v, dim: int, kind="float"):
    if not isinstance(v, (list, tuple)) or len(v) != dim:
        raise _err(key, v, f"expected a list of {dim} {'booleans' if kind == 'bool' else 'numbers'}")
    out = []
    for a, x in enumerate(v):
        if kind == "bool":
            if not isinstance(x, bool):
                raise _err(f"{key}[{a}]", x, "expected true or false")
            out.append(x)
        else:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
                raise _err(f"{key}[{a}]", x, "expected a finite number")
            out.append(float(x))
    return out


def _check_block(prefix: str, given, schema: dict) -> dict:
    if given is None:
        given = {}
    if not isinstance(given, dict):
        raise _err(prefix, given, "expected a mapping")
    for k in given:
        if k not in schema:
            raise _err(f"{prefix}.{k}", given[k], f"unknown key; allowed: {', '.join(sorted(schema))}")
    out = {}
    for k, spec in schema.items():
        key = f"{prefix}.{k}"
        if k not in given or given[k] is None:
            if spec.required:
                raise ConfigError(f"config error: {key} is required ({spec.desc})")
            out[k] = copy.deepcopy(spec.default)
            continue
        v = given[k]
        if spec.kind in ("float", "int"):
            out[k] = _check_number(key, v, spec)
        elif spec.kind == "bool":
            if not isinstance(v, bool):
                raise _err(key, v, "expected true or false")
            out[k] = v
        elif spec.kind == "str":
            if not isinstance(v, str):
                raise _err(key, v, "expected a string" + (f": one of {', '.join(spec.choices)}" if spec.choices else ""))
            if spec.choices and v not in spec.choices:
                raise _err(key, v, f"allowed: {', '.join(spec.choices)}")
            out[k] = v
        else:
            out[k] = v
    return out


def _check_stress_time_scale(key: str, v):
    if v == "lambda":
        return v
    if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 and math.isfinite(v):
        return float(v)
    raise _err(key, v, "allowed: 'lambda' or a positive time in seconds")


def _check_body(key: str, body, dim: int, shapes: tuple, fluid: bool, nphases: int) -> dict:
    if not isinstance(body, dict):
        raise _err(key, body, "expected a mapping with a 'shape' key")
    shape = body.get("shape")
    if shape not in shapes:
        raise _err(f"{key}.shape", shape, f"allowed: {', '.join(shapes)}")
    common = {"shape", "name"}
    if fluid:
        common |= {"alpha", "velocity"}
    else:
        common |= {"motion", "layers", "volume"}
    per_shape = {
        "box": {"min", "max"} | (set() if fluid else {"open_top"}),
        "plate": {"center", "size", "angle_deg", "axis"},
        "sphere": {"center", "radius"} | (set() if fluid else {"solid"}),
        "polygon": {"vertices"},
        "text": {"text", "origin", "height"},
    }[shape]
    allowed = common | per_shape
    for k in body:
        if k not in allowed:
            raise _err(f"{key}.{k}", body[k], f"unknown key for shape '{shape}'; allowed: {', '.join(sorted(allowed))}")
    out = {"shape": shape, "name": str(body.get("name", ""))}

    def need(k):
        if k not in body:
            raise ConfigError(f"config error: {key}.{k} is required for shape '{shape}'")
        return body[k]

    if shape == "box":
        lo = _check_vec(f"{key}.min", need("min"), dim)
        hi = _check_vec(f"{key}.max", need("max"), dim)
        for a in range(dim):
            if hi[a] <= lo[a]:
                raise _err(f"{key}.max[{a}]", hi[a], f"must exceed {key}.min[{a}] = {lo[a]}")
        out.update(min=lo, max=hi)
        if not fluid:
            ot = body.get("open_top", False)
            if not isinstance(ot, bool):
                raise _err(f"{key}.open_top", ot, "expected true or false")
            out["open_top"] = ot
    elif shape == "plate":
        out["center"] = _check_vec(f"{key}.center", need("center"), dim)
        out["size"] = _check_vec(f"{key}.size", need("size"), dim)
        for a, s in enumerate(out["size"]):
            if s <= 0:
                raise _err(f"{key}.size[{a}]", s, "must be > 0")
        out["angle_deg"] = _check_number(f"{key}.angle_deg", body.get("angle_deg", 0.0), F("float", lo=-360, hi=360))
        if dim == 3:
            out["axis"] = _check_vec(f"{key}.axis", body.get("axis", [0.0, 0.0, 1.0]), 3)
    elif shape == "sphere":
        out["center"] = _check_vec(f"{key}.center", need("center"), dim)
        out["radius"] = _check_number(f"{key}.radius", need("radius"), F("float", lo=0.0, hi=1e4, lo_open=True))
        if not fluid:
            out["solid"] = bool(body.get("solid", True))
    elif shape == "polygon":
        if dim != 2:
            raise _err(f"{key}.shape", shape, "polygon is 2D only")
        verts = need("vertices")
        if not isinstance(verts, list) or len(verts) < 3:
            raise _err(f"{key}.vertices", verts, "expected a list of at least 3 [x, y] points")
        out["vertices"] = [_check_vec(f"{key}.vertices[{n}]", p, 2) for n, p in enumerate(verts)]
    elif shape == "text":
        if dim != 2:
            raise _err(f"{key}.shape", shape, "text is 2D only")
        t = need("text")
        if not isinstance(t, str) or not t.strip():
            raise _err(f"{key}.text", t, "expected a non-empty string")
        out["text"] = t
        out["origin"] = _check_vec(f"{key}.origin", need("origin"), 2)
        out["height"] = _check_number(f"{key}.height", need("height"), F("float", lo=0.0, hi=1e4, lo_open=True))
    if fluid:
        alpha = body.get("alpha", [1.0] + [0.0] * (nphases - 1))
        alpha = _check_vec(f"{key}.alpha", alpha, nphases) if isinstance(alpha, (list, tuple)) else alpha
        if not isinstance(alpha, list):
            raise _err(f"{key}.alpha", alpha, f"expected a list of {nphases} volume fractions")
        for k, a in enumerate(alpha):
            if a < 0 or a > 1:
                raise _err(f"{key}.alpha[{k}]", a, "allowed range [0, 1]")
        if abs(sum(alpha) - 1.0) > 1e-6:
            raise _err(f"{key}.alpha", alpha, "volume fractions must sum to 1")
        out["alpha"] = alpha
        out["velocity"] = _check_vec(f"{key}.velocity", body.get("velocity", [0.0] * dim), dim)
    else:
        layers = body.get("layers", 2)
        out["layers"] = int(_check_number(f"{key}.layers", layers, F("int", lo=1, hi=10)))
        vol = body.get("volume", "auto")
        if vol not in ("auto", "lattice", "akinci"):
            raise _err(f"{key}.volume", vol, "allowed: auto, lattice, akinci")
        out["volume"] = vol
        out["motion"] = _check_motion(f"{key}.motion", body.get("motion"), dim)
    return out


def _check_motion(key: str, m, dim: int):
    if m is None:
        return None
    if not isinstance(m, dict) or not m:
        raise _err(key, m, "expected {translate: {...}} and/or {rotate: {...}}")
    out = {}
    for k in m:
        if k not in ("translate", "rotate"):
            raise _err(f"{key}.{k}", m[k], "allowed: translate, rotate")
    if "translate" in m:
        t = m["translate"]
        if not isinstance(t, dict):
            raise _err(f"{key}.translate", t, "expected {velocity, start, stop}")
        for k in t:
            if k not in ("velocity", "start", "stop"):
                raise _err(f"{key}.translate.{k}", t[k], "allowed: velocity, start, stop")
        out["translate"] = {
            "velocity": _check_vec(f"{key}.translate.velocity", t.get("velocity", [0.0] * dim), dim),
            "start": _check_number(f"{key}.translate.start", t.get("start", 0.0), F("float", lo=0.0, hi=1e9)),
            "stop": _check_number(f"{key}.translate.stop", t.get("stop", 1e9), F("float", lo=0.0, hi=1e9)),
        }
    if "rotate" in m:
        t = m["rotate"]
        if not isinstance(t, dict):
            raise _err(f"{key}.rotate", t, "expected {center, omega, axis, start, stop}")
        for k in t:
            if k not in ("center", "omega", "axis", "start", "stop"):
                raise _err(f"{key}.rotate.{k}", t[k], "allowed: center, omega, axis, start, stop")
        if "center" not in t or "omega" not in t:
            raise ConfigError(f"config error: {key}.rotate needs center and omega (rad/s)")
        out["rotate"] = {
            "center": _check_vec(f"{key}.rotate.center", t["center"], dim),
            "omega": _check_number(f"{key}.rotate.omega", t["omega"], F("float", lo=-1e4, hi=1e4)),
            "axis": _check_vec(f"{key}.rotate.axis", t.get("axis", [0.0, 0.0, 1.0]), 3) if dim == 3 else None,
            "start": _check_number(f"{key}.rotate.start", t.get("start", 0.0), F("float", lo=0.0, hi=1e9)),
            "stop": _check_number(f"{key}.rotate.stop", t.get("stop", 1e9), F("float", lo=0.0, hi=1e9)),
        }
    return out


def resolve_scene(raw: dict, where: str = "") -> dict:
    """Validate one scene mapping and return it with every default filled in."""
    if not isinstance(raw, dict):
        raise ConfigError(f"config error: {where or 'scene'} = {_fmt(raw)}: expected a mapping")
    p = where + "." if where else ""
    for k in raw:
        if k not in TOP:
            raise _err(f"{p}{k}", raw[k], "unknown key; allowed: " + ", ".join(sorted(TOP)))
    cfg = {}
    dim = _check_number(f"{p}dim", raw.get("dim", 2), TOP["dim"])
    cfg["dim"] = dim
    for k, spec in TOP.items():
        if k in ("dim", "solver", "material", "neighbors", "phases", "boundaries", "fluids", "domain",
                 "gravity", "periodic", "viscosity", "dt"):
            continue
        v = raw.get(k)
        if v is None:
            cfg[k] = copy.deepcopy(spec.default)
        elif spec.kind in ("float", "int"):
            cfg[k] = _check_number(f"{p}{k}", v, spec)
        elif spec.kind == "bool":
            if not isinstance(v, bool):
                raise _err(f"{p}{k}", v, "expected true or false")
            cfg[k] = v
        elif spec.kind == "str":
            if not isinstance(v, str):
                raise _err(f"{p}{k}", v, "expected a string")
            if spec.choices and v not in spec.choices:
                raise _err(f"{p}{k}", v, f"allowed: {', '.join(spec.choices)}")
            cfg[k] = v
    dt = raw.get("dt", TOP["dt"].default)
    if dt == "cfl":
        cfg["dt"] = "cfl"
    else:
        cfg["dt"] = _check_number(f"{p}dt", dt, F("float", lo=0.0, hi=1.0, lo_open=True, desc="seconds or 'cfl'"))
    cfg["gravity"] = _check_vec(f"{p}gravity", raw["gravity"], dim) if raw.get("gravity") is not None else \
        ([0.0, -9.81] if dim == 2 else [0.0, -9.81, 0.0])
    cfg["periodic"] = _check_vec(f"{p}periodic", raw["periodic"], dim, kind="bool") if raw.get("periodic") is not None \
        else [False] * dim
    dom = raw.get("domain")
    if not isinstance(dom, dict) or set(dom) - {"min", "max"} or "min" not in dom or "max" not in dom:
        raise _err(f"{p}domain", dom, "required: {min: [...], max: [...]}")
    dmin = _check_vec(f"{p}domain.min", dom["min"], dim)
    dmax = _check_vec(f"{p}domain.max", dom["max"], dim)
    for a in range(dim):
        if dmax[a] <= dmin[a]:
            raise _err(f"{p}domain.max[{a}]", dmax[a], f"must exceed domain.min[{a}] = {dmin[a]}")
    cfg["domain"] = {"min": dmin, "max": dmax}
    cfg["solver"] = _check_block(f"{p}solver", raw.get("solver"), SOLVER)
    if cfg["solver"]["n_min"] is None:
        cfg["solver"]["n_min"] = 7 if dim == 2 else 20
    if cfg["solver"]["min_iterations"] > cfg["solver"]["max_iterations"]:
        raise _err(f"{p}solver.min_iterations", cfg["solver"]["min_iterations"],
                   f"must not exceed solver.max_iterations = {cfg['solver']['max_iterations']}")
    cfg["material"] = _check_block(f"{p}material", raw.get("material"), MATERIAL)
    cfg["material"]["stress_time_scale"] = _check_stress_time_scale(
        f"{p}material.stress_time_scale", cfg["material"]["stress_time_scale"])
    cfg["neighbors"] = _check_block(f"{p}neighbors", raw.get("neighbors"), NEIGHBORS)
    phases = raw.get("phases")
    if phases is None:
        phases = [{"name": "water", "density": 1000.0, "viscosity": 0.01}]
        if cfg["method"] in ("ours", "imm"):
            phases.append({"name": "polymer", "density": 1000.0, "viscosity": 1.0})
    if not isinstance(phases, list) or not phases:
        raise _err(f"{p}phases", phases, "expected a non-empty list of {name, density, viscosity}")
    cfg["phases"] = [_check_block(f"{p}phases[{n}]", ph, PHASE) for n, ph in enumerate(phases)]
    if cfg["method"] in ("ours", "imm") and len(cfg["phases"]) != 2:
        raise _err(f"{p}phases", [ph["name"] for ph in cfg["phases"]],
                   f"method {cfg['method']} needs exactly 2 phases (water, polymer)")
    visc = raw.get("viscosity", TOP["viscosity"].default)
    if isinstance(visc, dict):
        cfg["viscosity"] = _check_block(f"{p}viscosity", visc, VISC_BLOCK)
    else:
        eta = _check_number(f"{p}viscosity", visc, F("float", lo=0.0, hi=1e5, desc="Pa s or a {model: ...} block"))
        cfg["viscosity"] = _check_block(f"{p}viscosity", {"model": "newtonian", "eta": eta}, VISC_BLOCK)
    K = len(cfg["phases"])
    bnds = raw.get("boundaries", [])
    if not isinstance(bnds, list):
        raise _err(f"{p}boundaries", bnds, "expected a list of bodies")
    cfg["boundaries"] = [_check_body(f"{p}boundaries[{n}]", b, dim, SHAPES_BOUNDARY, False, K)
                         for n, b in enumerate(bnds)]
    fl = raw.get("fluids")
    if not isinstance(fl, list) or not fl:
        raise _err(f"{p}fluids", fl, "expected a non-empty list of fluid bodies (empty scene)")
    cfg["fluids"] = [_check_body(f"{p}fluids[{n}]", b, dim, SHAPES_FLUID, True, K) for n, b in enumerate(fl)]
    if cfg["calibrate_V0"] is None:
        cfg["calibrate_V0"] = dim == 2
    if cfg["frame_dt"] > cfg["t_end"]:
        raise _err(f"{p}frame_dt", cfg["frame_dt"], f"must not exceed t_end = {cfg['t_end']}")
    if cfg["dt"] != "cfl" and cfg["dt"] > cfg["frame_dt"] * (1 + 1e-9):
        raise _err(f"{p}dt", cfg["dt"], f"must not exceed frame_dt = {cfg['frame_dt']}")
    h = 4.0 * cfg["particle_radius"]
    for a in range(dim):
        if cfg["periodic"][a] and dmax[a] - dmin[a] < 2 * h:
            raise _err(f"{p}domain", cfg["domain"], f"periodic axis {a} must be at least 2h = {2 * h} long")
    return cfg


def resolve_batch(raw: dict) -> list[dict]:
    """A file's top-level mapping → a list of resolved scenes (``scenes: [...]`` or one scene)."""
    if not isinstance(raw, dict):
        raise ConfigError(f"config error: top level = {_fmt(raw)}: expected a mapping")
    if "scenes" in raw:
        extra = set(raw) - {"scenes"}
        if extra:
            k = sorted(extra)[0]
            raise _err(k, raw[k], "a file with 'scenes' holds nothing else")
        sc = raw["scenes"]
        if not isinstance(sc, list) or not sc:
            raise _err("scenes", sc, "expected a non-empty list of scenes")
        out = [resolve_scene(s, f"scenes[{n}]") for n, s in enumerate(sc)]
    else:
        out = [resolve_scene(raw)]
    first = out[0]
    for n, s in enumerate(out[1:], 1):
        for k in ("dim", "particle_radius", "method", "dt", "frame_dt", "t_end"):
            if s[k] != first[k]:
                raise _err(f"scenes[{n}].{k}", s[k], f"all scenes of a batch share {k} (scenes[0] has {first[k]!r})")
        if len(s["phases"]) != len(first["phases"]):
            raise _err(f"scenes[{n}].phases", len(s["phases"]), "all scenes of a batch have the same number of phases")
        for k in ("solver", "neighbors"):
            if s[k] != first[k]:
                raise _err(f"scenes[{n}].{k}", s[k], f"all scenes of a batch share the {k} block")
        for k in ("convected_form", "stress_time_scale", "beta_scaling", "rheology_variant", "bond_normalise",
                  "ct_integrator", "stress_form", "solvent_visc", "viscosity_units", "dynamic_drag"):
            if s["material"][k] != first["material"][k]:
                raise _err(f"scenes[{n}].material.{k}", s["material"][k], "switches are shared by a batch")
        if s["viscosity"]["model"] != first["viscosity"]["model"]:
            raise _err(f"scenes[{n}].viscosity.model", s["viscosity"]["model"], "shared by a batch")
    for n, s in enumerate(out):
        if not s["name"]:
            s["name"] = f"{n:05d}"
    return out


def _parse_value(text: str):
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """Apply ``a.b=value`` overrides (value parsed as YAML; list indices as ``fluids.0.alpha``).

    With ``scenes: [...]`` an override without a ``scenes.N.`` prefix applies to every scene.
    """
    raw = copy.deepcopy(raw)
    for ov in overrides or []:
        if "=" not in ov:
            raise ConfigError(f"config error: --set {ov!r}: expected key=value")
        key, val = ov.split("=", 1)
        parts = [q for q in key.strip().split(".") if q]
        if not parts:
            raise ConfigError(f"config error: --set {ov!r}: empty key")
        value = _parse_value(val)
        targets = [raw]
        if "scenes" in raw and parts[0] != "scenes":
            targets = raw["scenes"]
        for t in targets:
            _set_path(t, parts, value, key)
    return raw


def _set_path(d, parts, value, key):
    for n, q in enumerate(parts[:-1]):
        if isinstance(d, list):
            try:
                d = d[int(q)]
            except (ValueError, IndexError):
                raise ConfigError(f"config error: --set {key}: no list element {q!r}") from None
        else:
            if q not in d or d[q] is None:
                d[q] = {}
            d = d[q]
    last = parts[-1]
    if isinstance(d, list):
        try:
            d[int(last)] = value
        except (ValueError, IndexError):
            raise ConfigError(f"config error: --set {key}: no list element {last!r}") from None
    elif isinstance(d, dict):
        d[last] = value
    else:
        raise ConfigError(f"config error: --set {key}: {'.'.join(parts[:-1])} is not a mapping")


def read_yaml(path, make_error):
    """A YAML file's content; ``make_error(msg)`` builds the one-line error for a missing, invalid
    or empty file (shared by scene files and datagen's sweep files)."""
    path = Path(path)
    if not path.is_file():
        raise make_error(f"{path}: no such file")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise make_error(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    if raw is None:
        raise make_error(f"{path}: empty file")
    return raw


def load_config(path_or_dict, overrides: list[str] | None = None) -> list[dict]:
    """Read, override, fill defaults and validate; returns the list of resolved scenes."""
    if isinstance(path_or_dict, (str, Path)):
        raw = read_yaml(path_or_dict, lambda msg: ConfigError(f"config error: {msg}"))
    else:
        raw = path_or_dict
    raw = apply_overrides(raw, overrides or [])
    return resolve_batch(raw)


def to_yaml(scenes: list[dict]) -> str:
    """The resolved configuration as YAML (stored in trajectory files)."""
    obj = scenes[0] if len(scenes) == 1 else {"scenes": scenes}
    return yaml.safe_dump(obj, sort_keys=False)
