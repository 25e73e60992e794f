"""Typed, validated scene configuration (architecture.md §8).

Every parameter is a field of one of the config models below, declared once with its type,
default, allowed range or choices, unit, description and *scope* (architecture.md §9.3):

* ``scope="scene"``: may differ between the scenes of a batch; numbers become (S,) tensors in
  :class:`torchsph.state.Params` (many materials and mixtures in one pass);
* ``scope="batch"``: shared by every scene of a batch (a switch, or a number the step is built
  around, such as ``dt``); :func:`resolve_batch` checks the scenes agree.

:func:`load_config` reads a YAML file (one scene, or ``scenes: [...]``), applies
``--set a.b=value`` overrides, fills defaults and validates into a list of :class:`Scene`.
Every problem raises :class:`ConfigError` with one line naming the key, the value and what is
allowed. The models read like the YAML (``scene.material.C_d0``); for tools that treat a
resolved scene as a mapping, models also answer ``scene["material"]["C_d0"]`` (read only).

YAML is read strictly (:func:`read_yaml`): numbers such as ``2e-3`` are numbers (YAML 1.2),
booleans are only ``true``/``false``, and a key given twice in one mapping is an error.

Ranges follow the paper's Table 1 where it gives one (C_f, C_d0, β0, α0 ∈ [0, 1]; η_f relaxed to
[0, 1e6] so that the baselines' tests can use other solvents; η0, η_max ∈ (0, 20] relaxed to
(0, 1e6]; λ ∈ (0, 1] relaxed to (0, 100]) — wider than the paper on purpose, so the Table-3
sweeps can leave the paper's range and the paper's 15 m²/s read as Pa·s (1.5e4 at ρ = 1000) is
accepted, but never unphysical. Every viscosity range is the same number in either reading of
``material.viscosity_units`` (physics.md A6).
"""
from __future__ import annotations

import copy
import dataclasses
import math
import re
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Union

import yaml

from .lattice import spacing as _spacing, support_radius as _support_radius

__all__ = ["ConfigError", "load_config", "read_yaml", "resolve_scene", "resolve_batch", "apply_overrides",
           "set_path", "check_number", "to_yaml", "Scene", "Solver", "Stability", "Settle", "Material", "Phase", "Viscosity", "Neighbors",
           "Domain", "Motion", "Translate", "Rotate", "FluidBody", "BoundaryBody", "Model", "param", "spec_of",
           "scene_numbers", "METHOD_PHASES", "default_phases"]


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming key, value and allowed set."""


# =============================================================================================
# The field machinery: one declaration per parameter, one validator for every model
# =============================================================================================

_REQUIRED = object()


@dataclass(frozen=True)
class Spec:
    """What a field accepts. ``kind`` refines the annotation where it is not enough:
    ``vec`` (D numbers), ``boolvec`` (D booleans), ``vec2``/``vec3`` (2 or 3 numbers), ``alpha``
    (K volume fractions summing to 1), ``raw`` (passed through; its owner validates it)."""

    lo: Optional[float] = None
    hi: Optional[float] = None
    lo_open: bool = False
    unit: str = ""
    desc: str = ""
    scope: str = "scene"
    kind: str = ""


def param(default=_REQUIRED, *, lo=None, hi=None, lo_open=False, unit="", desc="", scope="scene", kind="",
          factory=None):
    """A config field: default (or required), range, unit, description and scope (module docstring)."""
    meta = {"spec": Spec(lo, hi, lo_open, unit, desc, scope, kind)}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    if default is _REQUIRED:
        return field(default=None, metadata={**meta, "required": True})
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: copy.deepcopy(d), metadata=meta)
    return field(default=default, metadata=meta)


def spec_of(cls, name: str) -> Spec:
    """The :class:`Spec` of field ``name`` of model ``cls``."""
    return next(f for f in dataclasses.fields(cls) if f.name == name).metadata["spec"]


def _fmt(v) -> str:
    s = repr(v)
    return s if len(s) < 60 else s[:57] + "..."


def _err(key: str, value, allowed: str) -> ConfigError:
    return ConfigError(f"config error: {key} = {_fmt(value)}: {allowed}")


def check_number(key: str, v, spec: Spec, integer: bool = False, make_error=None):
    """``v`` as a float (or int) within ``spec``'s range; one-line error naming ``key`` otherwise.

    Shared by the scene models and datagen's sweep files (``make_error(key, value, allowed)``).
    """
    mk = make_error or _err
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return _raise(mk(key, v, f"expected a number ({spec.desc})" if spec.desc else "expected a number"))
    if not math.isfinite(float(v)):
        return _raise(mk(key, v, "must be finite"))
    if integer:
        if float(v) != int(v):
            return _raise(mk(key, v, "expected an integer"))
        v = int(v)
    else:
        v = float(v)
    lo, hi = spec.lo, spec.hi
    if (lo is not None and (v < lo or (spec.lo_open and v == lo))) or (hi is not None and v > hi):
        br = "(" if spec.lo_open else "["
        return _raise(mk(key, v, f"allowed range {br}{lo}, {hi}]"))
    return v


def _raise(e: Exception):
    raise e


def _check_vec(key: str, v, n: int, kind="float"):
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _err(key, v, f"expected a list of {n} {'booleans' if kind == 'bool' else 'numbers'}")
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


def _choices(tp) -> Optional[tuple]:
    return typing.get_args(tp) if typing.get_origin(tp) is Literal else None


class Model:
    """Base of the config models: generic parsing from a mapping, and read access by key."""

    def __getitem__(self, key: str):
        """Read-only mapping-style access (``scene["material"]["C_d0"]``) for tools that treat a
        resolved scene as a mapping; the solver itself reads attributes."""
        if key not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default=None):
        return getattr(self, key, default) if key in self.__dataclass_fields__ else default

    def __contains__(self, key) -> bool:
        return key in self.__dataclass_fields__

    def keys(self):
        return [f.name for f in dataclasses.fields(self)]

    def to_dict(self) -> dict:
        """Plain nested dicts/lists (YAML-ready) that :func:`resolve_scene` reads back to an equal
        model: every default filled in, unset optional keys left out."""
        return _plain(self)

    @classmethod
    def parse(cls, raw, where: str, ctx: dict, skip=()):
        """Validate ``raw`` (a mapping) into ``cls``; ``ctx`` gives ``dim`` and ``K`` for vectors."""
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            raise _err(where, raw, "expected a mapping")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for k in raw:
            if k not in fields:
                raise _err(f"{where}.{k}" if where else str(k), raw[k],
                           f"unknown key; allowed: {', '.join(sorted(fields))}")
        hints = typing.get_type_hints(cls)
        out = {}
        for name, f in fields.items():
            if name in skip:
                continue
            key = f"{where}.{name}" if where else name
            if name not in raw or raw[name] is None:
                if f.metadata.get("required"):
                    raise ConfigError(f"config error: {key} is required ({f.metadata['spec'].desc})")
                continue  # the dataclass default
            out[name] = _parse_value(key, raw[name], hints[name], f.metadata.get("spec", Spec()), ctx)
        return out


def _plain(v):
    if isinstance(v, Model):  # unset optional keys (other shapes' geometry, no motion) are left out
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v) if getattr(v, f.name) is not None}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _parse_value(key, v, tp, spec: Spec, ctx):
    origin = typing.get_origin(tp)
    if origin is Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _parse_value(key, v, args[0], spec, ctx)
    if spec.kind == "raw":  # validated by the owner of the field (e.g. datagen's sweep variables)
        return v
    if spec.kind == "vec":
        return _check_vec(key, v, ctx["dim"])
    if spec.kind == "boolvec":
        return _check_vec(key, v, ctx["dim"], "bool")
    if spec.kind in ("vec2", "vec3"):
        return _check_vec(key, v, int(spec.kind[-1]))
    if spec.kind == "alpha":
        K = ctx["K"]
        if not isinstance(v, (list, tuple)):
            raise _err(key, v, f"expected a list of {K} volume fractions")
        a = _check_vec(key, v, K)
        for k, x in enumerate(a):
            if x < 0 or x > 1:
                raise _err(f"{key}[{k}]", x, "allowed range [0, 1]")
        if abs(sum(a) - 1.0) > 1e-6:
            raise _err(key, a, "volume fractions must sum to 1")
        return a
    ch = _choices(tp)
    if ch is not None:
        if not isinstance(v, str):
            raise _err(key, v, f"expected a string: one of {', '.join(ch)}")
        if v not in ch:
            raise _err(key, v, f"allowed: {', '.join(ch)}")
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise _err(key, v, "expected true or false")
        return v
    if tp is int:
        return check_number(key, v, spec, integer=True)
    if tp is float:
        return check_number(key, v, spec)
    if tp is str:
        if not isinstance(v, str):
            raise _err(key, v, "expected a string")
        return v
    if isinstance(tp, type) and issubclass(tp, Model):
        return tp.build(v, key, ctx)
    raise AssertionError(f"no parser for {key}: {tp}")  # pragma: no cover - a declaration error


# =============================================================================================
# The models
# =============================================================================================

def _batch(default, **kw):
    return param(default, scope="batch", **kw)


@dataclass
class Stability(Model):
    """``solver.stability:`` — the stability criteria of physics.md §B checked on every run (:mod:`torchsph.stability`).

    A scene that breaches one is frozen and marked ``unstable: <criterion> (<value> vs <bound>) at t=…``.
    """

    enabled: bool = _batch(True, desc="check the criteria (false: only non-finite state and solver.max_speed)")
    max_speed: Union[str, float] = _batch(
        "auto", desc="largest |v̄|, m/s; 'auto' = 1.5 sqrt(2|g|H) + 1 m/s + 2 (initial fluid speed + wall speed), "
                     "H the domain's extent along g (physics.md §B criterion 2)")
    mean_volume_error: float = _batch(1e-3, lo=0.0, hi=1.0, lo_open=True,
                                      desc="run average of mean_i (φ_i − 1)+ (physics.md §B criterion 3)")
    max_volume_error: float = _batch(0.1, lo=0.0, hi=10.0, lo_open=True,
                                     desc="max_i φ_i − 1 after grace_steps (physics.md §B criterion 3 uses 0.05 for its block "
                                          "drop; a 2D wall impact at CFL 0.4 peaks near 0.07 in stable runs: "
                                          "docs/physics_decisions.md)")
    grace_steps: int = _batch(10, lo=0, hi=10 ** 6, desc="steps before max_volume_error applies")
    capped_fraction: float = _batch(0.01, lo=0.0, hi=1.0,
                                    desc="share of steps allowed to hit solver.max_iterations (physics.md §B criterion 4)")
    average_min_steps: int = _batch(100, lo=1, hi=10 ** 6,
                                    desc="steps before the run averages (mean volume error, capped share) are judged "
                                         "during the run; at its end a shorter run counts its missing steps as clean "
                                         "(torchsph.stability: the short-run rule)")
    energy_tolerance: float = _batch(0.05, lo=0.0, hi=100.0,
                                     desc="allowed energy creation, fraction of max(E_kin(0), E_pot(0), wall work) "
                                          "(physics.md §B criterion 6)")
    energy_floor_speed: float = _batch(0.01, lo=0.0, hi=100.0, unit="m/s",
                                       desc="absolute floor of the energy tolerance: ½ M v² of the scene at this speed")
    max_trace: float = _batch(1e4, lo=1.0, hi=1e12, desc="largest tr C (physics.md §B criterion 7)")
    alpha_tolerance: float = _batch(1e-5, lo=0.0, hi=1.0, desc="α may leave [0, 1] by this much (physics.md §B criterion 8)")

    @classmethod
    def build(cls, raw, where, ctx):
        vals = cls.parse(raw, where, ctx, skip=("max_speed",))
        ms = (raw or {}).get("max_speed") if isinstance(raw, dict) else None
        if ms is not None:
            if ms != "auto":
                ms = check_number(f"{where}.max_speed", ms, Spec(lo=0.0, hi=1e6, lo_open=True,
                                                                 desc="m/s or 'auto'"))
            vals["max_speed"] = ms
        return cls(**vals)


@dataclass
class Solver(Model):
    """``solver:`` — pressure solver, operators, boundary conditions (all shared by a batch)."""

    max_volume_error: float = _batch(1e-4, lo=1e-7, hi=0.1, desc="incompressibility tolerance: mean (φ−1)+ (η_inc, "
                                                                   "physics.md §6)")
    max_divergence_error: float = _batch(1e-3, lo=1e-7, hi=1.0,
                                         desc="divergence tolerance: mean (dt Dφ/Dt)+ (η_div, physics.md §6)")
    min_iterations: int = _batch(2, lo=0, hi=1000, desc="minimum Jacobi iterations of the incompressibility pass")
    min_iterations_div: int = _batch(1, lo=0, hi=1000,
                                     desc="minimum Jacobi iterations of the divergence pass (physics.md Step 2: ℓ ≥ 1)")
    max_iterations: int = _batch(100, lo=1, hi=100000, desc="maximum Jacobi iterations per pass")
    warm_start: bool = _batch(False, desc="start each pass from 0.5 x the previous step's pressure")
    compile: Literal["auto", "on", "off"] = _batch(
        "auto", desc="torch.compile the step's phases (off = the eager reference path); auto = on CUDA; on CPU only "
                     "where it measured faster (ours from 30k particles; docs/performance.md); TORCHSPH_COMPILE=0|1 "
                     "overrides auto")
    pair_backend: Literal["auto", "reference", "fused"] = _batch(
        "auto", desc="pair sums: fused (the C++ pair passes of torchsph._ext: a cell list per step, one loop per sum), "
                     "reference (the pure-PyTorch pair lists); auto = fused on CPU when the extension is built and the "
                     "step is eager, else reference (docs/performance.md); TORCHSPH_PAIR_BACKEND=reference|fused "
                     "overrides auto")
    check_every: int = _batch(0, lo=0, hi=64, desc="Jacobi iterations between host checks of convergence (0 = auto: "
                                                   "1 on CPU, 4 on CUDA); the result does not depend on it")
    divergence_solve: bool = _batch(True, desc="run the divergence-free pass (Step 2)")
    div_pass: Literal["dfsph", "imm_code"] = _batch("dfsph", desc="physics.md A16")
    mobility_correction: bool = _batch(True, desc="physics.md A14 (phase mobility ζ in the factor)")
    wall_bc: Literal["noslip", "slip"] = _batch("noslip", desc="physics.md A17")
    transport_limiter: Literal["pairwise_theta", "imm_exclusion", "none"] = _batch(
        "pairwise_theta", desc="α positivity limiter (physics.md Step 6.3)")
    visc_operator: Literal["monaghan", "morris"] = _batch("monaghan", desc="explicit Laplacian (physics.md §1.2)")
    grad_correction: bool = _batch(False, desc="kernel-gradient correction of the velocity gradient")
    cg_tolerance: float = _batch(1e-4, lo=1e-12, hi=1.0, desc="relative residual of the implicit-viscosity CG (dfsph_iv)")
    cg_max_iterations: int = _batch(100, lo=1, hi=100000, desc="maximum CG iterations (dfsph_iv)")
    ct_tolerance: float = _batch(1e-6, lo=1e-14, hi=1.0, desc="relative residual of the BiCGSTAB solve of "
                                                               "ct_integrator: semi_implicit (physics.md Step 4.3)")
    ct_max_iterations: int = _batch(200, lo=1, hi=100000,
                                    desc="maximum BiCGSTAB iterations of ct_integrator: semi_implicit")
    ct_theta: float = _batch(0.5, lo=0.5, hi=1.0, desc="θ of ct_integrator: semi_implicit (0.5 trapezoidal: no "
                                                          "damping of elastic waves; 1 backward Euler)")
    max_speed: float = _batch(100.0, lo=0.0, hi=1e6, lo_open=True, unit="m/s",
                              desc="a scene faster than this (m/s) is marked unstable")
    n_min: Optional[int] = _batch(None, lo=0, hi=1000,
                                  desc="neighbour count below which the divergence residual is 0 (default 7 in 2D, "
                                       "20 in 3D)")
    stability: Stability = param(factory=Stability, scope="batch", desc="stability criteria (physics.md §B)")

    @classmethod
    def build(cls, raw, where, ctx):
        if isinstance(raw, dict) and raw.get("stability") is None:
            raw = {**raw, "stability": {}}
        s = cls(**cls.parse(raw if raw is not None else {"stability": {}}, where, ctx))
        if s.n_min is None:
            s.n_min = 7 if ctx["dim"] == 2 else 20
        if s.min_iterations > s.max_iterations:
            raise _err(f"{where}.min_iterations", s.min_iterations,
                       f"must not exceed solver.max_iterations = {s.max_iterations}")
        return s


@dataclass
class Material(Model):
    """``material:`` — the paper's Table 1 numbers (per scene) and the physics.md switches (per batch)."""

    C_d0: float = param(0.6, lo=0.0, hi=1.0, desc="rest drag coefficient (Table 1)")
    C_f: float = param(0.015, lo=0.0, hi=1.0, unit="m²/s", desc="diffusion coefficient, m²/s (Table 1, eq. 14)")
    beta0: float = param(0.25, lo=0.0, hi=1.0e3, unit="1/s", desc="rest shear-thinning factor, 1/s (eq. 27)")
    alpha0: float = param(0.55, lo=0.0, hi=1.0, desc="phase volume fraction threshold (eqs. 27, 31)")
    eta0: float = param(6.0, lo=0.0, hi=1.0e6, lo_open=True, unit="Pa s",
                        desc="basic viscosity of the solution, Pa s (eq. 30; m²/s with viscosity_units: kinematic)")
    eta_max: float = param(10.0, lo=0.0, hi=1.0e6, lo_open=True, unit="Pa s",
                           desc="max viscosity of the solution, Pa s (eq. 31; m²/s with viscosity_units: kinematic)")
    relaxation_time: float = param(0.006, lo=0.0, hi=100.0, lo_open=True, unit="s", desc="λ, s (eq. 18)")
    cross_l: float = param(0.5, lo=0.0, hi=1.0e6, unit="s",
                           desc="l in eqs. 28/31, s (docs/physics_decisions.md: the pooled median shear rate of Figs. 7 and 1)")
    cross_N: float = param(1.0, lo=0.0, hi=100.0, desc="N in eqs. 28/31 (docs/physics_decisions.md)")
    kappa_n: float = param(1.2, lo=0.0, hi=10.0, desc="n in eq. 29")
    kappa_delta: float = param(0.05, lo=1e-6, hi=1.0, desc="clamp of 1−α2 in eq. 29 (physics.md A13)")
    epsilon: float = param(1e-6, lo=0.0, hi=1.0, desc="ε of eqs. 27, 31")
    dynamic_drag: bool = _batch(True, desc="bonding-effects network (eq. 32); false = constant C_d0")
    bonded_drag: bool = _batch(False, desc="interphase drag of the bonding network, rate (C_d - C_d0)/((1 - C_d + "
                                           "1e-3) relaxation_time), implicit, on the drift (not in the paper; "
                                           "physics.md Step 1.3b; method ours)")
    convected_form: Literal["upper", "paper_literal"] = _batch("upper", desc="physics.md A1")
    stress_time_scale: Union[str, float] = _batch("lambda", desc="'lambda' or a time in seconds (physics.md A2)")
    beta_scaling: Literal["rate", "giesekus"] = _batch("rate", desc="physics.md A4")
    rheology_variant: Literal["paper", "vtphysics"] = _batch("paper", desc="physics.md A5")
    bond_normalise: bool = _batch(True, desc="physics.md A12")
    ct_integrator: Literal["euler", "split_exact", "semi_implicit"] = _batch(
        "euler", desc="conformation update (physics.md Step 4.3; semi_implicit: trapezoidal conformation-velocity "
                      "coupling, method ours)")
    stress_form: Literal["symmetric", "difference"] = _batch(
        "symmetric", desc="SPH divergence of the polymer stress: momentum-conserving symmetric (eq. 25, "
                          "physics.md §1.2) or the consistent difference form")
    solvent_visc: Literal["imm", "none"] = _batch("imm", desc="solvent viscosity term (physics.md §3.3b)")
    viscosity_units: Literal["dynamic", "kinematic"] = param(
        "dynamic", desc="how every viscosity number of the scene reads (phases, eta0, eta_max, the viscosity block): "
                        "dynamic, Pa s; kinematic, m²/s with eta_dyn = rho nu (physics.md A6; per scene)")
    artificial_stress: bool = _batch(False, desc="artificial stress against the tensile instability of the polymer "
                                                 "stress [Gray, Monaghan & Swift 2001] (physics.md §1.2; ours only)")
    artificial_stress_epsilon: float = param(0.3, lo=0.0, hi=1.0, desc="ε of the artificial stress: R' = −ε σ' for "
                                                                      "each tensile principal stress (physics.md §1.2)")
    artificial_stress_n: float = param(4.0, lo=0.0, hi=16.0, lo_open=True,
                                       desc="exponent n of f_ij^n, f_ij = W(r_ij)/W(s) (physics.md §1.2)")

    @classmethod
    def build(cls, raw, where, ctx):
        vals = cls.parse(raw, where, ctx, skip=("stress_time_scale",))
        sts = (raw or {}).get("stress_time_scale") if isinstance(raw, dict) else None
        if sts is not None:
            key = f"{where}.stress_time_scale"
            if sts != "lambda" and (isinstance(sts, bool) or not isinstance(sts, (int, float))
                                    or not math.isfinite(sts) or sts <= 0):
                raise _err(key, sts, "allowed: 'lambda' or a positive time in seconds")
            vals["stress_time_scale"] = sts if sts == "lambda" else float(sts)
        return cls(**vals)


@dataclass
class Phase(Model):
    """One entry of ``phases:``."""

    name: str = param(desc="phase name", scope="batch")
    density: float = param(1000.0, lo=1.0, hi=1.0e5, unit="kg/m³", desc="rest density ρ_k, kg/m³")
    viscosity: float = param(0.01, lo=0.0, hi=1.0e6, unit="Pa s",
                             desc="phase viscosity, Pa s (η_f for phase 0 in `ours`; μ_k in `imm`; m²/s with "
                                  "material.viscosity_units: kinematic)")

    @classmethod
    def build(cls, raw, where, ctx):
        return cls(**cls.parse(raw, where, ctx))


@dataclass
class Viscosity(Model):
    """``viscosity:`` of the single-phase baselines: a number (Newtonian, Pa s) or this block (m²/s with
    ``material.viscosity_units: kinematic``)."""

    model: Literal["newtonian", "cross"] = _batch("newtonian", desc="viscosity law")
    eta: float = param(0.01, lo=0.0, hi=1.0e6, unit="Pa s", desc="Newtonian viscosity, Pa s")
    eta_zero: float = param(1.0, lo=0.0, hi=1.0e6, unit="Pa s", desc="Cross: viscosity at zero shear, Pa s")
    eta_inf: float = param(0.01, lo=0.0, hi=1.0e6, unit="Pa s", desc="Cross: viscosity at infinite shear, Pa s")
    cross_l: float = param(1.0, lo=0.0, hi=1.0e6, unit="s", desc="Cross: l, s")
    cross_N: float = param(1.0, lo=0.0, hi=100.0, desc="Cross: N")

    @classmethod
    def build(cls, raw, where, ctx):
        if isinstance(raw, dict):
            return cls(**cls.parse(raw, where, ctx))
        eta = check_number(where, raw, Spec(lo=0.0, hi=1e6, desc="Pa s or a {model: ...} block"))
        return cls(model="newtonian", eta=eta)


@dataclass
class Neighbors(Model):
    """``neighbors:`` — the pair search."""

    backend: Literal["auto", "cell", "torch_cluster"] = _batch("auto", desc="pair search backend")
    skin: float = _batch(0.25, lo=0.0, hi=10.0,
                         desc="Verlet skin as a fraction of the support radius h (pairs are exact for any skin; "
                              "larger = fewer rebuilds, more candidates)")
    layout: Literal["auto", "dense", "edges"] = _batch(
        "auto", desc="pair layout: dense (N, K) padded neighbour matrices with a fixed shape between rebuilds, "
                     "edges (pair lists compacted to r < h every step, CSR pressure sums); auto = dense when the "
                     "step is compiled, edges when eager (the faster layout of each path, docs/performance.md)")

    @classmethod
    def build(cls, raw, where, ctx):
        return cls(**cls.parse(raw, where, ctx))


@dataclass
class Domain(Model):
    """``domain: {min, max}`` — particles leaving it are an error (and the periodic box)."""

    min: list = param(kind="vec", unit="m", desc="lower corner")
    max: list = param(kind="vec", unit="m", desc="upper corner")

    @classmethod
    def build(cls, raw, where, ctx):
        if not isinstance(raw, dict) or set(raw) - {"min", "max"} or "min" not in raw or "max" not in raw:
            raise _err(where, raw, "required: {min: [...], max: [...]}")
        d = cls(**cls.parse(raw, where, ctx))
        for a in range(ctx["dim"]):
            if d.max[a] <= d.min[a]:
                raise _err(f"{where}.max[{a}]", d.max[a], f"must exceed domain.min[{a}] = {d.min[a]}")
        return d


@dataclass
class Translate(Model):
    velocity: list = param(kind="vec", unit="m/s", desc="translation velocity", factory=list)
    start: float = param(0.0, lo=0.0, hi=1e9, unit="s", desc="start time")
    stop: float = param(1e9, lo=0.0, hi=1e9, unit="s", desc="stop time")

    @classmethod
    def build(cls, raw, where, ctx):
        if not isinstance(raw, dict):
            raise _err(where, raw, "expected {velocity, start, stop}")
        for k in raw:
            if k not in ("velocity", "start", "stop"):
                raise _err(f"{where}.{k}", raw[k], "allowed: velocity, start, stop")
        t = cls(**cls.parse(raw, where, ctx))
        if not t.velocity:
            t.velocity = [0.0] * ctx["dim"]
        return t


@dataclass
class Rotate(Model):
    center: list = param(kind="vec", unit="m", desc="rotation centre")
    omega: float = param(lo=-1e4, hi=1e4, unit="rad/s", desc="angular velocity (2D: counter-clockwise)")
    axis: Optional[list] = param(None, kind="vec3", desc="3D rotation axis (default z)")
    start: float = param(0.0, lo=0.0, hi=1e9, unit="s", desc="start time")
    stop: float = param(1e9, lo=0.0, hi=1e9, unit="s", desc="stop time")

    @classmethod
    def build(cls, raw, where, ctx):
        if not isinstance(raw, dict):
            raise _err(where, raw, "expected {center, omega, axis, start, stop}")
        for k in raw:
            if k not in ("center", "omega", "axis", "start", "stop"):
                raise _err(f"{where}.{k}", raw[k], "allowed: center, omega, axis, start, stop")
        if "center" not in raw or "omega" not in raw:
            raise ConfigError(f"config error: {where} needs center and omega (rad/s)")
        r = cls(**cls.parse(raw, where, ctx))
        if ctx["dim"] == 3 and r.axis is None:
            r.axis = [0.0, 0.0, 1.0]
        if ctx["dim"] != 3:
            r.axis = None
        return r


@dataclass
class Motion(Model):
    """``motion:`` of a boundary body: translation and/or rotation (kinematic, physics.md §C)."""

    translate: Optional[Translate] = param(None, desc="translation {velocity, start, stop}")
    rotate: Optional[Rotate] = param(None, desc="rotation {center, omega, axis, start, stop}")

    @classmethod
    def build(cls, raw, where, ctx):
        if not isinstance(raw, dict) or not raw:
            raise _err(where, raw, "expected {translate: {...}} and/or {rotate: {...}}")
        for k in raw:
            if k not in ("translate", "rotate"):
                raise _err(f"{where}.{k}", raw[k], "allowed: translate, rotate")
        return cls(**cls.parse(raw, where, ctx))


#: Keys per body shape (fluid bodies / boundary bodies), beyond the common ones.
_SHAPE_KEYS = {
    "box": ({"min", "max"}, {"min", "max", "open_top"}),
    "plate": (None, {"center", "size", "angle_deg", "axis"}),
    "sphere": ({"center", "radius"}, {"center", "radius", "solid"}),
    "polygon": ({"vertices"}, {"vertices"}),
    "text": ({"text", "origin", "height"}, {"text", "origin", "height"}),
    "emitter": (None, {"position", "direction", "width", "velocity", "start", "stop", "alpha", "footprint",
                       "nozzle_length"}),
}
SHAPES_FLUID = tuple(k for k, v in _SHAPE_KEYS.items() if v[0] is not None)
SHAPES_BOUNDARY = tuple(_SHAPE_KEYS)


@dataclass
class Body(Model):
    """A fluid or boundary body: its shape and the shape's geometry (unused keys stay None)."""

    shape: str = param(desc="body shape")
    name: str = param("", desc="label")
    min: Optional[list] = param(None, kind="vec", unit="m", desc="box: lower corner")
    max: Optional[list] = param(None, kind="vec", unit="m", desc="box: upper corner")
    center: Optional[list] = param(None, kind="vec", unit="m", desc="plate/sphere: centre")
    radius: Optional[float] = param(None, lo=0.0, hi=1e4, lo_open=True, unit="m", desc="sphere: radius")
    size: Optional[list] = param(None, kind="vec", unit="m", desc="plate: size along its own axes")
    angle_deg: Optional[float] = param(None, lo=-360, hi=360, unit="deg", desc="plate: rotation angle")
    axis: Optional[list] = param(None, kind="vec3", desc="plate (3D): rotation axis")
    vertices: Optional[list] = param(None, desc="polygon: [[x, y], ...] (2D)")
    text: Optional[str] = param(None, desc="text: the glyphs (2D)")
    origin: Optional[list] = param(None, kind="vec2", unit="m", desc="text: lower-left corner")
    height: Optional[float] = param(None, lo=0.0, hi=1e4, lo_open=True, unit="m", desc="text: glyph height")

    FLUID = False

    @classmethod
    def build(cls, raw, where, ctx):
        if not isinstance(raw, dict):
            raise _err(where, raw, "expected a mapping with a 'shape' key")
        shapes = SHAPES_FLUID if cls.FLUID else SHAPES_BOUNDARY
        shape = raw.get("shape")
        if shape not in shapes:
            raise _err(f"{where}.shape", shape, f"allowed: {', '.join(shapes)}")
        if shape in ("polygon", "text") and ctx["dim"] != 2:
            raise _err(f"{where}.shape", shape, f"{shape} is 2D only")
        allowed = cls._allowed(shape)
        for k in raw:
            if k not in allowed:
                raise _err(f"{where}.{k}", raw[k], f"unknown key for shape '{shape}'; allowed: "
                           f"{', '.join(sorted(allowed))}")
        required = {"box": ("min", "max"), "plate": ("center", "size"), "sphere": ("center", "radius"),
                    "polygon": ("vertices",), "text": ("text", "origin", "height"),
                    "emitter": ("position", "direction", "width", "velocity")}[shape]
        for k in required:
            if k not in raw:
                raise ConfigError(f"config error: {where}.{k} is required for shape '{shape}'")
        vals = cls.parse({k: v for k, v in raw.items() if k != "vertices"}, where, ctx)
        if shape == "polygon":
            verts = raw["vertices"]
            if not isinstance(verts, list) or len(verts) < 3:
                raise _err(f"{where}.vertices", verts, "expected a list of at least 3 [x, y] points")
            vals["vertices"] = [_check_vec(f"{where}.vertices[{n}]", p, 2) for n, p in enumerate(verts)]
        if shape == "text" and not vals["text"].strip():
            raise _err(f"{where}.text", vals["text"], "expected a non-empty string")
        b = cls(**vals)
        b._check_geometry(where, ctx)
        return b

    @classmethod
    def _common(cls) -> set:
        return {"shape", "name"}

    @classmethod
    def _allowed(cls, shape: str) -> set:
        """The keys a body of ``shape`` may have: the common ones and the shape's own."""
        return cls._common() | _SHAPE_KEYS[shape][0 if cls.FLUID else 1]

    def _check_geometry(self, where, ctx):
        if self.shape == "box":
            for a in range(ctx["dim"]):
                if self.max[a] <= self.min[a]:
                    raise _err(f"{where}.max[{a}]", self.max[a], f"must exceed {where}.min[{a}] = {self.min[a]}")
        if self.shape == "plate":
            for a, s in enumerate(self.size):
                if s <= 0:
                    raise _err(f"{where}.size[{a}]", s, "must be > 0")
            if self.angle_deg is None:
                self.angle_deg = 0.0
            if ctx["dim"] == 3 and self.axis is None:
                self.axis = [0.0, 0.0, 1.0]


@dataclass
class FluidBody(Body):
    """One entry of ``fluids:``: a shape filled with fluid of mixture ``alpha``, moving with ``velocity``."""

    alpha: Optional[list] = param(None, kind="alpha", desc="initial volume fractions (K values summing to 1)")
    velocity: Optional[list] = param(None, kind="vec", unit="m/s", desc="initial velocity")

    FLUID = True

    @classmethod
    def _common(cls) -> set:
        return {"shape", "name", "alpha", "velocity"}

    def _check_geometry(self, where, ctx):
        super()._check_geometry(where, ctx)
        if self.alpha is None:
            self.alpha = [1.0] + [0.0] * (ctx["K"] - 1)
        if self.velocity is None:
            self.velocity = [0.0] * ctx["dim"]


@dataclass
class BoundaryBody(Body):
    """One entry of ``boundaries:``: wall particles of a shape, static or moving (``motion``)."""

    open_top: Optional[bool] = param(None, desc="box: no lid")
    solid: Optional[bool] = param(None, desc="sphere: filled (true) or a shell")
    layers: int = param(2, lo=1, hi=10, desc="wall particle layers")
    volume: Literal["auto", "lattice", "akinci"] = param(
        "auto", desc="boundary volumes: V0 (lattice walls), Akinci ψ, or auto by shape (physics.md §C)")
    motion: Optional[Motion] = param(None, desc="kinematic motion")
    until: Optional[Literal["settle"]] = param(None, desc="'settle': the body exists only while settling (a gate)")
    # shape: emitter — an inflow (torchsph.emitter): lattice layers of fluid placed on a segment (2D), disk or
    # square (3D) through ``position`` normal to ``direction``, moving at ``velocity`` along it
    position: Optional[list] = param(None, kind="vec", unit="m", desc="emitter: centre of the emitting segment/disk/square")
    direction: Optional[list] = param(None, kind="vec", desc="emitter: emission direction (normalised when read)")
    width: Optional[float] = param(None, lo=0.0, hi=1e4, lo_open=True, unit="m",
                                   desc="emitter: length of the segment (2D), diameter of the disk or side of the square (3D)")
    velocity: Optional[float] = param(None, lo=0.0, hi=1e3, lo_open=True, unit="m/s",
                                      desc="emitter: speed of the emitted fluid along direction")
    start: Optional[float] = param(None, lo=0.0, hi=1e9, unit="s", desc="emitter: first layer at this time (default 0)")
    stop: Optional[float] = param(None, lo=0.0, hi=1e9, unit="s",
                                  desc="emitter: no layer after this time (default: the run's t_end)")
    alpha: Optional[list] = param(None, kind="alpha", desc="emitter: volume fractions of the emitted fluid (K values)")
    footprint: Optional[Literal["disk", "square"]] = param(None, desc="emitter (3D): disk (default) or square")
    nozzle_length: Optional[float] = param(None, lo=0.0, hi=1e4, unit="m",
                                           desc="emitter: the fluid up to this far ahead of the plane, within the "
                                                "width, moves at the emitter's velocity while it emits (its pipe; "
                                                "default 1.5 support radii, 0: none)")

    @classmethod
    def _common(cls) -> set:
        return {"shape", "name", "motion", "layers", "volume", "until"}

    @classmethod
    def _allowed(cls, shape: str) -> set:
        if shape == "emitter":  # no wall particles: no layers, volumes, motion or gate
            return {"shape", "name"} | _SHAPE_KEYS[shape][1]
        return super()._allowed(shape)

    def _check_geometry(self, where, ctx):
        super()._check_geometry(where, ctx)
        if self.shape == "emitter":
            self._check_emitter(where, ctx)
        if self.shape == "box" and self.open_top is None:
            self.open_top = False
        if self.shape == "sphere" and self.solid is None:
            self.solid = True

    def _check_emitter(self, where, ctx):
        """Defaults and checks of an emitter: unit direction, start ≤ stop, α, the 3D footprint."""
        n = math.sqrt(sum(d * d for d in self.direction))
        if n < 1e-12:
            raise _err(f"{where}.direction", self.direction, "must not be the zero vector")
        self.direction = [d / n for d in self.direction]
        if self.start is None:
            self.start = 0.0
        if self.stop is not None and self.stop < self.start:
            raise _err(f"{where}.stop", self.stop, f"must not be before start = {self.start}")
        if self.alpha is None:
            self.alpha = [1.0] + [0.0] * (ctx["K"] - 1)
        if ctx["dim"] == 2 and self.footprint is not None:
            raise _err(f"{where}.footprint", self.footprint, "3D only (a 2D emitter is a segment)")
        if ctx["dim"] == 3 and self.footprint is None:
            self.footprint = "disk"
        self.layers = self.volume = None  # not a wall


@dataclass
class Settle(Model):
    """``settle:`` — a damped settling under gravity before t = 0 that brings lattice-sampled fluid to rest.

    Runs ``steps`` steps of size ``dt`` with every phase velocity multiplied by ``damping`` after each
    step, without phase transport (α neither drifts nor moves between particles), stopping early once
    the fastest particle is slower than ``until_speed``. Then velocities are set to 0, C to I, the time
    to 0, the bodies marked ``until: settle`` are removed (a gate), and the frames start.
    """

    steps: int = _batch(400, lo=1, hi=10 ** 7, desc="settling steps (at most)")
    damping: float = _batch(0.98, lo=0.0, hi=1.0, desc="velocity factor after each settling step")
    dt: Optional[float] = _batch(None, lo=0.0, hi=1.0, lo_open=True, unit="s",
                                 desc="settling step (default: the run's fixed dt, or 1 ms with dt: cfl)")
    until_speed: float = _batch(0.0, lo=0.0, hi=1e3, unit="m/s",
                                desc="stop early when max |v| is below this (checked every 20 steps; 0: never)")

    @classmethod
    def build(cls, raw, where, ctx):
        return cls(**cls.parse(raw, where, ctx))


#: The solvers a scene may name (``method:``) and the phases each needs (None: any number, all moving
#: together). :mod:`torchsph.methods` registers one class under each name and reads its phase count from
#: here; registering a name missing here is an error, so the two cannot drift apart.
METHOD_PHASES: dict = {"dfsph_ev": None, "dfsph_iv": None, "imm": 2, "ours": 2}


def default_phases(method: str) -> list[dict]:
    """``phases:`` when a scene of ``method`` gives none: water, plus a polymer for the two-phase methods."""
    water = {"name": "water", "density": 1000.0, "viscosity": 0.01}
    if METHOD_PHASES[method] == 2:
        return [water, {"name": "polymer", "density": 1000.0, "viscosity": 1.0}]
    return [water]


def _check_phases(method: str, phases: list, where: str) -> None:
    need = METHOD_PHASES[method]
    if need is not None and len(phases) != need:
        names = [ph.name for ph in phases]
        raise ConfigError(f"config error: {where} = {names!r}: method {method} needs exactly "
                          f"{need} phases (water, polymer)")


@dataclass
class Scene(Model):
    """One scene (architecture.md §8). Numbers of ``scope="scene"`` fields may differ between the scenes of
    a batch; the rest must agree (:func:`resolve_batch`)."""

    dim: int = _batch(2, lo=2, hi=3, desc="spatial dimension")
    method: str = _batch("dfsph_ev", desc="solver: a key of METHOD_PHASES (registered in torchsph.methods.METHODS)")
    particle_radius: float = _batch(0.01, lo=0.0, hi=10.0, lo_open=True, unit="m",
                                    desc="r; spacing s = 2r; support h = 4r (torchsph.schema)")
    dt: Union[float, str] = _batch(0.001, lo=0.0, hi=1.0, lo_open=True, unit="s", desc="time step, s, or 'cfl'")
    cfl_factor: float = _batch(0.4, lo=0.0, hi=1.0, lo_open=True, desc="CFL number: dt ≤ cfl_factor·2r/v_max")
    dt_max: float = _batch(5e-3, lo=0.0, hi=1.0, lo_open=True, unit="s", desc="largest adaptive step, s")
    dt_min: float = _batch(1e-5, lo=0.0, hi=1.0, lo_open=True, unit="s", desc="smallest adaptive step, s")
    t_end: float = _batch(1.0, lo=0.0, hi=1.0e5, lo_open=True, unit="s", desc="simulated time, s")
    frame_dt: float = _batch(0.01, lo=0.0, hi=1.0e5, lo_open=True, unit="s", desc="output interval, s")
    gravity: Optional[list] = param(None, kind="vec", unit="m/s²",
                                    desc="gravity vector, m/s² (default (0, −9.81[, 0]))")
    seed: int = param(0, lo=0, hi=2 ** 31 - 1, desc="random seed")
    periodic: Optional[list] = _batch(None, kind="boolvec", desc="periodic axes")
    domain: Optional[Domain] = param(desc="{min, max}: particles leaving it are an error")
    solver: Solver = param(factory=Solver, scope="batch", desc="pressure solver and operators")
    phases: Optional[list] = param(None, desc="list of phases {name, density, viscosity}")
    material: Material = param(factory=Material, desc="the paper's material numbers and switches")
    viscosity: Viscosity = param(factory=Viscosity,
                                 desc="dfsph_ev/dfsph_iv viscosity: Pa s or a {model: cross, ...} block")
    boundaries: list = param(factory=list, desc="boundary bodies")
    fluids: list = param(desc="fluid bodies")
    neighbors: Neighbors = param(factory=Neighbors, scope="batch", desc="pair search")
    calibrate_V0: Optional[bool] = _batch(None, desc="2D: V0 := 1/Σ W on an interior lattice (default true in 2D)")
    name: str = param("", desc="scene label")
    jitter: float = param(0.0, lo=0.0, hi=0.5, desc="uniform random jitter of fluid particles, fraction of spacing")
    settle: Optional[Settle] = param(None, scope="batch", desc="damped settling before t = 0 (relaxed initial state)")

    # ------------------------------------------------------------- derived (torchsph.lattice)
    @property
    def spacing(self) -> float:
        return _spacing(self.particle_radius)

    @property
    def support_radius(self) -> float:
        return _support_radius(self.particle_radius)

    @property
    def num_phases(self) -> int:
        return len(self.phases)

    @classmethod
    def build(cls, raw, where="", ctx=None):
        if not isinstance(raw, dict):
            raise ConfigError(f"config error: {where or 'scene'} = {_fmt(raw)}: expected a mapping")
        p = where + "." if where else ""
        fields = {f.name for f in dataclasses.fields(cls)}
        for k in raw:
            if k not in fields:
                raise _err(f"{p}{k}", raw[k], "unknown key; allowed: " + ", ".join(sorted(fields)))
        dim = check_number(f"{p}dim", raw.get("dim", 2), spec_of(cls, "dim"), integer=True)
        method = _parse_value(f"{p}method", raw.get("method", "dfsph_ev"), str, Spec(), {})
        if method not in METHOD_PHASES:
            raise _err(f"{p}method", method, f"allowed: {', '.join(METHOD_PHASES)}")
        phases_raw = raw.get("phases")
        if phases_raw is None:
            phases_raw = default_phases(method)
        if not isinstance(phases_raw, list) or not phases_raw:
            raise _err(f"{p}phases", phases_raw, "expected a non-empty list of {name, density, viscosity}")
        ctx = {"dim": dim, "K": len(phases_raw)}
        simple = {k: raw[k] for k in raw if k not in ("dim", "method", "phases", "dt", "fluids", "boundaries",
                                                      "domain", "viscosity")}
        for k in ("solver", "material", "neighbors"):  # built (defaults derived) even when not given
            if simple.get(k) is None:
                simple[k] = {}
        vals = cls.parse(simple, where, ctx, skip=("dim", "method", "phases", "dt", "fluids", "boundaries",
                                                   "domain", "viscosity"))
        vals["dim"], vals["method"] = dim, method
        dt = raw.get("dt", 0.001)
        vals["dt"] = "cfl" if dt == "cfl" else check_number(
            f"{p}dt", dt, Spec(lo=0.0, hi=1.0, lo_open=True, desc="seconds or 'cfl'"))
        vals["domain"] = Domain.build(raw.get("domain"), f"{p}domain", ctx)
        vals["phases"] = [Phase.build(ph, f"{p}phases[{n}]", ctx) for n, ph in enumerate(phases_raw)]
        _check_phases(method, vals["phases"], f"{p}phases")
        vals["viscosity"] = Viscosity.build(raw.get("viscosity", 0.01), f"{p}viscosity", ctx)
        bnds = raw.get("boundaries", [])
        if not isinstance(bnds, list):
            raise _err(f"{p}boundaries", bnds, "expected a list of bodies")
        vals["boundaries"] = [BoundaryBody.build(b, f"{p}boundaries[{n}]", ctx) for n, b in enumerate(bnds)]
        fl = raw.get("fluids")
        if fl in (None, []) and any(b.shape == "emitter" for b in vals["boundaries"]):
            fl = []  # a scene fed by an emitter may start empty
        elif not isinstance(fl, list) or not fl:
            raise _err(f"{p}fluids", fl, "expected a non-empty list of fluid bodies (empty scene; a scene with an "
                                         "emitter may have none)")
        vals["fluids"] = [FluidBody.build(b, f"{p}fluids[{n}]", ctx) for n, b in enumerate(fl)]
        sc = cls(**vals)
        sc._finish(p)
        return sc

    def _finish(self, p: str) -> None:
        dim = self.dim
        if self.gravity is None:
            self.gravity = [0.0, -9.81] if dim == 2 else [0.0, -9.81, 0.0]
        if self.periodic is None:
            self.periodic = [False] * dim
        if self.calibrate_V0 is None:
            self.calibrate_V0 = dim == 2
        if self.frame_dt > self.t_end:
            raise _err(f"{p}frame_dt", self.frame_dt, f"must not exceed t_end = {self.t_end}")
        if self.dt != "cfl" and self.dt > self.frame_dt * (1 + 1e-9):
            raise _err(f"{p}dt", self.dt, f"must not exceed frame_dt = {self.frame_dt}")
        if self.dt != "cfl":
            _check_whole_steps(f"{p}frame_dt", self.frame_dt, self.dt)
        _warn_partial_frame(p, self.t_end, self.frame_dt)
        if self.name and ("/" in self.name or "\0" in self.name or self.name in (".", "..")):
            raise _err(f"{p}name", self.name, "must be a single HDF5 name (the scene's output group): "
                                              "no '/' or NUL, not '.' or '..'")
        for n, b in enumerate(self.boundaries):
            if b.shape == "emitter":
                _check_emitter_in_scene(f"{p}boundaries[{n}]", b, self)
        if self.settle is None and any(b.until == "settle" for b in self.boundaries):
            raise ConfigError(f"config error: {p}boundaries: a body with until: settle needs a settle block")
        h = self.support_radius
        for a in range(dim):
            if self.periodic[a] and self.domain.max[a] - self.domain.min[a] < 2 * h:
                raise _err(f"{p}domain", self.domain.to_dict(), f"periodic axis {a} must be at least 2h = {2 * h} long")
        for a in range(dim):
            if self.periodic[a]:
                for n, b in enumerate(self.boundaries):
                    _check_periodic_wall(f"{p}boundaries[{n}]", b, a, self.domain, self.spacing, dim)


def _check_emitter_in_scene(key: str, b: "BoundaryBody", sc: "Scene") -> None:
    """An emitter lies inside the domain, starts before t_end, is at least one spacing wide; a fixed dt that
    moves its fluid more than a spacing per step (fewer layers than its flux) is a warning."""
    s = sc.spacing
    for a in range(sc.dim):
        if not sc.domain.min[a] <= b.position[a] <= sc.domain.max[a]:
            raise _err(f"{key}.position", b.position, f"outside the domain [{sc.domain.min}, {sc.domain.max}]")
    if b.width < s * (1 - 1e-9):
        raise _err(f"{key}.width", b.width, f"must be at least one spacing 2r = {s:g} m")
    if b.start >= sc.t_end:
        raise _err(f"{key}.start", b.start, f"must be before t_end = {sc.t_end}")
    if sc.dt != "cfl" and b.velocity * sc.dt > s:
        warnings.warn(f"config: {key}: velocity x dt = {b.velocity * sc.dt:.3g} m exceeds the spacing {s:g} m: "
                      "at most one layer per step, so less fluid than velocity x width; use a smaller dt or dt: cfl",
                      stacklevel=3)


def _check_whole_steps(key: str, value: float, dt: float) -> None:
    """With a fixed ``dt``, ``frame_dt`` must be a whole number of steps.

    An error, not a rounding: the run loop would otherwise shorten steps to land on the frame times
    (a ``dt`` the user did not ask for, and no integer ``write_every`` for a dataset); whether dt or
    frame_dt should change is the user's choice, so the message names the nearest valid values.
    """
    q = value / dt
    k = round(q)
    if k >= 1 and abs(q - k) <= 1e-6 + 1e-12 * q:
        return
    lo, hi = max(math.floor(q), 1), math.floor(q) + 1
    raise _err(key, value, f"not a whole number of steps dt = {dt:g} ({q:.4g} steps); use e.g. "
                           f"{lo * dt:.6g} or {hi * dt:.6g}, or a dt that divides it")


def _warn_partial_frame(p: str, t_end: float, frame_dt: float) -> None:
    """``t_end`` that is not a whole number of frames is rounded down to the last frame, with a warning.

    A rounding, not an error: the run has always ended at the last whole frame (no step changes, and
    with ``frame_dt`` a whole number of steps that frame is a whole number of steps too), and many
    configs rely on it; the warning says where the run really ends.
    """
    q = t_end / frame_dt
    k = math.floor(q + 1e-9)
    if abs(q - round(q)) > 1e-6 + 1e-12 * q:
        warnings.warn(f"config: {p}t_end = {t_end:g} is not a whole number of frames (frame_dt = {frame_dt:g}): "
                      f"the run ends at the last frame, t = {k * frame_dt:.6g} ({k + 1} frames)", stacklevel=2)


def _wall_extent(b: "BoundaryBody", a: int, s: float, dim: int):
    """(lo, hi) that the cells of ``b``'s wall particles cover along axis ``a``, from the shape without
    sampling it (:mod:`torchsph.geometry`'s lattices); None for text."""
    L = b.layers
    if b.shape == "box":
        hi = b.max[a] if (b.open_top and a == 1) else b.max[a] + L * s
        return b.min[a] - L * s, hi
    if b.shape == "plate":
        from .geometry import rotation_matrix

        size = list(b.size)
        size[1] = max(size[1], L * s)
        half = [max(1, int(round(size[k] / s))) * s / 2 for k in range(dim)]
        R = rotation_matrix(math.radians(b.angle_deg or 0.0), dim, b.axis)
        ext = sum(abs(R[a][k]) * half[k] for k in range(dim))
        return b.center[a] - ext, b.center[a] + ext
    if b.shape == "sphere":
        return b.center[a] - b.radius - 0.5 * s, b.center[a] + b.radius + 0.5 * s
    if b.shape == "polygon":
        xs = [v[a] for v in b.vertices]
        return min(xs) - 0.5 * s, max(xs) + 0.5 * s
    return None


def _check_periodic_wall(key: str, b: "BoundaryBody", a: int, domain: "Domain", s: float, dim: int):
    """Walls that cross a periodic axis are refused: every wall cell must lie inside the periodic box.

    A wall that reaches beyond ``domain.min[a]`` or ``domain.max[a]`` lands, through the periodic images,
    on the walls and fluid at the other end (measured: the smoke tank, periodic in x with the domain
    cut to the tank or to its walls, puts wall particles on top of each other and goes unstable in its
    first step). Walls that end at the domain's ends are fine: a channel plate spanning exactly the
    period is continuous across the periodic boundary.
    """
    ext = _wall_extent(b, a, s, dim)
    if ext is None:
        return
    e0, e1 = ext
    lo, hi = domain.min[a], domain.max[a]
    tol = 1e-6 * s
    if e0 < lo - tol or e1 > hi + tol:
        raise _err(key, b.shape, f"its walls cover [{e0:.6g}, {e1:.6g}] on periodic axis {a}, beyond the domain "
                                 f"[{lo:g}, {hi:g}]: walls may not cross a periodic axis; keep them inside the "
                                 f"domain (a box adds {b.layers} layers of {s:g} outside its faces) or make axis {a} "
                                 f"non-periodic")


def scene_numbers(cls) -> list[str]:
    """Names of the numeric per-scene fields of a model (these become (S,) tensors in Params)."""
    hints = typing.get_type_hints(cls)
    return [f.name for f in dataclasses.fields(cls)
            if f.metadata.get("spec", Spec()).scope == "scene" and hints[f.name] in (float, int, Optional[float])]


# =============================================================================================
# Batches, overrides, YAML
# =============================================================================================

def resolve_scene(raw: dict, where: str = "") -> Scene:
    """Validate one scene mapping and return it with every default filled in."""
    return Scene.build(raw, where)


def _batch_fields(model) -> list[str]:
    return [f.name for f in dataclasses.fields(model) if f.metadata.get("spec", Spec()).scope == "batch"]


def resolve_batch(raw: dict) -> list[Scene]:
    """A file's top-level mapping → a list of resolved scenes (``scenes: [...]`` or one scene).

    Fields declared ``scope="batch"`` must agree between the scenes (the batch shares them).
    """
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
        for k in _batch_fields(Scene):
            if k in ("solver", "neighbors"):
                if getattr(s, k) != getattr(first, k):
                    raise _err(f"scenes[{n}].{k}", getattr(s, k).to_dict(), f"all scenes of a batch share the {k} block")
            elif getattr(s, k) != getattr(first, k):
                raise _err(f"scenes[{n}].{k}", getattr(s, k), f"all scenes of a batch share {k} "
                           f"(scenes[0] has {getattr(first, k)!r})")
        if len(s.phases) != len(first.phases):
            raise _err(f"scenes[{n}].phases", len(s.phases), "all scenes of a batch have the same number of phases")
        for k in _batch_fields(Material):
            if getattr(s.material, k) != getattr(first.material, k):
                raise _err(f"scenes[{n}].material.{k}", getattr(s.material, k), "switches are shared by a batch")
        if s.viscosity.model != first.viscosity.model:
            raise _err(f"scenes[{n}].viscosity.model", s.viscosity.model, "shared by a batch")
    for n, s in enumerate(out):
        if not s.name:
            s.name = f"{n:05d}"
    seen = {}
    for n, s in enumerate(out):
        if s.name in seen:
            raise _err(f"scenes[{n}].name", s.name, f"scenes[{seen[s.name]}] has this name too (one output group "
                                                    f"per scene: names must be unique)")
        seen[s.name] = n
    return out


def _parse_value_text(text: str):
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError:
        return text


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """Apply ``a.b=value`` overrides (value parsed as YAML; list indices as ``fluids.0.alpha``).

    With ``scenes: [...]`` an override without a ``scenes.N.`` prefix applies to every scene.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"config error: top level = {_fmt(raw)}: expected a mapping (cannot apply --set)")
    raw = copy.deepcopy(raw)
    for ov in overrides or []:
        if "=" not in ov:
            raise ConfigError(f"config error: --set {ov!r}: expected key=value")
        key, val = ov.split("=", 1)
        parts = [q for q in key.strip().split(".") if q]
        if not parts:
            raise ConfigError(f"config error: --set {ov!r}: empty key")
        value = _parse_value_text(val)
        targets = [raw]
        if "scenes" in raw and parts[0] != "scenes":
            targets = raw["scenes"] if isinstance(raw["scenes"], list) else []
        for t in targets:
            set_path(t, parts, value, lambda msg: ConfigError(f"config error: --set {key}: {msg}"), create=True)
    return raw


def set_path(d, parts, value, make_error, create: bool = False):
    """Set ``d[parts[0]][parts[1]]…= value`` (list indices as digits); ``make_error(msg)`` for a path
    that does not exist. ``create`` adds missing mappings on the way (``--set``); without it every
    step must exist (datagen's dotted sweep parameters)."""
    for q in parts[:-1]:
        if isinstance(d, list):
            if not q.lstrip("-").isdigit() or not -len(d) <= int(q) < len(d):
                raise make_error(f"no list element {q!r}")
            d = d[int(q)]
        elif isinstance(d, dict):
            if q not in d or d[q] is None:
                if not create:
                    raise make_error(f"no mapping or list {q!r}")
                d[q] = {}
            elif not isinstance(d[q], (dict, list)):
                raise make_error(f"{q!r} is {_fmt(d[q])}, not a mapping or list")
            d = d[q]
        else:
            raise make_error(f"{'.'.join(parts[:-1])} is not a mapping")
    last = parts[-1]
    if isinstance(d, list):
        if not last.isdigit() or int(last) >= len(d):
            raise make_error(f"no list element {last!r}")
        d[int(last)] = value
    elif isinstance(d, dict):
        if not create and last not in d:
            raise make_error(f"no key {last!r}")
        d[last] = value
    else:
        raise make_error(f"{'.'.join(parts[:-1])} is not a mapping")


class _StrictLoader(yaml.SafeLoader):
    """YAML with YAML 1.2 numbers and booleans, and no duplicate keys.

    * ``2e-3``, ``1e5``, ``.5`` are floats (YAML 1.1 reads ``2e-3`` as a string);
    * only ``true``/``false`` (any case) are booleans: ``yes``, ``no``, ``on``, ``off`` are strings,
      which the config then rejects where it expects a boolean;
    * a key given twice in one mapping is an error, not "the last one wins".
    """


_StrictLoader.yaml_implicit_resolvers = {k: [r for r in v if r[0] not in ("tag:yaml.org,2002:bool",
                                                                         "tag:yaml.org,2002:float")]
                                         for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                 |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                 |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                 |[-+]?\.(?:inf|Inf|INF)
                 |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def _no_duplicates(loader, node, deep=False):
    seen = {}
    for key_node, _ in node.value:  # the mapping's own keys (merged `<<: *anchor` keys may be overridden)
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (line {seen[key] + 1} and line {key_node.start_mark.line + 1})",
                key_node.start_mark)
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)


def read_yaml(path, make_error):
    """A YAML file's content, read strictly (:class:`_StrictLoader`); ``make_error(msg)`` builds the
    one-line error for a missing, invalid or empty file (shared by scene files and datagen's sweeps)."""
    path = Path(path)
    if not path.is_file():
        raise make_error(f"{path}: no such file")
    try:
        raw = yaml.load(path.read_text(), Loader=_StrictLoader)
    except yaml.YAMLError as e:
        raise make_error(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    if raw is None:
        raise make_error(f"{path}: empty file")
    return raw


def load_config(path_or_dict, overrides: list[str] | None = None) -> list[Scene]:
    """Read, override, fill defaults and validate; returns the list of resolved scenes."""
    if isinstance(path_or_dict, (str, Path)):
        raw = read_yaml(path_or_dict, lambda msg: ConfigError(f"config error: {msg}"))
    else:
        raw = path_or_dict
    raw = apply_overrides(raw, overrides or [])
    return resolve_batch(raw)


def to_yaml(scenes: list[Scene]) -> str:
    """The resolved configuration as YAML (stored in trajectory files)."""
    obj = scenes[0].to_dict() if len(scenes) == 1 else {"scenes": [s.to_dict() for s in scenes]}
    return yaml.safe_dump(obj, sort_keys=False)
