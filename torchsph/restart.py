"""Restart: ``torchsph run CONFIG --resume FILE`` goes on from the last finished frame of a trajectory file.

Every frame of ``torchsph run`` carries a *snapshot* of the simulator (:func:`snapshot`; stored under the
root group ``restart/``, :mod:`torchsph.io.restart`): everything a step reads that the configuration
does not fix —

* the fluid: positions, the phase velocities v_phase (N, K, D), α, C; the pressure warm starts
  (``solver.pressure``, ``pressure_div``, used with ``solver.warm_start``);
* the scenes' failure records (alive, code, value, bound, time);
* the stability monitor's running sums and references (volume-error sum, max, capped-step count, energy
  ratio, max tr C, α range, unwrapped positions, mass, E(0), energy scale and floor, momentum, wall and
  inflow work, speed bound) and its step count;
* the adaptive dt's memory: the iteration-limit controller's ``_dt_iter``, the last dt, the last step's
  per-scene largest acceleration and pressure iterations and (``ours``) its per-particle viscosity — the
  inputs of the next step's limits; the counts of which limit bound the steps; the rejected-step count;
* the emitters' layers placed (the active mask follows from them);
* the widths of the dense pair matrices (a matrix of other width sums in another order).

Not saved, because rebuilding gives the same bits: the Verlet candidate list (pairs are exact for any
candidate superset, sorted by (i, j); the dense layout packs them in that order), the walls (a function
of time), the frame diagnostics (reset at every frame). No random numbers are drawn after t = 0 (the
only randomness is the initial jitter), so there is no generator state to keep. Arrays are stored at
the dtype of their tensors: a float64 run restarts bit for bit.

The resume itself (checks, cutting the file back, the run) is :func:`torchsph.resume.resume`.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import torch

__all__ = ["snapshot", "restore", "config_difference", "split_snapshot", "join_snapshots", "MONITOR_STATE",
           "PARTICLE_ARRAYS"]

#: the stability monitor's running state (:class:`torchsph.stability.StabilityMonitor` tensors)
MONITOR_STATE = ("steps_t", "sum_mean_vol", "max_vol", "capped", "energy_ratio", "max_trace", "x_u", "M", "E0",
                 "E_scale", "E_floor", "P", "W", "W_in", "W_in_scale", "speed_bound")
_FAIL = ("alive", "fail_code", "fail_value", "fail_bound", "fail_time")


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().copy()


#: snapshot arrays with a row per fluid particle (the rest have a leading scene index, or none: 0-d, the same in
#: every scene's copy)
PARTICLE_ARRAYS = ("x", "v_phase", "alpha", "C", "pressure", "pressure_div", "monitor.x_u", "dt.viscosity")


def snapshot(sim, frame: int) -> list[tuple[dict, dict]]:
    """Per scene ``(arrays, host)``: the simulator's restart state at ``frame`` (module docstring), the scene's
    rows and entries as numpy arrays at their tensors' dtypes, and the batch's JSON-ready host state."""
    arrays, host = batch_snapshot(sim, frame)
    return [(a, host) for a in split_snapshot(arrays, sim.layout.fluid_counts)]


def split_snapshot(arrays: dict, fluid_counts: list) -> list[dict]:
    """A batch snapshot cut into one per scene (:data:`PARTICLE_ARRAYS` by rows, the others by scene index)."""
    out, fo = [], 0
    for s, nf in enumerate(fluid_counts):
        out.append({k: (v[fo:fo + nf] if k in PARTICLE_ARRAYS else v[s] if v.ndim else v) for k, v in arrays.items()})
        fo += nf
    return out


def join_snapshots(per_scene: list) -> dict:
    """The batch snapshot of per-scene ones (the inverse of :func:`split_snapshot`)."""
    out = {}
    for k in per_scene[0]:
        parts = [np.asarray(a[k]) for a in per_scene]
        if k in PARTICLE_ARRAYS:
            out[k] = np.concatenate(parts)
        elif parts[0].ndim == 0 and k == "monitor.steps_t":
            out[k] = parts[0]
        else:
            out[k] = np.stack(parts)
    return out


def batch_snapshot(sim, frame: int) -> tuple[dict, dict]:
    """``(arrays, host)`` of the whole batch (:func:`snapshot` before it is cut per scene)."""
    st, f = sim.state, sim.state.fluid
    arrays = {"x": _np(f.x), "v_phase": _np(f.v_phase), "alpha": _np(f.alpha), "C": _np(f.C),
              "pressure": _np(st.solver.pressure), "pressure_div": _np(st.solver.pressure_div)}
    for name in _FAIL:
        arrays[name] = _np(getattr(sim, name))
    mon = sim.monitor
    for name in MONITOR_STATE:
        arrays[f"monitor.{name}"] = _np(getattr(mon, name))
    arrays["monitor.alpha_min"], arrays["monitor.alpha_max"] = (_np(a) for a in mon.alpha_range)
    S, dev = sim.num_scenes, sim.device
    info = sim._last_info
    nan = torch.full((S,), math.nan, dtype=torch.float64, device=dev)
    accel = getattr(info, "max_accel", None) if info is not None else None
    inc = getattr(info, "inc", None) if info is not None else None
    arrays["dt.max_accel"] = _np(nan if accel is None else accel.double())
    arrays["dt.iterations"] = _np(torch.zeros(S, dtype=torch.long, device=dev) if inc is None else inc.iterations.long())
    if "viscosity" in sim.method.fields:
        vis = getattr(info, "viscosity", None) if info is not None else None
        arrays["dt.viscosity"] = _np(torch.full_like(f.x[:, 0], math.nan) if vis is None else vis)
    host = {"frame": int(frame), "t": float(st.t), "steps": int(sim.steps), "rejected_steps": int(sim.rejected_steps),
            "dt_bounds": dict(sim.dt_bounds), "dt_bound": sim.dt_bound, "dt_iter": float(sim._dt_iter),
            "last_dt": sim._last_dt, "monitor_steps": int(mon.steps), "info": info is not None,
            "info_accel": accel is not None, "info_inc": inc is not None,
            "emitter_layers": list(sim.emitters.layers) if sim.emitters is not None else [],
            # the reference pair builder's buffer sizes (the fused builder keeps none: its cell lists are per step)
            "pair_capacity": list(getattr(sim.pairs, "pair_capacity", None) or []),
            "candidate_capacity": list(getattr(sim.pairs, "capacity", None) or []),
            "dtype": str(sim.dtype).replace("torch.", "")}
    return arrays, host


def restore(sim, arrays: dict, host: dict) -> None:
    """Put ``sim`` (built from the same configuration, without settling) into the state of a snapshot."""
    from .neighbors import wrap_positions
    from .state import SolverData, State

    dev = sim.device

    def t(name, like=None):
        return torch.from_numpy(np.asarray(arrays[name])).to(dev)

    f = sim.state.fluid
    fluid = f.replace(x=t("x"), v_phase=t("v_phase"), alpha=t("alpha"), C=t("C"))
    if sim.emitters is not None:
        fluid = fluid.replace(active=sim.emitters.set_layers(host["emitter_layers"]))
    time = float(host["t"])
    boundary = sim.state.boundary
    if sim.walls.moving:
        boundary = sim.walls.state_at(time)
        lay = sim.layout
        if any(lay.periodic):
            boundary.x = wrap_positions(boundary.x, lay.periodic, lay.box_min, lay.box_max)
    sim.state = State(fluid=fluid, boundary=boundary, solver=SolverData(t("pressure"), t("pressure_div")), t=time)
    for name in _FAIL:
        setattr(sim, name, t(name))
    mon = sim.monitor
    for name in MONITOR_STATE:
        setattr(mon, name, t(f"monitor.{name}"))
    mon.alpha_range = (t("monitor.alpha_min"), t("monitor.alpha_max"))
    mon.steps = int(host["monitor_steps"])
    sim.steps, sim.rejected_steps = int(host["steps"]), int(host["rejected_steps"])
    sim.dt_bounds, sim.dt_bound = dict(host["dt_bounds"]), host["dt_bound"]
    sim._dt_iter, sim._last_dt = float(host["dt_iter"]), host["last_dt"]
    sim._last_info = None
    if host["info"]:  # what the next adaptive dt reads of the last step (Simulator.stable_dt)
        sim._last_info = SimpleNamespace(
            max_accel=t("dt.max_accel").to(sim.dtype) if host["info_accel"] else None,
            inc=SimpleNamespace(iterations=t("dt.iterations")) if host["info_inc"] else None,
            viscosity=t("dt.viscosity") if "dt.viscosity" in arrays else None)
    if hasattr(sim.pairs, "pair_capacity") and host["pair_capacity"]:
        sim.pairs.pair_capacity = [int(k) for k in host["pair_capacity"]]
    if hasattr(sim.pairs, "capacity") and host["candidate_capacity"]:
        sim.pairs.capacity = [int(k) for k in host["candidate_capacity"]]
    sim.fields = None


# ----------------------------------------------------------------------------- checking a resume
def _first_difference(a, b, path: str):
    """The first key path where two plain config trees differ, with both values (None: equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{path}{k}", a.get(k, "(absent)"), b.get(k, "(absent)")
            d = _first_difference(a[k], b[k], f"{path}{k}.")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return path.rstrip("."), f"{len(a)} entries", f"{len(b)} entries"
        for n, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path.rstrip('.')}[{n}].")
            if d:
                return d
        return None
    return None if a == b else (path.rstrip("."), a, b)


def config_difference(file_scenes: list, scenes: list) -> str | None:
    """What differs between the file's resolved scenes and the new ones, ``t_end`` aside (None: nothing)."""
    if [s.name for s in file_scenes] != [s.name for s in scenes]:
        return f"scenes: the file has {[s.name for s in file_scenes]}, the config {[s.name for s in scenes]}"
    for n, (a, b) in enumerate(zip(file_scenes, scenes)):
        da, db = a.to_dict(), b.to_dict()
        da.pop("t_end", None)
        db.pop("t_end", None)
        d = _first_difference(da, db, f"scenes[{n}]." if len(scenes) > 1 else "")
        if d:
            what = d[0].split(".")[-1].split("[")[0]
            kind = {"method": "method", "dt": "dt settings", "cfl_factor": "dt settings", "dt_min": "dt settings",
                    "dt_max": "dt settings", "frame_dt": "dt settings"}.get(what, "config")
            verb = "differ" if kind.endswith("s") else "differs"
            return f"{kind} {verb}: {d[0]} is {d[1]!r} in the file, {d[2]!r} in the config"
    return None
