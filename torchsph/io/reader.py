"""Reading trajectory files: lazily (:func:`open_trajectory`, also while a writer appends or after a crash)
or into memory (:func:`read_trajectory`)."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np

from ..schema import REQUIRED_FIELDS
from .layout import FIELD_SHAPES, FORMAT, VERSION, open_retrying

__all__ = ["open_trajectory", "scene_names", "num_frames", "scene_status", "select_scenes", "SceneData",
           "Trajectory", "read_trajectory"]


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
        f = open_retrying(lambda: h5py.File(p, "r", swmr=True), tries=20)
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
        dataset_attrs: the attributes of every dataset (``units``, ...), by path in the group
            (``position``, ``diagnostics/time``, ...).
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
    dataset_attrs: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "particle_type":
            return self.particle_type
        return self.fields[key]

    @property
    def time(self) -> np.ndarray:
        """(T,) simulated time of each frame (s)."""
        return self.diagnostics["time"]

    def particle_type_at(self, frame: int) -> np.ndarray:
        """(N,) particle types in ``frame``: ``particle_type``, with −1 (padding: NaN positions) on the rows of an
        emitter's slots not placed yet where the scene has an emitter (``frame_particle_type``)."""
        ft = self.fields.get("frame_particle_type")
        return self.particle_type if ft is None else np.asarray(ft[frame], np.int32)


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
    dsattrs: dict[str, dict[str, Any]] = {}
    for key, ds in g.items():
        if isinstance(ds, h5py.Dataset):
            dsattrs[key] = {k: _attr_value(v) for k, v in ds.attrs.items()}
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
            dsattrs[f"diagnostics/{key}"] = {k: _attr_value(v) for k, v in ds.attrs.items()}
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
        dataset_attrs=dsattrs,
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
