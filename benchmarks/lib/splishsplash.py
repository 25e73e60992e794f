"""Shared plumbing of the benchmarks that run SPlisHSPlasH (``pip install pysplishsplash``) as a peer.

SPlisHSPlasH runs in a subprocess of its own venv (created with ``python3 -m venv`` and
``pip install pysplishsplash`` when missing, reused otherwise), with ``LD_PRELOAD`` of the
libGLdispatch / libGLX it bundles in ``pysplishsplash.libs`` (without it the import segfaults
here) and ``OMP_NUM_THREADS`` set; its libraries never meet torch's.

What is here:

* :func:`sph_env`, :func:`ensure_sph_venv`: the venv and the environment of the subprocess;
* :func:`box_obj`: an axis-aligned box as OBJ (the 2D sampling cuts it at z = 0);
* :func:`scene_json`: a 2D DFSPH scene with its parameters in the **namespaced blocks** that
  SPlisHSPlasH 2.19 reads (``Configuration.DFSPH``, ``Materials[].{"Standard viscosity", XSPH}``).
  2.19 silently ignores the solver and viscosity keys at their pre-2.19 places (it then runs with
  maxError 0.01 % and ν = 0.01 m²/s); the legacy keys are written as well, for older versions, and
  the worker reads every value back from the running simulation (``params`` of the result);
* :func:`run_worker`: runs a scene to ``stop_at`` and returns per-step figures (time, dt,
  pressure / divergence iterations, wall-clock stamps and, with ``track``, the fluid's x_max,
  y_max, mean and max speed) and snapshots of the fluid positions and velocities at given times.
"""
from __future__ import annotations

import glob
import json
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_VENV = "/tmp/sph_venv"

#: SPlisHSPlasH's viscosity methods (Materials[].viscosityMethod) and the block each reads.
VISCOSITY_METHODS = {"none": (0, None), "standard": (1, "Standard viscosity"),
                     "weiler2018": (6, "Weiler et al. 2018")}
#: boundaryHandlingMethod
BOUNDARY_METHODS = {"akinci2012": 0, "koschier2017": 1, "bender2019": 2}


def sph_env(venv: Path, threads: int, wait_policy: str = "PASSIVE"):
    """(environment, preloaded libraries) of the SPlisHSPlasH subprocess."""
    libs = sorted(glob.glob(str(Path(venv) / "lib" / "python*" / "site-packages" / "pysplishsplash.libs")))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["OMP_NUM_THREADS"] = str(threads)
    if wait_policy:
        env["OMP_WAIT_POLICY"] = wait_policy
    pre = []
    if libs:
        for pat in ("libGLdispatch*.so*", "libGLX*.so*"):
            pre += sorted(glob.glob(os.path.join(libs[0], pat)))
    if pre:
        env["LD_PRELOAD"] = ":".join(pre + ([env["LD_PRELOAD"]] if env.get("LD_PRELOAD") else []))
    return env, pre


def signal_text(rc: int) -> str:
    if rc < 0:
        import signal
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit status {rc}"


def ensure_sph_venv(venv: Path, python: str = "python3") -> None:
    """Create ``venv`` and install pysplishsplash into it when missing (RuntimeError with one line on failure)."""
    venv = Path(venv)
    py = venv / "bin" / "python"
    if not py.exists():
        print(f"[splishsplash] creating {venv} and installing pysplishsplash (one time) ...", flush=True)
        r = subprocess.run([python, "-m", "venv", str(venv)], capture_output=True, text=True)
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()
            raise RuntimeError(f"{python} -m venv {venv} failed: {tail[-1] if tail else signal_text(r.returncode)}")
    chk = subprocess.run([str(py), "-c", "import importlib.util as u; print(u.find_spec('pysplishsplash') is not None)"],
                         capture_output=True, text=True)
    if chk.stdout.strip() != "True":
        r = subprocess.run([str(py), "-m", "pip", "install", "-q", "pysplishsplash"], capture_output=True, text=True)
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()
            raise RuntimeError(f"pip install pysplishsplash failed: {tail[-1] if tail else r.returncode}")


def box_obj(lo, hi) -> str:
    """An axis-aligned box (3D corners ``lo``, ``hi``) as OBJ; SPlisHSPlasH's 2D sampling cuts it at z = 0."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    f = [(1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5),
         (4, 8, 7), (4, 7, 3), (1, 5, 8), (1, 8, 4), (2, 3, 7), (2, 7, 6)]
    return "".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a} {b} {c}\n" for a, b, c in f)


def scene_json(*, obj_path: str, r: float, dt: float, fluid_blocks, rho0: float = 1000.0, nu: float = 1e-6,
               viscosity_method: str = "standard", viscosity_boundary: float = 0.0, xsph: float = 0.0,
               xsph_boundary: float = 0.0, max_error_pct: float = 0.05, max_error_v_pct: float = 0.1,
               min_iterations: int = 2, max_iterations: int = 100, max_iterations_v: int = 100,
               divergence_solver: bool = True, cfl: bool = False, cfl_number: float = 0.4,
               dt_min: float = 1e-4, dt_max: float = 5e-3, boundary: str = "akinci2012",
               gravity=(0.0, -9.81), legacy_keys: bool = True, extra_material: dict | None = None,
               map_resolution=(20, 20, 20)) -> dict:
    """A 2D DFSPH scene (cubic kernel) for SPlisHSPlasH 2.19, one static wall body from ``obj_path``.

    Args:
        fluid_blocks: [(start, end)] 2D corners; SPlisHSPlasH's regular sampling puts particles at
            start + 2r·(n + 1) for start + 2r(n + 1) < end, i.e. a block [lo − r, hi + r] holds the
            lattice lo + r, lo + 3r, …, the positions torchsph gives the box [lo, hi].
        nu: kinematic viscosity, m²/s (``viscosity_method`` standard: SPlisHSPlasH's "Standard"
            Monaghan-type Laplacian, 2(d+2) = 8 in 2D; weiler2018: its implicit solve).
        viscosity_boundary: the Standard method's wall coefficient (SPlisHSPlasH default 0: walls
            exert no viscous force).
        xsph, xsph_boundary: SPlisHSPlasH's XSPH velocity filter (default 0).
        max_error_pct, max_error_v_pct: density / divergence solve tolerances in percent.
        boundary: akinci2012 (particles sampled on the mesh surface), koschier2017 (density map) or
            bender2019 (volume map); the maps are built inverted (fluid inside the box) at
            ``map_resolution`` cells.
        cfl: adaptive step (cflMethod 1): dt = cfl_number·2r/v_max in [dt_min, dt_max], as torchsph's
            ``cfl_factor``; SPlisHSPlasH computes cflFactor·0.4·2r/v_max, so cflFactor = cfl_number/0.4
            (its default cflFactor 0.5 is cfl_number 0.2). Else the fixed ``dt``.
    """
    dfsph = {"minIterations": int(min_iterations), "maxIterations": int(max_iterations), "maxError": max_error_pct,
             "maxIterationsV": int(max_iterations_v), "maxErrorV": max_error_v_pct,
             "enableDivergenceSolver": bool(divergence_solver)}
    conf = {"pause": False, "sim2D": True, "particleRadius": r, "timeStepSize": dt,
            "cflMethod": 1 if cfl else 0, "cflFactor": cfl_number / 0.4, "cflMinTimeStepSize": dt_min,
            "cflMaxTimeStepSize": dt_max, "simulationMethod": 4, "boundaryHandlingMethod": BOUNDARY_METHODS[boundary],
            "kernel": 0, "gradKernel": 0, "gravitation": [gravity[0], gravity[1], 0.0],
            "enablePartioExport": False, "enableVTKExport": False, "DFSPH": dfsph}
    vid, vblock = VISCOSITY_METHODS[viscosity_method]
    mat = {"id": "Fluid", "density0": rho0, "viscosityMethod": vid, "surfaceTensionMethod": 0, "vorticityMethod": 0,
           "XSPH": {"xsph": xsph, "xsphBoundary": xsph_boundary}}
    if vblock is not None:
        mat[vblock] = {"viscosity": nu, "viscosityBoundary": viscosity_boundary}
    if legacy_keys:  # where SPlisHSPlasH < 2.19 reads them (2.19 ignores these)
        conf.update({k: v for k, v in dfsph.items()})
        mat.update({"viscosity": nu, "viscosityBoundary": viscosity_boundary, "xsph": xsph,
                    "xsphBoundary": xsph_boundary})
    mat.update(extra_material or {})
    blocks = [{"id": "Fluid", "denseMode": 0, "start": [lo[0], lo[1], -0.5], "end": [hi[0], hi[1], 0.5]}
              for lo, hi in fluid_blocks]
    body = {"geometryFile": obj_path, "translation": [0, 0, 0], "scale": [1, 1, 1], "isDynamic": False, "isWall": True}
    if boundary != "akinci2012":
        body.update({"mapInvert": True, "mapThickness": 0.0, "mapResolution": list(map_resolution)})
    return {"Configuration": conf, "Materials": [mat], "RigidBodies": [body],
            "FluidBlocks": blocks}


# Runs inside the SPlisHSPlasH venv: argv[1] is a JSON spec; prints one JSON line prefixed with RESULT
# and writes the snapshots to spec["npz"].
_WORKER = r'''
import json, sys, time
import numpy as np
import pysplishsplash as sph

spec = json.load(open(sys.argv[1]))
base = sph.Exec.SimulatorBase()
base.init(useGui=False, outputDir=spec["outdir"], sceneFile=spec["scene"], initialPause=False, useCache=False,
          stopAt=spec["stop_at"])
rec = sorted(spec.get("record_times", []))
track = bool(spec.get("track", False))
stamps, cpu_stamps, its, itsv, times, dts, stats = [], [], [], [], [], [], []
snaps = {"t": [], "x": [], "v": []}
bnd = {}

def fluid():
    fm = sph.Simulation.getCurrent().getFluidModel(0)
    n = fm.numActiveParticles()
    x = np.array(fm.getFieldBuffer("position"), copy=True)[:n, :2]
    v = np.array(fm.getFieldBuffer("velocity"), copy=True)[:n, :2]
    return x, v

def snap(t):
    x, v = fluid()
    snaps["t"].append(t); snaps["x"].append(x.astype(np.float32)); snaps["v"].append(v.astype(np.float32))

def cb():
    stamps.append(time.perf_counter())
    cpu_stamps.append(time.process_time())
    sim = sph.Simulation.getCurrent()
    ts = sim.getTimeStep()
    tm = sph.TimeManager.getCurrent()
    t = float(tm.getTime())
    dt = float(tm.getTimeStepSize())
    its.append(ts.getValueInt(sph.TimeStepDFSPH.SOLVER_ITERATIONS))
    itsv.append(ts.getValueInt(sph.TimeStepDFSPH.SOLVER_ITERATIONS_V))
    times.append(t); dts.append(dt)
    if not bnd:
        xb = []
        for k in range(sim.numberOfBoundaryModels()):
            bm = sim.getBoundaryModel(k)
            if not hasattr(bm, "numberOfParticles"):  # density / volume maps have no particles
                continue
            nb = bm.numberOfParticles()
            xb.append(np.array([bm.getPosition(i) for i in range(nb)])[:, :2])
            bnd.setdefault("volume", []).append(np.array([bm.getVolume(i) for i in range(nb)]))
        bnd["x"] = np.concatenate(xb) if xb else np.zeros((0, 2))
        bnd["volume"] = np.concatenate(bnd.get("volume", [np.zeros(0)]))
    if track:
        x, v = fluid()
        s = np.linalg.norm(v, axis=1)
        stats.append((t, float(x[:, 0].max()), float(x[:, 1].max()), float(s.mean()), float(s.max())))
    while rec and t >= rec[0] - 0.25 * dt:
        rec.pop(0)
        snap(t)

def dump(o):
    out = {}
    for i in range(o.numParameters()):
        name, tp = o.getName(i), o.getType(i)
        try:
            if tp in (o.FLOAT, o.DOUBLE):
                out[name] = float(o.getValueFloat(i))
            elif tp == o.BOOL:
                out[name] = bool(o.getValueBool(i))
            elif tp in (o.UINT32, o.UINT16, o.UINT8):
                out[name] = int(o.getValueUInt(i))
            elif tp in (o.INT32, o.INT16, o.INT8, o.ENUM):
                out[name] = int(o.getValueInt(i))
        except Exception:
            pass
    return out

base.setTimeStepCB(cb)
t0 = time.perf_counter()
base.initSimulation()
base.setValueFloat(base.STOP_AT, spec["stop_at"])
sim = sph.Simulation.getCurrent()
fm = sim.getFluidModel(0)
while rec and rec[0] <= 0.0:
    rec.pop(0)
    snap(0.0)
t1 = time.perf_counter()
base.runSimulation()
params = {"simulation": dump(sim), "dfsph": dump(sim.getTimeStep()), "fluid": dump(fm),
          "viscosity": dump(fm.getViscosityBase()) if fm.getViscosityBase() is not None else {},
          "xsph": dump(fm.getXSPH()) if fm.getXSPH() is not None else {},
          "time": dump(sph.TimeManager.getCurrent())}
x, v = fluid()
n = len(x)
np.savez_compressed(spec["npz"], t=np.array(snaps["t"]), x=np.array(snaps["x"]), v=np.array(snaps["v"]),
                    step_t=np.array(times), step_dt=np.array(dts), its=np.array(its), itsv=np.array(itsv),
                    stamps=np.array(stamps), cpu_stamps=np.array(cpu_stamps), stats=np.array(stats).reshape(-1, 5),
                    boundary_x=bnd.get("x", np.zeros((0, 2))), boundary_volume=bnd.get("volume", np.zeros(0)))
res = {"fluid_particles": int(n), "boundary_particles": int(len(bnd.get("x", []))), "steps": len(stamps),
       "init_s": t1 - t0, "run_start": t1, "run_s": (stamps[-1] - t1) if stamps else 0.0, "t_end": float(sph.TimeManager.getCurrent().getTime()),
       "finite": bool(np.isfinite(x).all()), "params": params}
print("RESULT " + json.dumps(res), flush=True)
base.cleanup()
'''


def run_worker(scene: dict, *, stop_at: float, venv=DEFAULT_VENV, python: str = "python3", threads: int = 1,
               wait_policy: str = "PASSIVE", record_times=(), track: bool = False, timeout: float = 600.0,
               files: dict | None = None, tag: str = "sph") -> dict:
    """Run a SPlisHSPlasH scene (``scene_json``'s dict; its ``geometryFile`` names a key of ``files``,
    {name: text}, written next to it) up to ``stop_at`` seconds.

    Returns the worker's RESULT dict (``init_s``: scene loading and fluid sampling; ``run_start``: the
    worker's perf_counter when stepping began, the clock of ``stamps``) plus numpy arrays: ``t`` (K,), ``x``/``v`` (K, N, 2) snapshots at
    the first step ending at or after each of ``record_times``; per step ``step_t``, ``step_dt``,
    ``its``, ``itsv``, ``stamps`` (perf_counter after each step), ``cpu_stamps`` (the process's CPU time then:
    time.process_time, all its threads), ``stats`` (steps, 5) = (t, x_max,
    y_max, mean |v|, max |v|) with ``track``; ``boundary_x`` (M, 2), ``boundary_volume`` (M,);
    ``ld_preload``, ``version``. Raises RuntimeError with one line when it cannot run.
    """
    venv = Path(venv)
    ensure_sph_venv(venv, python)
    env, pre = sph_env(venv, threads, wait_policy)
    with tempfile.TemporaryDirectory(prefix=f"{tag}_") as tmp:
        scene = json.loads(json.dumps(scene))
        for name, text in (files or {}).items():
            Path(tmp, name).write_text(text)
        for rb in scene.get("RigidBodies", []):
            if not os.path.isabs(rb["geometryFile"]):
                rb["geometryFile"] = os.path.join(tmp, rb["geometryFile"])
        scene_path = os.path.join(tmp, "scene.json")
        Path(scene_path).write_text(json.dumps(scene, indent=1))
        worker = os.path.join(tmp, "worker.py")
        Path(worker).write_text(_WORKER)
        npz = os.path.join(tmp, "out.npz")
        spec = {"scene": scene_path, "outdir": os.path.join(tmp, "out"), "stop_at": float(stop_at),
                "record_times": [float(t) for t in record_times], "track": bool(track), "npz": npz}
        spec_path = os.path.join(tmp, "spec.json")
        Path(spec_path).write_text(json.dumps(spec))
        try:
            r = subprocess.run([str(venv / "bin" / "python"), worker, spec_path], env=env, capture_output=True,
                               text=True, timeout=timeout, cwd=tmp)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"SPlisHSPlasH ran past its timeout of {timeout:g} s")
        line = [s for s in r.stdout.splitlines() if s.startswith("RESULT ")]
        if r.returncode != 0 or not line:
            hint = "" if pre else " (no pysplishsplash.libs/libGL* found to LD_PRELOAD)"
            tail = [s for s in (r.stderr + r.stdout).strip().splitlines() if s.strip()][-1:]
            raise RuntimeError(f"SPlisHSPlasH worker {signal_text(r.returncode)}{hint}"
                               + (f": {tail[0][:200]}" if tail else ""))
        res = json.loads(line[-1][len("RESULT "):])
        with np.load(npz) as d:
            res.update({k: d[k] for k in d.files})
    res["ld_preload"] = [os.path.basename(p) for p in pre]
    ver = [s for s in r.stdout.splitlines() if "SPlisHSPlasH version" in s]
    if ver:
        res["version"] = ver[0].split(":")[-1].strip()
    return res


def effective_settings(res: dict) -> dict:
    """The settings SPlisHSPlasH actually ran with (read back from the simulation), in a few keys."""
    p = res.get("params", {})
    d, s, f, v, x = (p.get(k, {}) for k in ("dfsph", "simulation", "fluid", "viscosity", "xsph"))
    return {"maxError_pct": d.get("maxError"), "maxErrorV_pct": d.get("maxErrorV"),
            "minIterations": d.get("minIterations"), "maxIterations": d.get("maxIterations"),
            "boundaryHandlingMethod": s.get("boundaryHandlingMethod"), "cflMethod": s.get("cflMethod"),
            "viscosityMethod": f.get("viscosityMethod"), "viscosity_nu": v.get("viscosity"),
            "viscosityBoundary": v.get("viscosityBoundary"), "xsph": x.get("xsph"), "xsphBoundary": x.get("xsphBoundary"),
            "density0": f.get("density0")}


def speed_at(res: dict, times) -> dict:
    """{t: (mean |v|, max |v|, actual time)} of the fluid snapshots nearest each requested time."""
    out = {}
    ts = np.asarray(res["t"])
    for t in times:
        if len(ts) == 0:
            continue
        k = int(np.argmin(np.abs(ts - t)))
        s = np.linalg.norm(res["v"][k], axis=-1)
        out[t] = (float(s.mean()), float(s.max()), float(ts[k]))
    return out
