"""The dataset directory (architecture.md §5): split files, trajectory groups, ``metadata.json``, checks.

Layout, readable as is by LagrangeBench-style loaders; each group is a trajectory of the solver's own
file format (:mod:`torchsph.io`, written by its writer as datagen's part files and copied here)::

    DIR/train.h5, valid.h5, test.h5    groups "00000", "00001", … (complete trajectories only)
        position      (T, N, D) float32   fluid particles first, then boundary particles, then padding;
                                          container frame (scene position − coordinate_offset)
        velocity      (T, N, D) float32   mixture velocity (boundary: kinematic; padding: 0)
        alpha         (T, N, K) float32   phase volume fractions (boundary and padding rows are 0)
        particle_type (N,)      int32     0 fluid, 1 static wall, 2 moving wall, −1 padding
        diagnostics/  per-frame time, mean/max volume error, solver iterations, kinetic energy, max speed
        (every dataset carries its SI ``units`` attribute, as the solver's file does; torchsph.io.layout)
        attrs: C_d0 C_f beta0 alpha0 eta0 eta_max relaxation_time rho_0 … rho_{K-1} particle_radius
               eta_f, alpha_init_<body> (K,), alpha_init_mean (K,), held_out 0/1, config (resolved scene
               YAML), status, verdict_*, family, split, sweep_index, draw, seed, sweep values,
               coordinate_offset (D,), num_padding
    DIR/metadata.json                  LagrangeBench keys (dx included) + num_phases, phase_names, param_names,
                                       param_mean/std, alpha_mean/std, alpha_rate_std, frame_dt,
                                       coordinate_offset, padding, layout_changes, config_hash, sweep_hash,
                                       build, …
    DIR/manifest.json                  datagen's record: jobs and part checksums, left-out draws, and the
                                       wall-clock figures (``timing``: solver_s_per_frame per group)

Metadata ``version`` 2 is LagrangeBench's layout (one particle count per dataset through
padding, container frame with ``bounds[:, 0] = 0``, ``dx``, minimum-image statistics): the
rules and what changed from version 1 are in :mod:`datagen.lagrangebench`.

Datasets are gzip-compressed and chunked one frame per chunk. Two runs of one sweep with one
build (:func:`datagen.manifest.build_info`) write the same split files and ``metadata.json``, byte
for byte: nothing in them depends on the wall clock. ``solver_s_per_frame`` (the wall time of the
trajectory's solver batch divided by (T − 1) simulated frames and by the batch size) is therefore in
``manifest.json`` under ``timing[split][group]``, not in the group's attributes. Statistics in ``metadata.json`` come from the training split only; ``*_std``
entries that would be 0 (a constant parameter) are written as 1 so normalising is safe.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import h5py
import numpy as np

from torchsph.io import write_scene
from torchsph.schema import DATASET_PARAMETERS, REQUIRED_FIELDS, dataset_parameter_names

from . import lagrangebench as lb
from .errors import DatagenError

__all__ = ["copy_trajectory", "compute_metadata", "validate_dataset", "dataset_summary", "atomic_write_text",
           "fsync_dir", "SPLITS", "PARAM_BASE", "param_names_for"]

SPLITS = ("train", "valid", "test")
PARAM_BASE = list(DATASET_PARAMETERS)
ARRAYS = REQUIRED_FIELDS
STATS_KEYS = ("vel_mean", "vel_std", "acc_mean", "acc_std", "param_mean", "param_std", "alpha_mean", "alpha_std",
              "alpha_rate_std")


param_names_for = dataset_parameter_names


def fsync_dir(path: Path):
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str):
    """Write via a temporary file, fsync, rename, fsync the directory."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def fsync_file(path: Path):
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes (the checksum of a part in the manifest)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _datasets(g: h5py.Group, prefix: str = "") -> list:
    """(path within ``g``, dataset) of every dataset below ``g``, in name order."""
    out = []
    for k in sorted(g.keys()):
        obj = g.get(k)
        if isinstance(obj, h5py.Dataset):
            out.append((prefix + k, obj))
        elif isinstance(obj, h5py.Group):
            out += _datasets(obj, prefix + k + "/")
    return out


def read_dataset_chunks(ds: h5py.Dataset):
    """Read every chunk of ``ds`` (decompressing it), one chunk at a time; raises what h5py raises."""
    if ds.shape is None or ds.size == 0:
        return
    if ds.chunks is None:
        ds[()]
        return
    for sl in ds.iter_chunks():
        ds[sl]


def unreadable(g: h5py.Group, prefix: str = "") -> list[tuple[str, str]]:
    """(dataset path, error) of every dataset below ``g`` with a chunk or attribute that cannot be read."""
    bad = []
    try:
        dict(g.attrs)
    except Exception as e:  # noqa: BLE001 - h5py raises OSError, RuntimeError, KeyError, ValueError
        bad.append((prefix + "(attributes)", _first_line(e)))
    try:
        items = _datasets(g)
    except Exception as e:  # noqa: BLE001
        return bad + [(prefix + "(group)", _first_line(e))]
    for name, ds in items:
        try:
            read_dataset_chunks(ds)
        except Exception as e:  # noqa: BLE001
            bad.append((prefix + name, _first_line(e)))
    return bad


def _first_line(e: BaseException) -> str:
    return (str(e).splitlines() or [type(e).__name__])[0]


def read_back(path: Path, label: str, group: str | None = None):
    """Open ``path`` and read every chunk of every dataset (or of ``group``'s); DatagenError naming the
    file, group and dataset of the first one that cannot be read."""
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatagenError(f"{label}: cannot open ({_first_line(e)})") from None
    with f:
        names = [group] if group is not None else sorted(f.keys())
        for name in names:
            obj = f.get(name)
            if isinstance(obj, h5py.Dataset):
                try:
                    read_dataset_chunks(obj)
                except Exception as e:  # noqa: BLE001
                    raise DatagenError(f"{label}:{name}: unreadable ({_first_line(e)})") from None
                continue
            bad = unreadable(obj)
            if bad:
                raise DatagenError(f"{label}:{name}/{bad[0][0]}: unreadable ({bad[0][1]})")


def copy_trajectory(src: h5py.Group, parent: h5py.Group, name: str, shift, offset, num_particles: int,
                    pad_positions: np.ndarray):
    """Rewrite one trajectory into ``parent[name]`` in the layout of :mod:`datagen.lagrangebench`.

    Real rows (any existing padding is dropped) get positions ``+ shift`` (scene → container
    frame, or one container frame → another); then rows of type −1 at ``pad_positions[:k]``
    pad the trajectory to ``num_particles``. Attributes and diagnostics are kept; the attrs
    ``coordinate_offset`` (the frame's, scene = stored + offset) and ``num_padding`` are set.
    """
    pt = np.asarray(src["particle_type"][()])
    placed = lb.placed_rows(src)  # an emitter's scene: rows placed per frame (datagen.lagrangebench, emitters)
    rows = np.arange(lb.real_count(pt)) if placed is None else np.flatnonzero(placed.any(0))
    n = len(rows)
    k = int(num_particles) - n
    if k < 0:
        raise DatagenError(f"{src.name}: {n} particles, more than num_particles_max = {num_particles}")
    parked = None
    if placed is not None:
        placed = placed[:, rows]
        parked = ~placed
        spots = np.flatnonzero(parked.any(0))
        if len(pad_positions) < k + len(spots):
            raise DatagenError(f"{src.name}: {len(spots)} emitter rows to park need {k + len(spots)} padding "
                               f"positions, got {len(pad_positions)} (datagen.lagrangebench.padding_count)")
        park_at = np.zeros((n, src["position"].shape[2]), np.float32)
        park_at[spots] = np.asarray(pad_positions[k:k + len(spots)], np.float32)
        first = placed.argmax(0)  # the frame each row is placed in
    arrays = {}
    for key in ARRAYS:
        a = np.asarray(src[key][()], np.float32)[:, rows]
        if key == "position":
            a = lb.shift_positions(a, shift)
        if parked is not None:  # parked rows: at their spot, at rest, with the α they are placed with
            fill = {"position": np.broadcast_to(park_at[None], a.shape), "velocity": np.zeros_like(a),
                    "alpha": np.broadcast_to(a[first, np.arange(n)][None], a.shape)}[key]
            a = np.where(parked[..., None], fill, a).astype(np.float32)
        if k:
            fill = np.zeros((a.shape[0], k, a.shape[2]), np.float32)
            if key == "position":
                fill[:] = np.asarray(pad_positions[:k], np.float32)[None]
            a = np.concatenate([a, fill], axis=1)
        arrays[key] = a
    ptype = np.concatenate([pt[rows].astype(np.int32), np.full(k, lb.PAD_TYPE, np.int32)])
    for key in src:  # the optional per-frame fields travel too (real rows; padding rows 0)
        ds = src[key]
        if key in ARRAYS or key in ("particle_type", "status") or not isinstance(ds, h5py.Dataset) or ds.ndim < 2:
            continue
        if key == "frame_particle_type":  # per-frame types: −1 on parked and padding rows
            a = np.asarray(ds[()], np.int8)[:, rows]
            arrays[key] = np.concatenate([a, np.full((a.shape[0], k), lb.PAD_TYPE, np.int8)], axis=1)
            continue
        a = np.asarray(ds[()], np.float32)[:, rows]
        if parked is not None:
            a = np.where(parked.reshape(parked.shape + (1,) * (a.ndim - 2)), np.float32(0), a)
        if k:
            a = np.concatenate([a, np.zeros((a.shape[0], k) + a.shape[2:], np.float32)], axis=1)
        arrays[key] = a
    diag = {key: src["diagnostics"][key][()] for key in src["diagnostics"]} if "diagnostics" in src else None
    attrs = {key: src.attrs[key] for key in src.attrs}
    attrs["coordinate_offset"] = np.asarray(offset, np.float64)
    attrs["num_padding"] = int(k)
    attrs = dict(sorted(attrs.items()))  # one attribute order whatever the source (files identical byte for byte)
    status = src["status"][()].decode() if "status" in src else str(attrs.get("status", "ok"))
    dattrs = {path: dict(ds.attrs) for path, ds in _datasets(src)}  # units and other dataset attributes travel too
    return write_scene(parent, name, arrays, ptype, attrs, diag, status=status, dataset_attrs=dattrs)


def _plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _group_names(f: h5py.File) -> list[str]:
    return sorted(k for k in f.keys() if isinstance(f[k], h5py.Group))


class _Moments:
    """Streaming per-column mean and std in float64 (sum, sum of squares, count)."""

    def __init__(self, width: int):
        self.s = np.zeros(width)
        self.s2 = np.zeros(width)
        self.n = 0

    def add(self, x: np.ndarray):
        x = np.asarray(x, np.float64).reshape(-1, self.s.shape[0])
        self.s += x.sum(0)
        self.s2 += (x * x).sum(0)
        self.n += x.shape[0]

    def result(self, floor_zero=True):
        if self.n == 0:
            return [0.0] * len(self.s), [1.0] * len(self.s)
        m = self.s / self.n
        var = np.maximum(self.s2 / self.n - m * m, 0.0)
        sd = np.sqrt(var)
        if floor_zero:
            sd = np.where(sd > 1e-12 * np.maximum(np.abs(m), 1.0), sd, 1.0)
        return [float(x) for x in m], [float(x) for x in sd]


def compute_metadata(root: Path, base: dict, files: dict | None = None) -> dict:
    """Statistics of the training split plus counts of every split, merged into ``base``.

    vel = x[t+1] − x[t] (minimum image on periodic axes, period ``bounds[:, 1] − bounds[:, 0]``)
    and acc = vel[t+1] − vel[t] over stored frames (unit step, as LagrangeBench), fluid
    particles only; α statistics over fluid particles of every frame. ``files`` maps a split to the
    file to read instead of ``root/<split>.h5`` (a merge reads its temporary files).
    """
    root = Path(root)
    dim, K = int(base["dim"]), int(base["num_phases"])
    pnames = base["param_names"]
    periodic = [bool(p) for p in base.get("periodic_boundary_conditions") or [False] * dim]
    bounds = base["bounds"]
    vel, acc, al, ar = _Moments(dim), _Moments(dim), _Moments(K), _Moments(K)
    par = _Moments(len(pnames))
    counts, lengths, nmax, held = {}, {}, 0, 0
    for split in SPLITS:
        p = Path((files or {}).get(split) or root / f"{split}.h5")
        counts[split], lengths[split] = 0, 0
        if not p.is_file():
            continue
        with h5py.File(p, "r") as f:
            for name in _group_names(f):
                g = f[name]
                T, N, _ = g["position"].shape
                counts[split] += 1
                lengths[split] = max(lengths[split], int(T))
                nmax = max(nmax, int(N))
                if split == "test":
                    held += int(_plain(g.attrs.get("held_out", 0)))
                if split != "train":
                    continue
                fl = np.asarray(g["particle_type"][()]) == 0
                x = np.asarray(g["position"][()], np.float64)[:, fl]
                v = lb.minimum_image(x[1:] - x[:-1], periodic, bounds)
                a = np.asarray(g["alpha"][()], np.float64)[:, fl]
                placed = lb.placed_rows(g)
                if placed is None:
                    vel.add(v)
                    acc.add(v[1:] - v[:-1])
                    al.add(a)
                    ar.add(a[1:] - a[:-1])
                else:  # an emitter's rows count from the frame they are placed in
                    pl = placed[:, fl]
                    both = pl[1:] & pl[:-1]
                    vel.add(v[both])
                    acc.add((v[1:] - v[:-1])[both[1:] & both[:-1]])
                    al.add(a[pl])
                    ar.add((a[1:] - a[:-1])[both])
                par.add(np.asarray([float(_plain(g.attrs[k])) for k in pnames]))
    meta = dict(base)
    meta["vel_mean"], meta["vel_std"] = vel.result()
    meta["acc_mean"], meta["acc_std"] = acc.result()
    meta["alpha_mean"], meta["alpha_std"] = al.result()
    meta["alpha_rate_std"] = ar.result()[1]
    meta["param_mean"], meta["param_std"] = par.result()
    for split in SPLITS:
        meta[f"sequence_length_{split}"] = lengths[split]
        meta[f"num_trajs_{split}"] = counts[split]
    meta["num_particles_max"] = nmax
    meta["num_trajs_held_out"] = held
    return meta


def read_metadata(root: Path) -> dict:
    p = Path(root) / "metadata.json"
    if not p.is_file():
        raise DatagenError(f"{root}: not a dataset (no metadata.json)")
    try:
        m = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise DatagenError(f"{p}: cannot read ({e})") from None
    if not isinstance(m, dict):
        raise DatagenError(f"{p}: not a JSON object")
    return m


REQUIRED_META = ("dim", "dt", "write_every", "bounds", "periodic_boundary_conditions", "default_connectivity_radius",
                 "vel_mean", "vel_std", "acc_mean", "acc_std", "sequence_length_train", "num_trajs_train",
                 "sequence_length_test", "num_trajs_test", "num_particles_max", "num_phases", "phase_names",
                 "param_names", "param_mean", "param_std", "alpha_mean", "alpha_std", "frame_dt")


V2_META = ("dx", "coordinate_offset", "padding", "layout_changes")


def _group_config(g: h5py.Group):
    """The resolved scene of a trajectory group (its ``config`` attr), or None when absent/unparsable."""
    import yaml

    text = g.attrs.get("config")
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    if not isinstance(text, str):
        return None
    try:
        sc = yaml.safe_load(text)
    except yaml.YAMLError:
        return None
    if isinstance(sc, dict) and isinstance(sc.get("scenes"), list) and sc["scenes"]:
        sc = sc["scenes"][0]
    return sc if isinstance(sc, dict) else None


def _close(a, b, rel=1e-9) -> bool:
    try:
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        return False
    return abs(a - b) <= rel * max(abs(a), abs(b), 1e-300)


def _config_disagreements(sc: dict, meta: dict) -> list[str]:
    """'key: metadata X, config Y' for every metadata number the group's scene fixes (dt, write_every,
    frame_dt, radius, dx, dim)."""
    from torchsph.schema import spacing, support_radius

    out = []
    dt, fdt, r = sc.get("dt"), sc.get("frame_dt"), sc.get("particle_radius")
    want = {"dim": sc.get("dim")}
    if isinstance(dt, (int, float)) and isinstance(fdt, (int, float)) and dt > 0:
        want.update(dt=dt, frame_dt=fdt, write_every=int(round(fdt / dt)))
    if isinstance(r, (int, float)) and r > 0:
        want.update(particle_radius=r, dx=spacing(r), spacing=spacing(r), support_radius=support_radius(r))
    for k, v in want.items():
        if k in meta and v is not None and not _close(meta[k], v):
            out.append(f"metadata {k} = {meta[k]!r} but its config gives {v!r}")
    return out


def validate_dataset(root, max_problems: int = 50) -> list[str]:
    """Every problem found in a dataset directory (empty list: valid).

    Beyond shapes, dtypes, finite values, Σα = 1, bounds, padding and statistics, it checks what
    LagrangeBench-style loaders rely on: every split present and not empty; its root holds exactly
    the groups ``00000`` … ``n−1`` and nothing else; every trajectory has the split's frame count
    (``sequence_length_<split>``, and the count its own config gives); the metadata's ``dt``,
    ``write_every``, ``frame_dt``, ``particle_radius``, ``dx`` and ``dim`` agree with every group's
    config, and the connectivity radius is off the lattice. A chunk that cannot be read is reported
    with its file, group and dataset, and the check goes on.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatagenError(f"{root}: no such directory")
    problems: list[str] = []
    meta = read_metadata(root)
    ctx = _check_metadata(root, meta, problems.append)
    if ctx is None:
        return problems
    unreadable_train: list[str] = []
    for split in SPLITS:
        if not _check_split(root, split, ctx, problems, max_problems, unreadable_train):
            return problems + ["(more problems not listed)"]
    if unreadable_train:
        return problems + [f"statistics not checked: train.h5 has unreadable trajectories "
                           f"({', '.join(unreadable_train[:3])})"]
    return _check_statistics(root, meta, problems)


@dataclass
class _Context:
    """What every group of a dataset is checked against (:func:`validate_dataset`)."""

    meta: dict
    v2: bool
    dim: int
    K: int
    bounds: np.ndarray
    tol: np.ndarray
    pnames: list
    n_frames: Callable


def _check_metadata(root: Path, meta: dict, bad) -> Optional[_Context]:
    """The checks of ``metadata.json`` (and of the manifest's ``complete``); None where the groups cannot
    be checked against it."""
    from torchsph.schema import n_frames as _n_frames

    missing = [k for k in REQUIRED_META if k not in meta]
    for k in missing:
        bad(f"metadata.json: missing key {k!r}")
    if missing:
        return None
    v2 = int(meta.get("version", 1)) >= lb.LAYOUT_VERSION
    if v2:
        missing = [k for k in V2_META if k not in meta]
        for k in missing:
            bad(f"metadata.json: missing key {k!r} (layout version {meta['version']})")
        if missing:
            return None
    _check_manifest(root, bad)
    dim, K = int(meta["dim"]), int(meta["num_phases"])
    bounds = np.asarray(meta["bounds"], np.float64)
    if bounds.shape != (dim, 2):
        bad(f"metadata.json: bounds has shape {bounds.shape}, expected ({dim}, 2)")
        return None
    if v2 and np.any(bounds[:, 0] != 0):
        bad(f"metadata.json: bounds[:, 0] = {bounds[:, 0].tolist()}, expected 0 (container frame)")
    if abs(float(meta["dt"]) * int(meta["write_every"]) - float(meta["frame_dt"])) > 1e-9 * float(meta["frame_dt"]):
        bad("metadata.json: dt × write_every != frame_dt")
    if "dx" in meta and "particle_radius" in meta and not _close(meta["dx"], 2 * float(meta["particle_radius"])):
        bad(f"metadata.json: dx = {meta['dx']!r} is not 2 × particle_radius = {2 * float(meta['particle_radius'])!r}")
    if "particle_radius" in meta:
        try:
            R = float(meta["default_connectivity_radius"])
            lb.check_connectivity_factor(R / float(meta["particle_radius"]), dim)
        except (DatagenError, TypeError, ValueError, ZeroDivisionError) as e:
            bad(f"metadata.json: default_connectivity_radius = {meta['default_connectivity_radius']!r}: {e}")
    tol = 1e-5 * (bounds[:, 1] - bounds[:, 0])
    return _Context(meta, v2, dim, K, bounds, tol, list(meta["param_names"]), _n_frames)


def _check_manifest(root: Path, bad):
    man = root / "manifest.json"
    if not man.is_file():
        return
    try:
        m = json.loads(man.read_text())
    except (OSError, ValueError) as e:
        bad(f"manifest.json: unreadable ({e})")
        return
    if isinstance(m, dict) and m.get("complete") is False:
        bad(f"manifest.json: the {m.get('kind', 'datagen')} run that writes this folder is unfinished "
            f"(complete: false); rerun it")


def _check_split(root: Path, split: str, ctx: _Context, problems: list, max_problems: int,
                 unreadable_train: list) -> bool:
    """The checks of one split file and its groups; False when ``max_problems`` is reached."""
    bad = problems.append
    p = root / f"{split}.h5"
    if not p.is_file():
        bad(f"{split}.h5 is missing (LagrangeBench loads train, valid and test)")
        return True
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        bad(f"{split}.h5: cannot open ({_first_line(e)})")
        if split == "train":
            unreadable_train.append("(file)")
        return True
    with f:
        names = _split_groups(f, split, bad)
        if names is None:
            return True
        T_split = ctx.meta.get(f"sequence_length_{split}")
        for name in names:
            if len(problems) >= max_problems:
                return False
            w = f"{split}.h5:{name}"
            g = f[name]
            broken = unreadable(g)
            for dsname, err in broken:
                bad(f"{w}/{dsname}: unreadable ({err})")
            if broken:
                if split == "train":
                    unreadable_train.append(name)
                continue
            _check_group(g, w, split, T_split, ctx, bad)
    return True


def _split_groups(f: h5py.File, split: str, bad) -> Optional[list]:
    """The trajectory groups of a split file (None: its root cannot be listed); flags other root keys and
    names that are not exactly ``00000`` … ``n−1``."""
    try:
        keys = sorted(f.keys())
    except Exception as e:  # noqa: BLE001 - a damaged root group
        bad(f"{split}.h5: cannot list the root group ({_first_line(e)})")
        return None
    names = []
    for k in keys:
        try:
            is_group = isinstance(f.get(k), h5py.Group)
        except Exception as e:  # noqa: BLE001
            bad(f"{split}.h5:{k}: unreadable object ({_first_line(e)})")
            continue
        if not is_group:
            bad(f"{split}.h5: root key {k!r} is not a trajectory group (loaders read every root key as one)")
            continue
        names.append(k)
    want = [f"{n:05d}" for n in range(len(names))]
    if names != want:
        odd = [n for n in names if n not in want] or names
        bad(f"{split}.h5: trajectory groups must be exactly {want[0] if want else '00000'} … "
            f"{want[-1] if want else ''} (contiguous from 00000); found {', '.join(odd[:3])}"
            + (" …" if len(odd) > 3 else ""))
    if not names:
        bad(f"{split}.h5: empty split (no trajectory; LagrangeBench cannot load it)")
    return names


def _check_statistics(root: Path, meta: dict, problems: list) -> list:
    """``problems`` plus every metadata statistic that the split files do not give."""
    bad = problems.append
    base = {k: meta[k] for k in meta if k not in STATS_KEYS}
    try:
        re = compute_metadata(root, base)
    except Exception as e:  # noqa: BLE001 - any damage not caught above
        return problems + [f"cannot recompute the statistics from train.h5 ({_first_line(e)})"]
    for k in STATS_KEYS + tuple(f"{a}_{s}" for s in SPLITS for a in ("num_trajs", "sequence_length")) + \
            ("num_particles_max",):
        if k not in meta:
            if k in ("alpha_rate_std", "num_trajs_valid", "sequence_length_valid"):
                continue
            bad(f"metadata.json: missing key {k!r}")
            continue
        want, got = np.asarray(re[k], np.float64), np.asarray(meta[k], np.float64)
        if want.shape != got.shape or not np.allclose(got, want, rtol=1e-5, atol=1e-12):
            bad(f"metadata.json: {k} = {meta[k]} but the split files give {re[k]}")
    return problems


def _check_group(g, w: str, split: str, T_split, ctx: _Context, bad):
    """The checks of one readable trajectory group (:func:`validate_dataset`)."""
    miss = [k for k in ARRAYS + ("particle_type",) if k not in g]
    if miss:
        bad(f"{w}: missing datasets {', '.join(miss)}")
        return
    x, v, a, pt = g["position"], g["velocity"], g["alpha"], g["particle_type"]
    if x.ndim != 3 or x.shape[2] != ctx.dim:
        bad(f"{w}: position shape {x.shape}, expected (T, N, {ctx.dim})")
        return
    T, N, _ = x.shape
    if T_split is not None and T != int(T_split):
        bad(f"{w}: {T} frames, but the split's sequence_length_{split} is {T_split}")
    _check_group_config(g, w, T, ctx, bad)
    layout = _check_group_layout(x, v, a, pt, w, ctx, bad)
    if layout is None or x.shape != v.shape or a.shape[:2] != (T, N):
        return
    _check_group_values(x, v, a, w, *layout, ctx, bad, placed=lb.placed_rows(g))
    amiss = [k for k in ctx.pnames + ["held_out", "config"] if k not in g.attrs]
    if amiss:
        bad(f"{w}: missing attrs {', '.join(amiss)}")
    if split != "test" and int(_plain(g.attrs.get("held_out", 0))):
        bad(f"{w}: a held-out trajectory outside the test split")


def _check_group_config(g, w: str, T: int, ctx: _Context, bad):
    """The group's config attr: present, giving its frame count, agreeing with the metadata."""
    sc = _group_config(g)
    if sc is None:
        bad(f"{w}: no readable config attr (the resolved scene)")
        return
    try:
        want_T = ctx.n_frames(float(sc["t_end"]), float(sc["frame_dt"]))
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        bad(f"{w}: its config has no usable t_end/frame_dt")
    else:
        if T != want_T:
            bad(f"{w}: {T} frames, but its config (t_end {sc['t_end']}, frame_dt {sc['frame_dt']}) gives "
                f"{want_T}: a cut trajectory")
    for msg in _config_disagreements(sc, ctx.meta):
        bad(f"{w}: {msg}")


def _check_group_layout(x, v, a, pt, w: str, ctx: _Context, bad):
    """Shapes, dtypes and particle types of a group; (particle types, real count, fluid mask), or None
    where the values cannot be checked."""
    T, N, _ = x.shape
    dim, K = ctx.dim, ctx.K
    if v.shape != (T, N, dim):
        bad(f"{w}: velocity shape {v.shape}, expected {(T, N, dim)}")
    if a.shape != (T, N, K):
        bad(f"{w}: alpha shape {a.shape}, expected {(T, N, K)}")
    if pt.shape != (N,):
        bad(f"{w}: particle_type shape {pt.shape}, expected ({N},)")
        return None
    for k, ds in (("position", x), ("velocity", v), ("alpha", a)):
        if ds.dtype != np.float32:
            bad(f"{w}: {k} dtype {ds.dtype}, expected float32")
    if not np.issubdtype(pt.dtype, np.integer):
        bad(f"{w}: particle_type dtype {pt.dtype}, expected an integer type")
    ptv = np.asarray(pt[()])
    try:
        nreal = lb.real_count(ptv)
    except DatagenError as e:
        bad(f"{w}: {e}")
        return None
    if not np.isin(ptv[:nreal], (0, 1, 2)).all():
        bad(f"{w}: particle_type holds values other than 0, 1, 2 (and trailing -1 padding)")
    if ctx.v2 and N != int(ctx.meta["num_particles_max"]):
        bad(f"{w}: {N} particles (padding included), but num_particles_max is {ctx.meta['num_particles_max']}")
    fl = ptv == 0
    if not fl.any():
        bad(f"{w}: no fluid particle")
    return ptv, nreal, fl


def _check_group_values(x, v, a, w: str, ptv, nreal: int, fl, ctx: _Context, bad, placed=None):
    """Finite values, Σα = 1 and α in [0, 1] on fluid particles, positions within bounds, padding rows."""
    N = x.shape[1]
    X, V, A = x[()], v[()], a[()]
    for k, arr in (("position", X), ("velocity", V), ("alpha", A)):
        if not np.isfinite(arr).all():
            bad(f"{w}: {k} has non-finite values")
    Af = A[:, fl].astype(np.float64)
    if Af.size:
        err = np.abs(Af.sum(-1) - 1.0).max()
        if err > 1e-4:
            bad(f"{w}: sum of alpha over phases deviates from 1 by {err:.3g} on fluid particles")
        if Af.min() < -1e-6 or Af.max() > 1 + 1e-6:
            bad(f"{w}: alpha outside [0, 1] (min {Af.min():.3g}, max {Af.max():.3g})")
    Xr = X[:, :nreal]
    out = (Xr < ctx.bounds[:, 0] - ctx.tol) | (Xr > ctx.bounds[:, 1] + ctx.tol)
    if placed is not None and placed.shape == X.shape[:2]:  # an emitter's rows before they are placed sit outside
        out &= placed[:, :nreal, None]
    if np.isfinite(Xr).all() and out.any():
        t, n, d = np.argwhere(out)[0]
        bad(f"{w}: particle {n} at frame {t} lies outside bounds on axis {d} ({Xr[t, n, d]:.6g})")
    if ctx.v2 and nreal < N:
        try:
            want = lb.padding_positions(N - nreal, ctx.bounds, ctx.meta["periodic_boundary_conditions"],
                                        float(ctx.meta["default_connectivity_radius"])).astype(np.float32)
        except DatagenError as e:
            bad(f"{w}: {N - nreal} padding rows: {e}")
        else:
            if not np.array_equal(X[:, nreal:], np.broadcast_to(want, X[:, nreal:].shape)):
                bad(f"{w}: padding rows are not at the padding positions of metadata.json")


def dataset_summary(root) -> dict:
    """Counts, frames, particles, mixtures and parameter ranges per split (for ``datagen info``)."""
    root = Path(root)
    meta = read_metadata(root)
    K = int(meta["num_phases"])
    pnames = list(meta["param_names"])
    out = {"meta": meta, "splits": {}}
    timing = {}
    try:  # the solver's wall time per frame lives in the manifest (issue 10 item 6)
        timing = json.loads((root / "manifest.json").read_text()).get("timing") or {}
    except (OSError, ValueError, AttributeError):
        pass
    for split in SPLITS:
        p = root / f"{split}.h5"
        rows = []
        if p.is_file():
            with h5py.File(p, "r") as f:
                for name in _group_names(f):
                    g = f[name]
                    T, N, _ = g["position"].shape
                    pt = np.asarray(g["particle_type"][()])
                    a0 = g.attrs.get("alpha_init_mean")
                    if a0 is None:
                        a0 = np.asarray(g["alpha"][0], np.float64)[pt == 0].mean(0)
                    rows.append({
                        "name": name, "T": int(T), "N": lb.real_count(pt), "fluid": int((pt == 0).sum()),
                        "padding": int(N) - lb.real_count(pt),
                        "alpha": [float(x) for x in np.asarray(a0).reshape(-1)[:K]],
                        "held_out": int(_plain(g.attrs.get("held_out", 0))),
                        "family": str(_plain(g.attrs.get("family", ""))),
                        "params": {k: float(_plain(g.attrs[k])) for k in pnames if k in g.attrs},
                        "s_per_frame": _seconds(timing.get(split, {}).get(name),
                                                g.attrs.get("solver_s_per_frame")),
                    })
        out["splits"][split] = rows
    return out


def _seconds(*candidates) -> float:
    """The first of ``candidates`` that is a number (the manifest's figure, else an old file's attr), or NaN."""
    for c in candidates:
        try:
            if c is not None:
                return float(_plain(c))
        except (TypeError, ValueError):
            pass
    return math.nan
