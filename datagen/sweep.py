"""Sweep configurations: a scene template plus the variables to sample (``configs/datagen/*.yaml``).

A sweep file names one or more *families* (a scene template and what to vary in it) and how
many trajectories each split gets. Every sampled scene is a pure function of
(sweep config, seed, split, sweep index, draw): nothing depends on which scenes ran before,
on the machine or on sharding, so a resumed or sharded run rebuilds exactly the same scenes.

Top-level keys::

    name: alpha_sweep_2d          # label
    seed: 0                       # master seed; per-split seeds are derived from it
    batch_size: 8                 # scenes per solver pass
    dtype: float32                # solver precision
    sampler: sobol                # sobol (scrambled, torch.quasirandom) | lhs | uniform
    splits: {train: 64, valid: 8, test: 8}
    unstable: {policy: redraw, max_redraws: 3, max_capped_steps: 0}
    connectivity_radius: 3.0      # metadata default_connectivity_radius, in particle radii (1.5 spacings;
                                  # refused within 1 % of a lattice distance: datagen.lagrangebench)
    families:                     # or the family keys below at top level (one family)
      - name: collapse
        scene: ../scenes/x.yaml   # path (relative to this file) or an inline scene mapping
        set: ["t_end=0.5"]        # torchsph --set style overrides of the template
        splits: {...}             # optional, else the top-level splits
        alpha:                    # initial mixture per fluid body
          - {body: 0, phase: 1, low: 0.0, high: 1.0}   # α_phase sampled; the rest goes to phase 0
          - {body: 1, values: [0.2, 0.8]}               # grid
          - {body: 2, mixture: [0.3, 0.7]}              # fixed full mixture
          - {body: 3, mixtures: [[1, 0], [0.5, 0.5]]}   # grid over full mixtures
          - {body: 4, same_as: 0}                       # the same mixture as body 0
        params:                   # material numbers, densities, or any dotted scene path
          C_d0: {low: 0.3, high: 0.9}
          eta0: {low: 1.0, high: 10.0, log: true}
          rho_1: {values: [1000.0, 1200.0]}
          boundaries.1.angle_deg: {low: -40, high: -20}
        geometry:                 # block sizes and positions
          - {body: 0, size: [{low: 0.2, high: 0.3}, 0.4], offset: [{low: 0, high: 0.1}, 0]}
        held_out:                 # test-only mixtures (attr held_out = 1)
          num_test: 2
          alpha: [{body: 0, low: 0.45, high: 0.55}]

A scalar specification is a number (fixed), ``{value: x}``, ``{values: [...]}`` (a grid: the
cartesian product of all ``values`` lists is cycled through in order) or ``{low, high[, log]}``
(a continuous dimension of the sampler). Held-out α ranges are cut out of the regular ranges,
so train and valid never see them.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Optional

import numpy as np

from torchsph.config import (ConfigError, Material, Model, Spec, apply_overrides, check_number, param, read_yaml,
                             resolve_batch, resolve_scene, scene_numbers, set_path, spec_of)

from .errors import DatagenError
from .lagrangebench import check_connectivity_factor

__all__ = ["Sweep", "load_sweep", "SPLITS", "FORMAT_VERSION", "sobol_points", "lhs_points"]

FORMAT_VERSION = 1
SPLITS = ("train", "valid", "test")
SPLIT_ID = {s: n for n, s in enumerate(SPLITS)}
FAMILY_KEYS = {"name", "scene", "set", "splits", "alpha", "params", "geometry", "held_out"}
MATERIAL_NUMBERS = scene_numbers(Material)


def _err(msg: str) -> DatagenError:
    return DatagenError(f"sweep error: {msg}")


def _sweep_error(key, value, allowed) -> DatagenError:
    return _err(f"{key} = {value!r}: {allowed}")


def _num(key: str, v, lo=None, hi=None, integer=False) -> float:
    """A finite number (or integer) within [lo, hi] (the number checks are torchsph.config's)."""
    v = check_number(key, v, Spec(), integer=integer, make_error=_sweep_error)
    if lo is not None and v < lo:
        raise _err(f"{key} = {v!r}: must be >= {lo}")
    if hi is not None and v > hi:
        raise _err(f"{key} = {v!r}: must be <= {hi}")
    return int(v) if integer else float(v)


# ----------------------------------------------------------------------------- the file's models
@dataclass
class Unstable(Model):
    """``unstable:`` — what to do with a trajectory whose run is not clean."""

    policy: Literal["redraw", "drop"] = param("redraw", desc="redraw the sweep point, or drop it")
    max_redraws: int = param(3, lo=0, hi=1000, desc="re-draws per sweep point before it is dropped")
    max_capped_steps: int = param(0, lo=0, hi=10 ** 9, desc="steps allowed to hit solver.max_iterations")


@dataclass
class Splits(Model):
    """``splits:`` — trajectories per split."""

    train: int = param(0, lo=0, hi=10 ** 7, desc="training trajectories")
    valid: int = param(0, lo=0, hi=10 ** 7, desc="validation trajectories")
    test: int = param(0, lo=0, hi=10 ** 7, desc="test trajectories")


@dataclass
class SweepFile(Model):
    """The top level of a sweep file (module docstring); family keys may sit here for one family."""

    name: Optional[str] = param(None, desc="label (default: the file name)")
    seed: int = param(0, lo=0, hi=2 ** 31 - 1, desc="master seed")
    batch_size: int = param(4, lo=1, hi=100000, desc="scenes per solver pass")
    dtype: Literal["float32", "float64"] = param("float32", desc="solver precision")
    sampler: Literal["sobol", "lhs", "uniform"] = param("sobol", desc="sampler of the continuous variables")
    splits: Optional[Splits] = param(None, desc="trajectories per split")
    unstable: Unstable = param(factory=Unstable, desc="unstable-trajectory policy")
    connectivity_radius: float = param(3.0, lo=0.0, hi=1e6, lo_open=True,
                                       desc="metadata default_connectivity_radius, in particle radii (1.5 spacings; "
                                            "refused within 1 % of a lattice distance: datagen.lagrangebench)")
    families: Optional[list] = param(None, kind="raw", desc="scene families")
    scene: Optional[Any] = param(None, kind="raw", desc="one family: the scene template")
    set: Optional[list] = param(None, kind="raw", desc="one family: --set overrides of the template")
    alpha: Optional[list] = param(None, kind="raw", desc="one family: initial mixtures")
    params: Optional[dict] = param(None, kind="raw", desc="one family: swept parameters")
    geometry: Optional[list] = param(None, kind="raw", desc="one family: body sizes and offsets")
    held_out: Optional[dict] = param(None, kind="raw", desc="one family: test-only mixtures")

    @classmethod
    def read(cls, raw: dict) -> "SweepFile":
        try:
            vals = cls.parse(raw, "", {}, skip=("splits", "unstable"))
            if raw.get("unstable") is not None:
                if not isinstance(raw["unstable"], dict):
                    raise ConfigError(f"config error: unstable = {raw['unstable']!r}: allowed keys: policy, "
                                      f"max_redraws, max_capped_steps")
                vals["unstable"] = Unstable(**Unstable.parse(raw["unstable"], "unstable", {}))
        except ConfigError as e:
            raise _err(str(e).removeprefix("config error: ")) from None
        return cls(**vals)


def _splits(key, s, default=None) -> dict:
    if s is None:
        if default is None:
            raise _err(f"{key}splits is required, e.g. {{train: 8, valid: 2, test: 2}}")
        return dict(default)
    if not isinstance(s, dict):
        raise _err(f"{key}splits = {s!r}: expected {{train: N, valid: N, test: N}}")
    extra = set(s) - set(SPLITS)
    if extra:
        raise _err(f"{key}splits.{sorted(extra)[0]}: unknown split; allowed: train, valid, test")
    try:
        out = Splits(**Splits.parse(s, f"{key}splits", {})).to_dict()
    except ConfigError as e:
        raise _err(str(e).removeprefix("config error: ")) from None
    if sum(out.values()) == 0:
        raise _err(f"{key}splits = {s!r}: zero trajectories (give train/valid/test counts > 0)")
    return out


# ----------------------------------------------------------------------------- scalar variables
@dataclass
class Region:
    """Where one variable's values come from: fixed, a list (grid) or intervals (continuous)."""

    kind: str  # fixed | values | range
    value: Any = None
    values: list = field(default_factory=list)
    intervals: list = field(default_factory=list)  # [(lo, hi)], disjoint, ascending
    log: bool = False

    def continuous(self) -> bool:
        return self.kind == "range"

    def at(self, u: float, grid_value=None):
        if self.kind == "fixed":
            return self.value
        if self.kind == "values":
            return grid_value
        f = (lambda x: math.log(x)) if self.log else (lambda x: x)
        finv = math.exp if self.log else (lambda x: x)
        lens = [f(b) - f(a) for a, b in self.intervals]
        total = sum(lens)
        if total <= 0:
            return self.intervals[0][0]
        t = min(max(u, 0.0), 1.0) * total
        for (a, b), ln in zip(self.intervals, lens):
            if t <= ln or (a, b) == self.intervals[-1]:
                return float(min(max(finv(f(a) + min(t, ln)), a), b))
            t -= ln
        raise AssertionError

    def extremes(self) -> list:
        if self.kind == "fixed":
            return [self.value]
        if self.kind == "values":
            return list(self.values)
        return [self.intervals[0][0], self.intervals[-1][1]]


def parse_region(key: str, spec, lo=None, hi=None) -> Region:
    """A scalar specification → Region (errors for inverted ranges and values outside [lo, hi])."""
    def chk(k, v):
        x = _num(k, v, lo, hi)
        return int(v) if isinstance(v, int) and not isinstance(v, bool) else x

    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return Region("fixed", value=chk(key, spec))
    if not isinstance(spec, dict):
        raise _err(f"{key} = {spec!r}: expected a number, {{value}}, {{values: [...]}} or {{low, high}}")
    extra = set(spec) - {"value", "values", "low", "high", "log"}
    if extra:
        k = sorted(extra)[0]
        raise _err(f"{key}.{k}: unknown key; allowed: value, values, low, high, log")
    if "value" in spec:
        return Region("fixed", value=chk(f"{key}.value", spec["value"]))
    if "values" in spec:
        vals = spec["values"]
        if not isinstance(vals, list) or not vals:
            raise _err(f"{key}.values = {vals!r}: expected a non-empty list")
        return Region("values", values=[chk(f"{key}.values[{n}]", v) for n, v in enumerate(vals)])
    if "low" in spec or "high" in spec:
        if "low" not in spec or "high" not in spec:
            raise _err(f"{key}: a range needs both low and high")
        a = _num(f"{key}.low", spec["low"], lo, hi)
        b = _num(f"{key}.high", spec["high"], lo, hi)
        if b < a:
            raise _err(f"{key}: range inverted (low {a} > high {b})")
        log = spec.get("log", False)
        if not isinstance(log, bool):
            raise _err(f"{key}.log = {log!r}: expected true or false")
        if log and a <= 0:
            raise _err(f"{key}: a log range needs low > 0 (got {a})")
        return Region("range", intervals=[(a, b)], log=log)
    raise _err(f"{key} = {spec!r}: expected value, values or low/high")


def _subtract(intervals, a, b):
    out = []
    for lo, hi in intervals:
        if b <= lo or a >= hi:
            out.append((lo, hi))
            continue
        if a > lo:
            out.append((lo, a))
        if b < hi:
            out.append((b, hi))
    return out


@dataclass
class Var:
    """One swept scalar: its name, regular and held-out regions, and how it edits the scene."""

    name: str
    region: Region
    apply: Callable  # (raw scene dict, value) -> None
    held: Region | None = None
    attr: str | None = None  # attribute name written to the trajectory group (None: none)

    def region_for(self, held_out: bool) -> Region:
        return self.held if (held_out and self.held is not None) else self.region


# ----------------------------------------------------------------------------- samplers
def _seed(*parts) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def sobol_points(d: int, seed: int, start: int, n: int) -> np.ndarray:
    """Points start … start+n−1 of a scrambled Sobol sequence in [0, 1)^d (torch.quasirandom)."""
    import torch

    eng = torch.quasirandom.SobolEngine(d, scramble=True, seed=seed)
    if start:
        eng.fast_forward(start)
    return eng.draw(n, dtype=torch.float64).numpy()


def lhs_points(d: int, seed: int, n: int) -> np.ndarray:
    """A Latin-hypercube design of n points in [0, 1)^d: one point per stratum on every axis."""
    rng = np.random.default_rng(seed)
    pts = np.empty((n, d))
    for k in range(d):
        pts[:, k] = (rng.permutation(n) + rng.random(n)) / n
    return pts


# ----------------------------------------------------------------------------- families
def _path_setter(parts):
    def apply(raw, value):
        set_path(raw, parts, value, _err)
    return apply


@dataclass
class Family:
    index: int
    name: str
    template: dict  # resolved scene (fully explicit)
    splits: dict
    vars: list
    num_held_out: int
    num_phases: int


def _mixture(a: float, phase: int, rest: list[float], K: int) -> list[float]:
    others = [k for k in range(K) if k != phase]
    w = [rest[k] for k in others]
    tot = sum(w)
    mix = [0.0] * K
    mix[phase] = float(a)
    for k, wk in zip(others, w):
        mix[k] = (1.0 - a) * wk / tot
    return mix


def _check_mixture(key, m, K):
    if not isinstance(m, list) or len(m) != K:
        raise _err(f"{key} = {m!r}: expected a list of {K} volume fractions")
    for k, v in enumerate(m):
        _num(f"{key}[{k}]", v, 0.0, 1.0)
    if abs(sum(m) - 1.0) > 1e-6:
        raise _err(f"{key} = {m!r}: volume fractions must sum to 1 (sum {sum(m):.6g})")
    return [float(v) for v in m]


def _alpha_vars(fam_key, specs, held_specs, template) -> list[Var]:
    K = len(template["phases"])
    nb = len(template["fluids"])
    if specs is None:
        specs = []
    if not isinstance(specs, list):
        raise _err(f"{fam_key}alpha = {specs!r}: expected a list of per-body specifications")
    held_by_body = {}
    for n, h in enumerate(held_specs or []):
        if not isinstance(h, dict) or "body" not in h:
            raise _err(f"{fam_key}held_out.alpha[{n}]: expected a mapping with 'body'")
        held_by_body[h["body"]] = (n, h)
    out, links = [], []
    seen = set()
    for n, s in enumerate(specs):
        key = f"{fam_key}alpha[{n}]"
        if not isinstance(s, dict) or "body" not in s:
            raise _err(f"{key}: expected a mapping with 'body' (index into the template's fluids)")
        body = _num(f"{key}.body", s["body"], 0, nb - 1, integer=True)
        if body in seen:
            raise _err(f"{key}.body = {body}: body given twice")
        seen.add(body)
        if "same_as" in s:
            if set(s) - {"body", "same_as"}:
                raise _err(f"{key}: same_as takes no other keys")
            src = _num(f"{key}.same_as", s["same_as"], 0, nb - 1, integer=True)
            if src == body:
                raise _err(f"{key}.same_as = {src}: a body cannot copy itself")

            def link(raw, v, body=body, src=src):
                raw["fluids"][body]["alpha"] = list(raw["fluids"][src]["alpha"])
            links.append(Var(f"alpha[{body}]", Region("fixed", value=0.0), link, None, None))
            continue
        if K < 2:
            raise _err(f"{key}: a single-phase template has no mixture to sweep")
        extra = set(s) - {"body", "phase", "rest", "value", "values", "low", "high", "mixture", "mixtures"}
        if extra:
            raise _err(f"{key}.{sorted(extra)[0]}: unknown key; allowed: body, phase, rest, value, values, low, "
                       f"high, mixture, mixtures")
        phase = _num(f"{key}.phase", s.get("phase", K - 1), 0, K - 1, integer=True)
        rest = s.get("rest")
        if rest is None:
            rest = [0.0] * K
            rest[0 if phase != 0 else 1] = 1.0
        if not isinstance(rest, list) or len(rest) != K:
            raise _err(f"{key}.rest = {rest!r}: expected a list of {K} non-negative weights")
        rest = [_num(f"{key}.rest[{k}]", v, 0.0) for k, v in enumerate(rest)]
        if sum(rest[k] for k in range(K) if k != phase) <= 0:
            raise _err(f"{key}.rest = {rest!r}: the phases other than {phase} need a positive weight")
        attr = f"alpha_init_{body}"
        if "mixture" in s or "mixtures" in s:
            if "mixture" in s:
                reg = Region("fixed", value=_check_mixture(f"{key}.mixture", s["mixture"], K))
            else:
                ms = s["mixtures"]
                if not isinstance(ms, list) or not ms:
                    raise _err(f"{key}.mixtures = {ms!r}: expected a non-empty list of mixtures")
                reg = Region("values", values=[_check_mixture(f"{key}.mixtures[{m}]", v, K) for m, v in enumerate(ms)])
            full = True
        else:
            reg = parse_region(key, {k: v for k, v in s.items() if k in ("value", "values", "low", "high")},
                               0.0, 1.0)
            full = False
        held = None
        if body in held_by_body:
            hn, h = held_by_body.pop(body)
            hkey = f"{fam_key}held_out.alpha[{hn}]"
            hx = set(h) - {"body", "value", "values", "low", "high", "mixture", "mixtures"}
            if hx:
                raise _err(f"{hkey}.{sorted(hx)[0]}: unknown key")
            if "mixture" in h or "mixtures" in h:
                if not full:
                    raise _err(f"{hkey}: give held-out mixtures in the same form as {key} (fraction of phase {phase})")
                ms = [h["mixture"]] if "mixture" in h else h["mixtures"]
                held = Region("values", values=[_check_mixture(f"{hkey}.mixtures[{m}]", v, K) for m, v in enumerate(ms)])
                reg = Region("values", values=[v for v in reg.values if v not in held.values]) \
                    if reg.kind == "values" else reg
            else:
                if full:
                    raise _err(f"{hkey}: give held-out mixtures in the same form as {key} (mixture/mixtures)")
                held = parse_region(hkey, {k: v for k, v in h.items() if k in ("value", "values", "low", "high")},
                                    0.0, 1.0)
                if held.kind == "range" and reg.kind == "range":
                    a, b = held.intervals[0]
                    cut = _subtract(reg.intervals, a, b)
                    if not cut:
                        raise _err(f"{hkey}: the held-out range [{a}, {b}] covers the whole sweep range of {key}")
                    reg = Region("range", intervals=cut)
                elif reg.kind == "values":
                    hv = held.extremes() if held.kind != "range" else []
                    keep = [v for v in reg.values if not any(abs(v - x) < 1e-12 for x in hv)
                            and not (held.kind == "range" and held.intervals[0][0] <= v <= held.intervals[0][1])]
                    if not keep:
                        raise _err(f"{hkey}: every value of {key} is held out")
                    reg = Region("values", values=keep)
            if reg.kind == "values" and not reg.values:
                raise _err(f"{hkey}: every mixture of {key} is held out")

        def apply(raw, v, body=body, phase=phase, rest=rest, K=K, full=full):
            raw["fluids"][body]["alpha"] = list(v) if full else _mixture(v, phase, rest, K)
        out.append(Var(f"alpha[{body}]", reg, apply, held, attr))
    if held_by_body:
        b = sorted(held_by_body)[0]
        raise _err(f"{fam_key}held_out.alpha: body {b} has no entry in {fam_key}alpha to hold out from")
    return out + links  # copies run after every sampled mixture is set


def _param_vars(fam_key, params, template) -> list[Var]:
    if params is None:
        return []
    if not isinstance(params, dict):
        raise _err(f"{fam_key}params = {params!r}: expected a mapping name -> specification")
    K = len(template["phases"])
    out = []
    for name, spec in params.items():
        key = f"{fam_key}params.{name}"
        if not isinstance(name, str):
            raise _err(f"{key}: parameter names are strings")
        if name in MATERIAL_NUMBERS:
            f = spec_of(Material, name)
            reg = parse_region(key, spec, f.lo, f.hi)
            out.append(Var(name, reg, lambda raw, v, n=name: raw["material"].__setitem__(n, v), None, name))
            continue
        pre, _, idx = name.rpartition("_")
        if pre in ("rho", "density", "viscosity") and idx.isdigit():
            k = int(idx)
            if k >= K:
                raise _err(f"{key}: the template has {K} phases")
            fld = "viscosity" if pre == "viscosity" else "density"
            reg = parse_region(key, spec, 0.0 if fld == "viscosity" else 1.0)
            out.append(Var(name, reg, lambda raw, v, k=k, fld=fld: raw["phases"][k].__setitem__(fld, v), None,
                           f"rho_{k}" if fld == "density" else f"viscosity_{k}"))
            continue
        if "." in name:
            parts = [p for p in name.split(".") if p]
            set_path(copy.deepcopy(template), parts, None, lambda msg: _err(f"params.{name}: the template has {msg}"))
            reg = parse_region(key, spec)
            out.append(Var(name, reg, _path_setter(parts), None, f"sweep:{name}"))
            continue
        raise _err(f"{key}: unknown parameter; allowed: {', '.join(MATERIAL_NUMBERS)}, rho_K, viscosity_K, "
                   f"or a dotted scene path such as boundaries.1.angle_deg")
    return out


def _geometry_vars(fam_key, geo, template) -> list[Var]:
    if geo is None:
        return []
    if not isinstance(geo, list):
        raise _err(f"{fam_key}geometry = {geo!r}: expected a list of per-body jitters")
    dim = template["dim"]
    out = []
    for n, g in enumerate(geo):
        key = f"{fam_key}geometry[{n}]"
        if not isinstance(g, dict) or "body" not in g:
            raise _err(f"{key}: expected a mapping with 'body'")
        body = _num(f"{key}.body", g["body"], 0, len(template["fluids"]) - 1, integer=True)
        shape = template["fluids"][body]["shape"]
        extra = set(g) - {"body", "size", "offset", "radius"}
        if extra:
            raise _err(f"{key}.{sorted(extra)[0]}: unknown key; allowed: body, size, offset, radius")
        if "size" in g:
            if shape != "box":
                raise _err(f"{key}.size: only box bodies have a size (body {body} is a {shape})")
            sz = g["size"]
            if not isinstance(sz, list) or len(sz) != dim:
                raise _err(f"{key}.size = {sz!r}: expected {dim} per-axis specifications")
            for a, s in enumerate(sz):
                reg = parse_region(f"{key}.size[{a}]", s, 0.0)
                if min(reg.extremes()) <= 0:
                    raise _err(f"{key}.size[{a}]: sizes must be > 0")

                def apply(raw, v, body=body, a=a):
                    f = raw["fluids"][body]
                    f["max"][a] = f["min"][a] + v
                out.append(Var(f"fluids.{body}.size.{a}", reg, apply, None, f"size_{body}_{a}"))
        if "radius" in g:
            if shape != "sphere":
                raise _err(f"{key}.radius: only sphere bodies have a radius (body {body} is a {shape})")
            reg = parse_region(f"{key}.radius", g["radius"], 0.0)
            if min(reg.extremes()) <= 0:
                raise _err(f"{key}.radius: radii must be > 0")
            out.append(Var(f"fluids.{body}.radius", reg,
                           lambda raw, v, body=body: raw["fluids"][body].__setitem__("radius", v), None,
                           f"radius_{body}"))
        if "offset" in g:
            off = g["offset"]
            if not isinstance(off, list) or len(off) != dim:
                raise _err(f"{key}.offset = {off!r}: expected {dim} per-axis specifications")
            for a, s in enumerate(off):
                reg = parse_region(f"{key}.offset[{a}]", s)

                def apply(raw, v, body=body, a=a):
                    f = raw["fluids"][body]
                    if f["shape"] == "box":
                        f["min"][a] += v
                        f["max"][a] += v
                    elif f["shape"] == "sphere":
                        f["center"][a] += v
                    elif f["shape"] == "polygon":
                        for p in f["vertices"]:
                            p[a] += v
                    elif f["shape"] == "text":
                        f["origin"][a] += v
                out.append(Var(f"fluids.{body}.offset.{a}", reg, apply, None, f"offset_{body}_{a}"))
    return out


def _check_inside(scene, where: str):
    lo, hi = scene.domain.min, scene.domain.max
    for n, f in enumerate(scene.fluids):
        if f.shape == "box":
            a, b = f.min, f.max
        elif f.shape == "sphere":
            a = [c - f.radius for c in f.center]
            b = [c + f.radius for c in f.center]
        else:
            continue
        for ax in range(len(lo)):
            if a[ax] < lo[ax] - 1e-9 or b[ax] > hi[ax] + 1e-9:
                raise _err(f"{where}: fluids[{n}] reaches [{a[ax]:.6g}, {b[ax]:.6g}] on axis {ax}, outside the "
                           f"domain [{lo[ax]}, {hi[ax]}]")


def _load_template(key: str, scene, base_dir: Path, overrides) -> dict:
    if isinstance(scene, str):
        p = Path(scene)
        cands = [p] if p.is_absolute() else [base_dir / p, Path.cwd() / p]
        path = next((c for c in cands if c.is_file()), None)
        if path is None:
            raise _err(f"{key}scene = {scene!r}: no such file (looked in {base_dir} and the current directory)")
        raw = read_yaml(path, lambda msg: _err(f"{key}scene: {msg}"))
    elif isinstance(scene, dict):
        raw = copy.deepcopy(scene)
    else:
        raise _err(f"{key}scene = {scene!r}: expected a path or a scene mapping")
    if not isinstance(raw, dict) or "scenes" in raw:
        raise _err(f"{key}scene: a template is one scene mapping (not a 'scenes:' list)")
    if overrides is not None and (not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides)):
        raise _err(f"{key}set = {overrides!r}: expected a list of 'key=value' strings")
    try:
        raw = apply_overrides(raw, overrides or [])
        t = resolve_scene(raw)
    except ConfigError as e:
        raise _err(f"{key}scene: {e}") from None
    if t.dt == "cfl":
        raise _err(f"{key}scene: dt = 'cfl': datasets need a fixed dt (write_every steps per stored frame)")
    we = t.frame_dt / t.dt
    if abs(we - round(we)) > 1e-6 * max(we, 1.0):
        raise _err(f"{key}scene: frame_dt {t.frame_dt} is not a whole number of steps dt = {t.dt}")
    return t.to_dict()


class Sweep:
    """A validated sweep; :meth:`scene` builds the scene of any (split, sweep index, draw)."""

    def __init__(self, raw: dict, base_dir: Path | None = None, source: str = "<dict>"):
        if not isinstance(raw, dict):
            raise _err(f"{source}: expected a mapping at top level")
        base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
        top = SweepFile.read(raw)
        self.name = str(top.name if top.name is not None else Path(source).stem)
        self.seed, self.batch_size, self.dtype, self.sampler = top.seed, top.batch_size, top.dtype, top.sampler
        self.policy = top.unstable.policy
        self.max_redraws = top.unstable.max_redraws
        self.max_capped_steps = top.unstable.max_capped_steps
        self.connectivity_factor = top.connectivity_radius
        top_splits = _splits("", raw["splits"]) if raw.get("splits") is not None else None
        fams = raw.get("families")
        if fams is None:
            fams = [{k: raw[k] for k in FAMILY_KEYS if k in raw}]
            if "scene" not in fams[0]:
                raise _err("give a 'scene' template (or a 'families' list)")
        else:
            stray = sorted(set(raw) & FAMILY_KEYS - {"name", "splits"})
            if stray:
                raise _err(f"{stray[0]}: with 'families', family keys go inside each family")
            if not isinstance(fams, list) or not fams:
                raise _err("families: expected a non-empty list")
        self.families: list[Family] = []
        for fi, fr in enumerate(fams):
            fk = f"families[{fi}]." if raw.get("families") is not None else ""
            if not isinstance(fr, dict):
                raise _err(f"{fk or 'family'}: expected a mapping")
            ex = set(fr) - FAMILY_KEYS
            if ex:
                raise _err(f"{fk}{sorted(ex)[0]}: unknown key; allowed: {', '.join(sorted(FAMILY_KEYS))}")
            if "scene" not in fr:
                raise _err(f"{fk}scene is required (a path or an inline scene)")
            tpl = _load_template(fk, fr["scene"], base_dir, fr.get("set"))
            sp = _splits(fk, fr.get("splits"), top_splits)
            ho = fr.get("held_out") or {}
            if not isinstance(ho, dict) or set(ho) - {"num_test", "alpha"}:
                raise _err(f"{fk}held_out = {ho!r}: allowed keys: num_test, alpha")
            nh = _num(f"{fk}held_out.num_test", ho.get("num_test", 0), 0, integer=True)
            if nh > sp["test"]:
                raise _err(f"{fk}held_out.num_test = {nh}: more than the {sp['test']} test trajectories")
            if nh and not ho.get("alpha"):
                raise _err(f"{fk}held_out: num_test > 0 needs held_out.alpha (the held-out mixtures)")
            if ho.get("alpha") and not nh:
                raise _err(f"{fk}held_out.alpha given but held_out.num_test is 0")
            vars_ = _alpha_vars(fk, fr.get("alpha"), ho.get("alpha"), tpl) + _param_vars(fk, fr.get("params"), tpl) \
                + _geometry_vars(fk, fr.get("geometry"), tpl)
            names = [v.name for v in vars_]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise _err(f"{fk}: {dup[0]} is swept twice")
            name = str(fr.get("name", f"family{fi}"))
            self.families.append(Family(fi, name, tpl, sp, vars_, nh, len(tpl["phases"])))
        tot = {s: sum(f.splits[s] for f in self.families) for s in SPLITS}
        if sum(tot.values()) == 0:
            raise _err("zero trajectories: give splits with train/valid/test counts > 0")
        if tot["train"] == 0:
            raise _err("splits.train = 0: the training split is needed (normalisation statistics come from it)")
        self.totals = tot
        self._slots = {s: [(f.index, j) for f in self.families for j in range(f.splits[s])] for s in SPLITS}
        self._cache: dict = {}
        # every family must be batchable with every other, and every extreme value must be valid
        try:
            resolve_batch({"scenes": [self._build(f, self._extreme(f, None)) for f in self.families]})
        except ConfigError as e:
            raise _err(f"families cannot share a solver batch: {e}") from None
        for f in self.families:
            self._precheck(f)
        self.canonical = self._canonical(raw)
        self.hash = hashlib.sha256(json.dumps(self.canonical, sort_keys=True).encode()).hexdigest()[:16]
        t0 = self.families[0].template
        self.dim = t0["dim"]
        self.dt = float(t0["dt"])
        self.frame_dt = float(t0["frame_dt"])
        self.write_every = int(round(self.frame_dt / self.dt))
        self.particle_radius = float(t0["particle_radius"])
        check_connectivity_factor(self.connectivity_factor, self.dim)
        self.num_phases = len(t0["phases"])
        self.phase_names = [p["name"] for p in t0["phases"]]

    # ------------------------------------------------------------------ building scenes
    def _extreme(self, fam: Family, pick) -> dict:
        """Values with every variable at its first extreme, or overridden by pick {var index: value}."""
        vals = {}
        for n, v in enumerate(fam.vars):
            vals[n] = v.region.extremes()[0]
        vals.update(pick or {})
        return vals

    def _build(self, fam: Family, values: dict, seed: int | None = None, name: str = "") -> dict:
        raw = copy.deepcopy(fam.template)
        for n, v in enumerate(fam.vars):
            v.apply(raw, values[n])
        if seed is not None:
            raw["seed"] = seed
        raw["name"] = name
        return raw

    def _precheck(self, fam: Family):
        picks = []
        for held in (False, True):
            regs = [v.region_for(held) for v in fam.vars]
            picks.append({n: r.extremes()[0] for n, r in enumerate(regs)})
            picks.append({n: r.extremes()[-1] for n, r in enumerate(regs)})
            for n, r in enumerate(regs):
                for x in r.extremes():
                    picks.append({n: x})
        for p in picks:
            vals = self._extreme(fam, p)
            raw = self._build(fam, vals)
            where = f"family {fam.name!r}"
            if len(p) == 1:
                n, x = next(iter(p.items()))
                where += f" at {fam.vars[n].name} = {x!r}"
            try:
                sc = resolve_scene(raw)
            except ConfigError as e:
                raise _err(f"{where}: {e}") from None
            _check_inside(sc, where)

    def _canonical(self, raw: dict) -> dict:
        out = {k: raw[k] for k in sorted(raw) if k not in ("families", "scene", "set")}
        out["format_version"] = FORMAT_VERSION
        out["families"] = []
        for fi, f in enumerate(self.families):
            fr = raw["families"][fi] if raw.get("families") is not None else raw
            d = {k: fr[k] for k in sorted(fr) if k not in ("scene", "set")}
            d["template"] = f.template
            out["families"].append(d)
        return json.loads(json.dumps(out, default=str))

    def config_hash(self, build: dict) -> str:
        """The dataset's config hash: the sweep (:attr:`hash`) and the build that changes its bits
        (:func:`datagen.generate.build_info`: dtype, device type, threads on CPU, versions), so a resume
        or a merge cannot mix trajectories computed differently."""
        blob = json.dumps({"sweep": self.canonical, "build": build}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def slots(self, split: str) -> list:
        """Sweep index → (family index, index within the family) for one split."""
        return self._slots[split]

    def _unit(self, fam: Family, split: str, j: int, draw: int, d: int) -> np.ndarray:
        if d == 0:
            return np.zeros(0)
        n = fam.splits[split]
        sid = SPLIT_ID[split]
        if self.sampler == "uniform":
            return np.random.default_rng(_seed(self.seed, fam.index, sid, j, draw, 1)).random(d)
        if self.sampler == "sobol":
            key = ("sobol", fam.index, split, draw)
            if key not in self._cache:
                self._cache[key] = sobol_points(d, _seed(self.seed, fam.index, sid, 2), draw * n, n)
            return self._cache[key][j]
        key = ("lhs", fam.index, split, draw)
        if key not in self._cache:
            self._cache[key] = lhs_points(d, _seed(self.seed, fam.index, sid, draw, 3), n)
        return self._cache[key][j]

    def scene(self, split: str, index: int, draw: int = 0) -> tuple[dict, dict]:
        """The resolved scene of sweep point (split, index) at re-draw ``draw``, and its labels.

        Returns (scene, info) with info = {family, family_index, held_out, draw, values: {attr: value}}.
        """
        fi, j = self._slots[split][index]
        fam = self.families[fi]
        n_reg = fam.splits[split] - (fam.num_held_out if split == "test" else 0)
        held = split == "test" and j >= n_reg
        k = j - n_reg if held else j
        regs = [v.region_for(held) for v in fam.vars]
        cont = [n for n, r in enumerate(regs) if r.continuous()]
        # the sampler dimension counts every variable continuous in either form, so it is fixed per family
        ucols = [n for n, v in enumerate(fam.vars) if v.region.continuous() or (v.held and v.held.continuous())]
        u = self._unit(fam, split, j, draw, len(ucols))
        grid = [n for n, r in enumerate(regs) if r.kind == "values"]
        gi = k
        gvals = {}
        for n in reversed(grid):
            L = len(regs[n].values)
            gvals[n] = regs[n].values[gi % L]
            gi //= L
        vals = {}
        for n, r in enumerate(regs):
            uu = float(u[ucols.index(n)]) if n in cont else 0.0
            vals[n] = r.at(uu, gvals.get(n))
        seed = _seed(self.seed, fam.index, SPLIT_ID[split], j, draw, 4) % (2 ** 31)
        raw = self._build(fam, vals, seed=seed, name=f"{split}-{index:05d}")  # one HDF5 name
        try:
            sc = resolve_scene(raw)
        except ConfigError as e:
            raise _err(f"{split}/{index:05d} (family {fam.name!r}): {e}") from None
        info = {"family": fam.name, "family_index": fi, "held_out": int(held), "draw": draw,
                "values": {v.attr: vals[n] for n, v in enumerate(fam.vars) if v.attr}}
        return sc, info


def read_sweep_yaml(path) -> dict:
    """A sweep file's top-level mapping; one-line DatagenError for a missing, invalid or empty file."""
    raw = read_yaml(path, _err)
    if not isinstance(raw, dict):
        raise _err(f"{Path(path)}: expected a mapping at top level")
    return raw


def load_sweep(path_or_dict, base_dir=None) -> Sweep:
    """Read and validate a sweep file (or mapping); raises DatagenError with a one-line message."""
    if isinstance(path_or_dict, (str, Path)):
        p = Path(path_or_dict)
        return Sweep(read_sweep_yaml(p), base_dir or p.parent, str(p))
    return Sweep(path_or_dict, base_dir)
