"""Writing a trajectory frame by frame in SWMR mode (the protocol of :mod:`torchsph.io`), refusing a frame the
disk cannot take before any of it is written."""
from __future__ import annotations

import errno
import os
import shutil
import warnings
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import h5py
import numpy as np

from ..schema import REQUIRED_FIELDS
from .layout import (FrameDataset, SceneInfo, as_numpy, create_diagnostic, create_scene_group, frame_datasets,
                     open_retrying, root_attributes, set_attrs, status_bytes, units_context)
from .restart import RESTART_GROUP, append_restart, create_restart, truncate_restart

__all__ = ["SceneInfo", "TrajectoryWriter"]

_SPACE_MARGIN = 1 << 18  # bytes kept free for the metadata HDF5 writes at close


class TrajectoryWriter:
    """Writes a trajectory file frame by frame, crash-safely (:mod:`torchsph.io`).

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
        optional_fields: extra per-frame fields: names from ``OPTIONAL_FIELDS``, or a mapping
            name -> per-particle trailing shape (tuple of ints) or name -> :class:`~torchsph.io.layout.FrameDataset`
            (shape, dtype, dataset attributes) for others.
        compression: h5py compression filter (``"gzip"``, ``"lzf"`` or None).
        compression_opts: filter level (gzip: 0..9).
        root_attrs: further root attributes (the discretisation: ``particle_radius``, ``spacing``,
            ``support_radius``, ``V0``; :func:`torchsph.schema.discretisation_attrs`).
        dataset_attrs: attributes of the datasets by their path in a scene group (``diagnostics/<name>`` for a
            diagnostic), over the declared ones (:data:`~torchsph.io.layout.DATASET_ATTRS`: every dataset gets
            its SI ``units``, for the scene's ``viscosity_units`` attribute).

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
        optional_fields: Iterable[str] | Mapping[str, tuple[int, ...] | FrameDataset] = (),
        compression: str | None = "gzip",
        compression_opts: int | None = 4,
        root_attrs: Mapping[str, Any] | None = None,
        dataset_attrs: Mapping[str, Mapping[str, Any]] | None = None,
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
        self._datasets = frame_datasets(fields, optional_fields)
        self._frames = [0] * len(self.scenes)
        self._final_attrs: list[dict] = [{} for _ in self.scenes]
        self._stopped = [False] * len(self.scenes)
        self._status = ["running"] * len(self.scenes)
        self._diag_keys: list[str] | None = None
        self._num_particles: list[int] = []
        self._closed = False
        self._dataset_attrs = dict(dataset_attrs or {})
        self._compression = (compression, compression_opts if compression == "gzip" else None)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.path, "w", libver="latest")
        root = root_attributes(dim=self.dim, dt=dt, frame_dt=frame_dt, method=method, config_yaml=config_yaml,
                               seed=seed, extra=root_attrs)
        for key, value in root.items():
            self._file.attrs[key] = value
        opts = compression_opts if compression == "gzip" else None
        for info in self.scenes:
            g = create_scene_group(self._file, info, self._datasets, self.dim, compression, opts,
                                   extra_attrs=self._dataset_attrs)
            self._num_particles.append(int(g["particle_type"].shape[0]))
        self._file.flush()

    @classmethod
    def append(cls, path: str | os.PathLike, frames: int, root_attrs: Mapping[str, Any] | None = None,
               fields: Iterable[str] = REQUIRED_FIELDS) -> "TrajectoryWriter":
        """Go on writing a closed (or repaired) trajectory after its first ``frames`` frames (a resume,
        :mod:`torchsph.restart`): every per-frame dataset (scene fields, diagnostics, restart data) is cut to
        ``frames`` rows, the statuses become ``running``, ``root_attrs`` are updated (the new ``config``), and
        SWMR mode is switched on; :meth:`write_frame` then appends frame ``frames``, ``frames + 1``, ...

        Raises:
            ValueError: one line, if the file is still marked open by a killed writer (``torchsph repair`` it)
                or is not a trajectory this writer can extend.
        """
        self = cls.__new__(cls)
        self.path = Path(path)
        try:
            f = h5py.File(self.path, "r+", libver="latest")
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot open it for writing ({' '.join(str(exc).split())[:120]}); a file "
                             f"left by a killed run needs `torchsph repair {self.path}` first") from None
        self._file = f
        names = sorted(k for k in f if isinstance(f[k], h5py.Group))
        self.dim = int(f.attrs["dim"])
        self.scenes = []
        self._num_particles = []
        for name in names:
            g = f[name]
            pt = np.asarray(g["particle_type"][()])
            self.scenes.append(SceneInfo(name=name, particle_type=pt, num_phases=int(g.attrs.get("num_phases", 0))))
            self._num_particles.append(int(pt.shape[0]))
        g0 = f[names[0]]
        n0 = self._num_particles[0]
        self._datasets = {k: FrameDataset(k, tuple(ds.shape[2:]), ds.dtype) for k, ds in g0.items()
                          if isinstance(ds, h5py.Dataset) and ds.ndim >= 2 and ds.shape[1] == n0}
        self._diag_keys = list(g0["diagnostics"].keys())
        if "time" not in self._diag_keys:
            raise ValueError(f"{self.path}: scene {names[0]} has no diagnostics/time")
        for name in names:
            g = f[name]
            for ds in list(g.values()) + list(g["diagnostics"].values()):
                if isinstance(ds, h5py.Dataset) and ds.ndim >= 1 and ds.shape[0] > frames and ds.name.rsplit("/", 1)[-1] \
                        not in ("particle_type", "status"):
                    ds.resize(frames, axis=0)
            g["status"][()] = status_bytes("running")
            g.attrs["status"] = "running"
            truncate_restart(g, frames)
        set_attrs(f, dict(root_attrs or {}))
        self._frames = [int(frames)] * len(self.scenes)
        self._final_attrs = [{} for _ in self.scenes]
        self._stopped = [False] * len(self.scenes)
        self._status = ["running"] * len(self.scenes)
        self._closed = False
        ds = f[names[0]]["diagnostics"]["time"]
        self._compression = (ds.compression, ds.compression_opts)
        f.flush()
        f.swmr_mode = True
        return self

    # ----------------------------------------------------------------------------- writing
    def write_frame(
        self,
        frames: Sequence[Mapping[str, np.ndarray] | None],
        diagnostics: Sequence[Mapping[str, float | np.ndarray] | None],
        restart: tuple[Mapping[str, np.ndarray], Mapping[str, Any]] | None = None,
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
            restart: per scene ``(arrays, host)``, the frame's restart snapshot (:mod:`torchsph.io.restart`),
                written with the frame's data; the first frame's fixes the datasets. None: no restart data.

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
        if restart is not None and len(restart) != len(self.scenes):
            raise ValueError(f"expected restart data of {len(self.scenes)} scenes, got {len(restart)}")
        if self._diag_keys is None:
            self._create_diagnostics(diagnostics)
            for info, snap in zip(self.scenes, restart or ()):
                create_restart(self._file[info.name], snap[0], *self._compression)
            self._file.swmr_mode = True  # from here on: no new objects or attributes
        if restart is not None and any(RESTART_GROUP not in self._file[i.name] for i in self.scenes):
            raise ValueError("restart data from a later frame on: the first frame fixes the restart datasets")
        rows = self._validated_rows(frames, diagnostics)  # a bad frame writes nothing
        check_space(self.path, rows)
        self._append_data(rows)
        for i, (info, snap) in enumerate(zip(self.scenes, restart or ())):
            if rows[i] is not None:
                append_restart(self._file[info.name], self._frames[i], *snap)
        self._file.flush()
        self._advance_frame_counters(rows)
        self._file.flush()

    def _create_diagnostics(self, diagnostics: Sequence[Mapping[str, Any] | None]) -> None:
        """The diagnostic datasets of every scene, from the keys and shapes of the first frame."""
        self._diag_keys = diagnostic_keys(diagnostics)
        for info, tails in zip(self.scenes, diagnostic_tails(self.scenes, diagnostics, self._diag_keys)):
            g = self._file[info.name]["diagnostics"]
            ctx = units_context(info.attrs, self.dim)
            for k, tail in tails.items():
                create_diagnostic(g, k, tail, ctx, self._dataset_attrs.get(f"diagnostics/{k}"))

    def _validated_rows(self, frames, diagnostics) -> list:
        """Per scene: None (stopped) or (field arrays, diagnostic arrays), checked against the shapes."""
        rows = []
        for i, (info, fr, dg) in enumerate(zip(self.scenes, frames, diagnostics)):
            if fr is None:
                rows.append(None)
                continue
            data = validated_fields(info, fr, self._datasets, self._num_particles[i], self.dim)
            diag = validated_diagnostics(info, dg, self._file[info.name]["diagnostics"], self._diag_keys)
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

    # ----------------------------------------------------------------------------- status and closing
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
        self._file[info.name]["status"][()] = status_bytes(status)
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
        write_final_attrs(self.path, [info.name for info in self.scenes], self._status, self._frames,
                          self._final_attrs)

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


# ================================================================================ the parts of a frame
def diagnostic_keys(diagnostics: Sequence[Mapping[str, Any] | None]) -> list[str]:
    """The diagnostic names of the first frame, in first-seen order over the scenes.

    Raises:
        ValueError: no ``time``.
    """
    keys: list[str] = []
    for d in diagnostics:
        if d is None:
            continue
        for k in d:
            if k not in keys:
                keys.append(k)
    if "time" not in keys:
        raise ValueError("diagnostics must hold 'time' (the frame's simulated time, s)")
    return keys


def diagnostic_tails(scenes: Sequence[SceneInfo], diagnostics: Sequence[Mapping[str, Any] | None],
                     keys: Sequence[str]) -> list[dict[str, tuple]]:
    """Per scene, the trailing shape of each diagnostic; a scene without a value takes another scene's shape
    (``phase_volume``: its own phase count)."""
    out = []
    for info, dg in zip(scenes, diagnostics):
        tails = {}
        for k in keys:
            value = dg.get(k) if dg is not None else None
            if value is None:  # take the shape from another scene
                value = next(d[k] for d in diagnostics if d is not None and k in d)
                if k == "phase_volume":
                    value = np.zeros(int(info.num_phases))
            tails[k] = as_numpy(value).shape
        out.append(tails)
    return out


def validated_fields(info: SceneInfo, frame: Mapping[str, Any], datasets: Mapping[str, FrameDataset], n: int,
                     dim: int) -> dict[str, np.ndarray]:
    """A scene's per-frame arrays, cast to their datasets' dtypes.

    Raises:
        ValueError: a missing field or a wrong shape.
    """
    data = {}
    for name, spec in datasets.items():
        if name not in frame:
            raise ValueError(f"scene {info.name}: frame lacks field {name!r}")
        arr = as_numpy(frame[name]).astype(spec.dtype, copy=False)
        want = (n,) + spec.trailing(dim, info.num_phases)
        if arr.shape != want:
            raise ValueError(f"scene {info.name}: field {name!r} has shape {arr.shape}, expected {want}")
        data[name] = arr
    return data


def validated_diagnostics(info: SceneInfo, dg: Mapping[str, Any] | None, dgroup: h5py.Group,
                          keys: Sequence[str]) -> dict[str, np.ndarray]:
    """A scene's diagnostics of a frame as float64 arrays.

    Raises:
        ValueError: no ``time``, a key the first frame did not have, or a wrong shape.
    """
    if dg is None or "time" not in dg:
        raise ValueError(f"scene {info.name}: diagnostics lack 'time'")
    diag = {}
    for k, value in dg.items():
        if k not in keys:
            raise ValueError(f"scene {info.name}: diagnostic {k!r} was not in the first frame "
                             f"(known: {', '.join(keys)})")
        arr = np.asarray(as_numpy(value), dtype=np.float64)
        if arr.shape != dgroup[k].shape[1:]:
            raise ValueError(f"scene {info.name}: diagnostic {k!r} has shape {arr.shape}, "
                             f"expected {dgroup[k].shape[1:]}")
        diag[k] = arr
    return diag


def check_space(path: Path, rows) -> None:
    """Refuse a frame the disk cannot take, before HDF5 writes any of it: a library that runs out of
    space mid-write can crash and leave a file that opens in no mode; refusing first keeps every
    finished frame readable (OSError ENOSPC, which the run loop turns into a clean stop)."""
    need = sum(a.nbytes for row in rows if row is not None for a in row[0].values())
    free = _free_bytes(path)
    if free < 2 * need + _SPACE_MARGIN:
        raise OSError(errno.ENOSPC, f"no space left on device for the next frame of {path} "
                      f"({free / 1e6:.1f} MB free, {need / 1e6:.1f} MB needed)")


def _free_bytes(path: Path) -> int:
    """Free bytes on the file system of ``path`` (a function of its own so tests can inject a full disk)."""
    return shutil.disk_usage(Path(path).parent).free


def write_final_attrs(path: Path, names: Sequence[str], status: Sequence[str], frames: Sequence[int],
                      final_attrs: Sequence[Mapping[str, Any]]) -> None:
    """After the SWMR writer closed: each scene's group attributes ``status``, ``num_frames`` and its final ones.

    A concurrent reader (swmr=True) holds a file lock that blocks this; retry for a while, then warn and leave
    the attrs as they are (the status dataset and diagnostics/time are complete)."""
    f = open_retrying(lambda: h5py.File(path, "r+", libver="latest"), tries=30, wait=0.05)
    if f is None:
        warnings.warn(
            f"{path}: a reader keeps the file locked; group attrs 'status' and "
            "'num_frames' were not updated (the 'status' datasets are)",
            RuntimeWarning,
            stacklevel=3,
        )
        return
    with f:
        for name, st, t, attrs in zip(names, status, frames, final_attrs):
            g = f[name]
            g.attrs["status"] = st
            g.attrs["num_frames"] = t
            set_attrs(g, attrs)
