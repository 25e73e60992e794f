"""Repairing a trajectory whose writer was killed (SIGKILL, power loss) before it closed the file."""
from __future__ import annotations

import os
from pathlib import Path

import h5py

from .layout import set_attrs, write_scene
from .reader import open_trajectory, read_trajectory
from .restart import copy_restart

__all__ = ["repair_trajectory"]


def repair_trajectory(path: str | os.PathLike, out: str | os.PathLike | None = None, backup: bool = True) -> Path:
    """Rewrite a trajectory whose writer did not close it (killed by SIGKILL, power loss) into a file that
    plain ``h5py.File(path)`` opens: every finished frame (``diagnostics/time``) is copied, a status still
    ``running`` becomes ``interrupted (writer killed after k frames; repaired)``, and the group attributes
    ``status``/``num_frames`` are set. HDF5 leaves such a file marked "open for SWMR write", which only
    ``swmr=True`` readers (and h5clear) get past. Every dataset keeps its attributes (``units``, ...) and stays
    extendible along the frame axis, and each scene's ``restart/`` data is copied at its own dtype, so
    ``torchsph run --resume`` can go on from the file.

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
        with h5py.File(tmp, "w", libver="latest") as f, open_trajectory(src) as orig:
            set_attrs(f, traj.attrs)
            for name, sc in traj.scenes.items():
                status = sc.status
                if status == "running":
                    status = f"interrupted (writer killed after {sc.num_frames} frames; repaired)"
                attrs = {k: v for k, v in sc.attrs.items() if k not in ("status", "num_frames")}
                g = write_scene(f, name, sc.fields, sc.particle_type, attrs, sc.diagnostics, status=status,
                                dataset_attrs=sc.dataset_attrs)
                copy_restart(orig[name], g, sc.num_frames)  # the restart data, dtypes kept (torchsph.io.restart)
        if dst == src and backup:
            os.replace(src, src.with_name(src.name + ".unrepaired"))
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return dst
