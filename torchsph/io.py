"""Trajectory files: the HDF5 written by ``torchsph run`` (schema of DESIGN.md §5, fields and
diagnostics declared in :mod:`torchsph.schema`).

Layout::

    /                       attrs: format, version, dim, dt, frame_dt, method, config, torchsph_version,
                                   seed, particle_radius, spacing, support_radius, V0
    /00000/                 attrs: the scene's parameters (torchsph.schema.scene_attributes), num_phases,
                                   num_particles, status, num_frames
        position  (T,N,D)   float32, mixture-particle positions
        velocity  (T,N,D)   float32, mixture velocity
        alpha     (T,N,K)   float32, phase fractions
        particle_type (N,)  int32, 0 fluid, 1 static wall, 2 moving wall
        conformation (T,N,D,D), viscosity (T,N), drag (T,N), volume_ratio (T,N)   optional
        status    ()        fixed-length bytes, written in place (see below)
        diagnostics/time (T,), mean_volume_error (T,), ..., phase_volume (T,K)
    /00001/ ...

Crash safety (SWMR). The file is created with ``libver="latest"``; every group and dataset is
created (extendible along the frame axis, one chunk per frame) before ``swmr_mode`` is switched on
at the first frame, and each frame is appended by resize + write + ``flush()``: all data of every
scene first, then the ``diagnostics/time`` datasets, so ``len(diagnostics/time)`` is the
authoritative frame count (every frame it counts has all of its data on disk). Attributes are not
changed while in SWMR mode: the live status of a scene is the scalar byte-string dataset
``status``, overwritten in place; ``close()`` reopens the file without SWMR and copies ``status``,
``num_frames`` and any final attributes into the group attributes. A crashed run reads with status
"running" and ``num_frames = 0`` in the attrs; readers use the dataset and ``diagnostics/time``.
How this was verified is in ``docs/trajectory_format.md``.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import h5py
import numpy as np

from .schema import DIAGNOSTICS, FIELDS, OPTIONAL_FIELDS, REQUIRED_FIELDS

FORMAT = "torchsph-trajectory"
VERSION = 1

#: Per-frame fields with their per-particle trailing shapes (:data:`torchsph.schema.FIELDS`).
FIELD_SHAPES: dict[str, tuple[str, ...]] = FIELDS
STANDARD_DIAGNOSTICS = tuple(DIAGNOSTICS)
PARTICLE_TYPES = {"fluid": 0, "static_wall": 1, "moving_wall": 2}
_STATUS_BYTES = 256


def _torchsph_version() -> str:
    try:
        import torchsph

        version = getattr(torchsph, "__version__", None)
        if version:
            return str(version)
    except Exception:  # pragma: no cover - torchsph is importable whenever this module is
        pass
    try:
        from importlib.metadata import version as _version

        return _version("torchsph")
    except Exception:
        return "0.1.0"


@dataclass
class SceneInfo:
    """What the writer needs to know about one scene before the first frame.

    Args:
        name: group name, ``"00000"``, ``"00001"``, ...
        particle_type: (N,) int, 0 fluid, 1 static wall, 2 moving wall.
        num_phases: K, the number of phases (trailing size of ``alpha``).
        attrs: scene parameters. Scalars, strings and small lists become HDF5 attributes;
            nested dicts are flattened with dotted keys (``material.C_d0``); the whole dict
            is also stored as the JSON string attribute ``params_json`` (unless ``params_json`` is
            false: the solver's own files keep every parameter in the ``config`` attribute instead).
    """

    name: str
    particle_type: np.ndarray
    num_phases: int
    attrs: dict = field(default_factory=dict)
    params_json: bool = True


def _flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _to_attr(value: Any) -> Any | None:
    """A value HDF5 can hold as an attribute, or None to skip it (None, ragged lists...)."""
    if value is None:
        return None
    if hasattr(value, "detach") and hasattr(value, "cpu"):  # torch tensor
        value = _numpy(value)
        value = value.item() if value.ndim == 0 else value
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, float, str, np.integer, np.floating)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            arr = np.asarray(value)
        except ValueError:
            return json.dumps(value, default=str)
        if arr.dtype.kind in "biuf":
            return arr
        if arr.dtype.kind == "U":
            return [str(v) for v in arr.ravel()] if arr.ndim == 1 else json.dumps(value, default=str)
        return json.dumps(value, default=str)
    return str(value)


def _json_default(value: Any) -> Any:
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return _numpy(value).tolist()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    return str(value)


class TrajectoryWriter:
    """Writes a trajectory file frame by frame, crash-safely (module docstring).

    Args:
        path: output ``.h5`` path (overwritten).
        dim: D, spatial dimension (1, 2 or 3).
        dt: time step (s); a float, or a string such as ``"cfl"``.
        frame_dt: output interval (s).
        method: solver name (``ours``, ``imm``, ``dfsph_ev``, ``dfsph_iv``).
        config_yaml: the resolved configuration as YAML text (root attr ``config``).
        seed: random seed of the run.
        scenes: one ``SceneInfo`` per scene, in batch order.
        fields: per-frame fields every frame must hold.
        optional_fields: extra per-frame fields: names from ``OPTIONAL_FIELDS``, or a
            mapping name -> per-particle trailing shape (tuple of ints) for others.
        compression: h5py compression filter (``"gzip"``, ``"lzf"`` or None).
        compression_opts: filter level (gzip: 0..9).
        root_attrs: further root attributes (the discretisation: ``particle_radius``, ``spacing``,
            ``support_radius``, ``V0``; :func:`torchsph.schema.discretisation_attrs`).

    Example::

        with TrajectoryWriter("out.h5", dim=2, dt=1e-3, frame_dt=1e-2, method="ours",
                              config_yaml=text, seed=0, scenes=infos) as w:
            w.write_frame([{"position": x, "velocity": v, "alpha": a}, ...],
                          [{"time": t, "kinetic_energy": e, ...}, ...])
            w.set_status(0, "ok")
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        dim: int,
        dt: float | str,
        frame_dt: float,
        method: str,
        config_yaml: str,
        seed: int,
        scenes: Sequence[SceneInfo],
        fields: Iterable[str] = REQUIRED_FIELDS,
        optional_fields: Iterable[str] | Mapping[str, tuple[int, ...]] = (),
        compression: str | None = "gzip",
        compression_opts: int | None = 4,
        root_attrs: Mapping[str, Any] | None = None,
    ) -> None:
        if dim not in (1, 2, 3):
            raise ValueError(f"dim must be 1, 2 or 3, got {dim}")
        if not scenes:
            raise ValueError("a trajectory needs at least one scene")
        names = [s.name for s in scenes]
        if len(set(names)) != len(names):
            raise ValueError(f"scene names must be unique, got {names}")
        self.path = Path(path)
        self.dim = int(dim)
        self.scenes = list(scenes)
        self._compression = compression
        self._compression_opts = compression_opts if compression == "gzip" else None
        self._field_shapes = _field_shapes(fields, optional_fields)
        self._frames = [0] * len(self.scenes)
        self._final_attrs: list[dict] = [{} for _ in self.scenes]
        self._stopped = [False] * len(self.scenes)
        self._status = ["running"] * len(self.scenes)
        self._diag_keys: list[str] | None = None
        self._num_particles: list[int] = []
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.path, "w", libver="latest")
        root = {"format": FORMAT, "version": VERSION, "dim": self.dim, "dt": dt, "frame_dt": float(frame_dt),
                "method": str(method), "config": str(config_yaml), "torchsph_version": _torchsph_version(),
                "seed": int(seed), **(root_attrs or {})}
        for key, value in root.items():
            self._file.attrs[key] = value
        for info in self.scenes:
            self._create_scene(info)
        self._file.flush()

    # ----------------------------------------------------------------------------- set-up
    def _trailing(self, name: str, info: SceneInfo) -> tuple[int, ...]:
        sizes = {"D": self.dim, "K": int(info.num_phases)}
        return tuple(sizes[s] if isinstance(s, str) else int(s) for s in self._field_shapes[name])

    def _create_scene(self, info: SceneInfo) -> None:
        ptype = _numpy(info.particle_type)
        if ptype.ndim != 1:
            raise ValueError(f"scene {info.name}: particle_type must be (N,), got {ptype.shape}")
        bad = np.setdiff1d(np.unique(ptype), list(PARTICLE_TYPES.values()))
        if bad.size:
            raise ValueError(
                f"scene {info.name}: particle_type values must be 0, 1 or 2, got {bad.tolist()}"
            )
        self._num_particles.append(int(ptype.shape[0]))
        n = ptype.shape[0]
        g = self._file.create_group(info.name)
        for key, value in _flatten(info.attrs).items():
            attr = _to_attr(value)
            if attr is not None:
                g.attrs[key] = attr
        if info.params_json:
            g.attrs["params_json"] = json.dumps(info.attrs, default=_json_default)
        g.attrs["num_phases"] = int(info.num_phases)
        g.attrs["num_particles"] = int(n)
        g.attrs["status"] = "running"
        g.attrs["num_frames"] = 0
        g.create_dataset("particle_type", data=ptype.astype(np.int32))
        status = g.create_dataset("status", shape=(), dtype=f"S{_STATUS_BYTES}")
        status[()] = b"running"
        for name in self._field_shapes:
            _field_dataset(g, name, (0, n) + self._trailing(name, info), self._compression, self._compression_opts)
        g.create_group("diagnostics")

    def _create_diagnostics(self, diagnostics: Sequence[Mapping[str, Any]]) -> None:
        keys: list[str] = []
        for d in diagnostics:
            if d is None:
                continue
            for k in d:
                if k not in keys:
                    keys.append(k)
        if "time" not in keys:
            raise ValueError("diagnostics must hold 'time' (the frame's simulated time, s)")
        self._diag_keys = keys
        for i, info in enumerate(self.scenes):
            g = self._file[info.name]["diagnostics"]
            for k in keys:
                value = diagnostics[i].get(k) if diagnostics[i] is not None else None
                if value is None:  # take the shape from another scene
                    value = next(d[k] for d in diagnostics if d is not None and k in d)
                    if k == "phase_volume":
                        value = np.zeros(int(info.num_phases))
                tail = _numpy(value).shape
                g.create_dataset(
                    k,
                    shape=(0,) + tail,
                    maxshape=(None,) + tail,
                    chunks=(64,) + tail,
                    dtype=np.float64,
                )

    # ----------------------------------------------------------------------------- writing
    def write_frame(
        self,
        frames: Sequence[Mapping[str, np.ndarray] | None],
        diagnostics: Sequence[Mapping[str, float | np.ndarray] | None],
    ) -> None:
        """Append one frame to every scene.

        Args:
            frames: one dict per scene (batch order) with the fields: ``position (N,D)``,
                ``velocity (N,D)``, ``alpha (N,K)`` and the optional fields given at
                construction (``conformation (N,D,D)``, ``viscosity (N,)``, ...). Arrays
                may be numpy or CPU/CUDA torch tensors. ``None`` for a scene that stopped
                (e.g. went unstable): it gets no more frames.
            diagnostics: one dict per scene: ``time`` (s) is required; the keys of the
                first frame fix the diagnostic datasets (scalars -> (T,), arrays of shape
                S -> (T, *S)). A later frame may omit a key (written as NaN) but not add one.

        Raises:
            ValueError: wrong number of scenes, missing field, or wrong shape.
        """
        if self._closed:
            raise ValueError("write_frame on a closed TrajectoryWriter")
        if len(frames) != len(self.scenes) or len(diagnostics) != len(self.scenes):
            raise ValueError(
                f"expected {len(self.scenes)} scenes, got {len(frames)} frames and "
                f"{len(diagnostics)} diagnostics"
            )
        for i, fr in enumerate(frames):
            if fr is None:
                self._stopped[i] = True
            elif self._stopped[i]:
                raise ValueError(f"scene {self.scenes[i].name} was stopped; it takes no frames")
        if self._diag_keys is None:
            self._create_diagnostics(diagnostics)
            self._file.swmr_mode = True  # from here on: no new objects or attributes
        rows = self._validated_rows(frames, diagnostics)  # a bad frame writes nothing
        self._check_space(rows)
        self._append_data(rows)
        self._file.flush()
        self._advance_frame_counters(rows)
        self._file.flush()

    def _check_space(self, rows) -> None:
        """Refuse a frame the disk cannot take, before HDF5 writes any of it: a library that runs out of
        space mid-write can crash and leave a file that opens in no mode; refusing first keeps every
        finished frame readable (OSError ENOSPC, which the run loop turns into a clean stop)."""
        need = sum(a.nbytes for row in rows if row is not None for a in row[0].values())
        free = _free_bytes(self.path)
        if free < 2 * need + _SPACE_MARGIN:
            raise OSError(errno.ENOSPC, f"no space left on device for the next frame of {self.path} "
                          f"({free / 1e6:.1f} MB free, {need / 1e6:.1f} MB needed)")

    def _validated_rows(self, frames, diagnostics) -> list:
        """Per scene: None (stopped) or (field arrays, diagnostic arrays), checked against the shapes."""
        rows = []
        for i, (info, fr, dg) in enumerate(zip(self.scenes, frames, diagnostics)):
            if fr is None:
                rows.append(None)
                continue
            n = self._num_particles[i]
            data = {}
            for name in self._field_shapes:
                if name not in fr:
                    raise ValueError(f"scene {info.name}: frame lacks field {name!r}")
                arr = _numpy(fr[name]).astype(np.float32, copy=False)
                want = (n,) + self._trailing(name, info)
                if arr.shape != want:
                    raise ValueError(
                        f"scene {info.name}: field {name!r} has shape {arr.shape}, expected {want}"
                    )
                data[name] = arr
            if dg is None or "time" not in dg:
                raise ValueError(f"scene {info.name}: diagnostics lack 'time'")
            diag = {}
            dgroup = self._file[info.name]["diagnostics"]
            for k, value in dg.items():
                if k not in self._diag_keys:
                    raise ValueError(
                        f"scene {info.name}: diagnostic {k!r} was not in the first frame "
                        f"(known: {', '.join(self._diag_keys)})"
                    )
                arr = np.asarray(_numpy(value), dtype=np.float64)
                if arr.shape != dgroup[k].shape[1:]:
                    raise ValueError(
                        f"scene {info.name}: diagnostic {k!r} has shape {arr.shape}, "
                        f"expected {dgroup[k].shape[1:]}"
                    )
                diag[k] = arr
            rows.append((data, diag))
        return rows

    def _append_data(self, rows) -> None:
        """Phase 1 of a frame: every field and every diagnostic but ``time``."""
        for i, (info, row) in enumerate(zip(self.scenes, rows)):
            if row is None:
                continue
            data, diag = row
            g = self._file[info.name]
            t = self._frames[i]
            for name, arr in data.items():
                ds = g[name]
                ds.resize(t + 1, axis=0)
                ds[t] = arr
            dgroup = g["diagnostics"]
            for k in self._diag_keys:
                if k == "time":
                    continue
                ds = dgroup[k]
                ds.resize(t + 1, axis=0)
                ds[t] = diag.get(k, np.full(ds.shape[1:], np.nan))

    def _advance_frame_counters(self, rows) -> None:
        """Phase 2 of a frame: ``diagnostics/time``, the authoritative frame count."""
        for i, (info, row) in enumerate(zip(self.scenes, rows)):
            if row is None:
                continue
            ds = self._file[info.name]["diagnostics"]["time"]
            t = self._frames[i]
            ds.resize(t + 1, axis=0)
            ds[t] = row[1]["time"]
            self._frames[i] = t + 1

    def set_status(self, scene_index: int, status: str) -> None:
        """Record why a scene stopped, or ``"ok"``; takes effect on disk at once.

        Args:
            scene_index: index into ``scenes``.
            status: ``"ok"``, or a one-line reason such as ``"unstable: NaN at t=0.31"``
                (at most 256 bytes are kept).
        """
        if self._closed:
            raise ValueError("set_status on a closed TrajectoryWriter")
        info = self.scenes[scene_index]
        self._status[scene_index] = str(status)
        raw = str(status).encode("utf-8")[:_STATUS_BYTES]
        self._file[info.name]["status"][()] = raw
        self._file.flush()

    def set_final_attrs(self, scene_index: int, attrs: Mapping[str, Any]) -> None:
        """Attributes of a scene known only at the end (e.g. its stability verdict figures); they
        are written by :meth:`close` (attributes are not changed in SWMR mode)."""
        self._final_attrs[scene_index].update(attrs)

    @property
    def num_frames(self) -> list[int]:
        """Frames written so far, per scene."""
        return list(self._frames)

    def close(self) -> None:
        """Flush, close, and copy ``status``/``num_frames`` into the group attributes.

        A scene still "running" at close becomes "ok".
        """
        if self._closed:
            return
        self._closed = True
        for i in range(len(self.scenes)):
            if self._status[i] == "running":
                self._status[i] = "ok"
                if self._file.id.valid:
                    self._file[self.scenes[i].name]["status"][()] = b"ok"
        self._file.close()
        # Out of SWMR mode now: attributes may be written safely. A concurrent reader
        # (swmr=True) holds a file lock that blocks this; retry for a while, then leave
        # the attrs as they are (the status dataset and diagnostics/time are complete).
        f = _open_retrying(lambda: h5py.File(self.path, "r+", libver="latest"), tries=30, wait=0.05)
        if f is None:
            warnings.warn(
                f"{self.path}: a reader keeps the file locked; group attrs 'status' and "
                "'num_frames' were not updated (the 'status' datasets are)",
                RuntimeWarning,
                stacklevel=2,
            )
            return
        with f:
            for i, info in enumerate(self.scenes):
                g = f[info.name]
                g.attrs["status"] = self._status[i]
                g.attrs["num_frames"] = self._frames[i]
                for key, value in self._final_attrs[i].items():
                    attr = _to_attr(value)
                    if attr is not None:
                        g.attrs[key] = attr

    def __enter__(self) -> "TrajectoryWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            for i in range(len(self.scenes)):
                if self._status[i] == "running" and not self._closed:
                    try:
                        self.set_status(i, f"error: {exc_type.__name__}: {exc}".splitlines()[0])
                    except Exception:
                        pass
        self.close()


_SPACE_MARGIN = 1 << 18  # bytes kept free for the metadata HDF5 writes at close


def _free_bytes(path: Path) -> int:
    """Free bytes on the file system of ``path`` (a function of its own so tests can inject a full disk)."""
    return shutil.disk_usage(Path(path).parent).free


def _field_dataset(g: h5py.Group, name: str, shape: tuple, compression="gzip", compression_opts=4, data=None):
    """A per-frame field dataset: float32, (T, N, ...), extendible along T, one chunk per frame — the
    one dataset layout of trajectory files, streamed (:class:`TrajectoryWriter`) or whole (:func:`write_scene`)."""
    n, tail = shape[1], tuple(shape[2:])
    return g.create_dataset(name, shape=shape, maxshape=(None, n) + tail, chunks=(1, max(n, 1)) + tail,
                            dtype=np.float32, data=data, compression=compression,
                            compression_opts=compression_opts if compression == "gzip" else None,
                            shuffle=compression is not None)


def write_scene(parent: h5py.Group, name: str, fields: Mapping[str, np.ndarray], particle_type: np.ndarray,
                attrs: Mapping[str, Any], diagnostics: Mapping[str, np.ndarray] | None = None,
                status: str = "ok") -> h5py.Group:
    """A whole trajectory group (all frames at once) in the layout :class:`TrajectoryWriter` streams:
    the fields of ``fields`` ((T, N, ...) arrays), ``particle_type``, the ``status`` dataset and attr,
    ``diagnostics/``, and ``attrs`` as given (already flat). Used to rewrite finished trajectories
    (datagen's dataset assembly)."""
    g = parent.create_group(name)
    T = None
    for key, arr in fields.items():
        arr = np.ascontiguousarray(arr, dtype=np.float32)
        T = arr.shape[0]
        _field_dataset(g, key, arr.shape, data=arr)
    g.create_dataset("particle_type", data=np.asarray(particle_type, dtype=np.int32))
    st = g.create_dataset("status", shape=(), dtype=f"S{_STATUS_BYTES}")
    st[()] = str(status).encode("utf-8")[:_STATUS_BYTES]
    d = g.create_group("diagnostics")
    for key, v in (diagnostics or {}).items():
        d.create_dataset(key, data=np.asarray(v, dtype=np.float64))
    for key, value in attrs.items():
        attr = _to_attr(value)
        if attr is not None:
            g.attrs[key] = attr
    g.attrs["status"] = str(status)
    if T is not None:
        g.attrs["num_frames"] = int(T)
    return g


def _field_shapes(fields, optional_fields) -> dict:
    """Trailing shapes of the required ``fields`` and the ``optional_fields`` (names of
    :data:`torchsph.schema.FIELDS`, or a mapping name -> shape for others)."""
    shapes = {name: FIELD_SHAPES.get(name, ()) for name in fields}
    if isinstance(optional_fields, Mapping):
        shapes.update({name: tuple(shape) for name, shape in optional_fields.items()})
        return shapes
    for name in optional_fields:
        if name not in FIELD_SHAPES:
            raise ValueError(f"unknown optional field {name!r}; known: {', '.join(OPTIONAL_FIELDS)} "
                             "(pass a mapping name -> trailing shape for others)")
        shapes[name] = FIELD_SHAPES[name]
    return shapes


def _open_retrying(opener, tries: int = 10, wait: float = 0.1):
    """Call ``opener`` until it does not fail on a file lock; None after ``tries``."""
    for attempt in range(tries):
        try:
            return opener()
        except BlockingIOError:
            time.sleep(wait * min(attempt + 1, 4))
        except OSError as exc:
            if "lock" not in str(exc):
                raise
            time.sleep(wait * min(attempt + 1, 4))
    return None


def _numpy(value: Any) -> np.ndarray:
    """numpy view of an array, a scalar or a torch tensor (any device)."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return value.detach().cpu().numpy()
    return np.asarray(value)


# ================================================================================ reading
def open_trajectory(path: str | os.PathLike) -> h5py.File:
    """Open a trajectory lazily (h5py handles), also while it is written or after a crash.

    The file is opened read-only with ``swmr=True``. Use ``num_frames(group)`` for a
    scene's frame count and ``scene_status(group)`` for its status; datasets may hold one
    frame more than ``num_frames`` after a crash mid-frame.

    Args:
        path: the ``.h5`` file.

    Returns:
        An open ``h5py.File`` (use as a context manager).

    Raises:
        ValueError: one line, if the file is missing, not HDF5 or not a torchsph trajectory.
    """
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a torchsph trajectory file")
    try:
        # retries while the writer briefly holds an exclusive lock (when it closes)
        f = _open_retrying(lambda: h5py.File(p, "r", swmr=True), tries=20)
        if f is None:
            raise ValueError(f"{p}: locked by another process (HDF5 file lock)")
    except OSError as exc:
        try:
            f = h5py.File(p, "r")
        except OSError:
            msg = str(exc).split("(")[-1].rstrip(")") if "(" in str(exc) else str(exc)
            raise ValueError(f"{p}: not a readable HDF5 file ({msg})") from None
    fmt = f.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    if fmt != FORMAT:
        f.close()
        found = "no 'format' attribute" if fmt is None else f"format={fmt!r}"
        raise ValueError(f"{p}: not a torchsph trajectory ({found}, expected {FORMAT!r})")
    version = int(f.attrs.get("version", -1))
    if version > VERSION:
        f.close()
        raise ValueError(f"{p}: trajectory version {version} is newer than supported ({VERSION})")
    return f


def scene_names(f: h5py.File) -> list[str]:
    """Scene group names of an open trajectory, sorted."""
    return sorted(k for k in f.keys() if isinstance(f[k], h5py.Group))


def num_frames(group: h5py.Group) -> int:
    """Finished frames of a scene: the length of ``diagnostics/time``.

    Every other per-frame dataset is at least this long.
    """
    d = group.get("diagnostics")
    if d is None or "time" not in d:
        return 0
    ds = d["time"]
    if group.file.swmr_mode:
        ds.refresh()
    return int(ds.shape[0])


def scene_status(group: h5py.Group) -> str:
    """A scene's status: the ``status`` dataset (live), else the attribute."""
    if "status" in group and isinstance(group["status"], h5py.Dataset):
        ds = group["status"]
        if group.file.swmr_mode:
            ds.refresh()
        raw = ds[()]
        return raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)
    value = group.attrs.get("status", "unknown")
    return value.decode() if isinstance(value, bytes) else str(value)


def _attr_value(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "OSU":
            return [v.decode() if isinstance(v, bytes) else str(v) for v in value.tolist()]
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def select_scenes(f: h5py.File, scene: int | str | Sequence[int | str] | None) -> list[str]:
    """Resolve ``scene`` (None = all, an index, a name, or a list of those) to group names.

    Raises:
        ValueError: naming the scenes the file has.
    """
    names = scene_names(f)
    if scene is None:
        return names
    wanted = [scene] if isinstance(scene, (int, str, np.integer)) else list(scene)
    out = []
    for s in wanted:
        if isinstance(s, (int, np.integer)) and not isinstance(s, bool):
            if not -len(names) <= int(s) < len(names):
                raise ValueError(f"scene index {s} out of range; the file has {len(names)} scenes")
            out.append(names[int(s)])
        elif str(s) in names:
            out.append(str(s))
        elif str(s).isdigit() and int(s) < len(names):
            out.append(names[int(s)])
        else:
            raise ValueError(f"no scene {s!r}; the file has: {', '.join(names)}")
    return out


@dataclass
class SceneData:
    """One scene read into memory.

    Attributes:
        name: group name.
        particle_type: (N,) int32.
        fields: per-frame arrays: ``position (T,N,D)``, ``velocity (T,N,D)``,
            ``alpha (T,N,K)`` and any optional ones present.
        diagnostics: ``time (T,)``, ... , ``phase_volume (T,K)``.
        attrs: the group attributes (scene parameters), ``params`` the parsed
            ``params_json``.
        status: ``"ok"``, ``"running"`` (still written, or crashed), or a reason.
        num_frames: T.
        extras: other datasets of the group that are not per frame, as stored.
    """

    name: str
    particle_type: np.ndarray
    fields: dict[str, np.ndarray]
    diagnostics: dict[str, np.ndarray]
    attrs: dict[str, Any]
    params: dict[str, Any]
    status: str
    num_frames: int
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "particle_type":
            return self.particle_type
        return self.fields[key]

    @property
    def time(self) -> np.ndarray:
        """(T,) simulated time of each frame (s)."""
        return self.diagnostics["time"]


@dataclass
class Trajectory:
    """A trajectory read into memory: root attributes and scenes by name."""

    attrs: dict[str, Any]
    scenes: dict[str, SceneData]

    @property
    def dim(self) -> int:
        return int(self.attrs["dim"])

    def __getitem__(self, name: str | int) -> SceneData:
        if isinstance(name, int):
            return list(self.scenes.values())[name]
        return self.scenes[name]


def _read_frames(ds: h5py.Dataset, t: int, frames: slice) -> np.ndarray:
    start, stop, step = frames.indices(t)
    if step > 0:
        return ds[start:stop:step] if stop > start else ds[0:0]
    return ds[:t][frames]


def _read_scene(g: h5py.Group, dim: int, frames: slice) -> SceneData:
    name = g.name.strip("/")
    if "particle_type" not in g:
        raise ValueError(f"scene {name}: missing dataset 'particle_type'")
    ptype = np.asarray(g["particle_type"][()], dtype=np.int32)
    n = ptype.shape[0]
    status = scene_status(g)  # before the frame count: a final status implies all frames
    t = num_frames(g)
    k = int(g.attrs.get("num_phases", 0)) or None
    fields: dict[str, np.ndarray] = {}
    extras: dict[str, np.ndarray] = {}
    for key, ds in g.items():
        if not isinstance(ds, h5py.Dataset) or key in ("particle_type", "status"):
            continue
        if g.file.swmr_mode:
            ds.refresh()
        if key not in FIELD_SHAPES and (ds.ndim < 2 or ds.shape[1] != n):
            extras[key] = ds[()]  # not per frame: kept as is
            continue
        if ds.ndim < 2 or ds.shape[1] != n or ds.shape[0] < t:
            raise ValueError(
                f"scene {name}: dataset {key!r} has shape {ds.shape}, expected ({t}, {n}, ...)"
            )
        expect = FIELD_SHAPES.get(key)
        if expect is not None:
            sizes = {"D": dim, "K": k if k is not None else ds.shape[-1]}
            want = tuple(sizes[s] for s in expect)
            if tuple(ds.shape[2:]) != want:
                raise ValueError(
                    f"scene {name}: dataset {key!r} has shape {ds.shape}, "
                    f"expected (T, {n}{''.join(', ' + str(w) for w in want)})"
                )
        fields[key] = _read_frames(ds, t, frames)
    for key in REQUIRED_FIELDS:
        if key not in fields:
            raise ValueError(f"scene {name}: missing dataset {key!r}")
    diagnostics: dict[str, np.ndarray] = {}
    if "diagnostics" in g:
        for key, ds in g["diagnostics"].items():
            if g.file.swmr_mode:
                ds.refresh()
            diagnostics[key] = _read_frames(ds, t, frames)
    attrs = {key: _attr_value(v) for key, v in g.attrs.items()}
    params = _scene_params(attrs)
    attrs["status"] = status
    attrs["num_frames"] = t
    return SceneData(
        name=name,
        particle_type=ptype,
        fields=fields,
        diagnostics=diagnostics,
        attrs=attrs,
        params=params,
        status=status,
        num_frames=len(range(t)[frames]),
        extras=extras,
    )


def _scene_params(attrs: dict) -> dict:
    """A scene's parameters: ``params_json``, else its resolved YAML ``config`` (the solver's files)."""
    try:
        if "params_json" in attrs:
            return json.loads(attrs["params_json"])
        if "config" in attrs:
            import yaml

            cfg = yaml.safe_load(attrs["config"])
            return cfg if isinstance(cfg, dict) else {}
    except (TypeError, ValueError, json.JSONDecodeError):
        pass
    except Exception:  # noqa: BLE001 - a malformed YAML attribute: no parameters, not a crash
        pass
    return {}


def read_trajectory(
    path: str | os.PathLike,
    scene: int | str | Sequence[int | str] | None = None,
    frames: slice | None = None,
) -> Trajectory:
    """Read a trajectory into numpy arrays (for lazy access use ``open_trajectory``).

    Works on files still being written and on files of crashed runs (finished frames only).

    Args:
        path: the ``.h5`` file.
        scene: None for all scenes, or an index, a name, or a list of those.
        frames: optional slice of frames to read (default: all finished frames).

    Returns:
        ``Trajectory`` with root ``attrs`` and ``scenes`` {name: SceneData}.

    Raises:
        ValueError: one line, for a missing file, a non-HDF5 file, a file that is not a
            torchsph trajectory, or datasets of the wrong shape.
    """
    frames = slice(None) if frames is None else frames
    with open_trajectory(path) as f:
        attrs = {key: _attr_value(v) for key, v in f.attrs.items()}
        for key in ("dim", "dt", "frame_dt", "method"):
            if key not in attrs:
                raise ValueError(f"{path}: trajectory lacks root attribute {key!r}")
        dim = int(attrs["dim"])
        scenes = {name: _read_scene(f[name], dim, frames) for name in select_scenes(f, scene)}
    return Trajectory(attrs=attrs, scenes=scenes)


def repair_trajectory(path: str | os.PathLike, out: str | os.PathLike | None = None, backup: bool = True) -> Path:
    """Rewrite a trajectory whose writer did not close it (killed by SIGKILL, power loss) into a file that
    plain ``h5py.File(path)`` opens: every finished frame (``diagnostics/time``) is copied, a status still
    ``running`` becomes ``interrupted (writer killed after k frames; repaired)``, and the group attributes
    ``status``/``num_frames`` are set. HDF5 leaves such a file marked "open for SWMR write", which only
    ``swmr=True`` readers (and h5clear) get past.

    Args:
        path: the trajectory.  out: where to write (default: in place, atomically).
        backup: in place, keep the original as ``<name>.unrepaired`` next to it.

    Returns:
        The repaired file's path.
    """
    src = Path(path)
    dst = Path(out) if out is not None else src
    if dst.exists() and dst != src:
        raise ValueError(f"{dst}: exists; choose a new --out")
    traj = read_trajectory(src)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.repair.tmp")
    try:
        with h5py.File(tmp, "w", libver="latest") as f:
            for key, value in traj.attrs.items():
                attr = _to_attr(value)
                if attr is not None:
                    f.attrs[key] = attr
            for name, sc in traj.scenes.items():
                status = sc.status
                if status == "running":
                    status = f"interrupted (writer killed after {sc.num_frames} frames; repaired)"
                attrs = {k: v for k, v in sc.attrs.items() if k not in ("status", "num_frames")}
                write_scene(f, name, sc.fields, sc.particle_type, attrs, sc.diagnostics, status=status)
        if dst == src and backup:
            os.replace(src, src.with_name(src.name + ".unrepaired"))
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return dst
