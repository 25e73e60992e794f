"""Concurrent ``datagen generate`` runs into one folder, repeated: does anything corrupt the dataset?

Each trial starts fresh in its own folder and runs one of these patterns (cycled over the trials):

* ``together``  — two runs started at the same instant;
* ``stagger``   — the second started 0.3 s / 1 s / 3 s after the first (inside the first's start-up,
  its first batch, later batches or assembly);
* ``kill+race`` — a run killed with SIGKILL after its first job is recorded, then two resumes started
  together on the folder it left.

When every process has ended, one more plain ``generate`` resumes the folder if none of them finished
it. The trial's outcome is then:

* ``clean``   — the manifest says complete, every chunk of every split file reads back, and the
  trajectories equal a reference run's (arrays and attributes; wall-clock attributes left out, so
  that older datagen versions can be measured too); ``bytes`` also says whether the split files and
  metadata.json are identical to the reference byte for byte;
* ``corrupt`` — the folder says complete but a chunk does not read or the content differs;
* ``wedged``  — even the follow-up resume fails.

Every process that ends with rc 1 must say "in use by pid" (a refusal); any other failure is listed.
Repeated trials live here, not in CI (the test suite has one bounded race).

    python benchmarks/validation/datagen_race.py [--trials 8] [--src REPO] [--work DIR] [--json out.json]

``--src`` runs the datagen of another checkout (e.g. the commit before the locks) for a before/after.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from benchmarks.lib import ROOT
SPLITS = ("train", "valid", "test")
VOLATILE = {"solver_s_per_frame"}
PATTERNS = ["together", "stagger 0.3 s", "stagger 1 s", "kill+race", "together", "stagger 3 s", "kill+race",
            "together", "stagger 1 s", "kill+race"]


def _args(src: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "datagen", "generate", str(src / "configs" / "datagen" / "smoke.yaml"),
            "--out", str(out), "--quiet", "--scene-set", "method=ours", "--scene-set", "t_end=0.2"]


def _start(src: Path, out: Path, env_extra=None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE", **(env_extra or {}))
    return subprocess.Popen(_args(src, out), cwd=src, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(procs, timeout=600) -> list[tuple[int, str]]:
    out = []
    try:
        for p in procs:
            _, err = p.communicate(timeout=timeout)
            out.append((p.returncode, err.strip()))
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    return out


def _content(d: Path) -> tuple[str | None, str]:
    """(sha256 of every array and non-volatile attribute of the split files, problem or '')."""
    h = hashlib.sha256()
    for split in SPLITS:
        p = d / f"{split}.h5"
        if not p.is_file():
            return None, f"{split}.h5 missing"
        try:
            with h5py.File(p, "r") as f:
                def visit(name, obj):
                    h.update(name.encode())
                    if isinstance(obj, h5py.Dataset):
                        h.update(np.ascontiguousarray(obj[()]).tobytes())
                    for k in sorted(obj.attrs):
                        if k not in VOLATILE:
                            h.update(k.encode() + np.asarray(obj.attrs[k]).tobytes())
                f.visititems(visit)
        except Exception as e:  # noqa: BLE001 - an unreadable chunk is the finding
            return None, f"{split}.h5 unreadable: {(str(e).splitlines() or [type(e).__name__])[0]}"
    return h.hexdigest(), ""


def _bytes(d: Path) -> str:
    h = hashlib.sha256()
    for name in ("train.h5", "valid.h5", "test.h5", "metadata.json"):
        p = d / name
        h.update(p.read_bytes() if p.is_file() else b"-")
    return h.hexdigest()


def _complete(d: Path) -> bool:
    try:
        return bool(json.loads((d / "manifest.json").read_text()).get("complete"))
    except (OSError, ValueError):
        return False


def trial(src: Path, d: Path, pattern: str) -> dict:
    t0 = time.perf_counter()
    if pattern == "together":
        res = _finish([_start(src, d), _start(src, d)])
    elif pattern.startswith("stagger"):
        a = _start(src, d)
        time.sleep(float(pattern.split()[1]))
        res = _finish([a, _start(src, d)])
    elif pattern == "kill+race":
        a = _start(src, d)
        try:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and a.poll() is None:
                try:
                    if json.loads((d / "manifest.json").read_text()).get("jobs"):
                        break
                except (OSError, ValueError):
                    pass
                time.sleep(0.02)
        finally:
            if a.poll() is None:
                os.killpg(a.pid, signal.SIGKILL)
            a.wait()
        res = [(a.returncode, "(killed after its first job)")] + _finish([_start(src, d), _start(src, d)])
    else:
        raise ValueError(pattern)
    followup = None
    if not any(rc == 0 for rc, _ in res) or not _complete(d):
        followup = _finish([_start(src, d)])[0]
    digest, problem = _content(d)
    if followup is not None and followup[0] != 0 and not _complete(d):
        outcome = "wedged"
    elif not _complete(d) or problem or digest is None:
        outcome = "corrupt"
    else:
        outcome = "clean"
    refusals = [err for rc, err in res if rc == 1 and "in use by pid" in err]
    other = [f"rc {rc}: {(err.splitlines() or [''])[-1][:120]}" for rc, err in res
             if rc not in (0, -9) and not (rc == 1 and "in use by pid" in err)]
    return {"pattern": pattern, "rcs": [rc for rc, _ in res], "refused": len(refusals),
            "refusal": refusals[0].splitlines()[-1] if refusals else "",
            "followup_rc": followup[0] if followup else None,
            "outcome": outcome, "problem": problem, "digest": digest, "bytes": _bytes(d), "other_errors": other,
            "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--src", default=str(ROOT), help="checkout whose datagen runs (default: this one)")
    ap.add_argument("--work", default=None, help="folder for the trials (default: a temporary one, removed)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    src = Path(a.src).resolve()
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="datagen-race-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        ref = work / "reference"
        shutil.rmtree(ref, ignore_errors=True)
        rc, err = _finish([_start(src, ref)])[0]
        if rc != 0:
            print(f"reference run failed (rc {rc}): {err.splitlines()[-1:]}", file=sys.stderr)
            return 1
        ref_digest, _ = _content(ref)
        ref_bytes = _bytes(ref)
        rows = []
        for k in range(a.trials):
            d = work / f"trial-{k:02d}"
            shutil.rmtree(d, ignore_errors=True)
            r = trial(src, d, PATTERNS[k % len(PATTERNS)])
            if r["outcome"] == "clean" and r["digest"] != ref_digest:
                r["outcome"], r["problem"] = "corrupt", "content differs from the reference"
            r["same_bytes"] = r["bytes"] == ref_bytes
            rows.append(r)
            print(f"trial {k}: {r['pattern']:13} rcs {r['rcs']} -> {r['outcome']}", file=sys.stderr, flush=True)
    finally:
        if not a.work:
            shutil.rmtree(work, ignore_errors=True)
    hdr = f"{'trial':>5}  {'pattern':13}  {'exit codes':14}  {'refused':>7}  {'follow-up':>9}  {'outcome':8}  " \
          f"{'bytes':5}  {'s':>5}  note"
    print(f"datagen race: {a.trials} trials, datagen from {src}")
    print(hdr)
    print("-" * len(hdr))
    for k, r in enumerate(rows):
        note = r["problem"] or "; ".join(r["other_errors"]) or r["refusal"]
        print(f"{k:>5}  {r['pattern']:13}  {str(r['rcs']):14}  {r['refused']:>7}  "
              f"{'-' if r['followup_rc'] is None else r['followup_rc']:>9}  {r['outcome']:8}  "
              f"{'same' if r['same_bytes'] else 'diff':5}  {r['seconds']:5.1f}  {note[:90]}")
    summary = {o: sum(r["outcome"] == o for r in rows) for o in ("clean", "corrupt", "wedged")}
    summary["refusals"] = sum(r["refused"] for r in rows)
    summary["other_errors"] = sum(len(r["other_errors"]) for r in rows)
    summary["byte_identical"] = sum(r["same_bytes"] for r in rows)
    print(f"\n{summary['clean']} clean, {summary['corrupt']} corrupt, {summary['wedged']} wedged; "
          f"{summary['refusals']} refusals ('in use by pid'), {summary['other_errors']} other errors; "
          f"{summary['byte_identical']}/{len(rows)} byte-identical to the reference")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"src": str(src), "trials": rows, "summary": summary}, indent=2))
    return 0 if summary["corrupt"] == summary["wedged"] == summary["other_errors"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
