"""The ``torchsph`` command: run, render, export, demo.

Every subcommand exits non-zero with a one-line message (no traceback) on bad input.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["main"]

EXAMPLES = """examples:
  torchsph run configs/scenes/dam_break_2d.yaml --out runs/dam.h5
  torchsph run configs/scenes/dam_break_2d.yaml --out runs/dam.h5 --overwrite --set t_end=0.5 --set dt=cfl
  torchsph render runs/dam.h5 --out runs/dam.gif --color speed
  torchsph export runs/dam.h5 --vtk runs/dam_vtk
  torchsph repair runs/dam.h5          # a file left by kill -9: make it open with plain h5py
  torchsph run configs/scenes/dam_break_2d.yaml --resume runs/dam.h5 --set t_end=2.0   # go on to a later t_end
  torchsph demo --out runs/demo

run refuses an --out that exists (pass --overwrite to replace it) or that is the input config, and a
scene whose particle count, estimated from its geometry before anything is allocated, is above the limit
(--max-particles N, default: what fits in 80 % of the memory available). run --resume FILE (instead of
--out) continues FILE from its last finished frame to the config's t_end (which may be later than the
file's); the config must otherwise be the file's; a file left by kill -9 needs `torchsph repair` first.

exit status of run: 0 every scene ok; 1 a scene unstable (its status says which criterion, value, bound
and time); 3 the run stopped on a write error (e.g. a full disk; finished frames stay readable);
130 interrupted by SIGINT; 143 interrupted by SIGTERM; 2 bad input.
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchsph", description="Batched PyTorch SPH for multiphase viscoelastic "
                                "non-Newtonian fluids (Zhang, Shen et al., SCA 2024) and its baselines.",
                                epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate a scene file (one scene or scenes: [...]) into an HDF5 trajectory")
    r.add_argument("config", help="scene YAML (architecture.md §8)")
    r.add_argument("--out", default=None, help="output trajectory .h5 (must not exist, unless --overwrite)")
    r.add_argument("--resume", default=None, metavar="FILE",
                   help="continue this trajectory from its last finished frame to the config's t_end (no --out)")
    r.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    r.add_argument("--max-particles", type=int, default=None, metavar="N",
                   help="refuse scenes estimated above N particles (default: the estimate must fit in 80 %% of "
                        "the memory available on the device)")
    _add_simulation_args(r)
    r.add_argument("--dtype", default=None, choices=("float32", "float64"),
                   help="default float32 (with --resume: the file's)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: OMP_NUM_THREADS if set, else the cores the other processes leave "
                        "idle, from the affinity mask and the load average, at least 1: torchsph.threads)")
    d = sub.add_parser("render", help="draw a trajectory: PNG of a frame, GIF/MP4 of the run")
    d.add_argument("trajectory")
    d.add_argument("--out", required=True, help=".png, .gif or .mp4")
    d.add_argument("--color", default="speed", choices=("speed", "alpha", "viscosity", "drag"))
    d.add_argument("--frame", type=int, default=None, help="frame index for PNG (default last; negative ok)")
    d.add_argument("--scene", default=None, help="scene name or index (default: all, tiled)")
    d.add_argument("--fps", type=int, default=20)
    d.add_argument("--max-frames", type=int, default=200, help="subsample long runs to at most this many frames")
    rp = sub.add_parser("repair", help="rewrite a trajectory left open by a killed writer so that plain "
                        "h5py/h5ls/ParaView open it (finished frames kept)")
    rp.add_argument("trajectory")
    rp.add_argument("--out", default=None, help="write the repaired file here (default: in place, keeping the "
                    "original as <name>.unrepaired)")
    e = sub.add_parser("export", help="export a trajectory for ParaView")
    e.add_argument("trajectory")
    e.add_argument("--vtk", required=True, metavar="DIR", help="output folder (.vtp per frame + .pvd)")
    e.add_argument("--scene", default=None)
    m = sub.add_parser("demo", help="the solver's embedded default: 2D dam break -> HDF5 -> GIF + PNG "
                       "(the whole pipeline with data generation and the surrogate: `surrogate pipeline`)")
    m.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    _add_simulation_args(m)
    return p


def _add_simulation_args(p: argparse.ArgumentParser) -> None:
    """The options of the commands that simulate (run, demo): --device and --set."""
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ... (default cpu)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set t_end=0.5 --set material.C_d0=0.3 (repeatable)")


def _fail(msg: str) -> int:
    print(f"torchsph: {msg}", file=sys.stderr)
    return 2


def _dtype(name: str):
    import torch

    return {"float32": torch.float32, "float64": torch.float64}[name]


def _check_device(dev: str):
    import torch

    try:
        d = torch.device(dev)
    except RuntimeError:
        raise ValueError(f"--device {dev!r}: not a torch device (cpu, cuda, cuda:N)") from None
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {dev}: CUDA is not available on this machine")
    return d


def _same_file(a, b) -> bool:
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return a.samefile(b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def _refuse_input_as_output(inp, out, what: str):
    if _same_file(inp, out):
        raise ValueError(f"--out {out} is the input {what}; choose another output file")


def _at_least_one(flag: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise ValueError(f"{flag} {value}: must be >= 1")


def _simulate(configs, out: Path, **options):
    """Run resolved ``configs`` into the trajectory ``out`` (its ``config`` attribute: their YAML); ``options``
    of :func:`torchsph.simulate.simulate`."""
    from .config import to_yaml
    from .simulate import simulate

    return simulate(configs, out=out, config_yaml=to_yaml(configs), **options)


def cmd_run(args) -> int:
    from . import scene as _scene
    from .config import load_config

    if (args.out is None) == (args.resume is None):
        raise ValueError("run needs --out OUT.h5, or --resume FILE to continue a trajectory (not both)")
    if args.resume is not None:
        return _resume(args)
    out = Path(args.out)
    _refuse_input_as_output(args.config, out, "config")
    if out.is_dir():
        raise ValueError(f"--out {out} is a directory; give a .h5 file")
    if out.exists() and not args.overwrite:
        raise ValueError(f"--out {out} exists; pass --overwrite to replace it")
    _at_least_one("--max-particles", args.max_particles)
    _at_least_one("--threads", args.threads)
    if args.max_particles is not None:
        _scene.MAX_PARTICLES = args.max_particles
    import torch

    from .threads import default_threads

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    elif "OMP_NUM_THREADS" not in os.environ:  # the environment's choice stands
        torch.set_num_threads(default_threads())
    configs = load_config(args.config, args.overrides)
    dev = _check_device(args.device)
    dtype = _dtype(args.dtype or "float32")
    _scene.check_size(configs, dev, dtype, args.max_particles)  # before anything is allocated
    out.parent.mkdir(parents=True, exist_ok=True)
    res = _simulate(configs, out, device=dev, dtype=dtype, progress=not args.quiet)
    print(f"wrote {out}: {len(configs)} scene(s), {res.num_frames} frames, {res.steps} steps in {res.seconds:.1f} s")
    return _run_status(configs, res)


def _resume(args) -> int:
    """``run CONFIG --resume FILE``: the trajectory FILE continued to the config's t_end (torchsph.restart)."""
    from .config import load_config, to_yaml
    from .resume import resume

    path = Path(args.resume)
    if not path.is_file():
        raise ValueError(f"--resume {path}: no such file")
    _refuse_input_as_output(args.config, path, "config")
    if args.overwrite or args.max_particles is not None:
        raise ValueError("--resume continues the file with its own particles: --overwrite and --max-particles "
                         "do not apply")
    _at_least_one("--threads", args.threads)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    configs = load_config(args.config, args.overrides)
    res = resume(configs, path, device=_check_device(args.device), dtype=_dtype(args.dtype) if args.dtype else None,
                 progress=not args.quiet,
                 config_yaml=to_yaml(configs))
    print(f"resumed {path}: {len(configs)} scene(s), {res.num_frames} frames, {res.steps} steps in total "
          f"({res.seconds:.1f} s now)")
    return _run_status(configs, res)


def _run_status(configs, res) -> int:
    """The exit status of a run (EXAMPLES), after printing the scenes that are not ok."""
    bad = [(c.name, s) for c, s in zip(configs, res.status) if s != "ok"]
    for name, s in bad:
        print(f"torchsph: scene {name}: {s}", file=sys.stderr)
    if res.interrupted:
        return {"SIGINT": 130, "SIGTERM": 143}.get(res.interrupted, 1)
    if res.error:
        return 3
    return 1 if bad else 0


def cmd_repair(args) -> int:
    from .io import repair_trajectory

    if args.out is not None and _same_file(args.trajectory, args.out):
        raise ValueError(f"--out {args.out} is the trajectory itself; omit --out to repair it in place")
    out = repair_trajectory(args.trajectory, args.out)
    print(f"repaired {args.trajectory} -> {out}")
    return 0


def cmd_render(args) -> int:
    from .render import render

    _refuse_input_as_output(args.trajectory, args.out, "trajectory")
    scene = args.scene
    if scene is not None and scene.lstrip("-").isdigit():
        scene = int(scene)
    out = render(args.trajectory, args.out, color=args.color, frame=args.frame, scene=scene, fps=args.fps,
                 max_frames=args.max_frames)
    print(f"wrote {out}")
    return 0


def cmd_export(args) -> int:
    from .export import export_vtk

    files = export_vtk(args.trajectory, args.vtk, scene=args.scene)
    print(f"wrote {len(files)} files to {args.vtk}")
    return 0


def cmd_demo(args) -> int:
    from importlib import resources

    from .config import load_config
    from .render import render

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = resources.files("torchsph") / "data" / "dam_break_2d.yaml"
    configs = load_config(str(cfg_path), args.overrides)
    traj = out / "dam_break_2d.h5"
    res = _simulate(configs, traj, device=_check_device(args.device), progress=True)
    png = render(traj, out / "dam_break_2d.png", color="speed")
    gif = render(traj, out / "dam_break_2d.gif", color="speed", max_frames=120)
    print(f"dam break: {sum(1 for s in res.status if s == 'ok')}/{len(res.status)} scene(s) ok, "
          f"{res.steps} steps in {res.seconds:.1f} s")
    print(f"wrote {traj}\nwrote {png}\nwrote {gif}")
    return 0 if all(s == "ok" for s in res.status) else 1


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from .config import ConfigError

    try:
        return {"run": cmd_run, "render": cmd_render, "export": cmd_export, "demo": cmd_demo,
                "repair": cmd_repair}[args.cmd](args)
    except ConfigError as e:
        return _fail(str(e))
    except (ValueError, FileNotFoundError, OSError) as e:
        return _fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    except KeyboardInterrupt:  # before the run loop took over the signal (set-up, settling)
        print("torchsph: interrupted before the first frame", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
