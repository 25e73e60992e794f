"""``torchsph run CONFIG --resume FILE``: a trajectory continued from its last finished frame (the restart data
of :mod:`torchsph.restart`).

A resume refuses a configuration that differs from the file's (one line naming the first difference:
method, scenes, particle counts, dt settings, any other key), except a later ``t_end``; it then cuts the
file back to its last finished frame (a run killed mid-frame leaves a partial one), restores the
simulator from that frame's snapshot and appends frames up to the new ``t_end``.
"""
from __future__ import annotations

from pathlib import Path

import torch

from .restart import config_difference, join_snapshots, restore

__all__ = ["resume"]


def resume(configs: list, path, *, device="cpu", dtype=None, progress: bool = False,
           config_yaml: str | None = None, hooks=()):
    """Continue the trajectory ``path`` with ``configs`` (the file's configuration, ``t_end`` possibly later)
    from its last finished frame to ``t_end``; returns the :class:`~torchsph.simulate.RunResult` (its
    ``num_frames`` counts every frame of the file).

    Raises:
        ValueError: one line: the file has no restart data, is still marked open by a killed writer,
            was run with another configuration, dtype or particle counts, or holds every frame already.
    """
    import yaml

    from .config import load_config
    from .io import num_frames, open_trajectory, scene_names
    from .io.restart import read_restart, restart_frames
    from .schema import n_frames
    from .simulate import Simulator, TrajectoryOutput, run

    path = Path(path)
    with open_trajectory(path) as f:
        names = scene_names(f)
        k = min(num_frames(f[n]) for n in names) if names else 0
        if k == 0 or min(restart_frames(f[n]) for n in names) < k:
            raise ValueError(f"{path}: no restart data for its last finished frame (written by an older torchsph, "
                             "or not by `torchsph run`); it cannot be resumed")
        file_scenes = load_config(yaml.safe_load(str(f.attrs["config"])))
        counts = {n: int(f[n]["particle_type"].shape[0]) for n in names}
        snaps = [read_restart(f[n], k - 1) for n in names]
    host = snaps[0][1]
    order = {n: i for i, n in enumerate(names)}
    diff = config_difference(file_scenes, configs)
    if diff:
        raise ValueError(f"--resume {path}: {diff}")
    if dtype is None:  # the file's
        dtype = {"float32": torch.float32, "float64": torch.float64}[host["dtype"]]
    want = str(dtype).replace("torch.", "")
    if host["dtype"] != want:
        raise ValueError(f"--resume {path}: the file was run in {host['dtype']}; resume with --dtype {host['dtype']}")
    c0 = configs[0]
    total = n_frames(c0.t_end, c0.frame_dt)
    if total <= k:
        raise ValueError(f"--resume {path}: the file holds {k} frames, all of t_end = {c0.t_end:g} s; "
                         f"raise t_end (--set t_end=...) to go on")
    sim = Simulator(configs, device=device, dtype=dtype, settle=False)
    sim.drop_gates()
    have = [lf + lb for lf, lb in zip(sim.layout.fluid_counts, sim.layout.boundary_counts)]
    for name, n in zip([c.name for c in configs], have):
        if counts.get(name) != n:
            hint = "; an emitter without stop sizes its capacity from t_end: give it stop" \
                if sim.emitters is not None else ""
            raise ValueError(f"--resume {path}: particle counts differ: scene {name} has {counts.get(name)} in the "
                             f"file, {n} from the config{hint}")
    restore(sim, join_snapshots([snaps[order[c.name]][0] for c in configs]), host)
    out = TrajectoryOutput(path, sim, config_yaml, restart=True, resume=k)
    return run(sim, hooks=list(hooks) + [out], progress=progress, first_frame=k)
