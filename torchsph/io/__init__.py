"""Trajectory files: the HDF5 written by ``torchsph run`` (schema of architecture.md §5, fields and
diagnostics declared in :mod:`torchsph.schema`; datasets and their attributes in :mod:`torchsph.io.layout`).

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
        frame_particle_type (T,N)  int8, batches with an emitter: −1 on padding rows (NaN positions)
        restart/  per-frame restart data (torchsph.io.restart; ``torchsph run --resume``)
    /00001/ ...

Every dataset carries its SI ``units`` attribute (:data:`torchsph.io.layout.DATASET_UNITS`; the ``viscosity``
field's follows the scene attribute ``viscosity_units``: "Pa s" or "m^2/s"); docs/trajectory_format.md lists them.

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

Modules: :mod:`~torchsph.io.layout` (what a file holds; groups, datasets and attributes are created there),
:mod:`~torchsph.io.writer` (frame by frame in SWMR mode, with the disk-space check),
:mod:`~torchsph.io.reader` (lazy and in-memory reading), :mod:`~torchsph.io.repair` (after kill -9) and
:mod:`~torchsph.io.restart` (the per-frame restart data).
"""
from __future__ import annotations

from .layout import (FIELD_SHAPES, FORMAT, PARTICLE_TYPES, VERSION, FrameDataset, SceneInfo,
                     write_scene)
from .reader import (SceneData, Trajectory, num_frames, open_trajectory, read_trajectory, scene_names,
                     scene_status, select_scenes)
from .repair import repair_trajectory
from .writer import TrajectoryWriter

__all__ = ["FORMAT", "VERSION", "FIELD_SHAPES", "PARTICLE_TYPES", "FrameDataset", "SceneInfo", "TrajectoryWriter",
           "write_scene", "open_trajectory", "scene_names", "num_frames", "scene_status", "select_scenes",
           "SceneData", "Trajectory", "read_trajectory", "repair_trajectory"]
