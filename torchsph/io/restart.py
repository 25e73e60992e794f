"""The restart data of a trajectory file: a ``restart/`` subgroup in every scene group, one row per frame
(docs/trajectory_format.md).

``torchsph run CONFIG --resume FILE`` goes on from the last finished frame of a file
(:mod:`torchsph.restart`); what it needs is written with every frame, in the file's own SWMR protocol
(phase 1 of a frame, before the ``diagnostics/time`` rows that count it). In scene group ``G``:

* ``G/restart/<name>`` — (T, *shape) per-frame datasets, one per tensor of the snapshot
  (:func:`torchsph.restart.snapshot`: the scene's rows of the fluid state and pressure warm starts, its
  entries of the failure records, of the stability monitor's running sums and of the adaptive dt's
  memory), each **at the dtype of its tensor** (float64 for a float64 run), extendible along T, one
  chunk per frame;
* ``G/restart/host`` — (T,) fixed-length bytes: JSON of the batch's host-side state (time, step
  counters, the dt controller's memory, the emitters' layers, the pair matrices' widths), the same in
  every scene group.

The readers of scene groups read datasets only and pass over the subgroup; ``repair`` copies it as it is
(dtypes kept), cut to the finished frames.
"""
from __future__ import annotations

import json
from typing import Any, Mapping

import h5py
import numpy as np

from ..units import viscosity_unit

__all__ = ["RESTART_GROUP", "RESTART_VERSION", "HOST_BYTES", "create_restart", "append_restart", "restart_frames",
           "read_restart", "truncate_restart", "copy_restart"]

RESTART_GROUP = "restart"
RESTART_VERSION = 1
HOST_BYTES = 16384  # the fixed length of a ``restart/host`` row (JSON of the host state)


def _json(host: Mapping[str, Any]) -> bytes:
    raw = json.dumps(host, allow_nan=True, sort_keys=True).encode()  # floats round-trip exactly (repr)
    if len(raw) > HOST_BYTES:
        raise ValueError(f"restart host state is {len(raw)} bytes, more than {HOST_BYTES}")
    return raw


#: The SI unit of each restart dataset (the ``units`` attribute, as every dataset of a file has one;
#: torchsph.io.layout.DATASET_UNITS). 2D scenes are per unit depth: ``{d}`` is filled with the dimension and
#: ``{depth}`` with "/m" in 2D ("" in 3D). ``fail_value``/``fail_bound`` are in the unit of the criterion named
#: by ``fail_code`` (torchsph.stability), so they say so.
RESTART_UNITS = {
    "x": "m", "v_phase": "m/s", "alpha": "1", "C": "1", "pressure": "Pa", "pressure_div": "Pa",
    "alive": "1", "fail_code": "1", "fail_value": "of the criterion fail_code names", "fail_bound":
    "of the criterion fail_code names", "fail_time": "s",
    "monitor.steps_t": "1", "monitor.sum_mean_vol": "1", "monitor.max_vol": "1", "monitor.capped": "1",
    "monitor.energy_ratio": "1", "monitor.max_trace": "1", "monitor.x_u": "m", "monitor.M": "kg{depth}",
    "monitor.E0": "J{depth}", "monitor.E_scale": "J{depth}", "monitor.E_floor": "J{depth}",
    "monitor.P": "kg m/s{depth}", "monitor.W": "J{depth}", "monitor.W_in": "J{depth}",
    "monitor.W_in_scale": "J{depth}", "monitor.speed_bound": "m/s", "monitor.alpha_min": "1",
    "monitor.alpha_max": "1", "dt.max_accel": "m/s^2", "dt.iterations": "1", "dt.viscosity": "{viscosity}",
    "host": "",
}


def _restart_units(name: str, dim: int | None, viscosity: str) -> str:
    u = RESTART_UNITS.get(name, "1")
    return u.replace("{depth}", "/m" if dim == 2 else "").replace("{viscosity}", viscosity)


def create_restart(parent: h5py.Group, arrays: Mapping[str, np.ndarray], compression: str | None = "gzip",
                   compression_opts: int | None = 4) -> h5py.Group:
    """The empty ``restart/`` subgroup of a scene group for snapshots like ``arrays`` (before SWMR mode: at the
    first frame)."""
    g = parent.create_group(RESTART_GROUP)
    g.attrs["version"] = RESTART_VERSION
    dim = int(np.asarray(arrays["x"]).shape[-1]) if "x" in arrays else None
    vu = parent.attrs.get("viscosity_units", "dynamic")
    visc = viscosity_unit(vu.decode() if isinstance(vu, bytes) else str(vu))
    for name, arr in arrays.items():
        arr = np.asarray(arr)
        chunks = (1,) + tuple(max(int(n), 1) for n in arr.shape)
        ds = g.create_dataset(name, shape=(0,) + arr.shape, maxshape=(None,) + arr.shape, chunks=chunks,
                              dtype=arr.dtype, compression=compression if arr.size > 16 else None,
                              compression_opts=compression_opts if compression == "gzip" and arr.size > 16 else None)
        ds.attrs["units"] = _restart_units(name, dim, visc)
    g.create_dataset("host", shape=(0,), maxshape=(None,), chunks=(16,), dtype=f"S{HOST_BYTES}").attrs["units"] = ""
    return g


def append_restart(parent: h5py.Group, t: int, arrays: Mapping[str, np.ndarray], host: Mapping[str, Any]) -> None:
    """Row ``t`` of every restart dataset of a scene group.

    Raises:
        ValueError: a snapshot whose names, shapes or dtypes differ from the group's.
    """
    g = parent[RESTART_GROUP]
    names = set(g) - {"host"}
    if set(arrays) != names:
        raise ValueError(f"restart snapshot has {sorted(arrays)}, the file {sorted(names)}")
    for name, arr in arrays.items():
        ds = g[name]
        arr = np.asarray(arr)
        if arr.shape != ds.shape[1:] or arr.dtype != ds.dtype:
            raise ValueError(f"restart/{name}: {arr.dtype}{arr.shape}, the file holds {ds.dtype}{ds.shape[1:]}")
        ds.resize(t + 1, axis=0)
        ds[t] = arr
    ds = g["host"]
    ds.resize(t + 1, axis=0)
    ds[t] = np.bytes_(_json(host))


def restart_frames(parent: h5py.Group) -> int:
    """Frames of a scene group with restart data (0 when it has none)."""
    if RESTART_GROUP not in parent:
        return 0
    ds = parent[RESTART_GROUP]["host"]
    if parent.file.swmr_mode:
        ds.refresh()
    return int(ds.shape[0])


def read_restart(parent: h5py.Group, frame: int) -> tuple[dict[str, np.ndarray], dict]:
    """A scene group's snapshot of ``frame``: arrays by name (their stored dtypes) and the host state."""
    g = parent[RESTART_GROUP]
    arrays = {name: np.asarray(ds[frame]) for name, ds in g.items() if name != "host"}
    host = json.loads(bytes(g["host"][frame]).rstrip(b"\0").decode())
    return arrays, host


def truncate_restart(parent: h5py.Group, frames: int) -> None:
    """Cut every restart dataset of a scene group to ``frames`` rows (a resume after a crash mid-frame)."""
    if RESTART_GROUP in parent:
        for ds in parent[RESTART_GROUP].values():
            if ds.shape[0] > frames:
                ds.resize(frames, axis=0)


def copy_restart(src: h5py.Group, dst: h5py.Group, frames: int) -> None:
    """Scene group ``src``'s restart subgroup into ``dst`` as it is (dtypes, chunks, filters), cut to ``frames``
    rows."""
    if RESTART_GROUP not in src:
        return
    g = dst.create_group(RESTART_GROUP)
    for k, v in src[RESTART_GROUP].attrs.items():
        g.attrs[k] = v
    for name, ds in src[RESTART_GROUP].items():
        n = min(int(ds.shape[0]), frames)
        out = g.create_dataset(name, shape=(n,) + ds.shape[1:], maxshape=(None,) + ds.shape[1:], chunks=ds.chunks,
                               dtype=ds.dtype, compression=ds.compression, compression_opts=ds.compression_opts)
        for k, v in ds.attrs.items():  # units
            out.attrs[k] = v
        if n:
            out[...] = ds[:n]

