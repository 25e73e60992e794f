#!/usr/bin/env bash
# Round trip: a fresh torchsph smoke dataset, trained and evaluated by LagrangeBench 0.2.0 unmodified.
#
#   bash benchmarks/validation/lagrangebench_roundtrip.sh [STEPS [SWEEP]]   (default STEPS=300,
#        SWEEP=configs/datagen/smoke.yaml; configs/datagen/smoke_emitter.yaml has an inflow emitter)
#
# 1. A virtualenv with LagrangeBench 0.2.0 and the pins known to work together (wheels only;
#    its wheels say Python <= 3.11, so --ignore-requires-python on 3.11.x patch releases; its
#    torch==2.3.1+cpu requirement is replaced by the torch already used here, so the package
#    itself and jax-sph are installed --no-deps). Reused if present: $LB_VENV, default
#    runs/lb-venv. `wget` (imported at top level by lagrangebench.data) ships only as a
#    one-file source distribution, so it is the one package not installed from a wheel.
# 2. `datagen generate SWEEP` into a new temporary folder, with this checkout's datagen
#    ($TORCHSPH_PY, default .venv/bin/python).
# 3. LagrangeBench's own neighbour list checked against the real radius graph (no edge touching padding,
#    nor an emitter's row that is parked outside the container until it is emitted);
#    LagrangeBench's GNS trained with its defaults (default neighbour backend jaxmd_vmap,
#    input_seq_length 6, noise, pushforward schedule, batch size, optimiser) except the length
#    of training and how often it logs/evaluates, then its inference on the test split; its
#    rollout metrics are printed (MSE5, MSE<n> = the n-step rollout loss, n = 20 by default, Sinkhorn, e_kin).
#    (With jax-sph 0.0.3, LagrangeBench 0.2.0's case_builder calls jax-md's cell-list
#    neighbor_list, which swallows the backend name as an unused keyword: that is the path.)
#
# Minutes on 2 CPU cores (the venv install once, several GB). Never run in CI: it needs
# the network for the first install and is a benchmark, not a test.
#
# The reference run of issue 22 item 5 (python -m surrogate.study runs it) sets, in the environment:
#   LB_DATA=DIR          train on this dataset (e.g. the shipped checkpoint's) instead of a fresh smoke one
#   LB_LATENT, LB_MP_STEPS, LB_MLP_LAYERS   a GNS of a size comparable to ours (default: LagrangeBench's)
#   LB_ROLLOUT_STEPS=-1  full test rollouts: every frame after the input window (default 20, LagrangeBench's)
#   LB_OUT=DIR           keep the results: DIR/lb_metrics.json (its own metrics per test rollout) and
#                        DIR/rollouts/rollout_<i>.npz (predicted and true positions, (T, N, D), all rows)
# Its inputs are positions only (and the particle type): no phase fractions, no material parameters.
set -euo pipefail

if [[ -n "${CI:-}" ]]; then
    echo "lagrangebench_roundtrip: not run in CI (a benchmark with a multi-GB install)" >&2
    exit 2
fi
STEPS="${1:-300}"
SWEEP="${2:-configs/datagen/smoke.yaml}"
if ! [[ "$STEPS" =~ ^[0-9]+$ ]] || (( STEPS < 1 )); then
    echo "lagrangebench_roundtrip: STEPS must be a positive integer, got '$STEPS'" >&2
    exit 2
fi
REPO="$(cd "$(dirname "$0")/../.." && pwd)"
VENV="${LB_VENV:-$REPO/runs/lb-venv}"
TORCHSPH_PY="${TORCHSPH_PY:-$REPO/.venv/bin/python}"
if [[ ! -x "$TORCHSPH_PY" ]]; then
    echo "lagrangebench_roundtrip: no torchsph python at $TORCHSPH_PY (make venv, or set TORCHSPH_PY)" >&2
    exit 2
fi
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
export XLA_FLAGS="${XLA_FLAGS:---xla_force_host_platform_device_count=1}" JAX_PLATFORMS=cpu

PINS=(jax==0.4.29 jaxlib==0.4.29 "numpy<2" scipy==1.13.1 dm-haiku==0.0.12 flax==0.8.5
      orbax-checkpoint==0.5.20 chex==0.1.86 ott-jax==0.4.6 jraph==0.0.6.dev0 e3nn-jax==0.20.3
      optax==0.1.7 jmp matscipy omegaconf cloudpickle h5py PyYAML absl-py pandas wandb pyvista
      torch==2.13.0)
STAMP="$VENV/.lagrangebench-0.2.0"
if [[ ! -f "$STAMP" ]]; then
    echo "== installing LagrangeBench 0.2.0 into $VENV"
    [[ -x "$VENV/bin/python" ]] || python3 -m venv "$VENV"
    LOG="$VENV/install.log"
    {
        "$VENV/bin/pip" install --only-binary :all: --ignore-requires-python "${PINS[@]}" &&
        "$VENV/bin/pip" install --no-deps --only-binary :all: --ignore-requires-python \
            lagrangebench==0.2.0 jax-sph==0.0.3 &&
        "$VENV/bin/pip" install wget==3.2
    } > "$LOG" 2>&1 || { tail -n 20 "$LOG" >&2; echo "lagrangebench_roundtrip: install failed (log: $LOG)" >&2; exit 1; }
    "$VENV/bin/python" -c "import lagrangebench, jax; assert lagrangebench.__version__ == '0.2.0', lagrangebench.__version__"
    "$VENV/bin/pip" freeze > "$VENV/freeze.txt"
    echo "   installed: $(grep -E '^(lagrangebench|jax|jaxlib|jax-sph|dm-haiku|ott-jax|numpy|torch)==' "$VENV/freeze.txt" | tr '\n' ' ')"
    printf '%s\n' "${PINS[@]}" > "$STAMP"
fi

WORK="$(mktemp -d "${TMPDIR:-/tmp}/lb-roundtrip.XXXXXX")"
echo "== work folder $WORK"
t0=$(date +%s)
if [[ -n "${LB_DATA:-}" ]]; then
    echo "== dataset $LB_DATA"
    ln -s "$(cd "$LB_DATA" && pwd)" "$WORK/data"
else
    echo "== datagen generate $SWEEP (fresh)"
    [[ "$SWEEP" = /* ]] || SWEEP="$REPO/$SWEEP"
    PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}" "$TORCHSPH_PY" -m datagen.cli generate \
        "$SWEEP" --out "$WORK/data" --quiet
fi
PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}" "$TORCHSPH_PY" -m datagen.cli validate "$WORK/data"
t1=$(date +%s)
export LB_OUT="${LB_OUT:-}" LB_LATENT="${LB_LATENT:-}" LB_MP_STEPS="${LB_MP_STEPS:-}" LB_MLP_LAYERS="${LB_MLP_LAYERS:-}"
export LB_ROLLOUT_STEPS="${LB_ROLLOUT_STEPS:-20}"

echo "== LagrangeBench 0.2.0: train GNS for $STEPS steps, then infer on the test split"
cd "$WORK"
"$VENV/bin/python" - "$WORK" "$STEPS" <<'PY'
import json
import os
import sys
import time

work, steps = sys.argv[1], int(sys.argv[2])
from omegaconf import OmegaConf

import lagrangebench
from lagrangebench.defaults import defaults
from lagrangebench.evaluate import averaged_metrics  # noqa: F401  (the runner prints with it)
from lagrangebench.runner import train_or_infer

meta = json.load(open(os.path.join(work, "data", "metadata.json")))
print(f"lagrangebench {lagrangebench.__version__}; dataset: {meta['num_trajs_train']} train / "
      f"{meta['num_trajs_valid']} valid / {meta['num_trajs_test']} test trajectories, "
      f"{meta['num_particles_max']} particles each, {meta['sequence_length_train']} frames, "
      f"R = {meta['default_connectivity_radius']}, bounds {meta['bounds']}, dx {meta['dx']}")
# LagrangeBench's own neighbour list (default backend) on the first window of every training
# trajectory: exactly the real pairs within R (self-loops included), no edge touching padding.
import jax
import numpy as np
from lagrangebench import case_builder
from lagrangebench.data import H5Dataset

data_train = H5Dataset("train", dataset_path=os.path.join(work, "data"), name="torchsph_smoke",
                       input_seq_length=defaults.model.input_seq_length,
                       extra_seq_length=defaults.train.pushforward.unrolls[-1])
bounds = np.asarray(meta["bounds"])
case = case_builder(box=bounds[:, 1] - bounds[:, 0], metadata=meta,
                    input_seq_length=defaults.model.input_seq_length)
R, per_traj = meta["default_connectivity_radius"], data_train.num_samples // len(data_train.traj_keys)
for t in range(len(data_train.traj_keys) if meta["num_particles_max"] <= 4000 else 1):  # brute force: O(N²)
    pos, ptype = data_train[t * per_traj]
    _, _, _, nbrs = case.allocate(jax.random.PRNGKey(0), (pos, ptype))
    recv, send = (np.asarray(a) for a in nbrs.idx)
    keep = recv < ptype.shape[0]
    recv, send, pad = recv[keep], send[keep], np.asarray(ptype) == -1
    x = np.asarray(pos[:, defaults.model.input_seq_length - 1], np.float64)
    pad = pad | ((x < bounds[:, 0]) | (x > bounds[:, 1])).any(1)  # and emitter rows parked outside
    x = x[~pad]
    brute = int((np.linalg.norm(x[:, None] - x[None], axis=-1) < R).sum())
    touching = int((pad[recv] | pad[send]).sum())
    print(f"neighbour list, train trajectory {t}: {int(pad.sum())} padding nodes, {len(recv)} edges "
          f"({touching} touching padding); real pairs within R: {brute}")
    if touching or len(recv) != brute:
        sys.exit("LagrangeBench's neighbour list differs from the real radius graph")

# LagrangeBench's defaults, except: how long to train and how often to log/evaluate/checkpoint,
# evaluation on every (few) valid/test trajectory, and the test split for the final inference.
model = {"name": "gns"}
for env, key in (("LB_LATENT", "latent_dim"), ("LB_MP_STEPS", "num_mp_steps"), ("LB_MLP_LAYERS", "num_mlp_layers")):
    if os.environ.get(env):
        model[key] = int(os.environ[env])
out_dir = os.environ.get("LB_OUT") or ""
# LB_ROLLOUT_STEPS=-1: the whole test trajectory after the input window (LagrangeBench 0.2.0 takes the
# rollout length as the datasets' extra_seq_length, which must be a positive number of frames)
n_rollout = int(os.environ.get("LB_ROLLOUT_STEPS") or 20)
if n_rollout < 0:
    # LagrangeBench builds the valid split with the same length: the shorter of the two splits
    n_rollout = min(int(meta[f"sequence_length_{k}"]) for k in ("valid", "test")
                    if int(meta.get(f"num_trajs_{k}") or 0) > 0) - defaults.model.input_seq_length
if n_rollout < 1:
    sys.exit(f"lagrangebench_roundtrip: no frame to roll out after the {defaults.model.input_seq_length}-frame window")
rollout_dir = os.path.join(out_dir or work, "rollouts")
cfg = OmegaConf.merge(defaults, OmegaConf.create({
    "mode": "all",
    "dataset": {"src": os.path.join(work, "data"), "name": "torchsph_smoke"},
    "model": model,
    "train": {"step_max": steps},
    "logging": {"log_steps": max(1, steps // 6), "eval_steps": steps, "ckp_dir": os.path.join(work, "ckp")},
    "eval": {"test": True, "train": {"n_trajs": -1}, "infer": {"n_trajs": -1}, "rollout_dir": rollout_dir,
             "n_rollout_steps": n_rollout},
}))
print("neighbour backend:", cfg.neighbors.backend, "| model:", cfg.model.name, "latent", cfg.model.latent_dim,
      "mp steps", cfg.model.num_mp_steps, "| batch", cfg.train.batch_size, "| noise", cfg.train.noise_std,
      "| dtype", cfg.dtype, flush=True)
t = time.time()
train_or_infer(cfg)
print(f"LagrangeBench train + infer: {time.time() - t:.0f} s")

import glob
import pickle

import numpy as np

files = sorted(glob.glob(os.path.join(rollout_dir, "**", "metrics*.pkl"), recursive=True)) or \
    sorted(glob.glob(os.path.join(work, "rollout", "**", "metrics*.pkl"), recursive=True))
if not files:
    sys.exit("no metrics file written by LagrangeBench's inference")
with open(files[-1], "rb") as fh:
    per = pickle.load(fh)
if out_dir:  # keep them in plain numpy / JSON, readable without jax
    for f in sorted(glob.glob(os.path.join(os.path.dirname(files[-1]), "rollout_*.pkl"))):
        with open(f, "rb") as fh:
            r = pickle.load(fh)
        np.savez(f[:-4] + ".npz", predicted=np.asarray(r["predicted_rollout"]),
                 true=np.asarray(r["ground_truth_rollout"]))
    plain = lambda v: np.asarray(v).tolist() if hasattr(v, "shape") else (  # noqa: E731
        {k: plain(x) for k, x in v.items()} if isinstance(v, dict) else v)
    json.dump({"lagrangebench": lagrangebench.__version__, "steps": steps, "model": dict(cfg.model),
               "train": {"batch_size": cfg.train.batch_size, "noise_std": cfg.train.noise_std},
               "n_rollout_steps": int(cfg.eval.n_rollout_steps), "input_seq_length": int(cfg.model.input_seq_length),
               "metrics_file": files[-1], "per_rollout": {k: plain(v) for k, v in per.items()}},
              open(os.path.join(out_dir, "lb_metrics.json"), "w"), indent=1)
mse_n = f"MSE{cfg.eval.n_rollout_steps}"  # LagrangeBench's rollout mse, over the whole rollout
rows = {"MSE5": [], mse_n: [], "Sinkhorn": [], "e_kin MSE": []}
rollouts = [r for r in per.values() if isinstance(r, dict) and "mse5" in r]
for r in rollouts:  # a metric LagrangeBench did not write for a rollout (e.g. Sinkhorn) reads NaN
    rows["MSE5"].append(float(np.mean(r["mse5"])))
    rows[mse_n].append(float(np.mean(r["mse"])))
    rows["Sinkhorn"].append(float(np.mean(r["sinkhorn"])) if "sinkhorn" in r else float("nan"))
    rows["e_kin MSE"].append(float(np.mean(r["e_kin"]["mse"])) if isinstance(r.get("e_kin"), dict) else float("nan"))
print(f"LagrangeBench rollout metrics on the test split ({len(rollouts)} rollouts of {cfg.eval.n_rollout_steps} steps, {files[-1]}; "
      f"keys of the first: {sorted(rollouts[0]) if rollouts else []}):")
for k, v in rows.items():
    print(f"  {k:10s} {np.nanmean(v) if np.isfinite(v).any() else float('nan'):.4e}   "
          f"(per rollout: {', '.join(f'{x:.3e}' for x in v)})")
PY
t2=$(date +%s)
echo "== timings: datagen $((t1 - t0)) s, LagrangeBench $((t2 - t1)) s, total $((t2 - t0)) s"
