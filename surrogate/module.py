"""LightningModule: training loss, pushforward unrolls, rollout validation, optimiser.

Loss (fluid particles only): MSE of the normalised acceleration + ``alpha_loss_weight`` × MSE
of the normalised phase-fraction rate. Pushforward [TPL23]: with probability given by
``pushforward_probs`` the model is first unrolled ``u`` steps *without gradient* from the
(noisy) inputs, and the loss is taken on the step after; kinematic particles follow the
ground truth during the unroll. Validation and test log the one-step loss and the position
MSE of a ``val_rollout_steps`` rollout (``val/rollout_mse``: checkpoint on it).
"""
from __future__ import annotations

from typing import Optional

import torch
from lightning.pytorch import LightningModule

from .errors import SurrogateError
from .model import FLUID, LearnedSimulator, rollout

__all__ = ["SurrogateModule", "check_compatible"]

COMPAT_KEYS = ("dim", "num_phases", "param_names", "history")


def check_compatible(trained: dict, data: dict, what: str = "checkpoint"):
    """SurrogateError if a model trained on ``trained`` cannot run on dataset ``data``."""
    for key in COMPAT_KEYS:
        a, b = trained.get(key), data.get(key)
        if key == "history" and b is None:
            continue
        if a != b:
            if key == "history":
                raise SurrogateError(f"{what} was trained with history {a}, this run uses {b}")
            label = {"dim": "dimension", "num_phases": "phase count",
                     "param_names": "scene parameters", "history": "history"}[key]
            raise SurrogateError(f"{what} was trained on {label} {a}, the dataset has {b}")


class SurrogateModule(LightningModule):
    """GNS surrogate predicting acceleration and dα/dt.

    Args:
        dataset_info: dataset facts (linked from ``data.dataset_info`` by the CLI; if None
            they are taken from the trainer's datamodule at ``setup``).
        latent_size, hidden_size, num_layers, mlp_layers, type_embedding_size: network sizes.
        conditioning: ``concat`` or ``film`` for the per-scene material parameters.
        wall_distance: nearest-wall features as node inputs (:mod:`surrogate.model`).
        wall_feature_radius: distance, in connectivity radii, at which they saturate.
        max_num_neighbors: initial neighbour cap (grown automatically, never truncates).
        alpha_loss_weight: weight of the α-rate loss.
        lr, lr_final, lr_decay_steps: Adam with lr_final + (lr − lr_final)·0.1^(step/decay).
        weight_decay: Adam weight decay.
        pushforward_probs: weights of 0, 1, … unroll steps (length ≤ data.pushforward_steps+1);
            None: no pushforward.
        pushforward_start_step: global step before which no unroll is used.
        alpha_flux: ``gradient`` (the diffusive D_ij (α_j − α_i) plus a density-gated drift) or
            ``pair_legacy`` (the pre-issue-22 head; only to load old checkpoints):
            :mod:`surrogate.model`.
        density_feature: the solver's volume ratio φ_i − 1 as a node input.
        graph_radius: the graph's radius in particle radii (None: the dataset's connectivity radius,
            LagrangeBench's 3 r = 1.5 spacings; the solver's support is 4 r, so 4.2 covers it while
            staying off the lattice distance 2 spacings).
    """

    def __init__(self, dataset_info: Optional[dict] = None, latent_size: int = 128,
                 hidden_size: int = 128, num_layers: int = 10, mlp_layers: int = 2,
                 type_embedding_size: int = 16, conditioning: str = "concat",
                 wall_distance: bool = True, wall_feature_radius: float = 4.0,
                 max_num_neighbors: int = 32,
                 alpha_loss_weight: float = 1.0, lr: float = 1e-4, lr_final: float = 1e-6,
                 lr_decay_steps: int = 1_000_000, weight_decay: float = 0.0,
                 pushforward_probs: Optional[list[float]] = None,
                 pushforward_start_step: int = 0, alpha_flux: str = "gradient",
                 density_feature: bool = False, graph_radius: Optional[float] = None):
        super().__init__()
        if conditioning not in ("concat", "film"):
            raise SurrogateError(f"model.conditioning must be 'concat' or 'film', "
                                 f"got {conditioning!r}")
        from .model import ALPHA_FLUXES

        if alpha_flux not in ALPHA_FLUXES:
            raise SurrogateError(f"model.alpha_flux must be one of {', '.join(ALPHA_FLUXES)}, got {alpha_flux!r}")
        if graph_radius is not None and not graph_radius > 0:
            raise SurrogateError(f"model.graph_radius must be > 0 (particle radii), got {graph_radius!r}")
        self.save_hyperparameters()
        self.model: Optional[LearnedSimulator] = None
        if dataset_info is not None:
            self._build(dataset_info)

    # ------------------------------------------------------------------ construction
    def _build(self, info: dict):
        h = self.hparams
        names = list(info["param_names"])
        rho = [f"rho_{k}" for k in range(info["num_phases"])]
        r = info.get("particle_radius")
        R = info["connectivity_radius"]
        if h.get("graph_radius") is not None:
            if r is None:
                raise SurrogateError("model.graph_radius is in particle radii; the dataset records none")
            R = float(h.graph_radius) * float(r)
        self.model = LearnedSimulator(
            dim=info["dim"], num_phases=info["num_phases"], num_params=len(names),
            connectivity_radius=R, history=info["history"],
            stats=info["stats"], noise_std=info.get("noise_std", 0.0),
            latent=h.latent_size, hidden=h.hidden_size, num_layers=h.num_layers,
            mlp_layers=h.mlp_layers, type_embedding=h.type_embedding_size,
            conditioning=h.conditioning, wall_distance=h.wall_distance,
            wall_feature_radius=h.wall_feature_radius, max_num_neighbors=h.max_num_neighbors,
            alpha_flux=h.get("alpha_flux", "gradient"),
            density_index=[names.index(p) for p in rho] if all(p in names for p in rho) else None,
            density_feature=bool(h.get("density_feature", False)), particle_radius=r, V0=info.get("V0"))

    def setup(self, stage: str):
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        info = getattr(dm, "dataset_info", None)
        if self.model is None:
            if info is None:
                raise SurrogateError("model has no dataset_info and the trainer no datamodule")
            self.hparams["dataset_info"] = info
            self._build(info)
        elif info is not None:
            check_compatible(self.hparams["dataset_info"], info, "model")

    def on_load_checkpoint(self, checkpoint: dict):
        old = (checkpoint.get("hyper_parameters") or {}).get("dataset_info")
        if old is not None and self.hparams.get("dataset_info") is not None:
            check_compatible(old, self.hparams["dataset_info"])

    @property
    def history(self) -> int:
        return self.model.history

    # ------------------------------------------------------------------ losses
    def _unroll(self, batch: dict, u: int):
        """Inputs after ``u`` gradient-free model steps from the window start."""
        h = self.history
        pos, alpha, ptype = batch["position"], batch["alpha"], batch["particle_type"]
        kin = (ptype != FLUID).unsqueeze(-1)
        seq, al = pos[:, : h + 1], alpha[:, h]
        if u:
            with torch.no_grad():
                for s in range(u):
                    nxt, nal = self.model.step(seq, al, ptype, batch["batch"], batch["params"])
                    nxt = torch.where(kin, pos[:, h + 1 + s], nxt)
                    nal = torch.where(kin, alpha[:, h + 1 + s], nal)
                    seq = torch.cat([seq[:, 1:], nxt.unsqueeze(1)], dim=1)
                    al = nal
        return seq, al

    def one_step_loss(self, batch: dict, u: int = 0):
        h = self.history
        seq, al = self._unroll(batch, u)
        acc, rate = self.model(seq, al, batch["particle_type"], batch["batch"], batch["params"])
        tgt_acc = self.model.target_acc_norm(seq, batch["position"][:, h + 1 + u])
        tgt_rate = self.model.target_rate_norm(al, batch["alpha"][:, h + 1 + u])
        fluid = batch["particle_type"] == FLUID
        n = fluid.sum().clamp(min=1)
        acc_loss = ((acc - tgt_acc) ** 2).sum(-1)[fluid].sum() / (n * acc.shape[-1])
        alpha_loss = ((rate - tgt_rate) ** 2).sum(-1)[fluid].sum() / (n * rate.shape[-1])
        loss = acc_loss + self.hparams.alpha_loss_weight * alpha_loss
        return loss, acc_loss, alpha_loss

    def _sample_unroll(self, horizon: int) -> int:
        probs = self.hparams.pushforward_probs
        if not probs or horizon <= 1 or self.global_step < self.hparams.pushforward_start_step:
            return 0
        w = torch.tensor(list(probs)[:horizon], dtype=torch.float)
        return int(torch.multinomial(w / w.sum(), 1))

    def training_step(self, batch, batch_idx):
        horizon = batch["position"].shape[1] - self.history - 1
        u = self._sample_unroll(horizon)
        loss, acc_loss, alpha_loss = self.one_step_loss(batch, u)
        bs = batch["params"].shape[0]
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        self.log_dict({"train/acc_loss": acc_loss, "train/alpha_loss": alpha_loss,
                       "train/unroll": float(u)}, batch_size=bs)
        return loss

    def _eval_step(self, batch, prefix: str):
        h = self.history
        loss, acc_loss, alpha_loss = self.one_step_loss(batch, 0)
        pos, al = rollout(self.model, batch["position"], batch["alpha"], batch["particle_type"],
                          batch["batch"], batch["params"])
        fluid = batch["particle_type"] == FLUID
        err = ((pos[:, h + 1:] - batch["position"][:, h + 1:]) ** 2).sum(-1)[fluid]
        aerr = (al[:, h + 1:] - batch["alpha"][:, h + 1:]).abs().mean(-1)[fluid]
        bs = batch["params"].shape[0]
        self.log_dict({f"{prefix}/loss": loss, f"{prefix}/acc_loss": acc_loss,
                       f"{prefix}/alpha_loss": alpha_loss,
                       f"{prefix}/rollout_mse": err.mean(),
                       f"{prefix}/rollout_alpha_mae": aerr.mean()},
                      batch_size=bs, sync_dist=True, prog_bar=False)
        return loss

    def validation_step(self, batch, batch_idx):
        return self._eval_step(batch, "val")

    def test_step(self, batch, batch_idx):
        return self._eval_step(batch, "test")

    # ------------------------------------------------------------------ optimiser
    def configure_optimizers(self):
        h = self.hparams
        opt = torch.optim.Adam(self.parameters(), lr=h.lr, weight_decay=h.weight_decay)
        ratio = h.lr_final / h.lr if h.lr > 0 else 1.0
        decay = max(int(h.lr_decay_steps), 1)

        def factor(step):
            return ratio + (1.0 - ratio) * 0.1 ** (step / decay)

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
