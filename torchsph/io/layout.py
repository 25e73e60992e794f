"""What a trajectory file holds and how its groups, datasets and attributes are made (the layout of
:mod:`torchsph.io`).

The one place where the datasets of a scene group are declared: both writers (the streaming
:class:`~torchsph.io.writer.TrajectoryWriter` and the whole-group :func:`write_scene`) create every
dataset and attribute through the functions below.

* A per-frame particle dataset, (T, N, *shape), is a :class:`FrameDataset`: its name, per-particle
  trailing shape, dtype and own attributes. The standard ones are :data:`torchsph.schema.FIELDS`
  (:data:`FRAME_DATASETS`); a writer takes further ones as ``optional_fields``.
* The attributes of every dataset of a group (``position``, ``particle_type``, ``status``,
  ``diagnostics/<name>``, ...) are :data:`DATASET_ATTRS`, by the dataset's path inside the group: its SI
  ``units`` (:func:`dataset_attrs` fills in those that depend on the scene: the viscosity reading, the
  dimension).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import h5py
import numpy as np

from ..schema import DIAGNOSTICS, FIELDS, OPTIONAL_FIELDS
from ..units import viscosity_unit

FORMAT = "torchsph-trajectory"
VERSION = 1

#: Per-frame fields with their per-particle trailing shapes (:data:`torchsph.schema.FIELDS`).
FIELD_SHAPES: dict[str, tuple[str, ...]] = FIELDS
PARTICLE_TYPES = {"fluid": 0, "static_wall": 1, "moving_wall": 2}
STATUS_BYTES = 256  # the fixed length of the ``status`` dataset


# ================================================================================ declarations
@dataclass(frozen=True)
class FrameDataset:
    """A per-frame particle dataset of a scene group: (T, N, *shape), extendible along T, one chunk per frame.

    Attributes:
        name: dataset name in the scene group.
        shape: per-particle trailing shape; ``"D"`` stands for the dimension, ``"K"`` for the phase count.
        dtype: stored dtype (frames are cast to it).
        attrs: attributes of the dataset (written when it is created, before SWMR mode).
    """

    name: str
    shape: tuple = ()
    dtype: Any = np.float32
    attrs: Mapping[str, Any] = field(default_factory=dict)

    def trailing(self, dim: int, num_phases: int) -> tuple[int, ...]:
        """The trailing shape in numbers, for a file of dimension ``dim`` with ``num_phases`` phases."""
        sizes = {"D": int(dim), "K": int(num_phases)}
        return tuple(sizes[s] if isinstance(s, str) else int(s) for s in self.shape)


#: The standard per-frame datasets (:data:`torchsph.schema.FIELDS`), and the per-frame particle types of a scene
#: with an emitter (−1 on the rows of its inactive slots: padding; :mod:`torchsph.emitter`).
FRAME_DATASETS: dict[str, FrameDataset] = {name: FrameDataset(name, tuple(shape)) for name, shape in FIELDS.items()}
FRAME_DATASETS["frame_particle_type"] = FrameDataset("frame_particle_type", (), np.int8)

#: The SI unit of each dataset of a scene group, by its path in the group: "1" for a dimensionless number (a
#: fraction, ratio, count, type code or index), "" for text. Templates filled in per scene (:func:`dataset_attrs`):
#: ``{viscosity}`` the scene's viscosity reading ("Pa s" or "m^2/s", ``material.viscosity_units``),
#: ``{volume}`` m^d, ``{energy}`` J in 3D and J/m (per unit depth) in 2D.
DATASET_UNITS: dict[str, str] = {
    "position": "m", "velocity": "m/s", "alpha": "1", "conformation": "1", "viscosity": "{viscosity}", "drag": "1",
    "volume_ratio": "1", "particle_type": "1", "status": "",
    "diagnostics/time": "s", "diagnostics/mean_volume_error": "1", "diagnostics/max_volume_error": "1",
    "diagnostics/pressure_iterations": "1", "diagnostics/divergence_iterations": "1",
    "diagnostics/pressure_capped_steps": "1", "diagnostics/alpha_guard_max": "1", "diagnostics/limited_fraction": "1",
    "diagnostics/conformation_clamps": "1", "diagnostics/viscosity_iterations": "1",
    "diagnostics/conformation_iterations": "1", "diagnostics/conformation_residual": "1",
    "diagnostics/fluid_particles": "1", "diagnostics/emitted_volume": "{volume}", "frame_particle_type": "1",
    "diagnostics/kinetic_energy": "{energy}", "diagnostics/max_speed": "m/s", "diagnostics/phase_volume": "{volume}",
    "diagnostics/dt": "s", "diagnostics/dt_min": "s", "diagnostics/dt_limit": "1",
}
assert set(DATASET_UNITS) >= set(FIELDS) | {f"diagnostics/{k}" for k in DIAGNOSTICS}

#: Attributes of the datasets of a scene group, by their path in the group (``position``, ``particle_type``,
#: ``status``, ``diagnostics/time``, ...), given to the dataset by every writer when it is created: its ``units``
#: (:data:`DATASET_UNITS`; templates filled in by :func:`dataset_attrs`).
DATASET_ATTRS: dict[str, Mapping[str, Any]] = {path: {"units": u} for path, u in DATASET_UNITS.items()}


@dataclass(frozen=True)
class UnitsContext:
    """What the units of a scene's datasets depend on: the dimension and the scene's viscosity reading."""

    dim: int | None = None
    viscosity_units: str = "dynamic"

    def fill(self, value: Any) -> Any | None:
        """A templated attribute value of :data:`DATASET_UNITS` for this scene (None: unknown without ``dim``)."""
        if not isinstance(value, str) or "{" not in value:
            return value
        if "{viscosity}" in value:
            return value.replace("{viscosity}", viscosity_unit(self.viscosity_units))
        if self.dim is None:
            return None
        return value.replace("{volume}", f"m^{self.dim}").replace(
            "{energy}", "J" if self.dim == 3 else f"J/m^{3 - self.dim}" if self.dim == 1 else "J/m")


def units_context(attrs: Mapping[str, Any] | None, dim: int | None) -> UnitsContext:
    """The :class:`UnitsContext` of a scene group with attributes ``attrs`` (``viscosity_units``, default dynamic)."""
    vu = (attrs or {}).get("viscosity_units", "dynamic")
    vu = vu.decode() if isinstance(vu, bytes) else str(vu)
    return UnitsContext(dim=None if dim is None else int(dim), viscosity_units=vu)


def dataset_attrs(path: str, context: UnitsContext | None = None, extra: Mapping[str, Any] | None = None) -> dict:
    """The attributes a dataset at ``path`` of a scene group is created with: :data:`DATASET_ATTRS` (templates
    filled in for ``context``), then ``extra`` (a writer's own, e.g. a source file's when a file is rewritten)."""
    ctx = context or UnitsContext()
    out = {}
    for k, v in DATASET_ATTRS.get(path, {}).items():
        v = ctx.fill(v)
        if v is not None:
            out[k] = v
    out.update(extra or {})
    return out


def frame_dataset(name: str) -> FrameDataset:
    """The declaration of the per-frame dataset ``name``: the standard one, else float32 with no trailing shape
    (the trailing shape of an undeclared dataset is taken from its data)."""
    return FRAME_DATASETS.get(name, FrameDataset(name))


def frame_datasets(fields: Iterable[str],
                   optional_fields: Iterable[str] | Mapping[str, tuple | FrameDataset]) -> dict[str, FrameDataset]:
    """The per-frame datasets of a writer: the required ``fields`` and the ``optional_fields`` (names of
    :data:`FRAME_DATASETS`, or a mapping name -> trailing shape, or name -> :class:`FrameDataset`, for others).

    Raises:
        ValueError: an optional field name that is not declared.
    """
    out = {name: frame_dataset(name) for name in fields}
    if isinstance(optional_fields, Mapping):
        for name, spec in optional_fields.items():
            out[name] = spec if isinstance(spec, FrameDataset) else FrameDataset(name, tuple(spec))
        return out
    for name in optional_fields:
        if name not in FRAME_DATASETS:
            raise ValueError(f"unknown optional field {name!r}; known: {', '.join(OPTIONAL_FIELDS)} "
                             "(pass a mapping name -> trailing shape for others)")
        out[name] = FRAME_DATASETS[name]
    return out


# ================================================================================ values as attributes
def as_numpy(value: Any) -> np.ndarray:
    """numpy view of an array, a scalar or a torch tensor (any device)."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return value.detach().cpu().numpy()
    return np.asarray(value)


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts flattened with dotted keys (``material.C_d0``)."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def to_attr(value: Any) -> Any | None:
    """A value HDF5 can hold as an attribute, or None to skip it (None, ragged lists...)."""
    if value is None:
        return None
    if hasattr(value, "detach") and hasattr(value, "cpu"):  # torch tensor
        value = as_numpy(value)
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


def json_default(value: Any) -> Any:
    """``json.dumps`` fallback for tensors, arrays and numpy scalars."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return as_numpy(value).tolist()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    return str(value)


def set_attrs(obj: h5py.HLObject, attrs: Mapping[str, Any]) -> None:
    """Write ``attrs`` (already flat) on a group or dataset, skipping values HDF5 cannot hold (:func:`to_attr`)."""
    for key, value in attrs.items():
        attr = to_attr(value)
        if attr is not None:
            obj.attrs[key] = attr


def torchsph_version() -> str:
    """The installed torchsph version (root attribute ``torchsph_version``)."""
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


def root_attributes(*, dim: int, dt: float | str, frame_dt: float, method: str, config_yaml: str, seed: int,
                    extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The root attributes of a trajectory file (stored as given)."""
    return {"format": FORMAT, "version": VERSION, "dim": int(dim), "dt": dt, "frame_dt": float(frame_dt),
            "method": str(method), "config": str(config_yaml), "torchsph_version": torchsph_version(),
            "seed": int(seed), **(extra or {})}


# ================================================================================ groups and datasets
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


def new_dataset(g: h5py.Group, name: str, attrs: Mapping[str, Any] | None = None,
                context: UnitsContext | None = None, **create) -> h5py.Dataset:
    """``g.create_dataset(name, **create)`` with the dataset's attributes (:func:`dataset_attrs`): its
    :data:`DATASET_ATTRS` entry (by its path in the scene group, templates filled in for ``context``) and
    ``attrs``."""
    ds = g.create_dataset(name, **create)
    path = f"diagnostics/{name}" if g.name.rsplit("/", 1)[-1] == "diagnostics" else name
    set_attrs(ds, dataset_attrs(path, context, attrs))
    return ds


def create_frame_dataset(g: h5py.Group, spec: FrameDataset, shape: tuple, compression="gzip", compression_opts=4,
                         data=None, context: UnitsContext | None = None,
                         attrs: Mapping[str, Any] | None = None) -> h5py.Dataset:
    """A per-frame dataset (:class:`FrameDataset`), (T, N, ...), extendible along T, one chunk per frame — the
    one dataset layout of trajectory files, streamed (:class:`TrajectoryWriter`) or whole (:func:`write_scene`).
    ``attrs`` go over the declaration's."""
    n, tail = shape[1], tuple(shape[2:])
    return new_dataset(g, spec.name, {**spec.attrs, **(attrs or {})}, context, shape=shape,
                       maxshape=(None, n) + tail, chunks=(1, max(n, 1)) + tail, dtype=spec.dtype, data=data,
                       compression=compression, compression_opts=compression_opts if compression == "gzip" else None,
                       shuffle=compression is not None)


def create_diagnostic(d: h5py.Group, name: str, tail: tuple, context: UnitsContext | None = None,
                      attrs: Mapping[str, Any] | None = None) -> h5py.Dataset:
    """An empty streamed diagnostic ``diagnostics/<name>``: float64 (T, *tail), extendible along T."""
    return new_dataset(d, name, attrs, context, shape=(0,) + tail, maxshape=(None,) + tail, chunks=(64,) + tail,
                       dtype=np.float64)


def create_status(g: h5py.Group, status: str, context: UnitsContext | None = None,
                  attrs: Mapping[str, Any] | None = None) -> h5py.Dataset:
    """The scalar fixed-length ``status`` dataset (the live status, overwritten in place)."""
    ds = new_dataset(g, "status", attrs, context, shape=(), dtype=f"S{STATUS_BYTES}")
    ds[()] = status_bytes(status)
    return ds


def status_bytes(status: str) -> bytes:
    """``status`` as the ``status`` dataset holds it (UTF-8, at most :data:`STATUS_BYTES`)."""
    return str(status).encode("utf-8")[:STATUS_BYTES]


def checked_particle_type(info: SceneInfo) -> np.ndarray:
    """A scene's (N,) particle types.

    Raises:
        ValueError: not (N,), or a value other than 0, 1, 2.
    """
    ptype = as_numpy(info.particle_type)
    if ptype.ndim != 1:
        raise ValueError(f"scene {info.name}: particle_type must be (N,), got {ptype.shape}")
    bad = np.setdiff1d(np.unique(ptype), list(PARTICLE_TYPES.values()))
    if bad.size:
        raise ValueError(f"scene {info.name}: particle_type values must be 0, 1 or 2, got {bad.tolist()}")
    return ptype


def create_scene_group(parent: h5py.Group, info: SceneInfo, datasets: Mapping[str, FrameDataset], dim: int,
                       compression: str | None, compression_opts: int | None,
                       extra_attrs: Mapping[str, Mapping[str, Any]] | None = None) -> h5py.Group:
    """A scene group ready for streaming: its attributes (status ``running``, 0 frames), ``particle_type``,
    the ``status`` dataset, an empty per-frame dataset per entry of ``datasets`` and an empty ``diagnostics``.
    Every dataset carries its :func:`dataset_attrs` (``extra_attrs``: further ones by path)."""
    ptype = checked_particle_type(info)
    n = ptype.shape[0]
    ctx = units_context(info.attrs, dim)
    extra = extra_attrs or {}
    g = parent.create_group(info.name)
    set_attrs(g, flatten(info.attrs))
    if info.params_json:
        g.attrs["params_json"] = json.dumps(info.attrs, default=json_default)
    g.attrs["num_phases"] = int(info.num_phases)
    g.attrs["num_particles"] = int(n)
    g.attrs["status"] = "running"
    g.attrs["num_frames"] = 0
    new_dataset(g, "particle_type", extra.get("particle_type"), ctx, data=ptype.astype(np.int32))
    create_status(g, "running", ctx, extra.get("status"))
    for spec in datasets.values():
        create_frame_dataset(g, spec, (0, n) + spec.trailing(dim, info.num_phases), compression, compression_opts,
                             context=ctx, attrs=extra.get(spec.name))
    g.create_group("diagnostics")
    return g


def write_scene(parent: h5py.Group, name: str, fields: Mapping[str, np.ndarray], particle_type: np.ndarray,
                attrs: Mapping[str, Any], diagnostics: Mapping[str, np.ndarray] | None = None,
                status: str = "ok", dataset_attrs: Mapping[str, Mapping[str, Any]] | None = None) -> h5py.Group:
    """A whole trajectory group (all frames at once) in the layout :class:`TrajectoryWriter` streams:
    the fields of ``fields`` ((T, N, ...) arrays), ``particle_type``, the ``status`` dataset and attr,
    ``diagnostics/``, and ``attrs`` as given (already flat). Every dataset carries its declared attributes
    (units for the scene's ``viscosity_units`` attribute and the positions' dimension), then those of
    ``dataset_attrs`` (by path in the group: a rewritten file keeps its source's). Used to rewrite finished
    trajectories (datagen's dataset assembly, ``torchsph repair``)."""
    g = parent.create_group(name)
    extra = dataset_attrs or {}
    pos = fields.get("position")
    ctx = units_context(attrs, np.shape(pos)[-1] if pos is not None and np.ndim(pos) == 3 else None)
    T = None
    for key, arr in fields.items():
        spec = frame_dataset(key)
        arr = np.ascontiguousarray(arr, dtype=spec.dtype)
        T = arr.shape[0]
        create_frame_dataset(g, spec, arr.shape, data=arr, context=ctx, attrs=extra.get(key))
    new_dataset(g, "particle_type", extra.get("particle_type"), ctx, data=np.asarray(particle_type, dtype=np.int32))
    create_status(g, status, ctx, extra.get("status"))
    d = g.create_group("diagnostics")
    for key, v in (diagnostics or {}).items():  # extendible, like the streamed ones (a resume appends rows)
        v = np.asarray(v, dtype=np.float64)
        new_dataset(d, key, extra.get(f"diagnostics/{key}"), ctx, data=v, maxshape=(None,) + v.shape[1:],
                    chunks=(64,) + v.shape[1:])
    set_attrs(g, attrs)
    g.attrs["status"] = str(status)
    if T is not None:
        g.attrs["num_frames"] = int(T)
    return g


def open_retrying(opener, tries: int = 10, wait: float = 0.1):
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
