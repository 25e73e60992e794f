"""The variables of a sweep family, declared: what ``alpha:``, ``params:``, ``geometry:`` and ``held_out:`` take.

Every key of a family entry is declared once, like a scene key (:func:`torchsph.config.param`): its type
(the annotation), default, range, unit and description (:func:`key`). :class:`Entry` checks a mapping
against its declaration, with one-line errors naming key, value and allowed range; the unknown-key
lists come from the declarations too. What a variable does to the scene (its ``apply``) is the only
code per key.

Held-out regions (``held_out:``) are declared the same way: one band (a :class:`HeldOut` mapping) or a
list of named bands. Each :class:`HeldOut` key names the family key whose variables it restricts (``of``);
its entries are read into variables like that key's, matched to the regular variables by name, and cut
out of their regions (:func:`hold_out`), so train, valid and the in-distribution test scenes never see
any band. A band's test scenes draw the band's variables from the band and every other variable from its
regular region, so each band varies one thing. ``contrast`` bands (:class:`ContrastEntry`) hold out the
difference |α_a − α_b| of two bodies' swept fractions (a joint region: :class:`Contrast` draws the pair
conditionally, a pure function of the sampler point). Holding out another family key's variables is one
more declaration in :class:`HeldOut`.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

from torchsph.config import Material, Spec, check_number, scene_numbers, set_path, spec_of

from .errors import DatagenError

__all__ = ["Region", "parse_region", "Var", "key", "Entry", "AlphaEntry", "HeldAlphaEntry", "GeometryEntry",
           "PhaseNumbers", "HeldOut", "ContrastEntry", "Contrast", "Band", "alpha_vars", "param_vars",
           "geometry_vars", "held_out_vars", "hold_out", "MATERIAL_NUMBERS"]

MATERIAL_NUMBERS = scene_numbers(Material)


def _err(msg: str) -> DatagenError:
    return DatagenError(f"sweep error: {msg}")


def _sweep_error(key, value, allowed) -> DatagenError:
    return _err(f"{key} = {value!r}: {allowed}")


def _num(key: str, v, lo=None, hi=None, integer=False, lo_open=False) -> float:
    """A finite number (or integer) within [lo, hi] (``lo_open``: (lo, hi]); the number checks are torchsph.config's."""
    v = check_number(key, v, Spec(), integer=integer, make_error=_sweep_error)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _err(f"{key} = {v!r}: must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        raise _err(f"{key} = {v!r}: must be <= {hi}")
    return int(v) if integer else float(v)


# ----------------------------------------------------------------------------- scalar specifications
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


SCALAR_KEYS = ("value", "values", "low", "high", "log")


def parse_region(key: str, spec, lo=None, hi=None, lo_open=False) -> Region:
    """A scalar specification → Region (errors for inverted ranges and values outside [lo, hi])."""
    def chk(k, v):
        x = _num(k, v, lo, hi, lo_open=lo_open)
        return int(v) if isinstance(v, int) and not isinstance(v, bool) else x

    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return Region("fixed", value=chk(key, spec))
    if not isinstance(spec, dict):
        raise _err(f"{key} = {spec!r}: expected a number, {{value}}, {{values: [...]}} or {{low, high}}")
    extra = set(spec) - set(SCALAR_KEYS)
    if extra:
        k = sorted(extra)[0]
        raise _err(f"{key}.{k}: unknown key; allowed: {', '.join(SCALAR_KEYS)}")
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
        a = _num(f"{key}.low", spec["low"], lo, hi, lo_open=lo_open)
        b = _num(f"{key}.high", spec["high"], lo, hi, lo_open=lo_open)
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
    """One swept scalar: its name, regular and held-out regions, and how it edits the scene.

    ``key`` is the sweep key it was declared by (for messages), ``form`` how its values are given
    (a held-out region must be given in the same form), ``full`` whether its values are full mixtures.
    """

    name: str
    region: Region
    apply: Callable  # (raw scene dict, value) -> None
    held: dict = field(default_factory=dict)  # band name -> the band's region of this variable
    attr: str | None = None  # attribute name written to the trajectory group (None: none)
    key: str = ""
    form: str = ""
    full: bool = False
    label: str = ""  # how messages name it ("body 0")

    def __post_init__(self):
        if self.held is None:
            self.held = {}

    def region_for(self, band: Optional[str]) -> Region:
        """The region of a scene of held-out band ``band`` (None: a regular scene)."""
        return self.held.get(band, self.region) if band is not None else self.region

    def continuous_somewhere(self) -> bool:
        """Whether the variable takes a sampler dimension (continuous in its regular region or a band)."""
        return self.region.continuous() or any(h.continuous() for h in self.held.values())


# ----------------------------------------------------------------------------- declarations
def key(default=None, *, lo=None, hi=None, lo_open=False, upto=None, unit="", desc="", kind="", shapes=None,
        required=False, of=None):
    """One key of a sweep entry: default, range [lo, hi] (``lo_open``: (lo, hi]), unit and description,
    the type being the field's annotation (as :func:`torchsph.config.param` declares scene keys).

    ``kind`` says how the value reads: ``""`` a number of the annotation's type; ``scalar`` one part of a
    scalar specification (value, values, low, high: read together, :meth:`Entry.region`); ``region`` a
    whole scalar specification; ``axes`` one scalar specification per axis (``null``: the axis is left
    alone, e.g. in a held-out band of one axis); ``weights`` K non-negative
    weights; ``mixture`` K volume fractions summing to 1; ``mixtures`` a non-empty list of mixtures;
    ``raw`` read by its owner. ``upto`` names the template count the value indexes (``fluids``,
    ``phases``): the range ends at that count − 1. ``shapes``: the only body shapes the key applies to.
    ``of``: for a held-out key, the family key whose variables it restricts.
    """
    meta = {"spec": Spec(lo, hi, lo_open, unit, desc, "sweep", kind), "upto": upto, "shapes": shapes,
            "required": required, "of": of}
    return field(default=default, metadata=meta)


@dataclass
class AlphaEntry:
    """One entry of ``alpha:`` — the initial mixture of one fluid body: the volume fraction of one phase
    (the rest shared out by ``rest``), a full mixture, or a copy of another body's."""

    body: int = key(required=True, lo=0, upto="fluids", desc="index into the template's fluids")
    phase: Optional[int] = key(None, lo=0, upto="phases",
                               desc="the phase whose volume fraction is swept (default: the last)")
    rest: Optional[list] = key(None, kind="weights", lo=0.0,
                               desc="weights sharing 1 − α_phase among the other phases (default: all to phase "
                                    "0, or to phase 1 when phase is 0)")
    value: Optional[float] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="a fixed α_phase")
    values: Optional[list] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="a grid of α_phase")
    low: Optional[float] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="α_phase sampled in [low, high]")
    high: Optional[float] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="α_phase sampled in [low, high]")
    mixture: Optional[list] = key(None, kind="mixture", desc="a fixed full mixture (K volume fractions)")
    mixtures: Optional[list] = key(None, kind="mixtures", desc="a grid of full mixtures")
    same_as: Optional[int] = key(None, lo=0, upto="fluids", desc="the same mixture as this body (set after "
                                                                   "every sampled mixture)")


@dataclass
class HeldAlphaEntry:
    """One entry of ``held_out.alpha:`` — a test-only region of one body's mixture, in the form of that
    body's ``alpha`` entry (a fraction of its phase, or full mixtures)."""

    body: int = key(required=True, lo=0, upto="fluids", desc="index into the template's fluids")
    value: Optional[float] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="a held-out α_phase")
    values: Optional[list] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="held-out values of α_phase")
    low: Optional[float] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="α_phase held out in [low, high]")
    high: Optional[float] = key(None, kind="scalar", lo=0.0, hi=1.0, desc="α_phase held out in [low, high]")
    mixture: Optional[list] = key(None, kind="mixture", desc="a held-out full mixture")
    mixtures: Optional[list] = key(None, kind="mixtures", desc="held-out full mixtures")


@dataclass
class GeometryEntry:
    """One entry of ``geometry:`` — jitters of one fluid body's size, position or radius."""

    body: int = key(required=True, lo=0, upto="fluids", desc="index into the template's fluids")
    size: Optional[list] = key(None, kind="axes", lo=0.0, lo_open=True, unit="m", shapes=("box",),
                               desc="the box's size per axis (max = min + size)")
    offset: Optional[list] = key(None, kind="axes", unit="m", desc="a shift of the body per axis")
    radius: Optional[float] = key(None, kind="region", lo=0.0, lo_open=True, unit="m", shapes=("sphere",),
                                  desc="the sphere's radius")


@dataclass
class PhaseNumbers:
    """``params:`` names ``<key>_<k>``: a number of phase k (``phases[k]``). The material numbers are
    :class:`torchsph.config.Material`'s declarations; any other name is a dotted scene path."""

    rho: float = key(lo=1.0, unit="kg/m³", desc="rest density of phase k (phases[k].density)")
    density: float = key(lo=1.0, unit="kg/m³", desc="rest density of phase k (phases[k].density)")
    viscosity: float = key(lo=0.0, unit="Pa s", desc="viscosity of phase k (phases[k].viscosity)")


@dataclass
class HeldOut:
    """``held_out:`` — one band of test-only regions (trajectory attrs held_out = 1, held_out_band = its
    name), or a list of such bands: the last test trajectories of the family are drawn from them, band after
    band (``num_test`` each), and every band is cut out of the regular regions."""

    name: Optional[str] = key(None, kind="raw", desc="the band's label in reports (default held_out; "
                                                      "band<i> in a list)")
    num_test: int = key(0, lo=0, desc="test trajectories drawn from the held-out regions")
    alpha: Optional[list] = key(None, kind="raw", of="alpha", desc="held-out mixtures, per body "
                                                                     "(held_out.alpha entries)")
    params: Optional[dict] = key(None, kind="raw", of="params", desc="held-out ranges of swept parameters, "
                                                                      "as in params (name -> specification)")
    geometry: Optional[list] = key(None, kind="raw", of="geometry", desc="held-out geometry jitters, as in "
                                                                          "geometry (per body)")
    contrast: Optional[list] = key(None, kind="raw", of="alpha", desc="held-out contrasts |α_a − α_b| of two "
                                                                       "bodies (held_out.contrast entries)")


@dataclass
class ContrastEntry:
    """One entry of ``held_out.contrast:`` — the contrast |α_a − α_b| between two bodies' swept fractions
    (both given as a fraction of a phase in ``alpha``, both continuous) held out in [low, high]: regular
    scenes have a contrast outside it, the band's scenes inside it."""

    bodies: list = key(required=True, kind="raw", desc="the two bodies [a, b] (indices into the fluids)")
    low: float = key(required=True, lo=0.0, hi=1.0, desc="smallest held-out contrast")
    high: float = key(1.0, lo=0.0, hi=1.0, desc="largest held-out contrast")


class Entry:
    """One entry mapping (``alpha[0]``, ``geometry[1]``, ``held_out``) read through its declaration
    ``decl`` (a dataclass above, never instantiated: its fields are the keys): each value is checked
    against its key's declaration when it is read."""

    def __init__(self, decl, raw, where: str, counts: dict):
        self.decl, self.raw, self.where, self.counts = decl, raw, where, counts
        self.fields = {f.name: f for f in dataclasses.fields(decl)}
        for name, f in self.fields.items():
            if f.metadata["required"] and (not isinstance(raw, dict) or name not in raw):
                raise _err(f"{where}: expected a mapping with {name!r} ({f.metadata['spec'].desc})")

    def check_keys(self):
        """Refuse a key the declaration does not have."""
        extra = set(self.raw) - set(self.fields)
        if extra:
            raise _err(f"{self.where}.{sorted(extra)[0]}: unknown key; allowed: {', '.join(self.fields)}")

    def __contains__(self, name: str) -> bool:
        return name in self.raw

    def spec(self, name: str) -> Spec:
        return self.fields[name].metadata["spec"]

    def get(self, name: str, default=None):
        """The checked value of key ``name``; its declared default (or ``default``) when it is not given."""
        f = self.fields[name]
        if name not in self.raw:
            return f.default if default is None else default
        return self._read(name, self.raw[name])

    def _hi(self, name: str):
        upto = self.fields[name].metadata["upto"]
        return self.counts[upto] - 1 if upto else self.spec(name).hi

    def _read(self, name: str, v):
        sp, k = self.spec(name), f"{self.where}.{name}"
        if sp.kind == "raw":
            return v
        if sp.kind == "region":
            return parse_region(k, v, sp.lo, sp.hi, sp.lo_open)
        if sp.kind == "axes":
            dim = self.counts["dim"]
            if not isinstance(v, list) or len(v) != dim:
                raise _err(f"{k} = {v!r}: expected {dim} per-axis specifications")
            return [None if s is None else parse_region(f"{k}[{a}]", s, sp.lo, sp.hi, sp.lo_open)
                    for a, s in enumerate(v)]
        if sp.kind == "weights":
            K = self.counts["phases"]
            if not isinstance(v, list) or len(v) != K:
                raise _err(f"{k} = {v!r}: expected a list of {K} non-negative weights")
            return [_num(f"{k}[{n}]", x, sp.lo) for n, x in enumerate(v)]
        if sp.kind == "mixture":
            return _check_mixture(k, v, self.counts["phases"])
        if sp.kind == "mixtures":
            if not isinstance(v, list) or not v:
                raise _err(f"{k} = {v!r}: expected a non-empty list of mixtures")
            return [_check_mixture(f"{k}[{m}]", x, self.counts["phases"]) for m, x in enumerate(v)]
        tp = typing.get_type_hints(self.decl)[name]
        integer = tp is int or typing.get_args(tp)[:1] == (int,)
        return _num(k, v, sp.lo, self._hi(name), integer=integer, lo_open=sp.lo_open)

    def region(self) -> Region:
        """The scalar specification made of the entry's ``scalar`` keys (value, values, low, high)."""
        parts = [n for n, f in self.fields.items() if f.metadata["spec"].kind == "scalar"]
        sp = self.spec(parts[0])
        return parse_region(self.where, {k: v for k, v in self.raw.items() if k in parts}, sp.lo, sp.hi)

    def check_shape(self, name: str, shape: str, body: int):
        """Refuse key ``name`` on a body whose shape it does not apply to."""
        shapes = self.fields[name].metadata["shapes"]
        if shapes and shape not in shapes:
            raise _err(f"{self.where}.{name}: only {shapes[0]} bodies have a {name} (body {body} is a {shape})")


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


def _counts(template: dict) -> dict:
    return {"fluids": len(template["fluids"]), "phases": len(template["phases"]), "dim": template["dim"]}


def _entries(fam_key: str, name: str, specs, what: str) -> list:
    if specs is None:
        return []
    if not isinstance(specs, list):
        raise _err(f"{fam_key}{name} = {specs!r}: expected a list of {what}")
    return specs


# ----------------------------------------------------------------------------- alpha
def alpha_vars(fam_key: str, specs, template: dict) -> list[Var]:
    """The variables of a family's ``alpha:`` list; copies (``same_as``) come last, after every sampled
    mixture is set."""
    counts = _counts(template)
    out, links, seen = [], [], set()
    for n, s in enumerate(_entries(fam_key, "alpha", specs, "per-body specifications")):
        e = Entry(AlphaEntry, s, f"{fam_key}alpha[{n}]", counts)
        body = e.get("body")
        if body in seen:
            raise _err(f"{e.where}.body = {body}: body given twice")
        seen.add(body)
        if "same_as" in e:
            links.append(_alpha_link(e, body))
        else:
            out.append(_alpha_var(e, body, counts["phases"]))
    return out + links


def _alpha_link(e: Entry, body: int) -> Var:
    if set(e.raw) - {"body", "same_as"}:
        raise _err(f"{e.where}: same_as takes no other keys")
    src = e.get("same_as")
    if src == body:
        raise _err(f"{e.where}.same_as = {src}: a body cannot copy itself")

    def link(raw, v, body=body, src=src):
        raw["fluids"][body]["alpha"] = list(raw["fluids"][src]["alpha"])
    return Var(f"alpha[{body}]", Region("fixed", value=0.0), link, None, None, key=e.where, form="same_as")


def _alpha_var(e: Entry, body: int, K: int) -> Var:
    if K < 2:
        raise _err(f"{e.where}: a single-phase template has no mixture to sweep")
    e.check_keys()
    phase = e.get("phase", K - 1)
    rest = e.get("rest") if e.raw.get("rest") is not None else None
    if rest is None:
        rest = [0.0] * K
        rest[0 if phase != 0 else 1] = 1.0
    if sum(rest[k] for k in range(K) if k != phase) <= 0:
        raise _err(f"{e.where}.rest = {rest!r}: the phases other than {phase} need a positive weight")
    reg, full = _alpha_region(e)

    def apply(raw, v, body=body, phase=phase, rest=rest, K=K, full=full):
        raw["fluids"][body]["alpha"] = list(v) if full else _mixture(v, phase, rest, K)
    return Var(f"alpha[{body}]", reg, apply, None, f"alpha_init_{body}", key=e.where, full=full,
               form="mixture/mixtures" if full else f"fraction of phase {phase}", label=f"body {body}")


def _alpha_region(e: Entry) -> tuple[Region, bool]:
    """(region, whether its values are full mixtures) of an alpha or held_out.alpha entry."""
    if "mixture" in e:
        return Region("fixed", value=e.get("mixture")), True
    if "mixtures" in e:
        return Region("values", values=e.get("mixtures")), True
    return e.region(), False


def _held_alpha_vars(where: str, specs, template: dict) -> list[Var]:
    """held_out.alpha entries (of the band at ``where``) as variables named like the alpha variables they
    restrict."""
    counts = _counts(template)
    out, seen = [], set()
    for n, h in enumerate(_entries(f"{where}.", "alpha", specs, "per-body held-out mixtures")):
        e = Entry(HeldAlphaEntry, h, f"{where}.alpha[{n}]", counts)
        e.check_keys()
        body = e.get("body")
        if body in seen:
            raise _err(f"{e.where}.body = {body}: body given twice")
        seen.add(body)
        reg, full = _alpha_region(e)
        if full and reg.kind == "fixed":
            reg = Region("values", values=[reg.value])
        out.append(Var(f"alpha[{body}]", reg, None, key=e.where, full=full, label=f"body {body}"))
    return out


# ----------------------------------------------------------------------------- params
def param_vars(fam_key: str, params, template: dict) -> list[Var]:
    """The variables of a family's ``params:`` mapping: material numbers, phase numbers, scene paths."""
    if params is None:
        return []
    if not isinstance(params, dict):
        raise _err(f"{fam_key}params = {params!r}: expected a mapping name -> specification")
    return [_param_var(f"{fam_key}params.{name}", name, spec, template) for name, spec in params.items()]


def _param_var(key: str, name, spec, template: dict) -> Var:
    if not isinstance(name, str):
        raise _err(f"{key}: parameter names are strings")
    if name in MATERIAL_NUMBERS:
        f = spec_of(Material, name)
        return Var(name, parse_region(key, spec, f.lo, f.hi),
                   lambda raw, v, n=name: raw["material"].__setitem__(n, v), None, name, key=key)
    pre, _, idx = name.rpartition("_")
    phase_numbers = {f.name: f.metadata["spec"] for f in dataclasses.fields(PhaseNumbers)}
    if pre in phase_numbers and idx.isdigit():
        k, K = int(idx), len(template["phases"])
        if k >= K:
            raise _err(f"{key}: the template has {K} phases")
        fld = "viscosity" if pre == "viscosity" else "density"
        reg = parse_region(key, spec, phase_numbers[pre].lo)
        return Var(name, reg, lambda raw, v, k=k, fld=fld: raw["phases"][k].__setitem__(fld, v), None,
                   f"rho_{k}" if fld == "density" else f"viscosity_{k}", key=key)
    if "." in name:
        parts = [p for p in name.split(".") if p]
        set_path(copy.deepcopy(template), parts, None, lambda msg: _err(f"params.{name}: the template has {msg}"))
        return Var(name, parse_region(key, spec), _path_setter(parts), None, f"sweep:{name}", key=key)
    raise _err(f"{key}: unknown parameter; allowed: {', '.join(MATERIAL_NUMBERS)}, "
               f"{', '.join(p + '_K' for p in phase_numbers if p != 'density')}, "
               f"or a dotted scene path such as boundaries.1.angle_deg")


def _path_setter(parts):
    def apply(raw, value):
        set_path(raw, parts, value, _err)
    return apply


# ----------------------------------------------------------------------------- geometry
def geometry_vars(fam_key: str, geo, template: dict) -> list[Var]:
    """The variables of a family's ``geometry:`` list: box sizes, sphere radii, offsets, per body."""
    counts = _counts(template)
    out = []
    for n, g in enumerate(_entries(fam_key, "geometry", geo, "per-body jitters")):
        e = Entry(GeometryEntry, g, f"{fam_key}geometry[{n}]", counts)
        body = e.get("body")
        shape = template["fluids"][body]["shape"]
        e.check_keys()
        if "size" in e:
            e.check_shape("size", shape, body)
            for a, reg in enumerate(e.get("size")):
                if reg is None:
                    continue
                out.append(Var(f"fluids.{body}.size.{a}", reg, _size_setter(body, a), None, f"size_{body}_{a}",
                               key=f"{e.where}.size[{a}]"))
        if "radius" in e:
            e.check_shape("radius", shape, body)
            out.append(Var(f"fluids.{body}.radius", e.get("radius"),
                           lambda raw, v, body=body: raw["fluids"][body].__setitem__("radius", v), None,
                           f"radius_{body}", key=f"{e.where}.radius"))
        if "offset" in e:
            for a, reg in enumerate(e.get("offset")):
                if reg is None:
                    continue
                out.append(Var(f"fluids.{body}.offset.{a}", reg, _offset_setter(body, a), None,
                               f"offset_{body}_{a}", key=f"{e.where}.offset[{a}]"))
    return out


def _size_setter(body: int, a: int):
    def apply(raw, v):
        f = raw["fluids"][body]
        f["max"][a] = f["min"][a] + v
    return apply


def _offset_setter(body: int, a: int):
    def apply(raw, v):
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
    return apply


# ----------------------------------------------------------------------------- held out
def _held_param_vars(where: str, specs, template: dict) -> list[Var]:
    return param_vars(f"{where}.", specs, template)


def _held_geometry_vars(where: str, specs, template: dict) -> list[Var]:
    return geometry_vars(f"{where}.", specs, template)


def _held_contrasts(where: str, specs, template: dict) -> list:
    """held_out.contrast entries (of the band at ``where``) as (where, body a, body b, low, high)."""
    counts = _counts(template)
    out = []
    for n, c in enumerate(_entries(f"{where}.", "contrast", specs, "contrast entries")):
        e = Entry(ContrastEntry, c, f"{where}.contrast[{n}]", counts)
        e.check_keys()
        bodies = e.get("bodies")
        nf = counts["fluids"]
        if (not isinstance(bodies, list) or len(bodies) != 2 or len(set(map(str, bodies))) != 2
                or not all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b < nf for b in bodies)):
            raise _err(f"{e.where}.bodies = {bodies!r}: expected two different body indices in [0, {nf - 1}]")
        lo, hi = e.get("low"), e.get("high")
        if hi <= lo:
            raise _err(f"{e.where}: high {hi} must exceed low {lo}")
        out.append((e.where, bodies[0], bodies[1], lo, hi))
    return out


#: How the entries of a held-out key are read: like those of the family key it restricts (its ``of``), into
#: variables named like the ones they restrict.
HELD_READERS = {"alpha": _held_alpha_vars, "params": _held_param_vars, "geometry": _held_geometry_vars}
#: Held-out keys read otherwise: ``contrast`` restricts pairs of ``alpha`` variables (:class:`Contrast`).
PAIR_READERS = {"contrast": _held_contrasts}


@dataclass
class Band:
    """One held-out band of a family: its name, test count, held-out variables per key, contrasts."""

    name: str
    num_test: int
    held: dict            # held-out key -> [Var] (alpha, params, geometry)
    contrasts: list       # [(where, body a, body b, low, high)], resolved to Contrast by hold_out


def held_out_vars(fam_key: str, ho, template: dict, num_test_max: int) -> tuple[int, list]:
    """(test trajectories held out in all, [Band]) of a family's ``held_out:`` (one band mapping or a
    list of them)."""
    if ho is None:
        return 0, []
    many = isinstance(ho, list)
    specs = ho if many else [ho]
    bands, names = [], set()
    for i, spec in enumerate(specs):
        where = f"{fam_key}held_out" + (f"[{i}]" if many else "")
        band = _band(where, spec, template, f"band{i}" if many else "held_out")
        if band is None:
            continue
        if band.name in names:
            raise _err(f"{where}.name = {band.name!r}: band named twice")
        names.add(band.name)
        bands.append(band)
    nh = sum(b.num_test for b in bands)
    if nh > num_test_max:
        raise _err(f"{fam_key}held_out: {nh} held-out test trajectories, more than the {num_test_max} "
                   f"test trajectories")
    return nh, bands


def _band(where: str, ho, template: dict, default_name: str):
    names = [f.name for f in dataclasses.fields(HeldOut)]
    if not isinstance(ho, dict) or set(ho) - set(names):
        raise _err(f"{where} = {ho!r}: allowed keys: {', '.join(names)}")
    e = Entry(HeldOut, ho, where, _counts(template))
    nh = e.get("num_test")
    regions = {n: ho.get(n) for n, f in e.fields.items() if f.metadata["of"]}
    if nh and not any(regions.values()):
        needs = " or ".join(f"held_out.{n}" for n in regions)
        raise _err(f"{where}: num_test > 0 needs {needs} (the held-out regions)")
    given = [n for n, v in regions.items() if v]
    if given and not nh:
        raise _err(f"{where}.{given[0]} given but held_out.num_test is 0")
    if not nh:
        return None
    name = e.get("name") or default_name
    if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum():
        raise _err(f"{where}.name = {name!r}: expected a word (letters, digits, _ and -)")
    held = {n: HELD_READERS[e.fields[n].metadata["of"]](where, v, template)
            for n, v in regions.items() if n not in PAIR_READERS}
    pairs = [c for n, read in PAIR_READERS.items() for c in read(where, regions.get(n), template)]
    return Band(name, nh, held, pairs)


def hold_out(fam_key: str, vars_: list[Var], bands: list) -> list:
    """Give each variable its held-out regions (one per band) and cut every band out of its regular region;
    returns the family's :class:`Contrast` constraints."""
    of = {f.name: f.metadata["of"] for f in dataclasses.fields(HeldOut)}
    regular = {v.name: v for v in vars_ if v.attr is not None}  # not the copies (same_as)
    contrasts = []
    for band in bands:
        for name, hvars in band.held.items():
            for hv in hvars:
                v = regular.get(hv.name)
                if v is None:
                    raise _err(f"{fam_key}held_out.{name}: {hv.label or hv.name} has no entry in "
                               f"{fam_key}{of[name]} to hold out from")
                v.held[band.name] = hv.region
                v.region = _cut(v, hv)
        for where, a, b, lo, hi in band.contrasts:
            va, vb = regular.get(f"alpha[{a}]"), regular.get(f"alpha[{b}]")
            for body, v in ((a, va), (b, vb)):
                if v is None or v.full or not v.region.continuous():
                    raise _err(f"{where}: body {body} needs a continuous fraction in {fam_key}alpha "
                               f"(low/high) for a contrast")
            contrasts.append(Contrast(band.name, vars_.index(va), vars_.index(vb), lo, hi, where))
    return contrasts


def _intersect(A: list, B: list) -> list:
    """The intersection of two unions of closed intervals (ascending, pieces of zero length dropped)."""
    out = []
    for a0, a1 in A:
        for b0, b1 in B:
            lo, hi = max(a0, b0), min(a1, b1)
            if hi > lo + 1e-12:
                out.append((lo, hi))
    return sorted(out)


def _union(pieces: list) -> list:
    out = []
    for lo, hi in sorted(pieces):
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


@dataclass
class Contrast:
    """A held-out contrast band: |x_a − x_b| of variables ``a`` and ``b`` (indices into the family's variables)
    lies in [low, high] for the band's scenes and outside it for every other scene.

    The pair is drawn conditionally from the sampler's two unit coordinates (u_a, u_b): x_a uniformly from
    the part of its region where some x_b is allowed, then x_b uniformly from its region's allowed part
    given x_a. A pure function of (u_a, u_b): resumed and sharded runs draw the same pairs."""

    band: str
    a: int
    b: int
    low: float
    high: float
    where: str = ""

    def _allowed(self, x: float, inside: bool) -> list:
        if inside:
            return _union([(x - self.high, x - self.low), (x + self.low, x + self.high)])
        out = [(x - self.low, x + self.low)]
        if self.high < 1.0:
            out += [(-math.inf, x - self.high), (x + self.high, math.inf)]
        return _union(out)

    def _feasible(self, B: list, inside: bool) -> list:
        """The x_a for which some x_b in ``B`` is allowed."""
        pieces = []
        for p, q in B:
            if inside:
                pieces += [(p + self.low, q + self.high), (p - self.high, q - self.low)]
            else:
                pieces.append((p - self.low, q + self.low))
                if self.high < 1.0:
                    pieces += [(-math.inf, q - self.high), (p + self.high, math.inf)]
        return _union(pieces)

    def check(self, reg_a: Region, reg_b: Region, inside: bool):
        if not _intersect(reg_a.intervals, self._feasible(reg_b.intervals, inside)):
            raise _err(f"{self.where}: no pair of fractions has a contrast {'inside' if inside else 'outside'} "
                       f"[{self.low}, {self.high}]")

    def draw(self, reg_a: Region, reg_b: Region, ua: float, ub: float, inside: bool) -> tuple[float, float]:
        fa = _intersect(reg_a.intervals, self._feasible(reg_b.intervals, inside))
        xa = Region("range", intervals=fa).at(ua)
        fb = _intersect(reg_b.intervals, self._allowed(xa, inside))
        if not fb:  # x_a on the edge of its feasible part (round-off): the nearest allowed x_b
            fb = [min(((p, p) if abs(p - xa) < abs(q - xa) else (q, q) for p, q in reg_b.intervals),
                      key=lambda iv: abs(iv[0] - xa))]
        return xa, Region("range", intervals=fb).at(ub)


def _cut(v: Var, hv: Var) -> Region:
    """``v``'s regular region without the held-out region of ``hv``."""
    reg, held = v.region, hv.region
    if hv.full != v.full:
        raise _err(f"{hv.key}: give held-out mixtures in the same form as {v.key} ({v.form})")
    if hv.full:
        reg = Region("values", values=[x for x in reg.values if x not in held.values]) \
            if reg.kind == "values" else reg
    elif held.kind == "range" and reg.kind == "range":
        a, b = held.intervals[0]
        cut = _subtract(reg.intervals, a, b)
        if not cut:
            raise _err(f"{hv.key}: the held-out range [{a}, {b}] covers the whole sweep range of {v.key}")
        reg = Region("range", intervals=cut, log=reg.log)
    elif reg.kind == "values":
        hv_ = held.extremes() if held.kind != "range" else []
        keep = [x for x in reg.values if not any(abs(x - y) < 1e-12 for y in hv_)
                and not (held.kind == "range" and held.intervals[0][0] <= x <= held.intervals[0][1])]
        if not keep:
            raise _err(f"{hv.key}: every value of {v.key} is held out")
        reg = Region("values", values=keep)
    if reg.kind == "values" and not reg.values:
        raise _err(f"{hv.key}: every mixture of {v.key} is held out")
    return reg
