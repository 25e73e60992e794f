"""Lazy HDF5 windows of a torchsph dataset (architecture.md §5) and the Lightning DataModule.

A dataset directory holds ``train.h5``, ``valid.h5``, ``test.h5`` (groups ``"00000"``… with
``position (T,N,D)``, ``alpha (T,N,K)``, ``particle_type (N,)`` and scene attributes) and
``metadata.json``. Nothing is loaded into RAM up front: a sample is a window of
``history + 1 + horizon`` consecutive frames read from the file when it is asked for; files
are opened once per worker process.

Units: positions as stored (the container frame of datagen layout v2); velocities and
accelerations are finite differences over stored frames with unit step (LagrangeBench
convention), matching ``vel_*``/``acc_*`` of the metadata. Padding rows (``particle_type``
−1, trailing, written so LagrangeBench sees one particle count) are never read.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional

import h5py
import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from .errors import SurrogateError

__all__ = ["load_metadata", "TrajectoryFile", "WindowDataset", "collate_windows",
           "SurrogateDataModule", "dataset_info_from_metadata", "add_random_walk_noise",
           "SPLITS", "calibrated_noise_std", "mirror_windows"]

SPLITS = ("train", "valid", "test")
REQUIRED_KEYS = ("dim", "dt", "write_every", "bounds", "default_connectivity_radius",
                 "vel_mean", "vel_std", "acc_mean", "acc_std", "num_phases", "param_names")


def load_metadata(root) -> dict:
    """Read and check ``metadata.json`` of a dataset directory (SurrogateError if it is not one)."""
    root = Path(root)
    if not root.is_dir():
        raise SurrogateError(f"data root {str(root)!r} is not a directory")
    from datagen.dataset import read_metadata
    from datagen.errors import DatagenError

    mpath = root / "metadata.json"
    try:
        meta = read_metadata(root)  # one reader for datagen and the surrogate
    except DatagenError as exc:
        raise SurrogateError(str(exc)) from None
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise SurrogateError(f"{mpath} lacks keys: {', '.join(missing)}")
    if not any((root / f"{s}.h5").is_file() for s in SPLITS):
        raise SurrogateError(f"{str(root)!r} is not a dataset: no train.h5/valid.h5/test.h5")
    if any(meta.get("periodic_boundary_conditions") or []):
        raise SurrogateError("periodic boundaries are not supported by the surrogate yet")
    return meta


class TrajectoryFile:
    """One split file: trajectory keys, lengths, particle counts (real, and ``num_rows`` with
    padding) and scene attributes.

    The h5py handle is opened lazily and re-opened after a fork (DataLoader workers).
    """

    def __init__(self, path, param_names: list[str]):
        self.path = Path(path)
        if not self.path.is_file():
            raise SurrogateError(f"split file {self.path} does not exist")
        self.param_names = list(param_names)
        self._file = None
        self._pid = None
        try:
            with h5py.File(self.path, "r") as f:
                self.keys = sorted(k for k in f.keys() if isinstance(f[k], h5py.Group))
                self.lengths, self.num_particles, self.params, self.attrs = [], [], [], []
                self.num_rows = []  # particle rows including LagrangeBench padding
                for k in self.keys:
                    g = f[k]
                    for name in ("position", "alpha", "particle_type"):
                        if name not in g:
                            raise SurrogateError(f"{self.path}:{k} has no {name!r} dataset")
                    t, n, _ = g["position"].shape
                    self.lengths.append(int(t))
                    self.num_rows.append(int(n))
                    self.num_particles.append(_real_count(g["particle_type"][()]))
                    attrs = {a: _plain(g.attrs[a]) for a in g.attrs}
                    absent = [p for p in self.param_names if p not in attrs]
                    if absent:
                        raise SurrogateError(
                            f"{self.path}:{k} lacks scene parameters {', '.join(absent)}")
                    self.params.append([float(attrs[p]) for p in self.param_names])
                    self.attrs.append(attrs)
        except OSError as exc:
            raise SurrogateError(f"cannot read {self.path}: {exc}") from None

    def __len__(self):
        return len(self.keys)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_file"] = None
        return d

    def file(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            self._file = h5py.File(self.path, "r")
            self._pid = os.getpid()
        return self._file

    def read(self, i: int, start: int = 0, stop: Optional[int] = None) -> dict:
        """Frames [start, stop) of trajectory ``i`` as particle-major tensors."""
        g = self.file()[self.keys[i]]
        sl = slice(start, stop)
        n = self.num_particles[i]  # real particles; LagrangeBench padding rows (type -1) trail them
        pos = torch.from_numpy(np.asarray(g["position"][sl, :n], np.float32)).transpose(0, 1)
        alpha = torch.from_numpy(np.asarray(g["alpha"][sl, :n], np.float32)).transpose(0, 1)
        return {
            "position": pos.contiguous(),                     # (N, L, D)
            "alpha": alpha.contiguous(),                      # (N, L, K)
            "particle_type": torch.from_numpy(np.asarray(g["particle_type"][:n], np.int64)),
            "params": torch.tensor(self.params[i], dtype=torch.float32),
        }


def _real_count(particle_type) -> int:
    """Real particles of a trajectory (datagen layout v2 pads with trailing type −1 rows)."""
    from datagen.errors import DatagenError
    from datagen.lagrangebench import real_count

    try:
        return real_count(particle_type)
    except DatagenError as exc:
        raise SurrogateError(str(exc)) from None


def _plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


class WindowDataset(Dataset):
    """Windows of ``history + 1 + horizon`` consecutive frames of every trajectory.

    Args:
        traj: the split file.
        history: C, number of input velocities (C + 1 input positions).
        horizon: target frames after the inputs (1 + pushforward steps, or rollout length).
        stride: spacing of window starts; ``max_windows_per_traj`` caps starts per trajectory
            (spread evenly), used for validation rollouts.
    """

    def __init__(self, traj: TrajectoryFile, history: int, horizon: int, stride: int = 1,
                 max_windows_per_traj: Optional[int] = None):
        self.traj, self.length = traj, history + 1 + horizon
        self.index = []
        for i, t in enumerate(traj.lengths):
            starts = list(range(0, t - self.length + 1, max(stride, 1)))
            if max_windows_per_traj and len(starts) > max_windows_per_traj:
                pick = np.linspace(0, len(starts) - 1, max_windows_per_traj).round().astype(int)
                starts = [starts[p] for p in pick]
            self.index += [(i, s) for s in starts]

    def __len__(self):
        return len(self.index)

    def __getitem__(self, k):
        i, s = self.index[k]
        return self.traj.read(i, s, s + self.length)


def collate_windows(items: list[dict]) -> dict:
    """Concatenate the particles of several windows into one flat batch (PyG style)."""
    out = {key: torch.cat([it[key] for it in items]) for key in
           ("position", "alpha", "particle_type")}
    out["batch"] = torch.cat([torch.full((it["position"].shape[0],), b, dtype=torch.long)
                              for b, it in enumerate(items)])
    out["params"] = torch.stack([it["params"] for it in items])
    return out


def add_random_walk_noise(batch: dict, history: int, noise_std: float,
                          alpha_noise_std: float = 0.0, generator=None) -> dict:
    """GNS random-walk noise on the input positions [SGGP20 §4].

    Velocity noise with per-step std ``noise_std / sqrt(C)`` is accumulated over the C input
    velocities (so the last input velocity has std ``noise_std``) and integrated into position
    noise; target frames receive the noise of the last input position, so the acceleration
    target corrects the noisy velocity. Kinematic particles stay exact. Optional α noise:
    zero-sum Gaussian on the current α (then clamped and renormalised).
    """
    pos = batch["position"]
    n, length, d = pos.shape
    fluid = (batch["particle_type"] == 0).to(pos.dtype).view(n, 1, 1)
    out = dict(batch)
    if noise_std > 0:
        step = torch.randn(n, history, d, device=pos.device, dtype=pos.dtype,
                           generator=generator) * (noise_std / math.sqrt(history))
        walk = torch.cat([torch.zeros_like(step[:, :1]), step.cumsum(1).cumsum(1)], dim=1)
        tail = walk[:, -1:].expand(n, length - history - 1, d)
        out["position"] = pos + fluid * torch.cat([walk, tail], dim=1)
    if alpha_noise_std > 0:
        alpha = batch["alpha"].clone()
        a = alpha[:, history]
        eps = torch.randn(a.shape, device=a.device, dtype=a.dtype, generator=generator)
        eps = (eps - eps.mean(-1, keepdim=True)) * alpha_noise_std
        a = (a + fluid.view(n, 1) * eps).clamp(min=0)
        alpha[:, history] = a / a.sum(-1, keepdim=True).clamp(min=1e-12)
        out["alpha"] = alpha
    return out


def mirror_windows(batch: dict, axes: list, generator=None) -> dict:
    """Each window of the batch (scene of ``batch["batch"]``) mirrored along each of ``axes`` with
    probability ½: x_a → −x_a for all its particles and frames (walls included)."""
    pos = batch["position"]
    S = int(batch["params"].shape[0])
    sign = torch.ones(S, pos.shape[-1], dtype=pos.dtype, device=pos.device)
    for a in axes:
        flip = torch.rand(S, generator=generator, device=pos.device) < 0.5
        sign[flip, a] = -1.0
    out = dict(batch)
    out["position"] = pos * sign[batch["batch"]].unsqueeze(1)
    return out


def estimate_alpha_rate_std(traj: TrajectoryFile, max_trajs: int = 8) -> float:
    """Std of α[t+1] − α[t] over fluid particles of up to ``max_trajs`` trajectories."""
    s, s2, cnt = 0.0, 0.0, 0
    pick = np.linspace(0, len(traj) - 1, min(max_trajs, len(traj))).round().astype(int)
    for i in sorted(set(pick.tolist())):
        g = traj.file()[traj.keys[i]]
        fl = np.asarray(g["particle_type"][()]) == 0
        a = np.asarray(g["alpha"][()], np.float64)[:, fl]
        r = np.diff(a, axis=0)
        s += r.sum()
        s2 += (r ** 2).sum()
        cnt += r.size
    if cnt == 0:
        return 1.0
    var = max(s2 / cnt - (s / cnt) ** 2, 0.0)
    return math.sqrt(var) if var > 1e-24 else 1.0


def calibrated_noise_std(meta: dict, scale: float = 0.5) -> float:
    """``scale`` × the root-mean-square over axes of the dataset's ``acc_std`` (training split,
    dataset units per frame²): the random-walk noise std the surrogate trains with by default."""
    acc = np.asarray(meta["acc_std"], np.float64).reshape(-1)
    if not np.all(np.isfinite(acc)) or scale < 0:
        raise SurrogateError(f"cannot calibrate noise_std from acc_std = {acc.tolist()} "
                             f"(scale {scale})")
    return float(scale * math.sqrt(float((acc ** 2).mean())))


def dataset_info_from_metadata(meta: dict, *, history: int, noise_std: float,
                               alpha_rate_std: float) -> dict:
    """The facts about a dataset that the model needs (stored in the checkpoint)."""
    p = len(meta["param_names"])
    return {
        "dim": int(meta["dim"]),
        "num_phases": int(meta["num_phases"]),
        "phase_names": list(meta.get("phase_names") or []),
        "param_names": list(meta["param_names"]),
        "connectivity_radius": float(meta["default_connectivity_radius"]),
        "bounds": [list(map(float, b)) for b in meta["bounds"]],
        "frame_dt": float(meta["dt"]) * float(meta["write_every"]),
        "particle_radius": (float(meta["particle_radius"]) if meta.get("particle_radius") is not None
                            else None),
        "V0": float(meta["V0"]) if meta.get("V0") is not None else None,
        "dataset_name": str(meta.get("name", "")), "dataset_hash": str(meta.get("config_hash", "")),
        "history": int(history),
        "noise_std": float(noise_std),
        "stats": {
            "vel_mean": list(map(float, meta["vel_mean"])),
            "vel_std": list(map(float, meta["vel_std"])),
            "acc_mean": list(map(float, meta["acc_mean"])),
            "acc_std": list(map(float, meta["acc_std"])),
            "param_mean": list(map(float, meta.get("param_mean") or [0.0] * p)),
            "param_std": list(map(float, meta.get("param_std") or [1.0] * p)),
            "alpha_rate_std": float(alpha_rate_std),
        },
    }


class SurrogateDataModule(LightningDataModule):
    """Train/valid/test windows of a torchsph dataset directory.

    Args:
        root: dataset directory (``datagen generate`` output).
        history: input velocities C (GNS: 5).
        pushforward_steps: extra target frames per training window for pushforward unrolls.
        batch_size: windows per training batch (GNS: 2).
        num_workers: DataLoader workers.
        noise_std: random-walk noise std on input positions (dataset units per frame); also
            widens the model's normalisation stds. ``None`` (the default): calibrated from the
            dataset, ``noise_scale`` × rms(acc_std) of the training split (:func:`calibrated_noise_std`).
            GNS's 6.7e-4 was tuned for its own data; on ours (5 ms frames, acc_std ≈ 3e-4) it
            made the widened target std 2.4× the data's own.
        noise_scale: the calibration factor (default 0.5: the noise on the last input velocity is
            half a typical per-frame acceleration, and the widened acceleration std is
            sqrt(1 + 0.5²) = 1.12× the data's).
        alpha_noise_std: noise std on the input α (zero-sum over phases, then clamped and
            renormalised; the α target corrects it, as the acceleration target corrects the position
            noise). None: ``alpha_noise_scale`` × the training split's α-rate std.
        alpha_noise_scale: the calibration factor of ``alpha_noise_std`` (default 0: no α noise).
        mirror_axes: axes along which each training window is mirrored (x_a → −x_a for every particle,
            walls included) with probability ½, independently per window: an exact symmetry of a
            translation-invariant model whenever gravity has no component along the axis. None: none.
        val_rollout_steps: length of validation/test rollouts (clipped to the trajectories).
        val_windows_per_traj: rollout windows per validation trajectory.
        val_batch_size: rollout windows per validation batch.
        train_stride: spacing of training window starts.
        seed: seed of the noise generator (None: torch's global RNG, seeded by Lightning).
    """

    def __init__(self, root: str, history: int = 5, pushforward_steps: int = 0,
                 batch_size: int = 2, num_workers: int = 0, noise_std: Optional[float] = None,
                 noise_scale: float = 0.5, alpha_noise_std: Optional[float] = None,
                 alpha_noise_scale: float = 0.0, mirror_axes: Optional[list[int]] = None,
                 val_rollout_steps: int = 20, val_windows_per_traj: int = 1, val_batch_size: int = 1,
                 train_stride: int = 1):
        super().__init__()
        self.save_hyperparameters()
        self.root = Path(root)
        self.meta = load_metadata(self.root)
        self.history = int(history)
        if self.history < 1:
            raise SurrogateError(f"data.history must be >= 1, got {history}")
        self.pushforward_steps = int(pushforward_steps)
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.noise_std = (calibrated_noise_std(self.meta, noise_scale) if noise_std is None
                          else float(noise_std))
        if alpha_noise_scale < 0 or (alpha_noise_std is not None and alpha_noise_std < 0):
            raise SurrogateError("data.alpha_noise_std and data.alpha_noise_scale must be >= 0")
        self._alpha_noise_std = None if alpha_noise_std is None else float(alpha_noise_std)
        self.alpha_noise_scale = float(alpha_noise_scale)
        dim = int(self.meta["dim"])
        self.mirror_axes = [int(a) for a in (mirror_axes or [])]
        bad = [a for a in self.mirror_axes if not 0 <= a < dim]
        if bad:
            raise SurrogateError(f"data.mirror_axes: axis {bad[0]} of a {dim}D dataset")
        self.val_rollout_steps = int(val_rollout_steps)
        self.val_windows_per_traj = int(val_windows_per_traj)
        self.val_batch_size = int(val_batch_size)
        self.train_stride = int(train_stride)
        self._files: dict[str, TrajectoryFile] = {}
        self._info = None

    # ------------------------------------------------------------------ files
    def split(self, name: str, need: bool = True) -> TrajectoryFile:
        if name not in self._files:
            tf = TrajectoryFile(self.root / f"{name}.h5", self.meta["param_names"])
            self._files[name] = tf
        tf = self._files[name]
        if need and len(tf) == 0:
            raise SurrogateError(f"split {name!r} of {str(self.root)!r} holds no trajectories")
        return tf

    @property
    def dataset_info(self) -> dict:
        """Dataset facts for the model (dim, phases, parameters, statistics, history)."""
        if self._info is None:
            ars = self.meta.get("alpha_rate_std")
            if ars is None:
                ars = estimate_alpha_rate_std(self.split("train"))
            self._info = dataset_info_from_metadata(
                self.meta, history=self.history, noise_std=self.noise_std,
                alpha_rate_std=float(np.mean(ars)))
        return self._info

    def _rollout_horizon(self, tf: TrajectoryFile) -> int:
        h = min(self.val_rollout_steps, min(tf.lengths) - self.history - 1)
        if h < 1:
            raise SurrogateError(
                f"trajectories of {tf.path.name} are too short ({min(tf.lengths)} frames) for "
                f"history {self.history}")
        return h

    def setup(self, stage: Optional[str] = None):
        if stage in (None, "fit"):
            tr = self.split("train")
            self.train_set = WindowDataset(tr, self.history, 1 + self.pushforward_steps,
                                           self.train_stride)
            if len(self.train_set) == 0:
                raise SurrogateError(
                    f"train trajectories are too short for history {self.history} + "
                    f"{1 + self.pushforward_steps} target frames")
        if stage in (None, "fit", "validate"):
            va = self.split("valid")
            self.val_set = WindowDataset(va, self.history, self._rollout_horizon(va),
                                         stride=1, max_windows_per_traj=self.val_windows_per_traj)
        if stage in (None, "test"):
            te = self.split("test")
            self.test_set = WindowDataset(te, self.history, self._rollout_horizon(te),
                                          stride=1, max_windows_per_traj=self.val_windows_per_traj)

    def _loader(self, ds, batch_size, shuffle):
        return DataLoader(ds, batch_size=batch_size, shuffle=shuffle, collate_fn=collate_windows,
                          num_workers=self.num_workers, persistent_workers=self.num_workers > 0,
                          drop_last=False)

    def train_dataloader(self):
        return self._loader(self.train_set, self.batch_size, True)

    def val_dataloader(self):
        return self._loader(self.val_set, self.val_batch_size, False)

    def test_dataloader(self):
        return self._loader(self.test_set, self.val_batch_size, False)

    @property
    def alpha_noise_std(self) -> float:
        """The α input noise std (``alpha_noise_std``, or calibrated from the training split)."""
        if self._alpha_noise_std is None:
            self._alpha_noise_std = (self.alpha_noise_scale * float(self.dataset_info["stats"]["alpha_rate_std"])
                                     if self.alpha_noise_scale > 0 else 0.0)
        return self._alpha_noise_std

    def on_after_batch_transfer(self, batch, dataloader_idx):
        trainer = getattr(self, "trainer", None)
        if trainer is not None and trainer.training:
            if self.mirror_axes:
                batch = mirror_windows(batch, self.mirror_axes)
            batch = add_random_walk_noise(batch, self.history, self.noise_std,
                                          self.alpha_noise_std)
        return batch
