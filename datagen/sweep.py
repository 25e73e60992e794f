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
        held_out:                 # test-only regions (attrs held_out = 1, held_out_band = name)
          num_test: 2
          alpha: [{body: 0, low: 0.45, high: 0.55}]
        # or a list of named bands, each cut out of every regular region, each varying one thing:
        # held_out:
        #   - {name: contrast, num_test: 4, contrast: [{bodies: [0, 1], low: 0.6}]}   # |α_0 − α_1| ≥ 0.6
        #   - {name: eta0_top, num_test: 4, params: {eta0: {low: 5.66, high: 8.0}}}
        #   - {name: tall, num_test: 4, geometry: [{body: 0, size: [0.28, {low: 0.48, high: 0.52}]}]}

A scalar specification is a number (fixed), ``{value: x}``, ``{values: [...]}`` (a grid: the
cartesian product of all ``values`` lists is cycled through in order) or ``{low, high[, log]}``
(a continuous dimension of the sampler). Held-out ranges are cut out of the regular ranges,
so train, valid and the in-distribution test scenes never see them; a band's scenes take the band's
variables from the band and the others from their regular ranges.

Every key is declared once with its type, default, range, unit and description: the file's keys
below (:class:`SweepFile`, :class:`FamilyFile`), the keys of the ``alpha``, ``geometry`` and
``held_out`` entries and the ``params`` names in :mod:`datagen.variables`, which turns them into
the swept variables.
"""
from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np

from torchsph.config import ConfigError, Model, apply_overrides, param, read_yaml, resolve_batch, resolve_scene

from .lagrangebench import check_connectivity_factor
from .variables import (MATERIAL_NUMBERS, Region, Var, _err, alpha_vars, geometry_vars,  # noqa: F401
                        held_out_vars, hold_out, param_vars, parse_region)

__all__ = ["Sweep", "load_sweep", "SPLITS", "FORMAT_VERSION", "sobol_points", "lhs_points"]

FORMAT_VERSION = 1
SPLITS = ("train", "valid", "test")
SPLIT_ID = {s: n for n, s in enumerate(SPLITS)}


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
class FamilyFile(Model):
    """One entry of ``families:`` (or the top level, for one family): a template and what to vary in it."""

    name: Optional[str] = param(None, desc="label (default: family<index>)")
    scene: Optional[Any] = param(None, kind="raw", desc="the scene template: a path (relative to the sweep file) "
                                                        "or an inline scene mapping")
    set: Optional[list] = param(None, kind="raw", desc="torchsph --set style overrides of the template")
    splits: Optional[dict] = param(None, kind="raw", desc="trajectories per split (default: the top-level splits)")
    alpha: Optional[list] = param(None, kind="raw", desc="initial mixture per fluid body "
                                                         "(datagen.variables.AlphaEntry)")
    params: Optional[dict] = param(None, kind="raw", desc="swept material numbers, phase numbers (rho_K, "
                                                          "viscosity_K) and dotted scene paths")
    geometry: Optional[list] = param(None, kind="raw", desc="block sizes, radii and offsets "
                                                            "(datagen.variables.GeometryEntry)")
    held_out: Optional[Any] = param(None, kind="raw", desc="test-only regions: one band or a list of named "
                                                          "bands (datagen.variables.HeldOut)")


FAMILY_KEYS = {f.name for f in fields(FamilyFile)}


@dataclass
class SweepFile(FamilyFile):
    """The top level of a sweep file (module docstring); the family keys (:class:`FamilyFile`) may sit here
    for one family."""

    name: Optional[str] = param(None, desc="label (default: the file name)")
    splits: Optional[Splits] = param(None, desc="trajectories per split")
    seed: int = param(0, lo=0, hi=2 ** 31 - 1, desc="master seed")
    batch_size: int = param(4, lo=1, hi=100000, desc="scenes per solver pass")
    dtype: Literal["float32", "float64"] = param("float32", desc="solver precision")
    sampler: Literal["sobol", "lhs", "uniform"] = param("sobol", desc="sampler of the continuous variables")
    unstable: Unstable = param(factory=Unstable, desc="unstable-trajectory policy")
    connectivity_radius: float = param(3.0, lo=0.0, hi=1e6, lo_open=True,
                                       desc="metadata default_connectivity_radius, in particle radii (1.5 spacings; "
                                            "refused within 1 % of a lattice distance: datagen.lagrangebench)")
    families: Optional[list] = param(None, kind="raw", desc="scene families (FamilyFile entries)")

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
@dataclass
class Family:
    index: int
    name: str
    template: dict  # resolved scene (fully explicit)
    splits: dict
    vars: list
    num_held_out: int
    num_phases: int
    bands: list = None        # [datagen.variables.Band], in the order their test scenes come
    contrasts: list = None    # [datagen.variables.Contrast]

    def band_of(self, split: str, j: int):
        """(band or None, index within the band or the regular scenes) of scene ``j`` of ``split``."""
        n_reg = self.splits[split] - (self.num_held_out if split == "test" else 0)
        if split != "test" or j < n_reg:
            return None, j
        off = j - n_reg
        for b in self.bands:
            if off < b.num_test:
                return b, off
            off -= b.num_test
        raise AssertionError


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


def _family_mappings(raw: dict) -> list:
    """The family mappings of a sweep file: its ``families`` list, or its top level for one family."""
    fams = raw.get("families")
    if fams is None:
        fams = [{k: raw[k] for k in FAMILY_KEYS if k in raw}]
        if "scene" not in fams[0]:
            raise _err("give a 'scene' template (or a 'families' list)")
        return fams
    stray = sorted(set(raw) & FAMILY_KEYS - {"name", "splits"})
    if stray:
        raise _err(f"{stray[0]}: with 'families', family keys go inside each family")
    if not isinstance(fams, list) or not fams:
        raise _err("families: expected a non-empty list")
    return fams


def _family(fi: int, fr, fk: str, base_dir: Path, top_splits) -> Family:
    """Family ``fi`` (its keys prefixed ``fk`` in messages): template, splits and variables."""
    if not isinstance(fr, dict):
        raise _err(f"{fk or 'family'}: expected a mapping")
    ex = set(fr) - FAMILY_KEYS
    if ex:
        raise _err(f"{fk}{sorted(ex)[0]}: unknown key; allowed: {', '.join(sorted(FAMILY_KEYS))}")
    if "scene" not in fr:
        raise _err(f"{fk}scene is required (a path or an inline scene)")
    tpl = _load_template(fk, fr["scene"], base_dir, fr.get("set"))
    sp = _splits(fk, fr.get("splits"), top_splits)
    nh, bands = held_out_vars(fk, fr.get("held_out"), tpl, sp["test"])
    vars_ = alpha_vars(fk, fr.get("alpha"), tpl) + param_vars(fk, fr.get("params"), tpl) \
        + geometry_vars(fk, fr.get("geometry"), tpl)
    contrasts = hold_out(fk, vars_, bands)
    names = [v.name for v in vars_]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(f"{fk}: {dup[0]} is swept twice")
    return Family(fi, str(fr.get("name", f"family{fi}")), tpl, sp, vars_, nh, len(tpl["phases"]), bands,
                  contrasts)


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
        fk = "families[{}]." if raw.get("families") is not None else ""
        self.families: list[Family] = [_family(fi, fr, fk.format(fi), base_dir, top_splits)
                                       for fi, fr in enumerate(_family_mappings(raw))]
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

    @property
    def torch_dtype(self):
        """The solver precision (``dtype``) as a torch dtype."""
        import torch

        return torch.float64 if self.dtype == "float64" else torch.float32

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
        for band in [None] + [b.name for b in fam.bands]:
            regs = [v.region_for(band) for v in fam.vars]
            for c in fam.contrasts:
                c.check(regs[c.a], regs[c.b], c.band == band)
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
        (:func:`datagen.manifest.build_info`: dtype, device type, threads on CPU, versions), so a resume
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

        Returns (scene, info) with info = {family, family_index, held_out, band (its name, or None), draw,
        values: {attr: value}}.
        """
        fi, j = self._slots[split][index]
        fam = self.families[fi]
        band, k = fam.band_of(split, j)
        bname = band.name if band is not None else None
        regs = [v.region_for(bname) for v in fam.vars]
        cont = [n for n, r in enumerate(regs) if r.continuous()]
        # the sampler dimension counts every variable continuous in any form, so it is fixed per family
        ucols = [n for n, v in enumerate(fam.vars) if v.continuous_somewhere()]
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
        for c in fam.contrasts:  # held-out contrasts: the pair drawn inside (its band) or outside (the rest)
            vals[c.a], vals[c.b] = c.draw(regs[c.a], regs[c.b], float(u[ucols.index(c.a)]),
                                          float(u[ucols.index(c.b)]), c.band == bname)
        seed = _seed(self.seed, fam.index, SPLIT_ID[split], j, draw, 4) % (2 ** 31)
        raw = self._build(fam, vals, seed=seed, name=f"{split}-{index:05d}")  # one HDF5 name
        try:
            sc = resolve_scene(raw)
        except ConfigError as e:
            raise _err(f"{split}/{index:05d} (family {fam.name!r}): {e}") from None
        info = {"family": fam.name, "family_index": fi, "held_out": int(band is not None), "band": bname,
                "draw": draw,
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
