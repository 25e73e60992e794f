"""ParaView-readable export of trajectories (``torchsph export OUT.h5 --vtk DIR``).

For each scene ``S`` the output directory gets ``S.pvd``, a VTK collection with one
timestep per frame, and ``S/S_FFFFF.vtp``, one XML PolyData file per frame: particles as
points and vertex cells, with point data

- ``velocity`` (3 components; 2D/1D padded with zeros), ``speed``,
- ``alpha`` (K components) and ``alpha_0`` ... ``alpha_{K-1}`` as scalars,
- ``particle_type`` (Int32: 0 fluid, 1 static wall, 2 moving wall),
- every other per-frame dataset of the scene: ``viscosity``, ``drag``, ``volume_ratio``
  (scalars), ``conformation`` (a 9-component tensor, padded to 3x3), ...

and field data ``TimeValue``. The rows of an emitter's slots not yet placed (``frame_particle_type`` −1:
padding) are left out of a frame. Arrays are written inline, base64-encoded binary by default
(``header_type="UInt64"``, header and data encoded as one stream, as VTK's own writer
does), or as ASCII.
"""

from __future__ import annotations

import base64
import os
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

from torchsph.io import num_frames, open_trajectory, select_scenes

_VTK_TYPES = {
    np.dtype(np.float32): "Float32",
    np.dtype(np.float64): "Float64",
    np.dtype(np.int32): "Int32",
    np.dtype(np.int64): "Int64",
    np.dtype(np.uint8): "UInt8",
}


def _data_array(name: str | None, values: np.ndarray, components: int, binary: bool) -> str:
    """One <DataArray> element; ``values`` is (n, components) or (n,)."""
    arr = np.ascontiguousarray(values)
    if arr.dtype not in _VTK_TYPES:
        arr = arr.astype(np.float32)
    vtk_type = _VTK_TYPES[arr.dtype]
    arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
    attrs = f'type="{vtk_type}"'
    if name is not None:
        attrs += f" Name={quoteattr(name)}"
    if components != 1:
        attrs += f' NumberOfComponents="{components}"'
    if binary:
        raw = arr.tobytes()
        payload = base64.b64encode(np.uint64(len(raw)).astype("<u8").tobytes() + raw).decode("ascii")
        return f'<DataArray {attrs} format="binary">{payload}</DataArray>'
    flat = arr.ravel()
    if arr.dtype.kind == "f":
        text = " ".join(f"{v:.9g}" for v in flat.tolist())
    else:
        text = " ".join(str(v) for v in flat.tolist())
    return f'<DataArray {attrs} format="ascii">{text}</DataArray>'


def _pad_vectors(x: np.ndarray) -> np.ndarray:
    """(N, D) -> (N, 3) with zeros for missing axes."""
    n, d = x.shape
    if d == 3:
        return x
    out = np.zeros((n, 3), dtype=x.dtype)
    out[:, :d] = x
    return out


def _pad_tensors(c: np.ndarray) -> np.ndarray:
    """(N, D, D) -> (N, 9), padded into 3x3 (row-major)."""
    n, d, _ = c.shape
    out = np.zeros((n, 3, 3), dtype=c.dtype)
    out[:, :d, :d] = c
    return out.reshape(n, 9)


def point_arrays(
    frame: dict[str, np.ndarray], particle_type: np.ndarray, dim: int
) -> list[tuple[str, np.ndarray, int]]:
    """The point-data arrays written for one frame of one scene.

    Args:
        frame: per-frame arrays of one frame: ``velocity (N,D)``, ``alpha (N,K)``, and any
            others (``(N,)``, ``(N,D)``, ``(N,D,D)`` or ``(N,...)``).
        particle_type: (N,) int.
        dim: D.

    Returns:
        (name, values (N, C) or (N,), C) triples, in file order.
    """
    out: list[tuple[str, np.ndarray, int]] = []
    for name, arr in frame.items():
        if name == "position":
            continue
        arr = np.asarray(arr, dtype=np.float32)
        tail = arr.shape[1:]
        if name == "velocity" or tail == (dim,) and name != "alpha":
            out.append((name, _pad_vectors(arr), 3))
            if name == "velocity":
                out.append(("speed", np.linalg.norm(arr, axis=1).astype(np.float32), 1))
        elif name == "alpha":
            k = tail[0]
            out.append(("alpha", arr, k))
            out.extend((f"alpha_{i}", arr[:, i], 1) for i in range(k))
        elif tail == (dim, dim):
            out.append((name, _pad_tensors(arr), 9))
        elif tail == ():
            out.append((name, arr, 1))
        else:
            flat = arr.reshape(len(arr), -1)
            out.append((name, flat, flat.shape[1]))
    out.append(("particle_type", np.asarray(particle_type, dtype=np.int32), 1))
    return out


def write_vtp(
    out: str | os.PathLike,
    position: np.ndarray,
    arrays: Sequence[tuple[str, np.ndarray, int]],
    *,
    time: float | None = None,
    binary: bool = True,
) -> Path:
    """Write one particle set as VTK XML PolyData (points + vertex cells).

    Args:
        out: ``.vtp`` path.
        position: (N, D) positions, D ≤ 3 (padded to 3).
        arrays: point data, (name, values (N,C) or (N,), C) triples.
        time: optional ``TimeValue`` field data (s).
        binary: base64 binary (default) or ASCII.

    Returns:
        The path written.
    """
    out = Path(out)
    x = _pad_vectors(np.asarray(position, dtype=np.float32))
    n = len(x)
    ids = np.arange(n, dtype=np.int64)
    scalars = next((a[0] for a in arrays if a[2] == 1), None)
    pd_attrs = ' Vectors="velocity"' if any(a[0] == "velocity" for a in arrays) else ""
    if scalars is not None:
        pd_attrs = f" Scalars={quoteattr(scalars)}" + pd_attrs
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">',
        "<PolyData>",
    ]
    if time is not None:
        lines.append('<FieldData>')
        lines.append(
            _data_array("TimeValue", np.array([time], np.float64), 1, binary).replace(
                "<DataArray ", '<DataArray NumberOfTuples="1" ', 1
            )
        )
        lines.append("</FieldData>")
    lines.append(
        f'<Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" '
        'NumberOfStrips="0" NumberOfPolys="0">'
    )
    lines.append(f"<PointData{pd_attrs}>")
    for name, values, comps in arrays:
        lines.append(_data_array(name, values, comps, binary))
    lines.append("</PointData>")
    lines.append("<Points>")
    lines.append(_data_array("Points", x, 3, binary))
    lines.append("</Points>")
    lines.append("<Verts>")
    lines.append(_data_array("connectivity", ids, 1, binary))
    lines.append(_data_array("offsets", ids + 1, 1, binary))
    lines.append("</Verts>")
    lines.append("</Piece>")
    lines.append("</PolyData>")
    lines.append("</VTKFile>")
    out.write_text("\n".join(lines) + "\n")
    return out


def write_pvd(out: str | os.PathLike, entries: Sequence[tuple[float, str]]) -> Path:
    """Write a ParaView collection: (time, relative file name) per timestep."""
    out = Path(out)
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
        "<Collection>",
    ]
    for t, name in entries:
        lines.append(f'<DataSet timestep="{float(t):.9g}" group="" part="0" file={quoteattr(name)}/>')
    lines += ["</Collection>", "</VTKFile>"]
    out.write_text("\n".join(lines) + "\n")
    return out


def export_vtk(
    path: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    scene: int | str | Sequence[int | str] | None = None,
    frames: slice | None = None,
    binary: bool = True,
) -> list[Path]:
    """Export a trajectory as ``.vtp`` files per frame plus a ``.pvd`` per scene.

    Args:
        path: trajectory ``.h5`` (finished frames of a running or crashed run are used).
        out_dir: output directory (created).
        scene: one scene (index or name), a list, or None for all.
        frames: optional slice of frames (e.g. ``slice(None, None, 10)``).
        binary: base64 binary arrays (default) or ASCII.

    Returns:
        Paths written: for each scene its ``.pvd`` first, then its ``.vtp`` files.

    Raises:
        ValueError: one line, for a file that is not a torchsph trajectory or an unknown
            scene.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    frames = slice(None) if frames is None else frames
    written: list[Path] = []
    with open_trajectory(path) as f:
        dim = int(f.attrs["dim"])
        for name in select_scenes(f, scene):
            g = f[name]
            t = num_frames(g)
            ptype = np.asarray(g["particle_type"][()], dtype=np.int32)
            times = g["diagnostics"]["time"][:t] if t else np.zeros(0)
            per_frame = [
                k
                for k, ds in g.items()
                if getattr(ds, "ndim", 0) >= 2 and k not in ("particle_type", "frame_particle_type")
                and ds.shape[1] == len(ptype)
            ]
            frame_types = g["frame_particle_type"] if "frame_particle_type" in g else None
            order = ["position", "velocity", "alpha"]
            per_frame = [k for k in order if k in per_frame] + sorted(
                k for k in per_frame if k not in order
            )
            sub = out_dir / name
            sub.mkdir(exist_ok=True)
            entries = []
            vtps = []
            for k in range(t)[frames]:
                frame = {key: g[key][k] for key in per_frame}
                types = ptype
                if frame_types is not None:  # an emitter's slots not placed yet (type −1) are left out
                    keep = np.asarray(frame_types[k]) != -1
                    frame = {key: v[keep] for key, v in frame.items()}
                    types = ptype[keep]
                fname = f"{name}_{k:05d}.vtp"
                vtps.append(
                    write_vtp(
                        sub / fname,
                        frame["position"],
                        point_arrays(frame, types, dim),
                        time=float(times[k]),
                        binary=binary,
                    )
                )
                entries.append((float(times[k]), f"{name}/{fname}"))
            written.append(write_pvd(out_dir / f"{name}.pvd", entries))
            written.extend(vtps)
    return written
